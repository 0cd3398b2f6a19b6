"""How much of a Segmented Regressor's error its masks cause (RESULTS, issue 14): the runs' mean errors
on the Segmenter's images and on the raw images cut by the simulator's masks (an oracle Segmenter)::

    python benchmarks/oracle_mask_errors.py data/v64 mug runs/shared64/sol-mug/segmented runs/c64s0 runs/c64s1
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from mfpose.data.dataset import Dataset
from mfpose.data.ground_truth import load_gt_mask
from mfpose.data.images import load_float_images
from mfpose.data.paths import frame_output
from mfpose.evaluation.metrics import pose_error_summary
from mfpose.regressor.predict import load_regressor, predict_poses


def errors(regressor, images: torch.Tensor, truth: np.ndarray, obj: str) -> tuple[float, float]:
    """Mean position (cm) and orientation (deg) error of a loaded Regressor on ``images``."""
    model, _, norm, cropper = regressor
    s = pose_error_summary(predict_poses(model, norm, images, cropper, [obj] * len(images)), truth)
    return s["position_cm_mean"], s["orientation_deg_mean"]


def main(data: str, obj: str, segmented: str, runs: list[str]) -> None:
    ds = Dataset.load(data)
    regressors = [load_regressor(run) for run in runs]
    for split in ("test", "test2", "test2_bg"):
        frames = ds.select(split, [obj])
        truth = Dataset.poses(frames)
        raw = load_float_images([ds.image_path(f) for f in frames], ds.image_size)
        masks = torch.from_numpy(np.stack([load_gt_mask(ds.root, f) for f in frames])).float()[:, None]
        inputs = {
            "Segmenter": load_float_images([frame_output(segmented, ".", f) for f in frames], ds.image_size),
            "simulator's masks": raw * masks,
        }
        cells = []
        for name, images in inputs.items():
            cm, deg = np.mean([errors(r, images, truth, obj) for r in regressors], axis=0)
            cells.append(f"{name} {cm:.2f} cm / {deg:.2f}°")
        print(f"{split}: {' | '.join(cells)}")


if __name__ == "__main__":
    if len(sys.argv) < 5:
        sys.exit(__doc__)
    torch.set_num_threads(2)
    main(sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:])
