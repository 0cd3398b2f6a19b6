"""Image streams for the tracker: a folder of images, a video file, a camera, or a dataset split.

``open_source(spec)`` reads ``spec`` as

- a live camera: ``opencv:INDEX`` (or just the index, ``0``) or ``realsense[:SERIAL]``
  (:mod:`mfpose.robot.adapters.cameras`: frames that do not come are counted as dropped, the device is
  reopened, and the stream ends with a sentence when it stays dead), or ``robot``: the camera of the ``robot``
  given; with a ``robot`` (:class:`mfpose.robot.interface.Robot`: only its ``ee_pose()`` is used) each live frame
  carries the gripper's pose read just after the image, and one grasp (the robot holds the object throughout),
- a dataset folder (it has ``dataset.json``): its ``split`` (default ``test2``), or ``DATASET:SPLIT``;
  its frames carry their labels, so the tracker can report its accuracy,
- a folder of images, in natural name order (``frame2`` before ``frame10``),
- a video file (anything OpenCV's ``VideoCapture`` reads).

Each yields :class:`SourceFrame` s with RGB ``(H, W, 3)`` uint8 images. A frame that cannot be read
(missing, corrupt) comes with ``image=None`` and ``error`` naming it, so the caller reports and skips it.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mfpose.data.dataset import NOCLASS, SPLITS, Dataset, DatasetError, read_image_checked

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
LIVE_GRASP = "live"  # a live robot's frames: one grasp, the object held throughout
ROBOT_CAMERA = "robot"  # SOURCE: the camera of the robot given


class SourceError(ValueError):
    """A source that cannot be opened; the message names it."""


@dataclass
class SourceFrame:
    """One frame of a stream; ``truth`` (the label ``(7,)``) and ``object`` only from a dataset split; ``ee_pose``
    (the gripper's pose ``(7,)`` in the robot's frame) and ``grasp`` (a dataset's round, ``object-rROUND``; a live
    robot's ``LIVE_GRASP``) from a dataset split or a live camera with a robot; ``stamp`` (seconds, increasing) only
    from a live camera."""

    index: int
    name: str
    image: np.ndarray | None
    error: str | None = None
    truth: np.ndarray | None = None
    object: str | None = None
    stamp: float | None = None
    ee_pose: np.ndarray | None = None
    grasp: str | None = None


class FolderSource:
    def __init__(self, folder: Path):
        self.folder = Path(folder)
        # broken links are listed too: they are frames that went missing, reported when read
        self.paths = sorted((p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=_natural)
        if not self.paths:
            raise SourceError(f"{self.folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
        self.fps, self.dataset = None, None

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[SourceFrame]:
        for i, p in enumerate(self.paths):
            try:
                yield SourceFrame(i, p.name, read_image_checked(p))
            except DatasetError as e:
                yield SourceFrame(i, p.name, None, str(e))


class VideoSource:
    """A video file, read with OpenCV until it ends."""

    def __init__(self, what: Path):
        import cv2

        self.what = what
        self.capture = cv2.VideoCapture(str(what))
        if not self.capture.isOpened():
            raise SourceError(f"{what}: video cannot be opened by OpenCV")
        fps = self.capture.get(cv2.CAP_PROP_FPS)
        self.fps = fps if fps and fps > 0 else None
        n = int(self.capture.get(cv2.CAP_PROP_FRAME_COUNT))
        self.n, self.dataset = (n if n > 0 else None), None

    def __len__(self) -> int:
        return self.n or 0

    def __iter__(self) -> Iterator[SourceFrame]:
        import cv2

        i = 0
        try:
            while True:
                ok, bgr = self.capture.read()
                if not ok:
                    return
                yield SourceFrame(i, f"frame_{i:06d}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                i += 1
        finally:
            self.capture.release()


class CameraSource:
    """A live camera (:class:`mfpose.robot.interface.Camera`) until it gives up or the caller stops;
    ``stats()`` counts dropped frames and reconnects, and says why the stream ended. With ``robot`` each frame
    carries its ``ee_pose()`` read just after the image (a robot moving while it is grabbed puts it a little
    ahead) and the grasp ``LIVE_GRASP``; the source closes the robot with the camera."""

    def __init__(self, camera, spec: str, robot=None):
        self.camera, self.spec, self.fps, self.dataset, self.ended = camera, spec, None, None, None
        self.robot = robot

    def __len__(self) -> int:
        return 0

    def __iter__(self) -> Iterator[SourceFrame]:
        from mfpose.robot import RobotError

        i = 0
        try:
            while True:
                try:
                    shot = self.camera.grab()
                    ee_pose = None if self.robot is None else np.asarray(self.robot.ee_pose(), np.float64)
                except RobotError as e:
                    self.ended = str(e)
                    return
                grasp = None if self.robot is None else LIVE_GRASP
                yield SourceFrame(
                    i, f"frame_{i:06d}", shot.image, stamp=float(shot.stamp), ee_pose=ee_pose, grasp=grasp
                )
                i += 1
        finally:
            self.camera.close()
            if self.robot is not None:
                self.robot.close()

    def stats(self) -> dict:
        return {
            "source": self.spec,
            "dropped": int(getattr(self.camera, "dropped", 0)),
            "reconnects": int(getattr(self.camera, "reconnects", 0)),
            "ended": self.ended,
        }


def open_camera_source(spec: str, robot=None) -> CameraSource:
    """``opencv:INDEX`` / ``INDEX`` / ``realsense[:SERIAL]`` / ``robot`` (``robot``'s own camera) as a
    :class:`CameraSource` (with ``robot``'s gripper poses, when one is given)."""
    from mfpose.robot import RobotError
    from mfpose.robot.adapters.cameras import open_camera

    if spec == ROBOT_CAMERA:
        camera = getattr(robot, "camera", None)
        if camera is None:
            raise SourceError(
                "SOURCE robot is the camera of --robot: give --robot"
                if robot is None
                else "SOURCE robot is the camera of --robot, and it has none of its own: name a camera as SOURCE"
            )
        return CameraSource(camera, spec, robot)
    try:
        return CameraSource(open_camera(f"opencv:{spec}" if spec.isdigit() else spec), spec, robot)
    except RobotError as e:
        raise SourceError(str(e)) from None


class DatasetSource:
    """The frames of one split of a dataset, in file order, with labels; ``objects`` selects (default all)."""

    def __init__(self, dataset: Dataset, split: str, objects: Sequence[str] | None = None):
        if split not in SPLITS:
            raise SourceError(f"{dataset.root}: split {split!r} is not one of {', '.join(SPLITS)}")
        self.dataset, self.split, self.fps = dataset, split, None
        self.frames = dataset.select(split=split, objects=objects)
        if not self.frames:
            which = "" if objects is None else f" of {', '.join(objects)}"
            raise SourceError(f"{dataset.root}: the {split} split has no frames{which}")

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[SourceFrame]:
        for i, f in enumerate(self.frames):
            truth = None if f.object == NOCLASS else f.pose
            try:
                image, error = read_image_checked(self.dataset.image_path(f), self.dataset.image_size), None
            except DatasetError as e:
                image, error = None, str(e)
            yield SourceFrame(
                i, f.frame_id, image, error, truth, f.object, ee_pose=f.ee_pose, grasp=f"{f.object}-r{f.round}"
            )


def open_source(spec: str | Path, split: str | None = None, objects: Sequence[str] | None = None, robot=None):
    """The stream named by ``spec`` (see the module docstring); a :class:`SourceError` if there is none, or if
    a ``robot`` (whose gripper poses go with live frames) comes with a stream that is not a live camera."""
    text = str(spec)
    if text.isdigit() or text == ROBOT_CAMERA or text.split(":")[0] in ("opencv", "realsense"):
        return open_camera_source(text, robot)
    if robot is not None:
        raise SourceError(
            f"{text}: a robot's gripper poses go with a live camera's frames (a dataset split has its own): "
            "give a camera as SOURCE, or no --robot"
        )
    path = Path(text)
    head, _, tail = text.rpartition(":")
    if not path.exists() and head and (Path(head) / "dataset.json").is_file():
        path, split = Path(head), tail
    if (path / "dataset.json").is_file():
        try:
            return DatasetSource(Dataset.load(path), split or "test2", objects)
        except DatasetError as e:
            raise SourceError(str(e)) from None
    if path.is_dir():
        return FolderSource(path)
    if path.is_file():
        return VideoSource(path)
    raise SourceError(f"{text}: no such folder, video file, dataset or camera index")


def _natural(path: Path) -> list:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]
