"""Contact sheets of a dataset: thumbnails with each label's pose axes drawn through the camera model."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mfpose.data.dataset import Dataset, Frame, read_image_checked
from mfpose.geometry import pose_compose, pose_inverse, project_points, quat_rotate
from mfpose.io import write_image

AXIS_COLORS = ((230, 40, 40), (40, 200, 40), (50, 90, 255))  # x red, y green, z blue


def origin_in_camera(ds: Dataset, obj: str) -> np.ndarray | None:
    """The pose ``(7,)`` ``inverse(camera_to_robot) ∘ O`` of ``obj``'s origin in the OpenCV camera frame, which
    takes its labels into the camera; ``None`` when the dataset lacks the camera's pose or the origin pose."""
    O, cam = ds.origin_pose(obj), ds.camera_to_robot
    return None if O is None or cam is None else pose_compose(pose_inverse(cam), O)


def labels_to_camera(ds: Dataset, frames: list[Frame]) -> np.ndarray | None:
    """``(N, 7)``: per frame its object's :func:`origin_in_camera`, which takes the frame's label into the camera;
    None when the dataset lacks the camera or an origin pose."""
    origins = {obj: origin_in_camera(ds, obj) for obj in {f.object for f in frames}}
    if any(o is None for o in origins.values()):
        return None
    return np.stack([origins[f.object] for f in frames]) if frames else np.zeros((0, 7))


def label_in_camera(ds: Dataset, frame: Frame) -> np.ndarray | None:
    """The object's pose ``(7,)`` in the OpenCV camera frame: ``inverse(camera_to_robot) ∘ O ∘ label``.

    ``None`` when the frame has no label or the dataset lacks the camera model or the origin pose.
    """
    origin = origin_in_camera(ds, frame.object)
    if frame.pose is None or origin is None or ds.K is None:
        return None
    return pose_compose(origin, frame.pose)


def draw_axes(
    image: np.ndarray, pose_cam: np.ndarray, K: np.ndarray, length: float = 0.05, thickness: int = 2
) -> np.ndarray:
    """Draw the x/y/z axes (red/green/blue, ``length`` metres) of a camera-frame pose on an RGB image."""
    import cv2

    out = image.copy()
    ends = np.concatenate(
        [pose_cam[None, :3], pose_cam[:3] + quat_rotate(np.broadcast_to(pose_cam[3:], (3, 4)), length * np.eye(3))]
    )
    if np.any(ends[:, 2] <= 1e-3):
        return out  # behind the camera
    px = np.round(project_points(ends, K)).astype(int)
    for i, color in enumerate(AXIS_COLORS):
        cv2.line(out, tuple(px[0]), tuple(px[i + 1]), color, thickness, cv2.LINE_AA)
    return out


def pick_frames(ds: Dataset, n: int, seed: int = 0) -> list[Frame]:
    """``n`` frames spread over every (object, round), so each object and environment shows."""
    groups: dict[tuple[str, int], list[Frame]] = {}
    for f in ds.frames:
        groups.setdefault((f.object, f.round), []).append(f)
    rng = np.random.default_rng(seed)
    keys = sorted(groups, key=lambda k: (ds.classes.index(k[0]) if k[0] in ds.classes else 0, k[1]))
    per = max(1, n // max(1, len(keys)))
    chosen = []
    for k in keys:
        g = groups[k]
        chosen += [g[i] for i in sorted(rng.choice(len(g), size=min(per, len(g)), replace=False))]
    return chosen[:n] if len(chosen) >= n else chosen


def contact_sheet(ds: Dataset, frames: list[Frame], columns: int = 8, thumb_width: int = 214) -> np.ndarray:
    """One RGB image ``(rows*h, columns*w, 3)``: a captioned thumbnail per frame with its pose axes."""
    import cv2

    h, w = ds.image_size
    th = int(round(h * thumb_width / w))
    rows = max(1, -(-len(frames) // columns))
    sheet = np.full((rows * (th + 16), columns * thumb_width, 3), 255, np.uint8)
    for i, f in enumerate(frames):
        img = read_image_checked(ds.image_path(f), ds.image_size)
        pose = label_in_camera(ds, f)
        if pose is not None:
            img = draw_axes(img, pose, ds.K, thickness=max(1, w // 200))
        thumb = cv2.resize(img, (thumb_width, th), interpolation=cv2.INTER_AREA)
        r, c = divmod(i, columns)
        y, x = r * (th + 16), c * thumb_width
        sheet[y + 16 : y + 16 + th, x : x + thumb_width] = thumb
        caption = f"{f.object} r{f.round} {f.environment} {f.split}"
        cv2.putText(sheet, caption, (x + 2, y + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (0, 0, 0), 1, cv2.LINE_AA)
    return sheet


def write_contact_sheet(ds: Dataset, out: Path, n: int = 48, columns: int = 8, seed: int = 0) -> Path:
    """Write a contact sheet of ``n`` frames spread over the dataset to ``out`` (PNG or JPEG)."""
    return write_image(out, contact_sheet(ds, pick_frames(ds, n, seed), columns))
