"""Point splatting with a z-buffer (numpy): the model seen by a camera, for depth tests and pictures."""

from __future__ import annotations

import numpy as np

from mfpose.model.carve import View


def depth_map(points: np.ndarray, K: np.ndarray, pose: np.ndarray, size: tuple[int, int], splat: int = 3) -> np.ndarray:
    """``(H, W)`` nearest depth (m; ``inf`` where nothing) of ``points`` (N, 3) seen from ``pose`` (7,);
    each point covers ``splat`` x ``splat`` pixels, so a surface sampled coarser than a pixel has no holes."""
    import cv2

    view = View(K, pose, np.zeros(size, bool))
    u, v, z, inside = view.project(points)
    depth = np.full(size, np.inf, np.float32)
    np.minimum.at(depth, (v[inside], u[inside]), z[inside].astype(np.float32))
    if splat > 1:
        finite = np.where(np.isfinite(depth), depth, 1e9).astype(np.float32)
        finite = cv2.erode(finite, np.ones((splat, splat), np.uint8))  # erosion of depth = the nearest neighbour
        depth = np.where(finite < 1e8, finite, np.inf).astype(np.float32)
    return depth


def pixel_silhouette(u: np.ndarray, v: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(H, W)`` uint8: 1 at the integer pixels ``(u, v)`` (N,) inside ``size``, gaps of up to two pixels closed."""
    import cv2

    sil = np.zeros(size, np.uint8)
    sil[v, u] = 1
    return cv2.morphologyEx(sil, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))


def visible(
    points: np.ndarray, normals: np.ndarray, K: np.ndarray, pose: np.ndarray, depth: np.ndarray, tolerance: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(u, v, seen)`` of ``points`` (N, 3) with outward ``normals`` (N, 3) seen from ``pose`` (7,): their
    pixel (clipped to the image) and whether they are inside it, face the camera and lie no more than
    ``tolerance`` (m) behind the surface's ``depth`` map (H, W) there (:func:`depth_map`)."""
    from mfpose.geometry import quat_to_matrix

    u, v, z, inside = View(K, pose, np.zeros(depth.shape, bool)).project(points)
    u, v = np.clip(u, 0, depth.shape[1] - 1), np.clip(v, 0, depth.shape[0] - 1)
    R = quat_to_matrix(pose[3:])
    facing = np.einsum("ij,ij->i", normals @ R.T, points @ R.T + pose[:3]) < 0
    return u, v, inside & facing & (z <= depth[v, u] + tolerance)


def render_points(
    points: np.ndarray,
    colours: np.ndarray,
    K: np.ndarray,
    pose: np.ndarray,
    size: tuple[int, int],
    background: tuple[int, int, int] = (255, 255, 255),
    splat: int = 2,
) -> np.ndarray:
    """``(H, W, 3)`` uint8 picture of coloured ``points`` (N, 3) / ``colours`` (N, 3) uint8, nearest first."""
    view = View(K, pose, np.zeros(size, bool))
    u, v, z, inside = view.project(points)
    u, v, z, c = u[inside], v[inside], z[inside], colours[inside]
    offsets = [(du, dv) for du in range(splat) for dv in range(splat)]
    u = np.concatenate([np.clip(u + du, 0, size[1] - 1) for du, _ in offsets])
    v = np.concatenate([np.clip(v + dv, 0, size[0] - 1) for _, dv in offsets])
    z, c = np.tile(z, len(offsets)), np.tile(c, (len(offsets), 1))
    order = np.argsort(-z, kind="stable")  # far to near: the nearest point is written last and stays
    image = np.empty((*size, 3), np.uint8)
    image[:] = background
    image[v[order], u[order]] = c[order]
    return image
