"""The trained Segmenter at runtime, and the offline pass that writes the segmented images (SPEC §5).

``predict`` takes RGB images ``(B, H, W, 3)`` uint8 and returns class-index masks ``(B, H, W)`` uint8::

    >>> seg = Segmenter.load("runs/mug")                  # doctest: +SKIP
    >>> masks = seg.predict(images)                       # doctest: +SKIP
    >>> masks.shape, seg.classes                          # doctest: +SKIP
    ((8, 240, 427), ['background', 'mug'])

:func:`segment_dataset` writes ``RUN/segmented/<image path>``: every image with its background
(class 0) black, same relative path and format, which the Regressor reads with ``--input
segmented``. It resumes: frames already written by the same checkpoint are kept, every file is
written atomically, so an interruption never leaves a half-written image. **Bad frames**: an image
that is missing, unreadable or of the wrong size is skipped and named (one sentence each) in the
summary and in ``RUN/segmented/segment_log.json``; everything else is written (the CLI then exits
1, so that scripts notice), and a rerun after fixing them does only those.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mfpose.config import SegmenterConfig
from mfpose.data.dataset import NOCLASS, Dataset, DatasetError, Frame, read_image_checked
from mfpose.data.paths import frame_output
from mfpose.io import hash_file, read_json_or_empty, write_image, write_json
from mfpose.segmenter.train import checkpoint_path, load_model
from mfpose.training import StageProgress

CLASS_COLOURS = ((0, 0, 0), (255, 64, 64), (64, 160, 255), (255, 200, 0), (64, 220, 120), (220, 90, 255))


class Segmenter:
    """A trained Segmenter: :meth:`predict` on uint8 images, :meth:`logits` on float tensors.

    ``model`` is the torch module (eval mode), ``classes`` its class names (0: background),
    ``config`` its :class:`~mfpose.config.SegmenterConfig`, ``weights`` what it was initialised from.
    The network runs at ``config.image_size`` (inputs are resized to it); the outputs are at the
    input's resolution (logits upsampled bilinearly).
    """

    def __init__(self, model: torch.nn.Module, classes: Sequence[str], config: SegmenterConfig, weights: str = ""):
        self.model, self.classes, self.config, self.weights = model.eval(), list(classes), config, weights

    @classmethod
    def load(cls, run: Path | str, device: str | torch.device = "cpu") -> Segmenter:
        """The Segmenter trained in ``RUN/segmenter/`` (a :class:`SegmenterError` when there is none)."""
        model, cfg, state = load_model(run)
        return cls(model.to(device), state["classes"], cfg, state["weights"])

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    def logits(self, images: torch.Tensor) -> torch.Tensor:
        """Class logits ``(B, K, H, W)`` of RGB images ``(B, 3, H, W)`` in ``[0, 1]``, at their resolution."""
        size = tuple(images.shape[-2:])
        net_size = tuple(self.config.image_size) if self.config.image_size else size
        x = images if net_size == size else F.interpolate(images, size=net_size, mode="bilinear", align_corners=False)
        out = self.model(x)
        return out if net_size == size else F.interpolate(out, size=size, mode="bilinear", align_corners=False)

    @torch.no_grad()
    def predict(self, images: np.ndarray | Sequence[np.ndarray], batch: int = 8) -> np.ndarray:
        """Class-index masks ``(B, H, W)`` uint8 (0: background) of RGB images ``(B, H, W, 3)`` uint8
        (an array or a list of same-sized ones)."""
        arr = np.stack(list(images)) if not isinstance(images, np.ndarray) else images
        if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[-1] != 3:
            raise ValueError(f"images must be (B, H, W, 3) uint8 RGB, got {arr.shape} {arr.dtype}")
        out = np.empty(arr.shape[:3], np.uint8)
        for i in range(0, len(arr), batch):
            chunk = torch.from_numpy(np.array(arr[i : i + batch]))  # a copy: decoded images may be read-only
            x = chunk.to(self.device).permute(0, 3, 1, 2).float() / 255
            out[i : i + batch] = self.logits(x).argmax(1).to(torch.uint8).cpu().numpy()
        return out


def apply_mask(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``image`` ``(H, W, 3)`` with every background pixel (``mask == 0``) black."""
    return image * (mask > 0)[..., None].astype(image.dtype)


def overlay(image: np.ndarray, mask: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    """RGB ``(H, W, 3)``: ``image`` with each class of ``mask`` tinted in its colour and outlined."""
    import cv2

    out = image.copy()
    palette = _palette(int(mask.max()) + 1)
    for c in np.unique(mask[mask > 0]):
        m = mask == c
        out[m] = ((1 - alpha) * out[m] + alpha * palette[c]).astype(np.uint8)
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, tuple(int(v) for v in palette[c]), 1, cv2.LINE_AA)
    return out


def colour_mask(mask: np.ndarray) -> np.ndarray:
    """RGB ``(H, W, 3)`` picture of a class-index mask (background black)."""
    return _palette(int(mask.max()) + 1)[mask]


def _palette(n: int) -> np.ndarray:
    """``(n, 3)`` uint8 colours: black for the background, then the class colours in turn."""
    return np.array(
        [CLASS_COLOURS[0]] + [CLASS_COLOURS[1 + i % (len(CLASS_COLOURS) - 1)] for i in range(n - 1)], np.uint8
    )


def latency_ms(segmenter: Segmenter, size: tuple[int, int] = (240, 427), repeats: int = 20, warmup: int = 3) -> float:
    """Median milliseconds of :meth:`Segmenter.predict` on one ``size`` frame (batch 1), after ``warmup`` runs."""
    image = np.random.default_rng(0).integers(0, 256, (1, *size, 3), dtype=np.uint8)
    for _ in range(warmup):
        segmenter.predict(image)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        segmenter.predict(image)
        times.append(1000 * (time.perf_counter() - t))
    return float(np.median(times))


# -------------------------------------------------------------------------------- the offline pass
def segmented_dir(run: Path | str) -> Path:
    return Path(run) / "segmented"


def segmented_path(run: Path | str, frame: Frame) -> Path:
    """``RUN/segmented/<the image's path relative to the dataset>`` (same format)."""
    return frame_output(run, "segmented", frame)


def segment_frames(ds: Dataset, classes: Sequence[str], splits: Sequence[str] | None = None) -> list[Frame]:
    """The frames a Segmenter of ``classes`` segments: its objects' and the noclass frames of ``splits`` (all: None)."""
    frames = ds.select(split=None if splits is None else list(splits))
    return [f for f in frames if f.object in classes[1:] or f.object == NOCLASS]


def segment_dataset(
    run: Path | str,
    data: Path | str | None = None,
    splits: Sequence[str] | None = None,
    show_progress: bool = True,
    batch: int = 8,
) -> dict:
    """Write the segmented image of every frame of ``splits`` (default: all, noclass frames included)
    of the Segmenter's objects to ``RUN/segmented/``; resumable; bad images skipped and named (see
    the module's docstring). Returns the summary written to ``RUN/segmented/segment_log.json``:
    ``frames``, ``written``, ``kept`` (already there), ``skipped`` ``{frame_id: sentence}``, ``splits``.
    """
    run = Path(run)
    model, cfg, state = load_model(run)
    seg = Segmenter(model, state["classes"], cfg, state["weights"])
    ds = Dataset.load(data if data is not None else state["data"])
    frames = segment_frames(ds, seg.classes, splits)
    if not frames:
        where = "/".join(splits) if splits else "any split"
        raise DatasetError(f"{ds.root}: no images of {', '.join(seg.classes[1:])} or noclass in {where} to segment")
    log_path = segmented_dir(run) / "segment_log.json"
    stamp = hash_file(checkpoint_path(run), hashlib.sha1()).hexdigest()[:16]
    log = read_json_or_empty(log_path)
    if log.get("stamp") != stamp:
        log = {"stamp": stamp, "frames": {}}
    log.update({"data": str(ds.root.resolve()), "classes": seg.classes, "weights": seg.weights})
    todo = [f for f in frames if not (f.frame_id in log["frames"] and segmented_path(run, f).is_file())]
    skipped: dict[str, str] = {}
    with StageProgress(show_progress) as prog:
        prog.stage("segmenting", len(frames), len(frames) - len(todo))
        for i in range(0, len(todo), batch):
            chunk, images = [], []
            for f in todo[i : i + batch]:
                try:
                    images.append(read_image_checked(ds.image_path(f), ds.image_size))
                    chunk.append(f)
                except DatasetError as e:
                    skipped[f.frame_id] = str(e)
            masks = seg.predict(np.stack(images)) if images else []
            for f, image, mask in zip(chunk, images, masks):
                write_image(segmented_path(run, f), apply_mask(image, mask))
                log["frames"][f.frame_id] = {"split": f.split, "object": f.object, "pixels": int((mask > 0).sum())}
            prog.advance(len(todo[i : i + batch]))
            if (i // batch + 1) % 10 == 0:
                write_json(log_path, log)
    log["summary"] = {
        "frames": len(frames),
        "written": len(todo) - len(skipped),
        "kept": len(frames) - len(todo),
        "skipped": skipped,
        "splits": sorted({f.split for f in frames}),
        "output": str(segmented_dir(run)),
    }
    write_json(log_path, log)
    return log["summary"]


__all__ = [
    "Segmenter",
    "apply_mask",
    "overlay",
    "colour_mask",
    "latency_ms",
    "segment_dataset",
    "segmented_path",
    "segment_frames",
]
