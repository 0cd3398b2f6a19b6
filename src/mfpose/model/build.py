"""``mfpose model build DATA RUN``: the object model from a dataset's posed frames and masks (the Segmenter's,
the Labeler's, or a folder's)."""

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
from mfpose.model.snap import snap_mask
from mfpose.model.view_features import ViewFeatures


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
    ds: Dataset, frames: list[Frame], mask_of: Callable[[Frame, np.ndarray], np.ndarray | None]
) -> tuple[list[View], int]:
    """The posed, masked views of ``frames`` and how many had no mask (skipped): ``mask_of(frame, image)``
    gives a frame's mask (H, W) bool, or None."""
    views, missing = [], 0
    # a grasp repeated in another setting holds the object at the same place: its rounds are one grasp
    grasp_of = {(r.object, r.round): r.grasp or r.round for r in ds.rounds}
    for frame in frames:
        pose = label_in_camera(ds, frame)
        if pose is None:
            continue
        image = read_image_checked(ds.image_path(frame), ds.image_size)
        mask = mask_of(frame, image)
        if mask is None:
            missing += 1
            continue
        hand = ds.hand_in_object(frame)  # None without a robot's kinematics: then all one grasp
        grasp = None if hand is None else grasp_of.get((frame.object, frame.round), frame.round)
        views.append(View(np.asarray(ds.K, np.float64), pose, mask, image, grasp=grasp, hand=hand))
    return views, missing


def folder_masks(ds: Dataset, folder: Path) -> Callable[[Frame, np.ndarray], np.ndarray | None]:
    """Masks read from ``folder`` (:func:`mask_in`), None where a frame has none."""

    def mask_of(frame: Frame, image: np.ndarray) -> np.ndarray | None:
        path = mask_in(folder, frame)
        return read_mask(path, ds.image_size, ModelError) if path.is_file() else None

    return mask_of


def segmenter_masks(run: Path, name: str) -> Callable[[Frame, np.ndarray], np.ndarray]:
    """The masks of ``name`` that the run's Segmenter predicts on each image."""
    from mfpose.segmenter.predict import Segmenter

    segmenter = Segmenter.load(run)
    if name not in segmenter.classes:
        raise ModelError(f"{run / 'segmenter'}: the Segmenter does not know {name!r} ({', '.join(segmenter.classes)})")
    index = list(segmenter.classes).index(name)
    return lambda frame, image: segmenter.predict(image[None])[0] == index


def snapped(
    mask_of: Callable[[Frame, np.ndarray], np.ndarray | None], iterations: int, band_px: int
) -> Callable[[Frame, np.ndarray], np.ndarray | None]:
    """``mask_of``'s masks snapped onto their images' edges (:func:`~mfpose.model.snap.snap_mask`)."""

    def snapped_mask(frame: Frame, image: np.ndarray) -> np.ndarray | None:
        mask = mask_of(frame, image)
        return None if mask is None else snap_mask(image, mask, iterations, band_px)

    return snapped_mask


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

    The masks are ``cfg.mask_source``'s: ``segmenter`` (what the run's Segmenter predicts on the frames),
    ``labeler`` (``RUN/masks``), or ``auto`` (the Segmenter's when the run has one, unless the posed Labeler
    made the masks). ``masks``: a folder of
    ``<image path>.png`` masks instead (a real dataset's own, e.g. an imported BOP dataset's ``gt_masks/``);
    a simulated dataset's ``gt_masks/`` is refused (the simulator's truth is for evaluation only).
    ``out``: default ``RUN/model``. ``calibrate(model, views)``
    may add to the model's card before it is saved (the refiner's scale, :mod:`mfpose.refine.calibrate`).
    """
    ds = Dataset.load(data)
    run = Path(run)
    out = Path(out) if out is not None else run / "model"
    if ds.K is None:
        raise ModelError(f"{ds.root / 'dataset.json'}: no camera matrix K; the model needs the images' intrinsics")
    source, folder = _mask_source(ds, run, cfg, masks)
    objects = [c for c in ds.classes if c != NOCLASS]
    name = cfg.object or run_object(run) or (objects[0] if len(objects) == 1 else None)
    if name not in objects:
        which = "the run names no object" if name is None else f"object {name!r} is not in the dataset"
        raise ModelError(f"{ds.root}: {which} ({', '.join(objects)}); give --object")
    mask_of = segmenter_masks(folder.parent, name) if source == "segmenter" else folder_masks(ds, folder)
    if cfg.snap_iterations:
        mask_of = snapped(mask_of, cfg.snap_iterations, cfg.snap_band_px)
    frames = spread([f for f in ds.select(cfg.splits, [name]) if f.pose is not None], cfg.max_views)
    views, missing = dataset_views(ds, frames, mask_of)
    if len(views) < cfg.min_views:
        raise ModelError(
            f"{folder}: {len(views)} of {len(frames)} {name} frames of {', '.join(cfg.splits)} have a mask "
            f"and a pose in the camera; the model needs at least {cfg.min_views}"
        )
    model = ObjectModel.build(views, cfg, log)
    if calibrate is not None:
        calibrate(model, views)
    model.card.update(
        object=name, masks=str(folder), mask_source=source, frames_without_mask=missing, data=str(ds.root.resolve())
    )
    if cfg.snap_iterations:  # the tracker snaps its masks as these were, to compare like with like
        model.card["snap"] = {"iterations": cfg.snap_iterations, "band_px": cfg.snap_band_px}
    truth = reference(ds, name)
    if truth is not None:
        kind = "sim" if ds.info.get("source") == "sim" else "cad"
        model.card["evaluation"] = {"reference": kind, **compare_to_reference(model, truth, cfg.voxel_mm)}
    model.card["turntable"] = str(write_turntable(model, out / "turntable.png", truth))
    bank = RetrievalBank.build(views, cfg.retrieval_size)
    features = ViewFeatures.build(views)
    model.card["retrieval_views"] = len(bank.features)
    model.card["feature_views"] = len(features.poses)
    model.save(out)
    bank.save(out)
    features.save(out)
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


def _mask_source(ds: Dataset, run: Path, cfg: ModelConfig, masks: Path | str | None) -> tuple[str, Path]:
    """``(source, folder)``: whose masks carve the model (``segmenter``, ``labeler`` or a given ``folder``)
    and where they are (the Segmenter's run folder, or the masks')."""
    from mfpose.runs import stage_folder

    if masks is None and cfg.mask_source != "labeler":
        group = stage_folder(run)
        segmenter = (group / "segmenter" / "checkpoint.pt").is_file()
        if cfg.mask_source == "segmenter" and not segmenter:
            raise ModelError(
                f"{group / 'segmenter'}: no Segmenter here (mfpose segment train); use --mask-source labeler"
            )
        if segmenter and (cfg.mask_source == "segmenter" or not _posed_labels(group)):
            return "segmenter", group / "segmenter"
    folder = Path(masks) if masks is not None else labeler_masks(run)
    if ds.info.get("source") == "sim" and folder.resolve() == (ds.root / "gt_masks").resolve():
        raise ModelError(
            f"{folder}: the simulator's ground-truth masks are for evaluation only; build from a Labeler run"
        )
    if not folder.is_dir():
        raise ModelError(f"{folder}: no masks here; give a Labeler run (mfpose label run) or --masks DIR")
    return ("folder" if masks is not None else "labeler"), folder


def _posed_labels(group: Path) -> bool:
    """Whether the run's masks come from the posed Labeler (:mod:`mfpose.model.posed_masks`): a hull's
    projections or the dataset's own, better than a Segmenter trained on a few of them (``auto`` keeps them)."""
    log = group / "labeler" / "label_log.json"
    return log.is_file() and "method" in read_json_object(log, ModelError)
