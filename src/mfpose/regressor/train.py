"""Training the Regressor (thesis §4.3.3): a handful of plain functions, torchvision-references style.

``train_regressor(data, run, cfg)`` trains (or resumes); the caller then evaluates the run with
:func:`mfpose.regressor.evaluate.evaluate_regressor`. It also runs under ``torchrun --nproc-per-node
N -m mfpose.cli regress train ...`` (PyTorch DDP: gloo on CPU, nccl on GPU), each rank training on
its shard of the images, rank 0 writing checkpoints and metrics.

The run folder holds ``config.json`` (everything needed to repeat the run) and ``checkpoint.pt``
(:mod:`mfpose.regressor.predict`; written atomically every ``checkpoint_every`` steps, loaded with
``weights_only=True``), then ``predictions.csv``, ``metrics.json`` and ``plots/`` from the evaluation.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mfpose.config import RegressorConfig
from mfpose.data.augment import (
    camera_effects,
    colour_jitter,
    move_along_ray,
    paste_occluders,
    paste_on_backgrounds,
    random_camera_turns,
    random_zooms,
    scale_pad_crop,
    turn_camera,
)
from mfpose.data.dataset import NOCLASS, Dataset, DatasetError, Frame
from mfpose.data.images import load_float_images
from mfpose.data.masks import read_mask
from mfpose.data.paths import frame_output
from mfpose.io import restore_stage_checkpoint, save_stage_checkpoint, write_json
from mfpose.losses import pose_loss
from mfpose.regressor.predict import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    RegressorError,
    build_model,
    image_paths,
    input_size,
    load_checkpoint,
    select_frames,
)
from mfpose.training import StageProgress, exponential_decay, train_steps

ORIENTATION_SCALE, ORIENTATION_PAD = (0.85, 1.15), 0.1  # the orientation sibling's spatial augmentation


# ----------------------------------------------------------------------------- data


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
        img = cv2.resize(
            img, (max(1, round(img.shape[1] * s)), max(1, round(img.shape[0] * s))), interpolation=cv2.INTER_AREA
        )
        out.append(torch.from_numpy(np.ascontiguousarray(img[..., ::-1].transpose(2, 0, 1))).float().div_(255))
    return out


def _non_black(images: torch.Tensor) -> torch.Tensor:
    return (images.amax(1, keepdim=True) > 8 / 255).float()


def object_masks(frames: list[Frame], images: torch.Tensor, cfg: RegressorConfig) -> torch.Tensor:
    """``(N, 1, H, W)`` object masks in ``[0, 1]`` of the segmented training ``images``: the ``paste_masks``
    files (``<image path>.png``), or the non-black pixels when there are none."""
    import cv2

    if not cfg.paste_masks:
        return _non_black(images)
    h, w = images.shape[-2:]
    out = torch.empty(len(frames), 1, h, w)
    for i, f in enumerate(frames):
        m = read_mask(
            frame_output(cfg.paste_masks, ".", f, ".png"),
            error=RegressorError,
            hint="--paste-masks needs one per training image",
        )
        out[i, 0] = torch.from_numpy(cv2.resize(m.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA))
    return out


def rendered_views(ds: Dataset, cfg: RegressorConfig, objects: set[str]) -> tuple[Dataset | None, list[Frame]]:
    """The dataset of ``cfg.rendered_views`` (renders of the object model, :mod:`mfpose.model.views`) and its
    training frames of ``objects``; ``(None, [])`` without. Its images and camera must be ``ds``'s: its labels
    are poses relative to the same O, seen by the same camera."""
    if not cfg.rendered_views:
        return None, []
    try:
        views = Dataset.load(cfg.rendered_views)
    except DatasetError as e:
        raise RegressorError(f"--rendered-views: {e}") from None
    where = Path(cfg.rendered_views) / "dataset.json"
    if views.image_size != ds.image_size:
        h, w = views.image_size
        raise RegressorError(
            f"{where}: views of {h}x{w} pixels; {ds.root}'s images are {ds.image_size[0]}x{ds.image_size[1]}"
        )
    same = [(views.K, ds.K), (views.camera_to_robot, ds.camera_to_robot)]
    same += [(views.origin_pose(o), ds.origin_pose(o)) for o in objects if views.origin_pose(o) is not None]
    if any(a is None or b is None or not np.allclose(a, b, atol=1e-6) for a, b in same):
        raise RegressorError(f"{where}: rendered with another camera or origin pose than {ds.root}'s")
    frames = [f for f in views.select("train") if f.object in objects and f.pose is not None]
    if not frames:
        raise RegressorError(f"{where}: no rendered training views of the {', '.join(sorted(objects))}")
    return views, frames


def make_cropper(ds: Dataset, cfg: RegressorConfig):
    """The :class:`ObjectCropper` of a run (``None`` without ``orientation_crop``); needs the camera model and O."""
    from mfpose.regressor.crop import ObjectCropper

    if cfg.orientation_crop <= 0:
        if cfg.allocentric:
            raise RegressorError("--allocentric turns the orientation crop's rotations: it needs --orientation-crop")
        return None
    if cfg.architecture != "vggsibs":
        raise RegressorError("--orientation-crop feeds the orientation sibling: it needs --architecture vggsibs")
    objects = [c for c in ds.classes if c != NOCLASS]
    origins = {o: ds.origin_pose(o) for o in objects}
    if ds.K is None or ds.camera_to_robot is None or any(v is None for v in origins.values()):
        raise RegressorError(
            f"{ds.root}: --orientation-crop needs the camera model and every object's origin pose in dataset.json"
        )
    (h, w), (h2, w2) = ds.image_size, input_size(ds, cfg)
    K = np.diag([w2 / w, h2 / h, 1.0]) @ ds.K
    return ObjectCropper(K, ds.camera_to_robot, origins, cfg.crop_extent, cfg.orientation_crop, cfg.allocentric)


# ----------------------------------------------------------------------------- model


def start_rotation(model: nn.Module, train_q: torch.Tensor, cfg: RegressorConfig) -> None:
    """``orientation_init='mean'``: start the rotation head at the mean of the training rotations ``(N, 4)``."""
    from mfpose.geometry import quat_average

    if cfg.orientation_init == "random":
        return
    if cfg.orientation_init != "mean":
        raise RegressorError(f"unknown orientation_init {cfg.orientation_init!r}; choose mean or random")
    if hasattr(model, "orientation"):  # VGGSibs; the unified ablation keeps the thesis' start
        model.orientation.start_at(torch.from_numpy(quat_average(train_q.double().numpy())))


def optimizer_for(model: nn.Module, cfg: RegressorConfig):
    """``(Adam, scheduler or None)``: ``lr_position`` for the position sibling, ``lr_orientation`` for the
    orientation sibling and the rest, constant as in the thesis (``lr_final_fraction`` 1: no scheduler) or
    decayed exponentially to ``lr_final_fraction`` of themselves over ``iterations``."""
    pos = [p for n, p in model.named_parameters() if p.requires_grad and n.startswith("position.")]
    rest = [p for n, p in model.named_parameters() if p.requires_grad and not n.startswith("position.")]
    opt = torch.optim.Adam([{"params": pos, "lr": cfg.lr_position}, {"params": rest, "lr": cfg.lr_orientation}])
    if cfg.lr_final_fraction == 1.0:
        return opt, None
    return opt, exponential_decay(opt, cfg.lr_final_fraction, cfg.iterations)


class _Siblings(nn.Module):
    """The trainable part seen by DDP: base features in, pose out."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, f_pos, f_ori):
        return self.model.forward_features(f_pos, f_ori)


# ----------------------------------------------------------------------------- augmented base features


def augmented_features(
    model,
    images: torch.Tensor,
    labels: torch.Tensor,
    gen: torch.Generator,
    crop=None,
    paste=None,
    batch: int | None = None,
    view=None,
    photo=None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Base features of one augmented copy of ``images`` for the position and the orientation sibling,
    and the copy's ``labels`` ``(B, 7)``.

    Pasted on a photo when ``paste = (masks, backgrounds)`` (:func:`paste_on_backgrounds`), colour
    jitter for both siblings; with ``view = (roll_deg, pan_tilt_deg, zoom, label_to_camera (B, 7), K, fill)``
    seen by a camera turned by up to those angles (:func:`turn_camera`, exact) and with the object up to
    ``1 + zoom`` times nearer or farther (:func:`move_along_ray`, to first order), the labels with them;
    then :func:`orientation_view` for the orientation one. With ``photo = (p, occluders, centres (B, 2) or
    None)`` a real camera's effects and occluders come before the turn (:func:`camera_effects`,
    :func:`paste_occluders`). The base runs on ``batch`` images at a time (``None``: all at once).
    """
    coloured = colour_jitter(images if paste is None else paste_on_backgrounds(images, *paste, gen), gen)
    if photo is not None:
        p, occluders, centres = photo
        coloured = paste_occluders(camera_effects(coloured, gen, p), gen, occluders, centres)[0]
    if view is not None:
        roll_deg, pan_tilt_deg, zoom, label_to_camera, K, fill = view
        if roll_deg or pan_tilt_deg:
            turns = random_camera_turns(len(images), gen, roll_deg, pan_tilt_deg)
            coloured, labels = turn_camera(coloured, labels, label_to_camera, K, turns, fill)
        if zoom:
            coloured, labels = move_along_ray(
                coloured, labels, label_to_camera, K, random_zooms(len(images), gen, zoom), fill
            )
        if crop is not None:  # the crop follows the object to where the view change put it
            crop = (crop[0], labels[:, :3].numpy(), crop[2])
    f_pos = _in_batches(model.base, coloured, batch)
    return f_pos, _in_batches(model.orientation_features, orientation_view(coloured, gen, crop), batch), labels


def _in_batches(extract, images: torch.Tensor, batch: int | None) -> torch.Tensor:
    """``extract(images)``, on ``batch`` images at a time (``None``: all at once)."""
    if batch is None:
        return extract(images)
    return torch.cat([extract(images[i : i + batch]) for i in range(0, len(images), batch)]) if len(images) else images


def orientation_view(images: torch.Tensor, gen: torch.Generator, crop: tuple | None) -> torch.Tensor:
    """The spatially augmented copy for the orientation sibling: scale + pad-crop of the whole image
    (the thesis; black padding, as segmented images; the object stays near the centre), or a jittered
    object-centred crop when
    ``crop = (cropper, label positions, objects)``."""
    if crop is None:
        return scale_pad_crop(images, gen, ORIENTATION_SCALE, ORIENTATION_PAD, fill=0.0, centre_shrunk=True)[0]
    cropper, positions, objects = crop
    return cropper.crop(images, cropper.boxes(positions, objects, jitter=cropper.jitter, gen=gen))


def augmented_feature_cache(
    model,
    images: torch.Tensor,
    labels: torch.Tensor,
    copies: int,
    gen: torch.Generator,
    crop=None,
    progress=None,
    paste=None,
    view=None,
    photo=None,
):
    """Base features of ``copies`` augmented versions of each image (:func:`augmented_features`):
    ``(copies, N, C, h, w)`` twice, float16, and the copies' labels ``(copies, N, 7)``."""
    f_pos, f_ori, f_labels = [], [], []
    for _ in range(copies):
        with torch.no_grad():
            pos, ori, lab = augmented_features(
                model, images, labels, gen, crop, paste, batch=16, view=view, photo=photo
            )
        f_pos.append(pos.half())
        f_ori.append(ori.half())
        f_labels.append(lab)
        if progress:
            progress()
    return torch.stack(f_pos), torch.stack(f_ori), torch.stack(f_labels)


# ----------------------------------------------------------------------------- training


def view_changes(ds: Dataset, frames: list, size: tuple[int, int], cfg: RegressorConfig):
    """``(roll_deg, pan_tilt_deg, zoom, label_to_camera (N, 7), K at size, fill)`` for
    :func:`augmented_features`, or ``None`` when all three are off; the label is mapped through the
    dataset's camera model, so a dataset without one is refused."""
    if not (cfg.rotate_deg or cfg.pan_tilt_deg or cfg.zoom):
        return None
    from mfpose.data.contact_sheet import labels_to_camera

    to_camera = labels_to_camera(ds, frames)
    if ds.K is None or to_camera is None:
        raise RegressorError(
            f"{ds.root}: --rotate-deg, --pan-tilt-deg and --zoom need the dataset's camera model (K, "
            "camera_to_robot, origin poses) to move the labels with the images"
        )
    label_to_camera = torch.tensor(to_camera, dtype=torch.float32)
    fill = 0.5 if cfg.input == "raw" else 0.0
    return cfg.rotate_deg, cfg.pan_tilt_deg, cfg.zoom, label_to_camera, input_K(ds, size), fill


def input_K(ds: Dataset, size: tuple[int, int]) -> np.ndarray:
    """The dataset's intrinsics ``(3, 3)`` for its images resized to ``size`` (H, W)."""
    return np.diag([size[1] / ds.image_size[1], size[0] / ds.image_size[0], 1.0]) @ ds.K


def photo_augmentation(ds: Dataset, frames: list, size: tuple[int, int], cfg: RegressorConfig):
    """``(p, occluders, centres (N, 2) or None)`` for :func:`augmented_features`, or ``None`` when both are off:
    the occluders centre on the object's projected origin when the dataset has a camera model."""
    if not cfg.camera_effects and not cfg.occluders:
        return None
    from mfpose.data.contact_sheet import label_in_camera

    poses = [label_in_camera(ds, f) for f in frames]
    if any(p is None for p in poses):
        return cfg.camera_effects, cfg.occluders, None
    uvw = np.stack(poses)[:, :3] @ input_K(ds, size).T
    return cfg.camera_effects, cfg.occluders, torch.tensor(uvw[:, :2] / uvw[:, 2:], dtype=torch.float32)


def _save_checkpoint(path: Path, model, opt, scheduler, step, gen, cfg, norm, cropper) -> None:
    save_stage_checkpoint(
        path,
        CHECKPOINT_FORMAT,
        CHECKPOINT_VERSION,
        model,
        opt,
        scheduler,
        step,
        cfg.to_json(),
        gen,
        [],
        step >= cfg.iterations,
        position_mean=norm[0],
        position_std=norm[1],
        crop=None if cropper is None else cropper.to_json(),
    )


def _dist():
    """``(rank, world_size)``, starting the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (torch.distributed.get_rank() if world > 1 else 0), world


def _check_run_folder(run: Path, cfg: RegressorConfig) -> None:
    """Refuse a run folder that holds a Regressor of other settings (more ``iterations`` resume it)."""
    saved = run / "config.json"
    if saved.is_file() and (run / "checkpoint.pt").is_file():
        settings = json.loads(saved.read_text())
        old = RegressorConfig.from_json(settings)
        # more iterations train on; a run of members grows (or shrinks) by members of the next seeds
        free = {"iterations": 0, **({"members": 0} if old.members > 1 and cfg.members > 1 else {})}
        if {**old.to_json(), **free} != {**cfg.to_json(), **free}:
            raise RegressorError(f"{run} holds a regressor trained with other settings; use a new run folder")
        if "merged_from" in settings and cfg.members == 1:  # its optimiser is not one to resume
            raise RegressorError(f"{run} holds Regressors merged by `mfpose regress merge`; train in a new run folder")


def _train_members(data: Path, run: Path, cfg: RegressorConfig, rank: int, show_progress: bool) -> Path | None:
    """``cfg.members`` runs trained apart in ``run/members/<k>`` (seed ``cfg.seed + k``: its own
    initialisation, batches and augmented cache), each evaluated, then merged into ``run``; finished
    members are kept when a run resumes."""
    from mfpose.regressor.evaluate import evaluate_regressor
    from mfpose.regressor.merge import merge_regressors

    if cfg.architecture != "vggsibs" or not (cfg.pretrained or cfg.weights):
        raise RegressorError("members > 1 need the vggsibs architecture on a frozen pretrained base")
    folders = [run / "members" / str(k) for k in range(cfg.members)]
    for k, folder in enumerate(folders):
        member = dataclasses.replace(cfg, members=1, seed=cfg.seed + k)
        if train_regressor(data, folder, member, show_progress) and not (folder / "metrics.json").is_file():
            evaluate_regressor(folder, data)
    if rank != 0:
        return None
    merged = run / "checkpoint.pt"
    if merged.is_file():
        saved = json.loads((run / "config.json").read_text())
        if (saved.get("iterations"), saved.get("members")) != (cfg.iterations, cfg.members):
            merged.unlink()  # the members trained on, or others join: merge them again
    if not merged.is_file():
        merge_regressors(folders, run, cfg)
    return run


def train_regressor(data: Path, run: Path, cfg: RegressorConfig, show_progress: bool = True) -> Path | None:
    """Train (resuming from ``run/checkpoint.pt`` when present) to ``cfg.iterations`` steps.

    Returns ``run`` on the process that wrote it (rank 0; the only one without DDP), ``None`` on the
    other ranks: evaluate the returned run with :func:`mfpose.regressor.evaluate.evaluate_regressor`.
    """
    torch.set_num_threads(cfg.threads)
    rank, world = _dist()
    run = Path(run)
    _check_run_folder(run, cfg)
    if cfg.members > 1:  # each member loads the dataset itself
        return _train_members(data, run, cfg, rank, show_progress)
    ds = Dataset.load(data)
    splits = select_frames(ds, cfg)
    if rank == 0:
        write_json(
            run / "config.json", {**cfg.to_json(), "data": str(data), "image_size": list(ds.image_size)}
        )  # the tracker checks it

    torch.manual_seed(cfg.seed)
    model = build_model(cfg)
    opt, scheduler = optimizer_for(model, cfg)
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    train = splits["train"]
    poses = torch.tensor(Dataset.poses(train), dtype=torch.float32)
    norm = (poses[:, :3].mean(0), poses[:, :3].std(0).clamp_min(1e-6))
    cropper = make_cropper(ds, cfg)
    if cropper is not None:
        cropper.jitter = cfg.crop_jitter
    allocentric = cropper is not None and cropper.allocentric
    start_rotation(
        model, (cropper.to_allocentric(poses, [f.object for f in train]) if allocentric else poses)[:, 3:], cfg
    )
    step = 0
    ck_path = run / "checkpoint.pt"
    if ck_path.is_file():  # dropout draws from torch's RNG, restored too: resuming repeats the same run
        step, _, _ = restore_stage_checkpoint(load_checkpoint(ck_path), model, opt, scheduler, gen)

    views, view_frames = rendered_views(ds, cfg, {f.object for f in train})
    shard = list(range(rank, len(train) + len(view_frames), world))
    real = [train[i] for i in shard if i < len(train)]
    mine = real + [view_frames[i - len(train)] for i in shard if i >= len(train)]
    size = input_size(ds, cfg)
    paths = image_paths(ds, real, cfg, training=True) + [views.image_path(f) for f in mine[len(real) :]]
    images = load_float_images(paths, ds.image_size, size)
    paste = None
    if cfg.paste_backgrounds and step < cfg.iterations:
        masks = torch.cat([object_masks(real, images[: len(real)], cfg), _non_black(images[len(real) :])])
        paste = (masks, load_backgrounds(cfg.paste_backgrounds, size))
    targets = torch.tensor(Dataset.poses(mine), dtype=torch.float32)
    view = view_changes(ds, mine, size, cfg)
    photo = photo_augmentation(ds, mine, size, cfg)
    crop_of = (
        (lambda i: None)
        if cropper is None
        else (lambda i: (cropper, targets[i, :3].numpy(), [mine[j].object for j in i]))
    )
    siblings = _Siblings(model)
    trainer = torch.nn.parallel.DistributedDataParallel(siblings) if world > 1 else siblings
    with StageProgress(show_progress and rank == 0) as prog:
        cache = None
        if cfg.feature_cache and step < cfg.iterations:
            if not (cfg.pretrained or cfg.weights):
                raise RegressorError("the feature cache needs a frozen pretrained base; use --no-feature-cache")
            prog.stage("caching base features", cfg.augment_copies)
            cache_gen = torch.Generator().manual_seed(cfg.seed + 2)  # the same cache on every resume
            cache = augmented_feature_cache(
                model,
                images,
                targets,
                cfg.augment_copies,
                cache_gen,
                crop_of(torch.arange(len(shard))),
                prog.advance,
                paste,
                view,
                photo,
            )

        batch = min(cfg.batch_size, len(shard))
        # an ensemble on the cache: each head its own batches, as deep ensembles train their members
        # (without the cache the heads share each batch: one base pass)
        draw = (batch,) if cfg.heads == 1 or cache is None else (cfg.heads, batch)

        def train_step(i: int) -> dict[str, float]:
            idx = torch.randint(0, len(shard), draw, generator=gen)
            if cache is not None:
                k = torch.randint(0, cfg.augment_copies, idx.shape, generator=gen)
                f_pos, f_ori, labels = cache[0][k, idx].float(), cache[1][k, idx].float(), cache[2][k, idx]
            else:
                f_pos, f_ori, labels = augmented_features(
                    model,
                    images[idx],
                    targets[idx],
                    gen,
                    crop_of(idx),
                    None if paste is None else (paste[0][idx], paste[1]),
                    view=None if view is None else (*view[:3], view[3][idx], *view[4:]),
                    photo=photo if photo is None or photo[2] is None else (*photo[:2], photo[2][idx]),
                )
            if allocentric:
                shape = labels.shape
                names = [mine[j].object for j in idx.flatten().tolist()]
                labels = cropper.to_allocentric(labels.reshape(-1, 7), names).reshape(shape)
            pred_p, pred_q = trainer(f_pos, f_ori)
            if pred_p.dim() == 3:  # an ensemble (heads, B, ...), on its own batches or on one
                labels = labels.flatten(0, 1) if labels.dim() == 3 else labels.repeat(pred_p.shape[0], 1)
                pred_p, pred_q = pred_p.flatten(0, 1), pred_q.flatten(0, 1)
            lp, lq = pose_loss(cfg.loss, pred_p, pred_q, (labels[:, :3] - norm[0]) / norm[1], labels[:, 3:])
            opt.zero_grad(set_to_none=True)
            (lp + lq).backward()
            opt.step()
            if scheduler is not None:
                scheduler.step()
            return {"position": lp.item(), "rotation": lq.item()}

        def save(steps: int, finished: bool) -> None:
            if rank == 0:
                _save_checkpoint(ck_path, model, opt, scheduler, steps, gen, cfg, norm, cropper)

        model.train()
        train_steps(train_step, step, cfg.iterations, cfg.checkpoint_every, save, prog, "training regressor")
    if world > 1:
        torch.distributed.barrier()
    return run if rank == 0 else None


__all__ = [
    "train_regressor",
    "load_backgrounds",
    "object_masks",
    "make_cropper",
    "augmented_features",
    "augmented_feature_cache",
    "orientation_view",
]
