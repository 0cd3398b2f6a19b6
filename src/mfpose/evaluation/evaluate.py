"""A run's ``metrics.json`` (SPEC §7, §12), which every stage merges its own keys into, and the pose
errors of one split (the Regressor's evaluation, :mod:`mfpose.regressor.evaluate`, writes them)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mfpose.evaluation.metrics import depth_error_summary, pose_error_summary
from mfpose.io import read_json_object, write_json

METRIC_DEFAULTS = {"splits": {}, "mean_pose_baseline": {}, "labeler_iou": None, "cam_iou": None, "segmenter_iou": None}


class MetricsFileError(ValueError):
    """A run's metrics.json that cannot be merged into; the message names it."""


def merge_metrics(run: Path, updates: dict) -> dict:
    """Merge ``updates`` into ``run/metrics.json`` (each stage writes only its own keys), atomically."""
    path = Path(run) / "metrics.json"
    current = read_json_object(path, MetricsFileError) if path.is_file() else {}
    merged = {**METRIC_DEFAULTS, **current, **updates}
    write_json(path, merged)
    return merged


def axis_errors_deg(pred_q: np.ndarray, true_q: np.ndarray) -> dict[str, float]:
    """Mean absolute roll / pitch / yaw of the error rotation ``R_true⁻¹·R_pred`` (x-y-z Euler, object frame).

    Decomposing the small error rotation, not the poses, keeps this free of gimbal lock.
    """
    from scipy.spatial.transform import Rotation

    if len(true_q) == 0:
        return {}
    d = np.abs((Rotation.from_quat(true_q).inv() * Rotation.from_quat(pred_q)).as_euler("xyz", degrees=True)).mean(0)
    return {"roll_deg_mean": float(d[0]), "pitch_deg_mean": float(d[1]), "yaw_deg_mean": float(d[2])}


def split_metrics(pred: np.ndarray, true: np.ndarray, to_camera: np.ndarray | None = None) -> dict:
    """The errors of poses ``pred`` against ``true`` (both ``(N, 7)``): summary and per-axis rotation; with
    ``to_camera`` (:func:`~mfpose.data.contact_sheet.labels_to_camera`) also the position error along and
    across the line of sight."""
    depth = {} if to_camera is None else depth_error_summary(pred, true, to_camera)
    return {**pose_error_summary(pred, true), **axis_errors_deg(pred[:, 3:], true[:, 3:]), **depth}
