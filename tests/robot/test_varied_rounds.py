"""Varied training rounds (issue 14): more grasps and settings within the same robot time, test2 unseen."""

import json

import numpy as np
import pybullet as p
import pytest

from mfpose.config import CollectConfig
from mfpose.data.dataset import NOCLASS
from mfpose.data.sim.scene import GRASPS, grasp_names, grasp_object_in_gripper
from mfpose.data.validate import validate_dataset
from mfpose.geometry import rotation_error_deg
from mfpose.robot import RobotError, collect_sim
from mfpose.robot.protocol import grid_targets, plan_rounds, targets_in_round


def test_more_grasps_and_settings_cycle_over_the_training_rounds_and_test2_stays_as_it_was():
    names = lambda o: grasp_names(o)  # noqa: E731
    today = plan_rounds(["mug"], names)
    varied = plan_rounds(["mug"], names, training_grasps=4, training_environments=3)
    train = [p for p in varied if p.object == "mug" and p.split is None]
    assert [(p.environment, p.grasp) for p in train] == [
        ("wall", "rim"),
        ("wall-2", "rim_tilted"),
        ("wall-3", "rim@90"),
        ("wall", "rim_tilted@90"),
    ]
    test_rounds = [(p.environment, p.grasp, p.split) for p in varied if p.split]
    assert test_rounds == [(p.environment, p.grasp, p.split) for p in today if p.split]  # test2 unchanged
    assert [p.environment for p in varied if p.object == NOCLASS] == ["wall", "wall-2", "wall-3", "room"]
    with pytest.raises(RobotError, match="needs 9 grasps"):
        plan_rounds(["mug"], lambda o: ["a", "b", "c"], training_grasps=8)


def test_extra_grasps_turn_the_object_in_the_hand_and_keep_clear_of_test2s():
    for obj in GRASPS:
        names = grasp_names(obj)
        test2 = grasp_object_in_gripper(obj, names[2])[3:]
        for name in names[3:]:
            q = grasp_object_in_gripper(obj, name)[3:]
            base = grasp_object_in_gripper(obj, name.split("@")[0])[3:]
            assert rotation_error_deg(q, test2) >= 20.0
            assert rotation_error_deg(q, base) == pytest.approx(abs(float(name.split("@")[1])), abs=1e-6)


def test_a_varied_collection_holds_the_robot_time_and_validate_refuses_a_trained_test2_grasp(tmp_path):
    cfg = CollectConfig(
        objects=["mug"],
        image_size=(32, 57),
        grid="3x2",
        training_grasps=3,
        training_environments=2,
        targets_per_round=3,
    )
    ds = collect_sim(cfg, tmp_path / "v", workers=2, show_progress=False)
    assert validate_dataset(ds.root) == []
    rounds = {(r.object, r.round): r for r in ds.rounds}
    assert [rounds[("mug", k)].targets for k in (1, 2, 3, 4, 5)] == [3, 3, 3, 6, 6]  # test rounds: the whole grid
    assert {f.environment for f in ds.select("train")} == {"wall", "wall-2"}
    images = {f.image for f in ds.frames}
    assert len(images) == len(ds.frames)
    doc = json.loads((ds.root / "rounds.json").read_text())
    for r in doc["rounds"]:
        if (r["object"], r["round"]) == ("mug", 1):
            r["grasp"] = "handle"  # test2's grasp, trained on
    (ds.root / "rounds.json").write_text(json.dumps(doc))
    assert any("test2's grasp 'handle'" in p for p in validate_dataset(ds.root, check_images=False))
    assert np.all([f.environment != "room" for f in ds.select("train")])


def test_noclass_grasps_give_each_object_its_empty_gripper_round_per_setting_in_the_same_robot_time():
    names = lambda o: grasp_names(o)  # noqa: E731
    plans = plan_rounds(["mug", "remote"], names, training_environments=2, noclass_grasps=True)
    noclass = [(p.round, p.environment, p.hand, p.split) for p in plans if p.object == NOCLASS]
    assert noclass == [
        (1, "wall", "mug", None),
        (2, "wall", "remote", None),
        (3, "wall-2", "mug", None),
        (4, "wall-2", "remote", None),
        (5, "room", None, "test2"),
    ]
    assert [p for p in plans if p.object != NOCLASS] == [
        p for p in plan_rounds(["mug", "remote"], names, training_environments=2) if p.object != NOCLASS
    ]
    cfg = CollectConfig(objects=["mug", "remote"], grid="3x3", noclass_grasps=True)
    shares = [targets_in_round(cfg, p) for p in plans if p.object == NOCLASS]
    assert shares == [5, 5, 5, 5, 9]  # ceil(9 / 2) each: a setting's noclass time, shared; test2 whole


def test_the_simulated_empty_gripper_opens_as_the_object_its_round_copies(tmp_path):
    from mfpose.data.sim import SimRobot
    from mfpose.data.sim.robot import FINGER_OPENING
    from mfpose.data.sim.scene import FINGER_JOINTS

    cfg = CollectConfig(objects=["mug", "remote"], image_size=(32, 57), grid="1x1", noclass_grasps=True)
    robot = SimRobot(cfg)
    target = grid_targets(cfg, robot.camera)[0, 0]
    openings = {}
    for plan in plan_rounds(cfg.objects, grasp_names, noclass_grasps=True):
        if plan.object == NOCLASS and plan.split is None:
            robot.start_round(plan, np.random.default_rng(0))
            assert robot.move_to(target)
            openings[plan.hand] = [p.getJointState(robot.world.robot, j)[0] for j in FINGER_JOINTS]
            robot.end_round()
    assert FINGER_OPENING["remote"] != FINGER_OPENING[NOCLASS]
    for hand, fingers in openings.items():
        assert fingers == pytest.approx([FINGER_OPENING[hand]] * 2, abs=1e-6)


def test_a_collection_with_noclass_grasps_records_each_rounds_hand(tmp_path):
    cfg = CollectConfig(objects=["mug", "remote"], image_size=(32, 57), grid="2x2", noclass_grasps=True)
    ds = collect_sim(cfg, tmp_path / "n", workers=2, show_progress=False)
    assert validate_dataset(ds.root) == []
    rounds = [r for r in ds.rounds if r.object == NOCLASS]
    hands = [(r.round, r.extra.get("hand"), r.targets) for r in rounds]
    assert hands == [(1, "mug", 2), (2, "remote", 2), (3, None, 4)]
    train = [f for f in ds.frames if f.object == NOCLASS and f.split != "test2"]
    assert len(train) == 4  # as many noclass training frames as one open-gripper round's
