import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.config import RegressorConfig
from mfpose.data.images import load_float_images
from mfpose.regressor.merge import merge_regressors
from mfpose.regressor.predict import RegressorError, image_paths, input_size, load_regressor, predict_poses
from mfpose.regressor.train import train_regressor

runner = CliRunner()


def tiny(**kw):
    return RegressorConfig.for_profile("tiny", objects="mug", threads=1, **{"iterations": 15, **kw})


@pytest.fixture(scope="module")
def members(tiny_collection, tmp_path_factory):
    """Two runs trained apart: other seeds and other training frames (so other position means), and a
    third with two heads of its own."""
    root = tmp_path_factory.mktemp("members")
    runs = {
        "a": tiny(seed=0),
        "b": tiny(seed=1, split="positions"),
        "heads": tiny(seed=2, heads=2),
    }
    return {k: train_regressor(tiny_collection.root, root / k, cfg, show_progress=False) for k, cfg in runs.items()}


def _predict(run, ds, splits=("test", "test2")):
    model, cfg, norm, cropper = load_regressor(run)
    frames = ds.select(splits, ["mug"])
    images = load_float_images(image_paths(ds, frames, cfg), ds.image_size, input_size(ds, cfg))
    return predict_poses(model, norm, images, cropper, [f.object for f in frames])


def test_the_merged_model_predicts_its_members_mean_pose(tiny_collection, members, tmp_path):
    a, b = _predict(members["a"], tiny_collection), _predict(members["b"], tiny_collection)
    assert not np.allclose(load_regressor(members["a"])[2][0], load_regressor(members["b"])[2][0])  # other means
    merged = merge_regressors([members["a"], members["b"]], tmp_path / "ab")
    both = _predict(merged, tiny_collection)
    assert np.abs(both[:, :3] - (a[:, :3] + b[:, :3]) / 2).max() < 1e-5  # each member's standardisation folded
    sign = np.where((a[:, 3:] * b[:, 3:]).sum(1, keepdims=True) < 0, -1.0, 1.0)
    q = a[:, 3:] + sign * b[:, 3:]
    assert np.abs(both[:, 3:] - q / np.linalg.norm(q, axis=1, keepdims=True)).max() < 1e-5
    assert json.loads((merged / "config.json").read_text())["merged_from"] == [str(members["a"]), str(members["b"])]


def test_merge_takes_every_head_of_an_ensemble_and_the_tracker_runs_it(tiny_collection, members, tmp_path):
    from mfpose.data.dataset import read_image_checked
    from mfpose.tracker import Tracker

    out = tmp_path / "m"
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        line = ["regress", "merge", str(out), str(members["a"]), str(members["heads"]), "--threads", "1"]
        result = runner.invoke(app, line)
        assert result.exit_code == 0, result.output
        assert torch.get_num_threads() == 1  # the evaluation ran on the threads asked for
    finally:
        torch.set_num_threads(before)
    model = load_regressor(out)[0]
    assert len(model.position.members) == len(model.orientation.members) == 3
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["splits"]["test2"]["n"] > 0
    frame = tiny_collection.select("test2", ["mug"])[0]
    image = read_image_checked(tiny_collection.image_path(frame))
    pose = Tracker.load(out, data=tiny_collection.root).update(image).raw_pose
    assert np.abs(pose - _predict(out, tiny_collection, ("test2",))[0]).max() < 1e-4


def test_runs_that_cannot_share_one_model_are_refused_by_name(tiny_collection, members, tmp_path):
    cropped = train_regressor(tiny_collection.root, tmp_path / "crop", tiny(orientation_crop=16), show_progress=False)
    with pytest.raises(RegressorError, match=f"{cropped}: its orientation_crop is 16"):
        merge_regressors([members["a"], cropped], tmp_path / "x")
    with pytest.raises(RegressorError, match="two or more"):
        merge_regressors([members["a"]], tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_merge_never_overwrites_a_regressor_and_training_never_resumes_a_merged_one(tiny_collection, members, tmp_path):
    out = tmp_path / "out"
    merge_regressors([members["a"], members["b"]], out)
    before = (out / "checkpoint.pt").read_bytes()
    result = runner.invoke(app, ["regress", "merge", str(out), str(members["a"]), str(members["heads"])])
    assert result.exit_code != 0 and "already holds a Regressor" in result.output
    assert "Traceback" not in result.output
    assert (out / "checkpoint.pt").read_bytes() == before
    torch.load(out / "checkpoint.pt", weights_only=True)  # still a checkpoint
    with pytest.raises(RegressorError, match="merged by `mfpose regress merge`"):  # its settings, but not resumable
        train_regressor(tiny_collection.root, out, tiny(heads=2), show_progress=False)


def test_members_are_their_seeds_runs_merged_and_grow_or_resume_without_retraining(tiny_collection, members, tmp_path):
    run = train_regressor(tiny_collection.root, tmp_path / "m2", tiny(members=2), show_progress=False)
    first = run / "members" / "0"
    assert json.loads((run / "members" / "1" / "config.json").read_text())["seed"] == 1
    assert (first / "metrics.json").is_file() and (run / "members" / "1" / "metrics.json").is_file()
    # member 0 is the seed-0 run itself, and the run predicts what merging its members gives
    assert np.abs(_predict(first, tiny_collection) - _predict(members["a"], tiny_collection)).max() < 1e-6
    again = merge_regressors([first, run / "members" / "1"], tmp_path / "by_hand")
    assert np.abs(_predict(run, tiny_collection) - _predict(again, tiny_collection)).max() < 1e-6
    before = {p: p.stat().st_mtime_ns for p in run.rglob("checkpoint.pt")}
    train_regressor(tiny_collection.root, run, tiny(members=2), show_progress=False)
    assert {p: p.stat().st_mtime_ns for p in run.rglob("checkpoint.pt")} == before
    with pytest.raises(RegressorError, match="other settings"):
        train_regressor(tiny_collection.root, run, tiny(members=2, seed=5), show_progress=False)
    with pytest.raises(RegressorError, match="other settings"):  # a single run never becomes a merged one
        train_regressor(tiny_collection.root, members["a"], tiny(members=2), show_progress=False)
    # a third member joins: the first two are kept, and the run is their merge again
    train_regressor(tiny_collection.root, run, tiny(members=3), show_progress=False)
    assert all(p.stat().st_mtime_ns == t for p, t in before.items() if "members" in p.parts)
    assert len(load_regressor(run)[0].orientation.members) == 3
    # more iterations train the members on, and the run is merged again from them
    poses = _predict(run, tiny_collection)
    train_regressor(tiny_collection.root, run, tiny(members=3, iterations=20), show_progress=False)
    assert json.loads((run / "config.json").read_text())["iterations"] == 20
    assert torch.load(first / "checkpoint.pt", weights_only=True)["step"] == 20
    assert not np.allclose(_predict(run, tiny_collection), poses)
