"""Do the model's surface points look the same in a frame, at a pose, as in the posed training views that saw
them? (``RefineConfig.pick = "features"``.) An outline cannot tell some turns apart; the image's features can.

:class:`ViewAgreement` projects a sample of the model's surface points at a candidate pose into the frame and,
at their known poses, into the ``nearest`` training views (:class:`~mfpose.model.view_features.ViewFeatures`)
whose turn is nearest the candidate's. It keeps the points that face each camera and are nearest it in their
feature cell (a z-buffer at the features' stride, 8 pixels, within the cell's width in depth), and, in the
frame, those in its mask; the agreement
is the mean cosine of the frozen base's features, frame against view, over every point both see. At the true
pose each point falls on the same part of the object in both images; at a wrong turn with the same outline it
does not.

Conventions: poses ``(7,)`` object in the OpenCV camera ``[x, y, z, qx, qy, qz, qw]``; ``K`` (3, 3); masks
``(H, W)`` bool; pixel ``i`` spans ``[i, i + 1)``, feature cell ``j`` the pixels ``[8j, 8j + 8)``.
"""

from __future__ import annotations

import numpy as np

from mfpose.geometry import quat_multiply, quat_to_matrix, rotation_error_deg, rotvec_to_quat
from mfpose.model.view_features import STRIDE, ViewFeatures
from mfpose.refine.render_compare import bilinear

MIN_SHARED_POINTS = 20


def seen_points(
    points: np.ndarray, normals: np.ndarray, pose: np.ndarray, K: np.ndarray, cells: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Which of ``points`` (N, 3) (object frame, outward ``normals`` (N, 3)) a camera at ``pose`` sees: facing it,
    on the ``cells`` (h, w) grid of stride 8, and no further behind the nearest such point in their cell than the
    cell is wide there (a face turned up to 45 degrees from the camera counts across the whole cell).
    Returns ``(seen (N,) bool, uv (N, 2) pixels)``.

    >>> points = np.array([[0, 0, -0.01], [0, 0, 0.01], [0.001, 0, -0.2]])
    >>> normals = np.array([[0, 0, -1.0], [0, 0, 1], [0, 0, -1]])
    >>> seen, uv = seen_points(points, normals, np.array([0, 0, 1.0, 0, 0, 0, 1]), np.diag([100.0, 100, 1]), (4, 4))
    >>> seen.tolist()  # the far side faces away; the near side is behind a point in front of it, in its cell
    [False, False, True]
    """
    R = quat_to_matrix(np.asarray(pose[3:], np.float64))
    cam = points @ R.T + np.asarray(pose[:3], np.float64)
    z = np.maximum(cam[:, 2], 1e-4)
    uv = np.stack([cam[:, 0] / z * K[0, 0] + K[0, 2], cam[:, 1] / z * K[1, 1] + K[1, 2]], 1)
    ci, cj = np.floor(uv[:, 1] / STRIDE).astype(int), np.floor(uv[:, 0] / STRIDE).astype(int)
    inside = (ci >= 0) & (ci < cells[0]) & (cj >= 0) & (cj < cells[1]) & (cam[:, 2] > 0)
    candidates = inside & (np.einsum("ij,ij->i", normals @ R.T, cam) < 0)
    cell = np.where(candidates, ci * cells[1] + cj, 0)
    nearest = np.full(cells[0] * cells[1], np.inf)
    np.minimum.at(nearest, cell[candidates], cam[candidates, 2])
    width = STRIDE * nearest[cell] / K[0, 0]  # the cell's width (m) at the depth of its nearest point
    return candidates & (cam[:, 2] <= nearest[cell] + width), uv


class ViewAgreement:
    """The agreement of a frame at a pose with the training views, for one sample of surface ``points`` (N, 3)
    and ``normals``: ``ViewAgreement(views, points, normals)(pose, K, frame, mask)``; ``frame`` is the frame's
    feature map (:meth:`ViewFeatures.describe`)."""

    def __init__(self, views: ViewFeatures, points: np.ndarray, normals: np.ndarray, nearest: int = 3):
        self.views, self.points, self.normals, self.nearest = views, points, normals, nearest
        self._seen: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # view -> its seen points and their features

    def __call__(self, pose: np.ndarray, K: np.ndarray, frame: np.ndarray, mask: np.ndarray) -> float:
        """Mean cosine in [-1, 1] over the points the frame (in ``mask``) and each of the ``nearest`` views see;
        -1 where none shares ``MIN_SHARED_POINTS``."""
        views = self.views
        if not len(views.poses):
            return -1.0
        seen, uv = seen_points(self.points, self.normals, pose, K, frame.shape[:2])
        h, w = mask.shape
        seen &= mask[np.clip(uv[:, 1].astype(int), 0, h - 1), np.clip(uv[:, 0].astype(int), 0, w - 1)]
        turns = rotation_error_deg(views.poses[:, 3:], np.broadcast_to(pose[3:], (len(views.poses), 4)))
        total, count = 0.0, 0
        for i in np.argsort(turns)[: self.nearest]:
            view_seen, view_features = self._view(int(i))
            shared = seen & view_seen
            if shared.sum() < MIN_SHARED_POINTS:
                continue
            here = bilinear(frame, uv[shared, 0] / STRIDE, uv[shared, 1] / STRIDE)
            total += float(np.einsum("ij,ij->", here, view_features[shared]))
            count += int(shared.sum())
        return total / count if count else -1.0

    def search(
        self, pose: np.ndarray, K: np.ndarray, frame: np.ndarray, mask: np.ndarray, step_deg: float
    ) -> np.ndarray:
        """``pose`` turned about the object's origin to where the features agree best near it, by a pattern
        search: turned by ``step_deg`` either way about each camera axis, the best of the six replaces it while it
        agrees more, then the step halves, down to the last of at least one degree. The position stays (the
        features do not pin the depth; the outline does). Never agrees less than ``pose``."""
        best, bar = np.asarray(pose, np.float64), self(pose, K, frame, mask)
        step = np.radians(step_deg)
        while np.degrees(step) >= 1.0 - 1e-9:
            turns = [rotvec_to_quat(sign * step * axis) for axis in np.eye(3) for sign in (-1.0, 1.0)]
            better = True
            while better:
                tries = [np.concatenate([best[:3], quat_multiply(turn, best[3:])]) for turn in turns]
                scores = [self(t, K, frame, mask) for t in tries]
                j = int(np.argmax(scores))
                better = scores[j] > bar
                if better:
                    best, bar = tries[j], scores[j]
            step /= 2
        return best

    def _view(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """View ``i``'s seen points (on its stored cells) and their features there, ``(N,)`` and ``(N, C)``."""
        if i not in self._seen:
            views = self.views
            x0, y0, w, h = views.boxes[i]
            seen, uv = seen_points(self.points, self.normals, views.poses[i], views.K[i], tuple(views.image_cells[i]))
            u, v = uv[:, 0] / STRIDE - x0, uv[:, 1] / STRIDE - y0
            seen &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
            window = views.windows[i].astype(np.float32)
            features = np.zeros((len(self.points), window.shape[-1]), np.float32)
            features[seen] = bilinear(window, u[seen], v[seen])
            self._seen[i] = (seen, features)
        return self._seen[i]


__all__ = ["ViewAgreement", "seen_points"]
