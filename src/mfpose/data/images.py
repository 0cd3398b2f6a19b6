"""A dataset's images as tensors, two ways: uint8 (the Labeler and Segmenter keep thousands in memory
and augment each batch) and float in ``[0, 1]`` (the Regressor and its evaluation, resized by area)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mfpose.data.dataset import Dataset, DatasetError, Frame, read_image_checked


def load_uint8_images(
    ds: Dataset,
    frames: Sequence[Frame],
    size: tuple[int, int] | None = None,
    progress: Callable[[int], None] | None = None,
) -> torch.Tensor:
    """``(N, 3, H, W)`` uint8 images of ``frames``, resized to ``size`` (H, W; OpenCV area) when given;
    ``progress(1)`` after each."""
    import cv2

    out = None
    for i, f in enumerate(frames):
        img = read_image_checked(ds.image_path(f), ds.image_size)
        if size is not None and img.shape[:2] != tuple(size):
            img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)
        if out is None:
            out = torch.empty((len(frames), 3, *img.shape[:2]), dtype=torch.uint8)
        out[i] = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))
        if progress:
            progress(1)
    if out is None:
        raise DatasetError(f"{ds.root}: no images to load")
    return out


def load_float_images(
    paths: Sequence[Path], size: tuple[int, int], out_size: tuple[int, int] | None = None
) -> torch.Tensor:
    """Read RGB images (checked: present, decodable, ``size``) into ``(N, 3, h, w)`` floats in ``[0, 1]``.

    ``out_size`` resizes them (area interpolation) for a smaller training profile.
    """
    arrays = [read_image_checked(Path(p), size) for p in paths]
    x = torch.from_numpy(np.stack(arrays)).permute(0, 3, 1, 2).float().div_(255) if arrays else torch.zeros(0, 3, *size)
    if out_size is not None and tuple(out_size) != tuple(size):
        x = F.interpolate(x, size=out_size, mode="area")
    return x


__all__ = ["load_uint8_images", "load_float_images"]
