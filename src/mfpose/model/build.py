"""``mfpose model build DATA RUN``: the object model from a dataset's posed frames and the Labeler's masks."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from mfpose.config import ModelConfig, save_config
from mfpose.data.contact_sheet import label_in_camera
from mfpose.data.dataset import NOCLASS, Dataset, Frame, read_image_checked
from mfpose.data.masks import read_mask
from mfpose.evaluation.evaluate import merge_metrics
from mfpose.io import read_json_object
from mfpose.model.carve import View
from mfpose.model.evaluate import compare_to_reference, reference
from mfpose.model.figure import write_turntable
from mfpose.model.object_model import ModelError, ObjectModel
from mfpose.model.retrieval import RetrievalBank


def labeler_masks(run: Path) -> Path:
    """The folder of a run's Labeler masks: ``RUN/masks`` (a ``mfpose label`` run) or its pipeline group's."""
    from mfpose.runs import stage_folder

    return stage_folder(run) / "masks"


def run_object(run: Path) -> str | None:
    """The object a run's Labeler learned (SOL), when it says."""
    from mfpose.runs import stage_folder

    path = stage_folder(run) / "labeler" / "config.json"
    if not path.is_file():
        return None
    return read_json_object(path, ModelError).get("object")


def dataset_views(
    ds: Dataset, frames: list[Frame], mask_of: Callable[[Frame], Path], images: bool = True
) -> tuple[list[View], int]:
    """The posed, masked views of ``frames`` and how many had no mask (skipped)."""
    views, missing = [], 0
    for frame in frames:
        pose, path = label_in_camera(ds, frame), mask_of(frame)
        if pose is None:
            continue
        if not path.is_file():
            missing += 1
            continue
        image = read_image_checked(ds.image_path(frame), ds.image_size) if images else None
        views.append(View(np.asarray(ds.K, np.float64), pose, read_mask(path, ds.image_size, ModelError), image))
    return views, missing


def mask_in(folder: Path, frame: Frame) -> Path:
    """``folder/<image path>.png`` (a Labeler's layout), else ``folder/<image path less images/>.png``
    (``gt_masks/``'s)."""
    rel = Path(frame.image).with_suffix(".png")
    path = folder / rel
    if not path.is_file() and rel.parts[:1] == ("images",):
        return folder / Path(*rel.parts[1:])
    return path


def spread(frames: list[Frame], n: int) -> list[Frame]:
    """``n`` frames spread evenly over ``frames`` (all of them when fewer)."""
    if len(frames) <= n:
        return frames
    return [frames[i] for i in np.linspace(0, len(frames) - 1, n).round().astype(int)]


def build_object_model(
    data: Path | str,
    run: Path | str,
    cfg: ModelConfig,
    out: Path | str | None = None,
    masks: Path | str | None = None,
    log: Callable[[str], None] | None = None,
    calibrate: Callable[[ObjectModel, list[View]], object] | None = None,
) -> dict:
    """Build, save and evaluate (against the simulator's object or a stored CAD model) the model of one
    object; returns the card.

    ``masks``: a folder of ``<image path>.png`` masks instead of the Labeler's (a real dataset's own, e.g.
    an imported BOP dataset's ``gt_masks/``); a simulated dataset's ``gt_masks/`` is refused (the
    simulator's truth is for evaluation only). ``out``: default ``RUN/model``. ``calibrate(model, views)``
    may add to the model's card before it is saved (the refiner's scale, :mod:`mfpose.refine.calibrate`).
    """
    ds = Dataset.load(data)
    run = Path(run)
    out = Path(out) if out is not None else run / "model"
    if ds.K is None:
        raise ModelError(f"{ds.root / 'dataset.json'}: no camera matrix K; the model needs the images' intrinsics")
    folder = Path(masks) if masks is not None else labeler_masks(run)
    if ds.info.get("source") == "sim" and folder.resolve() == (ds.root / "gt_masks").resolve():
        raise ModelError(
            f"{folder}: the simulator's ground-truth masks are for evaluation only; build from a Labeler run"
        )
    if not folder.is_dir():
        raise ModelError(f"{folder}: no masks here; give a Labeler run (mfpose label run) or --masks DIR")
    objects = [c for c in ds.classes if c != NOCLASS]
    name = cfg.object or run_object(run) or (objects[0] if len(objects) == 1 else None)
    if name not in objects:
        raise ModelError(f"{ds.root}: object {name!r} is not in the dataset ({', '.join(objects)}); give --object")
    frames = spread([f for f in ds.select(cfg.splits, [name]) if f.pose is not None], cfg.max_views)
    views, missing = dataset_views(ds, frames, lambda f: mask_in(folder, f))
    if len(views) < cfg.min_views:
        raise ModelError(
            f"{folder}: {len(views)} of {len(frames)} {name} frames of {', '.join(cfg.splits)} have a mask "
            f"and a pose in the camera; the model needs at least {cfg.min_views}"
        )
    model = ObjectModel.build(views, cfg, log)
    if calibrate is not None:
        calibrate(model, views)
    model.card.update(object=name, masks=str(folder), frames_without_mask=missing, data=str(ds.root.resolve()))
    truth = reference(ds, name)
    if truth is not None:
        kind = "sim" if ds.info.get("source") == "sim" else "cad"
        model.card["evaluation"] = {"reference": kind, **compare_to_reference(model, truth, cfg.voxel_mm)}
    model.card["turntable"] = str(write_turntable(model, out / "turntable.png", truth))
    bank = RetrievalBank.build(views, cfg.retrieval_size)
    model.card["retrieval_views"] = len(bank.features)
    model.save(out)
    bank.save(out)
    save_config(out / "config.json", cfg)
    merge_metrics(
        run,
        {
            "model": {
                k: model.card[k]
                for k in ("evaluation", "diameter_m", "extent_m", "views", "seconds", "silhouette_scale")
                if k in model.card
            }
        },
    )
    return model.card
