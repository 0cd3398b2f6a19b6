"""Where tracked poses go besides the CSV: a ROS 2 bag, a live ROS system through rosbridge, a Rerun viewer.

Each output takes, per tracked frame, the frame, its :class:`~mfpose.tracker.tracker.PoseEstimate`, the
overlay image and a time stamp (ns since the epoch), and is closed at the end. Conventions:

- **Pose**: with a camera model (a dataset's, or the run's), the object's pose in the camera's optical
  frame (``camera_frame``, OpenCV axes: x right, y down, z forward), as ROS' ``*_optical_frame``s are;
  without one, the tracker's label pose in the frame ``mfpose_label`` (the object's pose relative to
  its origin pose O). Metres, xyzw quaternions. One pose per tracked frame, lost ones included: the
  ``confidence`` (``std_msgs/Float32``) and ``lost`` (``std_msgs/Bool``) topics say how far to trust it.
- **Topics**: ``/mfpose/pose`` (``geometry_msgs/PoseStamped``), ``/tf`` (``tf2_msgs/TFMessage``: camera
  frame -> object frame, named after the object), ``/tf_static`` (robot frame -> camera frame, from
  ``camera_to_robot``, once, when known), ``/mfpose/confidence``, ``/mfpose/lost`` and
  ``/mfpose/overlay/compressed`` (``sensor_msgs/CompressedImage``, JPEG).
- **A library** (``mfpose track LIB``): each object's ``pose``, ``confidence`` and ``lost`` under
  ``/mfpose/<name>/`` and ``/tf`` to the frame ``<name>`` on the frames it is found; ``/mfpose/<name>/lost``
  alone (true) on the others; one overlay with every object.
- **Rerun**: ``world/camera`` (the camera's pose and pinhole), ``world/camera/image`` (the overlay),
  ``world/camera/mask``, ``world/camera/object`` (the pose, with its axes), ``confidence`` and
  ``latency_ms/<stage>`` scalars, on the timeline ``frame``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

LABEL_FRAME = "mfpose_label"


class OutputError(RuntimeError):
    """An output that cannot be opened; the message names it."""


def _require(module: str, option: str, extra: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise OutputError(f"{option} needs the {module} package: pip install 'mfpose[{extra}]'") from None


@dataclass
class Frames:
    """The frame names the outputs use."""

    camera: str = "camera"
    robot: str = "base"
    object: str = "object"


def _stamp(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def _geometry(pose: np.ndarray) -> tuple[dict, dict]:
    x, y, z, qx, qy, qz, qw = (float(v) for v in pose)
    return {"x": x, "y": y, "z": z}, {"x": qx, "y": qy, "z": qz, "w": qw}


def pose_message(pose: np.ndarray, stamp_ns: int, frame_id: str) -> dict:
    """``geometry_msgs/PoseStamped`` as a dict (ROS 2 field names)."""
    position, orientation = _geometry(pose)
    return {
        "header": {"stamp": _stamp(stamp_ns), "frame_id": frame_id},
        "pose": {"position": position, "orientation": orientation},
    }


def tf_message(pose: np.ndarray, stamp_ns: int, parent: str, child: str) -> dict:
    """``tf2_msgs/TFMessage`` with one transform ``parent -> child`` as a dict."""
    translation, rotation = _geometry(pose)
    return {
        "transforms": [
            {
                "header": {"stamp": _stamp(stamp_ns), "frame_id": parent},
                "child_frame_id": child,
                "transform": {"translation": translation, "rotation": rotation},
            }
        ]
    }


def jpeg(image: np.ndarray, quality: int = 85) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes()


TOPIC_TYPES = {  # by the topic's last part(s): /mfpose/pose, /mfpose/<object>/pose, ...
    "pose": "geometry_msgs/msg/PoseStamped",
    "tf": "tf2_msgs/msg/TFMessage",
    "tf_static": "tf2_msgs/msg/TFMessage",
    "confidence": "std_msgs/msg/Float32",
    "lost": "std_msgs/msg/Bool",
    "overlay/compressed": "sensor_msgs/msg/CompressedImage",
}


def topic_type(topic: str) -> str:
    """The ROS 2 type of one of the outputs' topics.

    >>> topic_type("/mfpose/mug/pose"), topic_type("/tf")
    ('geometry_msgs/msg/PoseStamped', 'tf2_msgs/msg/TFMessage')
    """
    for suffix, msgtype in TOPIC_TYPES.items():
        if topic == f"/{suffix}" or topic.endswith(f"/{suffix}") and suffix not in ("tf", "tf_static"):
            return msgtype
    raise KeyError(f"{topic}: not one of mfpose's topics")


class Published:
    """What one frame sends: ``(topic, message dict)`` rows, shared by the bag and rosbridge; the
    object's topics under ``prefix``."""

    def __init__(self, frames: Frames, camera=None, object_name: str | None = None, prefix: str = "/mfpose"):
        self.frames, self.camera, self.object_name, self.prefix = frames, camera, object_name, prefix
        self.static_sent = False

    def messages(self, estimate, overlay: np.ndarray | None, stamp_ns: int) -> list[tuple[str, dict]]:
        """The ``(topic, message)`` rows for one frame (``/tf_static`` with the first)."""
        rows = self.static(stamp_ns) + self.object_messages(estimate, stamp_ns)
        if overlay is not None:
            rows.append(self.overlay_message(overlay, stamp_ns))
        return rows

    def static(self, stamp_ns: int) -> list[tuple[str, dict]]:
        """``/tf_static`` (robot -> camera) the first time, when the camera is known; then nothing."""
        f, first = self.frames, not self.static_sent
        self.static_sent = True
        if not first or self.camera is None:
            return []
        return [("/tf_static", tf_message(self.camera.camera_to_robot, stamp_ns, f.robot, f.camera))]

    def object_messages(self, estimate, stamp_ns: int) -> list[tuple[str, dict]]:
        """The object's pose, ``/tf``, confidence and lost flag."""
        f, p = self.frames, self.prefix
        pose_cam = None if self.camera is None else self.camera.in_camera(estimate.pose, self.object_name)
        pose, parent = (estimate.pose, LABEL_FRAME) if pose_cam is None else (pose_cam, f.camera)
        return [
            (f"{p}/pose", pose_message(pose, stamp_ns, parent)),
            ("/tf", tf_message(pose, stamp_ns, parent, f.object)),
            (f"{p}/confidence", {"data": float(estimate.confidence)}),
            (f"{p}/lost", {"data": bool(estimate.lost)}),
        ]

    def overlay_message(self, overlay: np.ndarray, stamp_ns: int, topic: str = "/mfpose/overlay/compressed"):
        header = {"stamp": _stamp(stamp_ns), "frame_id": self.frames.camera}
        return (topic, {"header": header, "format": "jpeg", "data": jpeg(overlay)})


class LibraryPublished:
    """What one frame of a library's tracking sends: for each object found, its pose, confidence and
    lost flag on ``/mfpose/<name>/...`` and ``/tf`` to the frame ``<name>``; for each object not found,
    ``/mfpose/<name>/lost`` true; one overlay with every object. ``objects``: library name -> the
    object (its origin pose in the camera model)."""

    def __init__(self, frames: Frames, camera, objects: dict[str, str]):
        self.objects = {
            name: Published(Frames(frames.camera, frames.robot, name), camera, obj, prefix=f"/mfpose/{name}")
            for name, obj in objects.items()
        }
        self.frames, self.camera = frames, camera

    def messages(self, found: list, overlay: np.ndarray | None, stamp_ns: int) -> list[tuple[str, dict]]:
        by_name = {e.object: e for e in found}
        first = next(iter(self.objects.values()))
        rows = first.static(stamp_ns)
        for name, published in self.objects.items():
            if name in by_name:
                rows += published.object_messages(by_name[name], stamp_ns)
            else:
                rows.append((f"{published.prefix}/lost", {"data": True}))
        if overlay is not None:
            rows.append(first.overlay_message(overlay, stamp_ns))
        return rows


def _typed(typestore, msgtype: str, value):
    """A message dict as the ``rosbags`` typestore's dataclass of ``msgtype`` (nested types followed)."""
    cls = typestore.types[msgtype]
    fields = typestore.get_msgdef(msgtype).fields
    kwargs = {}
    for name, (kind, detail) in fields:
        v = value[name]
        if kind.name == "NAME":  # a nested message
            kwargs[name] = _typed(typestore, detail, v)
        elif kind.name == "SEQUENCE" and detail[0][0].name == "NAME":
            kwargs[name] = [_typed(typestore, detail[0][1], item) for item in v]
        elif isinstance(v, bytes):
            kwargs[name] = np.frombuffer(v, np.uint8)
        else:
            kwargs[name] = v
    return cls(**kwargs)


class RosBagOutput:
    """A ROS 2 bag (``rosbags``) at ``folder``: the topics of :class:`Published`."""

    def __init__(self, folder: Path, published: Published):
        from rosbags.rosbag2 import Writer
        from rosbags.typesys import Stores, get_typestore

        self.folder, self.published = Path(folder), published
        if self.folder.exists():
            raise OutputError(f"{self.folder}: the ROS bag folder exists already; name a new one")
        self.typestore = get_typestore(Stores.ROS2_HUMBLE)
        self.writer = Writer(self.folder, version=9)
        self.writer.open()
        self.connections, self.count = {}, 0

    def write(self, frame, estimate, overlay, stamp_ns: int) -> None:
        for topic, msg in self.published.messages(estimate, overlay, stamp_ns):
            msgtype = topic_type(topic)
            if topic not in self.connections:
                self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.typestore)
            data = self.typestore.serialize_cdr(_typed(self.typestore, msgtype, msg), msgtype)
            self.writer.write(self.connections[topic], stamp_ns, data)
        self.count += 1

    def close(self) -> None:
        self.writer.close()

    def describe(self) -> dict:
        return {"ros_bag": str(self.folder), "frames": self.count}


def ros1_message(msg):
    """A ROS 2 message dict as ROS 1 has it: time stamps ``secs`` / ``nsecs`` (headers' ``seq`` is optional)."""
    if isinstance(msg, dict):
        renamed = {"sec": "secs", "nanosec": "nsecs"}
        return {renamed.get(k, k): ros1_message(v) for k, v in msg.items()}
    if isinstance(msg, list):
        return [ros1_message(v) for v in msg]
    return msg


class RosbridgeOutput:
    """Publishes the topics of :class:`Published` to a ROS 1 or 2 system through rosbridge (``roslibpy``)."""

    def __init__(self, address: str, published: Published, ros_version: int = 2, timeout_s: float = 5.0):
        roslibpy = _require("roslibpy", "--rosbridge", "ros")

        host, _, port = address.rpartition(":")
        if not host or not port.isdigit():
            raise OutputError(f"--rosbridge {address!r} must be HOST:PORT, e.g. localhost:9090")
        if ros_version not in (1, 2):
            raise OutputError(f"--ros-version {ros_version}: rosbridge speaks to ROS 1 or 2")
        self.address, self.published, self.count, self.ros_version = address, published, 0, ros_version
        self.ros = roslibpy.Ros(host=host, port=int(port))
        try:
            self.ros.run(timeout=timeout_s)
        except Exception as e:  # roslibpy raises its own timeout and twisted's connection errors
            raise OutputError(f"rosbridge at ws://{address} cannot be reached ({type(e).__name__}: {e})") from None
        self.topics = {}
        self.roslibpy = roslibpy

    def write(self, frame, estimate, overlay, stamp_ns: int) -> None:
        import base64

        for topic, msg in self.published.messages(estimate, overlay, stamp_ns):
            if topic not in self.topics:
                ros_type = topic_type(topic).replace("/msg/", "/")
                self.topics[topic] = self.roslibpy.Topic(self.ros, topic, ros_type)
                self.topics[topic].advertise()
            if "data" in msg and isinstance(msg["data"], bytes):  # rosbridge sends uint8[] as base64
                msg = {**msg, "data": base64.b64encode(msg["data"]).decode()}
            self.topics[topic].publish(self.roslibpy.Message(ros1_message(msg) if self.ros_version == 1 else msg))
        self.count += 1

    def close(self) -> None:
        for t in self.topics.values():
            t.unadvertise()
        self.ros.close()

    def describe(self) -> dict:
        return {"rosbridge": f"ws://{self.address}", "frames": self.count}


class RerunOutput:
    """Logs each frame to Rerun: spawned viewer (``spawn``) and/or a recording file (``save``)."""

    def __init__(self, camera=None, object_name: str | None = None, spawn: bool = False, save: Path | None = None):
        rr = _require("rerun", "--rerun", "viewer")
        self.rr, self.camera, self.object_name, self.count = rr, camera, object_name, 0
        self.save = None if save is None else Path(save)
        self.rec = rr.RecordingStream("mfpose_track")
        sinks = []
        if spawn:
            try:
                self.rec.spawn(connect=False)
            except Exception as e:  # no viewer binary or no display
                raise OutputError(f"--rerun: the Rerun viewer cannot be started ({e}); use --rerun-save FILE") from None
            sinks.append(rr.GrpcSink())  # the spawned viewer's default address
        if self.save is not None:
            self.save.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.save)))
        self.rec.set_sinks(*sinks)
        if camera is not None:
            h, w = camera.image_size
            c2r = camera.camera_to_robot
            self.rec.log(
                "world/camera",
                rr.Transform3D(translation=c2r[:3], rotation=rr.Quaternion(xyzw=c2r[3:])),
                rr.Pinhole(image_from_camera=camera.K, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF),
                static=True,
            )

    def write(self, frame, estimate, overlay, stamp_ns: int) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("frame", sequence=int(frame.index))
        rec.set_time("time", timestamp=stamp_ns * 1e-9)
        image = overlay if overlay is not None else frame.image
        rec.log("world/camera/image", rr.Image(image).compress(jpeg_quality=85))
        if estimate.mask is not None:
            rec.log("world/camera/mask", rr.SegmentationImage(estimate.mask.astype(np.uint8)))
        pose = None if self.camera is None else self.camera.in_camera(estimate.pose, self.object_name)
        if pose is not None:
            rec.log("world/camera/object", rr.Transform3D(translation=pose[:3], rotation=rr.Quaternion(xyzw=pose[3:])))
            rec.log(
                "world/camera/object/axes",
                rr.Arrows3D(vectors=0.05 * np.eye(3), colors=[[255, 0, 0], [0, 255, 0], [0, 0, 255]]),
            )
        rec.log("confidence", rr.Scalars(float(estimate.confidence)))
        for stage, ms in estimate.latency_ms.items():
            rec.log(f"latency_ms/{stage}", rr.Scalars(float(ms)))
        if estimate.lost:
            rec.log("events", rr.TextLog(f"{frame.name}: lost", level="WARN"))
        self.count += 1

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()

    def describe(self) -> dict:
        return {"rerun": None if self.save is None else str(self.save), "frames": self.count}
