"""Pose-error metrics (SPEC §7) and the mean-pose baseline."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mfpose.geometry import position_error_cm, quat_average, quat_rotate, rotation_error_deg
from mfpose.io import read_json_object

SPLIT_TABLES = ("splits", "regressor_splits", "mean_pose_baseline")  # metrics.json: {split: {metric: number}}
SECTIONS = ("segmenter_iou", "experiment", "regressor", "labeler", "segmenter", "model")  # metrics.json: objects


def read_metrics(path: Path | str, error: type[Exception] = ValueError) -> dict:
    """A run's ``metrics.json`` (SPEC §12), checked to nest as its readers expect; ``error`` with one
    sentence naming the file otherwise. Values are not checked: a reader shows a non-number as such."""
    m = read_json_object(path, error)
    for key in SPLIT_TABLES:
        table = m.get(key)
        if table is not None and not (isinstance(table, dict) and all(isinstance(v, dict) for v in table.values())):
            raise error(f"{path}: {key!r} must map each split to its metrics, not {str(table)[:60]!r}")
    for key in SECTIONS:
        if m.get(key) is not None and not isinstance(m[key], dict):
            raise error(f"{path}: {key!r} must be a JSON object, not {str(m[key])[:60]!r}")
    return m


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


def depth_error_summary(pred: np.ndarray, true: np.ndarray, to_camera: np.ndarray) -> dict[str, float]:
    """The position error split along the camera's line of sight to the true position (depth: what one
    view measures worst) and across it: ``pred``, ``true`` ``(N, 7)`` label poses, ``to_camera`` ``(N, 7)``
    the pose ``A`` of each frame with ``A ∘ label`` the object in the camera (``inverse(camera_to_robot) ∘ O``).
    ``depth_cm_signed_mean`` > 0: too far.

    >>> eye = np.array([[0, 0, 0, 0, 0, 0, 1.0]])
    >>> s = depth_error_summary(np.array([[0.03, 0, 1.04, 0, 0, 0, 1]]), np.array([[0, 0, 1.0, 0, 0, 0, 1]]), eye)
    >>> round(s["depth_cm_signed_mean"], 6), round(s["lateral_cm_mean"], 6)
    (4.0, 3.0)
    """
    pred, true, to_camera = (np.asarray(a, float) for a in (pred, true, to_camera))
    if not pred.shape == true.shape == to_camera.shape or pred.ndim != 2 or pred.shape[1] != 7:
        shapes = f"{pred.shape}, {true.shape}, {to_camera.shape}"
        raise ValueError(f"pred, true and to_camera must all be (N, 7), got {shapes}")
    if len(true) == 0:
        return {}
    error = quat_rotate(to_camera[:, 3:], pred[:, :3] - true[:, :3])  # a difference: A's translation cancels
    at = quat_rotate(to_camera[:, 3:], true[:, :3]) + to_camera[:, :3]
    ray = at / np.linalg.norm(at, axis=1, keepdims=True)
    along = np.einsum("ij,ij->i", error, ray)
    lateral = np.linalg.norm(error - along[:, None] * ray, axis=1)
    return {
        "depth_cm_mean": float(100 * np.abs(along).mean()),
        "depth_cm_signed_mean": float(100 * along.mean()),
        "lateral_cm_mean": float(100 * lateral.mean()),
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


# ----------------------------------------------------------------------------- model-based metrics (BOP, ADD)
# Poses follow mfpose.geometry: (..., 7) [x, y, z, qx, qy, qz, qw], metres, xyzw; model points (M, 3) are in
# the object's frame, in metres. ADD / ADD-S (Hinterstoisser et al. 2012) are in metres; a pose is correct
# when its error is below 10 % of the object's diameter.


def _transform_points(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points ``(M, 3)`` moved by each pose ``(N, 7)``: ``(N, M, 3)``."""
    from mfpose.geometry import quat_rotate

    q = np.broadcast_to(poses[:, None, 3:], (len(poses), len(points), 4))
    return poses[:, None, :3] + quat_rotate(q, np.broadcast_to(points, (len(poses),) + points.shape))


def _poses_points(pred, true, points) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    pred, true, points = np.asarray(pred, float), np.asarray(true, float), np.asarray(points, float)
    single = pred.ndim == 1
    pred, true = np.atleast_2d(pred), np.atleast_2d(true)
    if pred.shape != true.shape or pred.shape[-1] != 7:
        raise ValueError(f"pred and true must both be (7,) or (N, 7), got {pred.shape} and {true.shape}")
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points must be (M, 3) with M > 0, got {points.shape}")
    return pred, true, points, single


def add_metric(pred: np.ndarray, true: np.ndarray, points: np.ndarray) -> np.ndarray | float:
    """ADD: mean distance (metres) between the model ``points`` moved by ``pred`` and by ``true`` poses.

    ``pred``/``true`` ``(7,)`` or ``(N, 7)``; returns a float or ``(N,)``.

    >>> round(add_metric([0.1, 0, 0, 0, 0, 0, 1], [0, 0, 0, 0, 0, 0, 1], np.eye(3)), 9)
    0.1
    """
    pred, true, points, single = _poses_points(pred, true, points)
    d = np.linalg.norm(_transform_points(pred, points) - _transform_points(true, points), axis=-1).mean(-1)
    return float(d[0]) if single else d


def adds_metric(pred: np.ndarray, true: np.ndarray, points: np.ndarray) -> np.ndarray | float:
    """ADD-S (symmetric objects): mean over the ``true``-posed points of the distance to the nearest ``pred``-posed
    point (metres, ``scipy.spatial.cKDTree``). ``pred``/``true`` ``(7,)`` or ``(N, 7)``; a float or ``(N,)``.

    >>> adds_metric([0, 0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 0, 1], np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
    0.0
    """
    from scipy.spatial import cKDTree

    pred, true, points, single = _poses_points(pred, true, points)
    p, t = _transform_points(pred, points), _transform_points(true, points)
    d = np.array([cKDTree(pi).query(ti, k=1)[0].mean() for pi, ti in zip(p, t)])
    return float(d[0]) if single else d


def add_accuracy(errors: np.ndarray, diameter: float, fraction: float = 0.1) -> float:
    """Fraction of ADD / ADD-S ``errors`` (metres) below ``fraction`` (10 %) of the object's ``diameter`` (metres).

    >>> add_accuracy(np.array([0.005, 0.02]), diameter=0.1)
    0.5
    """
    errors = np.atleast_1d(np.asarray(errors, float))
    if len(errors) == 0:
        raise ValueError("add_accuracy needs at least one error")
    return float(np.mean(errors < fraction * diameter))


def bootstrap_interval(
    values: np.ndarray,
    statistic=np.median,
    paired: np.ndarray | None = None,
    level: float = 0.95,
    resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """The percentile-bootstrap interval at ``level`` of ``statistic`` (``np.median``, ``np.mean``: any reduction
    taking ``axis``) of per-frame ``values`` (N,), the frames drawn with replacement; with ``paired`` (N,), of
    ``statistic(values) - statistic(paired)``, both on the same draws (two methods on the same frames). Seeded:
    the same numbers give the same interval. What 20 frames can say: a median whose interval holds another's
    has not been shown to differ from it.

    >>> bootstrap_interval(np.full(20, 3.0))
    (3.0, 3.0)
    >>> lo, hi = bootstrap_interval(np.arange(20.0), paired=np.arange(20.0) + 1)  # better by 1 on every frame
    >>> round(lo, 9), round(hi, 9)
    (-1.0, -1.0)
    """
    values = np.asarray(values, float)
    if values.ndim != 1 or not len(values):
        raise ValueError(f"bootstrap_interval needs values (N >= 1,), not {values.shape}")
    if paired is not None and np.shape(paired) != values.shape:
        raise ValueError(f"paired {np.shape(paired)} must match values {values.shape}")
    draws = np.random.default_rng(seed).integers(0, len(values), (resamples, len(values)))
    stats = statistic(values[draws], axis=1)
    if paired is not None:
        stats = stats - statistic(np.asarray(paired, float)[draws], axis=1)
    lo, hi = np.quantile(stats, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def re(R_est: np.ndarray, R_gt: np.ndarray) -> np.ndarray | float:
    """BOP rotation error in degrees of rotation matrices ``(..., 3, 3)``: ``arccos((trace(R_e^T R_g) - 1) / 2)``.

    The argument is clipped to [-1, 1]; ``arccos`` is ill-conditioned near 0°, where
    :func:`mfpose.geometry.rotation_error_deg` (quaternion ``atan2``) is the better choice.

    >>> round(re(np.eye(3), np.diag([1.0, -1.0, -1.0])), 6)
    180.0
    """
    R_est, R_gt = np.asarray(R_est, float), np.asarray(R_gt, float)
    tr = np.einsum("...ji,...ji->...", R_est, R_gt)  # trace(R_est^T R_gt)
    e = np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))
    return float(e) if np.ndim(e) == 0 else e


def te(t_est: np.ndarray, t_gt: np.ndarray) -> np.ndarray | float:
    """BOP translation error: Euclidean distance of translations ``(..., 3)``, in their unit (metres here).

    >>> te([0.03, 0.04, 0.0], [0.0, 0.0, 0.0])
    0.05
    """
    d = np.linalg.norm(np.asarray(t_est, float) - np.asarray(t_gt, float), axis=-1)
    return float(d) if np.ndim(d) == 0 else d
