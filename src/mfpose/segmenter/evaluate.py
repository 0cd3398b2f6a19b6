"""How good is the Segmenter? IoU against the simulator's masks, beside the Labeler's (SPEC §5, §12).

**Evaluation only**: this is the one Segmenter module that reads :mod:`mfpose.data.ground_truth`;
training, prediction and the offline pass never import it (a test checks).

``segmenter_iou`` in ``RUN/metrics.json`` is ``{split: mean IoU}`` over the object frames of each
split (the predicted mask of the frame's class against the ground truth; the IoU of two empty masks
is 1). ``segmenter`` beside it holds the details: per split and object the IoU; ``vs_labeler``, on
the frames that have a Labeler mask, the Segmenter's IoU next to the Labeler's (the thesis expects
a DeepLab to beat its own training labels); ``noclass``, the share of empty-gripper frames predicted
empty; the latency at the dataset's resolution (batch 1, median after warm-up); the weights it
started from. On request, overlays of test and test2 frames (thesis Appendix B) go to
``RUN/segmenter/overlays/<split>/<frame_id>.png``: the image with the predicted mask tinted and
outlined and the ground truth outlined in white, and the predicted mask beside it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from mfpose.data.dataset import NOCLASS, SPLITS, Dataset, read_image_checked
from mfpose.data.ground_truth import load_gt_mask
from mfpose.data.paths import inside
from mfpose.evaluation.evaluate import MetricsFileError, merge_metrics
from mfpose.io import write_image
from mfpose.labeler import mask_path
from mfpose.labeler.evaluate import iou
from mfpose.segmenter.predict import Segmenter, colour_mask, latency_ms, overlay, segment_frames
from mfpose.segmenter.train import SegmenterError, load_model, read_label, segmenter_dir
from mfpose.training import StageProgress

OVERLAY_SPLITS = ("test", "test2")


def _mean(v: Sequence[float]) -> float | None:
    return float(np.mean(v)) if len(v) else None


def overlay_frames(ds: Dataset, classes: Sequence[str], n: int) -> set[str]:
    """The frame ids of ``n`` object frames of each of test and test2, evenly spread over each split."""
    ids = set()
    for split in OVERLAY_SPLITS:
        frames = [f for f in ds.select(split) if f.object in classes[1:]]
        if frames and n > 0:
            ids |= {frames[int(i)].frame_id for i in np.unique(np.linspace(0, len(frames) - 1, n).round())}
    return ids


def overlay_picture(image: np.ndarray, pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Appendix B: the image with the prediction tinted and the ground truth outlined in white | the predicted mask."""
    import cv2

    left = overlay(image, pred)
    contours, _ = cv2.findContours(gt.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(left, contours, -1, (255, 255, 255), 1, cv2.LINE_AA)
    gap = np.full((image.shape[0], 4, 3), 255, np.uint8)
    return np.concatenate([left, gap, colour_mask(pred)], 1)


def evaluate_segmenter(
    data: Path | str,
    run: Path | str,
    overlays: int = 0,
    splits: Sequence[str] | None = None,
    latency_repeats: int = 20,
    show_progress: bool = True,
    batch: int = 8,
) -> dict:
    """Mean IoU per split and object of the Segmenter of ``run`` on ``data`` (every split by default),
    the Labeler's IoU on the same frames, the latency, ``overlays`` pictures of test and test2 frames;
    merges ``segmenter_iou`` and ``segmenter`` into ``RUN/metrics.json`` and returns what it merged."""
    run, data = Path(run), Path(data)
    model, cfg, state = load_model(run)
    seg = Segmenter(model, state["classes"], cfg, state["weights"])
    ds = Dataset.load(data)
    if not (data / "gt_masks").is_dir():
        raise SegmenterError(f"{data}: no gt_masks/ folder, so the Segmenter cannot be scored (simulated data has one)")
    frames = segment_frames(ds, seg.classes, splits)
    if not any(f.object != NOCLASS for f in frames):
        raise SegmenterError(f"{data}: no images of {', '.join(seg.classes[1:])} to evaluate the Segmenter on")
    pictures = (
        overlay_frames(ds, seg.classes, overlays) if splits is None or set(OVERLAY_SPLITS) & set(splits) else set()
    )
    rows = []  # (frame, Segmenter IoU | None for noclass, Labeler IoU | None, prediction empty)
    with StageProgress(show_progress) as prog:
        prog.stage("evaluating the Segmenter", len(frames))
        for i in range(0, len(frames), batch):
            chunk = frames[i : i + batch]
            images = [read_image_checked(ds.image_path(f), ds.image_size) for f in chunk]
            for f, image, pred in zip(chunk, images, seg.predict(np.stack(images))):
                if f.object == NOCLASS:
                    rows.append((f, None, None, not pred.any()))
                    continue
                gt = load_gt_mask(ds.root, f)
                own = pred == seg.classes.index(f.object)
                labeled = mask_path(run, f).is_file()
                lab_iou = iou(read_label(run, f, seg.classes, ds.image_size) > 0, gt) if labeled else None
                rows.append((f, iou(own, gt), lab_iou, not own.any()))
                if f.frame_id in pictures:
                    picture = overlay_picture(image, pred, gt)
                    write_image(
                        inside(
                            segmenter_dir(run) / "overlays" / f.split, f"{f.frame_id}.png", f"frame_id {f.frame_id!r}"
                        ),
                        picture,
                    )
            prog.advance(len(chunk))

    details: dict = {"splits": {}}
    for split in [s for s in SPLITS if any(r[0].split == s for r in rows)]:
        srows = [r for r in rows if r[0].split == split and r[1] is not None]
        entry: dict = {"n": len(srows), "iou": _mean([r[1] for r in srows]), "objects": {}}
        for obj in sorted({r[0].object for r in srows}):
            orows = [r for r in srows if r[0].object == obj]
            entry["objects"][obj] = {
                "n": len(orows),
                "iou": _mean([r[1] for r in orows]),
                "empty_predictions": sum(r[3] for r in orows),
            }
        lrows = [r for r in srows if r[2] is not None]
        if lrows:
            entry["vs_labeler"] = {
                "n": len(lrows),
                "segmenter_iou": _mean([r[1] for r in lrows]),
                "labeler_iou": _mean([r[2] for r in lrows]),
            }
        nrows = [r for r in rows if r[0].split == split and r[1] is None]
        if nrows:
            entry["noclass"] = {"n": len(nrows), "predicted_empty": sum(r[3] for r in nrows) / len(nrows)}
        details["splits"][split] = entry
    details.update(
        {
            "model": cfg.model,
            "classes": seg.classes,
            "weights": seg.weights,
            "image_size": cfg.image_size,
            "latency_ms": latency_ms(seg, ds.image_size, latency_repeats),
            "latency_size": list(ds.image_size),
            "latency_threads": torch.get_num_threads(),
            "overlays": sorted(pictures),
        }
    )
    merged = {
        "segmenter_iou": {s: e["iou"] for s, e in details["splits"].items() if e["iou"] is not None},
        "segmenter": details,
    }
    try:
        merge_metrics(run, merged)
    except MetricsFileError as e:
        raise SegmenterError(str(e)) from None
    return merged


__all__ = ["evaluate_segmenter", "overlay_picture", "overlay_frames"]
