"""Fakes of the hardware libraries' APIs (``ur-rtde``, ``franky``, ``pyrealsense2``) over one shared rig:
an arm whose tool goes where it is sent (within a reach), and a camera that draws a disc where the
tool is. Installed into ``sys.modules`` by the tests' ``fake_rig`` fixture; nothing here talks to hardware."""

from __future__ import annotations

import types

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from mfpose.data.sim.scene import default_camera
from mfpose.geometry import pose_compose, pose_inverse, project_points


class Rig:
    """The state the fakes share: the tool pose, the gripper, and what was asked of them."""

    def __init__(self, reach: float = 1.2, fail_reads: tuple[int, ...] = ()):
        self.tool = np.array([0.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0])
        self.closed = False
        self.reach, self.moves, self.gripper_calls = reach, 0, []
        self.fail_reads, self.reads = set(fail_reads), 0
        self.reachable = None  # optional predicate on a pose
        self.interrupt_after_moves = None
        self.camera = default_camera(40, 71)

    def go(self, pose: np.ndarray) -> bool:
        if np.linalg.norm(pose[:3]) > self.reach or (self.reachable is not None and not self.reachable(pose)):
            return False
        self.moves += 1
        if self.interrupt_after_moves is not None and self.moves > self.interrupt_after_moves:
            raise KeyboardInterrupt  # the operator's Ctrl-C, mid-round
        self.tool = np.asarray(pose, float).copy()
        return True

    def image(self) -> np.ndarray:
        """RGB: grey, with a white disc at the tool's projection (bigger when the gripper is closed)."""
        cam = self.camera
        img = np.full((cam.height, cam.width, 3), 90, np.uint8)
        in_cam = pose_compose(pose_inverse(cam.camera_to_robot), self.tool)
        u, v = project_points(in_cam[:3], cam.K)
        cv2.circle(img, (int(round(u)), int(round(v))), 6 if self.closed else 3, (255, 255, 255), -1)
        return img


RIG = Rig()


def rtde_modules(rig: Rig) -> dict[str, types.ModuleType]:
    control, receive, io = (types.ModuleType(n) for n in ("rtde_control", "rtde_receive", "rtde_io"))

    class RTDEControlInterface:
        def __init__(self, host):
            if host == "unreachable":
                raise RuntimeError("One of the RTDE input registers is already in use! / connection timed out")

        def isPoseWithinSafetyLimits(self, pose):
            return bool(np.linalg.norm(pose[:3]) <= rig.reach)

        def moveL(self, pose, speed, acceleration):
            pose = np.asarray(pose, float)
            return rig.go(np.concatenate([pose[:3], Rotation.from_rotvec(pose[3:]).as_quat()]))

        def stopScript(self):
            pass

        def disconnect(self):
            pass

    class RTDEReceiveInterface:
        def __init__(self, host):
            pass

        def getActualTCPPose(self):
            return [*rig.tool[:3], *Rotation.from_quat(rig.tool[3:]).as_rotvec()]

        def disconnect(self):
            pass

    class RTDEIOInterface:
        def __init__(self, host):
            pass

        def setStandardDigitalOut(self, pin, value):
            rig.closed = bool(value)
            rig.gripper_calls.append((pin, value))
            return True

    control.RTDEControlInterface = RTDEControlInterface
    receive.RTDEReceiveInterface = RTDEReceiveInterface
    io.RTDEIOInterface = RTDEIOInterface
    return {"rtde_control": control, "rtde_receive": receive, "rtde_io": io}


def franky_module(rig: Rig) -> types.ModuleType:
    franky = types.ModuleType("franky")

    class FrankyException(Exception):
        pass

    class Affine:
        def __init__(self, translation, quaternion):
            self.translation, self.quaternion = np.asarray(translation, float), np.asarray(quaternion, float)

    class CartesianMotion:
        def __init__(self, target, reference):
            self.target = target

    class Robot:
        def __init__(self, host):
            if host == "unreachable":
                raise FrankyException("libfranka: Connection timeout")
            self.relative_dynamics_factor = 1.0

        def recover_from_errors(self):
            pass

        def move(self, motion):
            if not rig.go(np.concatenate([motion.target.translation, motion.target.quaternion])):
                raise FrankyException("libfranka: Motion aborted by reflex! [cartesian_reflex]")

        @property
        def current_cartesian_state(self):
            ee = Affine(rig.tool[:3], rig.tool[3:])
            return types.SimpleNamespace(pose=types.SimpleNamespace(end_effector_pose=ee))

    class Gripper:
        def __init__(self, host):
            pass

        def grasp(self, width, speed, force, epsilon_outer=0.005):
            rig.closed = True
            rig.gripper_calls.append(("grasp", width))

        def open(self, speed):
            rig.closed = False
            rig.gripper_calls.append(("open", speed))

    franky.Exception, franky.Affine, franky.CartesianMotion = FrankyException, Affine, CartesianMotion
    franky.Robot, franky.Gripper = Robot, Gripper
    franky.ReferenceType = types.SimpleNamespace(Absolute="absolute")
    return franky


def realsense_module(rig: Rig) -> types.ModuleType:
    rs = types.ModuleType("pyrealsense2")
    rs.stream = types.SimpleNamespace(color="color")
    rs.format = types.SimpleNamespace(rgb8="rgb8")
    starts = []

    class config:
        def enable_device(self, serial):
            if serial != "123":
                raise RuntimeError(f"No device connected with serial {serial}")

        def enable_stream(self, *args):
            self.args = args

    class _Frame:
        def __init__(self, image, t):
            self.image, self.t = image, t

        def __bool__(self):
            return True

        def get_data(self):
            return self.image

        def get_timestamp(self):
            return self.t

    class pipeline:
        def start(self, cfg):
            starts.append(cfg)
            cam = rig.camera
            intr = types.SimpleNamespace(fx=cam.K[0, 0], fy=cam.K[1, 1], ppx=cam.K[0, 2], ppy=cam.K[1, 2])
            stream = types.SimpleNamespace(
                as_video_stream_profile=lambda: types.SimpleNamespace(get_intrinsics=lambda: intr)
            )
            return types.SimpleNamespace(get_stream=lambda kind: stream)

        def wait_for_frames(self, timeout_ms=5000):
            rig.reads += 1
            if rig.reads in rig.fail_reads:
                raise RuntimeError("Frame didn't arrive within 5000")
            image = rig.image()
            return types.SimpleNamespace(get_color_frame=lambda: _Frame(image, 1000.0 * rig.reads))

        def stop(self):
            pass

    rs.config, rs.pipeline, rs.starts = config, pipeline, starts
    return rs


class FakeCamera:
    """A camera of the rig, named by import path (``tests.robot.fakes:FakeCamera`` via ``sys.modules``)."""

    def __init__(self, config=None, rig: Rig | None = None):
        self.rig = rig or RIG
        cam = self.rig.camera
        self.K, self.camera_to_robot, self.image_size = cam.K, cam.camera_to_robot, (cam.height, cam.width)
        self.t = 0.0

    def grab(self):
        from mfpose.robot import Capture

        self.t += 0.5
        return Capture(self.rig.image(), self.t)

    def close(self):
        pass
