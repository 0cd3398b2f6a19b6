"""Render-and-compare on SE(3): move a pose until the object model's outline (and colours) match a frame.

One start pose is refined by Gauss-Newton on a square window around the mask, resampled to
``crop`` x ``crop`` pixels. Each step projects the model's vertices, takes the pixels holding one as
the rendered silhouette and the vertices within two pixels of its edge as its outline; a vertex's
residual is the mask's signed distance (pixels, positive outside) where it lands less the rendered
silhouette's own there, so the rendered outline is pulled onto the mask's from both sides. A Gaussian
prior on the change from the start (``prior_cm``, ``prior_deg``) holds what the outline leaves open.
With ``colour_weight`` > 0 the sample points a z-buffer finds visible add the difference between their
colour and the image's. Residuals are Huber-weighted; the step is damped (Levenberg-Marquardt) and
clipped. Where something known stands in front of the object (``occluder``: the robot's hand, rendered
at its pose from its kinematics) the mask says nothing: after the refinement against the whole mask, the
position alone is refined again with the outline and colour residuals that land there left out and the mask's
outline taken as if the object went on under it; the IoU is counted outside it. The turn stays the whole
mask's: set free, it turns the hidden part under the hand.

The update is ``R <- exp(w) R``, ``t <- t + d`` with ``xi = (d, w)`` in the camera frame: a rotation
about the object's origin, so that translation and rotation stay apart. Conventions: poses ``(7,)``
= object in the OpenCV camera, ``[x, y, z, qx, qy, qz, qw]``; ``K`` (3, 3); masks ``(H, W)`` bool;
images ``(H, W, 3)`` uint8; pixel ``i`` spans ``[i, i + 1)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mfpose.config import RefineConfig
from mfpose.geometry import matrix_to_quat, quat_to_matrix
from mfpose.model.object_model import ObjectModel
from mfpose.model.render import depth_map, pixel_silhouette

SPLAT_REACH_PX = 0.5
MIN_MASK_PIXELS = 20  # a smaller mask cannot pin down a pose: the frame is left as it is, scored 0
OUTLINE_HUBER_PX = 2.0
COLOUR_HUBER = 0.1
VISIBLE_TOLERANCE_M = 0.004
EMPTY_DEPTH = 1e9  # a z-buffer's pixel that no point reached
MAX_STEP_RAD = 0.15
MAX_STEP_DEPTH = 0.05  # of the object's distance, per step


@dataclass
class Refined:
    """The refined ``pose`` (7,), its ``iou`` (rendered silhouette vs the mask, on the window),
    ``colour_error`` (mean absolute, 0-255, over the visible points; nan without an image), ``steps``
    taken and ``start`` (the index of the start pose it came from)."""

    pose: np.ndarray
    iou: float
    colour_error: float
    steps: int
    start: int = 0


@dataclass
class Surface:
    """What the refinement uses of a model: a sample of its ``vertices`` (V, 3) m (silhouette, outline)
    and of ``points`` (N, 3) with ``normals`` and ``colours`` (N, 3) in [0, 1] (the colour term)."""

    vertices: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    colours: np.ndarray

    @classmethod
    def of(cls, model: ObjectModel, vertices: int, points: int, seed: int = 0) -> Surface:
        """``vertices`` and ``points`` of ``model``'s vertices drawn evenly at random (all when it has fewer),
        scaled about the model's box centre by its card's ``silhouette_scale`` (1 when it has none)."""
        order = np.random.default_rng(seed).permutation(len(model.vertices))
        pick = order[:points]
        centre = (model.vertices.max(0) + model.vertices.min(0)) / 2
        scaled = centre + float(model.card.get("silhouette_scale", 1.0)) * (model.vertices - centre)
        return cls(
            np.asarray(scaled[order[:vertices]], np.float64),
            scaled[pick],
            model.normals[pick],
            model.colours[pick] / 255.0,
        )


@dataclass
class Window:
    """A square window of the image resampled to ``size`` pixels: crop pixel = ``A`` @ image pixel."""

    A: np.ndarray  # (3, 3)
    size: int

    @classmethod
    def around(cls, mask: np.ndarray, uv: np.ndarray, size: int, margin: float = 0.25) -> Window:
        """The window holding ``mask``'s box and the points ``uv`` (N, 2), with ``margin`` of its side around."""
        ys, xs = np.nonzero(mask)
        lo = np.minimum([xs.min(), ys.min()], uv.min(0) if len(uv) else np.inf)
        hi = np.maximum([xs.max() + 1, ys.max() + 1], uv.max(0) if len(uv) else -np.inf)
        side = float((hi - lo).max()) * (1 + 2 * margin)
        centre = (lo + hi) / 2
        s = size / side
        return cls(np.array([[s, 0, size / 2 - s * centre[0]], [0, s, size / 2 - s * centre[1]], [0, 0, 1.0]]), size)

    def warp(self, image: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
        return cv2.warpAffine(
            image, self.A[:2], (self.size, self.size), flags=interpolation, borderMode=cv2.BORDER_REPLICATE
        )


def object_region(mask: np.ndarray, uv: np.ndarray, reach: float = 0.5) -> np.ndarray:
    """The parts of ``mask`` that can be the object projected at ``uv`` (N, 2): its connected components
    that meet the points' box grown by ``reach`` of its size (else the largest one). A Segmenter's false
    positives elsewhere in a new room would otherwise stretch the window and the outline over the floor."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    lo, hi = uv.min(0), uv.max(0)
    lo, hi = lo - reach * (hi - lo), hi + reach * (hi - lo)
    x0, y0, w, h = stats[1:, 0], stats[1:, 1], stats[1:, 2], stats[1:, 3]
    near = (x0 <= hi[0]) & (x0 + w >= lo[0]) & (y0 <= hi[1]) & (y0 + h >= lo[1])
    keep = 1 + (np.flatnonzero(near) if near.any() else np.argmax(stats[1:, cv2.CC_STAT_AREA], keepdims=True))
    return np.isin(labels, keep)


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """``(S, S)`` float32: pixels from each pixel of ``mask`` (S, S) bool to its outline, positive outside."""
    m = mask.astype(np.uint8)
    sdf = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5) - cv2.distanceTransform(m, cv2.DIST_L2, 5)
    return np.where(mask, sdf + 0.5, sdf - 0.5).astype(np.float32)  # the outline lies between the pixels


def _zbuffer(cam: np.ndarray, ui, vi, inside, size: int, splat: int) -> np.ndarray:
    """``(S, S)`` float32: the nearest depth of the points ``cam`` (N, 3) at their pixels ``ui``, ``vi``, each
    covering ``splat`` x ``splat`` pixels (erosion of depth = the nearest neighbour); ``EMPTY_DEPTH`` where none."""
    zbuf = np.full((size, size), EMPTY_DEPTH, np.float32)
    np.minimum.at(zbuf, (vi[inside], ui[inside]), cam[inside, 2].astype(np.float32))
    return cv2.erode(zbuf, np.ones((splat, splat), np.uint8))


def _target(mask: np.ndarray) -> np.ndarray:
    """``(S, S, 3)``: the signed distance to ``mask``'s outline (:func:`signed_distance`), its d/du, d/dv."""
    sdf = signed_distance(mask)
    return np.dstack([sdf, *np.gradient(sdf, axis=(1, 0))])


def bilinear(a: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a`` (H, W[, C]) at pixel coordinates ``u``, ``v`` (N,), clamped to the border."""
    h, w = a.shape[:2]
    x, y = np.clip(u - 0.5, 0, w - 1.001), np.clip(v - 0.5, 0, h - 1.001)
    x0, y0 = x.astype(int), y.astype(int)
    fx, fy = x - x0, y - y0
    gx, gy = 1 - fx, 1 - fy
    weights = gx * gy, fx * gy, gx * fy, fx * fy  # once, not per channel
    flat, i = a.reshape(h * w, -1), y0 * w + x0  # a flat take per corner: 1.2-1.7x a[y0, x0]
    if a.ndim == 3:
        weights = tuple(c[:, None] for c in weights)
    else:
        flat = flat[:, 0]
    return sum(flat.take(i + di, 0) * c for di, c in zip((0, 1, w, w + 1), weights))


def _silhouette(ui: np.ndarray, vi: np.ndarray, size: int) -> np.ndarray:
    """The silhouette (S, S) uint8 of a surface's vertices at integer pixels (:func:`pixel_silhouette`)."""
    return pixel_silhouette(ui, vi, (size, size))


def _iou(sil: np.ndarray, mask: np.ndarray, hidden: np.ndarray | None = None) -> float:
    s = sil.astype(bool)
    if hidden is not None:
        s, mask = s & ~hidden, mask & ~hidden
    union = (s | mask).sum()
    return float((s & mask).sum() / union) if union else 0.0


def _huber(r: np.ndarray, delta: float) -> np.ndarray:
    a = np.abs(r)
    return np.where(a <= delta, 1.0, delta / np.maximum(a, 1e-12))


class PoseRefiner:
    """Gauss-Newton render-and-compare of one model: ``PoseRefiner(model, cfg).refine(image, mask, K, pose)``."""

    def __init__(self, model: ObjectModel, cfg: RefineConfig | None = None, seed: int = 0):
        self.cfg = cfg or RefineConfig()
        self.surface = Surface.of(model, self.cfg.vertices, self.cfg.points, seed)
        self.reach = float(np.linalg.norm(self.surface.vertices, axis=1).max())  # the object's far side from its origin

    def refine(
        self,
        image: np.ndarray | None,
        mask: np.ndarray,
        K: np.ndarray,
        pose: np.ndarray,
        occluder: np.ndarray | None = None,
    ) -> Refined:
        """``pose`` moved so that the model's outline matches ``mask`` (and its colours ``image``). ``occluder``
        ``(H, W)``: the depth (m, inf where nothing) of something known in front of the object, such as the
        robot's hand; where it is in front of the model refined against the whole mask, the mask cannot show the
        object, and the position is refined again without it."""
        cfg = self.cfg
        R, t = quat_to_matrix(np.asarray(pose[3:], np.float64)), np.asarray(pose[:3], np.float64).copy()
        R_start, t_start = R.copy(), t.copy()
        if mask.sum() < MIN_MASK_PIXELS or t[2] <= 0:
            return Refined(np.asarray(pose, np.float64), 0.0, float("nan"), 0)
        start_uv = _project(self.surface.vertices @ R.T + t, K)
        mask = object_region(mask, start_uv)
        window = Window.around(mask, start_uv, cfg.crop)
        Kc = window.A @ K
        mask_c = window.warp(mask.astype(np.uint8) * 255) > 127
        image_c = None if image is None else window.warp(image)  # the image on the window, warped once
        picture = None
        if image_c is not None and cfg.colour_weight > 0:
            img = image_c.astype(np.float32) / 255
            picture = (img, *np.gradient(img, axis=(1, 0)))  # the image and its d/du, d/dv
        start = (R_start, t_start)
        R, t, steps = self._settle(R, t, start, Kc, _target(mask_c), picture, None, turn=True)
        hidden = None if occluder is None else self._hidden(window.warp(occluder, cv2.INTER_NEAREST), R, t, Kc)
        if hidden is not None and steps:
            # the turn stays the whole mask's: left free where the hand hides the object, it turns the hidden
            # part under the hand (RESULTS, issue 13, "the hand in front"); the position moves from there
            R, t, more = self._settle(R, t, start, Kc, _target(mask_c | hidden), picture, hidden, turn=False)
            steps += more
        vu, vv, vin = _pixels(_project(self.surface.vertices @ R.T + t, Kc), cfg.crop)
        iou = _iou(_silhouette(vu[vin], vv[vin], cfg.crop), mask_c, hidden)
        error = float("nan") if image_c is None else self._colour_error(R, t, Kc, image_c, hidden)
        return Refined(np.concatenate([t, matrix_to_quat(R)]), iou, error, steps)

    def _settle(self, R, t, start, Kc, target, picture, hidden, turn: bool) -> tuple[np.ndarray, np.ndarray, int]:
        """Damped Gauss-Newton steps from ``(R, t)`` until they stop moving or ``iterations`` are spent: the
        refined ``(R, t)`` and the steps taken; ``turn=False`` moves the position only, ``hand_iterations`` steps."""
        cfg = self.cfg
        R_start, t_start = start
        free = slice(0, 6) if turn else slice(0, 3)
        steps = 0
        while steps < (cfg.iterations if turn else cfg.hand_iterations):
            steps += 1
            system = self._outline_system(R, t, Kc, target, hidden)
            if system is None:
                break
            H, g, n = system
            if picture is not None:
                Hc, gc = self._colour_system(R, t, Kc, picture, n, hidden)
                H, g = H + Hc, g + gc
            # a prior pulls towards the start along what the outline leaves open (a mug's turn about its axis)
            prior = n * np.array([(100 / cfg.prior_cm) ** 2] * 3 + [1 / np.radians(cfg.prior_deg) ** 2] * 3)
            H = H + np.diag(prior)
            g = g + prior * np.concatenate([t - t_start, _rotvec(R @ R_start.T)])
            H, g = H[free, free], g[free]
            xi = np.zeros(6)
            xi[free] = -np.linalg.solve(H + 1e-3 * np.diag(np.diag(H)) + 1e-6 * np.eye(len(g)), g)
            xi[:3] *= min(1.0, MAX_STEP_DEPTH * t[2] / max(np.linalg.norm(xi[:3]), 1e-12))
            xi[3:] *= min(1.0, MAX_STEP_RAD / max(np.linalg.norm(xi[3:]), 1e-12))
            R, t = _exp(xi[3:]) @ R, t + xi[:3]
            if np.linalg.norm(xi[3:]) < 1e-4 and np.linalg.norm(xi[:3]) < 1e-5:
                break
        return R, t, steps

    def _hidden(self, occluder_c: np.ndarray, R, t, Kc) -> np.ndarray | None:
        """The window's pixels where ``occluder_c`` (S, S) is in front of the model's surface at ``(R, t)`` or,
        off its silhouette, nearer than its far side (it may hide a part the start has not put there); None
        where there are none."""
        size = self.cfg.crop
        cam = self.surface.vertices @ R.T + t
        ui, vi, inside = _pixels(_project(cam, Kc), size)
        front = _zbuffer(cam, ui, vi, inside, size, 5)  # the splatted vertices' holes filled
        hidden = np.where(front < EMPTY_DEPTH, occluder_c < front, occluder_c < t[2] + self.reach)
        return hidden if hidden.any() else None

    def _outline_system(self, R, t, Kc, target, hidden=None) -> tuple[np.ndarray, np.ndarray, int] | None:
        """``(J^T W J, J^T W r, n)`` of the ``n`` outline residuals at ``(R, t)`` outside ``hidden``; None without
        an outline."""
        size = self.cfg.crop
        V = self.surface.vertices @ R.T  # rotated, before translation: a rotation's lever arm about the origin
        uv = _project(V + t, Kc)
        ui, vi, inside = _pixels(uv, size)
        sil = _silhouette(ui[inside], vi[inside], size)
        band = sil & ~cv2.erode(sil, np.ones((5, 5), np.uint8))
        outline = inside & (band[vi, ui] > 0)
        if hidden is not None:
            outline &= ~hidden[vi, ui]
        if outline.sum() < 6:
            return None
        u, v = uv[outline, 0], uv[outline, 1]
        # a vertex near the rendered outline should lie as far inside the mask's outline as inside the
        # rendered one (a pixel holding a vertex is the object's: half a pixel beyond it, on average)
        at = bilinear(target, u, v)  # (n, 3)
        r = at[:, 0] - bilinear(signed_distance(sil > 0), u, v) - SPLAT_REACH_PX
        J = _pose_jacobian(at[:, 1:], V[outline] + t, V[outline], Kc)
        w = _huber(r, OUTLINE_HUBER_PX)
        return J.T @ (w[:, None] * J), J.T @ (w * r), len(r)

    def _colour_system(self, R, t, Kc, picture, n_outline: int, hidden=None) -> tuple[np.ndarray, np.ndarray]:
        """``(J^T W J, J^T W r)`` of the visible sample points' colour residuals, weighted against the outline's."""
        img, iu, iv = picture
        P = self.surface.points @ R.T
        cam = P + t
        uv = _project(cam, Kc)
        ui, vi, inside = _pixels(uv, self.cfg.crop)
        seen = self._visible(cam, R, ui, vi, inside, self.cfg.crop, hidden)
        if not seen.any():
            return np.zeros((6, 6)), np.zeros(6)
        u, v = uv[seen, 0], uv[seen, 1]
        r = (bilinear(img, u, v) - self.surface.colours[seen]).reshape(-1)  # (M * 3,)
        dI = np.stack([bilinear(iu, u, v), bilinear(iv, u, v)], 2)  # (M, 3, 2)
        J = _pose_jacobian(dI.reshape(-1, 2), np.repeat(cam[seen], 3, 0), np.repeat(P[seen], 3, 0), Kc)
        # colour_weight: pixels of outline distance that one unit of colour (0-1) is worth, summed alike
        w = _huber(r, COLOUR_HUBER) * self.cfg.colour_weight**2 * n_outline / len(r)
        return J.T @ (w[:, None] * J), J.T @ (w * r)

    def _colour_error(self, R, t, Kc, image_c: np.ndarray, hidden=None) -> float:
        """Mean absolute difference (0-255) between the visible sample points' colours and the image's."""
        cam = self.surface.points @ R.T + t
        uv = _project(cam, Kc)
        ui, vi, inside = _pixels(uv, self.cfg.crop)
        seen = self._visible(cam, R, ui, vi, inside, self.cfg.crop, hidden)
        if not seen.any():
            return float("nan")
        sampled = bilinear(image_c.astype(np.float32), uv[seen, 0], uv[seen, 1])
        return float(np.abs(sampled - 255 * self.surface.colours[seen]).mean())

    def _visible(self, cam, R, ui, vi, inside, size, hidden=None) -> np.ndarray:
        """The points facing the camera, no more than VISIBLE_TOLERANCE_M behind the splatted z-buffer and
        outside ``hidden``."""
        zbuf = _zbuffer(cam, ui, vi, inside, size, 3)
        facing = np.einsum("ij,ij->i", self.surface.normals @ R.T, cam) < 0
        seen = inside & facing & (cam[:, 2] <= zbuf[vi, ui] + VISIBLE_TOLERANCE_M)
        return seen if hidden is None else seen & ~hidden[vi, ui]


def refine_pose(
    model: ObjectModel,
    image: np.ndarray | None,
    mask: np.ndarray,
    K: np.ndarray,
    pose: np.ndarray,
    cfg: RefineConfig | None = None,
    occluder: np.ndarray | None = None,
) -> Refined:
    """One start ``pose`` refined against ``mask`` (and ``image``) with a fresh :class:`PoseRefiner`."""
    return PoseRefiner(model, cfg).refine(image, mask, K, pose, occluder)


def silhouette_iou(model: ObjectModel, pose: np.ndarray, K: np.ndarray, mask: np.ndarray) -> float:
    """IoU of the model's splatted silhouette at ``pose`` and ``mask``, on the whole image."""
    rendered = np.isfinite(depth_map(model.vertices, K, pose, mask.shape))
    union = (rendered | mask).sum()
    return float((rendered & mask).sum() / union) if union else 0.0


# SO(3)'s exp and log by OpenCV's Rodrigues: the steps' rotations, a few microseconds each (scipy's take 0.2 ms)
def _rotvec(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(R)[0].ravel()


def _exp(w: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(w, np.float64).reshape(3, 1))[0]


def _project(cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    inv_z = 1.0 / np.maximum(cam[:, 2], 1e-4)  # by columns: 1/3.6 of the (N, 2) broadcast's time
    return np.stack([cam[:, 0] * inv_z * K[0, 0] + K[0, 2], cam[:, 1] * inv_z * K[1, 1] + K[1, 2]], 1)


def _pose_jacobian(grad: np.ndarray, cam: np.ndarray, lever: np.ndarray, K: np.ndarray) -> np.ndarray:
    """d(residual)/d(d, w) ``(N, 6)`` for residuals sampled at the projections of camera points ``cam`` (N, 3)
    with image gradient ``grad`` (N, 2) (d/du, d/dv), under ``t <- t + d``, ``R <- exp(w) R``: ``a`` = d/d(point)
    through a pinhole without skew; a turn ``w`` moves a point by ``w x lever`` (``lever`` = the point less
    ``t``), so d/dw = ``lever x a``."""
    x, y, z = cam.T
    inv_z = 1.0 / np.maximum(z, 1e-4)
    au, av = grad[:, 0] * K[0, 0] * inv_z, grad[:, 1] * K[1, 1] * inv_z
    az = -(au * x + av * y) * inv_z
    lx, ly, lz = lever.T  # lever x a by components: np.cross costs twice as much
    return np.stack([au, av, az, ly * az - lz * av, lz * au - lx * az, lx * av - ly * au], 1)


def _pixels(uv: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ui, vi = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    inside = (ui >= 0) & (ui < size) & (vi >= 0) & (vi < size)
    return np.clip(ui, 0, size - 1), np.clip(vi, 0, size - 1), inside
