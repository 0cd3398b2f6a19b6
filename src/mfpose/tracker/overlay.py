"""Overlays of tracked frames: the mask tinted, the pose's axes drawn through the dataset's camera model
(and the object model's outline at that pose, with refinement), the confidence (or LOST) written in
the corner; saved as images in a folder or as an mp4 video."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mfpose.data.contact_sheet import draw_axes
from mfpose.data.paths import inside
from mfpose.geometry import pose_compose, pose_inverse
from mfpose.io import write_image

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")
MASK_TINT = (255, 0, 200)
OUTLINE = (60, 255, 60)  # the refined model's outline


@dataclass
class CameraModel:
    """``K`` (3x3) for images of ``image_size`` (H, W), ``camera_to_robot`` (7,), each object's origin O (7,)
    and, where the robot knows it, its hand's shape as it holds each object (points ``(N, 3)`` in E's frame)."""

    K: np.ndarray
    image_size: tuple[int, int]
    camera_to_robot: np.ndarray
    origins: dict[str, np.ndarray]
    hands: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def from_dataset(cls, ds) -> CameraModel | None:
        """The camera model in ``dataset.json`` (and ``hand/``); ``None`` when it lacks ``K``, ``camera_to_robot``
        or every origin."""
        origins = {c: ds.origin_pose(c) for c in ds.classes}
        origins = {c: o for c, o in origins.items() if o is not None}
        if ds.K is None or ds.camera_to_robot is None or not origins:
            return None
        hands = {c: ds.hand_points(c) for c in origins}
        return cls(ds.K, ds.image_size, ds.camera_to_robot, origins, {c: h for c, h in hands.items() if h is not None})

    def hand_depth(self, ee_pose: np.ndarray, object_name: str, h: int, w: int) -> np.ndarray | None:
        """``(h, w)`` depth map (m, inf where none) of the robot's hand holding ``object_name`` with the
        gripper at ``ee_pose`` (E, robot frame); ``None`` where the hand's shape is not known."""
        from mfpose.model.render import depth_map

        points = self.hands.get(object_name)
        if points is None:
            return None
        return depth_map(points, self.K_for(h, w), pose_compose(pose_inverse(self.camera_to_robot), ee_pose), (h, w))

    def in_camera(self, pose: np.ndarray, object_name: str | None = None) -> np.ndarray | None:
        """A label pose ``(7,)`` as the object's pose in the OpenCV camera frame:
        ``inverse(camera_to_robot) ∘ O ∘ pose``."""
        O = self.origins.get(object_name) if object_name else next(iter(self.origins.values()))
        return None if O is None else pose_compose(pose_compose(pose_inverse(self.camera_to_robot), O), pose)

    def to_label(self, pose_cam: np.ndarray, object_name: str | None = None) -> np.ndarray | None:
        """The inverse of :meth:`in_camera`: a camera-frame pose ``(7,)`` as a label pose."""
        O = self.origins.get(object_name) if object_name else next(iter(self.origins.values()))
        if O is None:
            return None
        return pose_compose(pose_inverse(pose_compose(pose_inverse(self.camera_to_robot), O)), pose_cam)

    def K_for(self, h: int, w: int) -> np.ndarray:
        """The intrinsics for the same camera at ``h`` x ``w`` pixels."""
        return np.diag([w / self.image_size[1], h / self.image_size[0], 1.0]) @ self.K


def draw_estimate(
    image: np.ndarray,
    estimate,
    camera: CameraModel | None = None,
    object_name: str | None = None,
    caption: str = "",
    model=None,
    line: int = 0,
) -> np.ndarray:
    """RGB ``(H, W, 3)``: ``image`` with the estimate's mask tinted, its pose axes (not when lost), the
    outline of the object ``model`` (an :class:`~mfpose.model.ObjectModel`) at its pose, and a caption
    on text line ``line`` (several objects on one frame: one line each)."""
    import cv2

    out = image.copy()
    if estimate.mask is not None and estimate.mask.any():
        out[estimate.mask] = (0.5 * out[estimate.mask] + 0.5 * np.array(MASK_TINT)).astype(np.uint8)
    h, w = out.shape[:2]
    if camera is not None and not estimate.lost:
        pose_cam = camera.in_camera(estimate.pose, object_name)
        if pose_cam is not None:
            if model is not None:
                draw_outline(out, model, pose_cam, camera.K_for(h, w))
            out = draw_axes(out, pose_cam, camera.K_for(h, w), thickness=max(1, w // 200))
    text = ("LOST" if estimate.lost else f"conf {estimate.confidence:.2f}") + (f"  {caption}" if caption else "")
    scale = max(0.25, w / 900)
    cv2.putText(
        out,
        text,
        (4, int(14 * (line + 1) * scale / 0.4)),
        cv2.FONT_HERSHEY_SIMPLEX,
        scale,
        (255, 60, 60) if estimate.lost else (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return out


def draw_outline(image: np.ndarray, model, pose_cam: np.ndarray, K: np.ndarray, colour=OUTLINE) -> np.ndarray:
    """Draw (in place) the outline of ``model``'s silhouette at the camera-frame pose ``pose_cam``."""
    import cv2

    from mfpose.model.render import depth_map

    silhouette = np.isfinite(depth_map(model.vertices, K, pose_cam, image.shape[:2])).astype(np.uint8)
    contours, _ = cv2.findContours(silhouette, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(image, contours, -1, colour, 1, cv2.LINE_AA)
    return image


class OverlayWriter:
    """Writes overlays to a video (``.mp4`` etc., OpenCV's ``mp4v``) or as ``NAME.jpg`` into a folder.

    The video is written beside its target and moved onto it on ``close()``: no half-written file.
    Its codecs store even sizes only, so an odd width or height gets one black column or row (rather
    than losing one of the image's).
    """

    def __init__(self, target: Path | str, fps: float = 10.0):
        self.target, self.fps = Path(target), fps
        self.video = self.target.suffix.lower() in VIDEO_SUFFIXES
        self._writer, self._tmp, self.count = None, None, 0
        if not self.video:
            self.target.mkdir(parents=True, exist_ok=True)

    def write(self, name: str, image: np.ndarray) -> None:
        if not self.video:
            write_image(inside(self.target, f"{Path(name).stem}.jpg", f"frame {name!r}"), image)
        else:
            import cv2

            if self._writer is None:
                self.target.parent.mkdir(parents=True, exist_ok=True)
                self._tmp = self.target.with_name(f".{self.target.name}.tmp{self.target.suffix}")
                self._size = (image.shape[1], image.shape[0])
                even = (self._size[0] + self._size[0] % 2, self._size[1] + self._size[1] % 2)
                self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, even)
                if not self._writer.isOpened():
                    raise OSError(f"{self.target}: OpenCV cannot write this video (codec mp4v)")
            if (image.shape[1], image.shape[0]) != self._size:
                image = cv2.resize(image, self._size)
            w, h = self._size
            image = cv2.copyMakeBorder(image, 0, h % 2, 0, w % 2, cv2.BORDER_CONSTANT, value=(0, 0, 0))
            self._writer.write(np.ascontiguousarray(image[..., ::-1]))
        self.count += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            os.replace(self._tmp, self.target)
            self._writer = None

    def __enter__(self) -> OverlayWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
