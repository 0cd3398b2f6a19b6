"""The error of several Regressor runs averaged frame by frame (RESULTS, issue 14): positions averaged,
rotations by their chordal L2 mean (:func:`mfpose.geometry.quat_average`), from each run's
``predictions.csv``::

    python benchmarks/ensemble_of_runs.py runs/c64s0 runs/c64s1
"""

from __future__ import annotations

import csv
import sys

import numpy as np

from mfpose.evaluation.metrics import pose_error_summary
from mfpose.geometry import quat_average

POSITION, QUATERNION = ("x", "y", "z"), ("qx", "qy", "qz", "qw")


def main(runs: list[str]) -> None:
    tables = [{r["frame_id"]: r for r in csv.DictReader(open(f"{run}/predictions.csv"))} for run in runs]
    first = tables[0]
    for split in ("test", "test2_bg", "test2"):
        ids = [i for i, r in first.items() if r["split"] == split]
        if not ids:
            continue
        true = np.array([[float(first[i][f"true_{k}"]) for k in POSITION + QUATERNION] for i in ids])
        pred = np.array([[[float(t[i][f"pred_{k}"]) for k in POSITION + QUATERNION] for t in tables] for i in ids])
        mean = np.concatenate([pred[:, :, :3].mean(1), np.stack([quat_average(q) for q in pred[:, :, 3:]])], 1)
        s = pose_error_summary(mean, true)
        singles = [np.mean([float(t[i]["orientation_deg"]) for i in ids]) for t in tables]
        print(
            f"{split} (n={len(ids)}): averaged {s['position_cm_mean']:.2f} cm / {s['orientation_deg_mean']:.2f}° | "
            f"each alone {' '.join(f'{d:.2f}°' for d in singles)} (mean {np.mean(singles):.2f}°)"
        )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
