"""``mfpose bench``: frames per second and per-stage latency of the runtime configurations, on this machine.

Configurations (batch 1, default 240x427), each timed through the PyTorch tracker and, unless
``export=False``, through its ONNX export on onnxruntime (``<name>_onnx``):

- ``thesis``: the thesis-faithful runtime: the ``faithful`` Segmenter (DeepLabV3-ResNet101 at 240x427,
  the Segmenter's thesis profile) + VGGSibs on the VGG16 base (pool3, the thesis profile's width);
- ``fast``: the ``fast`` Segmenter of the cpu profile (EfficientNet-Lite0 + LR-ASPP, run at half
  resolution) + VGGSibs on EfficientNet-Lite0 (stride 16);
- ``paste``: the segment-and-paste Regressor alone (VGGSibs on EfficientNet-Lite0) with the Labeler's
  GAP head reading its base features as the presence signal;
- ``refine``: ``fast`` + render-and-compare refinement (:mod:`mfpose.refine`, cpu profile) of a model
  with as many vertices as the self-built mug's (a 10 cm sphere at 0.6 m, rendered into the frame: a
  random Segmenter's mask would not be an object's; the robot's hand in front of its top third), from one
  start (tracking) and, as ``refine_redetect``, with 4 retrieved starts too (re-detection after a lost
  frame, with ``retrieval=4``);
- ``library``: an object library (:class:`~mfpose.tracker.tracker.LibraryTracker`) of ``fast`` objects
  with a segmented-input Regressor each, one shared base and the presence heads, with 1, 3 and 5 objects
  known and 1 or 2 present (:data:`LIBRARY_SIZES`; the presence heads' biases say which are present).
  Its ``fps`` is the 5-known, 1-present case; ``by_size`` holds every case.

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

from mfpose.tracker.tracker import STAGES, LibraryTracker, PoseNet, SegmenterNet, Tracker, TrackerError

CONFIGS = ("thesis", "fast", "paste", "refine", "library")
LIBRARY_SIZES = ((1, 1), (3, 1), (5, 1), (1, 0), (5, 0), (3, 2), (5, 2))  # (objects known, objects present)


BENCH_MODEL_VERTICES = 14524  # the seed-0 mug's self-built model (benchmarks/RESULTS.md)


def bench_refinement(image_size: tuple[int, int], warmup: int, repeats: int) -> dict[str, float]:
    """Median ms of refining one start and of refining with retrieval (1 + ``retrieval`` starts) on a rendered frame,
    its mask first snapped onto the image as the cpu profile's models have the tracker do, the robot's hand in front
    of a third of the object (``RefineConfig.hand``: the position refined again behind it)."""
    import trimesh

    from mfpose.config import ModelConfig, RefineConfig
    from mfpose.model import ObjectModel
    from mfpose.model.render import depth_map
    from mfpose.model.retrieval import Describer, RetrievalBank
    from mfpose.refine import Refiner

    level = next(n for n in range(1, 9) if 10 * 4**n + 2 >= BENCH_MODEL_VERTICES)
    sphere = trimesh.creation.icosphere(subdivisions=level, radius=0.05)
    colours = np.full((len(sphere.vertices), 3), 128, np.uint8)
    cpu = ModelConfig()
    card = {"snap": {"iterations": cpu.snap_iterations, "band_px": cpu.snap_band_px}}
    model = ObjectModel(
        np.asarray(sphere.vertices), np.asarray(sphere.faces), np.asarray(sphere.vertex_normals), colours, card
    )
    h, w = image_size
    K = np.array([[0.77 * w, 0, w / 2], [0, 0.77 * w, h / 2], [0, 0, 1.0]])
    truth = np.array([0.02, -0.01, 0.6, 0, 0, 0, 1.0])
    whole = np.isfinite(depth_map(model.vertices, K, truth, image_size))
    rows = np.nonzero(whole)[0]
    hand = np.full(image_size, np.inf, np.float32)  # the robot's hand, 10 cm in front, over the object's top third
    hand[: int(rows.min() + (rows.max() - rows.min()) / 3)] = truth[2] - 0.1
    mask = whole & ~np.isfinite(hand)
    image = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    image[mask] = image[mask] // 4 + 160  # an object that GrabCut can tell from the background
    cfg = RefineConfig(retrieval=4)  # re-detection as a user who turns retrieval on would run it
    describer = Describer()
    size = cpu.retrieval_size
    dim = describer(np.zeros((1, size, size, 3), np.uint8)).shape[1]
    views = cpu.max_views  # an index as large as the cpu profile's
    features = np.random.default_rng(0).normal(size=(views, dim)).astype(np.float32)
    bank = RetrievalBank(features, np.tile(truth, (views, 1)), size, describer)
    refiner = Refiner(model, cfg, bank)
    start = truth + np.array([0.01, 0.01, 0.03, 0, 0, 0, 0])
    out = {}
    for key, retrieve in (("refine", False), ("refine_redetect", True)):
        for _ in range(warmup):
            refiner.refine(image, refiner.snap(image, mask), K, start, retrieve=retrieve, occluder=hand)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            # as the tracker with a robot does: the mask snapped, the position refined again behind the hand
            refiner.refine(image, refiner.snap(image, mask), K, start, retrieve=retrieve, occluder=hand)
            times.append(1000 * (time.perf_counter() - t))
        out[key] = float(np.median(times))
    return out


def build_config(name: str, fold: bool = True) -> Tracker:
    """A randomly initialised tracker of configuration ``name`` (one of :data:`CONFIGS`), its networks made for
    the CPU as :meth:`Tracker.load` makes them (``fold``)."""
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
        return Tracker(net.eval(), segmenter("thesis"), classes, "object", fold=fold)
    regressor = VGGSibs(
        load_backbone("efficientnet_lite0", "stride16", pretrained=False), width=RegressorConfig().width
    )
    if name in ("fast", "refine"):  # refine: its refinement is timed apart (bench_refinement)
        return Tracker(PoseNet(regressor, norm).eval(), segmenter("cpu"), classes, "object", fold=fold)
    if name == "paste":
        head = GapHiRes(
            ["noclass", "object"], "efficientnet_lite0", "stride16", LabelerConfig().head_channels, pretrained=False
        )
        net = PoseNet(regressor, norm, classifier=head, presence_index=1, share_base=True)
        return Tracker(net.eval(), object_name="object", has_presence=True, fold=fold)
    raise ValueError(f"unknown configuration {name!r}; choose from {', '.join(CONFIGS)}")


def build_library(known: int, present: int, image_size: tuple[int, int]) -> LibraryTracker:
    """A randomly initialised library of ``known`` ``fast`` objects (segmented-input Regressors on one
    shared base), the first ``present`` of which its presence heads call present on any frame."""
    from mfpose.library import PresenceHeads, PresenceUnit

    trackers, base = {}, None
    for k in range(known):
        t = build_config("fast", fold=False)  # folded below as LibraryTracker.load does: the shared base once
        t.segment_input = True  # the library's objects are Segmented runs: the base reads the cut-out
        base = base or t.net.regressor.base
        t.net.regressor.base = base
        trackers[f"object{k}"] = t
    one, zero = torch.tensor(1.0), torch.tensor(0.0)
    units = [
        PresenceUnit(torch.zeros(base.channels), torch.tensor(20.0 if k < present else -20.0), one, zero)
        for k in range(known)
    ]
    heads = PresenceHeads(list(trackers), units)
    h, w = image_size
    return LibraryTracker(trackers, base, heads, (h, w), fold=True)


def time_library(image_size: tuple[int, int], image: np.ndarray, warmup: int, repeats: int) -> dict:
    """The ``library`` configuration: ``{"fps", "latency_ms", "by_size": {"K_known_P_present": ...}}``."""
    libs = {f"{k}_known_{p}_present": build_library(k, p, image_size) for k, p in LIBRARY_SIZES}
    for lib in libs.values():
        for _ in range(warmup):
            lib.track(image)
    runs: dict[str, list[dict]] = {name: [] for name in libs}
    for _ in range(repeats):  # round-robin: a slower spell of the machine costs every size alike
        for name, lib in libs.items():
            lib.track(image)
            runs[name].append(dict(lib.last_latency_ms))
    by_size = {}
    for name, rs in runs.items():
        latency = {k: float(np.median([r[k] for r in rs])) for k in rs[0]}
        by_size[name] = {"fps": 1000.0 / latency["total"], "latency_ms": latency}
    head = by_size["5_known_1_present"]
    one = by_size["1_known_1_present"]
    return {**head, "by_size": by_size, "fps_5_known_vs_1": head["fps"] / one["fps"]}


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
    if run is None and "library" in configs:
        builders.pop("library")
        report("timing library")
        r = time_library(image_size, image, warmup, repeats)
        out["library"] = {**r, "runtime": "pytorch", "weights": "random"}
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
                if name == "refine":
                    ms = bench_refinement(image_size, warmup, repeats)
                    for stage in ("refine", "refine_redetect"):
                        r["latency_ms"][stage] = ms[stage]
                    r["latency_ms"]["total"] += ms["refine"]
                    r["fps"] = 1000.0 / r["latency_ms"]["total"]
                    r["fps_redetect"] = 1000.0 / (r["latency_ms"]["total"] - ms["refine"] + ms["refine_redetect"])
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
