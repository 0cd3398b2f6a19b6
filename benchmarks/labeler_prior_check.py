"""Mask IoU of one object's training frames with and without the kinematic prior, from a trained Labeler.

    python benchmarks/labeler_prior_check.py DATA RUN OBJECT [--every 3] [--radius 0.12]

RUN is a Labeler run (e.g. a grid's shared/mol). Prints the mean IoU of Algorithm 1's mask and of the CAM
alone, and the share of frames below IoU 0.1, for the run's settings and for ``kinematic_prior``.
"""

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch

from mfpose.data.dataset import Dataset
from mfpose.labeler import apply_overrides, label_frame
from mfpose.labeler.classifier import load_model


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("data", type=Path)
    p.add_argument("run", type=Path)
    p.add_argument("object")
    p.add_argument("--every", type=int, default=3, help="use every k-th training frame")
    p.add_argument("--radius", type=float, default=0.12, help="prior radius in metres")
    args = p.parse_args()
    torch.set_num_threads(1)
    model, cfg, _ = load_model(args.run)
    ds = Dataset.load(args.data)
    frames = [f for f in ds.select(split="train") if f.object == args.object][:: args.every]
    for name, ov in {
        "run settings": {},
        "kinematic prior": {"kinematic_prior": True, "prior_radius_m": args.radius},
    }.items():
        c = apply_overrides(cfg, ov)
        mask_iou, cam_iou = [], []
        for f in frames:
            lab = label_frame(model, c, ds, f)
            rel = f.image.split("images/", 1)[1].rsplit(".", 1)[0] + ".png"
            truth = cv2.imread(str(ds.root / "gt_masks" / rel), cv2.IMREAD_GRAYSCALE) > 0
            for m, acc in ((lab.result.mask, mask_iou), (lab.result.cam_mask, cam_iou)):
                m = m.astype(bool)
                acc.append((m & truth).sum() / max((m | truth).sum(), 1))
        print(
            f"{name}: {len(frames)} frames, mask IoU {np.mean(mask_iou):.3f}, CAM-only {np.mean(cam_iou):.3f}, "
            f"IoU < 0.1 on {np.mean(np.array(mask_iou) < 0.1):.0%}"
        )


if __name__ == "__main__":
    main()
