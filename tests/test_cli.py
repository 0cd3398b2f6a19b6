"""The command line: options build the config their profile declares, bad values get one sentence, a run
folder has one writer at a time, an unwritable output is named before any work."""

import subprocess
import sys
import time
import typing

import pytest
from typer.testing import CliRunner

from mfpose import cli
from mfpose.cli import app
from mfpose.config import PROFILES, CollectConfig, LabelerConfig, PipelineConfig, RegressorConfig, SegmenterConfig

runner = CliRunner(env={"COLUMNS": "240"})  # one line per message, for the asserts


def _captured(monkeypatch, module: str, function: str) -> list:
    """Replace ``module.function(..., cfg)`` by one that records ``cfg`` and stops the command."""
    import importlib

    seen = []

    def record(*args, **kwargs):
        seen.append(next(a for a in (*args, *kwargs.values()) if hasattr(a, "to_json")))
        raise ValueError("captured")

    monkeypatch.setattr(importlib.import_module(module), function, record)
    return seen


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize(
    "command, module, function, cls",
    [
        (["label", "train"], "mfpose.labeler.classifier", "train_labeler", LabelerConfig),
        (["segment", "train"], "mfpose.segmenter", "train_segmenter", SegmenterConfig),
        (["regress", "train"], "mfpose.regressor.train", "train_regressor", RegressorConfig),
    ],
)
def test_a_command_without_options_trains_exactly_its_profile(
    tmp_path, monkeypatch, profile, command, module, function, cls
):
    seen = _captured(monkeypatch, module, function)
    r = runner.invoke(app, [*command, str(tmp_path / "data"), str(tmp_path / "run"), "--profile", profile])
    assert "captured" in r.output, r.output
    assert seen[0].to_json() == cls.for_profile(profile).to_json()


def test_the_thesis_profile_trains_vgg16_from_the_cli(tmp_path, monkeypatch):
    seen = _captured(monkeypatch, "mfpose.regressor.train", "train_regressor")
    runner.invoke(app, ["regress", "train", str(tmp_path), str(tmp_path / "run"), "--profile", "thesis"])
    assert seen[0].backbone == "vgg16" and seen[0].iterations == 15000


def test_regress_train_options_reach_the_config(tmp_path, monkeypatch):
    seen = _captured(monkeypatch, "mfpose.regressor.train", "train_regressor")
    line = ["--augment-copies", "7", "--heads", "3", "--members", "2", "--allocentric", "--orientation-crop", "64"]
    line += ["--lr-final-fraction", "0.1", "--crop-jitter", "0.25"]
    runner.invoke(app, ["regress", "train", str(tmp_path), str(tmp_path / "run"), "--profile", "cpu", *line])
    cfg = seen[0]
    assert (cfg.augment_copies, cfg.heads, cfg.members, cfg.allocentric, cfg.orientation_crop) == (7, 3, 2, True, 64)
    assert (cfg.lr_final_fraction, cfg.crop_jitter) == (0.1, 0.25)
    assert cfg.iterations == RegressorConfig.for_profile("cpu").iterations  # the rest is the profile's


def test_segment_train_options_reach_the_config(tmp_path, monkeypatch):
    seen = _captured(monkeypatch, "mfpose.segmenter", "train_segmenter")
    line = ["--paste-objects", "0.5", "--occluders", "2", "--camera-effects", "0.25", "--class-weights", "balanced"]
    runner.invoke(app, ["segment", "train", str(tmp_path), str(tmp_path / "run"), "--profile", "cpu", *line])
    cfg = seen[0]
    assert (cfg.paste_objects, cfg.occluders, cfg.camera_effects, cfg.class_weights) == (0.5, 2, 0.25, "balanced")
    assert cfg.iterations == SegmenterConfig.for_profile("cpu").iterations


def test_collect_and_pipeline_without_options_use_the_config_defaults(tmp_path, monkeypatch):
    seen = _captured(monkeypatch, "mfpose.robot", "collect_sim")
    runner.invoke(app, ["collect", "sim", str(tmp_path / "ds")])
    assert seen[0].to_json() == CollectConfig().to_json()
    seen = _captured(monkeypatch, "mfpose.pipeline", "run_pipeline")
    runner.invoke(app, ["pipeline", "run", str(tmp_path / "ds"), str(tmp_path / "run")])
    assert seen[0].to_json() == PipelineConfig().to_json()


BAD_VALUES = [  # (command line, what the sentence names)
    ("collect sim {t}/c --rotation-range -10", "rotation_range_deg"),
    ("collect sim {t}/c --objects ,", "--objects"),
    ("collect sim {t}/c --hz -1", "hz"),
    ("collect sim {t}/c --noise-d-mm -5", "noise_d_mm"),
    ("collect sim {t}/c --workers -1", "--workers"),
    ("collect sim {t}/c --image-size 0x5", "--image-size"),
    ("label train {t}/d {t}/r --iterations 0", "iterations"),
    ("label train {t}/d {t}/r --threads 0", "--threads"),
    ("label train {t}/d {t}/r --setting both", "--setting"),
    ("segment train {t}/d {t}/r --iterations 0", "iterations"),
    ("segment train {t}/d {t}/r --paste-objects 1.5", "paste_objects"),
    ("segment run {t}/d {t}/r --threads -1", "--threads"),
    ("regress train {t}/d {t}/r --image-scale 0", "image_scale"),
    ("regress train {t}/d {t}/r --orientation-crop -5", "orientation_crop"),
    ("regress train {t}/d {t}/r --crop-extent 0", "crop_extent"),
    ("regress train {t}/d {t}/r --loss l1", "--loss"),
    ("regress train {t}/d {t}/r --augment-copies 0", "--augment-copies"),
    ("regress train {t}/d {t}/r --members 0", "--members"),
    ("regress train {t}/d {t}/r --threads 0", "--threads"),
    ("track {t}/r {t}/d --out {t}/o.csv --max-frames -1", "--max-frames"),
    ("track {t}/r {t}/d --out {t}/o.csv --lost-threshold -1", "--lost-threshold"),
    ("track {t}/r {t}/d --out {t}/o.csv --runtime bogus", "--runtime"),
    ("track {t}/r {t}/d --out {t}/o.csv --gate abc", "--gate"),
    ("track {t}/r {t}/d --out {t}/o.csv --gate 5", "--gate"),
    ("bench --repeats 0", "--repeats"),
    ("bench --matmul-size 0", "--matmul-size"),
    ("bench --configs warp", "warp"),
    ("pipeline run {t}/d {t}/r --config {t}/missing.toml", "missing.toml"),
    ("pipeline run {t}/d {t}/r --config {t}/bad.toml", "bad.toml"),
    ("pipeline run {t}/d {t}/r --profile huge", "--profile"),
]


@pytest.mark.parametrize("line, named", BAD_VALUES)
def test_a_bad_value_gets_one_sentence_and_no_work(tmp_path, line, named):
    (tmp_path / "bad.toml").write_text("[[[ not toml")
    r = runner.invoke(app, line.format(t=tmp_path).split())
    assert r.exit_code in (1, 2), r.output
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), r.exception
    assert named in r.output and ("error:" in r.output or "Invalid value" in r.output), r.output
    assert not (tmp_path / "c").exists() and not (tmp_path / "r").exists()  # refused before anything was written


def test_a_second_writer_of_a_run_is_refused_naming_the_first(tmp_path, tiny_collection):
    run = tmp_path / "run"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from mfpose.io import folder_lock\n"
            f"with folder_lock({str(run)!r}):\n print('held', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        for line in (
            ["regress", "train", str(tmp_path), str(run), "--profile", "tiny"],
            ["evaluate", str(run)],
            ["label", "train", str(tmp_path), str(run)],
            ["segment", "run", str(tmp_path), str(run)],
            # the pipeline checks its dataset and settings before it takes the folder: a real one here
            ["pipeline", "run", str(tiny_collection.root), str(run), "--profile", "tiny", "--object", "mug"],
        ):
            r = runner.invoke(app, line)
            assert r.exit_code == 1, r.output
            assert f"being written by another mfpose process (pid {holder.pid}" in r.output, r.output
    finally:
        holder.kill()
        holder.wait()
    time.sleep(0.05)
    from mfpose.io import folder_lock

    with folder_lock(run):  # the lock died with its holder (no stale lock after kill -9)
        pass


@pytest.mark.parametrize(
    "line",
    [
        "data show {d} --out {f}/sheet.png",
        "regress train {d} {f}/run --profile tiny",
        "collect sim {f}/ds --objects mug --grid 1x1",
        "report {f}/run",
    ],
)
def test_an_unwritable_output_is_one_sentence_naming_it(tiny_collection, tmp_path, monkeypatch, capsys, line):
    blocker = tmp_path / "a_file"  # a file where a folder should be: fails for root too, unlike chmod
    blocker.write_text("")
    monkeypatch.setattr(sys, "argv", ["mfpose", *line.format(d=tiny_collection.root, f=blocker).split()])
    with pytest.raises(SystemExit) as e:
        cli.main()
    out = capsys.readouterr()
    assert e.value.code not in (0, None)
    assert "error:" in out.err and str(blocker) in out.err and "Traceback" not in out.err, out.err


def test_the_cli_choices_are_the_runtime_modules_own():
    from mfpose.tracker.export import FORMATS
    from mfpose.tracker.filters import FILTERS
    from mfpose.tracker.tracker import SIZE_MISMATCH

    hints = typing.get_type_hints(cli.track_cmd)
    assert typing.get_args(hints["filter_name"]) == FILTERS
    assert typing.get_args(hints["runtime"]) == ("torch", *FORMATS)
    assert typing.get_args(hints["on_size_mismatch"]) == SIZE_MISMATCH
    assert typing.get_args(typing.get_type_hints(cli.export_cmd)["format"]) == FORMATS


def test_track_resizes_frames_of_another_size_or_refuses_them(tiny_run, tiny_collection, tmp_path):
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    for i, f in enumerate(tiny_collection.select("test2", ["mug"])[:2]):
        cv2.imwrite(str(frames / f"{i}.png"), cv2.resize(cv2.imread(str(tiny_collection.image_path(f))), (170, 96)))
    line = ["track", str(tiny_run), str(frames), "--out", str(tmp_path / "poses.csv"), "--threads", "1"]
    r = runner.invoke(app, [*line, "--on-size-mismatch", "refuse"])
    assert r.exit_code == 1 and "96x170 but this run was trained on 48x85" in r.output, r.output
    r = runner.invoke(app, line)
    assert r.exit_code == 0 and "resizing them to 48x85" in r.output and "2 frames tracked" in r.output, r.output


def test_the_demo_refines_the_segmented_run_and_prints_it_held_too(tiny_collection, tmp_path, monkeypatch):
    """``mfpose demo`` end to end on the tiny collection (its own takes minutes): Baseline, Segmented, Segmented +
    refined and the refined poses held in the gripper, each in the headline; the held errors kept in the run."""
    import json
    import shutil

    from mfpose.data.dataset import Dataset

    def copy_tiny(cfg, out, **kwargs):
        shutil.copytree(tiny_collection.root, out)
        return Dataset.load(out)

    monkeypatch.setattr("mfpose.robot.collect_sim", copy_tiny)
    out = tmp_path / "demo"
    result = runner.invoke(app, ["demo", "--out", str(out), "--profile", "tiny"])
    assert result.exit_code == 0, result.output
    headline = result.output.split("Mean errors next to the mean-pose baseline")[1]
    rows = {line.split("│")[1].strip(): line for line in headline.splitlines() if line.count("│") == 6}
    names = [n for n in rows if n and not n.startswith("experiment")]
    assert [n.split(" (")[0] for n in names] == [
        "Baseline",
        "Segmented",
        "Segmented + refined",
        "Segmented + refined, held in the gripper",
        "mean-pose baseline",
    ]
    metrics = json.loads((out / "runs" / "sol-mug-segmented-mse+quatdif" / "metrics.json").read_text())
    assert {"test", "test2"} <= set(metrics["held"]["splits"]) and metrics["held"]["poses"] == "refined"
    held_test = f"{metrics['held']['splits']['test']['position_cm_mean']:.2f}"
    assert held_test in rows[names[3]] and (out / "report.html").is_file()
