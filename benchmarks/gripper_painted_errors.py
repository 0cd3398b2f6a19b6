"""How much the Regressors take from the gripper (RESULTS, issue 14): the runs' mean errors on their own
inputs and on the same inputs with the robot's pixels painted out (``gt_robot/`` of ``collect sim
--robot-masks``, the gripper at its kinematic pose). Raw-image runs (Baseline) get the robot inpainted
from its surroundings (OpenCV's Telea); Segmented runs get it cut from the Segmenter's images (black,
as their background). The runs' frames must be the collection's (re-collect it with the flag: the
frames come out the same)::

    python benchmarks/gripper_painted_errors.py data/v64g mug runs/b64 runs/c64s0
"""

from __future__ import annotations

import sys
from collections import defaultdict

import cv2
import numpy as np
import torch

from mfpose.data.dataset import Dataset
from mfpose.data.ground_truth import load_gt_robot_mask
from mfpose.data.images import load_float_images
from mfpose.data.paths import frame_output
from mfpose.evaluation.metrics import pose_error_summary
from mfpose.regressor.predict import load_regressor, predict_poses


def painted(images: torch.Tensor, robot: np.ndarray, segmented: bool) -> torch.Tensor:
    """``images`` ``(N, 3, H, W)`` with the pixels of ``robot`` ``(N, H, W)`` (grown by 1 px) painted out."""
    out = []
    for image, mask in zip(images, robot):
        mask = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8))
        rgb = (image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        rgb = rgb * (1 - mask[..., None]) if segmented else cv2.inpaint(rgb, mask, 5, cv2.INPAINT_TELEA)
        out.append(torch.from_numpy(rgb).permute(2, 0, 1).float() / 255)
    return torch.stack(out)


def main(data: str, obj: str, runs: list[str]) -> None:
    ds = Dataset.load(data)
    loaded = [load_regressor(run) for run in runs]
    for split in ("test", "test2", "test2_bg"):
        frames = ds.select(split, [obj])
        truth = Dataset.poses(frames)
        robot = np.stack([load_gt_robot_mask(ds.root, f) for f in frames])
        raw = load_float_images([ds.image_path(f) for f in frames], ds.image_size)
        errors, kept = defaultdict(list), []
        for model, cfg, norm, cropper in loaded:
            segmented = cfg.input == "segmented"
            images = (
                load_float_images([frame_output(cfg.segmented_dir, ".", f) for f in frames], ds.image_size)
                if segmented
                else raw
            )
            kind = "Segmented" if segmented else "Baseline"
            if segmented:  # how much of the robot the Segmenter lets through
                kept.append(((images.amax(1).numpy() > 0.02) & robot).sum() / max(robot.sum(), 1) * 100)
            for name, x in ((kind, images), (f"{kind} painted", painted(images, robot, segmented))):
                s = pose_error_summary(predict_poses(model, norm, x, cropper, [obj] * len(x)), truth)
                errors[name].append((s["position_cm_mean"], s["orientation_deg_mean"]))
        text = []
        for name, values in errors.items():
            cm, deg = np.mean(values, axis=0)
            text.append(f"{name} {cm:.2f} cm / {deg:.2f}°")
        if kept:
            text.append(f"robot pixels the Segmenter keeps {np.mean(kept):.1f} %")
        print(f"{split} (n={len(frames)}, robot {robot.mean() * 100:.1f} % of pixels): {' | '.join(text)}", flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    torch.set_num_threads(2)
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
