"""Pose-error metrics (SPEC §7) and the mean-pose baseline."""
from __future__ import annotations

import numpy as np

from mfpose.geometry import position_error_cm, quat_average, rotation_error_deg


def pose_error_summary(pred: np.ndarray, true: np.ndarray) -> dict[str, float | int]:
    """Summary of errors between predicted and true poses ``(N, 7)``.

    >>> s = pose_error_summary(np.array([[0, 0, 0, 0, 0, 0, 1.0]]), np.array([[0.03, 0.04, 0, 0, 0, 0, -1.0]]))
    >>> s["position_cm_mean"], s["orientation_deg_mean"]
    (5.0, 0.0)
    """
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    if pred.shape != true.shape or pred.ndim != 2 or pred.shape[1] != 7:
        raise ValueError(f"pred and true must both be (N, 7), got {pred.shape} and {true.shape}")
    n = len(true)
    if n == 0:
        return {"n": 0}
    pos = position_error_cm(pred[:, :3], true[:, :3])
    rot = rotation_error_deg(pred[:, 3:], true[:, 3:])
    return {
        "n": int(n),
        "position_cm_mean": float(pos.mean()),
        "position_cm_median": float(np.median(pos)),
        "orientation_deg_mean": float(rot.mean()),
        "orientation_deg_median": float(np.median(rot)),
        "acc_5cm_5deg": float(np.mean((pos <= 5) & (rot <= 5))),
        "acc_10cm_10deg": float(np.mean((pos <= 10) & (rot <= 10))),
    }


def mean_pose(poses: np.ndarray) -> np.ndarray:
    """The mean pose ``(7,)`` of poses ``(N, 7)``: mean position and the chordal mean rotation."""
    poses = np.asarray(poses, float)
    if len(poses) == 0:
        raise ValueError("mean_pose needs at least one pose")
    return np.concatenate([poses[:, :3].mean(0), quat_average(poses[:, 3:])])


def mean_pose_baseline(train: np.ndarray, evaluate: np.ndarray) -> dict[str, float | int]:
    """Errors of predicting the training mean pose for every pose in ``evaluate`` ``(N, 7)``."""
    evaluate = np.asarray(evaluate, float)
    return pose_error_summary(np.broadcast_to(mean_pose(train), evaluate.shape), evaluate)
