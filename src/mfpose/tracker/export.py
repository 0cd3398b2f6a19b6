"""Export of the runtime networks (:class:`PoseNet`, :class:`SegmenterNet`) to ONNX or TorchScript.

ONNX uses PyTorch's ``torch.export``-based exporter (the ``onnx`` and ``onnxscript`` packages) and runs
on onnxruntime's CPU provider; TorchScript uses ``torch.jit.trace``. Both are traced at one image size
``(H, W)``, batch 1 (the size is fixed in the graph). A run whose orientation sibling looks at an
object-centred crop computes its crop box in numpy between the siblings and cannot be exported.

Usage: ``exported_tracker(Tracker.load(RUN), OUT_DIR, (240, 427), "onnx").update(image)``: the same
tracker (filter, thresholds) running the exported networks.
"""

from __future__ import annotations

import copy
import io
import logging
import warnings
from contextlib import redirect_stdout
from pathlib import Path

import torch
from torch import nn

from mfpose.io import atomic_write
from mfpose.tracker.tracker import Tracker, TrackerError

FORMATS = ("onnx", "torchscript")
SUFFIX = {"onnx": ".onnx", "torchscript": ".pt"}


def export_module(module: nn.Module, example: torch.Tensor, path: Path | str, format: str = "onnx") -> Path:
    """Write ``module`` (eval mode) traced on ``example`` ``(1, 3, H, W)`` to ``path``, atomically."""
    if format not in FORMATS:
        raise TrackerError(f"unknown export format {format!r}; choose from {', '.join(FORMATS)}")
    if getattr(module, "cropper", None) is not None:
        raise TrackerError(
            "a Regressor with an object-centred orientation crop cannot be exported (its crop box is computed in numpy)"
        )
    module = module.eval()
    quiet = logging.getLogger("onnx_ir")  # its graph passes log notes about constant outputs
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        return _export(module, example, Path(path), format)
    finally:
        quiet.setLevel(level)


def _export(module: nn.Module, example: torch.Tensor, path: Path, format: str) -> Path:
    with warnings.catch_warnings(), torch.no_grad(), redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")  # tracer and deprecation chatter; the test compares the outputs instead
        if format == "onnx":

            def write(tmp: Path) -> None:
                torch.onnx.export(
                    module,
                    (example,),
                    str(tmp),
                    input_names=["images"],
                    dynamo=True,
                    verbose=False,
                    external_data=False,
                )
        else:
            traced = torch.jit.trace(module, (example,), check_trace=False)

            def write(tmp: Path) -> None:
                traced.save(str(tmp))

        return atomic_write(path, write)


class OnnxModule:
    """An exported ONNX graph as a callable on tensors (onnxruntime, CPU, torch's thread count)."""

    def __init__(self, path: Path | str, threads: int | None = None):
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        options.inter_op_num_threads = 1
        options.add_session_config_entry(
            "session.intra_op.allow_spinning", "0"
        )  # idle threads must not steal the CPU from torch
        self.path = Path(path)
        self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        self.input = self.session.get_inputs()[0]

    def __call__(self, images: torch.Tensor):
        if list(images.shape) != list(self.input.shape):
            raise TrackerError(f"{self.path} was exported for images {self.input.shape}, got {list(images.shape)}")
        out = [torch.from_numpy(o) for o in self.session.run(None, {self.input.name: images.numpy()})]
        return out[0] if len(out) == 1 else tuple(out)


def load_exported(path: Path | str):
    """The callable of an exported network: :class:`OnnxModule` for ``.onnx``, ``torch.jit.load`` otherwise."""
    path = Path(path)
    if not path.is_file():
        raise TrackerError(f"{path}: no exported network; run `mfpose export` first")
    if path.suffix == ".onnx":
        return OnnxModule(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # TorchScript's deprecation notice
        return torch.jit.load(str(path)).eval()


def export_tracker(
    tracker: Tracker, out_dir: Path | str, image_size: tuple[int, int], format: str = "onnx"
) -> dict[str, Path]:
    """Export a tracker's networks for images of ``image_size`` (H, W): ``{"net": path, "segment_net": path}``."""
    out_dir, example = Path(out_dir), torch.rand(1, 3, *image_size)
    paths = {"net": export_module(tracker.net, example, out_dir / f"posenet{SUFFIX[format]}", format)}
    if tracker.segment_net is not None:
        paths["segment_net"] = export_module(
            tracker.segment_net, example, out_dir / f"segmenter{SUFFIX[format]}", format
        )
    return paths


def exported_tracker(
    tracker: Tracker, out_dir: Path | str, image_size: tuple[int, int], format: str = "onnx"
) -> Tracker:
    """A copy of ``tracker`` running its exported networks (exported now into ``out_dir``)."""
    paths = export_tracker(tracker, out_dir, image_size, format)
    out = copy.copy(tracker)
    out.filter = copy.deepcopy(tracker.filter)
    out.net = load_exported(paths["net"])
    out.segment_net = load_exported(paths["segment_net"]) if "segment_net" in paths else None
    out.runtime = format
    return out
