"""The tracker with refinement over a dataset's evaluated splits (the pipeline's ``refine`` stage).

Every frame of the Regressor's object in each split the Regressor was evaluated on (and each split's
noclass frames, for the lost flag) goes through :class:`~mfpose.tracker.Tracker` with the object model,
frame by frame (no filter; retrieval on every frame, since the splits' frames are unrelated). Writes
``OUT/predictions.csv`` (truth, the Regressor's pose, the refined pose, IoU, confidence, lost),
``OUT/metrics.json`` (``splits``: the refined poses' errors; ``tracker_regressor_splits``: the
Regressor's own in the same pass; per split the fraction of object and noclass frames lost; mean
refine ms) and ``OUT/overlays/`` (test2 frames with the refined model's outline).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mfpose.config import RefineConfig
from mfpose.data.contact_sheet import labels_to_camera
from mfpose.data.dataset import NOCLASS, Dataset, read_image_checked
from mfpose.data.schema import POSE_COLUMNS
from mfpose.evaluation.evaluate import split_metrics
from mfpose.geometry import position_error_cm, rotation_error_deg
from mfpose.io import write_image, write_json, write_text
from mfpose.training import StageProgress


@dataclass
class TrackedSplit:
    """One split through the tracker with one :class:`RefineConfig`: its share of the metrics (``splits``,
    ``tracker_regressor_splits``, ``lost``, ``score``, each ``{split: ...}``), its rows of ``predictions.csv``
    and each frame's refine milliseconds."""

    metrics: dict
    rows: list
    refine_ms: list[float]


def track_splits(
    data: Path | str,
    run: Path | str,
    cfg: RefineConfig,
    only: Sequence[str] | None = None,
    skip: Sequence[str] = (),
    out: Path | str | None = None,
    overlays: int = 0,
    show_progress: bool = True,
) -> dict[str, TrackedSplit]:
    """Track every evaluated frame of ``data``'s splits ``only`` (default all but train), less ``skip``, with
    ``run``'s tracker refined by ``cfg``; up to ``overlays`` test2 frames drawn to ``out/overlays``."""
    from mfpose.regressor.predict import select_frames
    from mfpose.tracker.overlay import draw_estimate
    from mfpose.tracker.tracker import Tracker

    run = Path(run)
    tracker = Tracker.load(run, refine=True, refine_config=cfg, retrieval="always", data=data)
    ds = Dataset.load(data)
    splits = {
        s: f
        for s, f in select_frames(ds, tracker.regressor_config).items()
        if f and s != "train" and (only is None or s in only) and s not in skip
    }
    noclass = {s: list(ds.select((s,), [NOCLASS])) for s in splits} if NOCLASS in ds.classes else {}
    total = sum(map(len, splits.values())) + sum(map(len, noclass.values()))
    tracked, drawn = {}, 0
    with StageProgress(show_progress) as progress:
        progress.stage("refining", total)
        for split, frames in splits.items():
            results, refine_ms = [], []
            for f in [*frames, *noclass.get(split, [])]:
                tracker.reset()
                image = read_image_checked(ds.image_path(f), ds.image_size)
                est = tracker.update(image, ee_pose=f.ee_pose if ds.has_kinematics else None)
                refine_ms.append(est.latency_ms.get("refine", 0.0))
                results.append((f, est))
                if out is not None and split == "test2" and f.object != NOCLASS and drawn < overlays:
                    caption = f"{f.frame_id}  IoU {est.refined_iou:.2f}"
                    picture = draw_estimate(
                        image, est, tracker.camera, tracker.object_name, caption, tracker.refiner.model
                    )
                    write_image(Path(out) / "overlays" / f"{split}_{f.frame_id}.jpg", picture)
                    drawn += 1
                progress.advance()
            objects = [(f, e) for f, e in results if f.object != NOCLASS]
            true = np.stack([f.pose for f, _ in objects])
            refined = np.stack([e.raw_pose for _, e in objects])
            regressed = np.stack([e.regressor_pose for _, e in objects])
            to_camera = labels_to_camera(ds, [f for f, _ in objects])
            absent = [e for f, e in results if f.object == NOCLASS]
            lost = {"object_frames": float(np.mean([e.lost for _, e in objects]))}
            if absent:
                lost |= {"noclass_frames": float(np.mean([e.lost for e in absent])), "noclass_n": len(absent)}
            ious = np.array([e.refined_iou for _, e in objects])
            metrics = {
                "splits": split_metrics(refined, true, to_camera),
                "tracker_regressor_splits": split_metrics(regressed, true, to_camera),
                "lost": lost,
                "score": {"iou_mean": float(np.nanmean(ious)), "iou_median": float(np.nanmedian(ious))},
            }
            tracked[split] = TrackedSplit(
                {k: {split: v} for k, v in metrics.items()}, [(f, split, e) for f, e in objects], refine_ms
            )
    return tracked


def evaluate_tracker(
    data: Path | str,
    run: Path | str,
    out: Path | str | None,
    cfg: RefineConfig,
    overlays: int = 8,
    show_progress: bool = True,
    only: Sequence[str] | None = None,
    tracked: dict[str, TrackedSplit] | None = None,
) -> dict:
    """Track every evaluated frame of ``data`` (of the splits ``only``, default all but train) with ``run``'s
    tracker refined by ``cfg``; returns the metrics, and writes them to ``out`` (nothing with ``None``).
    ``tracked``: splits already tracked with ``cfg`` (:func:`spin_search_on_val`'s val), not tracked again."""
    tracked = dict(tracked or {})
    tracked |= track_splits(data, run, cfg, only, tuple(tracked), out, overlays, show_progress)
    metrics = {"splits": {}, "tracker_regressor_splits": {}, "lost": {}, "score": {}}
    for part in tracked.values():
        for k, v in part.metrics.items():
            metrics[k] |= v
    refine_ms = [ms for part in tracked.values() for ms in part.refine_ms]
    metrics["refine_ms_mean"] = float(np.mean(refine_ms)) if refine_ms else None
    metrics["config"] = cfg.to_json()
    if out is not None:
        _write_predictions(Path(out) / "predictions.csv", [row for part in tracked.values() for row in part.rows])
        write_json(Path(out) / "metrics.json", metrics)
    return metrics


def spin_search_on_val(
    data: Path | str, run: Path | str, cfg: RefineConfig
) -> tuple[RefineConfig, dict | None, dict[str, TrackedSplit]]:
    """``cfg``, its spin search (``spin_deg``) dropped where it costs the val split's mean orientation error: it
    gains where the model's outline tells the object's turns apart and costs where it does not (RESULTS, issue 13:
    the seed-0 pitcher's test2 15.84 -> 14.78 deg, the mug's val 7.25 -> 9.18). Also the val errors both ways and
    whether it was kept (``None`` without a spin search or val frames), and val tracked with the settings kept,
    for :func:`evaluate_tracker`'s ``tracked``."""
    if cfg.spin_deg <= 0:
        return cfg, None, {}
    without = replace(cfg, spin_deg=0.0)
    with_spin = track_splits(data, run, cfg, only=("val",), show_progress=False)
    if "val" not in with_spin:  # no val frames: nothing to choose on, and no second pass
        return cfg, None, {}
    plain = track_splits(data, run, without, only=("val",), show_progress=False)
    deg = {
        name: t["val"].metrics["splits"]["val"]["orientation_deg_mean"]
        for name, t in (("with", with_spin), ("without", plain))
    }
    choice = {"val_deg": deg, "kept": deg["with"] <= deg["without"]}
    return (cfg, choice, with_spin) if choice["kept"] else (without, choice, plain)


def _write_predictions(path: Path, rows) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "frame_id",
            "split",
            "object",
            *(f"true_{c}" for c in POSE_COLUMNS),
            *(f"regressor_{c}" for c in POSE_COLUMNS),
            *(f"refined_{c}" for c in POSE_COLUMNS),
            "regressor_cm",
            "regressor_deg",
            "refined_cm",
            "refined_deg",
            "iou",
            "confidence",
            "lost",
            "members_deg",
        ]
    )
    for f, split, e in rows:
        t, g, r = f.pose, e.regressor_pose, e.raw_pose
        errors = [
            position_error_cm(g[None, :3], t[None, :3])[0],
            rotation_error_deg(g[None, 3:], t[None, 3:])[0],
            position_error_cm(r[None, :3], t[None, :3])[0],
            rotation_error_deg(r[None, 3:], t[None, 3:])[0],
        ]
        w.writerow(
            [f.frame_id, split, f.object, *(f"{v:.6f}" for v in (*t, *g, *r)), *(f"{v:.4f}" for v in errors)]
            + [f"{e.refined_iou:.4f}", f"{e.confidence:.4f}", int(e.lost)]
            + [f"{e.members_deg:.4f}" if np.isfinite(e.members_deg) else ""]
        )
    write_text(path, buf.getvalue())


__all__ = ["TrackedSplit", "track_splits", "evaluate_tracker", "spin_search_on_val"]
