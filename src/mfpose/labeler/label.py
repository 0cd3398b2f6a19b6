"""Labelling a dataset (SPEC §4, thesis Algorithm 1): the trained classifier's CAM and CSM, then the
approximate mask of every object frame, written to ``RUN/masks/<image path>.png`` (object = 255) with
the CAM-only mask under ``RUN/labeler/cam_masks/``; resumable (``RUN/labeler/label_log.json``).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mfpose.data.paths import frame_output
from mfpose.io import hash_file, read_json_or_empty
from mfpose.training import StageProgress

if TYPE_CHECKING:
    from mfpose.config import LabelerConfig
    from mfpose.data.dataset import Dataset, Frame
    from mfpose.labeler.approximate_mask import ApproxMask, Prior
    from mfpose.labeler.saliency import Saliency

ALGORITHM_FIELDS = (
    "cam_class",
    "cam_versus",
    "cam_threshold",
    "csm_std_factor",
    "csm_blur_kernel",
    "csm_blur_before_threshold",
    "close_kernel",
    "close_iterations",
    "bg_threshold",
    "fg_seed_erode",
    "grabcut_iterations",
    "grabcut_margin",
    "min_mask_pixels",
    "full_resolution_cams",
    "cam_scale",
    "kinematic_prior",
    "prior_radius_m",
    "prior_bg_factor",
)  # fmt: skip  (the LabelerConfig fields that change masks without retraining)


def mask_path(run: Path | str, frame: Frame) -> Path:
    """``RUN/masks/<the image's path relative to the dataset, suffix .png>`` (object = 255)."""
    return frame_output(run, "masks", frame, ".png")


def cam_mask_path(run: Path | str, frame: Frame) -> Path:
    """The CAM-only mask of a frame: ``RUN/labeler/cam_masks/<image path>.png``."""
    return frame_output(run, "labeler/cam_masks", frame, ".png")


def kinematic_prior(ds: Dataset, frame: Frame, cfg: LabelerConfig) -> Prior | None:
    """Where the robot's pose says the object is in the image, or ``None`` without a camera model.

    The object's position in the camera is ``inverse(camera_to_robot) ∘ O ∘ label`` (the label is
    computed from E and D, no ground truth); without an origin pose, the gripper's own position
    ``inverse(camera_to_robot) ∘ E`` stands in. The radius is ``prior_radius_m`` at that depth.
    """
    from mfpose.data.contact_sheet import label_in_camera
    from mfpose.geometry import pose_compose, pose_inverse, project_points
    from mfpose.labeler.approximate_mask import Prior

    K, cam = ds.K, ds.camera_to_robot
    if K is None or cam is None:
        return None
    pose = label_in_camera(ds, frame)
    if pose is None:
        pose = pose_compose(pose_inverse(cam), frame.ee_pose)
    z = float(pose[2])
    if z <= 1e-3:
        return None
    u, v = project_points(np.asarray(pose[None, :3]), K)[0]
    return Prior(float(u), float(v), float(cfg.prior_radius_m * K[0, 0] / z))


def classifier_input(image: np.ndarray, cfg: LabelerConfig):
    """The classifier's input ``(3, h, w)`` float in [0, 1] for an RGB image: at ``cfg.image_size``
    (the training size), or at the image's own size x ``cam_scale`` with ``full_resolution_cams``."""
    import cv2
    import torch

    H, W = image.shape[:2]
    if cfg.full_resolution_cams:
        size = (max(16, round(H * cfg.cam_scale)), max(16, round(W * cfg.cam_scale)))
    else:
        size = tuple(cfg.image_size) if cfg.image_size else (H, W)
    if size != (H, W):
        interp = cv2.INTER_AREA if size[0] < H else cv2.INTER_LINEAR
        image = cv2.resize(image, (size[1], size[0]), interpolation=interp)
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float() / 255.0


@dataclass
class FrameLabel:
    image: np.ndarray
    saliency: Saliency
    result: ApproxMask
    prior: Prior | None


def versus_class(classes: list[str], cfg: LabelerConfig) -> int | None:
    """The class whose logit the saliency is taken against (``cam_versus``), or ``None``."""
    from mfpose.data.dataset import NOCLASS

    several = sum(c != NOCLASS for c in classes) > 1
    wanted = cfg.cam_versus == "noclass" or (cfg.cam_versus == "auto" and several)
    return classes.index(NOCLASS) if wanted and NOCLASS in classes else None


def label_frame(model, cfg: LabelerConfig, ds: Dataset, frame: Frame) -> FrameLabel:
    """Algorithm 1 on one frame: CAM + CSM from the classifier, then the approximate mask."""
    from mfpose.data.dataset import read_image_checked
    from mfpose.labeler.approximate_mask import approximate_mask
    from mfpose.labeler.saliency import cam_and_csm

    image = read_image_checked(ds.image_path(frame), ds.image_size)
    cls = None
    if cfg.cam_class == "label" and frame.object in model.classes:
        cls = model.classes.index(frame.object)
    sal = cam_and_csm(model, classifier_input(image, cfg), cls, versus_class(model.classes, cfg))
    prior = kinematic_prior(ds, frame, cfg) if cfg.kinematic_prior else None
    return FrameLabel(image, sal, approximate_mask(image, sal.cam, sal.csm, cfg, prior), prior)


def apply_overrides(cfg: LabelerConfig, overrides: dict | None) -> LabelerConfig:
    """A copy of ``cfg`` with Algorithm 1 settings replaced (``None`` values are ignored)."""
    from mfpose.config import LabelerConfig

    c = LabelerConfig.from_json(cfg.to_json())
    for k, v in (overrides or {}).items():
        if v is None:
            continue
        if k not in ALGORITHM_FIELDS:
            raise ValueError(f"{k!r} is not an Algorithm 1 setting; choose from {', '.join(ALGORITHM_FIELDS)}")
        setattr(c, k, v)
    if c.cam_class not in ("top", "label"):
        raise ValueError(f"cam_class {c.cam_class!r} must be 'top' or 'label'")
    if c.cam_versus not in ("auto", "none", "noclass"):
        raise ValueError(f"cam_versus {c.cam_versus!r} must be 'auto', 'none' or 'noclass'")
    return c


def label_dataset(
    run: Path | str,
    data: Path | str | None = None,
    splits: Sequence[str] | None = None,
    overrides: dict | None = None,
    show_progress: bool = True,
) -> dict:
    """Write the approximate mask of every object frame of ``splits`` (default the config's
    ``label_splits``); resumes where an interrupted run stopped, redoes everything when the classifier
    or an Algorithm 1 setting changed. Returns the summary written to ``RUN/labeler/label_log.json``.
    """
    from mfpose.data.dataset import NOCLASS, Dataset
    from mfpose.io import write_image, write_json
    from mfpose.labeler.classifier import LabelerError, checkpoint_path, labeler_dir, load_model

    run = Path(run)
    model, cfg, state = load_model(run)
    cfg = apply_overrides(cfg, overrides)
    data = Path(data) if data is not None else Path(state["data"])
    ds = Dataset.load(data)
    splits = tuple(splits or cfg.label_splits)
    objects = [c for c in model.classes if c != NOCLASS]
    frames = [f for f in ds.select(split=list(splits)) if f.object in objects]
    if not frames:
        raise LabelerError(f"{data}: no images of {', '.join(objects)} in split {'/'.join(splits)} to label")
    stamp = _stamp(checkpoint_path(run), cfg)
    log_path = labeler_dir(run) / "label_log.json"
    log = read_json_or_empty(log_path)
    if log.get("stamp") != stamp:
        log = {"stamp": stamp, "frames": {}}
    algorithm = {k: getattr(cfg, k) for k in ALGORITHM_FIELDS}
    log.update({"data": str(data.resolve()), "classes": model.classes, "algorithm": algorithm})

    def finished(f: Frame) -> bool:
        return f.frame_id in log["frames"] and mask_path(run, f).is_file() and cam_mask_path(run, f).is_file()

    todo = [f for f in frames if not finished(f)]

    with StageProgress(show_progress) as prog:
        prog.stage("labelling", len(frames), len(frames) - len(todo))
        for i, f in enumerate(todo):
            lab = label_frame(model, cfg, ds, f)
            r = lab.result
            write_image(mask_path(run, f), r.mask.astype(np.uint8) * 255)
            write_image(cam_mask_path(run, f), r.cam_mask.astype(np.uint8) * 255)
            log["frames"][f.frame_id] = {
                "split": f.split,
                "object": f.object,
                "environment": f.environment,
                "top": model.classes[lab.saliency.top],
                "cam_class": model.classes[lab.saliency.cls],
                "probs": [round(float(p), 4) for p in lab.saliency.probs],
                "source": r.source,
                "pixels": int(r.mask.sum()),
                "cam_pixels": int(r.cam_mask.sum()),
                "grabcut_pixels": r.grabcut_pixels,
            }
            prog.advance()
            if (i + 1) % 25 == 0:
                write_json(log_path, log)
    done = [log["frames"][f.frame_id] for f in frames]
    log["summary"] = {
        "frames": len(frames),
        "splits": list(splits),
        "fallback_to_foreground": sum(d["source"] == "foreground" for d in done),
        "empty_masks": sum(d["pixels"] == 0 for d in done),
        "top_class_is_label": sum(d["top"] == d["object"] for d in done) / len(done),
    }
    write_json(log_path, log)
    return log["summary"]


def _stamp(ckpt: Path, cfg: LabelerConfig) -> str:
    h = hash_file(ckpt, hashlib.sha1())
    h.update(json.dumps({k: getattr(cfg, k) for k in ALGORITHM_FIELDS}, sort_keys=True).encode())
    return h.hexdigest()[:16]
