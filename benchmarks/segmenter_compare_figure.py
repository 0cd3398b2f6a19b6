"""Two Segmenters side by side on the same test frames, left the first run's, right the second's: the overlays
that ``segment evaluate --overlays`` wrote for each (prediction tinted, the dataset's mask outlined), each titled
with its mean test IoU from the run's ``metrics.json``; or, with ``--data`` and ``--thresholds``, the tracker's
masks at each Segmenter's own ``mask_threshold`` (:class:`mfpose.tracker.tracker.SegmenterNet`), drawn anew and
titled with their IoU over the test frames.

    python benchmarks/segmenter_compare_figure.py runs/lmo8_alt/shared/sol-obj_000008 \\
        runs/lmo8_flr10/shared/sol-obj_000008 benchmarks/figures/segmenter_lmo_before_after.png
    python benchmarks/segmenter_compare_figure.py runs/lmo8_alt33/shared/sol-obj_000008 \\
        runs/lmo8_alt36/shared/sol-obj_000008 benchmarks/figures/segmenter_lmo_copy_paste.png \\
        --data data/lmo8_alternate --thresholds 0.2 0.65 --titles "as before" "copy-paste"
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

ROWS, SCALE = 2, 0.75


def overlays(stage: Path) -> dict[str, np.ndarray]:
    """The left halves (image with the overlay) of a Segmenter's test overlays, by file name."""
    return {
        p.name: (im := cv2.imread(str(p)))[:, : im.shape[1] // 2]
        for p in sorted((stage / "segmenter" / "overlays" / "test").glob("*.png"))
    }


def tracker_overlays(data: Path, stage: Path, threshold: float) -> tuple[dict[str, np.ndarray], float]:
    """The test frames with the tracker's mask at ``threshold`` tinted and the dataset's outlined (BGR, by frame
    id), and the masks' mean IoU against the dataset's."""
    import torch

    from mfpose.data.dataset import Dataset, read_image_checked
    from mfpose.data.ground_truth import load_gt_mask
    from mfpose.labeler.evaluate import iou
    from mfpose.segmenter.evaluate import overlay_picture
    from mfpose.segmenter.predict import Segmenter
    from mfpose.tracker.tracker import SegmenterNet

    ds = Dataset.load(data)
    seg = Segmenter.load(stage)
    net = SegmenterNet(seg, threshold).eval()
    pictures, ious = {}, []
    for f in ds.select(("test",), list(seg.classes[1:])):
        image = read_image_checked(ds.image_path(f))
        with torch.no_grad():
            pred = net(torch.tensor(image).permute(2, 0, 1)[None].float() / 255)[0].numpy()
        gt = load_gt_mask(ds.root, f) > 0
        ious.append(iou(pred > 0, gt))
        picture = overlay_picture(image, pred, gt)
        pictures[f.frame_id] = picture[:, : image.shape[1], ::-1]
    return pictures, float(np.mean(ious))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("first", type=Path, help="a Segmenter's stage folder (with segmenter/ and metrics.json)")
    ap.add_argument("second", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--data", type=Path, help="the dataset, to draw the tracker's masks anew")
    ap.add_argument("--thresholds", type=float, nargs=2, help="each Segmenter's mask_threshold (with --data)")
    ap.add_argument("--titles", nargs=2, help="what to call each (default: its size and rate)")
    args = ap.parse_args()
    runs = [args.first, args.second]
    if bool(args.data) != bool(args.thresholds):
        raise SystemExit("--data and --thresholds go together")
    if args.data:
        drawn = [tracker_overlays(args.data, r, t) for r, t in zip(runs, args.thresholds)]
        pictures, ious = [p for p, _ in drawn], [i for _, i in drawn]
    else:
        pictures = [overlays(r) for r in runs]
        ious = [json.loads((r / "metrics.json").read_text())["segmenter_iou"]["test"] for r in runs]
    names = sorted(set(pictures[0]) & set(pictures[1]))[1 : 1 + 2 * ROWS : 2]
    if not names:
        raise SystemExit(f"{args.first} and {args.second}: no test overlays of the same frames")
    grid = np.concatenate([np.concatenate([p[n] for p in pictures], 1) for n in names], 0)
    grid = cv2.resize(grid, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA)
    for i, (run, iou) in enumerate(zip(runs, ious)):
        cfg = json.loads((run / "segmenter" / "config.json").read_text())
        size = "x".join(map(str, cfg["image_size"])) if cfg["image_size"] else "full size"
        name = args.titles[i] if args.titles else f"{size}, lr {cfg['lr_new']:g}"
        at = f" at {args.thresholds[i]:g}" if args.thresholds else ""
        title = f"{name}: IoU test {iou:.2f}{at}"
        cv2.putText(grid, title, (10 + i * grid.shape[1] // 2, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), grid)


if __name__ == "__main__":
    main()
