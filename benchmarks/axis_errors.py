"""Where a Regressor's orientation error lies for an object with a body axis (RESULTS, issue 14): the
axis tilted, or the object spun about its axis (for the mug the spin is what only the handle shows).

The error rotation in the object's frame, ``q_true⁻¹ ⊗ q_pred``, splits into a twist about the axis
(``z`` of the simulator's mug and pitcher) and a swing, whose angle is the angle between the true and
the predicted axis. From each run's ``predictions.csv``::

    python benchmarks/axis_errors.py runs/p64m/regressor runs/c64as0
"""

from __future__ import annotations

import csv
import sys

import numpy as np

from mfpose.geometry import quat_inverse, quat_multiply

QUATERNION = ("qx", "qy", "qz", "qw")


def swing_twist_deg(q_err: np.ndarray, axis: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """``(swing, twist)`` angles (deg, ``(N,)`` each) of error quaternions ``(N, 4)`` about body ``axis``."""
    twist = 2 * np.degrees(np.arctan2(np.abs(q_err[:, axis]), np.abs(q_err[:, 3])))
    vec = np.delete(q_err[:, :3], axis, axis=1)
    # |swing|: q = swing ⊗ twist, and swing's vector part has no component along the axis
    swing = 2 * np.degrees(np.arcsin(np.clip(np.linalg.norm(vec, axis=1), 0, 1)))
    return swing, twist


def main(runs: list[str]) -> None:
    for run in runs:
        rows = list(csv.DictReader(open(f"{run}/predictions.csv")))
        cells = []
        for split in ("test", "test2_bg", "test2"):
            r = [x for x in rows if x["split"] == split]
            if not r:
                continue
            true = np.array([[float(x[f"true_{k}"]) for k in QUATERNION] for x in r])
            pred = np.array([[float(x[f"pred_{k}"]) for k in QUATERNION] for x in r])
            swing, twist = swing_twist_deg(quat_multiply(quat_inverse(true), pred))
            total = np.array([float(x["orientation_deg"]) for x in r])
            cells.append(
                f"{split}: total {total.mean():.2f} (median {np.median(total):.2f}), axis tilt {swing.mean():.2f} "
                f"({np.median(swing):.2f}), spin about it {twist.mean():.2f} ({np.median(twist):.2f})"
            )
        print(f"{run}\n  " + "\n  ".join(cells))


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
