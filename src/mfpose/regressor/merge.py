"""``mfpose regress merge OUT RUN...``: Regressor runs trained apart, as one model whose pose is their mean.

Runs that saw different data (other seeds' augmented caches, rendered views) err apart, and their
mean pose beats each of them on a new grasp (benchmarks/RESULTS.md, issue 14), while heads trained on
one cache (``--heads``) do not. Runs on the same frozen pretrained base, with siblings of the same
shape and the same crop, merge into one model on that base whose siblings are
:class:`~mfpose.regressor.siblings.SiblingEnsemble` s of theirs: the base runs once, each member adds
its siblings' time, and the tracker, ``evaluate`` and the exports run it as they run any Regressor.
Each member's position standardisation is folded into its last layer, so members whose training frames
(and so label means) differ agree on the first member's.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch
from torch import nn

from mfpose.config import RegressorConfig
from mfpose.io import save_stage_checkpoint, write_json
from mfpose.regressor.predict import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    RegressorError,
    build_model,
    load_regressor,
)
from mfpose.regressor.siblings import SiblingEnsemble

# the settings that make two runs' models and inputs the same: a member may differ in anything else
# (seed, augmentation, rendered views, iterations, learning rates)
SHARED_SETTINGS = (
    "objects",
    "input",
    "backbone",
    "base_end",
    "pretrained",
    "weights",
    "architecture",
    "rotation_head",
    "orientation_end",
    "width",
    "image_scale",
    "orientation_crop",
    "crop_extent",
    "allocentric",
)


def _members(sibling: nn.Module) -> list[nn.Module]:
    return list(sibling.members) if isinstance(sibling, SiblingEnsemble) else [sibling]


@torch.no_grad()
def _fold_norm(position: nn.Module, norm, into) -> None:
    """Make ``position``'s output standardised by ``into`` ``(mean, std)`` instead of ``norm``: exact,
    since its last layer is linear (``p = out * std + mean``)."""
    (mean, std), (mean0, std0) = norm, into
    last = position.head[-1]
    last.weight.mul_((std / std0)[:, None].to(last.weight.dtype))
    last.bias.copy_(((last.bias * std + mean - mean0) / std0).to(last.bias.dtype))


def merge_regressors(runs: list[Path], out: Path, cfg: RegressorConfig | None = None) -> Path:
    """Write the Regressor of ``runs`` (two or more run folders) merged into one model to ``out``
    (``checkpoint.pt``, ``config.json``); a :class:`RegressorError` names a run that cannot join.
    ``cfg``: the settings to record (``regress train --members``); default the first run's, with as
    many ``heads`` as all runs have."""
    runs, out = [Path(r) for r in runs], Path(out)
    if len(runs) < 2:
        raise RegressorError("regress merge needs two or more Regressor runs")
    if (out / "checkpoint.pt").exists():
        raise RegressorError(f"{out} already holds a Regressor; merge into a new folder")
    loaded = [load_regressor(r) for r in runs]
    saved = [_saved(r) for r in runs]
    first_model, first_cfg, first_norm, first_crop = loaded[0]
    first_size, first_crop_json = saved[0].get("image_size"), _crop_json(first_crop)
    if first_cfg.architecture != "vggsibs":
        raise RegressorError(f"{runs[0]}: only vggsibs Regressors merge (this one is {first_cfg.architecture})")
    if not (first_cfg.pretrained or first_cfg.weights):
        raise RegressorError(f"{runs[0]}: its base was trained; only runs on one frozen pretrained base merge")
    base = first_model.base.state_dict()
    positions, orientations = [], []
    for run, (model, its, norm, crop), settings in zip(runs, loaded, saved):
        for name in SHARED_SETTINGS:
            if getattr(its, name) != getattr(first_cfg, name):
                raise RegressorError(
                    f"{run}: its {name} is {getattr(its, name)!r}, {runs[0]}'s {getattr(first_cfg, name)!r}; "
                    "only Regressors of the same model and input merge"
                )
        if settings.get("image_size") != first_size:
            raise RegressorError(f"{run}: its images are {settings.get('image_size')}, {runs[0]}'s {first_size}")
        if _crop_json(crop) != first_crop_json:
            raise RegressorError(f"{run}: its crop (camera, object origins) differs from {runs[0]}'s")
        if any(not torch.equal(v, base[k]) for k, v in model.base.state_dict().items()):
            raise RegressorError(f"{run}: its base's weights differ from {runs[0]}'s")
        for p in _members(model.position):
            _fold_norm(p, norm, first_norm)
            positions.append(p)
        orientations += _members(model.orientation)
    if cfg is None:
        cfg = dataclasses.replace(first_cfg, heads=len(positions), members=1)
    elif cfg.heads * cfg.members != len(positions):
        raise RegressorError(f"{out}: {cfg.heads} heads x {cfg.members} members, but the runs hold {len(positions)}")
    merged = build_model(cfg)
    merged.base.load_state_dict(base)
    for target, source in zip([*merged.position.members, *merged.orientation.members], [*positions, *orientations]):
        target.load_state_dict(source.state_dict())
    out.mkdir(parents=True, exist_ok=True)
    save_stage_checkpoint(
        out / "checkpoint.pt",
        CHECKPOINT_FORMAT,
        CHECKPOINT_VERSION,
        merged,
        torch.optim.SGD([torch.zeros(1)], lr=0),  # nothing to resume: a merged model is not trained further
        None,
        cfg.iterations,
        cfg.to_json(),
        torch.Generator(),
        [],
        True,
        position_mean=first_norm[0],
        position_std=first_norm[1],
        crop=first_crop_json,
    )
    where = {k: v for k, v in saved[0].items() if k in ("data", "image_size")}
    write_json(out / "config.json", {**cfg.to_json(), **where, "merged_from": [str(r) for r in runs]})
    return out


def _crop_json(cropper) -> dict | None:
    return None if cropper is None else cropper.to_json()


def _saved(run: Path) -> dict:
    """The run's ``config.json`` (its dataset and image size beside the settings); {} when unreadable."""
    try:
        saved = json.loads((run / "config.json").read_text())
    except (OSError, ValueError):
        return {}
    return saved if isinstance(saved, dict) else {}
