"""A base class for real arms: what every adapter shares (origin pose, grasps, operator, gripper).

An adapter subclasses :class:`Arm` and writes four methods: ``connect(**options)`` (raise
:class:`~mfpose.robot.interface.RobotError` naming the address when the arm cannot be reached),
``move(target) -> bool`` (blocking; ``False`` when the controller refuses or cannot reach the pose),
``read_pose() -> (7,)`` and ``set_gripper(closed) -> bool`` (``False``: this arm has no gripper under
program control, the operator is asked instead).

Options every arm takes (``--robot-option NAME=VALUE``):

- ``origin``: the object's origin pose O in the robot frame, ``"x,y,z,qx,qy,qz,qw"`` (required to collect:
  the labels are relative to it, SPEC §3; ``mfpose track --robot`` reads only the gripper's pose, and the
  run's dataset holds O);
- ``grasps``: a JSON file ``{object: {grasp name: end-effector pose (7) in the robot frame}}`` of the
  poses that grasp the object sitting at O; a round whose grasp is not in it asks the operator to
  guide the arm to the grasp by hand (the pendant, or hand-guiding) and confirm;
- ``lift``: metres to rise after closing the gripper and before releasing it (default 0.10).

The end effector whose pose is moved and read is the controller's tool centre point: set it to the
point between the fingertips (UR: the TCP on the pendant; Franka: the hand's default TCP).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mfpose.data.dataset import NOCLASS
from mfpose.robot.interface import RobotError


def parse_pose(value, what: str) -> np.ndarray:
    """A pose ``(7,)`` from ``"x,y,z,qx,qy,qz,qw"`` or a list of 7 numbers, normalised; a :class:`RobotError`
    naming ``what`` otherwise.

    >>> parse_pose("0.6,0,0.1,0,0,0,2", "origin")
    array([0.6, 0. , 0.1, 0. , 0. , 0. , 1. ])
    """
    try:
        values = [float(v) for v in (value.split(",") if isinstance(value, str) else value)]
    except (TypeError, ValueError):
        values = []
    pose = np.array(values, float)
    if pose.shape != (7,) or not np.all(np.isfinite(pose)) or np.linalg.norm(pose[3:]) < 1e-9:
        raise RobotError(f"{what} {value!r} is not a pose x,y,z,qx,qy,qz,qw (7 finite numbers, non-zero quaternion)")
    pose[3:] /= np.linalg.norm(pose[3:])
    return pose


def read_grasps(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """The grasp poses file ``{object: {grasp: pose}}``; a :class:`RobotError` naming the file and the problem."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RobotError(f"{path}: the grasp poses file cannot be read ({e})") from None
    if not isinstance(doc, dict) or not all(isinstance(g, dict) for g in doc.values()):
        raise RobotError(f"{path}: expected {{object: {{grasp name: [x, y, z, qx, qy, qz, qw]}}}}")
    return {o: {g: parse_pose(p, f"{path}: grasp {o}/{g}") for g, p in grasps.items()} for o, grasps in doc.items()}


NEEDS_ORIGIN = "the arm needs the object's origin pose O to collect: --robot-option origin=x,y,z,qx,qy,qz,qw"


class Arm:
    """A real arm: the operator sets each round up; the arm grasps (from ``grasps`` or by hand), lifts,
    visits the targets, lowers and releases. Subclasses connect and move (see the module docstring)."""

    simulated = False
    source = "robot"

    def __init__(self, config, origin=None, grasps: str | None = None, lift: float = 0.10, **connection):
        self.origin = None if origin is None else parse_pose(origin, "origin")
        self.grasps = read_grasps(grasps) if grasps else {}
        self.lift = float(lift)
        self.ask: Callable[[str], None] | None = None
        self.plan, self.held_at = None, None
        self.connect(**connection)

    # -- what adapters write
    def connect(self, **options) -> None:
        raise NotImplementedError

    def move(self, target: np.ndarray) -> bool:
        raise NotImplementedError

    def read_pose(self) -> np.ndarray:
        raise NotImplementedError

    def set_gripper(self, closed: bool) -> bool:
        return False

    def disconnect(self) -> None:
        pass

    # -- the Robot interface
    def grasp_names(self, obj: str) -> list[str]:
        return list(self.grasps[obj]) if obj in self.grasps else ["grasp1", "grasp2", "grasp3"]

    def origin_pose(self, obj: str) -> np.ndarray:
        if self.origin is None:
            raise RobotError(NEEDS_ORIGIN)
        return self.origin

    def start_round(self, plan, rng) -> None:
        self.plan = plan

    def grasp(self, plan, ask: Callable[[str], None]) -> np.ndarray | None:
        self.ask = ask
        self._gripper(False)  # open before approaching the object
        if plan.object == NOCLASS:
            if plan.hand:  # the fingers' opening is the look to copy; an empty gripper closes further
                ask(f"Set the empty gripper's fingers to the width they hold the {plan.hand} at, then confirm.")
            return None
        pose = self.grasps.get(plan.object, {}).get(plan.grasp)
        if pose is None:
            ask(f"Guide the gripper to grasp {plan.grasp!r} of the {plan.object} at O, then confirm (it closes).")
        else:
            above = pose.copy()
            above[2] += self.lift
            if not (self.move(above) and self.move(pose)):
                raise RobotError(f"the arm cannot reach grasp {plan.grasp!r} of the {plan.object} from its grasps file")
        self._gripper(True)
        self.held_at = np.asarray(self.read_pose(), float)  # D: at rest on the object, before the lift
        lifted = self.held_at.copy()
        lifted[2] += self.lift
        self.move(lifted)
        return self.held_at

    def move_to(self, target: np.ndarray) -> bool:
        return bool(self.move(np.asarray(target, float)))

    def ee_pose(self) -> np.ndarray:
        return np.asarray(self.read_pose(), float)

    def release(self) -> None:
        if self.held_at is not None:
            above = self.held_at.copy()
            above[2] += self.lift
            if not (self.move(above) and self.move(self.held_at)):  # back where it was grasped, at O
                self.ask(f"The arm cannot put the {self.plan.object} back at O: hold it, then confirm (it opens).")
            self._gripper(False)

    def end_round(self) -> None:
        self.held_at = None

    def close(self) -> None:
        self.disconnect()

    def _gripper(self, closed: bool) -> None:
        if not self.set_gripper(closed) and self.ask is not None:
            self.ask(f"{'Close' if closed else 'Open'} the gripper, then confirm.")
