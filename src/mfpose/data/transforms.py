"""Image tensors and the augmentations of the thesis (colour; random scale + pad-crop; mirror).

Images are float tensors in ``[0, 1]``, ``(B, 3, H, W)``. Every random transform takes a
``torch.Generator`` so that a run is reproducible from its seed.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from mfpose.data.dataset import read_image_checked


def load_images(paths: Sequence[Path], size: tuple[int, int], out_size: tuple[int, int] | None = None) -> torch.Tensor:
    """Read RGB images (checked: present, decodable, ``size``) into ``(N, 3, h, w)`` floats in ``[0, 1]``.

    ``out_size`` resizes them (area interpolation) for a smaller training profile.
    """
    arrays = [read_image_checked(Path(p), size) for p in paths]
    x = torch.from_numpy(np.stack(arrays)).permute(0, 3, 1, 2).float().div_(255) if arrays else torch.zeros(0, 3, *size)
    if out_size is not None and tuple(out_size) != tuple(size):
        x = F.interpolate(x, size=out_size, mode="area")
    return x


def colour_jitter(x: torch.Tensor, gen: torch.Generator, brightness: float = 0.25, contrast: float = 0.25,
                  saturation: float = 0.25, hue: float = 0.04) -> torch.Tensor:  # fmt: skip
    """Random brightness, contrast, saturation and hue per image (thesis §4.3.3), ``(B, 3, H, W)``."""
    from torchvision.transforms.v2 import functional as TF

    out = []
    for img in x:
        r = torch.rand(4, generator=gen) * 2 - 1
        img = TF.adjust_brightness(img, 1 + brightness * r[0].item())
        img = TF.adjust_contrast(img, 1 + contrast * r[1].item())
        img = TF.adjust_saturation(img, 1 + saturation * r[2].item())
        img = TF.adjust_hue(img, hue * r[3].item())
        out.append(img.clamp(0, 1))
    return torch.stack(out) if out else x


def scale_pad_crop(x: torch.Tensor, gen: torch.Generator, scale: tuple[float, float] = (0.85, 1.15), pad: float = 0.1) -> torch.Tensor:
    """Random scale, then zero-pad by ``pad`` of the size and crop back to ``(H, W)`` at a random place."""
    b, c, h, w = x.shape
    out = torch.zeros_like(x)
    ph, pw = int(round(pad * h)), int(round(pad * w))
    for i in range(b):
        s = scale[0] + (scale[1] - scale[0]) * torch.rand(1, generator=gen).item()
        sh, sw = max(1, int(round(h * s))), max(1, int(round(w * s)))
        img = F.interpolate(x[i : i + 1], size=(sh, sw), mode="bilinear", align_corners=False)
        canvas = torch.zeros(1, c, max(sh, h) + 2 * ph, max(sw, w) + 2 * pw)
        oy, ox = (canvas.shape[2] - sh) // 2, (canvas.shape[3] - sw) // 2
        canvas[..., oy : oy + sh, ox : ox + sw] = img
        y0 = int(torch.randint(0, canvas.shape[2] - h + 1, (1,), generator=gen))
        x0 = int(torch.randint(0, canvas.shape[3] - w + 1, (1,), generator=gen))
        out[i] = canvas[0, :, y0 : y0 + h, x0 : x0 + w]
    return out
