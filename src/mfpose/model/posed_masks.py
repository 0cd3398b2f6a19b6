"""Masks from posed frames alone, by colour-voted carving: the model-free Labeler of real posed sequences.

A BOP scene, or any hand-held sequence with known object poses, has no noclass frames, so the thesis'
Labeler (object vs empty gripper) cannot be trained. What such a sequence does have is the pose: the
object lies within ``radius_m`` of its frame's origin in every view (the kinematic prior). Within that
sphere the scene is static too (the table, the neighbours), so geometry alone cannot tell the object
apart; colour over many views can:

1. Colour model: a joint histogram (``bins`` per RGB channel) of the pixels inside the prior's core
   (``core`` radii of the projected sphere) against the ring between 1 and ``ring`` radii, over all views.
   ``P(object | colour)`` is their ratio.
2. Carve: each voxel of the sphere takes the ``quantile`` (0.2) of ``P`` over the views that see it, so a
   voxel must look like the object in 80 % of them (an occluder in a few views does not carve it away);
   voxels above ``threshold`` (0.5: object more likely than background) are the object.
3. Iterate: the hull projected into every view is the new core; the ring beyond it, dilated by
   ``margin_px``, the new background; re-carve ``iterations`` times.

The masks are the final hull's projections, closed by ``close_px``: the whole silhouette, occluders
included, the object as the carving sees it. Conventions as :mod:`mfpose.model.carve` (object in the
OpenCV camera, metres). On the LM-O sample (real frames, ``benchmarks/RESULTS.md``) this gives IoU 0.73 /
0.88 against the CAD silhouettes of the driller / duck from all frames, 0.75 / 0.82 from every other
frame, where GrabCut seeded by the prior gives 0.43.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mfpose.config import PosedLabelerConfig, save_config
from mfpose.data.contact_sheet import label_in_camera
from mfpose.data.dataset import NOCLASS, Dataset, DatasetError, Frame, read_image_checked
from mfpose.data.masks import read_mask
from mfpose.evaluation.evaluate import merge_metrics
from mfpose.io import write_image, write_json
from mfpose.labeler import mask_path
from mfpose.model.carve import View, VoxelGrid
from mfpose.model.object_model import ModelError


@dataclass
class PosedMasks:
    """The result: ``masks`` (one ``(H, W)`` bool per view), the hull's ``points`` ``(N, 3)`` in the object's
    frame, and ``history``: per iteration, the hull's voxel count."""

    masks: list[np.ndarray]
    points: np.ndarray
    history: list[int]


def _colour_index(image: np.ndarray, bins: int) -> np.ndarray:
    c = image.astype(np.int32) * bins // 256
    return (c[..., 0] * bins + c[..., 1]) * bins + c[..., 2]


def _prior_radii(view: View, radius: float, shape: tuple[int, int]) -> np.ndarray:
    """``(H, W)`` each pixel's distance from the projected origin in units of the sphere's projected radius."""
    z = max(float(view.pose[2]), 1e-3)
    u, v = (view.K @ view.pose[:3])[:2] / z
    r = view.K[0, 0] * radius / z
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return np.hypot(xx - u, yy - v) / max(r, 1e-6)


def _object_probability(indices, fg_sel, bg_sel, bins: int) -> list[np.ndarray]:
    hf, hb = np.ones(bins**3), np.ones(bins**3)
    for q, f, b in zip(indices, fg_sel, bg_sel):
        hf += np.bincount(q[f], minlength=bins**3)
        hb += np.bincount(q[b], minlength=bins**3)
    hf, hb = hf / hf.sum(), hb / hb.sum()
    ratio = hf / (hf + hb)
    return [ratio[q] for q in indices]


def _project_hull(projections, keep: np.ndarray, shape, close_px: int) -> list[np.ndarray]:
    import cv2

    kernel = np.ones((close_px, close_px), np.uint8) if close_px > 1 else None
    out = []
    for u, v, _, inside in projections:
        sel = inside & keep
        m = np.zeros(shape, np.uint8)
        m[v[sel], u[sel]] = 1
        if kernel is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, kernel)
        out.append(m > 0)
    return out


def posed_masks(views: list[View], cfg: PosedLabelerConfig) -> PosedMasks:
    """Masks of the object in ``views`` (each with its ``image`` and pose; its ``mask`` is ignored).

    >>> import numpy as np
    >>> from mfpose.config import PosedLabelerConfig
    >>> K = np.array([[300.0, 0, 64], [0, 300.0, 64], [0, 0, 1]])
    >>> yy, xx = np.mgrid[:128, :128]
    >>> img = np.full((128, 128, 3), 200, np.uint8); img[(xx - 64) ** 2 + (yy - 64) ** 2 < 15 ** 2] = (200, 30, 30)
    >>> views = [View(K, np.array([0, 0, 1.0, 0, 0, 0, 1.0]), np.zeros((128, 128), bool), img)] * 3
    >>> out = posed_masks(views, PosedLabelerConfig(radius_m=0.1, voxel_mm=5, iterations=1))
    >>> bool(out.masks[0][64, 64]) and not out.masks[0][64, 100]
    True
    """
    import cv2

    if not views:
        raise ValueError("no posed views to make masks from")
    if any(v.image is None for v in views):
        raise ValueError("posed masks need every view's image")
    shape = views[0].image.shape[:2]
    radius = cfg.radius_m
    grid = VoxelGrid.around(np.full(3, -radius), np.full(3, radius), cfg.voxel_mm / 1000.0)
    points = grid.centres()
    points = points[np.linalg.norm(points, axis=1) <= radius]
    projections = [v.project(points) for v in views]
    indices = [_colour_index(v.image, cfg.bins) for v in views]
    radii = [_prior_radii(v, radius, shape) for v in views]
    fg_sel = [r < cfg.core for r in radii]
    bg_sel = [(r > 1.0) & (r < cfg.ring) for r in radii]
    ring_kernel = np.ones((2 * cfg.margin_px + 1,) * 2, np.uint8)
    history = []
    for iteration in range(cfg.iterations + 1):
        prob = _object_probability(indices, fg_sel, bg_sel, cfg.bins)
        votes = np.full((len(views), len(points)), np.nan, np.float32)
        for i, ((u, v, _, inside), p) in enumerate(zip(projections, prob)):
            votes[i, inside] = p[v[inside], u[inside]]
        seen = np.isfinite(votes).sum(0)
        score = np.full(len(points), -1.0)
        enough = seen >= min(cfg.min_views, len(views))
        if enough.any():
            score[enough] = np.nanquantile(votes[:, enough], cfg.quantile, axis=0)
        keep = score >= cfg.threshold
        history.append(int(keep.sum()))
        masks = _project_hull(projections, keep, shape, cfg.close_px)
        if not keep.any() or iteration == cfg.iterations:
            break
        fg_sel = masks
        bg_sel = [(cv2.dilate(h.astype(np.uint8), ring_kernel) == 0) & (r < cfg.ring) for h, r in zip(masks, radii)]
    return PosedMasks(masks, points[keep], history)


# ----------------------------------------------------------------------------- on a dataset


def dataset_masks(ds: Dataset, frame: Frame) -> Path:
    """Where a dataset keeps its own training masks: ``DATA/masks/<image path>.png`` (an importer's)."""
    return mask_path(ds.root, frame)


def label_posed(
    data: Path | str, run: Path | str, cfg: PosedLabelerConfig, log: Callable[[str], None] | None = None
) -> dict:
    """Write ``RUN/masks/<image path>.png`` for the object's frames of ``cfg.splits``, with the posed Labeler
    (or the dataset's own masks, ``cfg.source == "auto"``); ``RUN/labeler/config.json`` and ``label_log.json``;
    with ground truth, ``labeler_iou`` (mean IoU per split) in ``RUN/metrics.json`` and ``RUN/figures/
    labeler_posed.png`` (the masks' outlines on a spread of frames). Returns the log."""
    import time

    t0 = time.time()
    ds, run = Dataset.load(data), Path(run)
    objects = [c for c in ds.classes if c != NOCLASS]
    name = cfg.object or (objects[0] if len(objects) == 1 else None)
    if name not in objects:
        raise ModelError(f"{ds.root}: choose the object to label with --object, one of {', '.join(objects)}")
    cfg.object = name
    frames = [f for f in ds.select(cfg.splits, [name]) if f.pose is not None]
    poses = [label_in_camera(ds, f) for f in frames]
    if not frames or any(p is None for p in poses):
        raise ModelError(
            f"{ds.root}: the posed Labeler needs {name} frames of {'/'.join(cfg.splits)} with their pose in the "
            "camera (labels, K, camera_to_robot and the object's origin)"
        )
    own = [dataset_masks(ds, f) for f in frames]
    use_own = cfg.source == "auto" and all(p.is_file() for p in own)
    if use_own:
        masks = [read_mask(p, ds.image_size, ModelError, "the dataset's training mask") for p in own]
        history: list[int] = []
    else:
        if log:
            log(f"posed labeler: carving {len(frames)} views of {name} within {cfg.radius_m:g} m of its origin")
        K = np.asarray(ds.K, np.float64)
        blank = np.zeros(ds.image_size, bool)
        views = [View(K, p, blank, read_image_checked(ds.image_path(f), ds.image_size)) for f, p in zip(frames, poses)]
        out = posed_masks(views, cfg)
        if not out.points.size:
            raise ModelError(
                f"{ds.root}: no voxel within {cfg.radius_m:g} m of {name}'s origin looks like the object in "
                f"{1 - cfg.quantile:.0%} of the views; check the poses or give a larger --radius"
            )
        masks, history = out.masks, out.history
    for f, m in zip(frames, masks):
        write_image(mask_path(run, f), m.astype(np.uint8) * 255)
    save_config(run / "labeler" / "config.json", cfg)
    doc = {
        "method": "dataset masks" if use_own else "posed carving",
        "object": name,
        "frames": {f.frame_id: {"split": f.split, "pixels": int(m.sum())} for f, m in zip(frames, masks)},
        "hull_voxels": history,
        "seconds": round(time.time() - t0, 2),
    }
    write_json(run / "labeler" / "label_log.json", doc)
    if (ds.root / "gt_masks").is_dir():
        _evaluate(ds, run, frames, masks)
    _figure(ds, run / "figures" / "labeler_posed.png", frames, masks)
    return doc


def _evaluate(ds: Dataset, run: Path, frames: list[Frame], masks: list[np.ndarray]) -> None:
    """``labeler_iou`` and ``labeler`` (per split: n, mean and median IoU) against ``gt_masks/`` (evaluation only)."""
    from mfpose.data.ground_truth import load_gt_mask
    from mfpose.labeler.evaluate import iou

    per_split: dict[str, list[float]] = {}
    for f, m in zip(frames, masks):
        try:
            gt = load_gt_mask(ds.root, f)
        except DatasetError:
            continue
        per_split.setdefault(f.split, []).append(iou(m, gt))
    details = {
        s: {"n": len(v), "iou": float(np.mean(v)), "iou_median": float(np.median(v))} for s, v in per_split.items()
    }
    if details:  # the headline, as the Labeler's: the masks the Segmenter learns from
        headline = details.get("train", next(iter(details.values())))["iou"]
        merge_metrics(run, {"labeler_iou": headline, "labeler": {"method": "posed", "splits": details}})


def _figure(ds: Dataset, path: Path, frames: list[Frame], masks: list[np.ndarray], n: int = 12) -> None:
    """The masks' outlines (green) on ``n`` frames spread over the sequence, 4 to a row."""
    import cv2

    pick = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
    h, w = ds.image_size
    tw = 320
    th = round(h * tw / w)
    tiles = []
    for i in pick:
        img = read_image_checked(ds.image_path(frames[i]), ds.image_size).copy()
        contours, _ = cv2.findContours(masks[i].astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, (0, 255, 0), max(1, w // 320))
        tiles.append(cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA))
    tiles += [np.full_like(tiles[0], 255)] * (-len(tiles) % 4)
    write_image(path, np.concatenate([np.concatenate(tiles[r : r + 4], 1) for r in range(0, len(tiles), 4)], 0))


__all__ = ["posed_masks", "PosedMasks", "label_posed", "dataset_masks"]
