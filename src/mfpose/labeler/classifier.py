"""The Labeler's classifier "GAP-HiRes" (SPEC §4, thesis §3.3.1, §4.3.1) and its training loop.

The model is a backbone cut at a stride that keeps the maps sharp (VGG16 without pool4/pool5 at
stride 8, or EfficientNet-Lite0 at stride 16), then the thesis' head::

    fc6: 3x3 conv C -> 1024, bias, ReLU      (``head_channels[0]``)
    fc7: 3x3 conv 1024 -> 1024, bias, ReLU   (``head_channels[1]``)
    fc8: 1x1 conv 1024 -> classes, bias      -> the Class Activation Maps (one per class)
    GAP over the fc8 maps                    -> logits -> softmax (in the cross-entropy loss)

SOL ("single object library"): classes ``[noclass, object]``; MOL: ``[noclass, every object]``.
Training: SGD with Nesterov momentum, exponential learning-rate decay, weight decay, random scale /
pad-crop / mirror; class-balanced batches. With a frozen backbone the head can train on cached
features of a few augmented copies of each image (``feature_cache``), which buys many more steps.
A checkpoint (``RUN/labeler/checkpoint.pt``) holds the model, optimiser, scheduler, step, RNG state
and config; an interrupted run resumes from it. All
training randomness comes from one ``torch.Generator`` whose state is saved, so a resumed run
continues the same sequence. Checkpoints load with ``torch.load(weights_only=True)``.

This module never reads ground truth (``mfpose.data.ground_truth``); class labels are implicit in
which object was held.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from mfpose.backbones import load_backbone
from mfpose.config import LabelerConfig
from mfpose.data.augment import scale_pad_crop
from mfpose.data.dataset import NOCLASS, Dataset, Frame
from mfpose.data.images import load_uint8_images
from mfpose.io import restore_stage_checkpoint, save_stage_checkpoint, write_json
from mfpose.training import StageProgress, check_finite, checkpoint_to_resume, exponential_decay, train_steps

CHECKPOINT_FORMAT = "mfpose-labeler-checkpoint"
CHECKPOINT_VERSION = 1


class LabelerError(ValueError):
    """Bad input to the Labeler; the message is one sentence naming the file or setting."""


# ----------------------------------------------------------------------------------------- the model
class GapHiRes(nn.Module):
    """Backbone + GAP-HiRes head. ``forward(images)`` returns ``(logits (B, K), cams (B, K, h, w))``.

    ``images`` are RGB in ``[0, 1]`` ``(B, 3, H, W)`` of any size (the model is fully convolutional).

    >>> m = GapHiRes(["noclass", "mug"], "efficientnet_lite0", "stride16", (8, 8), pretrained=False)
    >>> logits, cams = m(torch.rand(2, 3, 48, 85))
    >>> tuple(logits.shape), tuple(cams.shape)
    ((2, 2), (2, 2, 3, 6))
    """

    def __init__(
        self,
        classes: Sequence[str],
        backbone: str,
        end: str,
        head_channels: Sequence[int] = (1024, 1024),
        pretrained: bool = True,
        weights: str | None = None,
    ):
        super().__init__()
        self.classes = list(classes)
        self.backbone = load_backbone(backbone, end, pretrained=pretrained, weights=weights)
        c0 = self.backbone.channels
        c1, c2 = head_channels
        self.fc6 = nn.Conv2d(c0, c1, 3, padding=1, bias=True)
        self.relu6 = nn.ReLU()  # the name of the VGG layer, not ReLU6
        self.fc7 = nn.Conv2d(c1, c2, 3, padding=1, bias=True)
        self.relu7 = nn.ReLU()
        self.fc8 = nn.Conv2d(c2, len(self.classes), 1, bias=True)

    @property
    def weights(self) -> str:
        """Which backbone weights were loaded (the head is always randomly initialised)."""
        return self.backbone.weights

    def head(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cams = self.fc8(self.relu7(self.fc7(self.relu6(self.fc6(features)))))
        return cams.mean(dim=(2, 3)), cams

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.head(self.backbone(images))


def build_model(cfg: LabelerConfig, classes: Sequence[str]) -> GapHiRes:
    model = GapHiRes(classes, cfg.backbone, cfg.backbone_end, cfg.head_channels, cfg.pretrained, cfg.weights)
    if cfg.freeze_backbone:
        model.backbone.freeze()
    return model


# ------------------------------------------------------------------------------------------ the data
def labeler_classes(ds: Dataset, cfg: LabelerConfig) -> list[str]:
    """``[noclass, object]`` (SOL) or ``[noclass, every object]`` (MOL), checked against the dataset."""
    objects = [c for c in ds.classes if c != NOCLASS]
    if cfg.setting == "sol":
        if cfg.object is None:
            if len(objects) != 1:
                raise LabelerError(f"{ds.root}: the SOL setting needs --object, one of {', '.join(objects)}")
            cfg.object = objects[0]
        if cfg.object not in objects:
            have = ", ".join(objects) or "none"
            raise LabelerError(f"{ds.root}: object {cfg.object!r} is not in the dataset (it has {have})")
        return [NOCLASS, cfg.object]
    if cfg.setting == "mol":
        if not objects:
            raise LabelerError(f"{ds.root}: the dataset has no object classes")
        return [NOCLASS, *objects]
    raise LabelerError(f"setting {cfg.setting!r} must be 'sol' or 'mol'")


def frames_for(ds: Dataset, classes: Sequence[str], splits: Sequence[str]) -> list[Frame]:
    return [f for f in ds.select(split=list(splits)) if f.object in classes]


def check_training_frames(ds: Dataset, classes: Sequence[str], frames: Sequence[Frame], splits: Sequence[str]) -> None:
    """One clear sentence when a class has no training images (noclass included)."""
    where = "/".join(splits)
    for c in classes:
        if not any(f.object == c for f in frames):
            if c == NOCLASS:
                raise LabelerError(
                    f"{ds.root}: the dataset has no noclass images in split {where}; the Labeler's "
                    "classifier needs images of the empty gripper to learn what the object is"
                )
            raise LabelerError(f"{ds.root}: class {c!r} has no images in split {where}")


def augment(images: torch.Tensor, cfg: LabelerConfig, gen: torch.Generator) -> torch.Tensor:
    """Random scale, pad-and-crop back to the input size (mid-grey padding), mirror: ``(B, 3, H, W)``
    uint8 -> float in [0, 1] (:func:`mfpose.data.augment.scale_pad_crop` with the Labeler's settings)."""
    return scale_pad_crop(images.float() / 255.0, gen, cfg.scale_range, cfg.pad_fraction, mirror=cfg.mirror)[0]


@torch.no_grad()
def frozen_features(
    backbone: nn.Module,
    images: torch.Tensor,
    cfg: LabelerConfig,
    progress: Callable[[int], None] | None = None,
    batch: int = 16,
) -> torch.Tensor:
    """A frozen backbone's features of ``cfg.augment_copies`` augmented copies of every image.

    ``images`` ``(N, 3, H, W)`` uint8 -> ``(V * N, C, h, w)`` float16, copy ``v`` of image ``i`` at row
    ``v * N + i``. A frozen backbone maps a copy to the same features at every step, so computing them
    once lets the head take many more steps in the same time. The copies come from their own generator
    (seeded by ``cfg.seed``), so a resumed run rebuilds the same ones.

    >>> cfg = LabelerConfig.for_profile("tiny")  # 2 copies
    >>> feats = frozen_features(nn.Conv2d(3, 4, 8, stride=8), torch.zeros(5, 3, 32, 48, dtype=torch.uint8), cfg)
    >>> feats.shape, feats.dtype
    (torch.Size([10, 4, 4, 6]), torch.float16)
    """
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    out = []
    for _ in range(cfg.augment_copies):
        for i in range(0, len(images), batch):
            chunk = images[i : i + batch]
            out.append(backbone(augment(chunk, cfg, gen)).half())
            if progress:
                progress(len(chunk))
    return torch.cat(out)


def sample_batch(labels: torch.Tensor, cfg: LabelerConfig, gen: torch.Generator, n_classes: int) -> torch.Tensor:
    """Indices of one batch; class-balanced when ``cfg.balanced_classes`` (each class equally likely)."""
    if not cfg.balanced_classes:
        return torch.randint(0, len(labels), (cfg.batch_size,), generator=gen)
    counts = torch.bincount(labels, minlength=n_classes).float()
    weights = (1.0 / counts.clamp(min=1))[labels]
    return torch.multinomial(weights, cfg.batch_size, replacement=True, generator=gen)


# ------------------------------------------------------------------------------------- checkpoints
def labeler_dir(run: Path) -> Path:
    return Path(run) / "labeler"


def checkpoint_path(run: Path) -> Path:
    return labeler_dir(run) / "checkpoint.pt"


def save_checkpoint(
    path: Path,
    model: GapHiRes,
    optimizer,
    scheduler,
    step: int,
    cfg: LabelerConfig,
    gen: torch.Generator,
    history: list,
    done: bool,
    data: str,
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
        classes=list(model.classes),
        data=data,
        weights=model.weights,
    )


def load_checkpoint(path: Path) -> dict:
    """The checkpoint's contents; a :class:`LabelerError` for a missing, corrupt or foreign file."""
    from mfpose.io import load_stage_checkpoint

    state = load_stage_checkpoint(
        path, LabelerError, "Labeler", "mfpose label train", CHECKPOINT_FORMAT, CHECKPOINT_VERSION
    )
    state["config"] = LabelerConfig.from_json(json.loads(state["config"]))
    state["history"] = json.loads(state["history"])
    return state


def load_model(run: Path) -> tuple[GapHiRes, LabelerConfig, dict]:
    """The trained classifier of a run (eval mode), its config and the checkpoint's metadata."""
    state = load_checkpoint(checkpoint_path(run))
    cfg: LabelerConfig = state["config"]
    if not state["done"]:
        raise LabelerError(
            f"{checkpoint_path(run)}: training stopped at step {state['step']} of "
            f"{cfg.iterations}; run `mfpose label train` again to finish it"
        )
    model = build_model(_no_download(cfg), state["classes"])
    model.load_state_dict(state["model"])
    model.eval()
    return model, cfg, state


def _no_download(cfg: LabelerConfig) -> LabelerConfig:
    """A copy of ``cfg`` that builds the model with random weights: the checkpoint overwrites them all."""
    c = LabelerConfig.from_json(cfg.to_json())
    c.pretrained, c.weights = False, None
    return c


# ----------------------------------------------------------------------------------------- training
def make_optimizer(model: GapHiRes, cfg: LabelerConfig):
    """SGD with Nesterov momentum and weight decay on the trainable parameters, the rate decayed
    exponentially from ``lr`` to ``lr * lr_final_fraction`` over ``iterations``."""
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, nesterov=True, weight_decay=cfg.weight_decay)
    return optimizer, exponential_decay(optimizer, cfg.lr_final_fraction, cfg.iterations)


def batch_logits(
    model: GapHiRes,
    cfg: LabelerConfig,
    gen: torch.Generator,
    features: torch.Tensor | None = None,
    images: torch.Tensor | None = None,
) -> torch.Tensor:
    """Logits ``(B, K)`` of one training batch: the head on cached ``features`` of augmented copies, or
    on augmented ``images`` ``(B, 3, H, W)`` uint8 (through the backbone, without its gradient when frozen)."""
    if features is not None:
        return model.head(features)[0]
    x = augment(images, cfg, gen)
    if not cfg.freeze_backbone:
        return model(x)[0]
    with torch.no_grad():
        feats = model.backbone(x)
    return model.head(feats)[0]


@dataclass
class TrainResult:
    run: Path
    step: int
    classes: list[str]
    accuracy: dict[str, float | None]
    history: list[dict]
    weights: str
    resumed_from: int
    seconds: float


def train_labeler(
    data: Path | str, run: Path | str, cfg: LabelerConfig, show_progress: bool = True, stop_after: int | None = None
) -> TrainResult:
    """Train (or resume) the GAP-HiRes classifier of a run; evaluate its accuracy when done.

    ``stop_after`` stops after that many steps of this call (tests use it to simulate an interruption).
    """
    t0 = time.time()
    run = Path(run)
    ds = Dataset.load(data)
    classes = labeler_classes(ds, cfg)
    ckpt = checkpoint_path(run)
    state, cfg = checkpoint_to_resume(ckpt, load_checkpoint, cfg, classes, LabelerError, "labeler", _describe)
    train_frames = frames_for(ds, classes, cfg.train_splits)
    check_training_frames(ds, classes, train_frames, cfg.train_splits)
    labels = torch.tensor([classes.index(f.object) for f in train_frames])

    gen = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg, classes)
    optimizer, scheduler = make_optimizer(model, cfg)
    step, history, done = 0, [], False
    weights = model.weights
    if state is not None:
        step, history, done = restore_stage_checkpoint(state, model, optimizer, scheduler, gen)
        weights = state.get("weights", weights)
    resumed_from = step
    labeler_dir(run).mkdir(parents=True, exist_ok=True)
    from mfpose.config import save_config

    save_config(labeler_dir(run) / "config.json", cfg)
    data_str = str(Path(data).resolve())

    def save(steps: int, finished: bool) -> None:
        save_checkpoint(ckpt, model, optimizer, scheduler, steps, cfg, gen, history, finished, data_str)

    if not done:
        with StageProgress(show_progress) as prog:
            prog.stage("loading images", len(train_frames))
            images = load_uint8_images(ds, train_frames, cfg.image_size, prog.advance)
            cached = None  # the frozen backbone's features of the augmented copies
            if cfg.freeze_backbone and cfg.feature_cache:
                prog.stage("frozen features of augmented copies", cfg.augment_copies * len(images))
                cached = frozen_features(model.backbone, images, cfg, prog.advance)
                labels = labels.repeat(cfg.augment_copies)
                del images

            def train_step(i: int) -> dict[str, float]:
                idx = sample_batch(labels, cfg, gen, len(classes))
                y = labels[idx]
                logits = batch_logits(
                    model,
                    cfg,
                    gen,
                    cached[idx].float() if cached is not None else None,
                    images[idx] if cached is None else None,
                )
                loss = F.cross_entropy(logits, y)
                check_finite(loss, i, LabelerError, "lower the learning rate")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                scheduler.step()
                acc = float((logits.argmax(1) == y).float().mean())
                history.append(
                    {
                        "step": i + 1,
                        "loss": round(loss.item(), 5),
                        "acc": round(acc, 4),
                        "lr": scheduler.get_last_lr()[0],
                    }
                )
                return {"loss": loss.item(), "acc": acc}

            model.train()
            step = train_steps(
                train_step, step, cfg.iterations, cfg.checkpoint_every, save, prog, "training GAP-HiRes", stop_after
            )
            if step < cfg.iterations:
                return TrainResult(run, step, classes, {}, history, weights, resumed_from, time.time() - t0)

    model.eval()
    accuracy = evaluate_accuracy(model, ds, classes, cfg)
    write_json(
        labeler_dir(run) / "train_log.json",
        {
            "classes": classes,
            "steps": step,
            "weights": weights,
            "accuracy": accuracy,
            "config": cfg.to_json(),
            "data": data_str,
            "history": history,
        },
    )
    return TrainResult(run, step, classes, accuracy, history, weights, resumed_from, time.time() - t0)


def _describe(cfg: LabelerConfig) -> str:
    what = cfg.setting.upper() + (f" {cfg.object}" if cfg.setting == "sol" else "")
    return f"{what}, {cfg.backbone}/{cfg.backbone_end}, head {tuple(cfg.head_channels)}"


@torch.no_grad()
def evaluate_accuracy(
    model: GapHiRes, ds: Dataset, classes: Sequence[str], cfg: LabelerConfig, batch: int = 16
) -> dict[str, float | None]:
    """Classification accuracy per split of ``cfg.eval_splits`` (``None`` for an empty split)."""
    out: dict[str, float | None] = {}
    for split in cfg.eval_splits:
        frames = frames_for(ds, classes, [split])
        if not frames:
            out[split] = None
            continue
        correct = 0
        for i in range(0, len(frames), batch):
            chunk = frames[i : i + batch]
            x = load_uint8_images(ds, chunk, cfg.image_size).float() / 255.0
            pred = model(x)[0].argmax(1)
            correct += int(sum(int(p) == classes.index(f.object) for p, f in zip(pred, chunk)))
        out[split] = correct / len(frames)
    return out


def lr_at(cfg: LabelerConfig, step: int) -> float:
    """The learning rate after ``step`` steps: ``lr * lr_final_fraction ** (step / iterations)``."""
    return cfg.lr * cfg.lr_final_fraction ** (step / max(1, cfg.iterations))


__all__ = [
    "GapHiRes",
    "LabelerError",
    "build_model",
    "train_labeler",
    "load_model",
    "load_checkpoint",
    "labeler_classes",
    "augment",
    "frozen_features",
    "checkpoint_path",
    "labeler_dir",
    "evaluate_accuracy",
    "lr_at",
]
