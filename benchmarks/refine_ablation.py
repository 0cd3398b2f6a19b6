"""What each part of refinement adds, and where its error comes from (issue 13; a diagnostic, not a stage).

The tracker (Segmenter + Regressor) of a pipeline run sees every frame of the object in the evaluated
splits once; its masks and poses are cached. Then refinement variants run on the cache:

- ``regressor``: no refinement (the Regressor's pose through the tracker);
- ``outline``: the outline term from the Regressor's pose only (no retrieval);
- ``outline+colour``: with the colour term (``--colour-weight``);
- ``outline+retrieval``: the default (the Regressor's start + ``retrieval`` retrieved starts);
- ``oracle mask``: the default on the simulator's masks instead of the Segmenter's (mask error);
- ``start at the truth``: refined from the true pose, on the Segmenter's masks (the floor the masks and the
  model set) or on the simulator's / dataset's masks (``oracle mask``: the model's own error, what is left
  when retrieval and the optimiser's start are perfect);
- ``oracle retrieval``: the Regressor's start plus the training view nearest in orientation to the truth
  (what a perfect retrieval would add);
- ``outline, prior D deg / C cm`` (``--priors "D,C;..."``): the outline with another prior on the change
  from the start (a model that keeps the mug's handle gives its spin a gradient the prior may hold back);
- ``outline, N iterations`` (``--iterations "N,..."``): more or fewer Gauss-Newton steps (is the start's
  error left because the optimiser stops short?);
- ``8 spins``: the Regressor's start turned about the object's z axis (the mug's axis) by multiples of
  45°, each refined, the best :func:`score` kept, or (``oracle pick``) the one nearest the truth: can the
  score tell the spin that only the handle shows, and does a start near it settle there?

    python benchmarks/refine_ablation.py data/sim0 runs/grid/runs/sol-mug-segmented-mse+quatdif --splits test,test2

The variants start from the run's own refiner settings (its ``RUN/config.json``), else the defaults.
``--frames CSV`` keeps every frame's label pose and errors per variant (for ``handle_errors.py``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from mfpose.data.contact_sheet import label_in_camera
from mfpose.data.dataset import Dataset, read_image_checked
from mfpose.data.ground_truth import load_gt_mask
from mfpose.geometry import position_error_cm, rotation_error_deg
from mfpose.refine import Refiner, along_ray
from mfpose.refine.refiner import score
from mfpose.tracker import Tracker
from mfpose.tracker.tracker import run_refine_config, spun


def cache(ds: Dataset, run: Path, splits: list[str]) -> dict:
    """Per split: frames, images, Segmenter masks, the Regressor's label poses, camera poses of the truth."""
    tracker = Tracker.load(run, data=ds.root)
    out = {}
    for split in splits:
        rows = []
        for f in ds.select((split,), [tracker.object_name]):
            image = read_image_checked(ds.image_path(f), ds.image_size)
            est = tracker.update(image)
            tracker.reset()
            rows.append((f, image, est.mask, est.raw_pose))
        out[split] = rows
    return out, tracker


def best_spin(refiner: Refiner, image, mask, K, begin, truth=None, n=8):
    """``begin`` turned about the object's z by ``k * 360 / n`` degrees, each refined: the best scoring
    one, or with ``truth`` (a camera pose) the one nearest it in orientation."""
    found = [refiner.pose_refiner.refine(image, mask, K, spun(begin, 360 * k / n)) for k in range(n)]
    if truth is None:
        return max(found, key=score)
    return min(found, key=lambda r: rotation_error_deg(r.pose[None, 3:], truth[None, 3:])[0])


def run_variant(
    name, cached, ds, tracker, refiner: Refiner | None, mask_source="segmenter", start="regressor", frames=None
):
    """The variant's errors per split; with ``frames`` (a list) each frame's label pose and errors appended."""
    camera, obj = tracker.camera, tracker.object_name
    K = camera.K_for(*ds.image_size)
    train_poses = np.stack([label_in_camera(ds, f) for f in ds.select(("train", "val"), [obj])])
    result, times = {}, []
    for split, rows in cached.items():
        pos, rot, ious = [], [], []
        for f, image, mask, pose in rows:
            truth_cam = label_in_camera(ds, f)
            if refiner is None:
                label = pose
            else:
                m = load_gt_mask(ds.root, f) if mask_source == "oracle" else mask
                begin = truth_cam if start == "truth" else camera.in_camera(pose, obj)
                t0 = time.perf_counter()
                if start in ("spins", "spins_oracle"):
                    refined = best_spin(refiner, image, m, K, begin, truth_cam if start == "spins_oracle" else None)
                elif start == "oracle_retrieval":
                    errors = rotation_error_deg(
                        train_poses[:, 3:], np.broadcast_to(truth_cam[3:], (len(train_poses), 4))
                    )
                    nearest = along_ray(train_poses[int(np.argmin(errors))], begin[:3])
                    starts = [begin, nearest]
                    best = None
                    for s in starts:
                        r = refiner.pose_refiner.refine(image, m, K, s)
                        if best is None or score(r) > score(best):
                            best = r
                    refined = best
                else:
                    refined = refiner.refine(image, m, K, begin, retrieve=start == "regressor+retrieval")
                times.append(1000 * (time.perf_counter() - t0))
                label = camera.to_label(refined.pose, obj) if refined.steps else pose
                ious.append(refined.iou)
            pos.append(position_error_cm(label[None, :3], f.pose[None, :3])[0])
            rot.append(rotation_error_deg(label[None, 3:], f.pose[None, 3:])[0])
            if frames is not None:
                frames.append([name, split, f.frame_id, *np.round(label, 6), round(pos[-1], 3), round(rot[-1], 3)])
        result[split] = {
            "cm": float(np.mean(pos)),
            "deg": float(np.mean(rot)),
            "deg_median": float(np.median(rot)),
            "iou": float(np.mean(ious)) if ious else None,
        }
    result["ms"] = float(np.median(times)) if times else None
    print(name, json.dumps(result), flush=True)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("run", type=Path)
    ap.add_argument("--splits", default="test,test2_bg,test2")
    ap.add_argument("--colour-weight", type=float, default=2.0)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--frames", type=Path, default=None, help="a CSV of every frame's pose and errors per variant")
    ap.add_argument("--only", default=None, help="variant names separated by semicolons")
    ap.add_argument("--model", type=Path, default=None, help="an object model folder instead of the run's")
    ap.add_argument("--iterations", default="", help='more "outline" variants with other step counts: "24,48"')
    ap.add_argument(
        "--priors", default="", help='more "outline" variants with other priors: "DEG,CM;DEG,CM" (e.g. "30,5;60,5")'
    )
    args = ap.parse_args()
    torch.set_num_threads(2)
    ds = Dataset.load(args.data)
    cached, tracker = cache(ds, args.run, args.splits.split(","))
    from mfpose.runs import stage_folder

    folder = args.model or stage_folder(args.run) / "model"
    base = run_refine_config(args.run)
    print("base refiner:", json.dumps(base.to_json()), flush=True)
    refiner = lambda cfg: Refiner.load(folder, cfg)  # noqa: E731
    variants = {
        "regressor": (None, "segmenter", "regressor"),
        "outline": (refiner(base), "segmenter", "regressor"),
        "outline+colour": (
            refiner(dataclasses.replace(base, colour_weight=args.colour_weight)),
            "segmenter",
            "regressor",
        ),
        "outline, weak prior (30 deg, 10 cm)": (
            refiner(dataclasses.replace(base, prior_deg=30, prior_cm=10)),
            "segmenter",
            "regressor",
        ),
        "outline+retrieval": (refiner(base), "segmenter", "regressor+retrieval"),
        "outline+retrieval, no margin": (
            refiner(dataclasses.replace(base, retrieval_margin=0.0)),
            "segmenter",
            "regressor+retrieval",
        ),
        "outline+retrieval, margin 0.1": (
            refiner(dataclasses.replace(base, retrieval_margin=0.1)),
            "segmenter",
            "regressor+retrieval",
        ),
        "outline+retrieval, oracle mask": (refiner(base), "oracle", "regressor+retrieval"),
        "outline, oracle mask, oracle retrieval": (refiner(base), "oracle", "oracle_retrieval"),
        "outline, start at the truth": (refiner(base), "segmenter", "truth"),
        "outline, oracle mask, start at the truth": (refiner(base), "oracle", "truth"),
        "outline, 8 spins": (refiner(base), "segmenter", "spins"),
        "outline, 8 spins, oracle pick": (refiner(base), "segmenter", "spins_oracle"),
        "outline, 8 spins, oracle mask": (refiner(base), "oracle", "spins"),
    }
    extra = []  # the --priors and --iterations variants: run with --only's too
    for pair in filter(None, args.priors.split(";")):
        deg, cm = (float(v) for v in pair.split(","))
        extra.append(f"outline, prior {deg:g} deg / {cm:g} cm")
        variants[extra[-1]] = (refiner(dataclasses.replace(base, prior_deg=deg, prior_cm=cm)), "segmenter", "regressor")
    for steps in filter(None, args.iterations.split(",")):
        extra.append(f"outline, {int(steps)} iterations")
        variants[extra[-1]] = (refiner(dataclasses.replace(base, iterations=int(steps))), "segmenter", "regressor")
    chosen = args.only.split(";") if args.only else [v for v in variants if v not in extra]
    unknown = [v for v in chosen if v not in variants]
    if unknown:
        ap.error(f"no variant {unknown[0]!r}; the variants are: {'; '.join(variants)}")
    chosen += extra
    frames = [] if args.frames else None
    results = {name: run_variant(name, cached, ds, tracker, *variants[name], frames=frames) for name in chosen}
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))
    if args.frames:
        with open(args.frames, "w", newline="") as fh:
            out = csv.writer(fh)
            out.writerow(["variant", "split", "frame_id", "x", "y", "z", "qx", "qy", "qz", "qw", "cm", "deg"])
            out.writerows(frames)


if __name__ == "__main__":
    main()
