import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mfpose.config import CollectConfig
from mfpose.data.dataset import Dataset
from mfpose.data.ground_truth import load_gt_mask, read_truth
from mfpose.data.sim import CollectionError, SimRobot
from mfpose.data.sim.scene import GRASPS
from mfpose.data.validate import validate_dataset
from mfpose.robot import RobotError, collect_sim
from mfpose.robot.protocol import grid_targets, plan_rounds


def _T(pose):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(pose[3:]).as_matrix()
    m[:3, 3] = pose[:3]
    return m


def test_labels_from_E_and_D_equal_the_simulators_truth(tiny_collection):
    """Recompute every label from frames.csv (E), rounds.json (D) and dataset.json (O) with plain matrices."""
    root = tiny_collection.root
    info = json.loads((root / "dataset.json").read_text())
    D = {
        (r["object"], r["round"]): np.array(r["D"])
        for r in json.loads((root / "rounds.json").read_text())["rounds"]
        if r["D"]
    }
    truth = read_truth(root)
    frames = [f for f in Dataset.load(root).frames if f.object != "noclass"]
    assert len(frames) > 50 and len(truth) == len(frames)
    for f in frames:
        O = _T(np.array(info["objects"][f.object]["origin_pose"]))
        label = np.linalg.inv(O) @ _T(f.ee_pose) @ np.linalg.inv(_T(D[(f.object, f.round)])) @ O
        true = _T(truth[f.frame_id])
        assert np.linalg.norm(label[:3, 3] - true[:3, 3]) < 1e-3  # 1 mm
        angle = np.degrees(Rotation.from_matrix(label[:3, :3].T @ true[:3, :3]).magnitude())
        assert angle < 0.1
        assert np.allclose(_T(f.pose), label, atol=1e-6)  # the label written is that one


def test_rounds_splits_and_environments(tiny_collection):
    ds = tiny_collection
    assert {(r.object, r.round) for r in ds.rounds} == {
        (p.object, p.round) for p in plan_rounds(["mug", "remote"], lambda o: list(GRASPS[o]))
    }
    for r in ds.rounds:
        assert r.reached + r.ik_failures == r.targets == 12
        frames = [f for f in ds.frames if (f.object, f.round) == (r.object, r.round)]
        assert len(frames) == r.reached
    envs = {s: {f.environment for f in ds.select(s)} for s in ("train", "val", "test", "test2", "test2_bg")}
    assert envs["train"] == envs["test"] == {"wall"} and envs["test2"] == envs["test2_bg"] == {"room"}
    assert {f.object for f in ds.select("test2")} == {"mug", "remote", "noclass"}
    assert "noclass" not in {f.object for f in ds.select("test2_bg")}
    grasps = {(r.object, r.round): r.grasp for r in ds.rounds}
    assert grasps[("mug", 4)] == grasps[("mug", 1)] != grasps[("mug", 3)] != grasps[("mug", 2)]
    assert len({tuple(np.round(r.D, 6)) for r in ds.rounds if r.object == "mug"}) == 3  # a D per grasp


def test_camera_model_projects_the_object_onto_its_mask(tiny_collection):
    from mfpose.data.contact_sheet import label_in_camera
    from mfpose.geometry import project_points

    ds = tiny_collection
    hits = []
    for f in ds.select(objects=["mug", "remote"]):
        mask = load_gt_mask(ds.root, f)
        if mask.sum() < 5:
            continue
        u, v = project_points(label_in_camera(ds, f)[:3], ds.K)
        ys, xs = np.nonzero(mask)
        hits.append(xs.min() - 2 <= u <= xs.max() + 2 and ys.min() - 2 <= v <= ys.max() + 2)
    assert len(hits) > 40 and np.mean(hits) > 0.95


def test_grid_is_conical_and_rotations_differ_between_positions():
    cfg = CollectConfig(seed=0)
    cam = SimRobot(cfg).camera
    t = grid_targets(cfg, cam)
    assert t.shape == (27, 9, 7)
    depth = np.linalg.norm(t[:, 0, :3] - cam.camera_to_robot[:3], axis=1)
    assert np.allclose(sorted(set(np.round(depth, 3))), [0.62, 0.74, 0.86])
    spread = [np.ptp(t[9 * i : 9 * i + 9, 0, 1]) for i in range(3)]
    assert spread[0] < spread[1] < spread[2]  # wider farther from the camera: a cone
    assert not np.allclose(t[0, 1:, 3:], t[1, 1:, 3:])
    assert not np.allclose(grid_targets(CollectConfig(seed=1), cam)[:, 1:], t[:, 1:])


def test_noise_on_D_makes_labels_differ_from_truth(tmp_path):
    cfg = CollectConfig(objects=["mug"], image_size=(32, 57), grid="2x2", noise_d_mm=5.0, noise_d_deg=2.0)
    ds = collect_sim(cfg, tmp_path / "noisy", workers=1, show_progress=False)
    truth = read_truth(ds.root)
    err = [np.linalg.norm(f.pose[:3] - truth[f.frame_id][:3]) for f in ds.select(objects=["mug"])]
    assert 5e-4 < np.mean(err) < 0.05


def test_continuous_mode_records_while_moving(tmp_path):
    cfg = CollectConfig(objects=["mug"], image_size=(32, 57), grid="2x2", hz=15.0)
    ds = collect_sim(cfg, tmp_path / "hz", workers=2, show_progress=False)
    r1 = [f for f in ds.frames if (f.object, f.round) == ("mug", 1)]
    assert len(r1) > 4 * 3  # more than one frame per target
    assert np.allclose(np.diff([f.t for f in r1]), 1 / 15.0, atol=1e-3)
    assert any(f.position_index == -1 for f in r1) and any(f.position_index >= 0 for f in r1)
    truth = read_truth(ds.root)
    assert max(np.linalg.norm(f.pose[:3] - truth[f.frame_id][:3]) for f in r1) < 1e-3
    assert validate_dataset(ds.root) == []


def test_bad_backgrounds_and_settings_fail_clearly(tmp_path):
    with pytest.raises(FileNotFoundError, match="no photos"):
        collect_sim(CollectConfig(backgrounds=str(tmp_path)), tmp_path / "a", show_progress=False)
    with pytest.raises(CollectionError, match="unknown object 'teapot'"):
        collect_sim(CollectConfig(objects=["teapot"]), tmp_path / "b", show_progress=False)
    with pytest.raises(ValueError, match="--grid"):
        collect_sim(CollectConfig(grid="99x9"), tmp_path / "c", show_progress=False)


def _digest(root: Path) -> dict[str, str]:
    files = [p for p in root.rglob("*") if p.is_file() and ".rounds" not in p.parts and p.name != "dataset.json"]
    return {str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest() for p in files}


def _collect_cmd(out: Path, grid: str = "4x3", workers: int = 1) -> list[str]:
    return [
        sys.executable,
        "-m",
        "mfpose.cli",
        "collect",
        "sim",
        str(out),
        "--objects",
        "mug",
        "--image-size",
        "40x71",
        "--grid",
        grid,
        "--workers",
        str(workers),
    ]


def test_killed_collection_resumes_without_duplicates_or_gaps(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[3] / "src")}
    clean = tmp_path / "clean"
    subprocess.run(_collect_cmd(clean), check=True, env=env, capture_output=True)
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        _collect_cmd(killed), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.time() + 120
    while not (killed / ".rounds" / "mug-r2.json").exists() and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the collector and its worker, mid-round
    proc.wait()
    partial = Dataset.load(killed)
    assert 0 < len(partial.rounds) < 6 and validate_dataset(killed) == []  # a valid dataset of finished rounds
    subprocess.run(_collect_cmd(killed), check=True, env=env, capture_output=True)
    ds = Dataset.load(killed)
    ids = [f.frame_id for f in ds.frames]
    assert len(ids) == len(set(ids)) == len(Dataset.load(clean).frames)
    assert _digest(killed) == _digest(clean)  # same frames, labels, images and masks as an uninterrupted run


def test_settings_of_an_existing_collection_are_protected(tiny_collection):
    cfg = CollectConfig(objects=["mug", "remote"], image_size=(48, 85), grid="6x2", seed=1)
    with pytest.raises(RobotError, match="other settings \\(seed\\)"):
        collect_sim(cfg, tiny_collection.root, show_progress=False)


@pytest.mark.slow
def test_objects_are_seen_at_a_useful_size_at_240x427():
    """At the thesis' scale the held object covers >= 800 px in 90 % of frames (every object and grasp)."""
    from mfpose.data.sim.robot import environment_photos
    from mfpose.data.sim.scene import ORIGIN_POSE, World, default_camera, grasp_object_in_gripper
    from mfpose.geometry import pose_compose, pose_inverse

    cfg = CollectConfig()
    cam = default_camera(240, 427)
    targets = grid_targets(cfg, SimRobot(cfg).camera).reshape(-1, 7)[::9]  # 27 positions, several rotations
    areas = []
    for obj, grasps in GRASPS.items():
        world = World(cam, "wall", environment_photos(cfg, "wall"), 0, obj)
        for grasp in grasps:
            world.solve_ik(pose_compose(ORIGIN_POSE, pose_inverse(grasp_object_in_gripper(obj, grasp))))
            in_hand = pose_compose(pose_inverse(world.ee_pose()), ORIGIN_POSE)
            for t in targets[::3]:
                if world.solve_ik(t) is None:
                    continue
                world.place_object(pose_compose(world.ee_pose(), in_hand))
                areas.append(world.render()[1].sum())
        world.close()
    assert len(areas) > 50
    assert np.mean(np.array(areas) >= 800) >= 0.9


def test_the_three_grasps_object_orientations_overlap():
    """test2's grasp is new, but its object orientations are near training ones (no IK needed to see it)."""
    from mfpose.data.sim.scene import grasp_object_in_gripper
    from mfpose.geometry import quat_multiply, rotation_error_deg

    ee = grid_targets(CollectConfig(seed=0), SimRobot(CollectConfig()).camera).reshape(-1, 7)[:, 3:]
    for obj, grasps in GRASPS.items():
        rot = {g: quat_multiply(ee, grasp_object_in_gripper(obj, g)[3:]) for g in grasps}
        train = np.concatenate([rot[g] for g in list(grasps)[:2]])
        nearest = rotation_error_deg(rot[list(grasps)[2]][:, None], train[None]).min(1)
        assert np.mean(nearest < 20) > 0.5, obj
        assert np.median(nearest) > 2  # and they are not the same orientations


def _children(pid: int) -> list[int]:
    """The live child processes of ``pid``, from /proc."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] not in "ZX":
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in "ZX"  # a zombie is gone
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads processes from /proc")
def test_workers_die_with_a_killed_collection(tmp_path):
    """``kill -9`` of ``collect sim`` left its PyBullet workers writing for seconds (issue 17)."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[3] / "src")}
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        _collect_cmd(out, grid="27x9", workers=2), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 60
    while not (out / "images").is_dir() and time.time() < deadline:  # a worker is rendering
        time.sleep(0.02)
    workers = _children(proc.pid)
    assert workers, "no worker process started"
    proc.kill()
    proc.wait()
    deadline = time.time() + 1.5
    while any(_alive(w) for w in workers) and time.time() < deadline:
        time.sleep(0.02)
    left = [w for w in workers if _alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their killed parent"


def test_extra_objects_stand_still_in_view_with_their_truth(tiny_collection, multi_collection):
    from mfpose.data.ground_truth import load_object_labels, read_extras
    from mfpose.geometry import pose_compose, pose_inverse, project_points

    plain, multi = tiny_collection, multi_collection
    # the held object's frames, labels and splits are those of the same collection without extras
    assert [(f.frame_id, f.split) for f in multi.frames] == [(f.frame_id, f.split) for f in plain.frames]
    assert all(
        (a.pose is None and b.pose is None) or np.allclose(a.pose, b.pose) for a, b in zip(plain.frames, multi.frames)
    )
    extras = read_extras(multi.root)
    assert set(extras) == {f.frame_id for f in multi.frames}
    per_round, hits = {}, []
    to_camera = pose_inverse(multi.camera_to_robot)
    for f in multi.frames:
        ((other, pose),) = extras[f.frame_id].items()  # one extra: the other object, or either beside noclass
        assert other != f.object
        per_round.setdefault((f.object, f.round), []).append(pose)
        labels = load_object_labels(multi.root, f)
        if f.object != "noclass":
            assert np.array_equal(labels == multi.classes.index(f.object), load_gt_mask(multi.root, f))
        mask = labels == multi.classes.index(other)
        if mask.sum() >= 5:
            u, v = project_points(pose_compose(to_camera, pose_compose(multi.origin_pose(other), pose))[:3], multi.K)
            ys, xs = np.nonzero(mask)
            hits.append(xs.min() - 2 <= u <= xs.max() + 2 and ys.min() - 2 <= v <= ys.max() + 2)
    assert len(hits) > 40 and np.mean(hits) > 0.95  # the truth puts each extra where its pixels are
    assert all(np.allclose(p, ps[0]) for ps in per_round.values() for p in ps)  # it stands still in a round
    with pytest.raises(ValueError, match="extra_objects"):
        CollectConfig(objects=["mug"], extra_objects=1)


def test_robot_masks_hold_the_gripper_and_leave_the_frames_alone(tmp_path):
    from mfpose.data.ground_truth import load_gt_robot_mask
    from mfpose.geometry import pose_compose, pose_inverse, project_points
    from mfpose.model.render import depth_map

    settings = dict(objects=["mug"], image_size=(48, 85), grid="2x1", seed=0)
    plain = collect_sim(CollectConfig(**settings), tmp_path / "plain", workers=1, show_progress=False)
    ds = collect_sim(CollectConfig(**settings, robot_masks=True), tmp_path / "robot", workers=1, show_progress=False)
    assert not (plain.root / "gt_robot").exists()
    to_camera = pose_inverse(ds.camera_to_robot)
    near = []
    for a, f in zip(plain.frames, ds.frames):
        assert a.frame_id == f.frame_id and ds.image_path(f).read_bytes() == plain.image_path(a).read_bytes()
        robot = load_gt_robot_mask(ds.root, f)
        assert not (robot & load_gt_mask(ds.root, f)).any()  # a pixel is the robot's or the object's
        # the end effector (between the fingers) projects next to the robot's pixels
        u, v = project_points(pose_compose(to_camera, f.ee_pose)[:3], ds.K)
        ys, xs = np.nonzero(robot)
        near.append(len(xs) > 0 and np.hypot(xs - u, ys - v).min() < 6)  # 7 % of the width
    assert len(near) >= 10 and np.mean(near) > 0.9
    # the hand the collection wrote (hand/mug.ply), drawn at each frame's gripper pose, lies on the robot's pixels
    hand, on = ds.hand_points("mug"), []
    for f in ds.frames:
        drawn = np.isfinite(depth_map(hand, ds.K, pose_compose(to_camera, f.ee_pose), ds.image_size, splat=1))
        shown = load_gt_robot_mask(ds.root, f) | load_gt_mask(ds.root, f)  # the mug may hide a finger
        on.append((drawn & shown).sum() / drawn.sum())
    assert np.mean(on) > 0.85, np.round(on, 2)


def test_a_resumed_collection_removes_a_killed_rounds_and_hands_temporaries(tiny_collection, tmp_path):
    import shutil

    out = tmp_path / "tiny"
    shutil.copytree(tiny_collection.root, out)
    rounds = sorted(p.name for p in (out / ".rounds").iterdir())
    stale = out / ".rounds" / ".mug-r1.json.ab12cd_9.tmp.json"  # killed while saving a round
    stale.write_text('{"frames": [')
    (out / "hand" / "remote.ply").rename(out / "hand" / ".remote.ply.ab12cd_9.tmp.ply")  # or a hand
    cfg = CollectConfig(objects=["mug", "remote"], image_size=(48, 85), grid="6x2", seed=0)
    collect_sim(cfg, out, workers=1, show_progress=False)
    assert sorted(p.name for p in (out / ".rounds").iterdir()) == rounds
    assert sorted(p.name for p in (out / "hand").iterdir()) == ["mug.ply", "remote.ply"]
