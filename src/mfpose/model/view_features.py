"""The posed training views' image features: do the model's surface points look the same in a frame, at a pose,
as in the training views that saw them? A pick among refined poses that the outline cannot tell apart.

Each view keeps the frozen ImageNet efficientnet_lite0's stride-8 feature map of its whole image (each cell's
feature L2-normalised), on the cells around its mask's box, with its pose in the camera and its ``K``; saved as
``MODEL/view_features.npz``. :class:`mfpose.refine.agreement.ViewAgreement` compares a frame with them.

Conventions: poses ``(7,)`` object in the OpenCV camera ``[x, y, z, qx, qy, qz, qw]``; ``K`` (3, 3); images
``(H, W, 3)`` uint8; pixel ``i`` spans ``[i, i + 1)``, feature cell ``j`` the pixels ``[8j, 8j + 8)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mfpose.data.masks import largest_region
from mfpose.io import write_npz

FILE = "view_features.npz"
BACKBONE = ("efficientnet_lite0", "stride8")
STRIDE = 8
MARGIN_CELLS = 2  # around a view's mask box: a model fatter than the mask still lands on stored cells


class FeatureMap:
    """The frozen base as a dense describer: RGB uint8 ``(H, W, 3)`` -> ``(ceil(H/8), ceil(W/8), C)`` float32,
    each cell's feature of unit length."""

    def __init__(self):
        from mfpose.backbones import load_backbone

        self.net = load_backbone(*BACKBONE).eval()

    def __call__(self, image: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            x = torch.tensor(image).permute(2, 0, 1)[None].float() / 255  # a copy: images may be read-only
            (f,) = self.net.features(x, (BACKBONE[1],))
            return torch.nn.functional.normalize(f[0], dim=0).permute(1, 2, 0).contiguous().numpy()


@dataclass
class ViewFeatures:
    """The training views' feature windows: view ``i``'s ``poses[i]`` (7,), ``K[i]`` (3, 3), ``image_cells[i]``
    (its whole map's h, w), ``boxes[i]`` (x0, y0, w, h) in cells and its cells ``windows[i]`` (h, w, C)."""

    poses: np.ndarray
    K: np.ndarray
    image_cells: np.ndarray
    boxes: np.ndarray
    windows: list[np.ndarray]
    describer: FeatureMap | None = None

    @classmethod
    def build(cls, views) -> ViewFeatures:
        """The features of posed ``views`` (:class:`mfpose.model.View`, with images and masks of 20+ pixels)."""
        views = [v for v in views if v.image is not None and v.mask.sum() >= 20]
        describer = FeatureMap() if views else None
        poses, Ks, image_cells, boxes, windows = [], [], [], [], []
        for v in views:
            cells = describer(v.image)
            ys, xs = np.nonzero(largest_region(v.mask))
            x0, y0 = max(xs.min() // STRIDE - MARGIN_CELLS, 0), max(ys.min() // STRIDE - MARGIN_CELLS, 0)
            x1 = min(xs.max() // STRIDE + 1 + MARGIN_CELLS, cells.shape[1])
            y1 = min(ys.max() // STRIDE + 1 + MARGIN_CELLS, cells.shape[0])
            poses.append(v.pose)
            Ks.append(v.K)
            image_cells.append(cells.shape[:2])
            boxes.append((x0, y0, x1 - x0, y1 - y0))
            windows.append(cells[y0:y1, x0:x1].astype(np.float16))
        return cls(
            np.array(poses, np.float64).reshape(-1, 7),
            np.array(Ks, np.float64).reshape(-1, 3, 3),
            np.array(image_cells, np.int64).reshape(-1, 2),
            np.array(boxes, np.int64).reshape(-1, 4),
            windows,
            describer,
        )

    def save(self, folder: Path | str) -> Path:
        flat = np.concatenate([w.reshape(-1, w.shape[-1]) for w in self.windows]) if self.windows else np.zeros((0, 1))
        return write_npz(
            Path(folder) / FILE,
            poses=self.poses,
            K=self.K,
            image_cells=self.image_cells,
            boxes=self.boxes,
            cells=flat.astype(np.float16),
            backbone=np.array("/".join(BACKBONE)),
        )

    @classmethod
    def load(cls, folder: Path | str) -> ViewFeatures | None:
        """The views saved in a model folder; ``None`` when it has none; a ``ValueError`` naming a broken file."""
        path = Path(folder) / FILE
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                poses, K, image_cells, boxes = (z[k] for k in ("poses", "K", "image_cells", "boxes"))
                flat, backbone = z["cells"].astype(np.float32), str(z["backbone"])
            n = len(poses)
            shapes = (poses.shape, K.shape, boxes.shape, image_cells.shape)
            ok = shapes == ((n, 7), (n, 3, 3), (n, 4), (n, 2))
            sizes = boxes[:, 2] * boxes[:, 3]
            if not ok or sizes.sum() != len(flat) or backbone != "/".join(BACKBONE):
                raise ValueError
        except Exception as e:  # noqa: BLE001  (zip, key, shape and format errors alike)
            raise ValueError(f"{path}: not a file of training-view features ({type(e).__name__})") from None
        ends = np.cumsum(sizes)
        windows = [flat[e - s : e].reshape(h, w, -1) for e, s, (_, _, w, h) in zip(ends, sizes, boxes)]
        return cls(poses.astype(np.float64), K.astype(np.float64), image_cells, boxes, windows)

    def describe(self, image: np.ndarray) -> np.ndarray:
        """A frame's feature map (:class:`FeatureMap`)."""
        if self.describer is None:
            self.describer = FeatureMap()
        return self.describer(image)


__all__ = ["ViewFeatures", "FeatureMap", "FILE", "STRIDE"]
