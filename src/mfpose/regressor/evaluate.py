"""``mfpose evaluate RUN``: per-split pose errors of a trained Regressor, the mean-pose baseline beside
them, ``predictions.csv``, plots, and the run's ``metrics.json`` (SPEC §7, §12)."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from mfpose.data.contact_sheet import labels_to_camera
from mfpose.data.dataset import Dataset
from mfpose.data.images import load_float_images
from mfpose.data.schema import POSE_COLUMNS
from mfpose.evaluation.evaluate import merge_metrics, split_metrics
from mfpose.evaluation.metrics import mean_pose
from mfpose.geometry import position_error_cm, rotation_error_deg
from mfpose.io import atomic_write, write_text
from mfpose.regressor.predict import image_paths, input_size, load_regressor, predict_poses, select_frames


def evaluate_regressor(run: Path, data: Path | None = None) -> dict:
    """Evaluate the Regressor of ``run`` on every split of its dataset (or ``data``); returns metrics.json."""
    run = Path(run)
    model, cfg, norm, cropper = load_regressor(run)
    if data is None:
        data = Path(json.loads((run / "config.json").read_text())["data"])
    ds = Dataset.load(data)
    splits = {s: f for s, f in select_frames(ds, cfg).items() if f}
    train_mean = mean_pose(Dataset.poses(splits["train"]))
    results, baseline, rows, preds = {}, {}, [], {}
    for split, frames in splits.items():
        true = Dataset.poses(frames)
        images = load_float_images(image_paths(ds, frames, cfg), ds.image_size, input_size(ds, cfg))
        pred = predict_poses(model, norm, images, cropper, [f.object for f in frames])
        preds[split] = (pred, true)
        results[split] = split_metrics(pred, true, labels_to_camera(ds, frames))
        baseline[split] = split_metrics(np.broadcast_to(train_mean, true.shape).copy(), true)
        pos, rot = position_error_cm(pred[:, :3], true[:, :3]), rotation_error_deg(pred[:, 3:], true[:, 3:])
        rows += [(f, split, p, t, pc, rd) for f, p, t, pc, rd in zip(frames, pred, true, pos, rot)]
    _write_predictions(run / "predictions.csv", rows)
    _plots(run / "plots", preds)
    return merge_metrics(
        run,
        {
            "splits": results,
            "mean_pose_baseline": baseline,
            "regressor": {
                "data": str(data),
                "objects": cfg.objects,
                "input": cfg.input,
                "loss": cfg.loss,
                "backbone": cfg.backbone,
                "base_end": cfg.end,
                "split": cfg.split,
                "profile": cfg.profile,
                "orientation_crop": cfg.orientation_crop,
            },
        },
    )


def _write_predictions(path: Path, rows) -> None:
    cols = POSE_COLUMNS
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "frame_id",
            "split",
            "object",
            *(f"true_{c}" for c in cols),
            *(f"pred_{c}" for c in cols),
            "position_cm",
            "orientation_deg",
        ]
    )
    for f, split, p, t, pc, rd in rows:
        w.writerow(
            [f.frame_id, split, f.object, *(f"{v:.6f}" for v in t), *(f"{v:.6f}" for v in p), f"{pc:.4f}", f"{rd:.4f}"]
        )
    write_text(path, buf.getvalue())


def _plots(folder: Path, preds: dict) -> None:
    """Error histograms per split and predicted-vs-true per axis on test."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.spatial.transform import Rotation

    folder.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for split, (pred, true) in preds.items():
        axes[0].hist(position_error_cm(pred[:, :3], true[:, :3]), bins=30, histtype="step", label=split)
        axes[1].hist(rotation_error_deg(pred[:, 3:], true[:, 3:]), bins=30, histtype="step", label=split)
    axes[0].set_xlabel("position error (cm)")
    axes[1].set_xlabel("orientation error (deg)")
    axes[1].legend()
    fig.tight_layout()
    atomic_write(folder / "error_histograms.png", lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)
    if "test" not in preds:
        return
    pred, true = preds["test"]
    ep, et = (
        Rotation.from_quat(pred[:, 3:]).as_euler("xyz", degrees=True),
        Rotation.from_quat(true[:, 3:]).as_euler("xyz", degrees=True),
    )
    fig, axes = plt.subplots(2, 3, figsize=(11, 6.5))
    series = [(true[:, i] * 100, pred[:, i] * 100, f"{a} (cm)") for i, a in enumerate("xyz")]
    series += [(et[:, i], ep[:, i], f"{a} (deg)") for i, a in enumerate(("roll", "pitch", "yaw"))]
    for ax, (t, p, name) in zip(axes.flat, series):
        ax.scatter(t, p, s=8)
        lo, hi = min(t.min(), p.min()), max(t.max(), p.max())
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_title(f"test: {name}")
        ax.set_xlabel("true")
        ax.set_ylabel("predicted")
    fig.tight_layout()
    atomic_write(folder / "predicted_vs_true_test.png", lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)


__all__ = ["evaluate_regressor"]
