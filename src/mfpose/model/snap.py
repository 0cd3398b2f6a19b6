"""Masks snapped onto the image's edges (GrabCut): before they carve the model, and before refinement compares it.

The Segmenter's masks are soft at the object's outline: on the seed-0 collection they cover 1.16-1.19x the
visible mug (IoU 0.80) and 1.02-1.05x the pitcher (0.91-0.93). GrabCut, seeded with the mask (its core eroded by
``band_px``: the object; the mask: probably the object; a ring ``2 * band_px`` wide around it: probably
background; its holes and beyond the ring: background), moves the border onto the image's colour edges: IoU
0.89 and 0.97-0.98 at one iteration. Holes stay background: GrabCut's smoothness fills a handle's hole, which shows the
turn. Only the window around the mask's largest part is cut: the specks a Segmenter leaves in a new room
would make it ten times larger. What it gains and costs end to end: benchmarks/RESULTS.md, "The masks snapped
onto the image's edges" (the pitcher gains on every split; the mug's position gains, its turn does not).
"""

from __future__ import annotations

import numpy as np

MIN_CORE_PIXELS = 20  # GrabCut needs pixels of both kinds to fit its colour models


def snap_mask(image: np.ndarray, mask: np.ndarray, iterations: int, band_px: int = 2) -> np.ndarray:
    """``mask`` ``(H, W)`` bool snapped onto RGB uint8 ``image`` ``(H, W, 3)`` by ``iterations`` of GrabCut: a
    border wrong by less than ``band_px`` moves onto the image's edge. ``mask`` itself where there is too little
    of it to cut (its eroded core under 20 pixels) or ``iterations`` is 0. Deterministic (OpenCV's RNG reseeded).

    >>> image = np.zeros((40, 40, 3), np.uint8); image[10:30, 10:30] = 200
    >>> mask = np.zeros((40, 40), bool); mask[8:32, 8:32] = True   # two pixels too wide all round
    >>> int(snap_mask(image, mask, 2).sum())
    400
    """
    import cv2

    if mask.shape != image.shape[:2]:
        raise ValueError(f"the mask is {mask.shape}, the image {image.shape[:2]}")
    if iterations <= 0:
        return mask
    band = max(int(band_px), 1)
    m = mask.astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n < 2:
        return mask
    x, y, w, h = stats[1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])), :4]
    pad = 2 * band + 2
    y0, y1 = max(y - pad, 0), min(y + h + pad, mask.shape[0])
    x0, x1 = max(x - pad, 0), min(x + w + pad, mask.shape[1])
    window = m[y0:y1, x0:x1]
    core = cv2.erode(window, np.ones((2 * band + 1,) * 2, np.uint8))
    ring = cv2.dilate(window, np.ones((4 * band + 1,) * 2, np.uint8))
    if core.sum() < MIN_CORE_PIXELS or (ring == 0).sum() + (ring - window).sum() < MIN_CORE_PIXELS:
        return mask
    seeds = np.full(window.shape, cv2.GC_BGD, np.uint8)
    seeds[ring > 0] = cv2.GC_PR_BGD
    seeds[window > 0] = cv2.GC_PR_FGD
    seeds[core > 0] = cv2.GC_FGD
    seeds[_holes(window)] = cv2.GC_BGD  # a handle's hole: GrabCut's smoothness would fill it
    cv2.setRNGSeed(0)  # GrabCut's k-means draws from OpenCV's global RNG: the same frame, the same mask
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        picture = np.ascontiguousarray(image[y0:y1, x0:x1])
        cv2.grabCut(picture, seeds, None, bgd, fgd, int(iterations), cv2.GC_INIT_WITH_MASK)
    except cv2.error:  # a colour model it cannot fit (a flat window): the mask as it was
        return mask
    snapped = mask.copy()
    snapped[y0:y1, x0:x1] = (seeds == cv2.GC_FGD) | (seeds == cv2.GC_PR_FGD)
    return snapped


def _holes(mask: np.ndarray) -> np.ndarray:
    """The background pixels that ``mask`` (uint8, 0/1) encloses: those not joined to the window's border."""
    import cv2

    outside = np.pad(1 - mask, 1, constant_values=1)  # background, framed so that the border's is one region
    cv2.floodFill(outside, None, (0, 0), 2)
    return outside[1:-1, 1:-1] == 1


__all__ = ["snap_mask"]
