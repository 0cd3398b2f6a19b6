"""The tracker's outputs: a ROS 2 bag read back with rosbags, a Rerun recording read back, rosbridge
publishing to a fake server; and live cameras that drop frames and reconnect."""

import importlib.util
import json
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.tracker.sources import CameraSource, SourceError, open_source
from mfpose.tracker.track import summary_path

runner = CliRunner()


def _fake_rosbridge():
    spec = importlib.util.spec_from_file_location("fake_rosbridge", Path(__file__).with_name("fake_rosbridge.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.FakeRosbridge()


def _track(tiny_run, tiny_collection, tmp_path, *extra):
    out = tmp_path / "poses.csv"
    args = ["track", str(tiny_run), f"{tiny_collection.root}:test2", "--out", str(out), "--threads", "1", *extra]
    result = runner.invoke(app, args)
    return result, out


def test_a_track_is_written_as_a_ros_bag_and_a_rerun_recording_read_back(tiny_run, tiny_collection, tmp_path):
    from rerun.chunk import RrdReader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag, rrd = tmp_path / "bag", tmp_path / "track.rrd"
    result, out = _track(tiny_run, tiny_collection, tmp_path, "--ros-bag", str(bag), "--rerun-save", str(rrd))
    assert result.exit_code == 0, result.output
    n = json.loads(summary_path(out).read_text())["frames"]
    assert n == len(tiny_collection.select("test2", ["mug", "noclass"])) > 10

    seen = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, stamp, raw in reader.messages():
            seen.setdefault(conn.topic, []).append((stamp, reader.deserialize(raw, conn.msgtype)))
    poses = seen["/mfpose/pose"]
    assert len(poses) == n and len(seen["/tf"]) == n and len(seen["/mfpose/confidence"]) == n
    stamps = [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for _, p in poses]
    assert all(b > a for a, b in zip(stamps, stamps[1:])) and stamps == [s for s, _ in poses]
    assert {p.header.frame_id for _, p in poses} == {"camera"}  # the tiny collection has a camera model
    assert {m.transforms[0].child_frame_id for _, m in seen["/tf"]} == {"mug"}
    (static,) = seen["/tf_static"]
    assert static[1].transforms[0].header.frame_id == "base" and static[1].transforms[0].child_frame_id == "camera"
    first = poses[0][1].pose
    rows = out.read_text().splitlines()[1].split(",")
    assert np.isfinite([first.position.x, first.orientation.w]).all()
    assert float(rows[9]) == pytest.approx(seen["/mfpose/confidence"][0][1].data, abs=1e-4)
    assert seen["/mfpose/overlay/compressed"][0][1].data[:2].tolist() == [0xFF, 0xD8]  # JPEG

    rows_per_entity = {}
    for chunk in RrdReader(rrd).stream():
        rows_per_entity[chunk.entity_path] = rows_per_entity.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows_per_entity["/world/camera/image"] == n and rows_per_entity["/confidence"] == n
    assert rows_per_entity["/world/camera/object"] == n


def test_the_track_is_published_to_rosbridge(tiny_run, tiny_collection, tmp_path):
    server = _fake_rosbridge()
    try:
        args = ["track", str(tiny_run), "--source", f"{tiny_collection.root}:test2", "--out", str(tmp_path / "p.csv")]
        args += ["--rosbridge", f"127.0.0.1:{server.port}", "--ros-version", "1", "--max-frames", "4", "--threads", "1"]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
        deadline = time.time() + 10
        while sum(o.get("op") == "publish" and o["topic"] == "/mfpose/pose" for o in server.ops) < 4:
            assert time.time() < deadline, server.ops[:5]
            time.sleep(0.05)
    finally:
        server.close()
    advertised = {o["topic"]: o["type"] for o in server.ops if o.get("op") == "advertise"}
    assert advertised["/mfpose/pose"] == "geometry_msgs/PoseStamped" and advertised["/tf"] == "tf2_msgs/TFMessage"
    pose = next(o["msg"] for o in server.ops if o.get("op") == "publish" and o["topic"] == "/mfpose/pose")
    assert pose["header"]["frame_id"] == "camera" and set(pose["pose"]["orientation"]) == {"x", "y", "z", "w"}
    assert set(pose["header"]["stamp"]) == {"secs", "nsecs"}  # ROS 1's names; ROS 2 has sec / nanosec
    both = runner.invoke(app, [*args[:2], "test2", *args[2:]])
    assert both.exit_code == 1 and "give the SOURCE to track once" in both.output


def test_unreachable_rosbridge_and_an_existing_bag_are_refused_in_one_sentence(tiny_run, tiny_collection, tmp_path):
    result, _ = _track(tiny_run, tiny_collection, tmp_path, "--rosbridge", "127.0.0.1:1")
    assert result.exit_code == 1 and "rosbridge at ws://127.0.0.1:1 cannot be reached" in result.output
    (tmp_path / "bag").mkdir()
    result, _ = _track(tiny_run, tiny_collection, tmp_path, "--ros-bag", str(tmp_path / "bag"))
    assert result.exit_code == 1 and "exists already" in result.output
    assert "Traceback" not in result.output


class FlakyCapture:
    """cv2.VideoCapture stand-in: frames from a counter; reads listed in ``fails`` return nothing."""

    opened, reads = [], 0
    fails: set = set()
    dead_after = None

    def __init__(self, index):
        FlakyCapture.opened.append(index)

    def isOpened(self):
        return True

    def set(self, *args):
        return True

    def read(self):
        FlakyCapture.reads += 1
        r = FlakyCapture.reads
        if r in FlakyCapture.fails or (FlakyCapture.dead_after is not None and r > FlakyCapture.dead_after):
            return False, None
        return True, np.full((8, 10, 3), r % 255, np.uint8)

    def release(self):
        pass


def test_a_live_camera_counts_dropped_frames_reconnects_and_says_why_it_ended(monkeypatch):
    import cv2

    monkeypatch.setattr(cv2, "VideoCapture", FlakyCapture)
    FlakyCapture.opened, FlakyCapture.reads, FlakyCapture.fails, FlakyCapture.dead_after = [], 0, {3, 4, 5}, 12
    src = open_source("opencv:2")
    assert isinstance(src, CameraSource)
    frames = list(src)
    assert [f.image[0, 0, 0] for f in frames[:3]] == [1, 2, 6]  # reads 3-5 dropped, the device reopened once
    stats = src.stats()
    assert stats["dropped"] >= 3 + 7 and stats["reconnects"] >= 2 and "returns no frames" in stats["ended"]
    assert FlakyCapture.opened[0] == 2 and len(FlakyCapture.opened) == 1 + stats["reconnects"]
    assert all(b.stamp > a.stamp for a, b in zip(frames, frames[1:]))

    monkeypatch.setattr(cv2, "VideoCapture", lambda i: type("Closed", (), {"isOpened": lambda self: False})())
    with pytest.raises(SourceError, match="camera 7 \\(OpenCV\\) cannot be opened"):
        open_source("7")
