import json
import shutil
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

import mfpose
import mfpose.regressor.train
from mfpose.cli import app
from mfpose.config import PipelineConfig, read_config_file
from mfpose.pipeline import PipelineError, load_pipeline_config, plan, run_pipeline

torch.set_num_threads(1)
runner = CliRunner()
STAGES = ["label", "segment", "regress", "evaluate"]
BENCHMARK_CONFIGS = sorted((Path(__file__).parents[1] / "benchmarks").glob("*.toml"))
assert BENCHMARK_CONFIGS, "benchmarks/*.toml not found"  # an empty parametrisation would skip, not fail


def tiny(**kw) -> PipelineConfig:
    return PipelineConfig(**{"profile": "tiny", "object": "mug", "regressor": {"threads": 1}, **kw})


def statuses(result) -> dict:
    return {s["name"]: s["status"] for s in result.stages}


@pytest.fixture(scope="module")
def first_run(tiny_collection, tmp_path_factory):
    run = tmp_path_factory.mktemp("pipeline") / "run"
    return run, run_pipeline(tiny_collection.root, run, tiny(), show_progress=False)


def test_a_second_run_skips_every_stage(tiny_collection, first_run):
    run, first = first_run
    assert statuses(first) == dict.fromkeys(STAGES, "ran")
    m = json.loads((run / "metrics.json").read_text())
    assert {"test", "test2"} <= set(m["splits"]) and m["mean_pose_baseline"]["test"]["n"] == m["splits"]["test"]["n"]
    assert m["segmenter_iou"] is not None and 0 <= m["labeler_iou"] <= 1
    assert m["experiment"]["input"] == "segmented"
    saved = json.loads((run / "config.json").read_text())
    assert saved["pipeline"]["object"] == "mug" and {"label", "segment", "regress"} <= set(saved["resolved"])
    assert saved["resolved"]["regress"]["input"] == "segmented"
    assert (run / "shared" / "sol-mug" / "masks").is_dir() and (run / "shared" / "sol-mug" / "segmented").is_dir()

    # again, from the saved config through the command line: nothing to do, the same numbers
    r = runner.invoke(
        app, ["pipeline", "run", str(tiny_collection.root), str(run), "--config", str(run / "config.json")]
    )
    assert r.exit_code == 0, r.output
    assert all(f"{s}: skipped" in r.output for s in STAGES), r.output
    assert json.loads((run / "metrics.json").read_text())["splits"] == m["splits"]


def test_an_interrupted_run_resumes_to_the_same_metrics(tiny_collection, first_run, tmp_path, monkeypatch):
    run, first = first_run
    save = mfpose.regressor.train._save_checkpoint

    def save_then_stop(path, model, opt, scheduler, step, *a):
        save(path, model, opt, scheduler, step, *a)
        if step == 10:
            raise KeyboardInterrupt  # as if killed after the first checkpoint of the regress stage

    other = tmp_path / "interrupted"
    with monkeypatch.context() as m:
        m.setattr(mfpose.regressor.train, "_save_checkpoint", save_then_stop)
        with pytest.raises(KeyboardInterrupt):
            run_pipeline(tiny_collection.root, other, tiny(), show_progress=False)
    assert (other / "regressor" / "checkpoint.pt").is_file() and not (other / "metrics.json").exists()
    resumed = run_pipeline(tiny_collection.root, other, tiny(), show_progress=False)
    assert statuses(resumed) == {"label": "skipped", "segment": "skipped", "regress": "resumed", "evaluate": "ran"}
    a, b = first.metrics["splits"], resumed.metrics["splits"]
    for split in a:
        for k in ("position_cm_mean", "orientation_deg_mean"):
            assert b[split][k] == pytest.approx(a[split][k], rel=1e-4, abs=1e-4), (split, k)


def test_a_changed_stage_reruns_it_and_the_stages_after_it(tiny_collection, first_run, tmp_path):
    run, _ = first_run
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)  # stamps hold no paths: a moved run is still up to date
    assert statuses(run_pipeline(tiny_collection.root, copy, tiny(), show_progress=False)) == dict.fromkeys(
        STAGES, "skipped"
    )
    r = run_pipeline(tiny_collection.root, copy, tiny(regressor={"threads": 1, "iterations": 12}), show_progress=False)
    assert statuses(r) == {"label": "skipped", "segment": "skipped", "regress": "ran", "evaluate": "ran"}
    r = run_pipeline(
        tiny_collection.root,
        copy,
        tiny(regressor={"threads": 1, "iterations": 12}, segmenter={"seed": 1}),
        show_progress=False,
    )
    assert statuses(r) == {"label": "skipped", "segment": "ran", "regress": "ran", "evaluate": "ran"}


def test_a_stage_whose_outputs_were_moved_away_reruns_and_so_do_the_stages_after_it(
    tiny_collection, first_run, tmp_path
):
    run, _ = first_run
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    (copy / "metrics.json").write_text(json.dumps({"splits": {}}))  # what the evaluate stage would write again
    shutil.rmtree(copy / "regressor")  # moved away, as the error for outputs without a record says
    (copy / "stages" / "regress.json").unlink()
    r = run_pipeline(tiny_collection.root, copy, tiny(), show_progress=False)
    assert statuses(r) == {"label": "skipped", "segment": "skipped", "regress": "ran", "evaluate": "ran"}
    assert json.loads((copy / "metrics.json").read_text())["splits"].keys() >= {"test", "test2"}


def test_config_file_and_flags(tiny_collection, tmp_path):
    toml = tmp_path / "exp.toml"
    toml.write_text(
        'profile = "tiny"\nobject = "remote"\ninput = "baseline"\nloss = "mse+quatdif"\n\n'
        "[regressor]\niterations = 4\nthreads = 1\n"
    )
    run = tmp_path / "run"
    r = runner.invoke(
        app, ["pipeline", "run", str(tiny_collection.root), str(run), "--config", str(toml), "--loss", "mse+mse"]
    )
    assert r.exit_code == 0, r.output
    assert "regress: ran" in r.output and "label" not in r.output  # the Baseline has no Labeler or Segmenter
    saved = json.loads((run / "config.json").read_text())
    assert saved["pipeline"]["loss"] == "mse+mse" and saved["resolved"]["regress"]["iterations"] == 4
    assert saved["resolved"]["regress"]["objects"] == "remote"

    yaml = tmp_path / "bad.yaml"
    yaml.write_text("profile: tiny\nobject: mug\nregressor:\n  iteration: 4\n")
    r = runner.invoke(app, ["pipeline", "run", str(tiny_collection.root), str(tmp_path / "r2"), "--config", str(yaml)])
    assert r.exit_code == 1 and "regressor has no setting 'iteration'" in r.output and str(yaml) in r.output
    assert not (tmp_path / "r2").exists()  # refused before the run folder was made
    toml.write_text('profile = "tiny"\n\n[refiner]\ncrop = 0\n')  # a stage the Baseline never runs is checked too
    with pytest.raises(PipelineError, match=r"exp.toml: \[refiner\] refine setting crop = 0: it must be at least 1"):
        load_pipeline_config(toml, input="baseline")
    r = runner.invoke(app, ["pipeline", "run", str(tmp_path / "nothing"), str(tmp_path / "r4"), "--profile", "tiny"])
    assert r.exit_code == 1 and "no such dataset folder" in r.output and not (tmp_path / "r4").exists()
    toml.write_text('profil = "tiny"\n')
    with pytest.raises(PipelineError, match="unknown setting 'profil'"):
        load_pipeline_config(toml)
    with pytest.raises(PipelineError, match="--object"):
        run_pipeline(tiny_collection.root, tmp_path / "r3", PipelineConfig(profile="tiny"), show_progress=False)


def test_the_baseline_loads_and_plans_without_the_segmenters_module(tiny_collection, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "mfpose.segmenter", None)  # as if it could not be imported
    cfg = load_pipeline_config(None, profile="tiny", input="baseline", object="mug")  # every table checked, still
    assert [s.name for s in plan(tiny_collection.root, tmp_path / "r", cfg, tmp_path / "shared")] == [
        "regress",
        "evaluate",
    ]
    with pytest.raises(PipelineError, match="the Segmenter cannot be imported"):
        plan(tiny_collection.root, tmp_path / "r", PipelineConfig(profile="tiny", object="mug"), tmp_path / "shared")


def test_a_stage_never_clears_outputs_no_pipeline_made(tiny_collection, tmp_path):
    run = tmp_path / "run"
    mine = run / "regressor" / "checkpoint.pt"  # e.g. a Regressor trained by hand, put where the stage writes
    mine.parent.mkdir(parents=True)
    mine.write_text("mine")
    with pytest.raises(PipelineError, match=r"regressor was not made by a pipeline .*stages/regress.json"):
        run_pipeline(tiny_collection.root, run, tiny(input="baseline"), show_progress=False)
    assert mine.read_text() == "mine"


@pytest.mark.parametrize("toml", BENCHMARK_CONFIGS, ids=lambda p: p.name)
def test_every_shipped_benchmark_config_resolves_into_valid_stage_configs(tiny_collection, tmp_path, toml):
    """The configs RESULTS' commands run: a misspelt setting or value would only show an hour into a run."""
    cfg = load_pipeline_config(toml, object="mug", refine=True)
    stages = plan(tiny_collection.root, tmp_path / "run", cfg, tmp_path / "shared", show_progress=False)
    assert {"label", "segment", "model", "regress", "refine", "evaluate"} <= {s.name for s in stages}
    regress = next(s for s in stages if s.name == "regress").config
    assert all(regress[k] == v for k, v in read_config_file(toml).get("regressor", {}).items())


def test_paste_backgrounds_trains_on_pasted_objects_and_runs_on_raw_images(tiny_collection, first_run, tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    for name in ("opencv_fruits.jpg", "skimage_grass.jpg"):
        shutil.copy(Path(mfpose.__file__).parent / "data/sim/assets/backgrounds/room" / name, photos)
    run = tmp_path / "run"
    # through load_pipeline_config, as `pipeline run --input pasted --paste-backgrounds DIR` goes
    pasted = load_pipeline_config(None, **{**tiny().to_json(), "input": "pasted", "paste_backgrounds": str(photos)})
    r = run_pipeline(tiny_collection.root, run, pasted, shared=first_run[0] / "shared", show_progress=False)
    assert statuses(r) == {"label": "skipped", "segment": "skipped", "regress": "ran", "evaluate": "ran"}  # shared
    cfg = json.loads((run / "regressor" / "config.json").read_text())
    assert (
        cfg["input"] == "raw"
        and cfg["paste_backgrounds"] == str(photos)
        and cfg["paste_masks"].endswith("sol-mug/masks")
    )
    assert json.loads((run / "metrics.json").read_text())["experiment"]["input"] == "pasted"
    from mfpose.tracker import Tracker

    tracker = Tracker.load(run)  # runs on raw images; the shared Segmenter's mask is its presence signal
    assert tracker.presence_signal == "mask" and not tracker.segment_input
    assert Tracker.load(run, segment=False).presence_signal == "classifier"


def test_the_tracker_of_a_pipeline_run_finds_its_shared_segmenter_and_labeler(tiny_collection, first_run):
    from mfpose.data.dataset import read_image_checked
    from mfpose.pipeline import stage_folder
    from mfpose.tracker import Tracker

    run = first_run[0]
    assert stage_folder(run) == run / "shared" / "sol-mug"
    tracker = Tracker.load(run)  # the Regressor learned segmented images: it needs the shared Segmenter
    assert tracker.presence_signal == "mask"
    frame = tiny_collection.select("test2", ["mug"])[0]
    est = tracker.update(read_image_checked(tiny_collection.image_path(frame), tiny_collection.image_size))
    assert est.pose.shape == (7,) and est.mask is not None


def test_refine_adds_the_model_and_refinement_stages_and_keeps_the_regressors_poses(
    tiny_collection, first_run, tmp_path
):
    import csv

    from mfpose.data.dataset import read_image_checked
    from mfpose.tracker import Tracker

    run = tmp_path / "refined"
    shared = first_run[0] / "shared"
    refined = tiny(refine=True, refiner={"prior_deg": 15.0, "mask_threshold": 0.3})
    result = run_pipeline(tiny_collection.root, run, refined, shared=shared, show_progress=False)
    assert statuses(result) == {
        "label": "skipped",  # the shared Labeler and Segmenter of the first run
        "segment": "skipped",
        "model": "ran",
        "regress": "ran",
        "refine": "ran",
        "evaluate": "ran",
    }
    m = json.loads((run / "metrics.json").read_text())
    assert set(m["splits"]) == set(m["regressor_splits"]) - {"train"}  # training frames are not refined
    assert all(m["splits"][s]["n"] == m["regressor_splits"][s]["n"] for s in m["splits"])
    assert m["model"]["views"] >= 3 and m["refine"]["lost"]["test2"]["noclass_n"] > 0
    rows = list(csv.DictReader((run / "refine" / "predictions.csv").open()))
    assert len(rows) == sum(m["splits"][s]["n"] for s in m["splits"])
    assert any(r["regressor_x"] != r["refined_x"] for r in rows)  # refinement moved poses
    assert {r["members_deg"] for r in rows} == {""}  # one member: no vote
    assert list((run / "refine" / "overlays").glob("test2_*.jpg"))
    assert statuses(run_pipeline(tiny_collection.root, run, refined, shared=shared, show_progress=False)) == {
        s: "skipped" for s in ("label", "segment", "model", "regress", "refine", "evaluate")
    }

    out = tmp_path / "track" / "poses.csv"
    r = runner.invoke(
        app,
        ["track", str(run), f"{tiny_collection.root}:test2", "--out", str(out), "--refine", "--max-frames", "4"],
    )
    assert r.exit_code == 0, r.output
    header = out.read_text().splitlines()[0].split(",")
    assert "refine_ms" in header
    summary = json.loads(out.with_name("poses.summary.json").read_text())
    assert set(summary["accuracy"]) == {"filtered", "raw", "regressor"}  # raw: refined; regressor: its own

    tracker = Tracker.load(run, refine=True)
    assert tracker.refiner.cfg.prior_deg == 15.0  # tracking refines as the run's evaluation did
    assert tracker.segment_net.object_threshold == 0.3
    frame = tiny_collection.select("test2", ["mug"])[0]
    est = tracker.update(read_image_checked(tiny_collection.image_path(frame), tiny_collection.image_size))
    assert "refine" in est.latency_ms and 0 <= est.refined_iou <= 1 and "refine" in est.signals
    assert est.regressor_pose is not None and est.raw_pose.shape == (7,)


def test_a_refine_stage_stamped_before_mask_threshold_stays_up_to_date_while_it_is_unset(tmp_path):
    from mfpose.pipeline import Stage, stage_stamp

    stage = lambda config: Stage("refine", tmp_path, config, (), (), (), lambda: None)  # noqa: E731
    before = {"prior_deg": 10.0, "mask_start": True}
    assert stage_stamp(stage({**before, "mask_threshold": None}), [], "d") == stage_stamp(stage(before), [], "d")
    assert stage_stamp(stage({**before, "mask_threshold": 0.2}), [], "d") != stage_stamp(stage(before), [], "d")


def test_a_segment_stage_stamped_before_copy_paste_stays_up_to_date_without_it(tmp_path):
    from mfpose.pipeline import Stage, stage_stamp

    stage = lambda config: Stage("segment", tmp_path, config, (), (), (), lambda: None)  # noqa: E731
    before = {"iterations": 300, "occluders": 0}
    assert stage_stamp(stage({**before, "paste_objects": 0.0}), [], "d") == stage_stamp(stage(before), [], "d")
    assert stage_stamp(stage({**before, "paste_objects": 0.5}), [], "d") != stage_stamp(stage(before), [], "d")


def test_refine_needs_the_segmenter():
    with pytest.raises(ValueError, match="--refine"):
        tiny(refine=True, input="baseline")


def test_rendered_views_train_the_regressor_on_renders_of_the_model(tiny_collection, first_run, tmp_path):
    from mfpose.data.dataset import Dataset

    run, shared = tmp_path / "views", first_run[0] / "shared"
    result = run_pipeline(tiny_collection.root, run, tiny(rendered_views=6), shared=shared, show_progress=False)
    names = [s["name"] for s in result.stages]
    assert names.index("model") < names.index("views") < names.index("regress")
    assert statuses(result)["views"] == "ran" and statuses(result)["label"] == "skipped"
    views = Dataset.load(run / "views")
    assert len(views.select("train", ["mug"])) == 6 and {f.environment for f in views.frames} == {"rendered"}
    assert json.loads((run / "regressor" / "config.json").read_text())["rendered_views"] == str(run / "views")
    again = run_pipeline(tiny_collection.root, run, tiny(rendered_views=6), shared=shared, show_progress=False)
    assert set(statuses(again).values()) == {"skipped"}
    more = run_pipeline(tiny_collection.root, run, tiny(rendered_views=8), shared=shared, show_progress=False)
    assert statuses(more)["views"] == "ran" and statuses(more)["regress"] == "ran"  # the views are the input
    assert len(Dataset.load(run / "views").frames) == 8
    with pytest.raises(ValueError, match="--rendered-views"):
        tiny(rendered_views=4, input="baseline")


def test_ensemble_regressors_through_the_pipeline_and_stamps_that_survive_the_new_fields(
    tiny_collection, first_run, tmp_path
):
    from mfpose.pipeline import Stage, stage_stamp
    from mfpose.regressor.predict import load_regressor

    run, _ = first_run
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    r = run_pipeline(tiny_collection.root, copy, tiny(regressor={"threads": 1, "heads": 2}), show_progress=False)
    assert statuses(r) == {"label": "skipped", "segment": "skipped", "regress": "ran", "evaluate": "ran"}
    model = load_regressor(copy / "regressor")[0]
    assert len(model.position.members) == len(model.orientation.members) == 2
    assert r.metrics["splits"]["test"]["n"] > 0
    # a run stamped before `heads` existed is up to date at heads = 1, and not at heads = 2
    stage = lambda config: Stage("regress", copy, config, (), (), (), lambda: None)  # noqa: E731
    before = {"iterations": 10, "seed": 0}
    assert stage_stamp(stage({**before, "heads": 1}), [], "d") == stage_stamp(stage(before), [], "d")
    assert stage_stamp(stage({**before, "heads": 2}), [], "d") != stage_stamp(stage(before), [], "d")
    assert stage_stamp(stage({**before, "members": 1}), [], "d") == stage_stamp(stage(before), [], "d")
    # members trained apart, merged in the regress stage
    members = tmp_path / "members"
    shutil.copytree(run, members)
    r = run_pipeline(tiny_collection.root, members, tiny(regressor={"threads": 1, "members": 2}), show_progress=False)
    assert statuses(r)["regress"] == "ran" and (members / "regressor" / "members" / "1" / "metrics.json").is_file()
    assert len(load_regressor(members / "regressor")[0].orientation.members) == 2
    assert r.metrics["splits"]["test"]["n"] > 0


@pytest.mark.parametrize("val_with_spin, kept", [(9.2, False), (7.0, True), (6.5, True)])
def test_the_spin_search_is_kept_only_where_it_costs_val_nothing(tmp_path, monkeypatch, val_with_spin, kept):
    """The refine stage measures val with and without ``spin_deg`` (val 7.0 without), refines every other split with
    the settings that do no worse, keeps val as those settings tracked it, records the choice, and tracking the run
    reads the settings it used."""
    import mfpose.tracker.evaluate as evaluate
    from mfpose.config import RefineConfig
    from mfpose.pipeline import _refine
    from mfpose.tracker.tracker import run_refine_config

    seen = []

    def fake(data, run, cfg, only=None, skip=(), out=None, overlays=0, show_progress=True):
        seen.append((cfg.spin_deg, only, tuple(skip)))
        deg = val_with_spin if cfg.spin_deg else 7.0
        splits = {
            s: {"orientation_deg_mean": deg} for s in ("val", "test") if (only is None or s in only) and s not in skip
        }
        return {s: evaluate.TrackedSplit({"splits": {s: m}}, [], [1.0]) for s, m in splits.items()}

    monkeypatch.setattr(evaluate, "track_splits", fake)
    _refine(tmp_path / "data", tmp_path, RefineConfig(spin_deg=45.0, prior_deg=20.0), show_progress=False)
    used = 45.0 if kept else 0.0
    assert seen == [(45.0, ("val",), ()), (0.0, ("val",), ()), (used, None, ("val",))]  # val tracked twice, not thrice
    m = json.loads((tmp_path / "refine" / "metrics.json").read_text())
    assert m["spin_search"] == {"val_deg": {"with": val_with_spin, "without": 7.0}, "kept": kept}
    assert m["splits"]["val"]["orientation_deg_mean"] == (val_with_spin if kept else 7.0)  # the kept settings' val
    assert set(m["splits"]) == {"val", "test"}
    tracked = run_refine_config(tmp_path)
    assert (tracked.spin_deg, tracked.prior_deg) == (used, 20.0)
    seen.clear()
    _refine(tmp_path / "data", tmp_path, RefineConfig(), show_progress=False)  # no search: no val pass
    assert seen == [(0.0, None, ())] and "spin_search" not in json.loads(
        (tmp_path / "refine" / "metrics.json").read_text()
    )
