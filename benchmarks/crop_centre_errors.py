"""How much of a cropping Regressor's orientation error comes from where its crop sits (RESULTS, issue 14).

The orientation sibling reads a crop centred on the position sibling's prediction; in training it is
centred on the label, jittered by ``crop_jitter`` of the window. This prints each run's errors with
the crop where the run puts it and centred on the true position (an oracle), and the first one's
orientation error in bins of how far its crop centre is off, as a fraction of the window::

    python benchmarks/crop_centre_errors.py data/v64 mug runs/c64s0 runs/c64s1
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from mfpose.data.dataset import Dataset
from mfpose.data.images import load_float_images
from mfpose.evaluation.metrics import pose_error_summary
from mfpose.geometry import rotation_error_deg
from mfpose.regressor.predict import image_paths, input_size, load_regressor, predict_poses

BINS = (0.0, 0.05, 0.1, 0.2, 0.3, np.inf)


def crop_offset(cropper, pred: np.ndarray, true: np.ndarray, obj: str) -> np.ndarray:
    """``(N,)`` distance between the crop centres at ``pred`` and ``true`` positions, in windows."""
    a, b = (cropper.boxes(p[:, :3], [obj] * len(p)).numpy() for p in (pred, true))
    centre = lambda boxes: (boxes[:, 1:3] + boxes[:, 3:5]) / 2  # noqa: E731
    return np.linalg.norm(centre(a) - centre(b), axis=1) / (b[:, 3] - b[:, 1])


def main(data: str, obj: str, runs: list[str]) -> None:
    ds = Dataset.load(data)
    for split in ("test", "test2_bg", "test2"):
        frames = ds.select(split, [obj])
        truth = Dataset.poses(frames)
        cells, binned = [], None
        for i, run in enumerate(runs):
            model, cfg, norm, cropper = load_regressor(run)
            if cropper is None:
                sys.exit(f"{run}: this Regressor has no orientation crop (--orientation-crop)")
            images = load_float_images(image_paths(ds, frames, cfg), ds.image_size, input_size(ds, cfg))
            own = predict_poses(model, norm, images, cropper, [obj] * len(frames))
            oracle = predict_poses(model, norm, images, cropper, [obj] * len(frames), crop_positions=truth[:, :3])
            s, o = pose_error_summary(own, truth), pose_error_summary(oracle, truth)
            cells.append(f"{s['orientation_deg_mean']:.2f}° -> {o['orientation_deg_mean']:.2f}°")
            if i == 0:
                off = crop_offset(cropper, own, truth, obj)
                err = rotation_error_deg(own[:, 3:], truth[:, 3:])
                which = np.digitize(off, BINS) - 1
                binned = [
                    f"{BINS[k]:g}-{BINS[k + 1]:g}: {err[which == k].mean():.1f}° ({(which == k).sum()})"
                    for k in range(len(BINS) - 1)
                    if (which == k).any()
                ]
                binned.insert(0, f"median offset {np.median(off):.3f}")
        print(f"{split}: own crop -> true-position crop: {' | '.join(cells)}")
        print(f"  {runs[0]} by crop offset (windows): {'; '.join(binned)}")


if __name__ == "__main__":
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    torch.set_num_threads(2)
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
