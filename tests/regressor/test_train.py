import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.config import RegressorConfig
from mfpose.data.dataset import Dataset
from mfpose.regressor.evaluate import evaluate_regressor
from mfpose.regressor.predict import RegressorError, load_checkpoint, select_frames
from mfpose.regressor.train import train_regressor

runner = CliRunner()


def tiny(**kw):
    return RegressorConfig.for_profile("tiny", objects="mug", threads=1, **kw)


def test_train_evaluate_and_metrics_json(tiny_collection, tmp_path):
    run = tmp_path / "run"
    result = runner.invoke(
        app, ["regress", "train", str(tiny_collection.root), str(run), "--profile", "tiny", "--threads", "1"]
    )
    assert result.exit_code == 0, result.output
    m = json.loads((run / "metrics.json").read_text())
    for split in ("train", "test", "test2", "test2_bg"):
        s = m["splits"][split]
        assert {
            "n",
            "position_cm_mean",
            "orientation_deg_mean",
            "position_cm_median",
            "orientation_deg_median",
            "acc_5cm_5deg",
            "acc_10cm_10deg",
            "roll_deg_mean",
            "depth_cm_mean",  # the simulator's camera is known: the error along the line of sight and across it
            "lateral_cm_mean",
        } <= set(s)
        assert (
            s["depth_cm_mean"] <= s["position_cm_mean"] + 1e-9 and s["lateral_cm_mean"] <= s["position_cm_mean"] + 1e-9
        )
        assert m["mean_pose_baseline"][split]["n"] == s["n"]
    assert {"labeler_iou", "cam_iou", "segmenter_iou"} <= set(m)
    n = sum(s["n"] for s in m["splits"].values())
    assert len((run / "predictions.csv").read_text().splitlines()) == n + 1
    assert (run / "plots" / "error_histograms.png").is_file()
    r = runner.invoke(app, ["evaluate", str(run)], terminal_width=200)
    assert r.exit_code == 0 and "along the line of sight" in r.output


def test_resume_gives_the_same_model_as_an_uninterrupted_run(tiny_collection, tmp_path):
    train_regressor(tiny_collection.root, tmp_path / "a", tiny(iterations=20), show_progress=False)
    train_regressor(tiny_collection.root, tmp_path / "b", tiny(iterations=10), show_progress=False)
    train_regressor(tiny_collection.root, tmp_path / "b", tiny(iterations=20), show_progress=False)
    a, b = load_checkpoint(tmp_path / "a" / "checkpoint.pt"), load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert a["step"] == b["step"] == 20
    for k in a["model"]:
        assert torch.allclose(a["model"][k].float(), b["model"][k].float(), atol=1e-6), k
    with pytest.raises(RegressorError, match="other settings"):
        train_regressor(tiny_collection.root, tmp_path / "b", tiny(loss="mse+mse"), show_progress=False)


def test_the_rates_decay_to_their_final_fraction_and_an_interrupted_run_resumes_on_the_schedule(
    tiny_collection, tmp_path, monkeypatch
):
    import mfpose.regressor.train as regressor_train
    from mfpose.training import train_steps

    def rates(run):
        return [g["lr"] for g in load_checkpoint(run / "checkpoint.pt")["optimizer"]["param_groups"]]

    constant, decayed = tiny(iterations=20), tiny(iterations=20, lr_final_fraction=0.1)
    train_regressor(tiny_collection.root, tmp_path / "c", constant, show_progress=False)
    assert rates(tmp_path / "c") == [constant.lr_position, constant.lr_orientation]
    train_regressor(tiny_collection.root, tmp_path / "a", decayed, show_progress=False)
    assert rates(tmp_path / "a") == pytest.approx([0.1 * decayed.lr_position, 0.1 * decayed.lr_orientation])

    with monkeypatch.context() as m:  # stopped after 7 steps, between two checkpoints, then resumed
        m.setattr(regressor_train, "train_steps", lambda *a, **kw: train_steps(*a, **kw, stop_after=7))
        train_regressor(tiny_collection.root, tmp_path / "b", decayed, show_progress=False)
    assert load_checkpoint(tmp_path / "b" / "checkpoint.pt")["step"] == 7
    train_regressor(tiny_collection.root, tmp_path / "b", decayed, show_progress=False)
    a, b = load_checkpoint(tmp_path / "a" / "checkpoint.pt"), load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert rates(tmp_path / "b") == pytest.approx(rates(tmp_path / "a"))
    for k in a["model"]:
        assert torch.allclose(a["model"][k].float(), b["model"][k].float(), atol=1e-6), k


def test_positions_split_holds_out_whole_grid_positions(tiny_collection):
    s = select_frames(Dataset.load(tiny_collection.root), tiny(split="positions"))
    assert s["test"] and not {f.position_index for f in s["test"]} & {f.position_index for f in s["train"]}
    thesis = select_frames(Dataset.load(tiny_collection.root), tiny())
    assert {f.position_index for f in thesis["test"]} & {f.position_index for f in thesis["train"]}  # the leak


def test_vgg16_sibs_train_without_the_cache(tiny_collection, tmp_path):
    cfg = tiny(backbone="vgg16", pretrained=False, feature_cache=False, iterations=3)
    m = evaluate_regressor(train_regressor(tiny_collection.root, tmp_path / "vgg", cfg, show_progress=False))
    assert m["splits"]["test"]["n"] > 0 and np.isfinite(m["splits"]["test"]["position_cm_mean"])


def test_empty_split_and_foreign_checkpoint_fail_clearly(tiny_collection, tmp_path):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(tiny_collection.root, data)
    rows = (data / "frames.csv").read_text().splitlines()
    (data / "frames.csv").write_text("\n".join(r.replace(",test,", ",val,") for r in rows) + "\n")
    result = runner.invoke(app, ["regress", "train", str(data), str(tmp_path / "r"), "--profile", "tiny"])
    assert result.exit_code == 1 and "the test split of 'mug' is empty" in result.output
    run = tmp_path / "foreign"
    run.mkdir()
    torch.save({"state_dict": {}}, run / "checkpoint.pt")
    result = runner.invoke(app, ["evaluate", str(run), "--data", str(tiny_collection.root)])
    assert result.exit_code == 1 and "not an mfpose checkpoint" in result.output


def test_ddp_with_two_cpu_processes(tiny_collection, tmp_path):
    run = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-port",
        "29533",
        "-m",
        "mfpose.cli",
        "regress",
        "train",
        str(tiny_collection.root),
        str(run),
        "--profile",
        "tiny",
        "--threads",
        "1",
        "--iterations",
        "4",
    ]
    env = {"PYTHONPATH": str(Path(__file__).parents[2] / "src"), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 4
    assert json.loads((run / "metrics.json").read_text())["splits"]["test"]["n"] > 0


def test_orientation_crop_is_centred_on_the_object(tiny_collection, tmp_path):
    from mfpose.data.ground_truth import load_gt_mask
    from mfpose.regressor.train import make_cropper

    ds = Dataset.load(tiny_collection.root)
    cropper = make_cropper(ds, tiny(orientation_crop=24))
    frames = [f for f in ds.select("train", ["mug"]) if load_gt_mask(ds.root, f).sum() > 20]
    boxes = cropper.boxes(np.stack([f.pose[:3] for f in frames]), [f.object for f in frames]).numpy()
    for f, (_, x1, y1, x2, y2) in zip(frames, boxes):
        ys, xs = np.nonzero(load_gt_mask(ds.root, f))
        assert x1 < xs.mean() < x2 and y1 < ys.mean() < y2  # the object is inside its window
        assert (x2 - x1) > np.ptp(xs)  # and the window holds all of it across
    run = train_regressor(
        tiny_collection.root,
        tmp_path / "crop",
        tiny(orientation_crop=24, orientation_end="stride8"),
        show_progress=False,
    )
    m = evaluate_regressor(run)
    assert m["regressor"]["orientation_crop"] == 24 and np.isfinite(m["splits"]["test2"]["orientation_deg_mean"])
    # the crop may be centred elsewhere (a refined or the true position): only the orientation changes
    from mfpose.data.images import load_float_images
    from mfpose.regressor.predict import load_regressor, predict_poses

    model, _, norm, cropper = load_regressor(run)
    images = load_float_images([ds.image_path(f) for f in frames], ds.image_size)
    own = predict_poses(model, norm, images, cropper)
    assert np.array_equal(predict_poses(model, norm, images, cropper, crop_positions=own[:, :3]), own)
    moved = predict_poses(model, norm, images, cropper, crop_positions=own[:, :3] + [0.05, 0, 0])
    assert np.array_equal(moved[:, :3], own[:, :3]) and not np.allclose(moved[:, 3:], own[:, 3:])


def test_paste_on_backgrounds_keeps_the_object_and_replaces_the_rest(tiny_collection, tmp_path):
    from mfpose.data.augment import paste_on_backgrounds
    from mfpose.regressor.predict import image_paths
    from mfpose.regressor.train import load_backgrounds, object_masks

    photo = np.zeros((30, 40, 3), np.uint8)
    photo[..., 1] = 200  # a green photo
    import cv2

    cv2.imwrite(str(tmp_path / "green.png"), photo)
    backgrounds = load_backgrounds(tmp_path, (48, 85))
    assert backgrounds[0].shape[1] >= 96 and backgrounds[0].shape[2] == 170  # covers twice the image, aspect kept
    images = torch.zeros(2, 3, 48, 85)
    images[:, 0, 10:20, 30:50] = 0.8  # a red object on black (a segmented image)
    masks = object_masks([], images, tiny(paste_backgrounds=str(tmp_path)))
    pasted = paste_on_backgrounds(images, masks, backgrounds, torch.Generator().manual_seed(0))
    assert torch.equal(pasted[:, :, 10:20, 30:50], images[:, :, 10:20, 30:50])
    outside = masks.expand_as(images) == 0
    assert (
        torch.allclose(pasted[:, 1][outside[:, 1]], torch.tensor(200 / 255))
        and (pasted[:, 0][outside[:, 0]] == 0).all()
    )
    again = paste_on_backgrounds(images, masks, backgrounds, torch.Generator().manual_seed(0))
    assert torch.equal(pasted, again)  # seeded

    ds = Dataset.load(tiny_collection.root)
    frames = ds.select(split="train", objects=["mug"])[:2]
    cfg = tiny(paste_backgrounds=str(tmp_path), segmented_dir=str(tmp_path / "seg"))
    assert image_paths(ds, frames, cfg, training=True) == [tmp_path / "seg" / f.image for f in frames]
    assert image_paths(ds, frames, cfg) == [ds.image_path(f) for f in frames]  # evaluated and run on raw images
    with pytest.raises(RegressorError, match="--paste-masks"):
        object_masks(frames, images, tiny(paste_masks=str(tmp_path / "none")))
    with pytest.raises(RegressorError, match="no photos"):
        load_backgrounds(tmp_path / "seg", (48, 85))


def test_a_tiny_regressor_beats_the_mean_pose(tiny_collection, tmp_path):
    run = train_regressor(tiny_collection.root, tmp_path / "run", tiny(iterations=100), show_progress=False)
    m = evaluate_regressor(run)
    fit, test, mean = m["splits"]["train"], m["splits"]["test"], m["mean_pose_baseline"]
    assert fit["position_cm_mean"] < 0.5 * mean["train"]["position_cm_mean"]
    assert fit["orientation_deg_mean"] < mean["train"]["orientation_deg_mean"]
    assert test["position_cm_mean"] < 0.6 * mean["test"]["position_cm_mean"]  # test poses sit on training positions


@pytest.mark.parametrize("content", ["garbage", "zip of something else", "dict of other keys"])
def test_a_file_that_is_not_a_checkpoint_is_named_in_one_sentence(tmp_path, content):
    import zipfile

    path = tmp_path / "checkpoint.pt"
    if content == "garbage":
        path.write_bytes(b"\x00garbage bytes, not a checkpoint")
    elif content == "zip of something else":
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("notes.txt", "hello")
    else:
        torch.save({"model": {}, "step": 3}, path)
    with pytest.raises(RegressorError) as e:
        load_checkpoint(path)
    assert str(e.value) == f"not an mfpose checkpoint ({path})"


def test_a_checkpoint_of_the_layout_before_the_stage_schema_says_so(tmp_path):
    torch.save({"format": "mfpose-regressor-1", "model": {}, "step": 3, "config": {}}, tmp_path / "checkpoint.pt")
    with pytest.raises(RegressorError, match=r"older mfpose \(mfpose-regressor-1\); run `mfpose regress train`"):
        load_checkpoint(tmp_path / "checkpoint.pt")


def test_a_checkpoint_of_the_older_layout_still_predicts_the_same(tiny_collection, tmp_path):
    from mfpose.regressor.predict import load_regressor

    run = train_regressor(tiny_collection.root, tmp_path / "new", tiny(iterations=4), show_progress=False)
    new = torch.load(run / "checkpoint.pt", weights_only=True)
    old = tmp_path / "old"  # what mfpose wrote before the shared schema (the thesis28 grid's runs)
    old.mkdir()
    torch.save(
        {
            "crop": new["crop"],
            "format": "mfpose-regressor-1",
            "model": new["model"],
            "optimizer": new["optimizer"],
            "step": new["step"],
            "generator": new["rng"],
            "torch_rng": new["torch_rng"],
            "config": json.loads(new["config"]),
            "position_mean": new["position_mean"],
            "position_std": new["position_std"],
        },
        old / "checkpoint.pt",
    )
    images = torch.rand(2, 3, *tiny_collection.image_size)
    from mfpose.regressor.predict import predict_poses

    (m_new, _, norm_new, _), (m_old, cfg, norm_old, _) = load_regressor(run), load_regressor(old)
    assert cfg.iterations == 4 and load_checkpoint(old / "checkpoint.pt")["done"]
    assert np.array_equal(predict_poses(m_new, norm_new, images), predict_poses(m_old, norm_old, images))


def test_view_changes_train_on_moved_copies_with_moved_labels(tiny_collection, tmp_path):
    from mfpose.geometry import pose_compose, rotation_error_deg
    from mfpose.regressor.predict import build_model
    from mfpose.regressor.train import augmented_feature_cache, view_changes

    ds = tiny_collection
    cfg = RegressorConfig.for_profile("tiny", objects="mug", rotate_deg=60.0, pan_tilt_deg=10.0, zoom=0.2, threads=1)
    frames = select_frames(ds, cfg)["train"][:6]
    labels = torch.tensor(Dataset.poses(frames), dtype=torch.float32)
    images = torch.rand(len(frames), 3, *ds.image_size)
    view = view_changes(ds, frames, ds.image_size, cfg)
    torch.manual_seed(0)
    _, _, moved = augmented_feature_cache(
        build_model(cfg), images, labels, 2, torch.Generator().manual_seed(0), view=view
    )
    angles = rotation_error_deg(moved[..., 3:].numpy(), labels[None, :, 3:].numpy())
    assert moved.shape == (2, 6, 7) and 0.5 < angles.max() <= 60.0 + np.hypot(10, 10) + 1e-3  # within range
    assert not np.allclose(angles[0], angles[1])  # each copy its own turn
    A = view[3][None].double()
    depth = np.linalg.norm(pose_compose(A, moved.double())[..., :3], axis=-1)
    ratio = depth / np.linalg.norm(pose_compose(A, labels.double()[None])[..., :3], axis=-1)
    assert 1 / 1.2 - 1e-4 <= ratio.min() < 0.97 and 1.03 < ratio.max() <= 1.2 + 1e-4  # nearer and farther, in range
    assert train_regressor(ds.root, tmp_path / "run", cfg, show_progress=False) == tmp_path / "run"

    from mfpose.data.importers.folder import import_folder

    table = tmp_path / "poses.csv"
    table.write_text("image,x,y,z,qx,qy,qz,qw\n" + "".join(f"{f.image},{','.join(map(str, f.pose))}\n" for f in frames))
    import_folder(ds.root, table, tmp_path / "nocam", object_name="mug")
    with pytest.raises(RegressorError, match="need the dataset's camera model"):
        train_regressor(tmp_path / "nocam", tmp_path / "run2", cfg, show_progress=False)


def test_an_ensemble_trains_every_head_and_predicts_their_mean(tiny_collection, tmp_path):
    from mfpose.regressor.predict import build_model, load_regressor

    cfg = tiny(heads=3, iterations=20)
    run = train_regressor(tiny_collection.root, tmp_path / "heads", cfg, show_progress=False)
    model = load_regressor(run)[0]
    torch.manual_seed(cfg.seed)
    untrained = build_model(cfg)  # the initialisation training started from
    assert len(model.orientation.members) == 3
    for sibling in ("position", "orientation"):
        trained = [m.head[0].weight for m in getattr(model, sibling).members]
        start = [m.head[0].weight for m in getattr(untrained, sibling).members]
        assert all(not torch.allclose(a, b) for a, b in zip(trained, start))  # every head learnt
        assert not torch.allclose(trained[0], trained[1])
    m = evaluate_regressor(run)
    assert m["splits"]["test"]["n"] > 0 and np.isfinite(m["splits"]["test"]["orientation_deg_mean"])
    # the tracker runs it, and exports it with the mean inside the graph
    from mfpose.data.dataset import read_image_checked
    from mfpose.tracker import Tracker
    from mfpose.tracker.export import exported_tracker

    tracker = Tracker.load(run)
    exported = exported_tracker(tracker, tmp_path / "export", tiny_collection.image_size, "torchscript")
    image = read_image_checked(tiny_collection.image_path(tiny_collection.select("test2")[0]))
    assert np.abs(tracker.update(image).raw_pose - exported.update(image).raw_pose).max() < 1e-5
    with pytest.raises(RegressorError, match="vggsibs"):
        train_regressor(tiny_collection.root, tmp_path / "u", tiny(heads=2, architecture="unified"), False)
