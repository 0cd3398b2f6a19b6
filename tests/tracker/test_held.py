"""The object held in the gripper: one grasp from many frames' poses and the robot's kinematics."""

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.data.dataset import Dataset
from mfpose.data.schema import DatasetError
from mfpose.geometry import (
    pose_compose,
    pose_inverse,
    position_error_cm,
    quat_average,
    quat_multiply,
    random_quaternions,
    rotation_error_deg,
    rotvec_to_quat,
)
from mfpose.tracker.held import (
    DOUBTFUL_SPREAD_DEG,
    HeldObject,
    evaluate_held,
    grasp_from_label,
    held_poses,
    label_from_grasp,
    measures_grasp,
    robust_grasp,
)
from mfpose.tracker.track import summary_path

ORIGIN = np.array([0.55, -0.05, 0.25, *rotvec_to_quat([0.2, -0.1, 0.4])])
GRASP = np.array([0.01, -0.02, 0.06, *rotvec_to_quat([0.3, 1.1, -0.2])])


def _gripper_poses(rng, n):
    return np.concatenate([rng.uniform([0.3, -0.3, 0.2], [0.7, 0.3, 0.6], (n, 3)), random_quaternions(n, rng)], 1)


def _turned(pose, rng, deg, axis=None):
    """``pose`` turned by ``deg`` about ``axis`` of its own frame (default a random one)."""
    axis = rng.normal(size=3) if axis is None else np.asarray(axis, float)
    turn = rotvec_to_quat(np.radians(deg) * axis / np.linalg.norm(axis))
    return np.concatenate([pose[:3], quat_multiply(pose[3:], turn)])


def test_label_and_grasp_are_inverse_and_sign_invariant(rng):
    for ee, grasp in zip(_gripper_poses(rng, 20), _gripper_poses(rng, 20)):
        label = label_from_grasp(ee, grasp, ORIGIN)
        back = grasp_from_label(label, ee, ORIGIN)
        assert position_error_cm(back[:3], grasp[:3]) < 1e-6 and rotation_error_deg(back[3:], grasp[3:]) < 1e-5
        flipped = np.concatenate([label[:3], -label[3:]])  # q and -q: the same turn
        assert rotation_error_deg(grasp_from_label(flipped, ee, ORIGIN)[3:], grasp[3:]) < 1e-5


def test_frames_off_by_a_wrong_turn_do_not_move_the_grasp(rng):
    """70 % of the frames near the truth (1 deg, 3 mm), 30 % turned about the object's z axis by 60-120 deg (a mug's
    handle it cannot see)."""
    ee = _gripper_poses(rng, 100)
    labels = []
    for i, e in enumerate(ee):
        label = label_from_grasp(e, GRASP, ORIGIN)
        label = (
            _turned(label, rng, rng.uniform(60, 120), [0, 0, 1])
            if i % 10 < 3
            else _turned(label, rng, rng.uniform(0, 1))
        )
        labels.append(label + np.r_[rng.normal(0, 0.003, 3) * (i % 10 >= 3), np.zeros(4)])
    measured = np.stack([grasp_from_label(p, e, ORIGIN) for p, e in zip(labels, ee)])
    grasp = robust_grasp(np.stack(labels), ee, ORIGIN)
    assert rotation_error_deg(grasp[3:], GRASP[3:]) < 0.5 and position_error_cm(grasp[:3], GRASP[:3]) < 0.5
    assert rotation_error_deg(quat_average(measured[:, 3:]), GRASP[3:]) > 5  # a plain mean is dragged away
    held = held_poses(np.stack(labels), ee, ORIGIN, ["r1"] * len(ee))
    true = np.stack([label_from_grasp(e, GRASP, ORIGIN) for e in ee])
    per_frame = rotation_error_deg(np.stack(labels)[:, 3:], true[:, 3:])
    assert rotation_error_deg(held[20:, 3:], true[20:, 3:]).max() < 2 < per_frame[20:].mean() / 10


def test_frames_turned_wrong_at_the_right_place_do_not_move_the_held_positions(rng):
    """Every frame at the right position, turned by up to 3 deg, and 40 % of them by 60-120 deg about the mug's
    axis: the held positions stay where the frames saw the object. The grasps the frames imply scatter (each
    turn times the lever from the robot's base to the object) and their median follows the wrong ones."""
    ee = _gripper_poses(rng, 40)
    true = [_turned(label_from_grasp(e, GRASP, ORIGIN), rng, rng.uniform(0, 3)) for e in ee]
    labels = np.stack(
        [_turned(t, rng, rng.uniform(60, 120), [0, 0, 1]) if i % 5 < 2 else t for i, t in enumerate(true)]
    )
    grasp = robust_grasp(labels, ee, ORIGIN)
    held = np.stack([label_from_grasp(e, grasp, ORIGIN) for e in ee])
    assert position_error_cm(held[:, :3], labels[:, :3]).max() < 0.1
    own = np.stack([grasp_from_label(p, e, ORIGIN) for p, e in zip(labels, ee)])
    naive = np.concatenate([np.median(own[:, :3], axis=0), grasp[3:]])
    off = position_error_cm(np.stack([label_from_grasp(e, naive, ORIGIN)[:3] for e in ee]), labels[:, :3])
    assert off.mean() > 1
    with pytest.raises(ValueError, match="must be"):
        robust_grasp(labels[:, :3], ee, ORIGIN)


def test_a_depth_bias_along_each_line_of_sight_is_triangulated_away(rng):
    """Every frame puts the object 3 cm too far along its line of sight (a silhouette read too small) and 3 mm off
    across it: the median grasp keeps the bias, the grasp triangulated with the camera's place does not, and with
    every frame exact both are exact."""
    camera = np.array([1.3, 0.1, 0.6, 0, 0, 0, 1.0])
    ee = _gripper_poses(rng, 60)
    true = np.stack([label_from_grasp(e, GRASP, ORIGIN) for e in ee])
    seen = []
    for label in true:
        at = pose_compose(ORIGIN, label)  # the object in the robot's frame
        ray = (at[:3] - camera[:3]) / np.linalg.norm(at[:3] - camera[:3])
        across = rng.normal(0, 0.003, 3)
        at[:3] += 0.03 * ray + across - (across @ ray) * ray
        seen.append(pose_compose(pose_inverse(ORIGIN), at))
    seen = np.stack(seen)
    for labels, median_off in ((true, (0, 1e-4)), (seen, (2.0, 4.0))):
        median = robust_grasp(labels, ee, ORIGIN)
        triangulated = robust_grasp(labels, ee, ORIGIN, camera=camera)
        assert median_off[0] <= position_error_cm(median[:3], GRASP[:3]) <= median_off[1]
        assert position_error_cm(triangulated[:3], GRASP[:3]) < 0.3
        assert np.allclose(median[3:], triangulated[3:])  # the turn is the same either way
    held = HeldObject(ORIGIN, camera=camera)
    for label, e in zip(seen, ee):
        held.add(label, e)
    assert position_error_cm(held.grasp[:3], GRASP[:3]) < 0.3
    with pytest.raises(ValueError, match="must be poses"):
        HeldObject(ORIGIN, camera=camera[:3])


def test_held_poses_are_causal_per_round_and_skip_lost_frames(rng):
    ee = _gripper_poses(rng, 12)
    labels = np.stack([_turned(label_from_grasp(e, GRASP, ORIGIN), rng, 3) for e in ee])
    rounds = ["r1"] * 6 + ["r2"] * 6
    held = held_poses(labels, ee, ORIGIN, rounds)
    assert np.allclose(held[0], labels[0]) and np.allclose(held[6], labels[6])  # each round from its own frame
    later = labels.copy()
    later[4] = _turned(later[4], rng, 170)
    changed = held_poses(later, ee, ORIGIN, rounds)
    assert np.allclose(changed[:4], held[:4]) and np.allclose(changed[6:], held[6:])  # no look ahead or across
    used = np.ones(12, bool)
    used[4] = False  # lost: it measures nothing, yet gets the held pose
    assert np.allclose(held_poses(later, ee, ORIGIN, rounds, used)[5], held_poses(labels, ee, ORIGIN, rounds, used)[5])
    first_lost = held_poses(labels, ee, ORIGIN, rounds, np.r_[False, np.ones(11, bool)])
    assert np.allclose(first_lost[0], labels[0])  # no measurement yet: its own pose
    slipped = _turned(GRASP, rng, 40)  # the grasp the first frames saw, before the object slipped in the hand
    h = HeldObject(ORIGIN, window=3)
    for i, e in enumerate(ee[:6]):
        h.add(label_from_grasp(e, slipped if i < 3 else GRASP, ORIGIN), e)
    assert rotation_error_deg(h.grasp[3:], GRASP[3:]) < 1e-4  # only the last three count
    h = HeldObject(ORIGIN)
    assert h.pose(ee[0]) is None
    h.add(labels[0], ee[0])
    h.reset()
    assert h.pose(ee[0]) is None
    with pytest.raises(ValueError, match="must agree"):
        held_poses(labels, ee[:3], ORIGIN, rounds)


def _write_predictions(path, frames, poses, lost=None, members=None):
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        pose = [f"refined_{c}" for c in ("x", "y", "z", "qx", "qy", "qz", "qw")]
        w.writerow(["frame_id", "split", "object", *pose, "lost", "members_deg"])
        for i, (f, p) in enumerate(zip(frames, poses)):
            spread = "" if members is None or not np.isfinite(members[i]) else f"{members[i]:.4f}"
            w.writerow([f.frame_id, f.split, f.object, *p, int(lost is not None and lost[i]), spread])


def test_frames_whose_members_disagree_do_not_measure_the_grasp(tiny_collection, tmp_path, rng):
    """Every third frame (not a round's first) turned 12 deg about the mug's axis (inside the inliers' 20 deg):
    where its Regressor's members disagree (15 deg apart) it measures nothing and the held turn is the others';
    where they agree, or there are no members (inf), it pulls the turn with the rest."""
    assert measures_grasp(False, float("inf")) and measures_grasp(False, 3.0)
    assert not measures_grasp(False, DOUBTFUL_SPREAD_DEG + 1) and not measures_grasp(True, 0.0)
    frames = tiny_collection.select(("train",), ["mug"])
    firsts = {f.frame_id for f in frames if f is next(g for g in frames if g.round == f.round)}
    turned = [i % 3 == 0 and f.frame_id not in firsts for i, f in enumerate(frames)]  # a round starts measured
    poses = [_turned(f.pose, rng, 12, [0, 0, 1]) if t else f.pose for f, t in zip(frames, turned)]
    held = {}
    for name, spread in (("doubtful", 15.0), ("agreeing", 2.0), ("no members", float("inf"))):
        members = [spread if t else 1.0 for t in turned]
        _write_predictions(tmp_path / f"{name}.csv", frames, poses, members=members)
        held[name] = evaluate_held(tiny_collection, tmp_path / f"{name}.csv")["train"]["orientation_deg_mean"]
    assert held["doubtful"] < 0.1 < 1 < held["agreeing"] == held["no members"]


def test_a_split_evaluated_held_beats_its_frames_on_the_collections_own_kinematics(tiny_collection, tmp_path, rng):
    """The tiny collection's labels come from its E and D: each round's frames, every fourth turned by 90-150 deg
    about the mug's axis and the rest by up to 5 deg, are held to the one grasp they agree on."""
    ds = tiny_collection
    frames = ds.select(("train", "test2"), ["mug"])  # several frames a round
    noisy = [
        _turned(f.pose, rng, rng.uniform(90, 150), [0, 0, 1]) if i % 4 == 1 else _turned(f.pose, rng, rng.uniform(0, 5))
        for i, f in enumerate(frames)
    ]
    _write_predictions(tmp_path / "predictions.csv", frames, noisy)
    held = evaluate_held(ds, tmp_path / "predictions.csv")
    assert set(held) == {"train", "test2"}
    for split, m in held.items():
        own = [rotation_error_deg(p[3:], f.pose[3:]) for f, p in zip(frames, noisy) if f.split == split]
        assert m["n"] == len(own) and m["orientation_deg_mean"] < np.mean(own) / 2
    imported = Dataset.load(ds.root)
    imported.info["source"] = "bop"  # its frames.csv repeats the labels as gripper poses: held would be the truth
    with pytest.raises(DatasetError, match="no gripper poses of a robot"):
        evaluate_held(imported, tmp_path / "predictions.csv")


def test_cli_track_held_equals_the_offline_held_poses_of_its_own_raw_track(tiny_run, tiny_collection, tmp_path):
    """Online (``mfpose track --held``) and offline (:func:`held_poses`, what ``evaluate --held`` uses) agree."""
    runner = CliRunner()
    args = ["track", str(tiny_run), f"{tiny_collection.root}:test2", "--threads", "1"]
    r = runner.invoke(app, [*args, "--out", str(tmp_path / "held.csv"), "--held"])
    assert r.exit_code == 0, r.output
    s = json.loads(summary_path(tmp_path / "held.csv").read_text())
    assert s["filter"] == "held" and set(s["accuracy"]) == {"held", "raw"}
    assert runner.invoke(app, [*args, "--out", str(tmp_path / "raw.csv")]).exit_code == 0
    by_id = {f.frame_id: f for f in tiny_collection.frames}
    cols = ("x", "y", "z", "qx", "qy", "qz", "qw")
    raw, held = ([r for r in csv.DictReader((tmp_path / n).open())] for n in ("raw.csv", "held.csv"))
    frames = [by_id[r["name"]] for r in raw]
    assert {f.object for f in frames} == {"mug", "noclass"} and [r["lost"] for r in raw] == [r["lost"] for r in held]
    expected = held_poses(
        np.array([[float(r[c]) for c in cols] for r in raw]),
        np.stack([f.ee_pose for f in frames]),
        tiny_collection.origin_pose("mug"),
        [(f.object, f.round) for f in frames],
        np.array([r["lost"] == "0" for r in raw]),
        camera=tiny_collection.camera_to_robot,
    )
    got = np.array([[float(r[c]) for c in cols] for r in held])
    assert position_error_cm(got[:, :3], expected[:, :3]).max() < 1e-3
    assert rotation_error_deg(got[:, 3:], expected[:, 3:]).max() < 1e-2
    filtered = runner.invoke(app, [*args, "--out", str(tmp_path / "f.csv"), "--held", "--filter", "cv"])
    assert filtered.exit_code == 1 and "no --filter" in filtered.output
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "a.png").write_bytes(tiny_collection.image_path(tiny_collection.frames[0]).read_bytes())
    folder = runner.invoke(app, ["track", str(tiny_run), str(photos), "--out", str(tmp_path / "x.csv"), "--held"])
    assert folder.exit_code == 1 and "--held needs the gripper's pose with every frame" in folder.output


def test_cli_evaluate_held_adds_the_held_errors_to_the_runs_metrics(tiny_run, copy_run):
    run = copy_run(tiny_run, "run")
    r = CliRunner().invoke(app, ["evaluate", str(run), "--held"])
    assert r.exit_code == 0, r.output
    assert "Held in the gripper (regressor poses" in r.output
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["held"]["poses"] == "regressor" and set(metrics["held"]["splits"]) <= set(metrics["splits"])
    assert all(metrics["held"]["splits"][s]["n"] == metrics["splits"][s]["n"] for s in metrics["held"]["splits"])


def test_cli_track_held_on_a_live_robot_equals_the_same_frames_from_the_dataset(
    tiny_run, tiny_collection, tmp_path, monkeypatch
):
    """``mfpose track RUN robot --robot DRIVER --held``: a robot whose camera shows the test2 frames of the mug and
    whose gripper is where the dataset says, frame by frame, gives the poses the dataset split gives; the robot is
    read once per frame and closed; a robot with a dataset SOURCE, or a live camera without one, is refused."""
    import mfpose.robot
    from mfpose.data.dataset import read_image_checked
    from mfpose.robot import RobotError
    from mfpose.robot.interface import Capture

    frames = tiny_collection.select(("test2",), ["mug"])
    seen = {"reads": 0, "closed": 0}

    class Replay:  # the robot's own camera: the dataset's images, then it gives up
        def __init__(self):
            self.i = -1

        def grab(self):
            self.i += 1
            if self.i == len(frames):
                raise RobotError("the replay has no more frames")
            return Capture(read_image_checked(tiny_collection.image_path(frames[self.i]), None), float(self.i))

        def close(self):
            pass

    class Arm:
        def __init__(self, config, **options):
            self.camera = Replay()

        def ee_pose(self):
            seen["reads"] += 1
            return frames[self.camera.i].ee_pose

        def close(self):
            seen["closed"] += 1

    monkeypatch.setattr(mfpose.robot, "load_driver", lambda spec, what="--robot": Arm)
    runner = CliRunner()
    base = ["track", str(tiny_run), "--threads", "1", "--held"]
    live = runner.invoke(app, [*base, "robot", "--robot", "my.arm:Arm", "--out", str(tmp_path / "live.csv")])
    assert live.exit_code == 0, live.output
    assert seen == {"reads": len(frames), "closed": 1}
    split = [*base, f"{tiny_collection.root}:test2", "--objects", "mug", "--out", str(tmp_path / "split.csv")]
    assert runner.invoke(app, split).exit_code == 0
    cols = ("x", "y", "z", "qx", "qy", "qz", "qw")
    got, expected = (
        np.array([[float(r[c]) for c in cols] for r in csv.DictReader((tmp_path / n).open())])
        for n in ("live.csv", "split.csv")
    )
    assert got.shape == expected.shape == (len(frames), 7) and np.abs(got - expected).max() < 1e-6
    both = runner.invoke(app, [*split[:-1], str(tmp_path / "x.csv"), "--robot", "my.arm:Arm"])
    assert both.exit_code == 1 and "give a camera as SOURCE" in both.output
    camera_only = runner.invoke(app, [*base, "robot", "--out", str(tmp_path / "y.csv")])
    assert camera_only.exit_code == 1 and "give --robot" in camera_only.output
