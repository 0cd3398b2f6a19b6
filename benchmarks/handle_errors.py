"""Where the mug's orientation error lies: frames whose handle shows in the outline, in front of the
body, or behind it (RESULTS, issue 13; a diagnostic over ``refine_ablation.py --frames``).

A mug's outline fixes its spin about its axis only where the handle sticks out of the body's outline;
in front of the body the handle shows inside the silhouette only (shading, edges), behind it not at all.
Each frame is put in one of the three from its true pose, with the simulator's mesh (evaluation only):
the mesh's points beyond the body's cylinder are the handle; it is ``outline`` when it adds at least
``--outline`` of the body's area to the silhouette, else ``front`` when at least ``--front`` of its points
are seen (a z-buffer), else ``behind``. Then each variant's error, its split into the axis' tilt and the
spin about it (``axis_errors.py``), and the position error with its signed part along the line of sight
(> 0: too far), per class. FRAMES is ``refine_ablation.py --frames``' CSV or a refine stage's
``RUN/refine/predictions.csv`` (two variants: ``regressor`` and ``refined``)::

    python benchmarks/refine_ablation.py data/v64 runs/g64 --only "regressor;outline" --frames frames.csv
    python benchmarks/handle_errors.py data/v64 frames.csv
    python benchmarks/handle_errors.py data/sim0 runs/s0m3/refine/predictions.csv
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
from axis_errors import swing_twist_deg

from mfpose.data.contact_sheet import label_in_camera, origin_in_camera
from mfpose.data.dataset import Dataset
from mfpose.data.schema import POSE_COLUMNS
from mfpose.evaluation.metrics import depth_error_summary
from mfpose.geometry import position_error_cm, quat_inverse, quat_multiply
from mfpose.model.evaluate import reference
from mfpose.model.render import depth_map

CLASSES = ("outline", "front", "behind")


def variant_rows(rows: list[dict]) -> list[dict]:
    """``refine_ablation.py --frames`` rows as they are; a refine stage's ``predictions.csv`` rows (its object
    frames) as two rows each, variants ``regressor`` and ``refined``, in the same columns."""
    if not rows or "variant" in rows[0]:
        return rows
    return [
        {
            "variant": v,
            "split": r["split"],
            "frame_id": r["frame_id"],
            "deg": r[f"{v}_deg"],
            **{k: r[f"{v}_{k}"] for k in POSE_COLUMNS},
        }
        for v in ("regressor", "refined")
        for r in rows
        if r["true_x"]
    ]


def handle_split(points: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: the points of the simulator's mug (its frame: axis along z, handle towards +y) that lie
    beyond its body's cylinder, whose radius is the half-width across x and which touches the -y side."""
    radius = points[:, 0].max()
    centre_y = points[:, 1].min() + radius
    return np.hypot(points[:, 0], points[:, 1] - centre_y) > radius + 0.004


def classify(points, handle, K, pose, size, outline: float, front: float) -> str:
    """The class of one view (``pose``: the mug in the camera, ``(7,)``)."""
    body = depth_map(points[~handle], K, pose, size)
    full = depth_map(points, K, pose, size)
    body_px = np.isfinite(body).sum()
    if body_px and (np.isfinite(full) & ~np.isfinite(body)).sum() >= outline * body_px:
        return "outline"
    seen = depth_map(points[handle], K, pose, size, splat=1)
    ok = np.isfinite(seen)
    frac = (seen[ok] <= full[ok] + 0.003).mean() if ok.any() else 0.0
    return "front" if frac >= front else "behind"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("frames", type=Path, help="refine_ablation.py --frames CSV")
    ap.add_argument("--outline", type=float, default=0.03, help="silhouette gain (fraction of the body's area)")
    ap.add_argument("--front", type=float, default=0.3, help="fraction of the handle's points in view")
    args = ap.parse_args()
    ds = Dataset.load(args.data)
    K = np.asarray(ds.K, np.float64)
    points, _ = reference(ds, "mug").surface(20_000)
    handle = handle_split(points)
    by_id = {f.frame_id: f for f in ds.frames}
    rows = variant_rows(list(csv.DictReader(open(args.frames))))
    classes = {}
    for fid in {r["frame_id"] for r in rows}:
        classes[fid] = classify(
            points, handle, K, label_in_camera(ds, by_id[fid]), ds.image_size, args.outline, args.front
        )
    to_camera = origin_in_camera(ds, "mug")
    cells = {}  # (variant, split, class) -> [(deg, tilt, spin, cm, depth cm signed)]
    for r in rows:
        f = by_id[r["frame_id"]]
        pose = np.array([[float(r[k]) for k in POSE_COLUMNS]])
        tilt, spin = swing_twist_deg(quat_multiply(quat_inverse(f.pose[None, 3:]), pose[:, 3:]))
        depth = depth_error_summary(pose, f.pose[None], to_camera[None])["depth_cm_signed_mean"]
        cm = float(position_error_cm(pose[0, :3], f.pose[:3]))
        for c in (classes[r["frame_id"]], "all"):
            cells.setdefault((r["variant"], r["split"], c), []).append((float(r["deg"]), tilt[0], spin[0], cm, depth))
    print("| variant | split | class | frames | deg mean (median) | tilt | spin | > 60° | cm | along the ray, signed |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    ranks = [list(dict.fromkeys(r[k] for r in rows)) for k in ("variant", "split")] + [[*CLASSES, "all"]]
    for (variant, split, c), v in sorted(cells.items(), key=lambda kv: [o.index(x) for o, x in zip(ranks, kv[0])]):
        a = np.array(v)
        print(
            f"| {variant} | {split} | {c} | {len(a)} | {a[:, 0].mean():.2f} ({np.median(a[:, 0]):.2f}) | "
            f"{a[:, 1].mean():.2f} | {a[:, 2].mean():.2f} | {(a[:, 0] > 60).sum()} | {a[:, 3].mean():.2f} | "
            f"{a[:, 4].mean():+.2f} |"
        )


if __name__ == "__main__":
    main()
