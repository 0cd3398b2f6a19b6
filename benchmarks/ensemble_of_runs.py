"""The error of several Regressor runs averaged frame by frame (RESULTS, issue 14): positions averaged,
quaternions sign-aligned to the first run's and renormalised (the chordal mean, as ``--heads`` does
inside one model), from each run's ``predictions.csv``::

    python benchmarks/ensemble_of_runs.py runs/c64s0 runs/c64s1
"""

from __future__ import annotations

import csv
import sys

import numpy as np

from mfpose.geometry import rotation_error_deg

POSITION, QUATERNION = ("x", "y", "z"), ("qx", "qy", "qz", "qw")


def main(runs: list[str]) -> None:
    tables = [{r["frame_id"]: r for r in csv.DictReader(open(f"{run}/predictions.csv"))} for run in runs]
    first = tables[0]
    for split in ("test", "test2_bg", "test2"):
        ids = [i for i, r in first.items() if r["split"] == split]
        if not ids:
            continue
        cm, deg = [], []
        for i in ids:
            true = np.array([float(first[i][f"true_{k}"]) for k in POSITION + QUATERNION])
            pred = np.array([[float(t[i][f"pred_{k}"]) for k in POSITION + QUATERNION] for t in tables])
            q = pred[:, 3:] * np.where(pred[:, 3:] @ pred[0, 3:] < 0, -1.0, 1.0)[:, None]
            q = q.sum(0) / np.linalg.norm(q.sum(0))
            cm.append(np.linalg.norm(pred[:, :3].mean(0) - true[:3]) * 100)
            deg.append(rotation_error_deg(q, true[3:]))
        singles = [np.mean([float(t[i]["orientation_deg"]) for i in ids]) for t in tables]
        print(
            f"{split} (n={len(ids)}): averaged {np.mean(cm):.2f} cm / {np.mean(deg):.2f}° | "
            f"each alone {' '.join(f'{d:.2f}°' for d in singles)} (mean {np.mean(singles):.2f}°)"
        )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
