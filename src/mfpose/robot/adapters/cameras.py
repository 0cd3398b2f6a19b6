"""Cameras: any OpenCV capture device and Intel RealSense (``pyrealsense2``), for collection and live tracking.

Named on the command line as ``opencv`` / ``opencv:INDEX`` and ``realsense`` / ``realsense:SERIAL``
(:func:`open_camera`; an import path ``package.module:Name`` names your own). A camera that stops
delivering frames is read again and then reopened, up to ``retries`` times, before it is given up with
one sentence; ``dropped`` and ``reconnects`` count what happened. ``calibration`` (option) is a JSON
file with ``K`` (3x3, OpenCV) and ``camera_to_robot`` (the camera's pose in the robot frame, from a
hand-eye calibration; needed to collect, not to track). A RealSense reads ``K`` from the device.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from mfpose.io import read_json_object
from mfpose.robot.adapters import optional_import
from mfpose.robot.interface import Capture, RobotError, build, load_driver


def read_calibration(path: str | Path | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``(K, camera_to_robot)`` from a calibration JSON (either may be absent); a :class:`RobotError` naming it."""
    if path is None:
        return None, None
    doc = read_json_object(path, RobotError)
    K, c2r = doc.get("K"), doc.get("camera_to_robot")
    try:
        K = None if K is None else np.asarray(K, float).reshape(3, 3)
        c2r = None if c2r is None else np.asarray(c2r, float).reshape(7)
    except (TypeError, ValueError):
        raise RobotError(f"{path}: 'K' must be 3x3 and 'camera_to_robot' 7 numbers x,y,z,qx,qy,qz,qw") from None
    if c2r is not None:
        c2r[3:] /= np.linalg.norm(c2r[3:])
    return K, c2r


class _Retrying:
    """Read again, then reopen, up to ``retries`` times; count dropped frames and reconnects."""

    retries: int
    name: str

    def grab(self) -> Capture:
        for attempt in range(2 * self.retries + 1):
            shot = self._read()
            if shot is not None:
                return shot
            self.dropped += 1
            if attempt % 2 == 1:  # every second failure: reopen the device
                self.reconnects += 1
                self._reopen()
        raise RobotError(
            f"{self.name} returns no frames ({self.dropped} dropped, {self.reconnects} reconnects); is it unplugged?"
        )


class OpenCVCamera(_Retrying):
    """A camera OpenCV opens by index (``cv2.VideoCapture(index)``); RGB frames."""

    def __init__(self, config=None, index: int = 0, calibration=None, retries: int = 3, width=None, height=None):
        self.cv2 = optional_import("cv2", "opencv-python-headless", "dev")
        self.index, self.retries, self.size_wanted = int(index), int(retries), (width, height)
        self.name = f"camera {self.index} (OpenCV)"
        self.dropped = self.reconnects = 0
        self.K, self.camera_to_robot = read_calibration(calibration)
        self.t0 = time.monotonic()  # stamps: seconds since the camera was opened, across reconnects
        self._open()
        first = self.grab()
        self.image_size = first.image.shape[:2]
        self._pending = first

    def _open(self) -> None:
        self.capture = self.cv2.VideoCapture(self.index)
        if not self.capture.isOpened():
            raise RobotError(f"{self.name} cannot be opened: no such device, or it is in use")
        w, h = self.size_wanted
        if w and h:
            self.capture.set(self.cv2.CAP_PROP_FRAME_WIDTH, int(w))
            self.capture.set(self.cv2.CAP_PROP_FRAME_HEIGHT, int(h))

    def _read(self) -> Capture | None:
        pending, self._pending = getattr(self, "_pending", None), None
        if pending is not None:
            return pending
        ok, bgr = self.capture.read()
        if not ok or bgr is None:
            return None
        return Capture(self.cv2.cvtColor(bgr, self.cv2.COLOR_BGR2RGB), time.monotonic() - self.t0)

    def _reopen(self) -> None:
        self.capture.release()
        try:
            self._open()
        except RobotError:
            pass  # counted; the next read fails and tries again

    def close(self) -> None:
        self.capture.release()


class RealSenseCamera(_Retrying):
    """An Intel RealSense colour stream (``pyrealsense2``), with the device's own intrinsics."""

    def __init__(
        self, config=None, serial=None, width=640, height=480, fps=30, calibration=None, retries=3, timeout_ms=2000
    ):
        self.rs = optional_import("pyrealsense2", "pyrealsense2", "realsense")
        self.serial, self.stream = serial, (int(width), int(height), int(fps))
        self.retries, self.timeout_ms = int(retries), int(timeout_ms)
        self.name = f"RealSense {serial}" if serial else "the RealSense camera"
        self.dropped = self.reconnects = 0
        K, self.camera_to_robot = read_calibration(calibration)
        self._open()
        self.K = K if K is not None else self._intrinsics()
        self.image_size = (self.stream[1], self.stream[0])

    def _open(self) -> None:
        rs = self.rs
        w, h, fps = self.stream
        try:
            self.pipeline, cfg = rs.pipeline(), rs.config()
            if self.serial:
                cfg.enable_device(str(self.serial))
            cfg.enable_stream(rs.stream.color, w, h, rs.format.rgb8, fps)
            self.profile = self.pipeline.start(cfg)
        except RuntimeError as e:
            raise RobotError(f"{self.name} cannot be started: {e}") from None

    def _intrinsics(self) -> np.ndarray:
        i = self.profile.get_stream(self.rs.stream.color).as_video_stream_profile().get_intrinsics()
        return np.array([[i.fx, 0, i.ppx], [0, i.fy, i.ppy], [0, 0, 1.0]])

    def _read(self) -> Capture | None:
        try:
            frames = self.pipeline.wait_for_frames(self.timeout_ms)
        except RuntimeError:  # a timeout: the frame was dropped
            return None
        color = frames.get_color_frame()
        if not color:
            return None
        return Capture(np.asanyarray(color.get_data()).copy(), color.get_timestamp() / 1000.0)

    def _reopen(self) -> None:
        try:
            self.pipeline.stop()
            self._open()
        except (RuntimeError, RobotError):
            pass

    def close(self) -> None:
        try:
            self.pipeline.stop()
        except RuntimeError:
            pass


BUILT_IN = {"opencv": (OpenCVCamera, "index"), "realsense": (RealSenseCamera, "serial")}


def camera_factory(spec: str) -> tuple[type, dict]:
    """``(factory, options)`` for ``opencv[:INDEX]``, ``realsense[:SERIAL]`` or ``package.module:Name``.

    >>> camera_factory("opencv:2")[1]
    {'index': 2}
    """
    name, _, arg = spec.partition(":")
    if name in BUILT_IN:
        factory, key = BUILT_IN[name]
        return factory, ({} if not arg else {key: int(arg) if key == "index" and arg.isdigit() else arg})
    return load_driver(spec, "--camera"), {}


def open_camera(spec: str, config=None, options: dict | None = None, for_collection: bool = False):
    """The camera named by ``spec`` with ``options``; collection also needs ``K`` and ``camera_to_robot``."""
    factory, implied = camera_factory(spec)
    camera = build(factory, config, {**implied, **(options or {})}, spec, "--camera")
    if for_collection:
        missing = [a for a in ("K", "camera_to_robot") if getattr(camera, a, None) is None]
        if missing:
            camera.close()
            raise RobotError(
                f"--camera {spec} has no {' and no '.join(missing)}: --camera-option calibration=FILE "
                "(JSON with K and camera_to_robot, a hand-eye calibration)"
            )
    return camera
