"""Franka arms (Panda, FR3) through ``franky-control`` (``franky.Robot``, ``franky.Gripper``).

``mfpose collect robot OUT --robot mfpose.robot.adapters.franka:FrankaArm --robot-option host=172.16.0.2
--robot-option origin=...``; options: ``host``, ``dynamics`` (franky's ``relative_dynamics_factor``,
default 0.10), ``grasp_force`` (N, default 20), and those of :class:`~mfpose.robot.arm.Arm`. Poses: the
end effector (the hand's TCP) as ``franky.Affine(translation, quaternion xyzw)`` in the base frame.
"""

from __future__ import annotations

import numpy as np

from mfpose.robot.adapters import optional_import
from mfpose.robot.arm import Arm
from mfpose.robot.interface import RobotError


class FrankaArm(Arm):
    def connect(self, host: str | None = None, dynamics: float = 0.10, grasp_force: float = 20.0):
        if not host:
            raise RobotError("the Franka arm needs its address: --robot-option host=IP")
        self.franky = optional_import("franky", "franky-control", "franka")
        try:
            self.robot = self.franky.Robot(host)
            self.robot.relative_dynamics_factor = dynamics
            self.robot.recover_from_errors()
            self.hand = self.franky.Gripper(host)
        except (RuntimeError, OSError, self.franky.Exception) as e:
            raise RobotError(f"cannot reach the Franka arm at {host}: {e}") from None
        self.host, self.grasp_force = host, grasp_force

    def move(self, target: np.ndarray) -> bool:
        motion = self.franky.CartesianMotion(
            self.franky.Affine(list(map(float, target[:3])), list(map(float, target[3:]))),
            self.franky.ReferenceType.Absolute,
        )
        try:
            self.robot.move(motion)
        except self.franky.Exception:  # out of reach or a reflex: skip the target, as an IK failure
            self.robot.recover_from_errors()
            return False
        return True

    def read_pose(self) -> np.ndarray:
        ee = self.robot.current_cartesian_state.pose.end_effector_pose
        return np.concatenate([np.asarray(ee.translation, float), np.asarray(ee.quaternion, float)])

    def set_gripper(self, closed: bool) -> bool:
        if closed:
            self.hand.grasp(0.0, 0.05, self.grasp_force, epsilon_outer=1.0)
        else:
            self.hand.open(0.05)
        return True
