"""The Segmenter (SPEC §5, thesis §3.4): learns from the Labeler's masks, segments any image fast.

1. :mod:`~mfpose.segmenter.models`: the ``fast`` network (EfficientNet-Lite0 + LR-ASPP head) and the
   ``faithful`` one (torchvision DeepLabV3-ResNet101, the thesis' model).
2. :mod:`~mfpose.segmenter.train`: :func:`train_segmenter` on ``RUN/masks/`` (SOL or MOL), resumable.
3. :mod:`~mfpose.segmenter.predict`: :class:`Segmenter` for runtime use (``Segmenter.load(RUN)
   .predict(images)``), :func:`latency_ms`, and :func:`segment_dataset`, the offline pass that
   writes ``RUN/segmented/<image path>`` (background black) for the Regressor.
4. :mod:`~mfpose.segmenter.evaluate`: IoU against the simulator's masks (the only module here that
   reads ground truth; nothing above imports it, and :func:`evaluate_segmenter` is imported from it
   only when asked for).

Run layout::

    RUN/segmenter/checkpoint.pt     model, optimiser, scheduler, step, RNG, config (resumable)
    RUN/segmenter/config.json       the SegmenterConfig it was trained with
    RUN/segmenter/train_log.json    loss history, frames used, which weights it started from
    RUN/segmenter/overlays/...      on request: Appendix B pictures of test and test2 frames
    RUN/segmented/<image path>      the segmented images; segment_log.json beside them
"""

from mfpose.config import SegmenterConfig
from mfpose.segmenter.models import BACKGROUND, FaithfulSegmenter, FastSegmenter, build_model
from mfpose.segmenter.predict import Segmenter, apply_mask, latency_ms, segment_dataset, segmented_path
from mfpose.segmenter.train import SegmenterError, load_model, train_segmenter


def __getattr__(name: str):
    if name == "evaluate_segmenter":  # imported on demand: it reads ground truth, nothing else here does
        from mfpose.segmenter.evaluate import evaluate_segmenter

        return evaluate_segmenter
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BACKGROUND",
    "SegmenterConfig",
    "Segmenter",
    "SegmenterError",
    "FastSegmenter",
    "FaithfulSegmenter",
    "build_model",
    "train_segmenter",
    "load_model",
    "segment_dataset",
    "segmented_path",
    "apply_mask",
    "latency_ms",
    "evaluate_segmenter",
]
