"""Rendered training views (issue 14): the self-built model at orientations around and beyond the
training frames', written as a dataset of their own for the Regressor (``mfpose model views``, then
``mfpose regress train --rendered-views DIR``).

A view takes a random training frame's label and turns the object about its own origin by a random
rotation of up to ``max_deg`` (axis uniform on the sphere, angle uniform), so the object stays where
that frame had it in the image and shows orientations the grasps never gave. The picture is the
model's points splatted on black (like a segmented image) or, with photos, on a random crop of one
(like a raw image). No robot held a rendered object: a view's ``E`` columns hold the object's pose in
the robot frame (``O ∘ label``), its split is ``train``, its environment ``rendered``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from mfpose.data.contact_sheet import label_in_camera
from mfpose.data.dataset import NOCLASS, Dataset, Frame, new_info
from mfpose.geometry import pose_compose
from mfpose.io import write_image, write_json
from mfpose.model.object_model import ModelError, ObjectModel
from mfpose.model.render import render_points

VIEWS_CARD = "views.json"


def turned_labels(labels: np.ndarray, count: int, max_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``(count, 7)`` labels: random rows of ``labels`` ``(N, 7)`` (x, y, z, qx, qy, qz, qw), each rotation
    turned in the object's frame (about its origin) by a random rotation of angle ``≤ max_deg``.

    >>> turned_labels(np.array([[0, 0, 0.5, 0, 0, 0, 1.0]]), 3, 30.0, np.random.default_rng(0)).shape
    (3, 7)
    """
    labels = np.asarray(labels, float)
    if labels.ndim != 2 or labels.shape[1] != 7 or not len(labels):
        raise ValueError(f"labels must be (N >= 1, 7), not {labels.shape}")
    pick = rng.integers(0, len(labels), count)
    axis = rng.normal(size=(count, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.radians(rng.uniform(0.0, max_deg, count))
    turned = Rotation.from_quat(labels[pick, 3:]) * Rotation.from_rotvec(axis * angle[:, None])
    return np.concatenate([labels[pick, :3], turned.as_quat()], axis=1)


def render_view(model: ObjectModel, K: np.ndarray, pose_cam: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(H, W, 3)`` uint8: the model's coloured points at ``pose_cam`` (7,) in the camera, on black; each
    point covers about one voxel's footprint at the object's depth, so the surface has no holes."""
    voxel = float(model.card.get("voxel_mm", 2.0)) / 1000
    splat = 1 + math.ceil(float(K[0, 0]) * voxel / max(float(pose_cam[2]), 1e-3))
    return render_points(model.vertices, model.colours, K, pose_cam, size, background=(0, 0, 0), splat=splat)


def write_rendered_views(
    ds: Dataset,
    model: ObjectModel,
    obj: str,
    out: Path,
    count: int,
    max_deg: float,
    seed: int = 0,
    backgrounds: list[torch.Tensor] | None = None,
    progress=None,
) -> Dataset:
    """Render ``count`` views of ``obj`` turned up to ``max_deg`` from its ``train`` frames' labels into the
    dataset folder ``out`` (images, ``frames.csv``, ``dataset.json`` with ``ds``'s camera, ``views.json``);
    with ``backgrounds`` (photos, :func:`mfpose.regressor.train.load_backgrounds`) on a random crop of one."""
    from mfpose.data.augment import paste_on_backgrounds

    frames = [f for f in ds.select("train", [obj]) if f.pose is not None]
    if not frames:
        raise ModelError(f"{ds.root}: no {obj} training frames with a label to render views around")
    if label_in_camera(ds, frames[0]) is None:
        raise ModelError(f"{ds.root / 'dataset.json'}: rendered views need the camera model (K, camera_to_robot, O)")
    O = ds.origin_pose(obj)
    labels = turned_labels(Dataset.poses(frames), count, max_deg, np.random.default_rng(seed))
    gen = torch.Generator().manual_seed(seed)
    views = []
    for i, label in enumerate(labels):
        view = Frame(
            f"view-{i:05d}", f"images/{i:05d}.png", obj, 1, 0, "rendered", "train", pose_compose(O, label), label
        )
        image = render_view(model, ds.K, label_in_camera(ds, view), ds.image_size)
        if backgrounds:
            x = torch.from_numpy(image.transpose(2, 0, 1).copy()).float()[None] / 255
            x = paste_on_backgrounds(x, (x.amax(1, keepdim=True) > 0).float(), backgrounds, gen)
            image = (x[0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        write_image(out / view.image, image)
        views.append(view)
        if progress:
            progress()
    info = new_info([NOCLASS, obj], ds.image_size, ds.K, ds.camera_to_robot, {obj: O}, "rendered")
    rendered = Dataset(Path(out), info, views, [])
    rendered.save()
    card = {"data": str(ds.root), "object": obj, "count": count, "max_deg": max_deg, "seed": seed}
    write_json(Path(out) / VIEWS_CARD, {**card, "backgrounds": bool(backgrounds)})
    return rendered


__all__ = ["turned_labels", "render_view", "write_rendered_views", "VIEWS_CARD"]
