"""The protocol driver on fake arms and cameras, and on the simulator through both commands."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.config import CollectConfig
from mfpose.data.dataset import Dataset
from mfpose.data.validate import validate_dataset
from mfpose.geometry import relative_object_pose, rotation_error_deg
from mfpose.robot import Hardware, RobotError, Workspace, collect
from mfpose.robot.adapters.franka import FrankaArm
from mfpose.robot.adapters.ur import URArm, from_ur, to_ur
from mfpose.robot.protocol import grid_targets

runner = CliRunner()
ORIGIN = "0.66,0,0.10,0,0,0,1"
DOWN = [1.0, 0.0, 0.0, 0.0]  # the gripper pointing down


def _grasps(tmp_path: Path) -> Path:
    path = tmp_path / "grasps.json"
    poses = {"rim": [0.63, 0.0, 0.15, *DOWN], "side": [0.66, 0.03, 0.13, *DOWN], "top": [0.66, 0.0, 0.16, *DOWN]}
    path.write_text(json.dumps({"mug": poses}))
    return path


def _cfg() -> CollectConfig:
    return CollectConfig(objects=["mug"], grid="3x2", seed=0)


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.md5(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.name.startswith(".") and ".rounds" not in p.parts
    }


def test_a_fake_ur_collection_runs_the_protocol_end_to_end(rig, tmp_path):
    prompts = []
    options = {"host": "10.0.0.2", "origin": ORIGIN, "grasps": str(_grasps(tmp_path)), "gripper_pin": 0}
    hw = Hardware(URArm, options, "ur", camera_spec="mfpose_test_fakes:FakeCamera")
    ds = collect(_cfg(), tmp_path / "ur", hw, show_progress=False, ask=prompts.append)
    assert validate_dataset(ds.root) == []
    assert [(r.object, r.round, r.grasp) for r in ds.rounds][:4] == [
        ("mug", 1, "rim"),
        ("mug", 2, "side"),
        ("mug", 3, "top"),
        ("mug", 4, "rim"),
    ]
    assert len(ds.rounds) == 6 and len(ds.frames) == 6 * 6  # every target within reach
    assert len(prompts) == 6 and all(p.startswith("Round ") for p in prompts)  # set-ups only: grasps and gripper known
    assert ("0", True) not in rig.gripper_calls and (0, True) in rig.gripper_calls
    origin = np.array([float(v) for v in ORIGIN.split(",")])
    for r in ds.rounds:
        if r.object == "mug":  # D is where the grasps file sent the tool
            assert np.allclose(r.D, json.loads(_grasps(tmp_path).read_text())["mug"][r.grasp], atol=1e-9)
    for f in ds.select(objects=["mug"]):
        D = next(np.array(r.D) for r in ds.rounds if (r.object, r.round) == (f.object, f.round))
        assert np.allclose(f.pose, relative_object_pose(f.ee_pose, D, origin), atol=1e-9)
    assert ds.info["camera"]["camera_to_robot"] == pytest.approx(list(rig.camera.camera_to_robot))
    assert ds.image_size == (40, 71) and ds.info["source"] == "robot"


def test_an_arm_without_an_origin_tracks_but_does_not_collect(rig, tmp_path):
    from mfpose.robot.interface import build

    arm = build(URArm, _cfg(), {"host": "h", "gripper_pin": 0}, "ur", "--robot")  # as `mfpose track --robot` builds it
    assert np.allclose(arm.ee_pose(), rig.tool)  # the gripper's pose is all that tracking reads
    with pytest.raises(RobotError, match="origin pose O to collect"):
        arm.origin_pose("mug")
    arm.close()
    hw = Hardware(URArm, {"host": "unreachable", "gripper_pin": 0}, "ur", camera_spec="mfpose_test_fakes:FakeCamera")
    with pytest.raises(RobotError, match="origin pose O to collect"):  # said before the arm is reached
        collect(_cfg(), tmp_path / "none", hw, show_progress=False, ask=lambda m: None)
    assert not (tmp_path / "none" / "frames.csv").exists()


def test_a_fake_franka_collection_asks_the_operator_to_guide_each_grasp(rig, tmp_path):
    held = iter(
        [[0.62, 0.0, 0.15, *DOWN], [0.66, 0.04, 0.14, *DOWN], [0.66, 0.0, 0.17, *DOWN], [0.63, 0.0, 0.15, *DOWN]]
    )
    asked = []

    def operator(message):
        asked.append(message)
        if message.startswith("Guide"):
            rig.tool = np.array(next(held))  # the operator hand-guides the arm to the grasp

    hw = Hardware(FrankaArm, {"host": "172.16.0.2", "origin": ORIGIN}, "franka", "mfpose_test_fakes:FakeCamera")
    ds = collect(_cfg(), tmp_path / "franka", hw, show_progress=False, ask=operator)
    assert validate_dataset(ds.root) == []
    assert [r.grasp for r in ds.rounds if r.object == "mug"] == ["grasp1", "grasp2", "grasp3", "grasp1"]
    assert sum(m.startswith("Guide") for m in asked) == 4
    assert np.allclose(ds.rounds[1].D, [0.66, 0.04, 0.14, *DOWN])
    assert ("grasp", 0.0) in rig.gripper_calls and any(c[0] == "open" for c in rig.gripper_calls)


def test_an_interrupted_round_resumes_without_a_lost_or_duplicated_frame(rig, tmp_path):
    options = {"host": "h", "origin": ORIGIN, "grasps": str(_grasps(tmp_path)), "gripper_pin": 0}
    hw = Hardware(URArm, options, "ur", camera_spec="mfpose_test_fakes:FakeCamera")
    clean = collect(_cfg(), tmp_path / "clean", hw, show_progress=False, ask=lambda m: None)

    rig.interrupt_after_moves, rig.moves = rig.moves // 3, 0  # Ctrl-C in the middle of round 2 or 3
    with pytest.raises(KeyboardInterrupt):
        collect(_cfg(), tmp_path / "cut", hw, show_progress=False, ask=lambda m: None)
    partial = Dataset.load(tmp_path / "cut")
    assert 0 < len(partial.rounds) < 6 and validate_dataset(partial.root) == []
    rig.interrupt_after_moves = None
    resumed = collect(_cfg(), tmp_path / "cut", hw, show_progress=False, ask=lambda m: None)
    ids = [f.frame_id for f in resumed.frames]
    assert len(ids) == len(set(ids)) == len(clean.frames)
    assert _digest(resumed.root) == _digest(clean.root)  # same frames, labels and images; no stray image left


def test_the_simulator_through_collect_robot_writes_the_same_dataset_as_collect_sim(tmp_path):
    args = ["--objects", "mug", "--grid", "2x2", "--image-size", "32x57", "--seed", "3"]
    a = runner.invoke(app, ["collect", "sim", str(tmp_path / "sim"), *args, "--workers", "2"])
    b = runner.invoke(app, ["collect", "robot", str(tmp_path / "robot"), "--robot", "mfpose.data.sim:SimRobot", *args])
    assert a.exit_code == 0 and b.exit_code == 0, a.output + b.output
    digest = _digest(tmp_path / "sim")
    assert len([k for k in digest if k.endswith(".jpg")]) > 20 and any(k.startswith("gt_masks") for k in digest)
    assert _digest(tmp_path / "robot") == digest


def _fails_with(args: list[str], *words: str) -> None:
    result = runner.invoke(app, args)
    assert result.exit_code != 0
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1, result.output
    for w in words:
        assert w in result.output, result.output


def test_bad_robots_cameras_and_targets_are_refused_in_one_sentence(rig, tmp_path):
    out = str(tmp_path / "out")
    ur = ["--robot", "mfpose.robot.adapters.ur:URArm", "--robot-option", f"origin={ORIGIN}"]
    fake_cam = ["--camera", "mfpose_test_fakes:FakeCamera"]
    _fails_with(["collect", "robot", out, "--robot", "mypkg.arm:MyArm"], "mypkg.arm", "does not import")
    _fails_with(["collect", "robot", out, "--robot", "mfpose.robot.adapters.ur:NoArm"], "has no NoArm")
    _fails_with(["collect", "robot", out, *ur, "--robot-option", "host=unreachable", *fake_cam], "cannot reach the UR")
    _fails_with(
        ["collect", "robot", out, "--robot", "mfpose.robot.adapters.ur:URArm", "--robot-option", "host=h"], "origin"
    )
    _fails_with(["collect", "robot", out, *ur, "--robot-option", "host=h", "--camera", "opencv:97"], "camera 97")
    _fails_with(
        ["collect", "robot", out, *ur, "--robot-option", "host=h", "--camera", "realsense:999"], "RealSense 999"
    )
    far = ["--workspace", "0.0,0.5,-0.5,0.5,0.0,1.0"]
    _fails_with(["collect", "robot", out, *ur, "--robot-option", "host=h", *fake_cam, *far], "outside the workspace")
    _fails_with(["collect", "robot", out, *ur, "--robot-option", "host=h", *fake_cam, "--hz", "10"], "continuous")
    assert not (tmp_path / "out" / "frames.csv").exists()


def test_a_workspace_names_the_first_target_outside_it():
    targets = np.zeros((2, 3, 7))
    targets[1, 2, :3] = [0.5, 0.0, 1.5]
    with pytest.raises(RobotError, match=r"target 5 \(position 1, rotation 2\) at x=0.500, y=0.000, z=1.500"):
        Workspace.parse("0,1,-1,1,0,1").check(targets)
    with pytest.raises(RobotError, match="min < max"):
        Workspace.parse("1,0,-1,1,0,1")


def test_the_plan_of_a_real_robot_needs_no_connection(tmp_path, rig):
    cam = rig.camera
    calibration = tmp_path / "calibration.json"
    calibration.write_text(
        json.dumps({"K": cam.K.tolist(), "camera_to_robot": cam.camera_to_robot.tolist(), "image_size": [40, 71]})
    )
    args = ["collect", "plan", str(tmp_path / "plan"), "--robot", "mfpose.robot.adapters.ur:URArm"]
    args += ["--robot-option", f"origin={ORIGIN}", "--camera-option", f"calibration={calibration}", "--grid", "3x2"]
    result = runner.invoke(app, [*args, "--objects", "mug", "--workspace", "0.2,0.9,-0.4,0.4,0.2,0.8"])
    assert result.exit_code == 0, result.output
    rows = (tmp_path / "plan" / "targets.csv").read_text().splitlines()
    assert len(rows) == 1 + 6 * 6 and rig.moves == 0  # 6 rounds x 6 targets; nothing moved
    first = np.array([float(v) for v in rows[1].split(",")[7:14]])
    assert np.allclose(first, grid_targets(_cfg(), cam)[0, 0], atol=1e-6)
    doc = json.loads((tmp_path / "plan" / "plan.json").read_text())
    assert doc["targets_outside_workspace"] == 0 and doc["rounds"][2]["split"] == "test2"
    assert (tmp_path / "plan" / "targets.png").stat().st_size > 10_000


def test_ur_poses_round_trip_near_half_turns():
    rng = np.random.default_rng(0)
    for angle in (0.0, 1.0, np.pi - 1e-3, np.pi):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        from scipy.spatial.transform import Rotation

        q = Rotation.from_rotvec(angle * axis).as_quat()
        pose = np.array([0.1, -0.2, 0.3, *q])
        back = from_ur(to_ur(pose))
        assert np.allclose(back[:3], pose[:3]) and rotation_error_deg(back[3:], pose[3:]) < 1e-6


def test_the_cli_prompts_the_operator_before_each_round(rig, tmp_path):
    args = ["collect", "robot", str(tmp_path / "d"), "--robot", "mfpose.robot.adapters.ur:URArm"]
    args += ["--robot-option", "host=h", "--robot-option", f"origin={ORIGIN}", "--robot-option", "gripper_pin=1"]
    args += ["--camera", "mfpose_test_fakes:FakeCamera", "--grid", "2x1"]
    result = runner.invoke(
        app, [*args, "--objects", "mug"], input="\n" * 10
    )  # Enter at every prompt: 6 set-ups, 4 hand-guided grasps
    assert result.exit_code == 0, result.output
    assert result.output.count("Round ") == 6 and result.output.count("Guide the gripper") == 4
    assert "wrote 12 frames" in result.output
    result = runner.invoke(app, [*args, "--yes", "--objects", "../up"])  # names become folders
    assert result.exit_code == 1 and "'../up' is not an object name" in result.output
