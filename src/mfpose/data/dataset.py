"""The mfpose dataset format (SPEC §3): read and write (:mod:`mfpose.data.validate` checks one).

A dataset is a folder::

    dataset.json   classes, image size, camera model, each object's origin pose O when known
    rounds.json    per round: object, grasp, environment, round-origin difference pose D, counts
    frames.csv     one row per image (columns FRAME_COLUMNS): raw end-effector pose E (ee_*) and the
                   relative object pose label (x..qw, empty for noclass frames)
    images/        the images, paths relative to the dataset folder
    hand/          optional, per object: OBJECT.ply, points on the robot's hand in E's frame as it held
                   that object (a robot's own shape, known to it: what hides part of the object it holds)
    truth.csv      simulated data only: the simulator's true relative object pose   (evaluation only)
    gt_masks/      simulated data only: PNG masks, object = 255, same path and stem  (evaluation only)

Poses follow ``mfpose.geometry``: ``[x, y, z, qx, qy, qz, qw]``, metres, xyzw. The camera block of
``dataset.json`` holds the intrinsics ``K`` (3x3, pixels) and ``camera_to_robot``, the pose of the
OpenCV camera frame (x right, y down, z forward) in the robot frame. An object's pose in the camera
frame is then ``inverse(camera_to_robot) ∘ O ∘ label``. Readers of ``truth.csv`` and ``gt_masks/``
live in :mod:`mfpose.data.ground_truth`, apart, so that no training code can reach them by accident.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mfpose.data.paths import inside, path_problem
from mfpose.data.schema import (  # noqa: F401  (re-exported: the format's names stay importable from here)
    EE_COLUMNS,
    FORMAT_VERSION,
    FRAME_COLUMNS,
    NOCLASS,
    POSE_COLUMNS,
    REQUIRED_COLUMNS,
    SPLITS,
    TRAINING_SPLITS,
    DatasetError,
    parse_pose,
)
from mfpose.geometry import pose_compose, pose_inverse
from mfpose.io import atomic_write, read_json_object, write_json, write_text

# dataset sources whose frames' gripper poses stand in for the labels (no robot held the object)
NO_KINEMATICS = ("bop", "folder")
HAND_DIR = "hand"


@dataclass
class Frame:
    """One row of ``frames.csv``.

    ``ee_pose`` is E ``(7,)``; ``pose`` the relative object pose label ``(7,)``, ``None`` for noclass.
    ``position_index`` / ``rotation_index`` name the grid target (-1 when not on the grid).
    """

    frame_id: str
    image: str
    object: str
    class_id: int
    round: int
    environment: str
    split: str
    ee_pose: np.ndarray
    pose: np.ndarray | None
    position_index: int = -1
    rotation_index: int = -1
    t: float = 0.0

    def row(self) -> dict[str, str]:
        out = {
            "frame_id": self.frame_id,
            "image": self.image,
            "object": self.object,
            "class_id": str(self.class_id),
            "round": str(self.round),
            "environment": self.environment,
            "split": self.split,
            "position_index": str(self.position_index),
            "rotation_index": str(self.rotation_index),
            "t": f"{self.t:.4f}",
        }
        out.update({c: repr(float(v)) for c, v in zip(EE_COLUMNS, self.ee_pose)})
        out.update(
            {c: ("" if self.pose is None else repr(float(v))) for c, v in zip(POSE_COLUMNS, _pose_or_none(self.pose))}
        )
        return out


def _pose_or_none(p: np.ndarray | None) -> Iterable:
    return [None] * 7 if p is None else p


@dataclass
class Round:
    """One round of collection: one object, one grasp, one environment, its D."""

    object: str
    round: int
    environment: str
    grasp: str
    D: list[float] | None
    targets: int = 0
    reached: int = 0
    ik_failures: int = 0
    frames: int | None = None  # frames written; None: one per reached target (grid mode)
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "object": self.object,
            "round": self.round,
            "environment": self.environment,
            "grasp": self.grasp,
            "D": self.D,
            "targets": self.targets,
            "reached": self.reached,
            "ik_failures": self.ik_failures,
            **({} if self.frames is None else {"frames": self.frames}),
            **self.extra,
        }

    @classmethod
    def from_json(cls, d: dict) -> Round:
        """A ``rounds.json`` entry; ``TypeError`` / ``ValueError`` / ``KeyError`` saying what is wrong with it."""
        bad = [k for k in ("object", "environment", "grasp") if not isinstance(d.get(k, ""), str)]
        if bad:
            raise TypeError(f"{bad[0]} must be a name, not {d[bad[0]]!r}")
        if d.get("D") is not None and not _finite_array(d["D"], (7,)):
            raise ValueError(f"D must be a pose of 7 numbers, not {d['D']!r}")
        known = {"object", "round", "environment", "grasp", "D", "targets", "reached", "ik_failures", "frames"}
        return cls(
            object=d["object"],
            round=int(d["round"]),
            environment=d.get("environment", ""),
            grasp=d.get("grasp", ""),
            D=d.get("D"),
            targets=int(d.get("targets", 0)),
            reached=int(d.get("reached", 0)),
            ik_failures=int(d.get("ik_failures", 0)),
            frames=None if d.get("frames") is None else int(d["frames"]),
            extra={k: v for k, v in d.items() if k not in known},
        )


@dataclass
class Dataset:
    """A dataset folder in memory. ``Dataset.load(root)`` reads one; ``save()`` writes one atomically.

    >>> import tempfile
    >>> root, pose = Path(tempfile.mkdtemp()), np.array([0.1, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0])
    >>> frames = [Frame(f"mug-{i}", f"images/{i}.jpg", "mug", 1, 1, "wall", "train", pose, pose) for i in range(3)]
    >>> Dataset(root, new_info(["noclass", "mug"], (48, 85), None, None, {"mug": None}, "example"), frames, []).save()
    >>> ds = Dataset.load(root)
    >>> ds.poses(ds.select(split="train", objects=["mug"])).shape
    (3, 7)
    """

    root: Path
    info: dict
    frames: list[Frame]
    rounds: list[Round]

    @property
    def classes(self) -> list[str]:
        return list(self.info["classes"])

    @property
    def image_size(self) -> tuple[int, int]:
        """``(height, width)`` of every image."""
        h, w = self.info["image_size"]
        return int(h), int(w)

    @property
    def K(self) -> np.ndarray | None:
        cam = self.info.get("camera") or {}
        return None if cam.get("K") is None else np.asarray(cam["K"], dtype=np.float64)

    @property
    def camera_to_robot(self) -> np.ndarray | None:
        cam = self.info.get("camera") or {}
        return None if cam.get("camera_to_robot") is None else np.asarray(cam["camera_to_robot"], dtype=np.float64)

    def origin_pose(self, obj: str) -> np.ndarray | None:
        o = (self.info.get("objects") or {}).get(obj, {}).get("origin_pose")
        return None if o is None else np.asarray(o, dtype=np.float64)

    @property
    def has_kinematics(self) -> bool:
        """Whether the frames' gripper poses are a robot's (not an import's copy of the labels)."""
        return self.info.get("source") not in NO_KINEMATICS

    def hand_in_object(self, frame: Frame) -> np.ndarray | None:
        """Where the gripper holds the object in ``frame``: the gripper's position ``(3,)`` in the object's
        frame (m), ``(O ∘ label)^-1 ∘ E``, the same for every frame of a grasp; ``None`` without a robot's
        kinematics, a label or the origin pose."""
        O = self.origin_pose(frame.object)
        if not self.has_kinematics or frame.pose is None or O is None:
            return None
        return pose_compose(pose_inverse(pose_compose(O, frame.pose)), frame.ee_pose)[:3]

    def hand_points(self, obj: str) -> np.ndarray | None:
        """Points ``(N, 3)`` (m) on the robot's hand in the gripper's frame E as it held ``obj``
        (``hand/OBJECT.ply``); ``None`` where the dataset has none or no robot's kinematics. A file that is not
        a point cloud is a :class:`DatasetError` naming it."""
        path = self.root / HAND_DIR / f"{obj}.ply"
        if not self.has_kinematics or not path.is_file():
            return None
        return read_hand_points(path)

    def image_path(self, frame: Frame) -> Path:
        """The frame's image file, inside the dataset folder (else a :class:`DatasetError` naming the row)."""
        return inside(self.root, frame.image, f"{self.root / 'frames.csv'} (frame_id {frame.frame_id!r})")

    def select(self, split: str | Sequence[str] | None = None, objects: Sequence[str] | None = None) -> list[Frame]:
        """Frames of the given split(s) and object(s) (``None``: all), in file order."""
        splits = None if split is None else ({split} if isinstance(split, str) else set(split))
        objs = None if objects is None else set(objects)
        return [f for f in self.frames if (splits is None or f.split in splits) and (objs is None or f.object in objs)]

    @staticmethod
    def poses(frames: Sequence[Frame]) -> np.ndarray:
        """Labels ``(N, 7)`` of object frames; raises for a noclass frame."""
        missing = [f.frame_id for f in frames if f.pose is None]
        if missing:
            raise DatasetError(f"frames without a pose label (noclass?): {', '.join(missing[:5])}")
        return np.stack([f.pose for f in frames]) if frames else np.zeros((0, 7))

    @classmethod
    def load(cls, root: str | Path) -> Dataset:
        """Read a dataset folder; one clear :class:`DatasetError` if it cannot be read at all."""
        root = Path(root)
        if not root.is_dir():
            raise DatasetError(f"{root}: no such dataset folder")
        info = read_info(root / "dataset.json")
        rounds = read_rounds(root / "rounds.json")
        frames, problems = read_frames(root / "frames.csv", info["classes"])
        if problems:
            raise DatasetError(problems[0] + (f" (and {len(problems) - 1} more problems)" if len(problems) > 1 else ""))
        return cls(root=root, info=info, frames=frames, rounds=rounds)

    def save(self) -> None:
        """Write ``dataset.json``, ``rounds.json`` and ``frames.csv`` atomically (images are written by their maker)."""
        write_json(self.root / "dataset.json", self.info)
        write_json(self.root / "rounds.json", {"rounds": [r.to_json() for r in self.rounds]})
        write_frames_csv(self.root / "frames.csv", self.frames)


def new_info(
    classes: Sequence[str],
    image_size: tuple[int, int],
    K: np.ndarray | None,
    camera_to_robot: np.ndarray | None,
    origin_poses: dict[str, np.ndarray | None],
    source: str,
    **extra,
) -> dict:
    """The ``dataset.json`` document; ``classes[0]`` should be ``noclass`` when the dataset has one."""
    return {
        "format_version": FORMAT_VERSION,
        "source": source,
        "classes": list(classes),
        "image_size": [int(image_size[0]), int(image_size[1])],
        "camera": {
            "K": None if K is None else np.asarray(K).tolist(),
            "camera_to_robot": None if camera_to_robot is None else np.asarray(camera_to_robot).tolist(),
        },
        "objects": {o: {"origin_pose": None if p is None else np.asarray(p).tolist()} for o, p in origin_poses.items()},
        **extra,
    }


def write_frames_csv(path: Path, frames: Sequence[Frame]) -> None:
    write_text(path, frames_csv(frames))


def frames_csv(frames: Sequence[Frame]) -> str:
    """``frames.csv``'s text for ``frames``."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(FRAME_COLUMNS), lineterminator="\n")
    writer.writeheader()
    for f in frames:
        writer.writerow(f.row())
    return buf.getvalue()


def read_info(path: Path) -> dict:
    """``dataset.json``, checked to hold ``classes`` (names), ``image_size`` (two positive integers) and,
    where given, a camera model (``K`` 3x3, ``camera_to_robot`` a pose) and origin poses of the shapes
    their readers expect."""
    info = read_json_object(path, DatasetError)
    classes, size = info.get("classes"), info.get("image_size")
    if not (isinstance(classes, list) and classes and all(isinstance(c, str) for c in classes)):
        raise DatasetError(f"{path}: 'classes' must be a non-empty list of names, not {classes!r}")
    if not (isinstance(size, list) and len(size) == 2 and all(type(v) is int and v > 0 for v in size)):
        raise DatasetError(f"{path}: 'image_size' must be [height, width] in pixels, not {size!r}")
    camera, objects = info.get("camera") or {}, info.get("objects") or {}
    if (
        not isinstance(camera, dict)
        or not isinstance(objects, dict)
        or not all(isinstance(o, dict) for o in objects.values())
    ):
        raise DatasetError(f"{path}: 'camera' and 'objects' must be JSON objects")
    arrays = [("camera K", camera.get("K"), (3, 3)), ("camera_to_robot", camera.get("camera_to_robot"), (7,))]
    arrays += [(f"origin_pose of {o!r}", d.get("origin_pose"), (7,)) for o, d in objects.items()]
    for what, value, shape in arrays:
        if value is not None and not _finite_array(value, shape):
            raise DatasetError(f"{path}: {what} must be {'x'.join(map(str, shape))} finite numbers, not {value!r}")
    return info


def _finite_array(value, shape: tuple[int, ...]) -> bool:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return a.shape == shape and bool(np.isfinite(a).all())


def read_rounds(path: Path) -> list[Round]:
    """The rounds of ``rounds.json``; a :class:`DatasetError` naming the file for a malformed one."""
    entries = read_json_object(path, DatasetError).get("rounds", [])
    if not isinstance(entries, list):
        raise DatasetError(f"{path}: 'rounds' must be a list")
    try:
        return [Round.from_json(r) for r in entries]
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as e:
        raise DatasetError(f"{path}: malformed round ({type(e).__name__}: {e})") from None


def read_frames(path: Path, classes: Sequence[str]) -> tuple[list[Frame], list[str]]:
    """Parse ``frames.csv`` into frames; every row-level problem is named by file, line and column."""
    if not path.is_file():
        return [], [f"{path}: missing"]
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            return _parse_frames(path, csv.DictReader(fh), classes)
    except (UnicodeDecodeError, csv.Error) as e:
        return [], [f"{path}: not a readable CSV file ({e})"]


def _parse_frames(path: Path, reader: csv.DictReader, classes: Sequence[str]) -> tuple[list[Frame], list[str]]:
    header = reader.fieldnames or []
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        return [], [f"{path}: missing columns {', '.join(missing)}"]
    problems: list[str] = []
    frames: list[Frame] = []
    for line, row in enumerate(reader, start=2):
        row = {k: (v if isinstance(v, str) else "") for k, v in row.items() if k is not None}  # short rows: empty cells
        where = f"{path} line {line} (frame_id {row['frame_id']!r})"
        n_before = len(problems)
        ee = parse_pose(row, EE_COLUMNS, where, problems)
        label_cells = [row.get(c, "").strip() for c in POSE_COLUMNS]
        obj = row["object"].strip()
        pose = None
        if any(label_cells) or obj != NOCLASS:
            pose = parse_pose(row, POSE_COLUMNS, where, problems)
        try:
            class_id, rnd = int(row["class_id"]), int(row["round"])
            position, rotation = int(row.get("position_index") or -1), int(row.get("rotation_index") or -1)
            t = float(row.get("t") or 0.0)
        except ValueError:
            problems.append(f"{where}: class_id, round, position_index and rotation_index must be integers, t a number")
            continue
        for col in ("frame_id", "image"):  # both name files: the image, and per-frame outputs of the stages
            problem = path_problem(row[col])
            if problem:
                problems.append(
                    f"{where}: column {col} {row[col]!r} {problem}; a dataset names files inside its folder"
                )
        if obj not in classes:
            problems.append(f"{where}: object {obj!r} is not one of the classes {list(classes)} of dataset.json")
        elif classes.index(obj) != class_id:
            problems.append(f"{where}: class_id {class_id} but {obj!r} is class {classes.index(obj)} in dataset.json")
        if row["split"] not in SPLITS:
            problems.append(f"{where}: split {row['split']!r} is not one of {', '.join(SPLITS)}")
        if len(problems) > n_before or ee is None:
            continue
        frames.append(
            Frame(
                frame_id=row["frame_id"],
                image=row["image"],
                object=obj,
                class_id=class_id,
                round=rnd,
                environment=row["environment"],
                split=row["split"],
                ee_pose=ee,
                pose=pose,
                position_index=position,
                rotation_index=rotation,
                t=t,
            )
        )
    return frames, problems


def read_hand_points(path: Path) -> np.ndarray:
    """The ``(N, 3)`` points of a PLY point cloud or mesh (its vertices); a :class:`DatasetError` names a file
    that is not one."""
    import trimesh

    try:
        points = np.asarray(trimesh.load(path, file_type="ply", process=False).vertices, np.float64)
    except Exception as e:  # noqa: BLE001  (trimesh's PLY parser raises many kinds)
        raise DatasetError(f"{path}: not a readable PLY point cloud of the robot's hand ({type(e).__name__})") from None
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 or not np.isfinite(points).all():
        raise DatasetError(f"{path}: the robot's hand holds no finite 3-D points")
    return points


def write_hand_points(root: Path, obj: str, points: np.ndarray) -> Path:
    """Write ``root/hand/OBJECT.ply`` (:meth:`Dataset.hand_points`), atomically."""
    import trimesh

    data = trimesh.PointCloud(np.asarray(points, np.float64)).export(file_type="ply")
    return atomic_write(root / HAND_DIR / f"{obj}.ply", lambda p: p.write_bytes(data))


def read_image_checked(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """Read an RGB image ``(H, W, 3)`` uint8; a missing, corrupt or wrongly sized file raises a
    :class:`DatasetError` naming it.

    Pillow's full decode catches truncated files that OpenCV would return half-grey.
    """
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise DatasetError(f"{path}: image file is missing")
    try:
        with Image.open(path) as im:
            im.load()
            arr = np.asarray(im.convert("RGB"))
    except (OSError, UnidentifiedImageError, Image.DecompressionBombError, SyntaxError, ValueError) as e:
        raise DatasetError(f"{path}: image cannot be read ({e})") from None
    if size is not None and arr.shape[:2] != tuple(size):
        raise DatasetError(f"{path}: image is {arr.shape[0]}x{arr.shape[1]}, the dataset says {size[0]}x{size[1]}")
    return arr
