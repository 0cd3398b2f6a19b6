"""Universal Robots arms through ``ur-rtde`` (``rtde_control`` / ``rtde_receive`` / ``rtde_io``).

``mfpose collect robot OUT --robot mfpose.robot.adapters.ur:URArm --robot-option host=192.168.1.10
--robot-option origin=...``; options: ``host``, ``speed`` (m/s, default 0.10), ``acceleration`` (m/s²,
default 0.30), ``gripper_pin`` (a standard digital output that closes the gripper when high; without
it the operator is asked), and those of :class:`~mfpose.robot.arm.Arm`. Poses: UR's ``[x, y, z, rx, ry,
rz]`` (rotation vector) of the TCP in the base frame, converted to mfpose's xyzw quaternions.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mfpose.robot.adapters import optional_import
from mfpose.robot.arm import Arm
from mfpose.robot.interface import RobotError


def to_ur(pose: np.ndarray) -> list[float]:
    """mfpose ``(7,)`` -> UR ``[x, y, z, rx, ry, rz]``."""
    return [*map(float, pose[:3]), *map(float, Rotation.from_quat(pose[3:]).as_rotvec())]


def from_ur(pose) -> np.ndarray:
    """UR ``[x, y, z, rx, ry, rz]`` -> mfpose ``(7,)``."""
    pose = np.asarray(pose, float)
    return np.concatenate([pose[:3], Rotation.from_rotvec(pose[3:6]).as_quat()])


class URArm(Arm):
    def connect(self, host: str | None = None, speed: float = 0.10, acceleration: float = 0.30, gripper_pin=None):
        if not host:
            raise RobotError("the UR arm needs its address: --robot-option host=IP")
        control = optional_import("rtde_control", "ur-rtde", "ur")
        receive = optional_import("rtde_receive", "ur-rtde", "ur")
        try:
            self.control = control.RTDEControlInterface(host)
            self.receive = receive.RTDEReceiveInterface(host)
            self.io = None if gripper_pin is None else optional_import("rtde_io", "ur-rtde", "ur").RTDEIOInterface(host)
        except (RuntimeError, OSError) as e:
            raise RobotError(f"cannot reach the UR arm at {host} over RTDE: {e}") from None
        self.host, self.speed, self.acceleration, self.gripper_pin = host, speed, acceleration, gripper_pin

    def move(self, target: np.ndarray) -> bool:
        pose = to_ur(target)
        if not self.control.isPoseWithinSafetyLimits(pose):
            return False
        return bool(self.control.moveL(pose, self.speed, self.acceleration))

    def read_pose(self) -> np.ndarray:
        return from_ur(self.receive.getActualTCPPose())

    def set_gripper(self, closed: bool) -> bool:
        if self.io is None:
            return False
        return bool(self.io.setStandardDigitalOut(int(self.gripper_pin), bool(closed)))

    def disconnect(self) -> None:
        self.control.stopScript()
        self.control.disconnect()
        self.receive.disconnect()
