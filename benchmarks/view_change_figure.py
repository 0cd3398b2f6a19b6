"""A picture of the Regressor's label-moving augmentations on a dataset with a mesh for evaluation:
training frames as they are, as a turned camera sees them (``turn_camera``: roll, pan, tilt) and with the
object moved along its ray (``move_along_ray``), each with the mesh's points projected at the moved label.

    python benchmarks/view_change_figure.py data/lmo8_alternate benchmarks/figures/view_changes_lmo.png
"""

from __future__ import annotations

import sys

import cv2
import numpy as np
import torch

from mfpose.data.augment import move_along_ray, random_camera_turns, turn_camera
from mfpose.data.dataset import Dataset
from mfpose.data.images import load_float_images
from mfpose.geometry import pose_compose, pose_inverse, project_points, quat_rotate
from mfpose.model.evaluate import reference
from mfpose.regressor.train import input_K

COLUMNS, SIZE = 4, (240, 320)


def main(data: str, out: str) -> None:
    ds = Dataset.load(data)
    frames = ds.select(split="train")[:: max(1, len(ds.select(split="train")) // COLUMNS)][:COLUMNS]
    images = load_float_images([ds.image_path(f) for f in frames], ds.image_size, SIZE)
    K = input_K(ds, SIZE)
    A = torch.tensor(
        np.stack([pose_compose(pose_inverse(ds.camera_to_robot), ds.origin_pose(f.object)) for f in frames])
    )
    labels = torch.tensor(np.stack([f.pose for f in frames]))
    gen = torch.Generator().manual_seed(1)
    rows = [
        (images, labels),
        turn_camera(images, labels, A, K, random_camera_turns(len(frames), gen, 20.0, 10.0), 0.5),
        move_along_ray(images, labels, A, K, torch.tensor([0.75, 1.25, 0.85, 1.15][: len(frames)]), 0.5),
    ]
    points = reference(ds, frames[0].object).surface(400)[0]
    tiles = []
    for imgs, labs in rows:
        row = []
        for img, label, a in zip(imgs, labs.numpy(), A.numpy()):
            tile = np.ascontiguousarray((img.permute(1, 2, 0).numpy() * 255).astype(np.uint8)[:, :, ::-1])
            pose = pose_compose(a, label)
            for u, v in project_points(quat_rotate(pose[3:], points) + pose[:3], K).round().astype(int):
                if 0 <= u < SIZE[1] and 0 <= v < SIZE[0]:
                    tile[v, u] = (0, 255, 0)
            row.append(tile)
        tiles.append(np.hstack(row))
    cv2.imwrite(out, np.vstack(tiles))
    print(f"wrote {out}: rows as recorded, turned (roll <= 20 deg, pan/tilt <= 10 deg), moved along the ray")


if __name__ == "__main__":
    main(*sys.argv[1:3])
