"""An index of the training views for retrieval: which posed training view looks most like a frame.

Each view's object (the pixels of its mask's largest region, background black), cut to a square around
that region's box and resized to ``size`` pixels, is described by the frozen ImageNet efficientnet_lite0's
stride-16 feature map with its layout kept (each location's feature L2-normalised, the map flattened and
L2-normalised: where the mug's handle is counts, which an average over the map throws away);
``RetrievalBank.nearest`` gives the poses of the ``k`` views whose descriptors have the highest cosine
similarity to the frame's. Saved as ``MODEL/retrieval.npz`` (``features`` (N, D) float16, ``poses`` (N, 7)
in each view's camera, ``size``, ``descriptor``). An index of another descriptor (an older mfpose's) loads
with its ``descriptor`` named; :class:`~mfpose.refine.Refiner` does not query it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mfpose.data.masks import largest_region
from mfpose.io import write_npz

BANK = "retrieval.npz"
BACKBONE = ("efficientnet_lite0", "stride16")
DESCRIPTOR = "stride16-layout"  # what the features are; an index of another one is not compared with


def segmented_crop(image: np.ndarray, mask: np.ndarray, size: int) -> np.ndarray:
    """``(size, size, 3)`` uint8: the pixels of ``mask``'s largest region (8-connected; background black) in a
    square around its box. (A Segmenter's specks far off in a new room would otherwise widen the box and
    shrink the object to a few pixels of the crop.)"""
    import cv2

    mask = largest_region(mask)
    ys, xs = np.nonzero(mask)
    cy, cx = (ys.min() + ys.max() + 1) / 2, (xs.min() + xs.max() + 1) / 2
    half = 0.6 * max(np.ptp(ys), np.ptp(xs)) + 2
    s = size / (2 * half)
    M = np.array([[s, 0, size / 2 - cx * s], [0, s, size / 2 - cy * s]])
    return cv2.warpAffine(image * mask[..., None].astype(image.dtype), M, (size, size), flags=cv2.INTER_AREA)


class Describer:
    """The frozen base as a descriptor of segmented crops: uint8 ``(B, S, S, 3)`` -> ``(B, D)`` unit rows."""

    def __init__(self):
        from mfpose.backbones import load_backbone

        self.net = load_backbone(*BACKBONE).eval()

    def __call__(self, crops: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            x = torch.as_tensor(crops).permute(0, 3, 1, 2).float() / 255
            (f,) = self.net.features(x, (BACKBONE[1],))
            return torch.nn.functional.normalize(torch.nn.functional.normalize(f, dim=1).flatten(1), dim=1).numpy()


@dataclass
class RetrievalBank:
    """Descriptors ``features`` (N, D) of training views and their ``poses`` (N, 7) in the camera."""

    features: np.ndarray
    poses: np.ndarray
    size: int
    describer: Describer | None = None
    descriptor: str = DESCRIPTOR

    @classmethod
    def build(cls, views, size: int, batch: int = 32) -> RetrievalBank:
        """The bank of posed ``views`` (:class:`mfpose.model.View` with images and masks)."""
        views = [v for v in views if v.image is not None and v.mask.sum() >= 20]
        describer = Describer()
        crops = [segmented_crop(v.image, v.mask, size) for v in views]
        features = (
            np.concatenate([describer(np.stack(crops[i : i + batch])) for i in range(0, len(crops), batch)])
            if crops
            else np.zeros((0, 1), np.float32)
        )
        return cls(
            features.astype(np.float32),
            np.stack([v.pose for v in views]) if views else np.zeros((0, 7)),
            size,
            describer,
        )

    def save(self, folder: Path | str) -> Path:
        return write_npz(
            Path(folder) / BANK,
            features=self.features.astype(np.float16),
            poses=self.poses,
            size=self.size,
            descriptor=self.descriptor,
        )

    @classmethod
    def load(cls, folder: Path | str) -> RetrievalBank | None:
        """The bank saved in a model folder; ``None`` when it has none; a ``ValueError`` naming a broken one."""
        path = Path(folder) / BANK
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                features, poses, size = z["features"].astype(np.float32), z["poses"].astype(np.float64), int(z["size"])
                # before the descriptor was saved, indexes held the pooled stride-16 and -32 features
                descriptor = str(z["descriptor"]) if "descriptor" in z.files else "pooled-stride16+32"
        except Exception as e:  # noqa: BLE001  (zip, key and format errors alike)
            raise ValueError(f"{path}: not a retrieval index ({type(e).__name__})") from None
        if features.ndim != 2 or poses.shape != (len(features), 7):
            raise ValueError(f"{path}: not a retrieval index (features {features.shape}, poses {poses.shape})")
        return cls(features, poses, size, descriptor=descriptor)

    def nearest(self, image: np.ndarray, mask: np.ndarray, k: int) -> np.ndarray:
        """The camera poses ``(k, 7)`` of the ``k`` training views most like the frame's segmented object."""
        if self.describer is None:
            self.describer = Describer()
        if not len(self.features) or mask.sum() < 20:
            return np.zeros((0, 7))
        d = self.describer(segmented_crop(image, mask, self.size)[None])[0]
        return self.poses[np.argsort(-(self.features @ d))[:k]]


__all__ = ["RetrievalBank", "segmented_crop", "BANK", "DESCRIPTOR"]
