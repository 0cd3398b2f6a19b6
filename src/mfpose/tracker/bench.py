"""``mfpose bench``: frames per second and per-stage latency of the runtime configurations, on this machine.

Configurations (batch 1, default 240x427), each timed through the PyTorch tracker and, unless
``export=False``, through its ONNX export on onnxruntime (``<name>_onnx``):

- ``thesis``: the thesis-faithful runtime: the ``faithful`` Segmenter (DeepLabV3-ResNet101 at 240x427,
  the Segmenter's thesis profile) + VGGSibs on the VGG16 base (pool3, the thesis profile's width);
- ``fast``: the ``fast`` Segmenter of the cpu profile (EfficientNet-Lite0 + LR-ASPP, run at half
  resolution) + VGGSibs on EfficientNet-Lite0 (stride 16);
- ``paste``: the segment-and-paste Regressor alone (VGGSibs on EfficientNet-Lite0) with the Labeler's
  GAP head reading its base features as the presence signal.

These are **randomly initialised** networks: speed does not depend on the weights. With ``run`` the
trained networks of a run are timed instead (``run``, ``run_onnx``). Each timing: ``warmup`` frames,
then the median of ``repeats`` frames per stage. FLOPs per frame come from
``torch.utils.flop_counter.FlopCounterMode`` (a multiply-add is 2 FLOPs; convolutions and matrix
products only), and the achieved GFLOP/s is set against a float32 ``torch.mm`` ceiling measured in
the same run, so the table says how close each configuration gets to this machine's limit.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from mfpose.tracker.tracker import STAGES, PoseNet, SegmenterNet, Tracker, TrackerError

CONFIGS = ("thesis", "fast", "paste")


def build_config(name: str) -> Tracker:
    """A randomly initialised tracker of configuration ``name`` (one of :data:`CONFIGS`)."""
    from mfpose.backbones import load_backbone
    from mfpose.config import LabelerConfig, RegressorConfig, SegmenterConfig
    from mfpose.labeler.classifier import GapHiRes
    from mfpose.regressor.siblings import VGGSibs
    from mfpose.segmenter import BACKGROUND, Segmenter, build_model

    norm = (torch.zeros(3), torch.ones(3))
    classes = [BACKGROUND, "object"]

    def segmenter(profile: str) -> SegmenterNet:
        cfg = SegmenterConfig.for_profile(profile, pretrained=False)
        return SegmenterNet(Segmenter(build_model(cfg, len(classes)), classes, cfg)).eval()

    if name == "thesis":
        width = RegressorConfig.for_profile("thesis").width
        net = PoseNet(VGGSibs(load_backbone("vgg16", "pool3", pretrained=False), width=width), norm)
        return Tracker(net.eval(), segmenter("thesis"), classes, "object")
    regressor = VGGSibs(
        load_backbone("efficientnet_lite0", "stride16", pretrained=False), width=RegressorConfig().width
    )
    if name == "fast":
        return Tracker(PoseNet(regressor, norm).eval(), segmenter("cpu"), classes, "object")
    if name == "paste":
        head = GapHiRes(
            ["noclass", "object"], "efficientnet_lite0", "stride16", LabelerConfig().head_channels, pretrained=False
        )
        net = PoseNet(regressor, norm, classifier=head, presence_index=1, share_base=True)
        return Tracker(net.eval(), object_name="object", has_presence=True)
    raise ValueError(f"unknown configuration {name!r}; choose from {', '.join(CONFIGS)}")


def matmul_ceiling(n: int = 2048, repeats: int = 5) -> float:
    """GFLOP/s of the fastest of ``repeats`` float32 ``torch.mm`` of ``n`` x ``n`` matrices (2 n^3 FLOPs each)."""
    gen = torch.Generator().manual_seed(0)
    a, b = torch.randn(n, n, generator=gen), torch.randn(n, n, generator=gen)
    torch.mm(a, b)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def count_gflops(tracker: Tracker, image: np.ndarray) -> float:
    """GFLOPs of one ``tracker.update(image)`` (PyTorch networks only)."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        tracker.update(image)
    tracker.reset()
    return counter.get_total_flops() / 1e9


def time_tracker(tracker: Tracker, image: np.ndarray, warmup: int, repeats: int) -> dict:
    """``{"fps", "latency_ms": {stage: median ms, "total": ...}}`` of ``tracker`` on one image."""
    for _ in range(warmup):
        tracker.update(image)
    runs = [tracker.update(image).latency_ms for _ in range(repeats)]
    tracker.reset()
    latency = {k: float(np.median([r[k] for r in runs])) for k in [*tracker.stages(), "total"]}
    return {"fps": 1000.0 / latency["total"], "latency_ms": latency}


def bench(
    image_size: tuple[int, int] = (240, 427),
    configs: Sequence[str] = CONFIGS,
    run: Path | None = None,
    threads: int = 2,
    warmup: int = 3,
    repeats: int = 20,
    export: bool = True,
    matmul_n: int = 2048,
    report: Callable[[str], None] = lambda s: None,
) -> dict:
    """Time every configuration (or the trained networks of ``run``); the JSON document of ``mfpose bench``."""
    from mfpose.tracker.export import exported_tracker

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    image = np.random.default_rng(0).integers(0, 256, (*image_size, 3), dtype=np.uint8)
    ceiling = matmul_ceiling(matmul_n)
    report(f"matmul ceiling: {ceiling:.1f} GFLOP/s ({threads} threads)")
    builders = (
        {"run": lambda: Tracker.load(run)} if run is not None else {c: (lambda c=c: build_config(c)) for c in configs}
    )
    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="mfpose-bench-") as tmp:
        for name, build in builders.items():
            tracker = build()
            gflops = count_gflops(tracker, image)
            trackers = {name: tracker}
            if export:
                try:
                    trackers[f"{name}_onnx"] = exported_tracker(tracker, Path(tmp) / name, image_size, "onnx")
                except TrackerError as e:  # e.g. a run with an object-centred crop
                    report(f"{name}: not exported ({e})")
            for key, t in trackers.items():
                report(f"timing {key}")
                r = time_tracker(t, image, warmup, repeats)
                achieved = gflops * r["fps"]
                out[key] = {
                    **r,
                    "gflops": gflops,
                    "achieved_gflops_per_s": achieved,
                    "fraction_of_ceiling": achieved / ceiling,
                    "runtime": "onnxruntime" if t.runtime == "onnx" else "pytorch",
                    "weights": f"trained ({run})" if run is not None else "random",
                }
    return {
        "configs": out,
        "matmul_gflops_ceiling": ceiling,
        "image_size": list(image_size),
        "batch": 1,
        "threads": threads,
        "warmup": warmup,
        "repeats": repeats,
        "torch": torch.__version__,
        "onnxruntime": _version("onnxruntime"),
        "stages": list(STAGES),
    }


def _version(package: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return None
