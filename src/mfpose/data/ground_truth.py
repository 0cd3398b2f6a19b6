"""The simulator's ground truth: ``truth.csv``, ``gt_masks/`` (and ``gt_objects/``, ``gt_robot/``). **For
evaluation only.**

The method is self-supervised: no Labeler, Segmenter or Regressor training code may import this
module (a test checks it). Evaluation and validation use it.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mfpose.data.masks import read_mask
from mfpose.data.paths import inside
from mfpose.data.schema import POSE_COLUMNS, DatasetError, parse_pose

if TYPE_CHECKING:
    from mfpose.data.dataset import Frame

TRUTH_COLUMNS = ("frame_id", *POSE_COLUMNS)
EXTRAS_COLUMNS = ("frame_id", "object", *POSE_COLUMNS)


def gt_mask_path(root: Path, frame: Frame) -> Path:
    """``gt_masks/<same relative path and stem as the image>.png``, inside the dataset folder."""
    return _truth_image(root, "gt_masks", frame)


def gt_objects_path(root: Path, frame: Frame) -> Path:
    """``gt_objects/<image path>.png``: every object's visible pixels, as its class id (0: none)."""
    return _truth_image(root, "gt_objects", frame)


def gt_robot_path(root: Path, frame: Frame) -> Path:
    """``gt_robot/<image path>.png``: the robot's visible pixels (gripper and arm links; ``collect sim
    --robot-masks``), what painting the gripper out at its kinematic pose would cover."""
    return _truth_image(root, "gt_robot", frame)


def _truth_image(root: Path, folder: str, frame: Frame) -> Path:
    rel = Path(frame.image)
    if len(rel.parts) > 1 and rel.parts[0] == "images":
        rel = Path(*rel.parts[1:])
    return inside(
        Path(root) / folder, rel.as_posix(), f"{Path(root) / 'frames.csv'} (frame_id {frame.frame_id!r})", ".png"
    )


def load_object_labels(root: Path, frame: Frame) -> np.ndarray | None:
    """The class-id map ``(H, W)`` uint8 of every object in view (a collection with ``--extra-objects``),
    ``None`` when the dataset has none for this frame."""
    import cv2

    path = gt_objects_path(root, frame)
    if not path.is_file():
        return None
    labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if labels is None or labels.ndim != 2:
        raise DatasetError(f"{path}: not a one-channel label image (frame_id {frame.frame_id!r})")
    return labels


def load_gt_mask(root: Path, frame: Frame) -> np.ndarray:
    """The ground-truth mask ``(H, W)`` bool of a frame (all False for a frame without the object)."""
    return read_mask(gt_mask_path(root, frame), what="ground-truth mask", hint=f"frame_id {frame.frame_id!r}")


def load_gt_robot_mask(root: Path, frame: Frame) -> np.ndarray:
    """The robot's visible pixels ``(H, W)`` bool of a frame (``gt_robot/``)."""
    return read_mask(gt_robot_path(root, frame), what="robot mask", hint=f"frame_id {frame.frame_id!r}")


def read_truth(root: Path) -> dict[str, np.ndarray]:
    """``truth.csv`` as ``{frame_id: pose (7,)}``; empty when the dataset has none."""
    path = Path(root) / "truth.csv"
    if not path.is_file():
        return {}
    truth, problems = _read_truth(path)
    if problems:
        raise DatasetError(problems[0])
    return truth


def _read_truth(path: Path) -> tuple[dict[str, np.ndarray], list[str]]:
    truth: dict[str, np.ndarray] = {}
    problems: list[str] = []
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in TRUTH_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                return {}, [f"{path}: missing columns {', '.join(missing)}"]
            for line, row in enumerate(reader, start=2):
                pose = parse_pose(row, POSE_COLUMNS, f"{path} line {line} (frame_id {row['frame_id']!r})", problems)
                if pose is not None:
                    truth[row["frame_id"]] = pose
    except (UnicodeDecodeError, csv.Error) as e:
        return {}, [f"{path}: not a readable CSV file ({e})"]
    return truth, problems


def truth_csv(truth: Sequence[tuple[str, np.ndarray]]) -> str:
    """``truth.csv``'s text for ``(frame_id, pose (7,))`` rows."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRUTH_COLUMNS)
    for frame_id, pose in truth:
        w.writerow([frame_id, *(repr(float(v)) for v in pose)])
    return buf.getvalue()


def read_extras(root: Path) -> dict[str, dict[str, np.ndarray]]:
    """``extras.csv`` (the objects standing in view besides the held one) as ``{frame_id: {object: label
    pose (7,)}}``; empty when the dataset has none. A pose is relative to that object's origin pose O,
    like the held object's label."""
    path = Path(root) / "extras.csv"
    if not path.is_file():
        return {}
    extras: dict[str, dict[str, np.ndarray]] = {}
    problems: list[str] = []
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in EXTRAS_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise DatasetError(f"{path}: missing columns {', '.join(missing)}")
            for line, row in enumerate(reader, start=2):
                pose = parse_pose(row, POSE_COLUMNS, f"{path} line {line}", problems)
                if problems:
                    raise DatasetError(problems[0])
                extras.setdefault(row["frame_id"], {})[row["object"]] = pose
    except (UnicodeDecodeError, csv.Error) as e:
        raise DatasetError(f"{path}: not a readable CSV file ({e})") from None
    return extras


def extras_csv(rows: Sequence[tuple[str, str, np.ndarray]]) -> str:
    """``extras.csv``'s text for ``(frame_id, object, label pose (7,))`` rows."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(EXTRAS_COLUMNS)
    for frame_id, obj, pose in rows:
        w.writerow([frame_id, obj, *(repr(float(v)) for v in pose)])
    return buf.getvalue()


def validate_ground_truth(root: Path, frames: Sequence[Frame], size: tuple[int, int], check_images: bool) -> list[str]:
    """Problems of ``truth.csv`` and ``gt_masks/`` where the dataset has them."""
    root = Path(root)
    problems: list[str] = []
    if (root / "truth.csv").is_file():
        truth, problems = _read_truth(root / "truth.csv")
        ids = {f.frame_id for f in frames if f.pose is not None}
        lacking = sorted(ids - truth.keys())
        if lacking and not problems:
            problems.append(f"{root / 'truth.csv'}: no row for {len(lacking)} object frames, e.g. {lacking[0]!r}")
    if check_images and (root / "gt_masks").is_dir():
        for f in frames:
            try:
                read_mask(gt_mask_path(root, f), size, what="ground-truth mask", hint=f"frame_id {f.frame_id!r}")
            except DatasetError as e:
                problems.append(str(e))
    return problems
