"""Training the Regressor (thesis §4.3.3): a handful of plain functions, torchvision-references style.

``train_regressor(data, run, cfg)`` trains (or resumes) and evaluates; it also runs under
``torchrun --nproc-per-node N -m mfpose.cli regress train ...`` (PyTorch DDP: gloo on CPU, nccl on
GPU), each rank training on its shard of the images, rank 0 writing checkpoints and metrics.

The run folder holds ``config.json`` (everything needed to repeat the run), ``checkpoint.pt``
(model, optimiser, step, generator state, config, label normalisation; written atomically every
``checkpoint_every`` steps, loaded with ``weights_only=True``), then ``predictions.csv``,
``metrics.json`` and ``plots/`` from :mod:`mfpose.evaluation.evaluate`.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mfpose.config import RegressorConfig
from mfpose.data.dataset import NOCLASS, TRAINING_SPLITS, Dataset, DatasetError, Frame
from mfpose.data.masks import read_mask
from mfpose.data.paths import frame_output
from mfpose.data.schema import SPLITS
from mfpose.data.transforms import colour_jitter, load_images, scale_pad_crop
from mfpose.io import atomic_write, write_json
from mfpose.losses import pose_loss

CHECKPOINT_FORMAT = "mfpose-regressor-1"


class RegressorError(RuntimeError):
    """A regressor run that cannot go on; the message says why in one sentence."""


# ----------------------------------------------------------------------------- data


def select_frames(ds: Dataset, cfg: RegressorConfig) -> dict[str, list[Frame]]:
    """The object frames of each split; ``cfg.split == "positions"`` re-splits by whole grid positions."""
    objects = [c for c in ds.classes if c != NOCLASS] if cfg.objects == "all" else [cfg.objects]
    missing = [o for o in objects if o not in ds.classes]
    if missing:
        raise RegressorError(f"{ds.root}: no object {missing[0]!r}; it has {', '.join(c for c in ds.classes if c != NOCLASS)}")
    frames = [f for f in ds.select(objects=objects) if f.pose is not None]
    if cfg.split == "positions":
        frames = _resplit_by_position(frames, cfg.seed)
    elif cfg.split != "thesis":
        raise RegressorError(f"unknown split {cfg.split!r}; choose thesis or positions")
    splits = {s: [f for f in frames if f.split == s] for s in SPLITS}
    for s in ("train", "test"):
        if not splits[s]:
            raise RegressorError(f"{ds.root}: the {s} split of {cfg.objects!r} is empty")
    return splits


def _resplit_by_position(frames: list[Frame], seed: int) -> list[Frame]:
    from dataclasses import replace

    positions = sorted({f.position_index for f in frames if f.split in TRAINING_SPLITS})
    if len(positions) < 5 or -1 in positions:
        raise RegressorError("the 'positions' split needs grid positions (position_index) on at least 3 positions")
    order = np.random.default_rng(seed).permutation(positions)
    n_test, n_val = max(1, round(0.15 * len(order))), max(1, round(0.10 * len(order)))
    role = {p: "test" for p in order[:n_test]} | {p: "val" for p in order[n_test : n_test + n_val]}
    return [replace(f, split=role.get(f.position_index, "train")) if f.split in TRAINING_SPLITS else f for f in frames]


def image_paths(ds: Dataset, frames: list[Frame], cfg: RegressorConfig, training: bool = False) -> list[Path]:
    """Raw images, or the Segmenter's segmented copies (same relative paths under ``segmented_dir``);
    with ``paste_backgrounds`` the training images are the segmented copies, everything else is raw."""
    if cfg.input not in ("raw", "segmented"):
        raise RegressorError(f"unknown input {cfg.input!r}; choose raw or segmented")
    if cfg.paste_backgrounds and cfg.input != "raw":
        raise RegressorError("--paste-backgrounds trains on pasted segmented images to run on raw ones; use it with --input raw")
    if cfg.input == "raw" and not (training and cfg.paste_backgrounds):
        return [ds.image_path(f) for f in frames]
    if not cfg.segmented_dir:
        what = "--paste-backgrounds" if cfg.paste_backgrounds else "--input segmented"
        raise RegressorError(f"{what} needs --segmented-dir (the folder `mfpose segment run` wrote)")
    return [frame_output(cfg.segmented_dir, ".", f) for f in frames]


def load_backgrounds(folder: Path | str, size: tuple[int, int]) -> list[torch.Tensor]:
    """The photos of ``folder`` as ``(3, h, w)`` floats in ``[0, 1]``, each resized to cover twice ``size``."""
    import cv2

    paths = sorted(p for p in Path(folder).glob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".bmp"))
    if not paths:
        raise RegressorError(f"{folder}: no photos (.jpg, .png) to paste the objects on")
    out = []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise RegressorError(f"{p}: not a readable image")
        s = max(2 * size[0] / img.shape[0], 2 * size[1] / img.shape[1])
        img = cv2.resize(img, (max(1, round(img.shape[1] * s)), max(1, round(img.shape[0] * s))), interpolation=cv2.INTER_AREA)
        out.append(torch.from_numpy(np.ascontiguousarray(img[..., ::-1].transpose(2, 0, 1))).float().div_(255))
    return out


def object_masks(frames: list[Frame], images: torch.Tensor, cfg: RegressorConfig) -> torch.Tensor:
    """``(N, 1, H, W)`` object masks in ``[0, 1]`` of the segmented training ``images``: the ``paste_masks``
    files (``<image path>.png``), or the non-black pixels when there are none."""
    import cv2

    if not cfg.paste_masks:
        return (images.amax(1, keepdim=True) > 8 / 255).float()
    h, w = images.shape[-2:]
    out = torch.empty(len(frames), 1, h, w)
    for i, f in enumerate(frames):
        m = read_mask(frame_output(cfg.paste_masks, ".", f, ".png"), error=RegressorError, hint="--paste-masks needs one per training image")
        out[i, 0] = torch.from_numpy(cv2.resize(m.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA))
    return out


def paste_on_backgrounds(images: torch.Tensor, masks: torch.Tensor, backgrounds: list[torch.Tensor],
                         gen: torch.Generator) -> torch.Tensor:  # fmt: skip
    """Objects pasted on photos: ``images * masks + crop * (1 - masks)``, ``(B, 3, H, W)``.

    Each crop is a random window of a random photo (``load_backgrounds``), 1 to 2 times the image
    size (a random zoom), resized to it and mirrored at random.
    """
    b, _, h, w = images.shape
    crops = torch.empty_like(images)
    for i in range(b):
        photo = backgrounds[int(torch.randint(0, len(backgrounds), (1,), generator=gen))]
        z = 1 + torch.rand(1, generator=gen).item()
        ch, cw = min(photo.shape[1], round(h * z)), min(photo.shape[2], round(w * z))
        y0 = int(torch.randint(0, photo.shape[1] - ch + 1, (1,), generator=gen))
        x0 = int(torch.randint(0, photo.shape[2] - cw + 1, (1,), generator=gen))
        crop = F.interpolate(photo[None, :, y0 : y0 + ch, x0 : x0 + cw], size=(h, w), mode="bilinear", align_corners=False)[0]
        crops[i] = crop.flip(-1) if torch.rand(1, generator=gen).item() < 0.5 else crop
    return images * masks + crops * (1 - masks)


def input_size(ds: Dataset, cfg: RegressorConfig) -> tuple[int, int]:
    h, w = ds.image_size
    return max(16, round(h * cfg.image_scale)), max(16, round(w * cfg.image_scale))


# ----------------------------------------------------------------------------- model


def build_model(cfg: RegressorConfig) -> nn.Module:
    from mfpose.backbones import load_backbone
    from mfpose.regressor.siblings import UnifiedRegressor, VGGSibs

    base = load_backbone(cfg.backbone, cfg.end, pretrained=cfg.pretrained, weights=cfg.weights)
    if cfg.pretrained or cfg.weights:
        base.freeze()
    if cfg.architecture == "vggsibs":
        return VGGSibs(base, rotation_head=cfg.rotation_head, width=cfg.width, dropout=cfg.dropout,
                       orientation_end=cfg.orientation_end)  # fmt: skip
    if cfg.architecture == "unified":
        return UnifiedRegressor(base, width=cfg.width, dropout=cfg.dropout)
    raise RegressorError(f"unknown architecture {cfg.architecture!r}; choose vggsibs or unified")


def start_rotation(model: nn.Module, train_q: torch.Tensor, cfg: RegressorConfig) -> None:
    """``orientation_init='mean'``: start the rotation head at the mean of the training rotations ``(N, 4)``."""
    from mfpose.geometry import quat_average

    if cfg.orientation_init == "random":
        return
    if cfg.orientation_init != "mean":
        raise RegressorError(f"unknown orientation_init {cfg.orientation_init!r}; choose mean or random")
    if hasattr(model, "orientation"):  # VGGSibs; the unified ablation keeps the thesis' start
        model.orientation.start_at(torch.from_numpy(quat_average(train_q.double().numpy())))


def optimizer_for(model: nn.Module, cfg: RegressorConfig) -> torch.optim.Optimizer:
    """Adam, constant rates: 1e-3 for the position sibling, 5e-4 for the orientation sibling and the rest."""
    pos = [p for n, p in model.named_parameters() if p.requires_grad and n.startswith("position.")]
    rest = [p for n, p in model.named_parameters() if p.requires_grad and not n.startswith("position.")]
    return torch.optim.Adam([{"params": pos, "lr": cfg.lr_position}, {"params": rest, "lr": cfg.lr_orientation}])


class _Siblings(nn.Module):
    """The trainable part seen by DDP: base features in, pose out."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, f_pos, f_ori):
        return self.model.forward_features(f_pos, f_ori)


# ----------------------------------------------------------------------------- training


@torch.no_grad()
def base_features(extract, images: torch.Tensor, batch: int = 16) -> torch.Tensor:
    return torch.cat([extract(images[i : i + batch]) for i in range(0, len(images), batch)]) if len(images) else images


def orientation_view(images: torch.Tensor, gen: torch.Generator, crop: tuple | None) -> torch.Tensor:
    """The spatially augmented copy for the orientation sibling: scale + pad-crop of the whole image
    (the thesis), or a jittered object-centred crop when ``crop = (cropper, label positions, objects)``."""
    if crop is None:
        return scale_pad_crop(images, gen)
    cropper, positions, objects = crop
    return cropper.crop(images, cropper.boxes(positions, objects, jitter=cropper.jitter, gen=gen))


def augmented_feature_cache(model, images: torch.Tensor, copies: int, gen: torch.Generator, crop=None, progress=None,
                            paste=None):  # fmt: skip
    """Base features of ``copies`` augmented versions of each image: ``(copies, N, C, h, w)`` twice.

    Copy k of image i: pasted on a photo when ``paste = (masks, backgrounds)`` (:func:`paste_on_backgrounds`),
    colour jitter for both siblings, then :func:`orientation_view` for the orientation one.
    """
    f_pos, f_ori = [], []
    for _ in range(copies):
        coloured = colour_jitter(images if paste is None else paste_on_backgrounds(images, *paste, gen), gen)
        f_pos.append(base_features(model.base, coloured).half())
        f_ori.append(base_features(model.orientation_features, orientation_view(coloured, gen, crop)).half())
        if progress:
            progress()
    return torch.stack(f_pos), torch.stack(f_ori)


def make_cropper(ds: Dataset, cfg: RegressorConfig):
    """The :class:`ObjectCropper` of a run (``None`` without ``orientation_crop``); needs the camera model and O."""
    from mfpose.regressor.crop import ObjectCropper

    if cfg.orientation_crop <= 0:
        return None
    if cfg.architecture != "vggsibs":
        raise RegressorError("--orientation-crop feeds the orientation sibling: it needs --architecture vggsibs")
    objects = [c for c in ds.classes if c != NOCLASS]
    origins = {o: ds.origin_pose(o) for o in objects}
    if ds.K is None or ds.camera_to_robot is None or any(v is None for v in origins.values()):
        raise RegressorError(f"{ds.root}: --orientation-crop needs the camera model and every object's origin pose in dataset.json")
    (h, w), (h2, w2) = ds.image_size, input_size(ds, cfg)
    K = np.diag([w2 / w, h2 / h, 1.0]) @ ds.K
    return ObjectCropper(K, ds.camera_to_robot, origins, cfg.crop_extent, cfg.orientation_crop)


def _save_checkpoint(path: Path, model, opt, step, gen, cfg, norm, cropper) -> None:
    state = {"crop": None if cropper is None else cropper.to_json(), "format": CHECKPOINT_FORMAT, "model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
             "generator": gen.get_state(), "torch_rng": torch.get_rng_state(), "config": cfg.to_json(), "position_mean": norm[0], "position_std": norm[1]}  # fmt: skip
    atomic_write(path, lambda p: torch.save(state, p))


def load_checkpoint(path: Path) -> dict:
    """A regressor checkpoint, or one clear :class:`RegressorError` (missing, corrupt, another model)."""
    from mfpose.io import load_torch_file

    ck = load_torch_file(path, RegressorError, "no checkpoint")
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise RegressorError(f"{path}: not an mfpose regressor checkpoint (format {ck.get('format') if isinstance(ck, dict) else None!r})")
    return ck


def _dist():
    """``(rank, world_size)``, starting the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (torch.distributed.get_rank() if world > 1 else 0), world


def train_regressor(data: Path, run: Path, cfg: RegressorConfig, show_progress: bool = True) -> dict:
    """Train (resuming from ``run/checkpoint.pt`` when present) and evaluate; returns the metrics."""
    from rich.progress import Progress

    from mfpose.evaluation.evaluate import evaluate_regressor

    torch.set_num_threads(cfg.threads)
    rank, world = _dist()
    run = Path(run)
    ds = Dataset.load(data)
    splits = select_frames(ds, cfg)
    saved = run / "config.json"
    if saved.is_file() and (run / "checkpoint.pt").is_file():
        old = RegressorConfig.from_json(json.loads(saved.read_text()))
        if {**old.to_json(), "iterations": 0} != {**cfg.to_json(), "iterations": 0}:
            raise RegressorError(f"{run} holds a regressor trained with other settings; use a new run folder")
    if rank == 0:
        write_json(saved, {**cfg.to_json(), "data": str(data), "image_size": list(ds.image_size)})  # the tracker checks it

    torch.manual_seed(cfg.seed)
    model = build_model(cfg)
    opt = optimizer_for(model, cfg)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    train = splits["train"]
    poses = torch.tensor(Dataset.poses(train), dtype=torch.float32)
    norm = (poses[:, :3].mean(0), poses[:, :3].std(0).clamp_min(1e-6))
    start_rotation(model, poses[:, 3:], cfg)
    step = 0
    ck_path = run / "checkpoint.pt"
    if ck_path.is_file():
        ck = load_checkpoint(ck_path)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        gen.set_state(ck["generator"])
        torch.set_rng_state(ck["torch_rng"])  # dropout draws from it: resuming repeats the same run
        step = int(ck["step"])

    shard = list(range(rank, len(train), world))
    size = input_size(ds, cfg)
    images = load_images(image_paths(ds, [train[i] for i in shard], cfg, training=True), ds.image_size, size)
    paste = None
    if cfg.paste_backgrounds and step < cfg.iterations:
        paste = (object_masks([train[i] for i in shard], images, cfg), load_backgrounds(cfg.paste_backgrounds, size))
    targets = poses[shard]
    targets_p = (targets[:, :3] - norm[0]) / norm[1]
    cropper = make_cropper(ds, cfg)
    if cropper is not None:
        cropper.jitter = cfg.crop_jitter
    crop_of = (lambda i: None) if cropper is None else (lambda i: (cropper, targets[i, :3].numpy(), [train[shard[j]].object for j in i]))
    siblings = _Siblings(model)
    trainer = torch.nn.parallel.DistributedDataParallel(siblings) if world > 1 else siblings
    with Progress(disable=not show_progress or rank != 0, transient=True) as bar:
        cache = None
        if cfg.feature_cache and step < cfg.iterations:
            if not (cfg.pretrained or cfg.weights):
                raise RegressorError("the feature cache needs a frozen pretrained base; use --no-feature-cache")
            task = bar.add_task("caching base features", total=cfg.augment_copies)
            cache_gen = torch.Generator().manual_seed(cfg.seed + 2)  # the same cache on every resume
            cache = augmented_feature_cache(model, images, cfg.augment_copies, cache_gen, crop_of(torch.arange(len(shard))),
                                            lambda: bar.advance(task), paste)  # fmt: skip
        task = bar.add_task("training regressor", total=cfg.iterations, completed=step)
        model.train()
        while step < cfg.iterations:
            idx = torch.randint(0, len(shard), (min(cfg.batch_size, len(shard)),), generator=gen)
            if cache is not None:
                k = torch.randint(0, cfg.augment_copies, (len(idx),), generator=gen)
                f_pos, f_ori = cache[0][k, idx].float(), cache[1][k, idx].float()
            else:
                x = images[idx] if paste is None else paste_on_backgrounds(images[idx], paste[0][idx], paste[1], gen)
                coloured = colour_jitter(x, gen)
                f_pos, f_ori = model.base(coloured), model.orientation_features(orientation_view(coloured, gen, crop_of(idx)))
            pred_p, pred_q = trainer(f_pos, f_ori)
            lp, lq = pose_loss(cfg.loss, pred_p, pred_q, targets_p[idx], targets[idx, 3:])
            opt.zero_grad(set_to_none=True)
            (lp + lq).backward()
            opt.step()
            step += 1
            bar.update(task, completed=step, description=f"training regressor (position {lp.item():.3f}, rotation {lq.item():.3f})")
            if rank == 0 and (step % cfg.checkpoint_every == 0 or step == cfg.iterations):
                _save_checkpoint(ck_path, model, opt, step, gen, cfg, norm, cropper)
    if world > 1:
        torch.distributed.barrier()
    if rank != 0:
        return {}
    return evaluate_regressor(run, data)


def load_regressor(run: Path):
    """``(model in eval mode, config, label normalisation, cropper or None)`` from a run folder."""
    ck = load_checkpoint(Path(run) / "checkpoint.pt")
    cfg = RegressorConfig.from_json(ck["config"])
    if cfg.backbone == "vgg16" and cfg.pretrained and not cfg.weights:
        cfg.pretrained = False  # every weight is in the checkpoint; do not fetch ImageNet's again
    model = build_model(cfg)
    try:
        model.load_state_dict(ck["model"])
    except RuntimeError as e:
        raise RegressorError(f"{run}/checkpoint.pt does not fit a {cfg.architecture} on {cfg.backbone}: {str(e)[:120]}") from None
    from mfpose.regressor.crop import ObjectCropper

    cropper = None if ck.get("crop") is None else ObjectCropper.from_json(ck["crop"])
    return model.eval(), cfg, (ck["position_mean"], ck["position_std"]), cropper


@torch.no_grad()
def predict_poses(model: nn.Module, norm, images: torch.Tensor, cropper=None, objects: list[str] | None = None,
                  batch: int = 16) -> np.ndarray:  # fmt: skip
    """Poses ``(N, 7)`` of images ``(N, 3, H, W)`` in ``[0, 1]``.

    One pass through the base feeds both siblings; with a ``cropper``, a second pass on the crop around
    the predicted position feeds the orientation sibling (``objects`` names each image's object).
    """
    model.eval()
    out = []
    for i in range(0, len(images), batch):
        x = images[i : i + batch]
        if cropper is None:
            p, q = model(x)
            p = p * norm[1] + norm[0]
        else:
            p = model.position(model.base(x)) * norm[1] + norm[0]
            names = objects[i : i + batch] if objects is not None else [next(iter(cropper.origins))] * len(x)
            q = model.orientation(model.orientation_features(cropper.crop(x, cropper.boxes(p.double().numpy(), names))))
        out.append(torch.cat([p, q], 1))
    return torch.cat(out).double().numpy() if out else np.zeros((0, 7))


__all__ = ["train_regressor", "load_regressor", "predict_poses", "select_frames", "RegressorError", "DatasetError"]
