"""Object-centred crops for the orientation sibling (beyond the thesis, SPEC §10 / issue 5).

At 240x427 the held object covers ~40x40 px: two or three cells of a stride-16 feature map, too few to
see a handle's side. So the orientation sibling may instead look at a crop around the object, resized
to ``size`` x ``size`` (more pixels per object): the window is ``extent`` metres wide at the object's
depth, centred on the object's projection through the camera model. In training the centre comes
from the label (jittered, which is also the sibling's spatial augmentation); at inference from the
position sibling's own prediction, so no mask, CAM or robot state is needed.

A crop cuts away where in the image the object was, and with it the viewing ray: the same pose at the
image's centre and near its edge (the ray ~20° off the axis) looks turned by that angle. So with
``allocentric`` the orientation sibling learns the rotation as seen along the object's ray (the pose it
would have, looking the same, on the optical axis; Kundu et al. 2018, GDR-Net), and
:meth:`ObjectCropper.orientation` turns it back by the ray through the position the crop is centred on.
"""

from __future__ import annotations

import numpy as np
import torch
from torchvision.ops import roi_align

from mfpose.geometry import pose_compose, pose_inverse, project_points, quat_inverse, quat_multiply


class ObjectCropper:
    """Crops ``(B, 3, size, size)`` around objects at given label positions.

    ``K`` (3x3) is for the images as fed to the model (already scaled), ``camera_to_robot`` (7,) and
    ``origins`` ``{object: O (7,)}`` come from ``dataset.json``. ``allocentric``: the orientation sibling's
    rotations are taken along each object's viewing ray (:meth:`to_allocentric`).
    """

    def __init__(self, K, camera_to_robot, origins: dict, extent: float, size: int, allocentric: bool = False):
        self.K = np.asarray(K, dtype=np.float64)
        self.inv_cam = pose_inverse(np.asarray(camera_to_robot, dtype=np.float64))
        self.origins = {k: np.asarray(v, dtype=np.float64) for k, v in origins.items()}
        self.extent, self.size, self.allocentric = float(extent), int(size), bool(allocentric)

    def to_json(self) -> dict:
        return {
            "K": self.K.tolist(),
            "camera_to_robot": pose_inverse(self.inv_cam).tolist(),
            "origins": {k: v.tolist() for k, v in self.origins.items()},
            "extent": self.extent,
            "size": self.size,
            "allocentric": self.allocentric,
        }

    @classmethod
    def from_json(cls, d: dict) -> ObjectCropper:
        return cls(d["K"], d["camera_to_robot"], d["origins"], d["extent"], d["size"], d.get("allocentric", False))

    def _in_camera(self, positions: np.ndarray, objects: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """Label positions ``(B, 3)`` as camera-frame poses ``(B, 7)`` of the label frame's origin, and the
        label-to-camera poses ``(B, 7)`` (``camera_to_robot⁻¹ ∘ O``)."""
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        O = np.stack([self.origins[o] for o in objects]) if len(objects) else np.zeros((0, 7))
        to_cam = pose_compose(np.broadcast_to(self.inv_cam, O.shape), O)
        local = np.concatenate([positions, np.tile([0, 0, 0, 1.0], (len(positions), 1))], 1)
        return pose_compose(to_cam, local), to_cam

    def ray_turn(self, positions: np.ndarray, objects: list[str]) -> np.ndarray:
        """``(B, 4)`` quaternions ``W`` with ``q_allocentric = W ⊗ q_label``, for label positions ``(B, 3)``.

        ``V`` is the smallest rotation taking the optical axis onto the ray through the position, ``C``
        the label-to-camera rotation: ``W = C⁻¹ V⁻¹ C``, so the rotation stays in the label frame
        (identity on the optical axis).

        >>> c = ObjectCropper(np.eye(3), [0, 0, 0, 0, 0, 0, 1.0], {"o": [0, 0, 1.0, 0, 0, 0, 1]}, 0.2, 8)
        >>> np.allclose(c.ray_turn(np.zeros((1, 3)), ["o"]), [0, 0, 0, 1])
        True
        """
        in_cam, to_cam = self._in_camera(positions, objects)
        d = in_cam[:, :3] / np.linalg.norm(in_cam[:, :3], axis=1, keepdims=True)
        # half-way quaternion between z and d: [z × d, 1 + z·d], normalised
        v = np.stack([-d[:, 1], d[:, 0], np.zeros(len(d)), 1 + d[:, 2]], 1)
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        c = to_cam[:, 3:]
        return quat_multiply(quat_inverse(c), quat_multiply(quat_inverse(v), c))

    def to_allocentric(self, labels: torch.Tensor, objects: list[str]) -> torch.Tensor:
        """Labels ``(B, 7)`` with their rotations taken along their own rays (the positions unchanged)."""
        w = torch.as_tensor(self.ray_turn(labels[:, :3].detach().double().cpu().numpy(), objects), dtype=labels.dtype)
        return torch.cat([labels[:, :3], quat_multiply(w.to(labels.device), labels[:, 3:])], 1)

    def orientation(self, model, images: torch.Tensor, positions: np.ndarray, objects: list[str]) -> torch.Tensor:
        """The orientation sibling of ``model`` on the crops around label ``positions`` ``(B, 3)``: label-frame
        quaternions ``(B, 4)`` (turned back from the crop's ray when ``allocentric``)."""
        q = model.orientation(model.orientation_features(self.crop(images, self.boxes(positions, objects))))
        if not self.allocentric:
            return q
        w = torch.as_tensor(self.ray_turn(positions, objects), dtype=q.dtype, device=q.device)
        return quat_multiply(quat_inverse(w), q)

    def boxes(
        self, positions: np.ndarray, objects: list[str], jitter: float = 0.0, gen: torch.Generator | None = None
    ) -> torch.Tensor:
        """``(B, 5)`` roi boxes ``[index, x1, y1, x2, y2]`` around label positions ``(B, 3)`` of ``objects``.

        ``jitter`` shifts each centre by up to that fraction of the window and scales it by up to ``1 ± jitter``.
        """
        in_cam = self._in_camera(positions, objects)[0][:, :3]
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

    def window_change(self, start: np.ndarray, end: np.ndarray, objects: list[str]) -> np.ndarray:
        """``(B,)`` how far the crop window moves from label positions ``start`` to ``end`` ``(B, 3)``: the larger of
        its centre's shift as a fraction of its width and its change of scale ``|w_end / w_start - 1|``, the units
        of training's ``jitter`` (a crop moved by more than that shows the object as no training crop did).

        >>> c = ObjectCropper(np.eye(3), [0, 0, 0, 0, 0, 0, 1.0], {"o": [0, 0, 1.0, 0, 0, 0, 1]}, 0.2, 8)
        >>> moved = c.window_change(np.zeros((2, 3)), np.array([[0.02, 0, 0], [0, 0, 0.25]]), ["o"] * 2)
        >>> [round(float(v), 3) for v in moved]  # shifted by a tenth of the 0.2 m window; 1.25x as far
        [0.1, 0.2]
        """
        a, b = (self.boxes(p, objects).numpy().astype(np.float64) for p in (start, end))
        width = a[:, 3] - a[:, 1]
        shift = np.hypot(b[:, 1] + b[:, 3] - a[:, 1] - a[:, 3], b[:, 2] + b[:, 4] - a[:, 2] - a[:, 4]) / (2 * width)
        return np.maximum(shift, np.abs((b[:, 3] - b[:, 1]) / width - 1))

    def crop(self, images: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        """Bilinear crops ``(B, 3, size, size)``; outside the image is black (like the segmented inputs)."""
        return roi_align(images, boxes, output_size=self.size, spatial_scale=1.0, sampling_ratio=2, aligned=True)
