"""A visual hull by voting: each voxel keeps the share of the views that see it whose mask covers it.

Conventions: points are ``(N, 3)`` metres in the object's frame; a view's ``pose`` ``(7,)`` is the
object's pose in the OpenCV camera frame (``x`` right, ``y`` down, ``z`` forward), ``K`` ``(3, 3)`` its
intrinsics and ``mask`` ``(H, W)`` bool the object's pixels. Intersecting the masks (the classic hull)
loses the object wherever one mask misses it; voting keeps a voxel that most views agree on, so a few
bad masks, and the gripper (elsewhere on the object in each grasp), are carved away. But a robot's hand hides
the same part of the object in every view of a grasp, so a strict vote over all views carves what it hides
too; a voxel that the views of one grasp keep is kept where the others only disagree a little (``grasp_vote``).
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from functools import partial

import cv2
import numpy as np

from mfpose.geometry import quat_to_matrix


@dataclass
class View:
    """One posed, masked image: ``K`` (3, 3), ``pose`` (7,) object in camera, ``mask`` (H, W) bool,
    ``image`` (H, W, 3) uint8 or ``None``, the ``grasp`` it was taken in (a collection's round: the views
    of one grasp share the hand's place on the object; ``None``: all one) and that place, ``hand``."""

    K: np.ndarray
    pose: np.ndarray
    mask: np.ndarray
    image: np.ndarray | None = None
    grasp: Hashable | None = None
    hand: np.ndarray | None = None  # (3,) where the gripper holds the object in this view, object frame (m)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(u, v, z, inside)`` of ``points`` (N, 3): integer pixel column and row, depth (m), and whether
        the point lies in front of the camera and inside the image."""
        cam = points @ quat_to_matrix(self.pose[3:]).T + self.pose[:3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = cam @ self.K.T
            u = np.floor(uv[:, 0] / z).astype(np.int64, copy=False)
            v = np.floor(uv[:, 1] / z).astype(np.int64, copy=False)
        h, w = self.mask.shape
        inside = (z > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        return u, v, z, inside


@dataclass
class VoxelGrid:
    """An axis-aligned grid of ``shape`` (nx, ny, nz) cubes of side ``voxel`` (m); the first centre is at
    ``origin`` (3,)."""

    origin: np.ndarray
    voxel: float
    shape: tuple[int, int, int]

    @classmethod
    def around(cls, low: np.ndarray, high: np.ndarray, voxel: float) -> VoxelGrid:
        """The grid of side ``voxel`` covering the box ``[low, high]``."""
        shape = tuple(int(n) for n in np.maximum(np.ceil((np.asarray(high) - low) / voxel), 1))
        return cls(np.asarray(low, dtype=np.float64) + voxel / 2, float(voxel), shape)

    def centres(self) -> np.ndarray:
        """``(nx * ny * nz, 3)`` voxel centres, C order (x slowest)."""
        axes = [self.origin[i] + self.voxel * np.arange(n) for i, n in enumerate(self.shape)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def direction_weights(views: list[View], kernel_deg: float) -> np.ndarray:
    """``(V,)`` weights of the views: 1 over the number of views looking at the object from within about
    ``kernel_deg`` of each one's direction (a kernel on the camera's direction in the object's frame,
    ``exp(-(1 - cos a) / (1 - cos kernel_deg))``); all 1 for ``kernel_deg`` 0.

    A robot turning an object in its gripper sees some sides hundreds of times and others in a few views;
    weighted so, the few that bound the object across the common line of sight are not outvoted.

    >>> front = View(np.eye(3), np.array([0, 0, 1.0, 0, 0, 0, 1]), np.ones((2, 2), bool))
    >>> side = View(np.eye(3), np.array([0, 0, 1.0, 0, np.sin(np.pi / 4), 0, np.cos(np.pi / 4)]), front.mask)
    >>> direction_weights([front, front, front, side], 15.0).round(3).tolist()
    [0.333, 0.333, 0.333, 1.0]
    """
    if kernel_deg <= 0:
        return np.ones(len(views))
    centres = np.stack([-quat_to_matrix(v.pose[3:]).T @ v.pose[:3] for v in views])  # the cameras, object frame
    directions = centres / np.linalg.norm(centres, axis=1, keepdims=True)
    sharpness = 1 / (1 - np.cos(np.radians(kernel_deg)))
    return 1 / np.exp(sharpness * (directions @ directions.T - 1)).sum(1)


def vote(
    points: np.ndarray, views: list[View], reach: float = 0.0, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(fraction, seen)`` per point (N,): the share of the views seeing it whose mask covers it (each view
    counted by its ``weights`` entry, default 1), and how many views see it. With ``reach`` (m) > 0 a mask
    covers a point that lies within ``reach`` of a point it covers (to the pixel: the mask's distance, in
    pixels, against ``reach`` projected at the point's depth)."""
    weights = np.ones(len(views)) if weights is None else np.asarray(weights, np.float64)
    covered = np.zeros(len(points))
    looking = np.zeros(len(points))  # the weights of the views that see each point
    seen = np.zeros(len(points), np.int32)
    for view, weight in zip(views, weights):
        u, v, z, inside = view.project(points)
        seen += inside
        looking += weight * inside
        if reach > 0:
            outside = (~view.mask).astype(np.uint8)
            distance = cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            within = max(view.K[0, 0], view.K[1, 1]) * reach / z[inside] + 2  # +2: both ends' pixel rounding
            covered[inside] += weight * (distance[v[inside], u[inside]] <= within)
        else:
            covered[inside] += weight * view.mask[v[inside], u[inside]]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(seen > 0, covered / np.where(looking > 0, looking, 1), 0.0), seen


def grasp_vote(
    points: np.ndarray,
    views: list[View],
    level: float,
    grasp_level: float | None,
    floor: float,
    min_views: int,
    reach: float = 0.0,
    kernel_deg: float = 0.0,
    hand_radius: float = 0.0,
) -> np.ndarray:
    """``(N,)`` a vote field whose ``level`` set bounds the object: the points that at least ``level`` of all
    views have in their mask, and (``grasp_level`` not ``None``, views of two or more grasps) those that the
    views of some grasp have at ``grasp_level`` where all views give them at least ``floor`` and that lie
    further than ``hand_radius`` from that grasp's ``hand`` (its fingers may be in all its masks). Each vote
    counts only points seen by ``min_views`` views (of all, or of the grasp) and weights the views by their
    :func:`direction_weights` for ``kernel_deg`` among the views voting; ``reach`` as :func:`vote`'s.

    The field is ``max(all, min(grasp + level - grasp_level, all + level - floor))``: continuous, so
    that marching cubes at ``level`` finds the surface between voxels.

    >>> K = np.array([[100.0, 0, 8], [0, 100.0, 8], [0, 0, 1]])
    >>> full, hidden = np.ones((16, 16), bool), np.zeros((16, 16), bool)
    >>> at = np.array([0, 0, 1.0, 0, 0, 0, 1])
    >>> views = [View(K, at, full, grasp=1)] * 9 + [View(K, at, full, grasp=2)] * 7
    >>> views += [View(K, at, hidden, grasp=2)] * 2  # grasp 2's hand hides it in two views
    >>> point = np.zeros((1, 3))
    >>> round(float(vote(point, views)[0][0]), 3)  # 16 of 18: a vote of 0.95 carves it
    0.889
    >>> [bool(grasp_vote(point, views, 0.95, g, 0.8, 1)[0] >= 0.95) for g in (None, 0.99)]  # grasp 1 keeps it
    [False, True]
    """
    fraction, seen = vote(points, views, reach, direction_weights(views, kernel_deg))
    fraction = np.where(seen >= min_views, fraction, 0.0)
    grasps = list(dict.fromkeys(v.grasp for v in views))
    if grasp_level is None or len(grasps) < 2:
        return fraction
    best = np.zeros(len(points))
    for grasp in grasps:
        own = [v for v in views if v.grasp == grasp]
        f, s = vote(points, own, reach, direction_weights(own, kernel_deg))
        vouched = s >= min_views
        if own[0].hand is not None:
            vouched &= np.linalg.norm(points - own[0].hand, axis=1) > hand_radius
        best = np.maximum(best, np.where(vouched, f, 0.0))
    return np.maximum(fraction, np.minimum(best + level - grasp_level, fraction + level - floor))


def carve(
    views: list[View],
    voxel: float,
    threshold: float,
    min_views: int,
    search_half_extent: float,
    coarse_voxels: int = 48,
    direction_kernel_deg: float = 0.0,
    grasp_threshold: float | None = None,
    grasp_floor: float = 0.0,
    hand_radius: float = 0.0,
) -> tuple[VoxelGrid, np.ndarray]:
    """The vote field of the object on a grid of side ``voxel`` around it: ``(grid, field)``, ``field``
    of ``grid.shape`` in [0, 1], the object where it is at least ``threshold`` (:func:`grasp_vote`, with
    ``grasp_threshold``, ``grasp_floor`` and ``hand_radius``; 0 where fewer than ``min_views`` views see a
    voxel). Each view votes with its :func:`direction_weights` for ``direction_kernel_deg`` (0: every view alike).

    A coarse pass over the cube of half side ``search_half_extent`` around the frame's origin finds the
    object; the fine pass covers that box and a margin. The coarse pass votes on the masks grown by a
    coarse voxel's reach in each view, so that it keeps every coarse voxel holding a point the fine pass
    can keep: a thin part (a mug's handle) that no coarse centre lands on is not cut off by the box.

    >>> import numpy as np
    >>> K = np.array([[200.0, 0, 64], [0, 200.0, 64], [0, 0, 1]])
    >>> yy, xx = np.mgrid[:128, :128]
    >>> disc = (xx - 63.5) ** 2 + (yy - 63.5) ** 2 < 20 ** 2  # a 5 cm ball 0.5 m away
    >>> view = View(K, np.array([0, 0, 0.5, 0, 0, 0, 1.0]), disc)
    >>> grid, field = carve([view], voxel=0.01, threshold=0.5, min_views=1, search_half_extent=0.1)
    >>> field.shape == grid.shape and bool(field.max() == 1.0)
    True
    """
    if not views:
        raise ValueError("no views to carve from")
    step = 2 * search_half_extent / coarse_voxels
    coarse = VoxelGrid.around(np.full(3, -search_half_extent), np.full(3, search_half_extent), step)
    centres = coarse.centres()
    field = partial(
        grasp_vote,
        views=views,
        level=threshold,
        grasp_level=grasp_threshold,
        floor=grasp_floor,
        min_views=min_views,
        kernel_deg=direction_kernel_deg,
        hand_radius=hand_radius,
    )
    kept = centres[field(centres, reach=step * np.sqrt(3) / 2) >= threshold]
    if not len(kept):
        raise ValueError(
            f"no voxel within {search_half_extent:g} m of the object's origin is inside "
            f"{threshold:.0%} of the masks that see it"
        )
    grid = VoxelGrid.around(kept.min(0) - 2 * step, kept.max(0) + 2 * step, voxel)
    return grid, field(grid.centres()).reshape(grid.shape)
