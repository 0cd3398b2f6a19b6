"""A trained Regressor in use (SPEC §6): which frames and images it sees, its checkpoint, its poses.

Everything here serves both training (:mod:`mfpose.regressor.train`) and its users (the evaluation,
:mod:`mfpose.regressor.evaluate`, and the tracker); nothing here trains. ``checkpoint.pt`` follows
the one schema of :func:`mfpose.io.save_stage_checkpoint` (model, optimiser, step, RNG states,
config), plus the label normalisation (``position_mean``, ``position_std``) and the object cropper.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mfpose.config import RegressorConfig
from mfpose.data.dataset import NOCLASS, TRAINING_SPLITS, Dataset, Frame
from mfpose.data.paths import frame_output
from mfpose.data.schema import SPLITS
from mfpose.io import load_stage_checkpoint

CHECKPOINT_FORMAT = "mfpose-regressor-checkpoint"
CHECKPOINT_VERSION = 1


class RegressorError(RuntimeError):
    """A regressor run that cannot go on; the message says why in one sentence."""


# ----------------------------------------------------------------------------- data


def select_frames(ds: Dataset, cfg: RegressorConfig) -> dict[str, list[Frame]]:
    """The object frames of each split; ``cfg.split == "positions"`` re-splits by whole grid positions."""
    objects = [c for c in ds.classes if c != NOCLASS] if cfg.objects == "all" else [cfg.objects]
    missing = [o for o in objects if o not in ds.classes]
    if missing:
        raise RegressorError(
            f"{ds.root}: no object {missing[0]!r}; it has {', '.join(c for c in ds.classes if c != NOCLASS)}"
        )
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
        raise RegressorError(
            "--paste-backgrounds trains on pasted segmented images to run on raw ones; use it with --input raw"
        )
    if cfg.input == "raw" and not (training and cfg.paste_backgrounds):
        return [ds.image_path(f) for f in frames]
    if not cfg.segmented_dir:
        what = "--paste-backgrounds" if cfg.paste_backgrounds else "--input segmented"
        raise RegressorError(f"{what} needs --segmented-dir (the folder `mfpose segment run` wrote)")
    return [frame_output(cfg.segmented_dir, ".", f) for f in frames]


def input_size(ds: Dataset, cfg: RegressorConfig) -> tuple[int, int]:
    """The Regressor's input ``(h, w)``: the dataset's image size times ``image_scale`` (at least 16)."""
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
        return VGGSibs(
            base,
            rotation_head=cfg.rotation_head,
            width=cfg.width,
            dropout=cfg.dropout,
            orientation_end=cfg.orientation_end,
            heads=cfg.heads * cfg.members,
        )
    if cfg.heads * cfg.members != 1:
        raise RegressorError("heads or members > 1 need the vggsibs architecture")
    if cfg.architecture == "unified":
        return UnifiedRegressor(base, width=cfg.width, dropout=cfg.dropout)
    raise RegressorError(f"unknown architecture {cfg.architecture!r}; choose vggsibs or unified")


def load_checkpoint(path: Path) -> dict:
    """A Regressor checkpoint, its ``config`` a :class:`RegressorConfig`; one clear :class:`RegressorError`
    when it is missing, not an mfpose checkpoint, or another stage's."""
    state = load_stage_checkpoint(
        path,
        RegressorError,
        "Regressor",
        "mfpose regress train",
        CHECKPOINT_FORMAT,
        CHECKPOINT_VERSION,
        upgrades={"mfpose-regressor-1": _from_regressor_1},
    )
    state["config"] = RegressorConfig.from_json(json.loads(state["config"]))
    state["history"] = json.loads(state["history"])
    return state


def _from_regressor_1(old: dict) -> dict:
    """A checkpoint of the layout before the stages shared one schema (runs of the thesis28 grid) in this one;
    an incomplete one is returned as it is (and refused as an older layout)."""
    if not {"model", "optimizer", "step", "generator", "torch_rng", "config", "position_mean", "position_std"} <= set(
        old
    ):
        return old
    config = old.get("config") if isinstance(old.get("config"), dict) else {}
    done = int(old.get("step", 0)) >= int(config.get("iterations", 0))
    return {
        **{k: v for k, v in old.items() if k != "generator"},
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "scheduler": None,
        "config": json.dumps(config),
        "rng": old.get("generator"),
        "history": "[]",
        "done": done,
    }


def load_regressor(run: Path):
    """``(model in eval mode, config, label normalisation, cropper or None)`` from a run folder."""
    from mfpose.regressor.crop import ObjectCropper

    ck = load_checkpoint(Path(run) / "checkpoint.pt")
    cfg: RegressorConfig = ck["config"]
    if cfg.backbone == "vgg16" and cfg.pretrained and not cfg.weights:
        cfg.pretrained = False  # every weight is in the checkpoint; do not fetch ImageNet's again
    model = build_model(cfg)
    try:
        model.load_state_dict(ck["model"])
    except RuntimeError as e:
        raise RegressorError(
            f"{run}/checkpoint.pt does not fit a {cfg.architecture} on {cfg.backbone}: {str(e)[:120]}"
        ) from None
    cropper = None if ck["crop"] is None else ObjectCropper.from_json(ck["crop"])
    return model.eval(), cfg, (ck["position_mean"], ck["position_std"]), cropper


@torch.no_grad()
def predict_poses(
    model: nn.Module,
    norm,
    images: torch.Tensor,
    cropper=None,
    objects: list[str] | None = None,
    batch: int = 16,
    crop_positions: np.ndarray | None = None,
) -> np.ndarray:
    """Poses ``(N, 7)`` of images ``(N, 3, H, W)`` in ``[0, 1]``.

    One pass through the base feeds both siblings; with a ``cropper``, a second pass on the crop around
    the predicted position feeds the orientation sibling (``objects`` names each image's object), or
    around ``crop_positions`` ``(N, 3)`` (label positions, e.g. a refined or the true one) when given.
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
            at = p.double().numpy() if crop_positions is None else np.asarray(crop_positions)[i : i + batch]
            q = cropper.orientation(model, x, at, names)
        out.append(torch.cat([p, q], 1))
    return torch.cat(out).double().numpy() if out else np.zeros((0, 7))


__all__ = [
    "RegressorError",
    "select_frames",
    "image_paths",
    "input_size",
    "build_model",
    "load_checkpoint",
    "load_regressor",
    "predict_poses",
]
