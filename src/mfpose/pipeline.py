"""The stage graph of one experiment (SPEC §1, §7, §12): label → segment → regress → evaluate.

``run_pipeline(data, run, cfg)`` runs the stages a :class:`~mfpose.config.PipelineConfig` needs
(the Baseline only ``regress`` and ``evaluate``). The Labeler and the Segmenter depend on the
setting and object, not on the Regressor's loss or object, so they live in a shared folder that
experiments reuse (one per SOL object, one for MOL)::

    SHARED/sol-mug/ or SHARED/mol/   label:   labeler/, masks/, figures/labeler_*.png
                                     segment: segmenter/, segmented/, figures/segmenter_*.png
                                     metrics.json (labeler_iou, cam_iou, segmenter_iou)
    SHARED/sol-mug/                  model:   model/ (the self-built object model and its retrieval index)
    RUN/views/                       views:   renders of the model for the Regressor (--rendered-views)
    RUN/regressor/                   regress: the Regressor's run (checkpoint, predictions, plots, metrics)
    RUN/refine/                      refine:  the tracker with refinement over every evaluated split
                                     (predictions.csv, metrics.json, overlays/)
    RUN/metrics.json                 evaluate: the Regressor's metrics with the shared stages' merged in;
                                     with --refine, ``splits`` are the refined poses' and
                                     ``regressor_splits`` the Regressor's own
    RUN/config.json                  ``pipeline``: the PipelineConfig (``--config`` reads it back) and
                                     ``resolved``: every stage's full config, so the run can be repeated
    RUN/pipeline.json                per stage: folder, stamp, what happened, seconds
    <folder>/stages/<stage>.json     the stage's stamp and whether it finished

``SHARED`` is ``RUN/shared`` unless given. A stage's stamp hashes its resolved config, the stamps of
the stages it reads and the dataset's manifests: a stage is skipped when its stamp is unchanged and
it finished and no stage it reads ran; changing a stage's settings re-runs it and the stages after it,
nothing before (as does a stage's outputs moved away with its record). A stage
interrupted part-way keeps its stamp marked unfinished and the next run resumes it (the trainers go
on from their checkpoints); a stage whose stamp changed starts over in emptied folders. Shared stages
run under a lock file, so that concurrent experiments (shards of a grid) never train one twice.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path

from mfpose.config import (
    LabelerConfig,
    ModelConfig,
    PipelineConfig,
    PosedLabelerConfig,
    RefineConfig,
    RegressorConfig,
    SegmenterConfig,
)
from mfpose.data.dataset import NOCLASS, Dataset
from mfpose.data.paths import inside
from mfpose.data.schema import NEW_ENVIRONMENT_SPLITS
from mfpose.io import FolderInUse, file_lock, folder_lock, read_json_object, write_json
from mfpose.runs import RunFolderError, group_name, stage_folder

STAGE_VERSION = 1  # bump when a stage's outputs change meaning, so old stamps no longer match
OVERLAYS = 4  # Segmenter overlays (thesis Appendix B) of test and test2 frames, for the report
GROUP_METRICS = ("labeler_iou", "cam_iou", "segmenter_iou", "labeler", "segmenter", "model")
REFINE_OVERLAYS = 8  # test2 frames drawn with the refined model's outline, for the report
PIPELINE_OWNED = {  # stage fields the pipeline sets from its own settings
    "labeler": ("setting", "object"),
    "posed_labeler": ("object",),
    "segmenter": ("setting", "object"),  # the Segmenter learns its Labeler's classes
    "regressor": ("objects", "input", "segmented_dir", "paste_backgrounds", "paste_masks", "rendered_views", "loss"),
    "model": ("object",),
    "refiner": (),
}
# paths (stamped by their stage, or by what the folder holds) and speed
NOT_STAMPED = {"regress": ("segmented_dir", "paste_masks", "paste_backgrounds", "rendered_views", "threads")}
# fields added after runs were stamped: left out of the stamp while they hold the value that keeps the
# earlier behaviour, so an upgrade re-runs no finished stage
UNSTAMPED_DEFAULTS = {
    "segment": {"paste_objects": 0.0},
    "regress": {"heads": 1, "allocentric": False, "members": 1},
    "model": {"snap_iterations": 0, "snap_band_px": 2},
    "refine": {
        "mask_threshold": None,
        "agreed_deg": 0.0,
        "spin_deg": 0.0,
        "spin_spread_deg": 8.0,
        "hand": False,
        "hand_iterations": 12,
        "spin_margin": 0.0,
        "pick": "outline",
        "pick_views": 3,
        "pick_starts": 5,
        "search_rounds": 0,
        "search_deg": 8.0,
    },
}


class PipelineError(ValueError):
    """A pipeline that cannot run as configured; the message says why in one sentence."""


@dataclass
class Stage:
    """One cached step: ``run()`` writes ``outputs`` (globs under ``folder``); ``inputs`` name upstream
    stages; ``config`` is its resolved config, ``stamped`` what else its stamp hashes."""

    name: str
    folder: Path
    config: dict
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    metrics: tuple[str, ...]  # keys it merges into folder/metrics.json
    run: Callable[[], None]
    stamped: dict = field(default_factory=dict)


@dataclass
class PipelineResult:
    run: Path
    stages: list[dict]
    metrics: dict
    config: PipelineConfig
    resolved: dict = field(default_factory=dict)

    def ran(self) -> list[str]:
        return [s["name"] for s in self.stages if s["status"] != "skipped"]


# ----------------------------------------------------------------------------- resolving the config


def resolve(ds: Dataset, cfg: PipelineConfig) -> PipelineConfig:
    """A copy of ``cfg`` with ``object`` filled in and checked against the dataset."""
    objects = [c for c in ds.classes if c != NOCLASS]
    obj = cfg.object
    if obj is None:
        if cfg.setting == "mol":
            obj = "all"
        elif len(objects) == 1:
            obj = objects[0]
        else:
            raise PipelineError(f"{ds.root}: the dataset has {', '.join(objects)}; choose one with --object")
    if obj != "all" and obj not in objects:
        raise PipelineError(f"{ds.root}: no object {obj!r}; it has {', '.join(objects) or 'none'}")
    return PipelineConfig.from_json({**cfg.to_json(), "object": obj})


def _stage_config(cls, stage: str, profile: str, defaults: dict, overrides: dict, owned: dict):
    names = {f.name for f in fields(cls)}
    for k in overrides:
        if k not in names:
            raise PipelineError(f"{stage} has no setting {k!r}")
        if k in PIPELINE_OWNED[stage]:
            raise PipelineError(f"{stage}.{k} is set by the pipeline; set it at the top level of the config")
    values = {k: v for k, v in {**defaults, **overrides, **owned}.items() if k in names}
    try:
        return cls.for_profile(profile, **values)
    except (TypeError, ValueError) as e:
        raise PipelineError(f"[{stage}] {e}") from None


def labeler_config(cfg: PipelineConfig) -> LabelerConfig:
    owned = {"setting": cfg.setting, "object": cfg.object if cfg.setting == "sol" else None}
    return _stage_config(
        LabelerConfig, "labeler", cfg.stage_profile, {"seed": cfg.seed}, cfg.overrides("labeler"), owned
    )


def posed_labeler_config(cfg: PipelineConfig) -> PosedLabelerConfig:
    owned = {"object": cfg.object}
    return _stage_config(
        PosedLabelerConfig, "posed_labeler", cfg.stage_profile, {}, cfg.overrides("posed_labeler"), owned
    )


def segmenter_config(cfg: PipelineConfig) -> SegmenterConfig:
    return _stage_config(
        SegmenterConfig, "segmenter", cfg.stage_profile, {"seed": cfg.seed}, cfg.overrides("segmenter"), {}
    )


def regressor_config(cfg: PipelineConfig, group: Path | None, views: Path | None = None) -> RegressorConfig:
    owned = {
        "rendered_views": None if views is None else str(views),
        "objects": cfg.object,
        "loss": cfg.loss,
        "input": "segmented" if cfg.input == "segmented" else "raw",
        "segmented_dir": str(group / "segmented") if group is not None else None,
        "paste_backgrounds": cfg.paste_backgrounds,
        "paste_masks": str(group / "masks") if cfg.input == "pasted" else None,
    }
    return _stage_config(
        RegressorConfig, "regressor", cfg.stage_profile, {"seed": cfg.seed}, cfg.overrides("regressor"), owned
    )


def model_config(cfg: PipelineConfig) -> ModelConfig:
    owned = {"object": cfg.object}
    return _stage_config(ModelConfig, "model", cfg.stage_profile, {}, cfg.overrides("model"), owned)


def refine_config(cfg: PipelineConfig) -> RefineConfig:
    return _stage_config(RefineConfig, "refiner", cfg.stage_profile, {}, cfg.overrides("refiner"), {})


def _segmenter():
    """:mod:`mfpose.segmenter`, imported when a stage needs it (the Baseline runs without it)."""
    try:
        import mfpose.segmenter as seg
    except ImportError as e:
        raise PipelineError(
            f"the Segmenter cannot be imported ({e}); the Baseline (--baseline) runs without it"
        ) from None
    missing = [
        n
        for n in ("SegmenterConfig", "train_segmenter", "segment_dataset", "evaluate_segmenter")
        if not hasattr(seg, n)
    ]
    if missing:
        raise PipelineError(f"mfpose.segmenter has no {missing[0]}; the Baseline (--baseline) runs without it")
    return seg


def stage_errors() -> tuple[type[Exception], ...]:
    """The error classes whose message is one clear sentence for the user (the CLI prints them)."""
    from mfpose.backbones import WeightsUnavailable
    from mfpose.data.dataset import DatasetError
    from mfpose.evaluation.evaluate import MetricsFileError
    from mfpose.labeler.classifier import LabelerError
    from mfpose.model.object_model import ModelError
    from mfpose.regressor.predict import RegressorError
    from mfpose.tracker.tracker import TrackerError

    errors = [
        PipelineError,
        ModelError,
        TrackerError,
        RunFolderError,
        DatasetError,
        LabelerError,
        RegressorError,
        WeightsUnavailable,
        MetricsFileError,
    ]
    with contextlib.suppress(PipelineError, AttributeError):
        errors.append(_segmenter().SegmenterError)
    return tuple(errors)


# ----------------------------------------------------------------------------- the stages


def _label(data: Path, folder: Path, lcfg: LabelerConfig, show_progress: bool) -> None:
    import cv2

    from mfpose.labeler import label_dataset
    from mfpose.labeler.classifier import train_labeler

    cv2.setRNGSeed(lcfg.seed)  # GrabCut's colour models start from OpenCV's global RNG
    train_labeler(data, folder, lcfg, show_progress=show_progress)
    label_dataset(folder, data, show_progress=show_progress)
    if (Path(data) / "gt_masks").is_dir():
        from mfpose.labeler.evaluate import evaluate_labeler  # evaluation only: reads the simulator's masks

        evaluate_labeler(data, folder)
    _labeler_figures(data, folder)


def _label_posed(data: Path, folder: Path, pcfg: PosedLabelerConfig) -> None:
    from mfpose.model.posed_masks import label_posed

    label_posed(data, folder, pcfg)


def _figure_frames(ds: Dataset, objects: list[str], splits: tuple[str, ...]) -> list:
    """The first frame of each object in each of ``splits`` (those present)."""
    out = []
    for obj in objects:
        for split in splits:
            frames = ds.select(split=split, objects=[obj])
            if frames:
                out.append(frames[0])
    return out


def _labeler_figures(data: Path, folder: Path) -> None:
    """The 12-panel figure (thesis Appendix A) of one test image per object."""
    from mfpose.labeler import label_frame
    from mfpose.labeler.classifier import load_model
    from mfpose.labeler.figure import write_figure

    model, cfg, _ = load_model(folder)
    ds = Dataset.load(data)
    for f in _figure_frames(ds, [c for c in model.classes if c != NOCLASS], ("test",)):
        lab = label_frame(model, cfg, ds, f)
        title = f"{f.frame_id}: top class {model.classes[lab.saliency.top]} ({lab.saliency.probs.max():.2f})"
        write_figure(
            inside(folder / "figures", f"labeler_{f.frame_id}.png", f"frame_id {f.frame_id!r}"),
            lab.image,
            lab.result,
            title,
        )


def _segment(data: Path, folder: Path, scfg, show_progress: bool) -> None:
    seg = _segmenter()
    seg.train_segmenter(data, folder, scfg, show_progress=show_progress)
    seg.segment_dataset(folder, data, show_progress=show_progress)
    if (Path(data) / "gt_masks").is_dir():
        seg.evaluate_segmenter(data, folder, overlays=OVERLAYS, show_progress=show_progress)
    _segmented_figure(data, folder)


def _segmented_figure(data: Path, folder: Path) -> None:
    """Raw | segmented side by side for the first test, test2 and test2_bg image of each object."""
    import numpy as np

    from mfpose.data.dataset import read_image_checked
    from mfpose.io import write_image
    from mfpose.segmenter.predict import segmented_path

    ds = Dataset.load(data)
    rows = []
    for f in _figure_frames(ds, [c for c in ds.classes if c != NOCLASS], ("test", *NEW_ENVIRONMENT_SPLITS)):
        seg_path = segmented_path(folder, f)  # the Segmenter's contract: RUN/segmented/<image path>
        if seg_path.is_file():
            raw, seg = read_image_checked(ds.image_path(f)), read_image_checked(seg_path, ds.image_size)
            rows.append(np.concatenate([raw, np.full((raw.shape[0], 4, 3), 255, np.uint8), seg], 1))
    if rows:
        gap = np.full((4, rows[0].shape[1], 3), 255, np.uint8)
        write_image(
            folder / "figures" / "segmenter_test_test2.png",
            np.concatenate([r for row in rows for r in (row, gap)][:-1]),
        )


def _regress(data: Path, folder: Path, rcfg: RegressorConfig, show_progress: bool) -> None:
    from mfpose.regressor.evaluate import evaluate_regressor
    from mfpose.regressor.train import train_regressor

    evaluate_regressor(train_regressor(data, folder, rcfg, show_progress=show_progress), data)


def _build_model(data: Path, group: Path, mcfg: ModelConfig) -> None:
    from mfpose.model.build import build_object_model
    from mfpose.refine.calibrate import silhouette_scale

    build_object_model(data, group, mcfg, out=group / "model", calibrate=silhouette_scale)


def _render_views(data: Path, group: Path, out: Path, vcfg: dict) -> None:
    from mfpose.model import ObjectModel
    from mfpose.model.views import write_rendered_views

    model = ObjectModel.load(group / "model")
    write_rendered_views(
        Dataset.load(data), model, model.card["object"], out, vcfg["count"], vcfg["max_deg"], vcfg["seed"]
    )


def _refine(data: Path, run: Path, rcfg: RefineConfig, show_progress: bool) -> None:
    """The refine stage: the tracker with refinement over the evaluated splits (``RUN/refine``), with the spin
    search where it costs val nothing (:func:`~mfpose.tracker.evaluate.spin_search_on_val`; the settings used go
    to ``RUN/refine/metrics.json`` ``config``, which tracking the run reads)."""
    from mfpose.io import write_json
    from mfpose.tracker.evaluate import evaluate_tracker, spin_search_on_val

    used, choice, val = spin_search_on_val(data, run, rcfg)  # val tracked with the settings kept is not tracked again
    metrics = evaluate_tracker(
        data, run, run / "refine", used, overlays=REFINE_OVERLAYS, show_progress=show_progress, tracked=val
    )
    if choice is not None:
        write_json(run / "refine" / "metrics.json", {**metrics, "spin_search": choice})


def _evaluate(run: Path, regressor: Path, group: Path | None, cfg: PipelineConfig) -> None:
    """RUN/metrics.json: the Regressor's metrics (the regress stage evaluates it) and the shared stages' IoUs;
    with refinement, the refined poses' as ``splits`` and the Regressor's as ``regressor_splits``."""
    from mfpose.evaluation.evaluate import merge_metrics

    m = read_json_object(regressor / "metrics.json", PipelineError, "missing; the regress stage did not finish")
    updates = {k: m[k] for k in ("splits", "mean_pose_baseline", "regressor") if k in m}
    if cfg.refine:
        r = read_json_object(run / "refine" / "metrics.json", PipelineError, "missing; the refine stage did not finish")
        updates["regressor_splits"] = updates.pop("splits", {})
        updates["splits"] = r["splits"]
        updates["refine"] = {k: v for k, v in r.items() if k != "splits"}
    if group is not None and (group / "metrics.json").is_file():
        g = read_json_object(group / "metrics.json", PipelineError)
        updates |= {k: g[k] for k in GROUP_METRICS if k in g}
    updates["experiment"] = {k: v for k, v in cfg.to_json().items() if k not in PipelineConfig.STAGES}
    merge_metrics(run, updates)


def plan(data: Path, run: Path, cfg: PipelineConfig, shared: Path, show_progress: bool = True) -> list[Stage]:
    """The stages ``cfg`` needs, in order, with their resolved configs."""
    group = None if cfg.input == "baseline" else shared / group_name(cfg.setting, cfg.object)
    stages = []
    if group is not None:
        _segmenter()  # a Segmented run without the Segmenter's module is refused now, not after the Labeler
        scfg = segmenter_config(cfg)
        if _has_noclass(data):
            lcfg = labeler_config(cfg)
            label = lambda: _label(data, group, lcfg, show_progress)  # noqa: E731
        else:  # no empty-gripper frames to learn "not the object" from: the poses and colour label them
            lcfg = posed_labeler_config(cfg)
            label = lambda: _label_posed(data, group, lcfg)  # noqa: E731
        stages += [
            Stage(
                "label",
                group,
                lcfg.to_json(),
                (),
                ("labeler", "masks", "figures/labeler_*"),
                ("labeler_iou", "cam_iou", "labeler"),
                label,
            ),
            Stage(
                "segment",
                group,
                scfg.to_json(),
                ("label",),
                ("segmenter", "segmented", "figures/segmenter_*"),
                ("segmenter_iou", "segmenter"),
                lambda: _segment(data, group, scfg, show_progress),
            ),
        ]
    if cfg.refine or cfg.rendered_views:
        mcfg = model_config(cfg)
        stages.append(
            Stage(
                "model",
                group,
                mcfg.to_json(),
                ("label", "segment"),  # carved from the Segmenter's masks (ModelConfig.mask_source)
                ("model",),
                ("model",),
                lambda: _build_model(data, group, mcfg),
                {"calibrate": "silhouette_scale"},  # models built before the refiner's scale was calibrated rebuild
            )
        )
    upstream = ("segment",) if group is not None else ()
    views = run / "views" if cfg.rendered_views else None
    if views is not None:
        vcfg = {"count": cfg.rendered_views, "max_deg": cfg.rendered_views_deg, "seed": cfg.seed}
        stages.append(
            Stage("views", run, vcfg, ("model",), ("views",), (), lambda: _render_views(data, group, views, vcfg))
        )
        upstream = (*upstream, "views")
    rcfg = regressor_config(cfg, group, views)
    photos = {"paste_photos": _folder_listing(Path(cfg.paste_backgrounds))} if cfg.paste_backgrounds else {}
    stages += [
        Stage(
            "regress",
            run,
            rcfg.to_json(),
            upstream,
            ("regressor",),
            (),
            lambda: _regress(data, run / "regressor", rcfg, show_progress),
            photos,
        ),
    ]
    if cfg.refine:
        fcfg = refine_config(cfg)
        stages.append(
            Stage(
                "refine",
                run,
                fcfg.to_json(),
                ("regress", "segment", "model"),
                ("refine",),
                (),
                lambda: _refine(data, run, fcfg, show_progress),
            )
        )
    stages.append(
        Stage(
            "evaluate",
            run,
            {"refine": True} if cfg.refine else {},  # unrefined runs keep their stamps
            ("regress", *upstream, *(("refine",) if cfg.refine else ())),
            ("metrics.json",),
            (),
            lambda: _evaluate(run, run / "regressor", group, cfg),
        )
    )
    return stages


def _has_noclass(data: Path) -> bool:
    return any(f.object == NOCLASS for f in Dataset.load(data).frames)


def _folder_listing(folder: Path) -> list:
    if not folder.is_dir():
        raise PipelineError(f"{folder}: no such folder of background photos")
    return sorted([p.name, p.stat().st_size] for p in folder.iterdir() if p.is_file())


# ----------------------------------------------------------------------------- caching


def dataset_stamp(root: Path) -> str:
    """A hash of the dataset's manifests (its identity: frames, labels, splits, camera)."""
    h = hashlib.sha1()
    for name in ("dataset.json", "rounds.json", "frames.csv"):
        p = Path(root) / name
        h.update(name.encode())
        h.update(p.read_bytes() if p.is_file() else b"")
    return h.hexdigest()[:16]


def stage_stamp(stage: Stage, upstream: list[str], data_stamp: str) -> str:
    """A hash of the stage's config (less ``NOT_STAMPED`` and ``UNSTAMPED_DEFAULTS``), ``stamped``, its
    inputs' stamps and the dataset's."""
    later = UNSTAMPED_DEFAULTS.get(stage.name, {})
    config = {
        k: v
        for k, v in stage.config.items()
        if k not in NOT_STAMPED.get(stage.name, ()) and not (k in later and v == later[k])
    }
    doc = {
        "stage": stage.name,
        "version": STAGE_VERSION,
        "config": config,
        "stamped": stage.stamped,
        "inputs": upstream,
        "data": data_stamp,
    }
    return hashlib.sha1(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _record_path(stage: Stage) -> Path:
    return stage.folder / "stages" / f"{stage.name}.json"


def _outputs(stage: Stage) -> list[Path]:
    """The files and folders of ``stage.folder`` that match the stage's output patterns."""
    return [p for pattern in stage.outputs for p in sorted(stage.folder.glob(pattern))]


def _clear(stage: Stage) -> None:
    """Remove a stage's outputs and its keys of ``folder/metrics.json`` (its stamp changed)."""
    for p in _outputs(stage):
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    metrics = stage.folder / "metrics.json"
    if stage.metrics and metrics.is_file():
        m = read_json_object(metrics, PipelineError)
        write_json(metrics, {k: v for k, v in m.items() if k not in stage.metrics})


def run_stage(stage: Stage, stamp: str, rerun: bool = False) -> tuple[str, float]:
    """Run, resume or skip one stage; returns ``(ran | resumed | skipped, seconds)``. ``rerun``: a stage it reads
    ran again with the same stamp (its outputs had been moved away), so its own outputs may be out of date."""
    record_path = _record_path(stage)
    with file_lock(record_path.with_suffix(".lock")):  # grid shards share the Labeler / Segmenter stages: wait
        record = read_json_object(record_path, PipelineError) if record_path.is_file() else None
        if record and record.get("stamp") == stamp and record.get("done") and not rerun:
            return "skipped", 0.0
        resumed = bool(record and record.get("stamp") == stamp and not record.get("done") and not rerun)
        if record is None:  # outputs without a record were not made by a pipeline: never clear them
            found = _outputs(stage)
            if found:
                raise PipelineError(
                    f"{found[0]} was not made by a pipeline (there is no {record_path}); "
                    "move it away or use another run folder"
                )
        if not resumed:
            _clear(stage)
        write_json(record_path, {"stage": stage.name, "stamp": stamp, "done": False, "config": stage.config})
        t0 = time.time()
        stage.run()
        seconds = time.time() - t0
        write_json(
            record_path,
            {"stage": stage.name, "stamp": stamp, "done": True, "seconds": round(seconds, 2), "config": stage.config},
        )
    return ("resumed" if resumed else "ran"), seconds


def run_pipeline(
    data: Path | str,
    run: Path | str,
    cfg: PipelineConfig,
    shared: Path | str | None = None,
    show_progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> PipelineResult:
    """Run the stages of one experiment, skipping those already done; returns what happened and the metrics.

    ``log`` receives one line per stage as it starts and ends.
    """
    data, run = Path(data), Path(run)
    shared = Path(shared) if shared is not None else run / "shared"
    # the dataset and every stage's settings are checked before the run folder is made: a typo makes no folder
    cfg = resolve(Dataset.load(data), cfg)
    stages = plan(data, run, cfg, shared, show_progress)
    try:
        with folder_lock(run):
            return _run_pipeline(data, run, cfg, shared, stages, log)
    except FolderInUse as e:
        raise PipelineError(str(e)) from None


def _run_pipeline(
    data: Path, run: Path, cfg: PipelineConfig, shared: Path, stages: list[Stage], log: Callable[[str], None] | None
) -> PipelineResult:
    resolved = {s.name: s.config for s in stages if s.config}
    write_json(
        run / "config.json",
        {"pipeline": cfg.to_json(), "data": str(data.resolve()), "shared": str(shared.resolve()), "resolved": resolved},
    )
    data_stamp, stamps, report, ran = dataset_stamp(data), {}, [], set()
    for st in stages:
        stamps[st.name] = stamp = stage_stamp(st, [stamps[i] for i in st.inputs], data_stamp)
        if log:
            log(f"{st.name}: {st.folder}")
        status, seconds = run_stage(st, stamp, rerun=bool(ran & set(st.inputs)))
        if status != "skipped":
            ran.add(st.name)
        report.append(
            {
                "name": st.name,
                "status": status,
                "seconds": round(seconds, 2),
                "folder": str(st.folder.resolve()),
                "stamp": stamp,
            }
        )
        if log:
            log(f"{st.name}: {status}" + (f" in {seconds:.0f} s" if status != "skipped" else " (unchanged)"))
        write_json(run / "pipeline.json", {"data": str(data.resolve()), "config": cfg.to_json(), "stages": report})
    metrics = read_json_object(run / "metrics.json", PipelineError)
    return PipelineResult(run, report, metrics, cfg, resolved)


def load_pipeline_config(config_file: Path | str | None = None, **overrides) -> PipelineConfig:
    """A :class:`PipelineConfig` from a TOML / YAML / JSON file (optional), then ``overrides`` (``None``
    values are ignored: a flag that was not given does not override the file). Every stage's table is checked
    here, whether or not the run needs the stage: a :class:`PipelineError` names the file, the table and the
    setting."""
    from mfpose.config import read_config_file

    try:
        d = read_config_file(config_file) if config_file is not None else {}
    except ValueError as e:  # a missing or malformed file: the sentence names it
        raise PipelineError(str(e)) from None
    if overrides.get("input") in ("baseline", "segmented"):  # a flag's input replaces the file's Pasted one
        d.pop("paste_backgrounds", None)
    d = {**d, **{k: v for k, v in overrides.items() if v is not None}}
    where = str(config_file) if config_file else "the pipeline config"
    try:
        cfg = PipelineConfig.from_json(d, where)
    except (TypeError, ValueError) as e:
        raise PipelineError(str(e)) from None
    try:  # each stage's table now, so that the sentence names the file the bad setting is in
        for stage_config in (labeler_config, posed_labeler_config, segmenter_config, model_config, refine_config):
            stage_config(cfg)
        # the shared group's folder only names paths here (a Segmented or Pasted run's); the run's own comes at plan
        regressor_config(cfg, None if cfg.input == "baseline" else Path("shared"))
    except PipelineError as e:
        raise PipelineError(f"{where}: {e}") from None
    return cfg


__all__ = [
    "run_pipeline",
    "load_pipeline_config",
    "PipelineError",
    "PipelineResult",
    "plan",
    "group_name",
    "stage_folder",
    "dataset_stamp",
    "stage_errors",
]
