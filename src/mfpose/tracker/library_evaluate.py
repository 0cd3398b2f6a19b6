"""``mfpose library evaluate LIB DATA``: how well a library finds and poses several objects in one frame.

On a dataset with every object's visible pixels (``gt_objects/``, ``mfpose collect sim --extra-objects``;
else the held object's ``gt_masks/``), per library object and split:

- **found**: the share of the frames where at least ``visible`` of the image shows the object that the
  library reports it (presence passed and mask not lost); **false**: the share of the frames where none
  of it shows that report it; the mask IoU of the frames found;
- **pose**: on the frames where both found it, the library's pose errors next to the object's own
  single-object tracker's (the same heads run alone: the library's cost is what the comparison shows),
  separately for the held object and for the objects standing on the table (their truth: ``extras.csv``);
- **empty frames**: frames where no object shows at all, and how often anything was reported;
- the objects whose presence passed per frame (their Segmenter and siblings ran) and the ms per frame;
- with ``reference`` (the same collection without the extras: same seed and settings, so the same frame
  ids and labels), the held object's single-object tracker on the uncluttered frame too (``plain``):
  what the objects around it cost.

Frames are unrelated (no filter). Writes ``OUT/library_eval.json``, ``OUT/detections.csv`` (a row per
frame and object: its visible share, presence probability, found, IoU, errors; a frame showing it with
presence at or above the threshold and not found was lost by its mask) and a few overlays per split
(``OUT/overlays/``).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from mfpose.data.dataset import NOCLASS, Dataset, read_image_checked
from mfpose.geometry import position_error_cm, rotation_error_deg
from mfpose.io import write_image, write_json, write_text
from mfpose.training import StageProgress

ROLES = ("held", "extra")


def evaluate_library(
    library: Path | str,
    data: Path | str,
    out: Path | str,
    splits: tuple[str, ...] = ("test", "test2", "test2_bg"),
    visible: float = 0.01,
    max_frames: int | None = None,
    overlays: int = 4,
    show_progress: bool = True,
    reference: Path | str | None = None,
) -> dict:
    """Evaluate the library at ``library`` on ``splits`` of ``data`` (``max_frames`` per split, spread evenly)."""
    from mfpose.data.ground_truth import load_gt_mask, load_object_labels, read_extras
    from mfpose.tracker import LibraryTracker
    from mfpose.tracker.overlay import CameraModel, draw_estimate
    from mfpose.tracker.tracker import Tracker

    ds = Dataset.load(data)
    out = Path(out)
    lib = LibraryTracker.load(library)
    objects = {name: t.object_name for name, t in lib.trackers.items()}  # library name -> dataset class
    single = {name: Tracker.load(Path(library) / "objects" / name, segment=True, presence=False) for name in objects}
    extras = read_extras(ds.root)
    plain = Dataset.load(reference) if reference is not None else None
    plain_frames = {f.frame_id: f for f in plain.frames} if plain is not None else {}
    camera = CameraModel.from_dataset(ds)
    rows, per_frame = [], []
    for split in splits:
        frames = ds.select(split)
        if max_frames and len(frames) > max_frames:
            frames = [frames[i] for i in np.linspace(0, len(frames) - 1, max_frames).round().astype(int)]
        drawn = 0
        with StageProgress(show_progress) as bar:
            bar.stage(f"library on {split}", len(frames))
            for f in frames:
                image = read_image_checked(ds.image_path(f), ds.image_size)
                labels = load_object_labels(ds.root, f)
                if labels is None:
                    labels = np.zeros(ds.image_size, np.uint8)
                    if f.object != NOCLASS:
                        labels[load_gt_mask(ds.root, f)] = ds.classes.index(f.object)
                lib.reset()
                found = {e.object: e for e in lib.track(image)}
                record = {"split": split, "frame": f, "any_visible": bool(labels.any()), "found": sorted(found)}
                record["run"] = (
                    len(lib.last_latency_ms) - 2
                )  # the objects whose presence passed (besides presence, total)
                record["ms"] = lib.last_latency_ms["total"]
                for name, cls in objects.items():
                    if cls not in ds.classes:
                        continue
                    truth_mask = labels == ds.classes.index(cls)
                    share = float(truth_mask.mean())
                    role = "held" if f.object == cls else "extra"
                    truth = f.pose if role == "held" else extras.get(f.frame_id, {}).get(cls)
                    est = found.get(name)
                    row = {
                        "split": split,
                        "frame_id": f.frame_id,
                        "object": name,
                        "role": role,
                        "visible": share,
                        "presence": lib.last_presence[name],
                        "found": est is not None,
                    }
                    if est is not None:
                        inter, union = (
                            np.logical_and(est.mask, truth_mask).sum(),
                            np.logical_or(est.mask, truth_mask).sum(),
                        )
                        row["iou"] = float(inter / union) if union else 0.0
                    if share >= visible and truth is not None:
                        s = single[name]
                        s.reset()
                        alone = s.update(image)
                        estimates = [("library", est), ("single", None if alone.lost else alone)]
                        twin = plain_frames.get(f.frame_id)
                        if role == "held" and twin is not None and twin.object == cls:
                            s.reset()
                            uncluttered = s.update(read_image_checked(plain.image_path(twin), plain.image_size))
                            estimates.append(("plain", None if uncluttered.lost else uncluttered))
                        for key, e in estimates:
                            if e is not None:
                                row[f"{key}_cm"] = float(position_error_cm(e.pose[:3], truth[:3]))
                                row[f"{key}_deg"] = float(rotation_error_deg(e.pose[3:], truth[3:]))
                    rows.append(row)
                per_frame.append(record)
                if drawn < overlays and len(found) >= 2:
                    picture = image
                    for i, e in enumerate(found.values()):
                        picture = draw_estimate(picture, e, camera, objects[e.object], e.object, line=i)
                    write_image(out / "overlays" / f"{split}_{f.frame_id}.jpg", picture)
                    drawn += 1
                bar.advance()
    report = summarise(rows, per_frame, objects, splits, visible)
    report.update(
        {"library": str(library), "data": str(data), "reference": reference and str(reference), "visible": visible}
    )
    report["max_frames"] = max_frames
    write_json(out / "library_eval.json", report)
    write_text(out / "detections.csv", _csv(rows))
    return report


def summarise(rows: list[dict], per_frame: list[dict], objects: dict, splits, visible: float) -> dict:
    """Per split and object: found / false rates, mask IoU, the library's and the single tracker's errors."""
    report: dict = {"splits": {}}
    for split in splits:
        sr = [r for r in rows if r["split"] == split]
        entry: dict = {"objects": {}}
        for name in objects:
            mine = [r for r in sr if r["object"] == name]
            shown = [r for r in mine if r["visible"] >= visible]
            hidden = [r for r in mine if r["visible"] == 0]
            e: dict = {
                "visible_frames": len(shown),
                "found": _mean([r["found"] for r in shown]),
                "absent_frames": len(hidden),
                "false": _mean([r["found"] for r in hidden]),
                "iou": _mean([r["iou"] for r in shown if "iou" in r]),
            }
            for role in ROLES:
                both = [r for r in shown if r["role"] == role and "library_cm" in r and "single_cm" in r]
                if both:
                    e[role] = {
                        "n": len(both),
                        "found": _mean([r["found"] for r in shown if r["role"] == role]),
                        **{
                            f"{key}_{unit}_mean": _mean([r[f"{key}_{unit}"] for r in both])
                            for key in ("library", "single")
                            for unit in ("cm", "deg")
                        },
                    }
                plain = [r for r in shown if r["role"] == role and "plain_cm" in r and "library_cm" in r]
                if plain:  # the library among the extras vs the single tracker on the same frames without them
                    e.setdefault(role, {})["plain"] = {
                        "n": len(plain),
                        **{
                            f"{key}_{unit}_mean": _mean([r[f"{src}_{unit}"] for r in plain])
                            for key, src in (("library", "library"), ("single", "plain"))
                            for unit in ("cm", "deg")
                        },
                    }
            entry["objects"][name] = e
        frames = [p for p in per_frame if p["split"] == split]
        empty = [p for p in frames if not p["any_visible"]]
        entry["empty_frames"] = {"n": len(empty), "any_found": _mean([bool(p["found"]) for p in empty])}
        entry["objects_run_per_frame"] = _mean([p["run"] for p in frames])
        entry["ms_per_frame"] = _mean([p["ms"] for p in frames])
        report["splits"][split] = entry
    return report


def _mean(values) -> float | None:
    values = list(values)
    return float(np.mean(values)) if values else None


def _csv(rows: list[dict]) -> str:
    cols = [
        "split",
        "frame_id",
        "object",
        "role",
        "visible",
        "presence",
        "found",
        "iou",
        "library_cm",
        "library_deg",
        "single_cm",
        "single_deg",
        "plain_cm",
        "plain_deg",
    ]
    buf = io.StringIO()
    w = csv.DictWriter(buf, cols, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.5f}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


__all__ = ["evaluate_library", "summarise"]
