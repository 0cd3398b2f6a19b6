"""The simulated Panda as a robot of :mod:`mfpose.robot` (``mfpose collect sim``, or
``mfpose collect robot OUT --robot mfpose.data.sim:SimRobot``: the same dataset for the same seed).

The simulation plays every part of a real collection: the person who puts the object at its origin
pose O (within ``noise_d``; the robot grasps the object where it really is, so D carries the placement
error into the labels), the arm (PyBullet's IK; an unreachable target is a real kinematic failure), its
encoders (the recorded E carries ``noise_e``; D, read when the arm closes on the object, is exact)
and the camera (:class:`SimCamera`, which also returns the object's true mask). Each round builds its
own world, textured for its setting, so rounds may run in parallel worker processes.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mfpose.config import CollectConfig
from mfpose.data.dataset import NOCLASS
from mfpose.geometry import pose_compose, pose_inverse

FINGER_OPENING = {"mug": 0.04, "pitcher": 0.04, "remote": 0.03, NOCLASS: 0.04}
DWELL_S = 0.4  # continuous mode: pause at each target


class CollectionError(RuntimeError):
    """A simulated collection that cannot go on; the message says why in one sentence."""


def _noise_pose(rng: np.random.Generator, mm: float, deg: float) -> np.ndarray:
    pos = rng.normal(scale=mm / 1000.0, size=3) if mm > 0 else np.zeros(3)
    rotvec = rng.normal(scale=np.radians(deg), size=3) if deg > 0 else np.zeros(3)
    return np.concatenate([pos, Rotation.from_rotvec(rotvec).as_quat()])


def environment_photos(cfg: CollectConfig, env: str) -> list[Path]:
    """The photos texturing ``env`` (``--backgrounds`` for the wall, ``--test2-backgrounds`` for the room)."""
    from mfpose.data.sim.scene import DEFAULT_BACKGROUNDS, list_photos

    pool = env.partition("-")[0]  # wall-K: the wall's photos, chosen and placed by its own seed
    chosen = cfg.backgrounds if pool == "wall" else cfg.test2_backgrounds
    return list_photos(Path(chosen) if chosen else DEFAULT_BACKGROUNDS[pool])


def joint_trajectory(configs: list[np.ndarray], labels: list[tuple[int, int]], hz: float, speed: float):
    """Continuous mode: joint configurations sampled at ``hz`` while moving between reached targets.

    Yields ``(t, joints, (position_index, rotation_index))``; the indices are -1 between targets.
    """
    segments, t0 = [], 0.0
    for i, q in enumerate(configs):
        if i > 0:
            dur = float(np.max(np.abs(q - configs[i - 1]))) / speed
            segments.append((t0, t0 + dur, configs[i - 1], q, (-1, -1)))
            t0 += dur
        segments.append((t0, t0 + DWELL_S, q, q, labels[i]))
        t0 += DWELL_S
    t, dt = 0.0, 1.0 / hz
    for start, end, qa, qb, label in segments:
        while t < end:
            a = 0.0 if end == start else (t - start) / (end - start)
            yield t, (1 - a) * qa + a * qb, label
            t += dt


def environment_seed(seed: int, env: str) -> int:
    """The seed of a setting's textures: ``wall`` and ``room`` as they always were, ``wall-K`` its own."""
    base, _, k = env.partition("-")
    return seed * 1000 + (base == "room") + (10 * int(k) if k else 0)


class SimRobot:
    """The simulated Panda, its camera and its operator; ``SimRobot(config)`` with a ``CollectConfig``."""

    simulated = True
    source = "sim"

    def __init__(self, config: CollectConfig):
        from mfpose.data.sim.scene import GRASPS, default_camera

        unknown = [o for o in config.objects if o not in GRASPS]
        if unknown:
            raise CollectionError(f"unknown object {unknown[0]!r}; the simulator has {', '.join(GRASPS)}")
        for env in ("wall", "room"):
            environment_photos(config, env)  # fail now, not in a worker, on a bad background folder
        self.cfg = config
        self.scene_camera = default_camera(*config.image_size)
        self.camera = SimCamera(self)
        self.world = None
        self.clock = 0.0
        self.grasp_in_hand = None

    def grasp_names(self, obj: str) -> list[str]:
        from mfpose.data.sim.scene import grasp_names

        return grasp_names(obj)

    def origin_pose(self, obj: str) -> np.ndarray:
        from mfpose.data.sim.scene import ORIGIN_POSE

        return ORIGIN_POSE

    def hand_points(self, obj: str) -> np.ndarray:
        from mfpose.data.sim.scene import hand_points

        return hand_points(FINGER_OPENING[obj])

    def start_round(self, plan, rng: np.random.Generator) -> None:
        from mfpose.data.sim.scene import World

        self.plan, self.rng = plan, rng
        self.holds = plan.object != NOCLASS
        self.world = World(
            self.scene_camera,
            plan.environment,
            environment_photos(self.cfg, plan.environment),
            environment_seed(self.cfg.seed, plan.environment),
            plan.object if self.holds else None,
            self._extras(plan),
        )
        self.presenting, self.clock, self.grasp_in_hand = False, 0.0, None

    def _extras(self, plan) -> list:
        """The other objects on the table this round, from their own stream (the round's draws stay as they are)."""
        from mfpose.data.sim.scene import extra_placements

        if not self.cfg.extra_objects:
            return []
        rng = np.random.default_rng([self.cfg.seed, zlib.crc32(plan.key.encode()), zlib.crc32(b"extras")])
        others = [o for o in self.cfg.objects if o != plan.object]
        chosen = [others[i] for i in sorted(rng.choice(len(others), self.cfg.extra_objects, replace=False))]
        return extra_placements(chosen, rng)

    def extra_object_poses(self) -> dict[str, np.ndarray]:
        """The extra objects' true poses relative to their origin pose O (as labels), for ``extras.csv``."""
        return {
            name: pose_compose(pose_inverse(self.origin_pose(name)), pose)
            for name, (_, pose) in self.world.extras.items()
        }

    def grasp(self, plan, ask: Callable[[str], None]) -> np.ndarray | None:
        """The simulated person puts the object at O (within ``noise_d``); the arm grasps it where it is
        and returns D, read exactly."""
        from mfpose.data.sim.scene import grasp_object_in_gripper

        if not self.holds:
            return None
        placed = pose_compose(
            self.origin_pose(plan.object), _noise_pose(self.rng, self.cfg.noise_d_mm, self.cfg.noise_d_deg)
        )
        want = pose_compose(placed, pose_inverse(grasp_object_in_gripper(plan.object, plan.grasp)))
        if self.world.solve_ik(want) is None:
            raise CollectionError(
                f"the robot cannot reach grasp {plan.grasp!r} of the {plan.object} at its origin pose"
            )
        D = self.world.ee_pose()
        self.grasp_in_hand = pose_compose(pose_inverse(D), placed)  # fixed for the round
        return D

    def _show(self, q: np.ndarray) -> None:
        self.world.set_joints(q, FINGER_OPENING[self.plan.hand or self.plan.object])
        self.world.place_object(pose_compose(self.world.ee_pose(), self.grasp_in_hand) if self.holds else None)
        self.presenting = True

    def move_to(self, target: np.ndarray) -> bool:
        q = self.world.solve_ik(target)
        if q is None:
            return False
        if self.presenting:
            self.clock += 1.0  # stop-and-go: one second of the simulation's clock per reached target
        self._show(q)
        return True

    def sweep(self, targets, labels, hz: float, speed: float, tick: Callable[[int], None]) -> tuple[int, Iterator]:
        """Continuous mode: IK for every target now; then ``(failures, samples)``, ``samples`` yielding the
        label of each frame at ``hz`` along the joint-space path, with the world set to it."""
        reached, kept = [], []
        for target, label in zip(targets, labels):
            q = self.world.solve_ik(target)
            if q is not None:
                reached.append(q)
                kept.append(label)
        failures = len(targets) - len(reached)

        def samples():
            for t, q, label in joint_trajectory(reached, kept, hz, speed):
                self.clock = t
                self._show(q)
                yield label

        return failures, samples()

    def ee_pose(self) -> np.ndarray:
        """E as recorded: forward kinematics with the encoders' noise (``noise_e``)."""
        return pose_compose(self.world.ee_pose(), _noise_pose(self.rng, self.cfg.noise_e_mm, self.cfg.noise_e_deg))

    def true_object_pose(self) -> np.ndarray:
        """The object's true pose relative to O (the label frame), for ``truth.csv``."""
        return pose_compose(pose_inverse(self.origin_pose(self.plan.object)), self.world.object_pose())

    def release(self) -> None:
        pass

    def end_round(self) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None

    def close(self) -> None:
        self.end_round()


@dataclass
class SimCapture:
    """A render, as :class:`mfpose.robot.interface.Capture`: RGB, the simulation's clock, the true mask
    (and the extra objects' masks, and the robot's pixels: the gripper at its kinematic pose)."""

    image: np.ndarray
    stamp: float
    mask: np.ndarray
    extra_masks: dict[str, np.ndarray] = field(default_factory=dict)
    robot_mask: np.ndarray | None = None


class SimCamera:
    """The simulation's camera: PyBullet's renders of the robot's current world, with the true mask."""

    def __init__(self, robot: SimRobot):
        self.robot = robot
        cam = robot.scene_camera
        self.K, self.camera_to_robot, self.image_size = cam.K, cam.camera_to_robot, (cam.height, cam.width)
        axis = np.asarray(cam.target, float) - np.asarray(cam.position, float)
        self.optical_axis = axis / np.linalg.norm(axis)  # exact: the look-at direction, not via a quaternion

    def grab(self) -> SimCapture:
        world = self.robot.world
        rgb, mask = world.render()
        return SimCapture(rgb, self.robot.clock, mask, world.extra_masks, world.robot_mask)

    def close(self) -> None:
        pass
