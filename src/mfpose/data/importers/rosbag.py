"""Import ROS 1 and ROS 2 bags (with the pure-Python ``rosbags`` library) as an mfpose dataset.

A bag holds an image stream and the robot's end-effector pose E, either as a pose topic or as a frame
pair of the TF tree. Conventions:

- **Images**: ``sensor_msgs/Image`` (``rgb8``, ``bgr8``, ``mono8``, ``rgba8``, ``bgra8``) or
  ``sensor_msgs/CompressedImage`` (JPEG / PNG), all of one size; written as ``images/<object>/r<round>/<n>.jpg``.
- **Poses E**: ``geometry_msgs/PoseStamped`` (also ``PoseWithCovarianceStamped``, ``TransformStamped`` and
  ``nav_msgs/Odometry``) on ``pose_topic``, or the transform of ``tf_child`` in ``tf_parent`` composed along
  the TF tree from every ``tf2_msgs/TFMessage`` topic (``*tf_static`` topics hold static transforms).
  Positions in metres, quaternions xyzw, as ROS has them.
- **Time**: each message's ``header.stamp`` (the bag's record time when the stamp is zero). Each image
  takes the pose nearest in time; an image with no pose within ``tolerance`` seconds (on every moving TF
  edge) is left out and counted. ``t`` in ``frames.csv`` is seconds since the earliest bag start.
- **Rounds**: by time ranges ``"t0-t1,t2-t3"`` (seconds since the earliest bag start; images outside every
  range are left out), else one round per bag file. A round's D is ``round_origin``: ``"first"`` (E of its
  first synchronised frame) or a pose ``"x,y,z,qx,qy,qz,qw"`` for every round. Labels are
  ``relative_object_pose(E, D)`` (no O: the object's origin pose is unknown on a real robot, so the label is
  the object's motion in the robot frame, identical to the gripper's), split 75/10/15 % per round, seeded.
- ``dataset.json`` has no camera model (``K``, ``camera_to_robot``) and no origin pose: a bag does not say.

Bad input raises :class:`~mfpose.data.importers.ImporterError`: a missing topic (naming the topics that
are there), a pose stream that never overlaps the images in time, a corrupt image (naming bag and time).
"""

from __future__ import annotations

import shutil
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mfpose.data.dataset import NOCLASS, Frame, Round, new_info, write_frames_csv
from mfpose.data.importers import ImporterError, format_list, parse_pose_text, prepare_out, random_splits
from mfpose.geometry import pose_compose, pose_inverse, quat_normalize, relative_object_pose
from mfpose.io import write_image, write_json

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TransformStamped",
    "nav_msgs/msg/Odometry",
)
TF_TYPE = "tf2_msgs/msg/TFMessage"
ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "8uc1": 1, "rgba8": 4, "bgra8": 4, "8uc3": 3}


@dataclass
class PoseStream:
    """Time-stamped poses: ``times`` (ns, sorted) and ``poses`` ``(N, 7)``."""

    times: np.ndarray
    poses: np.ndarray

    def nearest(self, t: int) -> tuple[np.ndarray, float]:
        """The pose nearest to time ``t`` (ns) and its distance in seconds."""
        i = int(np.searchsorted(self.times, t))
        cands = [j for j in (i - 1, i) if 0 <= j < len(self.times)]
        j = min(cands, key=lambda j: abs(int(self.times[j]) - t))
        return self.poses[j], abs(int(self.times[j]) - t) / 1e9


@dataclass
class TfTree:
    """TF edges ``(parent, child)``: moving ones as :class:`PoseStream`, static ones as one pose."""

    dynamic: dict[tuple[str, str], PoseStream] = field(default_factory=dict)
    static: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)

    def frames(self) -> list[str]:
        return sorted({f for e in [*self.dynamic, *self.static] for f in e})

    def path(self, parent: str, child: str) -> list[tuple[tuple[str, str], bool]] | None:
        """Edges from ``parent`` to ``child`` as ``(edge, forward)``; ``None`` when they are not connected."""
        adj: dict[str, list] = {}
        for e in [*self.dynamic, *self.static]:
            adj.setdefault(e[0], []).append((e[1], e, True))
            adj.setdefault(e[1], []).append((e[0], e, False))
        prev: dict[str, tuple] = {parent: None}
        queue = deque([parent])
        while queue:
            f = queue.popleft()
            for g, e, fwd in adj.get(f, []):
                if g not in prev:
                    prev[g] = (f, e, fwd)
                    queue.append(g)
        if child not in prev:
            return None
        out, f = [], child
        while prev[f] is not None:
            g, e, fwd = prev[f]
            out.append((e, fwd))
            f = g
        return out[::-1]


def _stamp(msg, log_time: int) -> int:
    header = getattr(msg, "header", None)
    if header is None:
        return log_time
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return ns if ns > 0 else log_time


def _pose_of(msg, msgtype: str) -> np.ndarray:
    if msgtype == "geometry_msgs/msg/TransformStamped":
        tr = msg.transform
        p, q = tr.translation, tr.rotation
    else:
        pose = (
            msg.pose.pose
            if msgtype in ("geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry")
            else msg.pose
        )
        p, q = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z, q.x, q.y, q.z, q.w], dtype=np.float64)


def decode_image(msg, msgtype: str, where: str) -> np.ndarray:
    """RGB ``(H, W, 3)`` or grey ``(H, W)`` uint8 of an Image / CompressedImage message; ``where`` names it
    in errors."""
    import cv2

    if msgtype == "sensor_msgs/msg/CompressedImage":
        buf = np.frombuffer(bytes(msg.data), np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if len(buf) else None
        if img is None or img.dtype != np.uint8:
            raise ImporterError(f"{where}: compressed image ({msg.format or 'unknown format'}) cannot be decoded")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
        return img
    enc = str(msg.encoding).lower()
    if enc not in ENCODINGS:
        raise ImporterError(f"{where}: image encoding {msg.encoding!r} is not supported ({', '.join(ENCODINGS)})")
    ch, h, w, step = ENCODINGS[enc], int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h <= 0 or w <= 0 or step < w * ch or len(data) < h * step:
        raise ImporterError(
            f"{where}: corrupt image message ({w}x{h} {enc}, step {step}, but {len(data)} bytes of data)"
        )
    img = data[: h * step].reshape(h, step)[:, : w * ch].reshape(h, w, ch)
    if ch == 1:
        return img[..., 0].copy()
    if enc.startswith("bgr"):
        img = img[..., 2::-1] if ch == 3 else img[..., [2, 1, 0]]
    return np.ascontiguousarray(img[..., :3])


def parse_rounds(text: str) -> list[tuple[float, float]]:
    """``"t0-t1,t2-t3"`` (seconds) as ``[(t0, t1), (t2, t3)]``; :class:`ImporterError` when malformed.

    >>> parse_rounds("0-10.5, 12-20")
    [(0.0, 10.5), (12.0, 20.0)]
    """
    out = []
    for part in [p.strip() for p in text.split(",") if p.strip()]:
        try:
            a, b = (float(v) for v in part.split("-"))
        except ValueError:
            raise ImporterError(f"--rounds part {part!r} is not a time range t0-t1 in seconds") from None
        if not b > a:
            raise ImporterError(f"--rounds range {part!r} ends before it starts")
        out.append((a, b))
    if not out:
        raise ImporterError(f"--rounds {text!r} names no time range")
    for (a0, b0), (a1, b1) in zip(sorted(out), sorted(out)[1:]):
        if a1 < b0:
            raise ImporterError(f"--rounds ranges {a0:g}-{b0:g} and {a1:g}-{b1:g} overlap")
    return out


def _topics(reader) -> dict[str, str]:
    return {c.topic: c.msgtype for c in reader.connections}


def _open(bag: Path):
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    if not bag.exists():
        raise ImporterError(f"{bag}: no such bag file or folder")
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, Exception) as e:  # rosbags raises several unrelated types for unreadable bags
        raise ImporterError(f"{bag}: cannot be read as a ROS 1 or ROS 2 bag ({e})") from None
    return reader


def _describe(topics: dict[str, str]) -> str:
    return format_list([f"{t} ({m})" for t, m in sorted(topics.items())], 20) or "none"


@dataclass
class _ImageRef:
    bag: int
    t: int  # ns


def import_rosbag(
    bags: Sequence[str | Path],
    out: str | Path,
    image_topic: str,
    object_name: str,
    pose_topic: str | None = None,
    tf_parent: str | None = None,
    tf_child: str | None = None,
    tolerance: float = 0.02,
    rounds: str | None = None,
    round_origin: str = "first",
    seed: int = 0,
) -> dict:
    """Import ``bags`` into the new dataset folder ``out`` (see the module docstring for the conventions).

    Returns a summary: ``object``, ``frames``, ``rounds`` (per round: frames, D), ``splits``, ``skipped``.
    """
    bags = [Path(b) for b in bags]
    if not bags:
        raise ImporterError("no bag given")
    if (pose_topic is None) == (tf_parent is None or tf_child is None):
        raise ImporterError("give either --pose-topic or both --tf-parent and --tf-child")
    if not object_name or object_name == NOCLASS or "/" in object_name:
        raise ImporterError(f"--object {object_name!r} is not a usable object name")
    if tolerance <= 0:
        raise ImporterError(f"--tolerance must be positive, not {tolerance}")
    ranges = parse_rounds(rounds) if rounds else None
    D_given = None if round_origin == "first" else parse_pose_text(round_origin, "--round-origin")
    strip = lambda f: f.lstrip("/")  # noqa: E731  (ROS 1 frame ids may carry a leading slash)

    # Pass 1: the pose stream (or TF tree) of all bags and the image time stamps.
    samples: list[tuple[int, np.ndarray]] = []
    tree = TfTree()
    tf_samples: dict[tuple[str, str], list] = {}
    images: list[_ImageRef] = []
    image_types: dict[int, str] = {}
    start, pose_found, all_topics = None, False, {}
    for bi, bag in enumerate(bags):
        reader = _open(bag)
        try:
            topics = _topics(reader)
            all_topics[bag] = topics
            start = reader.start_time if start is None else min(start, reader.start_time)
            if image_topic not in topics:
                raise ImporterError(f"{bag}: no topic {image_topic}; its topics are {_describe(topics)}")
            if topics[image_topic] not in IMAGE_TYPES:
                raise ImporterError(
                    f"{bag}: topic {image_topic} is {topics[image_topic]}, not an Image or CompressedImage"
                )
            image_types[bi] = topics[image_topic]
            if pose_topic is not None:
                if pose_topic in topics:
                    if topics[pose_topic] not in POSE_TYPES:
                        raise ImporterError(
                            f"{bag}: topic {pose_topic} is {topics[pose_topic]}, not one of {', '.join(POSE_TYPES)}"
                        )
                    pose_found = True
                wanted = {image_topic, pose_topic}
            else:
                wanted = {image_topic} | {t for t, m in topics.items() if m == TF_TYPE}
                pose_found = pose_found or any(m == TF_TYPE for m in topics.values())
            conns = [c for c in reader.connections if c.topic in wanted]
            for conn, log_time, raw in reader.messages(connections=conns):
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as e:  # noqa: BLE001  (any decoding failure is a corrupt message)
                    raise ImporterError(
                        f"{bag}: message on {conn.topic} at t={(log_time - start) / 1e9:.3f} s cannot be decoded ({e})"
                    ) from None
                if conn.topic == image_topic:
                    images.append(_ImageRef(bi, _stamp(msg, log_time)))
                elif conn.msgtype == TF_TYPE:
                    static = conn.topic.endswith("tf_static")
                    for tr in msg.transforms:
                        edge = (strip(tr.header.frame_id), strip(tr.child_frame_id))
                        pose = _pose_of(tr, "geometry_msgs/msg/TransformStamped")
                        if static:
                            tree.static[edge] = pose
                        else:
                            tf_samples.setdefault(edge, []).append((_stamp(tr, log_time), pose))
                else:
                    samples.append((_stamp(msg, log_time), _pose_of(msg, conn.msgtype)))
        finally:
            reader.close()
    if not pose_found:
        what = f"no topic {pose_topic}" if pose_topic else "no tf2_msgs/TFMessage topic"
        raise ImporterError(
            f"{format_list([str(b) for b in bags])}: {what}; the topics are {_describe(all_topics[bags[0]])}"
        )
    if not images:
        raise ImporterError(f"{format_list([str(b) for b in bags])}: topic {image_topic} has no messages")
    unique = {(i.bag, i.t): i for i in images}
    skipped_duplicates = len(images) - len(unique)
    images = list(unique.values())

    # The pose of E at any time: nearest sample (pose topic) or the TF chain of nearest samples.
    def stream(s: list) -> PoseStream:
        s = sorted(s, key=lambda x: x[0])
        return PoseStream(np.array([t for t, _ in s], np.int64), np.stack([p for _, p in s]))

    if pose_topic is not None:
        if not samples:
            raise ImporterError(f"{format_list([str(b) for b in bags])}: topic {pose_topic} has no messages")
        poses = stream(samples)
        span = (int(poses.times[0]), int(poses.times[-1]))

        def lookup(t: int) -> tuple[np.ndarray, float]:
            return poses.nearest(t)
    else:
        tree.dynamic = {e: stream(s) for e, s in tf_samples.items()}
        parent, child = strip(tf_parent), strip(tf_child)
        chain = tree.path(parent, child)
        if chain is None:
            raise ImporterError(
                f"{format_list([str(b) for b in bags])}: the TF topics connect no frame {child!r} to "
                f"{parent!r}; their frames are {format_list(tree.frames(), 30) or 'none'}"
            )
        moving = [e for e, _ in chain if e in tree.dynamic]
        span = (
            max((int(tree.dynamic[e].times[0]) for e in moving), default=-(2**62)),
            min((int(tree.dynamic[e].times[-1]) for e in moving), default=2**62),
        )

        def lookup(t: int) -> tuple[np.ndarray, float]:
            pose, dt = np.array([0, 0, 0, 0, 0, 0, 1.0]), 0.0
            for e, fwd in chain:
                if e in tree.dynamic:
                    p, d = tree.dynamic[e].nearest(t)
                    dt = max(dt, d)
                else:
                    p = tree.static[e]
                pose = pose_compose(pose, p if fwd else pose_inverse(p))
            return pose, dt

    rel = lambda t: (t - start) / 1e9  # noqa: E731
    t_img = (min(i.t for i in images), max(i.t for i in images))
    if span[0] > t_img[1] + tolerance * 1e9 or span[1] < t_img[0] - tolerance * 1e9 or span[0] > span[1]:
        raise ImporterError(
            f"{format_list([str(b) for b in bags])}: the pose stream (t={rel(span[0]):.3f}..{rel(span[1]):.3f} s) "
            f"never overlaps the images on {image_topic} (t={rel(t_img[0]):.3f}..{rel(t_img[1]):.3f} s)"
        )

    # Synchronise and assign rounds.
    skipped = {"no_pose_within_tolerance": 0, "outside_rounds": 0, "duplicate_stamp": skipped_duplicates}
    synced: dict[int, list[tuple[_ImageRef, np.ndarray]]] = {}
    nearest_dt = float("inf")
    for ref in sorted(images, key=lambda r: (r.t, r.bag)):
        E, dt = lookup(ref.t)
        nearest_dt = min(nearest_dt, dt)
        if dt > tolerance:
            skipped["no_pose_within_tolerance"] += 1
            continue
        if ranges is None:
            rnd = ref.bag + 1
        else:
            rnd = next((k + 1 for k, (a, b) in enumerate(ranges) if a <= rel(ref.t) <= b), None)
            if rnd is None:
                skipped["outside_rounds"] += 1
                continue
        E = E.copy()
        E[3:] = quat_normalize(E[3:])
        synced.setdefault(rnd, []).append((ref, E))
    if not synced:
        if skipped["no_pose_within_tolerance"] == len(images):
            raise ImporterError(
                f"{format_list([str(b) for b in bags])}: no image on {image_topic} has a pose within "
                f"--tolerance {tolerance:g} s (the nearest is {nearest_dt:.3f} s away)"
            )
        raise ImporterError(
            f"{format_list([str(b) for b in bags])}: no synchronised image falls in the --rounds ranges"
        )
    if ranges is not None:
        empty = [f"{a:g}-{b:g}" for k, (a, b) in enumerate(ranges) if k + 1 not in synced]
        if empty:
            raise ImporterError(
                f"--rounds range{'s' if len(empty) > 1 else ''} {', '.join(empty)} hold no synchronised "
                f"image (the images span t={rel(t_img[0]):.3f}..{rel(t_img[1]):.3f} s)"
            )

    # Pass 2: decode and write the synchronised images (out was empty: on failure it is emptied again).
    out = prepare_out(out)
    try:
        return _write(
            bags,
            out,
            image_topic,
            image_types,
            object_name,
            synced,
            D_given,
            seed,
            start,
            skipped,
            {
                "bags": [str(b) for b in bags],
                "image_topic": image_topic,
                "pose_topic": pose_topic,
                "tf_parent": tf_parent,
                "tf_child": tf_child,
                "tolerance": tolerance,
                "rounds": rounds,
                "round_origin": round_origin,
                "seed": seed,
            },
        )
    except BaseException:
        for p in list(out.iterdir()):
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        raise


def _write(bags, out, image_topic, image_types, object_name, synced, D_given, seed, start, skipped, source) -> dict:
    wanted: dict[tuple[int, int], tuple[int, int]] = {}  # (bag, t) -> (round, index)
    for rnd, items in synced.items():
        for k, (ref, _) in enumerate(items):
            wanted.setdefault((ref.bag, ref.t), (rnd, k))
    size = None
    for bi, bag in enumerate(bags):
        reader = _open(bag)
        try:
            conns = [c for c in reader.connections if c.topic == image_topic]
            for conn, log_time, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                key = (bi, _stamp(msg, log_time))
                if key not in wanted:
                    continue
                rnd, k = wanted.pop(key)
                stamp = f"{key[1] // 10**9}.{key[1] % 10**9:09d}"
                where = f"{bag} topic {image_topic} at t={(key[1] - start) / 1e9:.3f} s (stamp {stamp})"
                img = decode_image(msg, image_types[bi], where)
                if size is None:
                    size = img.shape[:2]
                elif img.shape[:2] != size:
                    raise ImporterError(
                        f"{where}: image is {img.shape[0]}x{img.shape[1]}, earlier ones {size[0]}x{size[1]}"
                    )
                write_image(out / "images" / object_name / f"r{rnd}" / f"{k:05d}.jpg", img)
        finally:
            reader.close()

    rng = np.random.default_rng(seed)
    frames, rounds, summary = [], [], {}
    for rnd in sorted(synced):
        items = synced[rnd]
        E = np.stack([e for _, e in items])
        D = E[0] if D_given is None else D_given
        labels = relative_object_pose(E, np.broadcast_to(D, E.shape))
        splits = random_splits(len(items), rng)
        rounds.append(
            Round(
                object=object_name,
                round=rnd,
                environment="real",
                grasp="",
                D=D.tolist(),
                targets=len(items),
                reached=len(items),
                extra={"round_origin": "first frame" if D_given is None else "given"},
            )
        )
        for k, ((ref, _), e, label, split) in enumerate(zip(items, E, labels, splits)):
            frames.append(
                Frame(
                    frame_id=f"r{rnd}_{k:05d}",
                    image=f"images/{object_name}/r{rnd}/{k:05d}.jpg",
                    object=object_name,
                    class_id=1,
                    round=rnd,
                    environment="real",
                    split=split,
                    ee_pose=e,
                    pose=label,
                    t=(ref.t - start) / 1e9,
                )
            )
        summary[rnd] = {"frames": len(items), "D": D.tolist()}
    info = new_info([NOCLASS, object_name], size, None, None, {object_name: None}, source="rosbag", rosbag=source)
    write_json(out / "rounds.json", {"rounds": [r.to_json() for r in rounds]})
    write_frames_csv(out / "frames.csv", frames)
    write_json(out / "dataset.json", info)
    return {
        "object": object_name,
        "frames": len(frames),
        "rounds": summary,
        "skipped": skipped,
        "splits": {s: sum(f.split == s for f in frames) for s in ("train", "val", "test")},
    }


__all__ = ["import_rosbag", "decode_image", "parse_rounds", "PoseStream", "TfTree"]
