"""Object-centred crops for the orientation sibling (beyond the thesis, SPEC §10 / issue 5).

At 240x427 the held object covers ~40x40 px: two or three cells of a stride-16 feature map, too few to
see a handle's side. So the orientation sibling may instead look at a crop around the object, resized
to ``size`` x ``size`` (more pixels per object): the window is ``extent`` metres wide at the object's
depth, centred on the object's projection through the camera model. In training the centre comes
from the label (jittered, which is also the sibling's spatial augmentation); at inference from the
position sibling's own prediction, so no mask, CAM or robot state is needed.
"""

from __future__ import annotations

import numpy as np
import torch
from torchvision.ops import roi_align

from mfpose.geometry import pose_compose, pose_inverse, project_points


class ObjectCropper:
    """Crops ``(B, 3, size, size)`` around objects at given label positions.

    ``K`` (3x3) is for the images as fed to the model (already scaled), ``camera_to_robot`` (7,) and
    ``origins`` ``{object: O (7,)}`` come from ``dataset.json``.
    """

    def __init__(self, K, camera_to_robot, origins: dict, extent: float, size: int):
        self.K = np.asarray(K, dtype=np.float64)
        self.inv_cam = pose_inverse(np.asarray(camera_to_robot, dtype=np.float64))
        self.origins = {k: np.asarray(v, dtype=np.float64) for k, v in origins.items()}
        self.extent, self.size = float(extent), int(size)

    def to_json(self) -> dict:
        return {
            "K": self.K.tolist(),
            "camera_to_robot": pose_inverse(self.inv_cam).tolist(),
            "origins": {k: v.tolist() for k, v in self.origins.items()},
            "extent": self.extent,
            "size": self.size,
        }

    @classmethod
    def from_json(cls, d: dict) -> ObjectCropper:
        return cls(d["K"], d["camera_to_robot"], d["origins"], d["extent"], d["size"])

    def boxes(
        self, positions: np.ndarray, objects: list[str], jitter: float = 0.0, gen: torch.Generator | None = None
    ) -> torch.Tensor:
        """``(B, 5)`` roi boxes ``[index, x1, y1, x2, y2]`` around label positions ``(B, 3)`` of ``objects``.

        ``jitter`` shifts each centre by up to that fraction of the window and scales it by up to ``1 ± jitter``.
        """
        positions = np.asarray(positions, dtype=np.float64)
        O = np.stack([self.origins[o] for o in objects])
        local = np.concatenate([positions, np.tile([0, 0, 0, 1.0], (len(positions), 1))], 1)
        in_cam = pose_compose(np.broadcast_to(self.inv_cam, O.shape), pose_compose(O, local))[:, :3]
        depth = np.clip(in_cam[:, 2], 0.05, None)
        centre = project_points(in_cam, self.K)
        half = 0.5 * self.extent * self.K[0, 0] / depth
        if jitter > 0:
            r = torch.rand(len(positions), 3, generator=gen).numpy() * 2 - 1
            centre = centre + r[:, :2] * jitter * 2 * half[:, None]
            half = half * (1 + jitter * r[:, 2])
        b = np.stack(
            [
                np.arange(len(positions)),
                centre[:, 0] - half,
                centre[:, 1] - half,
                centre[:, 0] + half,
                centre[:, 1] + half,
            ],
            1,
        )
        return torch.tensor(b, dtype=torch.float32)

    def crop(self, images: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """Bilinear crops ``(B, 3, size, size)``; outside the image is black (like the segmented inputs)."""
        return roi_align(images, boxes, output_size=self.size, spatial_scale=1.0, sampling_ratio=2, aligned=True)
