"""Where a Regressor's orientation error comes from: coverage or generalisation (RESULTS, issue 14).

For every frame of test, test2 and test2_bg, the angle from its orientation to the nearest training
orientation of the same object, and the runs' mean orientation error (their ``predictions.csv``,
averaged over the runs: seeds) in bins of that angle::

    python benchmarks/nearest_orientation_errors.py data/v64 mug runs/c64s0 runs/c64s1
"""

from __future__ import annotations

import csv
import sys

import numpy as np
from scipy.spatial.transform import Rotation

from mfpose.data.dataset import Dataset

BINS_DEG = ((0, 10), (10, 20), (20, 30), (30, 181))


def nearest_training_deg(train: Rotation, frames: Rotation) -> np.ndarray:
    """``(N,)`` degrees from each of ``frames`` to the nearest of ``train``."""
    return np.array([np.degrees((train.inv() * frames[i]).magnitude()).min() for i in range(len(frames))])


def main(data: str, obj: str, runs: list[str]) -> None:
    ds = Dataset.load(data)
    train = Rotation.from_quat(Dataset.poses(ds.select("train", [obj]))[:, 3:])
    for split in ("test", "test2", "test2_bg"):
        frames = ds.select(split, [obj])
        near = nearest_training_deg(train, Rotation.from_quat(Dataset.poses(frames)[:, 3:]))
        errors = []
        for run in runs:
            with open(f"{run}/predictions.csv") as fh:
                rows = {r["frame_id"]: float(r["orientation_deg"]) for r in csv.DictReader(fh) if r["split"] == split}
            errors.append([rows[f.frame_id] for f in frames])
        error = np.mean(errors, axis=0)
        cells = []
        for lo, hi in BINS_DEG:
            inside = (near >= lo) & (near < hi)
            cells.append(
                f"{lo}-{hi}°: {error[inside].mean():.1f}° ({inside.sum()})" if inside.any() else f"{lo}-{hi}°: -"
            )
        print(
            f"{split}: nearest training orientation median {np.median(near):.1f}°, < 15° {np.mean(near < 15):.0%}; "
            f"error {error.mean():.2f}°; by bin: {' | '.join(cells)}"
        )


if __name__ == "__main__":
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2], sys.argv[3:])
