"""How good are the Labeler's masks? IoU against the simulator's ground truth (SPEC §4, §12).

**Evaluation only**: this is the one Labeler module that reads :mod:`mfpose.data.ground_truth`;
training and labelling never import it (a test checks).

``labeler_iou`` / ``cam_iou`` in ``RUN/metrics.json`` are the mean IoU on the ``train`` split (the
images the Segmenter learns from) of the approximate masks and of the CAM-only masks (the thresholded
CAM's largest component); ``labeler`` beside them holds the details: per split, object and
environment, the classifier's accuracy, the GrabCut fallback count. The IoU of two empty masks is 1.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mfpose.data.dataset import NOCLASS, Dataset, DatasetError
from mfpose.data.ground_truth import load_gt_mask
from mfpose.data.masks import read_mask
from mfpose.evaluation.evaluate import MetricsFileError, merge_metrics
from mfpose.labeler import cam_mask_path, mask_path
from mfpose.labeler.classifier import LabelerError, labeler_dir

HEADLINE_SPLIT = "train"


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty).

    >>> iou(np.array([1, 1, 0, 0], bool), np.array([0, 1, 1, 0], bool))
    0.3333333333333333
    """
    union = int(np.logical_or(a, b).sum())
    return 1.0 if union == 0 else int(np.logical_and(a, b).sum()) / union


def _read_mask(path: Path) -> np.ndarray:
    return read_mask(path, error=LabelerError, hint="run `mfpose label run` first")


def _mean(v: Sequence[float]) -> float | None:
    return float(np.mean(v)) if len(v) else None


def evaluate_labeler(data: Path | str, run: Path | str) -> dict:
    """Mean IoU per split / object / environment of the masks a run wrote; merges the headline
    numbers into ``RUN/metrics.json`` (other keys are kept) and returns what it merged."""
    run, data = Path(run), Path(data)
    log_path = labeler_dir(run) / "label_log.json"
    if not log_path.is_file():
        raise LabelerError(f"{log_path}: missing; run `mfpose label run` first")
    log = json.loads(log_path.read_text())
    ds = Dataset.load(data)
    if not (data / "gt_masks").is_dir():
        raise LabelerError(f"{data}: no gt_masks/ folder, so the masks cannot be scored (simulated data has one)")
    frames = [f for f in ds.frames if f.frame_id in log.get("frames", {}) and f.object != NOCLASS]
    if not frames:
        raise LabelerError(f"{run}: no labelled frames of {data} to evaluate")
    rows = []
    for f in frames:
        try:
            gt = load_gt_mask(ds.root, f)
        except DatasetError as e:
            raise LabelerError(str(e)) from None
        m, c = _read_mask(mask_path(run, f)), _read_mask(cam_mask_path(run, f))
        if m.shape != gt.shape:
            raise LabelerError(
                f"{mask_path(run, f)}: mask is {m.shape[0]}x{m.shape[1]}, the ground truth {gt.shape[0]}x{gt.shape[1]}"
            )
        rows.append((f, iou(m, gt), iou(c, gt), log["frames"][f.frame_id].get("source")))

    details: dict = {"splits": {}}
    for split in sorted({r[0].split for r in rows}):
        srows = [r for r in rows if r[0].split == split]
        entry = {
            "n": len(srows),
            "iou": _mean([r[1] for r in srows]),
            "cam_iou": _mean([r[2] for r in srows]),
            "fallback_to_foreground": sum(r[3] == "foreground" for r in srows),
            "objects": {},
        }
        for obj in sorted({r[0].object for r in srows}):
            orows = [r for r in srows if r[0].object == obj]
            envs = {}
            for env in sorted({r[0].environment for r in orows}):
                erows = [r for r in orows if r[0].environment == env]
                envs[env] = {
                    "n": len(erows),
                    "iou": _mean([r[1] for r in erows]),
                    "cam_iou": _mean([r[2] for r in erows]),
                }
            entry["objects"][obj] = {
                "n": len(orows),
                "iou": _mean([r[1] for r in orows]),
                "cam_iou": _mean([r[2] for r in orows]),
                "environments": envs,
            }
        details["splits"][split] = entry
    head = details["splits"].get(HEADLINE_SPLIT)
    train_log = labeler_dir(run) / "train_log.json"
    if train_log.is_file():
        tl = json.loads(train_log.read_text())
        details["classifier_accuracy"] = tl.get("accuracy")
        details["classes"] = tl.get("classes")
        details["weights"] = tl.get("weights")
    details["headline_split"] = HEADLINE_SPLIT
    details["algorithm"] = log.get("algorithm")
    merged = {
        "labeler_iou": head["iou"] if head else None,
        "cam_iou": head["cam_iou"] if head else None,
        "labeler": details,
    }
    try:
        merge_metrics(run, merged)
    except MetricsFileError as e:
        raise LabelerError(str(e)) from None
    return merged
