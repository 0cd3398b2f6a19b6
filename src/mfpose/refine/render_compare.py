"""Render-and-compare on SE(3): move a pose until the object model's silhouette and colours match a frame.

The model's surface points are splatted as Gaussians on a crop of the frame around the mask (a soft,
differentiable silhouette), and sampled against the image where a depth test finds them visible.
The pose is updated on the tangent space: ``T = exp(xi) ∘ T0`` with ``xi`` = (translation, rotation
vector) in the camera frame, by Adam. Conventions: poses ``(7,)`` = object in the OpenCV camera,
``[x, y, z, qx, qy, qz, qw]``; ``K`` (3, 3); masks ``(H, W)`` bool; images ``(H, W, 3)`` uint8.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mfpose.geometry import matrix_to_quat, quat_to_matrix
from mfpose.model.object_model import ObjectModel
from mfpose.model.render import depth_map, visible


@dataclass
class Refined:
    """The refined ``pose`` (7,), its ``iou`` (hard silhouette vs mask), ``colour_error`` (mean absolute,
    0-255, over visible points) and ``steps``."""

    pose: np.ndarray
    iou: float
    colour_error: float
    steps: int


def _apply(xi: torch.Tensor, R0: torch.Tensor, t0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``exp(xi) ∘ (R0, t0)``: the rotation about the object's centre keeps translation and rotation apart."""
    import roma

    dR = roma.rotvec_to_rotmat(xi[3:])
    return dR @ R0, t0 + xi[:3]


def silhouette_iou(model: ObjectModel, pose: np.ndarray, K: np.ndarray, mask: np.ndarray) -> float:
    """IoU of the model's splatted silhouette at ``pose`` and ``mask``."""
    rendered = np.isfinite(depth_map(model.vertices, K, pose, mask.shape))
    union = (rendered | mask).sum()
    return float((rendered & mask).sum() / union) if union else 0.0


def refine_pose(
    model: ObjectModel,
    image: np.ndarray | None,
    mask: np.ndarray,
    K: np.ndarray,
    pose: np.ndarray,
    steps: int = 60,
    points: int = 800,
    crop: int = 64,
    colour_weight: float = 0.5,
    lr: float = 0.02,
    seed: int = 0,
) -> Refined:
    """Refine ``pose`` so that the model's silhouette matches ``mask`` (and its colours ``image``, when given).

    ``points`` surface points are used, on a ``crop`` x ``crop`` grid over the mask's box (and the
    rendered one's) with a margin.
    """
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(model.vertices), min(points, len(model.vertices)), replace=False)
    X = torch.as_tensor(model.vertices[pick], dtype=torch.float32)
    colours = torch.as_tensor(model.colours[pick], dtype=torch.float32)
    Kt = torch.as_tensor(K, dtype=torch.float32)
    R0 = torch.as_tensor(quat_to_matrix(pose[3:]), dtype=torch.float32)
    t0 = torch.as_tensor(pose[:3], dtype=torch.float32)

    ys, xs = np.nonzero(mask)
    if not len(xs):
        return Refined(pose, 0.0, float("nan"), 0)
    uv0 = _project(X, R0, t0, Kt).detach().numpy()
    lo = np.minimum([xs.min(), ys.min()], uv0.min(0))
    hi = np.maximum([xs.max(), ys.max()], uv0.max(0))
    margin = 0.15 * (hi - lo).max()
    lo, hi = lo - margin, hi + margin
    side = float((hi - lo).max())  # a square window: isotropic splats
    grid_u = torch.linspace(lo[0], lo[0] + side, crop)
    grid_v = torch.linspace(lo[1], lo[1] + side, crop)
    gv, gu = torch.meshgrid(grid_v, grid_u, indexing="ij")
    pix = torch.stack([gu, gv], -1).reshape(-1, 2)  # (crop², 2) pixel coordinates
    # splats as wide as the points' spacing in the picture, so the silhouette has no holes; the mask is
    # splatted alike (as many of its pixels), so the soft edges of both lie equally far out
    spacing = np.sqrt(max(len(xs), 1) / len(X))
    sigma = max(float(spacing), side / crop)
    take = rng.choice(len(xs), min(len(X), len(xs)), replace=False)
    target = _soft_silhouette(pix, torch.as_tensor(np.stack([xs[take], ys[take]], 1) + 0.5, dtype=torch.float32), sigma)
    img = torch.from_numpy(np.asarray(image, np.float32)) if image is not None else None  # a writable copy

    xi = torch.zeros(6, requires_grad=True)
    opt = torch.optim.Adam([xi], lr=lr)
    scale = torch.tensor([t0[2].item() * 0.05] * 3 + [0.1] * 3)  # metres and radians per unit step
    visible = None
    for step in range(steps):
        R, t = _apply(xi * scale, R0, t0)
        uv = _project(X, R, t, Kt)
        loss = ((_soft_silhouette(pix, uv, sigma) - target) ** 2).mean()
        if img is not None and colour_weight > 0:
            if step % 10 == 0:  # visibility from the current pose (not differentiable; refreshed)
                visible = _visible(model, R.detach(), t.detach(), K, mask.shape, pick)
            if visible.any():
                sampled = _bilinear(img, uv[visible])
                loss = loss + colour_weight * torch.nn.functional.smooth_l1_loss(sampled / 255, colours[visible] / 255)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        R, t = _apply(xi * scale, R0, t0)
    refined = np.concatenate([t.numpy().astype(np.float64), matrix_to_quat(R.numpy().astype(np.float64))])
    colour_error = float("nan")
    if image is not None:
        vis = _visible(model, R, t, K, mask.shape, pick)
        uv = _project(X, R, t, Kt)
        if vis.any():
            colour_error = float((_bilinear(img, uv[vis]) - colours[vis]).abs().mean())
    return Refined(refined, silhouette_iou(model, refined, K, mask), colour_error, steps)


def _project(X: torch.Tensor, R: torch.Tensor, t: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    cam = X @ R.T + t
    uv = cam @ K.T
    return uv[:, :2] / uv[:, 2:3].clamp(min=1e-4)


def _soft_silhouette(pix: torch.Tensor, uv: torch.Tensor, sigma: float) -> torch.Tensor:
    """The union of Gaussian splats at ``uv`` (N, 2) seen at pixels ``pix`` (P, 2): ``1 - prod(1 - 0.9 g)``."""
    d2 = ((pix[:, None, :] - uv[None, :, :]) ** 2).sum(-1) / (2 * sigma**2)
    return 1 - torch.exp(torch.log1p(-0.9 * torch.exp(-d2)).sum(1))


def _bilinear(image: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """``image`` (H, W, 3) at ``uv`` (N, 2) pixel coordinates, bilinear and differentiable in ``uv``."""
    h, w = image.shape[:2]
    grid = torch.stack([2 * uv[:, 0] / w - 1, 2 * uv[:, 1] / h - 1], -1)[None, None]  # pixel i spans [i, i + 1)
    out = torch.nn.functional.grid_sample(
        image.permute(2, 0, 1)[None], grid, align_corners=False, padding_mode="border"
    )
    return out[0, :, 0].T


def _visible(
    model: ObjectModel, R: torch.Tensor, t: torch.Tensor, K: np.ndarray, size, pick: np.ndarray
) -> torch.Tensor:
    """Which of the picked points face the camera and pass a depth test against the whole surface."""
    pose = np.concatenate([t.numpy().astype(np.float64), matrix_to_quat(R.numpy().astype(np.float64))])
    depth = depth_map(model.vertices, K, pose, size)
    return torch.as_tensor(visible(model.vertices[pick], model.normals[pick], K, pose, depth, 0.004)[2])
