"""Two Segmenters side by side on the same test frames: the overlays that ``segment evaluate --overlays``
wrote for each (prediction tinted, the dataset's mask outlined), left the first run's, right the second's,
each titled with its mean test IoU from the run's ``metrics.json``.

    python benchmarks/segmenter_compare_figure.py runs/lmo8_alt/shared/sol-obj_000008 \\
        runs/lmo8_flr10/shared/sol-obj_000008 benchmarks/figures/segmenter_lmo_before_after.png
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("first", type=Path, help="a Segmenter's stage folder (with segmenter/ and metrics.json)")
    ap.add_argument("second", type=Path)
    ap.add_argument("out", type=Path)
    args = ap.parse_args()
    runs = [args.first, args.second]
    pictures = [overlays(r) for r in runs]
    names = sorted(set(pictures[0]) & set(pictures[1]))[1 : 1 + 2 * ROWS : 2]
    if not names:
        raise SystemExit(f"{args.first} and {args.second}: no test overlays of the same frames")
    grid = np.concatenate([np.concatenate([p[n] for p in pictures], 1) for n in names], 0)
    grid = cv2.resize(grid, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA)
    for i, run in enumerate(runs):
        cfg = json.loads((run / "segmenter" / "config.json").read_text())
        iou = json.loads((run / "metrics.json").read_text())["segmenter_iou"]["test"]
        size = "x".join(map(str, cfg["image_size"])) if cfg["image_size"] else "full size"
        title = f"{size}, lr {cfg['lr_new']:g}: IoU test {iou:.2f}"
        cv2.putText(grid, title, (10 + i * grid.shape[1] // 2, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), grid)


if __name__ == "__main__":
    main()
