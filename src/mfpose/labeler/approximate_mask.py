"""Algorithm 1 of the thesis: an approximate segmentation mask from a CAM and a CSM (SPEC §4).

Line by line (thesis constants are the :class:`~mfpose.config.LabelerConfig` defaults)::

    CAM  = upsample(raw CAM) to the image size (bilinear); min-max normalise to [0, 1]
    CAMt = CAM with values < cam_threshold (0.35) set to 0
    CC   = the largest 8-connected component of CAMt > 0              (cv2.connectedComponentsWithStats)
    |CSM| = max over colour channels of |guided gradient| (Simonyan et al.), resized to the image
    t    = mean(|CSM|) + csm_std_factor (4) * std(|CSM|)
    CSMs = GaussianBlur(|CSM| with values <= t set to 0, 5x5)
    CSMf = morphological closing of CSMs, 3x3 kernel, 2 iterations; min-max normalise   -> CSM*
    foreground model = CSM* masked by CC;   background model = CAM <= bg_threshold (0.20)
    mask = grabCut(image, seeds); if it has <= min_mask_pixels (200) pixels, return the foreground model

The thesis' pseudocode closes and normalises the wrong variables (``morphology(CSMsmooth)``,
``normalize(CAMfilled)``); we use the thresholded CSM, as its prose says. It also blurs before
thresholding at a level measured *before* the blur, which empties the map whenever the saliency is
sparse (blurring lowers every peak below mean + 4 std); we threshold first, then blur, in SPEC §4's
order. ``csm_blur_before_threshold=True`` restores the pseudocode's literal order.

**GrabCut seeds (our choice, the thesis does not say).** Every pixel starts ``GC_PR_BGD``; the CAM's
largest component becomes ``GC_PR_FGD`` (the spotlight: probably object); the foreground model
(CSM* > 0 inside it) becomes ``GC_FGD`` (the pixels the thesis calls "highly confident" object);
the background model becomes ``GC_BGD`` (the thesis: "highly confident do not belong"). The 5x5
blur and the closing spread the CSM a few pixels past the object's edge, and a definite seed there
can never be undone, so the definite seeds are the foreground model eroded by ``fg_seed_erode``
pixels (default 2, the blur's radius; the rim stays ``GC_PR_FGD``; 0 gives the unmodified mapping;
on a synthetic square the IoU goes from 0.84 to 1.0). GrabCut
(``GC_INIT_WITH_MASK``, ``grabcut_iterations``) then decides every probable pixel; its output is the
``GC_FGD`` + ``GC_PR_FGD`` pixels. For speed (GrabCut is the Labeler's slow part, ~1 s per
240x427 image) it runs on the box around every pixel that is not definite background, grown by
``grabcut_margin`` pixels of definite background (``None``: the whole image, as the thesis); outside
the box everything is background anyway, and the background colour model then describes the object's
surroundings. When there are too few seeds for its colour models (fewer than
10 object-side or background-side pixels) GrabCut is skipped and the fallback applies.

**Kinematic prior (optional, beyond the thesis).** Given the object's position projected into the
image from the robot's pose (pixel ``(u, v)`` and a radius in pixels), the CAM component that
overlaps the disc is chosen over a larger one elsewhere, foreground seeds outside the disc are dropped,
and every pixel farther than ``prior_bg_factor`` radii becomes ``GC_BGD``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mfpose.config import LabelerConfig

MIN_SEEDS = 10


@dataclass
class Prior:
    """The object's expected place in the image: centre ``(u, v)`` in pixels and ``radius`` in pixels."""

    u: float
    v: float
    radius: float

    def distance(self, shape: tuple[int, int]) -> np.ndarray:
        yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
        return np.hypot(xx - self.u, yy - self.v)


@dataclass
class ApproxMask:
    """The result of Algorithm 1 and every intermediate (image resolution), for the figure.

    ``source`` is ``"grabcut"`` or ``"foreground"`` (the <= ``min_mask_pixels`` fallback).
    ``cam_mask`` is the CAM-only mask (the thresholded CAM's largest component), the baseline.
    """

    mask: np.ndarray  # bool (H, W): the final approximate mask
    source: str
    cam_raw: np.ndarray  # float (H, W), upsampled, not normalised
    cam_norm: np.ndarray
    cam_thresh: np.ndarray
    cam_mask: np.ndarray  # bool: largest component of cam_thresh > 0
    csm: np.ndarray  # float (H, W) in [0, 1]: CSM*
    foreground: np.ndarray  # float: CSM* masked by the CAM component
    foreground_mask: np.ndarray  # bool: foreground > 0
    foreground_largest_cc: np.ndarray  # bool: the foreground model's largest component
    background: np.ndarray  # bool: the background model
    grabcut_pixels: int  # pixels of GrabCut's output (-1: GrabCut skipped)


def minmax(a: np.ndarray) -> np.ndarray:
    """Rescale to ``[0, 1]``; a constant array becomes all zeros."""
    a = np.asarray(a, dtype=np.float32)
    lo, hi = float(a.min()), float(a.max())
    if not np.isfinite(lo) or not np.isfinite(hi) or hi - lo < 1e-12:
        return np.zeros_like(a)
    return (a - lo) / (hi - lo)


def largest_component(binary: np.ndarray, prior: Prior | None = None) -> np.ndarray:
    """The largest 8-connected component of ``binary`` (with a prior: the largest overlapping its disc,
    if any does)."""
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(binary.shape, bool)
    areas = stats[1:, cv2.CC_STAT_AREA].astype(np.int64)
    if prior is not None:
        inside = np.unique(labels[(prior.distance(binary.shape) <= prior.radius) & (labels > 0)])
        if len(inside):
            best = int(inside[np.argmax(areas[inside - 1])])
            return labels == best
    return labels == 1 + int(np.argmax(areas))


def _grabcut_box(keep: np.ndarray, margin: int | None) -> tuple[int, int, int, int]:
    """``y0, y1, x0, x1`` of the box around ``keep`` grown by ``margin`` (the whole image for ``None``)."""
    h, w = keep.shape
    if margin is None or not keep.any():
        return 0, h, 0, w
    ys, xs = np.nonzero(keep)
    return (
        max(0, ys.min() - margin),
        min(h, ys.max() + 1 + margin),
        max(0, xs.min() - margin),
        min(w, xs.max() + 1 + margin),
    )


def _resize(a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    import cv2

    if a.shape[:2] == tuple(shape):
        return a.astype(np.float32)
    return cv2.resize(a.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def process_cam(cam: np.ndarray, shape: tuple[int, int], cfg: LabelerConfig, prior: Prior | None = None):
    """Lines 2-5: upsampled raw CAM, normalised CAM, thresholded CAM, its largest component."""
    cam_raw = _resize(cam, shape)
    cam_norm = minmax(cam_raw)
    cam_thresh = np.where(cam_norm >= cfg.cam_threshold, cam_norm, 0.0).astype(np.float32)
    return cam_raw, cam_norm, cam_thresh, largest_component(cam_thresh > 0, prior)


def process_csm(csm: np.ndarray, shape: tuple[int, int], cfg: LabelerConfig) -> np.ndarray:
    """Lines 6-13: CSM* in ``[0, 1]`` from a raw gradient ``(h, w, 3)`` or ``(h, w)``."""
    import cv2

    a = np.abs(np.asarray(csm, dtype=np.float32))
    if a.ndim == 3:
        a = a.max(axis=2)
    a = _resize(a, shape)
    thresh = float(a.mean() + cfg.csm_std_factor * a.std())
    k = int(cfg.csm_blur_kernel) | 1  # odd
    if cfg.csm_blur_before_threshold:  # the pseudocode's literal order
        smooth = cv2.GaussianBlur(a, (k, k), 0)
        smooth = np.where(smooth > thresh, smooth, 0.0).astype(np.float32)
    else:  # SPEC §4's order: threshold |CSM|, then blur
        smooth = cv2.GaussianBlur(np.where(a > thresh, a, 0.0).astype(np.float32), (k, k), 0)
    kernel = np.ones((cfg.close_kernel, cfg.close_kernel), np.uint8)
    filled = cv2.morphologyEx(smooth, cv2.MORPH_CLOSE, kernel, iterations=cfg.close_iterations)
    return minmax(filled)


def approximate_mask(
    image: np.ndarray, cam: np.ndarray, csm: np.ndarray, cfg: LabelerConfig | None = None, prior: Prior | None = None
) -> ApproxMask:
    """Algorithm 1 on an RGB ``image`` ``(H, W, 3)`` uint8 with a raw ``cam`` (any resolution) and a
    raw ``csm`` gradient (any resolution, 3 channels or 1)."""
    import cv2

    cfg = cfg or LabelerConfig()
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    shape = image.shape[:2]
    cam_raw, cam_norm, cam_thresh, cam_cc = process_cam(cam, shape, cfg, prior)
    csm_star = process_csm(csm, shape, cfg)
    foreground = (csm_star * cam_cc).astype(np.float32)
    fg = foreground > 0
    background = cam_norm <= cfg.bg_threshold
    probable_fg = cam_cc.copy()
    if prior is not None:
        dist = prior.distance(shape)
        fg &= dist <= prior.radius
        probable_fg &= dist <= prior.radius
        background |= dist > cfg.prior_bg_factor * prior.radius
        foreground = np.where(fg, foreground, 0.0).astype(np.float32)

    seeds = np.full(shape, cv2.GC_PR_BGD, np.uint8)
    seeds[probable_fg] = cv2.GC_PR_FGD
    seeds[background] = cv2.GC_BGD
    sure_fg = fg
    if cfg.fg_seed_erode > 0:
        sure_fg = cv2.erode(fg.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=int(cfg.fg_seed_erode)) > 0
    seeds[sure_fg] = cv2.GC_FGD
    n_obj = int(np.isin(seeds, (cv2.GC_FGD, cv2.GC_PR_FGD)).sum())
    n_bg = int(np.isin(seeds, (cv2.GC_BGD, cv2.GC_PR_BGD)).sum())
    gc_pixels, mask = -1, None
    if n_obj >= MIN_SEEDS and n_bg >= MIN_SEEDS and cfg.grabcut_iterations > 0:
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        y0, y1, x0, x1 = _grabcut_box(seeds != cv2.GC_BGD, cfg.grabcut_margin)
        box = seeds[y0:y1, x0:x1].copy()
        bgr = np.ascontiguousarray(image[y0:y1, x0:x1, ::-1])
        cv2.setRNGSeed(0)  # GrabCut's k-means draws from OpenCV's global RNG: the same frame, the same mask
        try:
            cv2.grabCut(bgr, box, None, bgd, fgd, int(cfg.grabcut_iterations), cv2.GC_INIT_WITH_MASK)
            mask = np.zeros(shape, bool)
            mask[y0:y1, x0:x1] = (box == cv2.GC_FGD) | (box == cv2.GC_PR_FGD)
            gc_pixels = int(mask.sum())
        except cv2.error:
            mask = None
    if mask is not None and gc_pixels > cfg.min_mask_pixels:
        final, source = mask, "grabcut"
    else:
        final, source = fg.copy(), "foreground"
    return ApproxMask(
        mask=final,
        source=source,
        cam_raw=cam_raw,
        cam_norm=cam_norm,
        cam_thresh=cam_thresh,
        cam_mask=cam_cc,
        csm=csm_star,
        foreground=foreground,
        foreground_mask=fg,
        foreground_largest_cc=largest_component(fg),
        background=background,
        grabcut_pixels=gc_pixels,
    )
