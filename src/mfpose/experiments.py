"""Grids of experiments: the thesis' 28 (SPEC §7, thesis §4.2, §4.4), sharded, resumable.

The grid is {Baseline, Segmented} x {MSE+MSE, MSE+QuatDif} x {MOL: mug, pitcher, remote, all;
SOL: mug, pitcher, remote} (plus Pasted, segment-and-paste, on request). For MOL the Labeler and
Segmenter learn every object and the Regressor one object or all. Each experiment is a
:func:`~mfpose.pipeline.run_pipeline` run under ``OUT/runs/`` with its shared stages in
``OUT/shared/`` (one Labeler + Segmenter per SOL object, one for MOL). A Baseline never reads a
Labeler or Segmenter, so its SOL and MOL rows of an object are one run (same data, config and seed).

``--shard i/n`` (1 <= i <= n) runs a deterministic share: experiments that share stages (a
Labeler/Segmenter group, or one Baseline run) always land in the same shard, so no two shards train
the same model; shares are balanced by the number of models to train. Every shard rewrites
``OUT/experiments.json`` from what is on disk, so the last one to finish leaves the whole table.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from mfpose.config import PipelineConfig
from mfpose.data.schema import SPLITS
from mfpose.io import read_json_object, write_json
from mfpose.pipeline import PipelineError, run_pipeline
from mfpose.runs import group_name

OBJECTS = ("mug", "pitcher", "remote")
LOSSES = ("mse+mse", "mse+quatdif")
SUMMARY_METRICS = ("n", "position_cm_mean", "orientation_deg_mean", "position_cm_median", "orientation_deg_median")


@dataclass(frozen=True)
class Experiment:
    """One row of a grid; ``run`` is its pipeline run folder under ``OUT`` (shared by equal experiments)."""

    setting: str  # sol | mol: the Labeler and Segmenter's classes
    object: str  # the Regressor's object, or "all"
    input: str  # baseline | segmented | pasted
    loss: str

    @property
    def name(self) -> str:
        return f"{self.setting}-{self.object}-{self.input}-{self.loss}"

    @property
    def run(self) -> str:
        if self.input == "baseline":  # no Labeler or Segmenter: SOL and MOL are the same run
            return f"runs/baseline-{self.object}-{self.loss}"
        return f"runs/{self.name}"

    def config(self, base: PipelineConfig) -> PipelineConfig:
        """``base`` (profile, seed, stage settings, the photos to paste on) set to this experiment."""
        if self.input == "pasted" and not base.paste_backgrounds:
            raise PipelineError(f"{self.name}: a Pasted experiment needs --paste-backgrounds DIR")
        setting = "mol" if self.input == "baseline" else self.setting
        paste = base.paste_backgrounds if self.input == "pasted" else None
        refine = base.refine and self.input != "baseline" and self.object != "all"  # refinement is per object
        return PipelineConfig.from_json(
            {
                **base.to_json(),
                "setting": setting,
                "object": self.object,
                "input": self.input,
                "loss": self.loss,
                "paste_backgrounds": paste,
                "refine": refine,
            }
        )

    def shared_key(self) -> str:
        """Experiments with the same key share trained models."""
        if self.input == "baseline":
            return self.run
        return group_name(self.setting, self.object)


def thesis_grid(
    objects: Sequence[str] = OBJECTS, inputs: Sequence[str] = ("baseline", "segmented"), losses: Sequence[str] = LOSSES
) -> list[Experiment]:
    """The thesis' grid (28 experiments for three objects and two inputs), MOL first."""
    out = []
    for setting, objs in (("mol", [*objects, "all"]), ("sol", list(objects))):
        for obj in objs:
            for inp in inputs:
                out += [Experiment(setting, obj, inp, loss) for loss in losses]
    return out


def parse_shard(text: str | None) -> tuple[int, int]:
    """``"2/4"`` -> ``(2, 4)``; ``None`` -> ``(1, 1)``."""
    if text is None:
        return 1, 1
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise PipelineError(f"--shard {text!r} must be i/n, e.g. 1/4") from None
    if not 1 <= i <= n:
        raise PipelineError(f"--shard {text!r}: i must be between 1 and n")
    return i, n


def shard(experiments: Sequence[Experiment], i: int, n: int) -> list[Experiment]:
    """The experiments of shard ``i`` of ``n`` (1-based), in grid order.

    Units of experiments sharing models go whole to the least loaded shard, largest first (ties:
    lowest shard, then unit name), where a unit's load is the models it trains: one Regressor per
    distinct run plus the Labeler and Segmenter of a group.
    """
    units: dict[str, list[Experiment]] = {}
    for e in experiments:
        units.setdefault(e.shared_key(), []).append(e)
    cost = {k: len({e.run for e in v}) + (0 if v[0].input == "baseline" else 2) for k, v in units.items()}
    load, owner = [0] * n, {}
    for key in sorted(units, key=lambda k: (-cost[k], k)):
        j = min(range(n), key=lambda s: (load[s], s))
        owner[key] = j
        load[j] += cost[key]
    return [e for e in experiments if owner[e.shared_key()] == i - 1]


def run_experiments(
    data: Path | str,
    out: Path | str,
    experiments: Sequence[Experiment],
    base: PipelineConfig,
    shard_of: tuple[int, int] = (1, 1),
    grid: str = "custom",
    show_progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Run this shard's experiments (each resumes or skips what is done) and write ``OUT/experiments.json``."""
    data, out = Path(data), Path(out)
    mine = shard(experiments, *shard_of)
    done_runs = set()
    for k, e in enumerate(mine, 1):
        if log:
            log(f"[{k}/{len(mine)}] {e.name} -> {out / e.run}")
        if e.run in done_runs:
            continue
        run_pipeline(data, out / e.run, e.config(base), shared=out / "shared", show_progress=show_progress, log=log)
        done_runs.add(e.run)
        write_summary(data, out, experiments, base, grid)  # `mfpose report OUT` works while the grid runs
    return write_summary(data, out, experiments, base, grid)


def write_summary(data: Path, out: Path, experiments: Sequence[Experiment], base: PipelineConfig, grid: str) -> dict:
    """``OUT/experiments.json``: one row per experiment with its headline metrics (``done`` or ``pending``)."""
    rows = [experiment_row(out, e) for e in experiments]
    summary = {
        "grid": grid,
        "data": str(Path(data).resolve()),
        "config": base.to_json(),
        "done": sum(r["status"] == "done" for r in rows),
        "total": len(rows),
        "experiments": rows,
    }
    write_json(Path(out) / "experiments.json", summary)
    return summary


def experiment_row(out: Path, e: Experiment) -> dict:
    row = {
        "name": e.name,
        "setting": e.setting,
        "object": e.object,
        "input": e.input,
        "loss": e.loss,
        "run": e.run,
        "group": None if e.input == "baseline" else f"shared/{e.shared_key()}",
        "status": "pending",
    }
    run = Path(out) / e.run
    record = run / "stages" / "evaluate.json"
    if not record.is_file() or not read_json_object(record, PipelineError).get("done"):
        return row
    m = read_json_object(run / "metrics.json", PipelineError)
    pick = lambda d: {s: {k: d[s][k] for k in SUMMARY_METRICS if k in d[s]} for s in SPLITS if s in d}  # noqa: E731
    refined = isinstance(m.get("regressor_splits"), dict)  # splits: refined; the Regressor's own stay comparable
    row.update(
        status="done",
        splits=pick(m["regressor_splits"] if refined else m.get("splits", {})),
        **({"refined_splits": pick(m["splits"])} if refined else {}),
        mean_pose_baseline=pick(m.get("mean_pose_baseline", {})),
        labeler_iou=m.get("labeler_iou"),
        cam_iou=m.get("cam_iou"),
        segmenter_iou=m.get("segmenter_iou"),
    )
    return row


__all__ = ["Experiment", "thesis_grid", "shard", "parse_shard", "run_experiments", "write_summary", "OBJECTS", "LOSSES"]
