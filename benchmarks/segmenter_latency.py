"""Segmenter latency, fast vs faithful: ms per frame at the dataset resolution, batch 1, after warm-up (issue 4).

    .venv/bin/python benchmarks/segmenter_latency.py [--size 240x427] [--threads 2] [--repeats 30]
        [--fast-run RUN] [--faithful-weights FILE] [--out results.json]

Both models are timed through ``Segmenter.predict`` (uint8 frame in, class mask out, resizing included):
- ``fast``: the ``cpu`` profile's network (EfficientNet-Lite0 + LR-ASPP, run at the profile's input size
  and upsampled), from a trained run with ``--fast-run``, else ImageNet backbone + untrained head;
- ``fast, full resolution``: the same network run at the frame's own size;
- ``faithful``: torchvision DeepLabV3-ResNet101 as the ``thesis`` profile builds it, at the frame's size,
  with random weights unless ``--faithful-weights FILE`` (weights do not change the time; the output says
  which were used).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import torch

from mfpose.config import SegmenterConfig, parse_image_size
from mfpose.io import write_json
from mfpose.segmenter import Segmenter, build_model, latency_ms

CLASSES = ["background", "object"]


def _untrained(cfg: SegmenterConfig) -> Segmenter:
    model = build_model(cfg, len(CLASSES))
    return Segmenter(model, CLASSES, cfg, model.weights)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="240x427", help="HEIGHTxWIDTH of the frames")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--fast-run", default=None, help="a run with a trained fast Segmenter (default: untrained head)")
    ap.add_argument(
        "--faithful-weights", default=None, help="a deeplabv3_resnet101 state dict (default: random weights)"
    )
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    size = parse_image_size(args.size)

    fast = Segmenter.load(args.fast_run) if args.fast_run else _untrained(SegmenterConfig.for_profile("cpu"))
    faithful_cfg = SegmenterConfig.for_profile("thesis", image_size=size, pretrained=bool(args.faithful_weights),
                                               weights=args.faithful_weights)  # fmt: skip
    models = {
        "fast": fast,
        "fast, full resolution": Segmenter(
            fast.model, fast.classes, replace(fast.config, image_size=size), fast.weights
        ),
        "faithful": _untrained(faithful_cfg),
    }
    rows = {}
    for name, seg in models.items():
        net_size = tuple(seg.config.image_size or size)
        ms = latency_ms(seg, size, args.repeats, args.warmup)
        rows[name] = {"model": seg.config.model, "network_input": list(net_size), "weights": seg.weights, "ms": ms}
        note = "  (random weights: for timing only)" if seg.weights.startswith("random") else ""
        print(f"{name:24s} network at {net_size[0]}x{net_size[1]:<4d} {ms:8.1f} ms  ({1000 / ms:5.1f} fps)  "
              f"weights: {seg.weights}{note}", flush=True)  # fmt: skip
    ratio = rows["faithful"]["ms"] / rows["fast"]["ms"]
    print(f"faithful / fast: {ratio:.1f}x  ({size[0]}x{size[1]} frames, batch 1, median of {args.repeats} after "
          f"{args.warmup} warm-up runs, {args.threads} threads)")  # fmt: skip
    result = {"size": list(size), "threads": args.threads, "repeats": args.repeats, "warmup": args.warmup,
              "models": rows, "faithful_over_fast": ratio}  # fmt: skip
    if args.out:
        write_json(args.out, result)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
