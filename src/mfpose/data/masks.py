"""The one reader of mask files: PNG, object = 255 (anything above 127), background = 0; and the largest region of a
mask, which refinement and retrieval both take."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mfpose.data.schema import DatasetError


def read_mask(
    path: Path | str,
    size: tuple[int, int] | None = None,
    error: type[Exception] = DatasetError,
    what: str = "mask",
    hint: str = "",
) -> np.ndarray:
    """The mask in ``path`` as ``(H, W)`` bool; ``error`` with one sentence naming the file (and ``what``
    it is) when it is missing, unreadable or not ``size`` ``(H, W)``; ``hint`` ends it (what to do)."""
    import cv2

    path = Path(path)
    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
    tail = f"; {hint}" if hint else ""
    if mask is None:
        raise error(f"{path}: {what} is missing or unreadable{tail}")
    if size is not None and mask.shape != tuple(size):
        raise error(f"{path}: {what} is {mask.shape[0]}x{mask.shape[1]}, the images are {size[0]}x{size[1]}{tail}")
    return mask > 127


def largest_region(mask: np.ndarray) -> np.ndarray:
    """``mask`` ``(H, W)``'s largest 8-connected region, bool; all False for an empty mask.

    >>> m = np.zeros((4, 6), bool); m[0, 0] = True; m[1:3, 2:5] = True
    >>> int(largest_region(m).sum())
    6
    """
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n < 2:
        return np.zeros(mask.shape, bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
