"""Training the Segmenter on the Labeler's masks (SPEC §5, thesis §3.4.1, §4.3.2).

The labels are only the approximate masks the Labeler wrote, ``RUN/masks/<image path>.png``
(object = 255): SOL, a binary mask (class 1 = the object); MOL, the mask takes the frame's object
class; noclass frames (empty gripper) are all background (class 0). An object frame whose Labeler
mask is empty (a Labeler failure) is left out and counted. Images and masks are resized to the
network's input size once, then every step draws a batch, applies random scale / pad-crop / mirror
to image and mask together and colour jitter to the image, and minimises the per-pixel
cross-entropy with Adam (new layers and fine-tuned layers at their own rates).

``RUN/segmenter/`` holds ``checkpoint.pt`` (model, optimiser, scheduler, step, RNG state, config;
written atomically every ``checkpoint_every`` steps, loaded with ``weights_only=True``; an
interrupted run resumes from it and continues the same random sequence), ``config.json`` and
``train_log.json`` (loss history, frames used, which weights were loaded).

This module never reads ground truth (``mfpose.data.ground_truth``): a test checks it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mfpose.config import LabelerConfig, SegmenterConfig, load_config, save_config
from mfpose.data.augment import camera_effects, colour_jitter, paste_objects, paste_occluders, scale_pad_crop
from mfpose.data.dataset import NOCLASS, Dataset, Frame
from mfpose.data.images import load_uint8_images
from mfpose.data.masks import read_mask
from mfpose.io import restore_stage_checkpoint, save_stage_checkpoint, write_json
from mfpose.labeler import mask_path
from mfpose.labeler.classifier import LabelerError, labeler_classes
from mfpose.segmenter.models import BACKGROUND, build_model
from mfpose.training import StageProgress, check_finite, checkpoint_to_resume, exponential_decay, train_steps

CHECKPOINT_FORMAT = "mfpose-segmenter-checkpoint"
CHECKPOINT_VERSION = 1


class SegmenterError(ValueError):
    """Bad input to the Segmenter; the message is one sentence naming the file or setting."""


def segmenter_dir(run: Path | str) -> Path:
    return Path(run) / "segmenter"


def checkpoint_path(run: Path | str) -> Path:
    return segmenter_dir(run) / "checkpoint.pt"


# ------------------------------------------------------------------------------------------ the data
def segmenter_classes(ds: Dataset, run: Path | str, cfg: SegmenterConfig) -> list[str]:
    """``[background, object]`` (SOL) or ``[background, every object]`` (MOL).

    An unset ``cfg.setting`` (and ``cfg.object``) is taken from the run's Labeler, whose masks are
    the labels; both are filled in ``cfg``.
    """
    labeler_cfg = Path(run) / "labeler" / "config.json"
    if cfg.setting is None:
        lab = load_config(labeler_cfg, LabelerConfig) if labeler_cfg.is_file() else None
        cfg.setting = lab.setting if lab else "sol"
        if lab and lab.setting == "sol" and cfg.object is None:
            cfg.object = lab.object
    try:
        classes = labeler_classes(ds, cfg)  # the same rules (and sentences) as the Labeler's
    except LabelerError as e:
        raise SegmenterError(str(e)) from None
    return [BACKGROUND, *classes[1:]]


def training_frames(ds: Dataset, classes: Sequence[str], splits: Sequence[str]) -> list[Frame]:
    """The frames of ``splits`` showing one of the objects of ``classes``, and the noclass frames."""
    frames = [f for f in ds.select(split=list(splits)) if f.object in classes[1:] or f.object == NOCLASS]
    for c in classes[1:]:
        if not any(f.object == c for f in frames):
            raise SegmenterError(f"{ds.root}: no images of {c!r} in split {'/'.join(splits)} to train the Segmenter on")
    return frames


def read_label(run: Path | str, frame: Frame, classes: Sequence[str], size: tuple[int, int]) -> np.ndarray:
    """The Labeler's mask of ``frame`` as class indices ``(H, W)`` uint8 at the dataset's ``size``:
    the frame's class where the mask is set, 0 elsewhere; all 0 for a noclass frame."""
    if frame.object == NOCLASS:
        return np.zeros(size, np.uint8)
    mask = read_mask(
        mask_path(run, frame),
        size,
        SegmenterError,
        f"the Labeler's mask of frame {frame.frame_id!r}",
        f"run `mfpose label run` on split {frame.split}",
    )
    return (mask * classes.index(frame.object)).astype(np.uint8)


def read_labels(
    run: Path, ds: Dataset, frames: Sequence[Frame], classes: Sequence[str], size: tuple[int, int]
) -> tuple[torch.Tensor, list[Frame], list[str]]:
    """``(labels (N, h, w) uint8 at the network's input size, frames used, ids of empty masks left out)``."""
    import cv2

    if not (Path(run) / "masks").is_dir():
        raise SegmenterError(
            f"{run}: no Labeler masks ({Path(run) / 'masks'} is missing); run `mfpose label train` "
            "and `mfpose label run` first"
        )
    labels, used, empty = [], [], []
    for f in frames:
        lab = read_label(run, f, classes, ds.image_size)
        if f.object != NOCLASS and not lab.any():
            empty.append(f.frame_id)
            continue
        if lab.shape != tuple(size):
            lab = cv2.resize(lab, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
        labels.append(lab)
        used.append(f)
    if not any(f.object != NOCLASS for f in used):
        raise SegmenterError(
            f"{run / 'masks'}: every Labeler mask of the training frames is empty; nothing to learn from"
        )
    return torch.from_numpy(np.stack(labels)), used, empty


def class_weights(labels: torch.Tensor, n_classes: int) -> torch.Tensor:
    """``(n_classes,)`` cross-entropy weights ``1 / sqrt(share of the pixels)`` of the ``labels`` ``(N, H, W)``,
    scaled so that the pixels' mean weight is 1 (a class with no pixel gets the largest weight).

    >>> [round(w, 4) for w in class_weights(torch.tensor([[[0, 0, 0, 1]]]), 2).tolist()]  # 1 : sqrt(3)
    [0.8453, 1.4641]
    """
    share = torch.bincount(labels.flatten(), minlength=n_classes).double() / labels.numel()
    w = 1 / share.clamp_min(share[share > 0].min()).sqrt()
    return (w / (w * share).sum()).float()


def augment(
    images: torch.Tensor, labels: torch.Tensor, cfg: SegmenterConfig, gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random scale, pad-and-crop back to the input size and mirror, applied to each image and its
    mask together (:func:`mfpose.data.augment.scale_pad_crop`: masks resized nearest and padded with
    background, images antialiased and padded mid-grey), other images' objects pasted in
    (:func:`~mfpose.data.augment.paste_objects`), then colour jitter on the images; then a real
    camera's effects and occluders centred on the object's pixels, which become background
    (:func:`~mfpose.data.augment.camera_effects`, :func:`~mfpose.data.augment.paste_occluders`).
    ``(B, 3, H, W)`` uint8 and ``(B, H, W)`` -> float in [0, 1] and long.
    """
    x, y = scale_pad_crop(
        images.float() / 255.0, gen, cfg.scale_range, cfg.pad_fraction, mirror=cfg.mirror, masks=labels, antialias=True
    )
    x, y = paste_objects(x, y, gen, cfg.paste_objects)
    if cfg.colour_jitter > 0:
        j = cfg.colour_jitter
        x = colour_jitter(x, gen, brightness=j, contrast=j, saturation=j)
    x = camera_effects(x, gen, cfg.camera_effects)
    if cfg.occluders:
        yy, xx = torch.meshgrid(torch.arange(y.shape[1]), torch.arange(y.shape[2]), indexing="ij")
        area = (y > 0).sum((1, 2)).clamp_min(1)
        centres = torch.stack([(xx * (y > 0)).sum((1, 2)) / area, (yy * (y > 0)).sum((1, 2)) / area], 1)
        x, hidden = paste_occluders(x, gen, cfg.occluders, centres)
        y = y.masked_fill(hidden, 0)
    return x, y


# ------------------------------------------------------------------------------------- checkpoints
def save_checkpoint(
    path: Path,
    model,
    optimizer,
    scheduler,
    step: int,
    cfg: SegmenterConfig,
    classes: Sequence[str],
    gen: torch.Generator,
    history: list,
    done: bool,
    data: str,
    weights: str,
    frames: dict,
) -> None:
    save_stage_checkpoint(
        path,
        CHECKPOINT_FORMAT,
        CHECKPOINT_VERSION,
        model,
        optimizer,
        scheduler,
        step,
        cfg.to_json(),
        gen,
        history,
        done,
        classes=list(classes),
        data=data,
        weights=weights,
        frames=json.dumps(frames),
    )


def load_checkpoint(path: Path) -> dict:
    """The checkpoint's contents; a :class:`SegmenterError` for a missing, corrupt or foreign file."""
    from mfpose.io import load_stage_checkpoint

    state = load_stage_checkpoint(
        path, SegmenterError, "Segmenter", "mfpose segment train", CHECKPOINT_FORMAT, CHECKPOINT_VERSION
    )
    state["config"] = SegmenterConfig.from_json(json.loads(state["config"]))
    for k in ("history", "frames"):
        state[k] = json.loads(state[k])
    return state


def load_model(run: Path | str) -> tuple[torch.nn.Module, SegmenterConfig, dict]:
    """The trained network of a run (eval mode), its config and the checkpoint's metadata."""
    path = checkpoint_path(run)
    state = load_checkpoint(path)
    cfg: SegmenterConfig = state["config"]
    if not state["done"]:
        raise SegmenterError(
            f"{path}: training stopped at step {state['step']} of {cfg.iterations}; run "
            "`mfpose segment train` again to finish it"
        )
    # no download and no weights file: the checkpoint holds every weight
    blank = SegmenterConfig.from_json({**cfg.to_json(), "pretrained": False, "weights": None})
    model = build_model(blank, len(state["classes"]))
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as e:
        raise SegmenterError(f"{path}: does not fit a {cfg.model} Segmenter ({str(e).splitlines()[0]})") from None
    return model.eval(), cfg, state


# ----------------------------------------------------------------------------------------- training
@dataclass
class TrainResult:
    run: Path
    step: int
    classes: list[str]
    history: list[dict]
    weights: str
    frames: dict
    resumed_from: int
    seconds: float


def _describe(cfg: SegmenterConfig) -> str:
    what = (cfg.setting or "sol").upper() + (f" {cfg.object}" if cfg.setting == "sol" else "")
    size = "x".join(map(str, cfg.image_size)) if cfg.image_size else "dataset size"
    return f"{what}, {cfg.model} model at {size}"


def make_optimizer(model, cfg: SegmenterConfig):
    """Adam with the new layers at ``lr_new`` and the fine-tuned ones at ``lr_finetune``, both decayed
    exponentially to ``lr_final_fraction`` of themselves over ``iterations``."""
    groups = [
        {"params": list(model.new_parameters()), "lr": cfg.lr_new},
        {"params": list(model.finetuned_parameters()), "lr": cfg.lr_finetune},
    ]
    optimizer = torch.optim.Adam([g for g in groups if g["params"]])
    return optimizer, exponential_decay(optimizer, cfg.lr_final_fraction, cfg.iterations)


def train_segmenter(
    data: Path | str, run: Path | str, cfg: SegmenterConfig, show_progress: bool = True, stop_after: int | None = None
) -> TrainResult:
    """Train (or resume) the Segmenter of a run on the run's Labeler masks.

    ``stop_after`` stops after that many steps of this call (tests use it to simulate an interruption).
    """
    t0 = time.time()
    run = Path(run)
    ds = Dataset.load(data)
    cfg = SegmenterConfig.from_json(cfg.to_json())  # the caller's config is not changed
    classes = segmenter_classes(ds, run, cfg)
    ckpt = checkpoint_path(run)
    state, cfg = checkpoint_to_resume(ckpt, load_checkpoint, cfg, classes, SegmenterError, "Segmenter", _describe)
    size = tuple(cfg.image_size) if cfg.image_size else ds.image_size
    if state is None or not state["done"]:  # the labels first: a missing mask fails before any network is built
        labels, used, empty = read_labels(run, ds, training_frames(ds, classes, cfg.train_splits), classes, size)

    gen = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg, len(classes))
    optimizer, scheduler = make_optimizer(model, cfg)
    step, history, done, weights, frames_info = 0, [], False, model.weights, {}
    if state is not None:
        step, history, done = restore_stage_checkpoint(state, model, optimizer, scheduler, gen)  # dropout's RNG too
        weights, frames_info = state["weights"], state["frames"]
    resumed_from = step
    segmenter_dir(run).mkdir(parents=True, exist_ok=True)
    save_config(segmenter_dir(run) / "config.json", cfg)
    data_str = str(Path(data).resolve())

    if not done:
        with StageProgress(show_progress) as prog:
            prog.stage("loading images", len(used))
            images = load_uint8_images(ds, used, size, prog.advance)
            frames_info = {
                "splits": list(cfg.train_splits),
                "images": len(used),
                "noclass": sum(f.object == NOCLASS for f in used),
                "empty_masks_left_out": empty,
            }

            weight = class_weights(labels, len(classes)) if cfg.class_weights == "balanced" else None

            def train_step(i: int) -> dict[str, float]:
                idx = torch.randint(0, len(used), (cfg.batch_size,), generator=gen)
                x, y = augment(images[idx], labels[idx], cfg, gen)
                loss = F.cross_entropy(model(x), y, weight=weight)
                check_finite(loss, i, SegmenterError, "lower the learning rates")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                scheduler.step()
                history.append({"step": i + 1, "loss": round(loss.item(), 5), "lr": scheduler.get_last_lr()[0]})
                return {"loss": loss.item()}

            def save(steps: int, finished: bool) -> None:
                save_checkpoint(
                    ckpt,
                    model,
                    optimizer,
                    scheduler,
                    steps,
                    cfg,
                    classes,
                    gen,
                    history,
                    finished,
                    data_str,
                    weights,
                    frames_info,
                )

            model.train()
            step = train_steps(
                train_step, step, cfg.iterations, cfg.checkpoint_every, save, prog, "training the Segmenter", stop_after
            )
            if step < cfg.iterations:
                return TrainResult(run, step, classes, history, weights, frames_info, resumed_from, time.time() - t0)

    write_json(
        segmenter_dir(run) / "train_log.json",
        {
            "classes": classes,
            "steps": step,
            "weights": weights,
            "frames": frames_info,
            "config": cfg.to_json(),
            "data": data_str,
            "history": history,
        },
    )
    return TrainResult(run, step, classes, history, weights, frames_info, resumed_from, time.time() - t0)


__all__ = [
    "SegmenterError",
    "train_segmenter",
    "load_model",
    "load_checkpoint",
    "checkpoint_path",
    "segmenter_dir",
    "segmenter_classes",
    "augment",
    "read_label",
    "read_labels",
    "training_frames",
]
