import json

import pytest
import torch
from typer.testing import CliRunner

import mfpose.regressor.evaluate
from mfpose.cli import app
from mfpose.experiments import Experiment, parse_shard, shard, thesis_grid
from mfpose.pipeline import PipelineError

torch.set_num_threads(1)
runner = CliRunner()


@pytest.fixture(scope="module")
def three_objects(tmp_path_factory):
    """Like tiny_collection, with all three objects and fewer targets (3 positions x 2 rotations)."""
    from mfpose.config import CollectConfig
    from mfpose.robot import collect_sim

    out = tmp_path_factory.mktemp("sim3") / "tiny3"
    cfg = CollectConfig(objects=["mug", "pitcher", "remote"], image_size=(48, 85), grid="3x2", seed=0)
    return collect_sim(cfg, out, workers=2, show_progress=False)


def test_the_grid_has_the_thesis_28_experiments():
    grid = thesis_grid()
    assert len(grid) == len(set(grid)) == 28
    assert sum(e.input == "segmented" for e in grid) == 14 and sum(e.loss == "mse+mse" for e in grid) == 14
    assert {e.object for e in grid if e.setting == "mol"} == {"mug", "pitcher", "remote", "all"}
    assert {e.object for e in grid if e.setting == "sol"} == {"mug", "pitcher", "remote"}
    assert len({e.run for e in grid}) == 22  # a Baseline's SOL and MOL rows are one run
    assert Experiment("sol", "mug", "segmented", "mse+mse").shared_key() == "sol-mug"
    assert Experiment("mol", "all", "segmented", "mse+mse").shared_key() == "mol"


@pytest.mark.parametrize("n", [1, 2, 3, 5, 28, 40])
def test_shards_partition_the_grid_and_keep_shared_stages_together(n):
    grid = thesis_grid()
    shards = [shard(grid, i, n) for i in range(1, n + 1)]
    assert sorted((e for s in shards for e in s), key=grid.index) == grid  # each experiment exactly once
    assert shards == [shard(grid, i, n) for i in range(1, n + 1)]  # deterministic
    owner = {}
    for i, s in enumerate(shards):
        for e in s:
            assert owner.setdefault(e.shared_key(), i) == i  # no two shards train one model
    if n == 2:
        assert abs(len(shards[0]) - len(shards[1])) <= 4


def test_parse_shard():
    assert parse_shard("2/4") == (2, 4) and parse_shard(None) == (1, 1)
    for bad in ("0/4", "5/4", "two/4", "1"):
        with pytest.raises(PipelineError, match="--shard"):
            parse_shard(bad)


def test_thesis28_tiny_runs_to_28_rows_in_two_shards(three_objects, tmp_path, monkeypatch):
    monkeypatch.setattr(
        mfpose.regressor.evaluate, "_plots", lambda folder, preds: None
    )  # speed: plots are tested elsewhere
    config = tmp_path / "fast.toml"
    config.write_text(
        "[labeler]\niterations = 6\n[segmenter]\niterations = 4\n[regressor]\niterations = 5\nthreads = 1\n"
    )
    out = tmp_path / "grid"
    args = ["experiments", "thesis28", str(three_objects.root), str(out), "--profile", "tiny", "--config", str(config)]
    r = runner.invoke(app, [*args, "--shard", "1/2"])
    assert r.exit_code == 0, r.output
    first = json.loads((out / "experiments.json").read_text())
    assert first["total"] == 28 and 0 < first["done"] < 28
    r = runner.invoke(app, [*args, "--shard", "2/2"])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "experiments.json").read_text())
    assert summary["done"] == 28 and len(summary["experiments"]) == 28
    for row in summary["experiments"]:
        assert row["status"] == "done" and {"train", "val", "test", "test2"} <= set(row["splits"])
        assert row["mean_pose_baseline"]["test"]["n"] == row["splits"]["test"]["n"]
        assert (row["segmenter_iou"] is None) == (row["input"] == "baseline")
    assert sorted(p.name for p in (out / "shared").iterdir()) == ["mol", "sol-mug", "sol-pitcher", "sol-remote"]
    assert len(list((out / "runs").iterdir())) == 22
    r = runner.invoke(app, args)  # everything is done: resumes to nothing
    assert r.exit_code == 0 and "ran in" not in r.output and "28 of 28 experiments finished" in r.output
