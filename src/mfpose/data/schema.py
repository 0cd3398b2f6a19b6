"""The dataset format's names in one place: ``frames.csv`` columns, split names, the error, the pose cells.

Poses follow ``mfpose.geometry``: ``[x, y, z, qx, qy, qz, qw]``, metres, xyzw; a quaternion cell group
must have unit norm within ``QUAT_TOLERANCE``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

FORMAT_VERSION = 1
NOCLASS = "noclass"
SPLITS = ("train", "val", "test", "test2", "test2_bg")
TRAINING_SPLITS = ("train", "val", "test")  # rounds of the training environment
NEW_ENVIRONMENT_SPLITS = ("test2", "test2_bg")  # rounds of an environment training never saw
EE_COLUMNS = ("ee_x", "ee_y", "ee_z", "ee_qx", "ee_qy", "ee_qz", "ee_qw")
POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")
FRAME_COLUMNS = (
    "frame_id",
    "image",
    "object",
    "class_id",
    "round",
    "environment",
    "split",
    "position_index",
    "rotation_index",
    "t",
    *EE_COLUMNS,
    *POSE_COLUMNS,
)
OPTIONAL_COLUMNS = ("position_index", "rotation_index", "t")  # read as -1, -1, 0.0 when absent
REQUIRED_COLUMNS = tuple(c for c in FRAME_COLUMNS if c not in OPTIONAL_COLUMNS)
QUAT_TOLERANCE = 1e-3


class DatasetError(ValueError):
    """A dataset that cannot be used; the message names the file and the problem."""


def parse_float(row: dict, col: str, where: str, problems: list[str]) -> float | None:
    """The finite number in ``row[col]``, or ``None`` with a sentence (naming ``where``) added to ``problems``."""
    text = (row.get(col) or "").strip()
    try:
        v = float(text)
    except ValueError:
        problems.append(f"{where}: column {col} is {text!r}, not a number")
        return None
    if not math.isfinite(v):
        problems.append(f"{where}: column {col} is {text}")
        return None
    return v


def parse_pose(row: dict, cols: Sequence[str], where: str, problems: list[str]) -> np.ndarray | None:
    """The pose ``(7,)`` in the cells ``cols`` of ``row`` (numbers, unit quaternion), or ``None`` with
    every problem (naming ``where``) added to ``problems``."""
    n_before = len(problems)
    vals = [parse_float(row, c, where, problems) for c in cols]
    if len(problems) > n_before:
        return None
    pose = np.array(vals, dtype=np.float64)
    norm = float(np.linalg.norm(pose[3:]))
    if abs(norm - 1.0) > QUAT_TOLERANCE:
        problems.append(f"{where}: quaternion {','.join(cols[3:])} has norm {norm:.4f}, not 1")
        return None
    return pose
