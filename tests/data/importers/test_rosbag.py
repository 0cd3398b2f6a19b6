"""The ROS bag importer on small ROS 1 and ROS 2 bags written here with rosbags itself."""

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from typer.testing import CliRunner

from mfpose.cli import app
from mfpose.data.dataset import Dataset, read_image_checked
from mfpose.data.importers import ImporterError
from mfpose.data.importers.rosbag import import_rosbag, parse_rounds
from mfpose.data.validate import validate_dataset
from mfpose.geometry import pose_compose, relative_object_pose

T0 = 1_700_000_000  # seconds, a realistic stamp
SIZE = (12, 16)


def E_of(t):
    """A smooth end-effector trajectory: position in metres, rotation about z, t in seconds since T0."""
    a = 0.3 * t
    return np.array([0.4 + 0.05 * t, 0.1 * np.sin(t), 0.3, 0, 0, np.sin(a / 2), np.cos(a / 2)])


class Bag:
    """Write a bag of either ROS version with images, PoseStamped and TF messages."""

    def __init__(self, path, ros2):
        self.ros2 = ros2
        if ros2:
            from rosbags.rosbag2 import Writer

            self.ts = get_typestore(Stores.ROS2_HUMBLE)
            self.w = Writer(path, version=9)
        else:
            from rosbags.rosbag1 import Writer

            self.ts = get_typestore(Stores.ROS1_NOETIC)
            self.ts.register(
                get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
            )
            self.w = Writer(path)
        self.w.open()
        self.conns = {}
        self.T = self.ts.types

    def header(self, t, frame=""):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=T0 + int(t // 1), nanosec=int(round((t % 1) * 1e9)))
        if self.ros2:
            return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)

    def write(self, topic, msgtype, msg, t):
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
        data = self.ts.serialize_cdr(msg, msgtype) if self.ros2 else self.ts.serialize_ros1(msg, msgtype)
        self.w.write(self.conns[topic], int((T0 + t) * 1e9), data)

    def image(self, t, rgb, encoding="rgb8", topic="/camera/image", data=None):
        h, w = rgb.shape[:2]
        px = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": rgb[..., :1]}[encoding]
        ch = px.shape[2]
        data = np.ascontiguousarray(px).reshape(-1) if data is None else data
        msg = self.T["sensor_msgs/msg/Image"](
            header=self.header(t), height=h, width=w, encoding=encoding, is_bigendian=0, step=w * ch, data=data
        )
        self.write(topic, "sensor_msgs/msg/Image", msg, t)

    def compressed(self, t, rgb, topic="/camera/compressed", data=None):
        if data is None:
            data = np.frombuffer(cv2.imencode(".png", rgb[..., ::-1])[1].tobytes(), np.uint8)
        msg = self.T["sensor_msgs/msg/CompressedImage"](header=self.header(t), format="png", data=data)
        self.write(topic, "sensor_msgs/msg/CompressedImage", msg, t)

    def _geom(self, pose):
        T = self.T
        return (
            T["geometry_msgs/msg/Point"](x=pose[0], y=pose[1], z=pose[2]),
            T["geometry_msgs/msg/Quaternion"](x=pose[3], y=pose[4], z=pose[5], w=pose[6]),
        )

    def pose(self, t, pose, topic="/ee_pose"):
        p, q = self._geom(pose)
        msg = self.T["geometry_msgs/msg/PoseStamped"](
            header=self.header(t, "base"), pose=self.T["geometry_msgs/msg/Pose"](position=p, orientation=q)
        )
        self.write(topic, "geometry_msgs/msg/PoseStamped", msg, t)

    def tf(self, t, parent, child, pose, static=False):
        T = self.T
        p, q = self._geom(pose)
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=p.x, y=p.y, z=p.z), rotation=q
        )
        msg = T["tf2_msgs/msg/TFMessage"](
            transforms=[
                T["geometry_msgs/msg/TransformStamped"](
                    header=self.header(t, parent), child_frame_id=child, transform=tr
                )
            ]
        )
        self.write("/tf_static" if static else "/tf", "tf2_msgs/msg/TFMessage", msg, t)

    def close(self):
        self.w.close()


def colour(i):
    img = np.zeros(SIZE + (3,), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = 200, (10 * i) % 250, 50
    return img


def simple_bag(path, ros2, n=10, hz=10.0, start=0.0, pose_hz=50.0, pose_span=None, kind="image", encoding="rgb8"):
    b = Bag(path, ros2)
    img_t = [start + i / hz for i in range(n)]
    a, z = pose_span or (start - 0.1, img_t[-1] + 0.1)
    for t in np.arange(a, z, 1 / pose_hz):
        b.pose(float(t), E_of(float(t)))
    for i, t in enumerate(img_t):
        b.compressed(t, colour(i)) if kind == "compressed" else b.image(t, colour(i), encoding=encoding)
    b.close()
    return img_t


def nearest_E(t, pose_times):
    return E_of(pose_times[np.argmin(np.abs(pose_times - t))])


@pytest.mark.parametrize("ros2", [False, True])
def test_pose_topic_import_labels_each_image(tmp_path, ros2):
    bag = tmp_path / ("b" if ros2 else "b.bag")
    img_t = simple_bag(bag, ros2, encoding="bgr8" if ros2 else "rgb8")
    s = import_rosbag([bag], tmp_path / "out", "/camera/image", "cup", pose_topic="/ee_pose")
    assert validate_dataset(tmp_path / "out") == []
    ds = Dataset.load(tmp_path / "out")
    assert s["frames"] == len(ds.frames) == 10
    pose_times = np.arange(-0.1, img_t[-1] + 0.1, 1 / 50.0)
    E = np.stack([nearest_E(t, pose_times) for t in img_t])
    np.testing.assert_allclose(np.stack([f.ee_pose for f in ds.frames]), E, atol=1e-9)
    np.testing.assert_allclose(ds.rounds[0].D, E[0], atol=1e-9)
    np.testing.assert_allclose(ds.poses(ds.frames), relative_object_pose(E, np.broadcast_to(E[0], E.shape)), atol=1e-9)
    np.testing.assert_allclose(ds.frames[0].pose, [0, 0, 0, 0, 0, 0, 1], atol=1e-12)
    assert [f.t for f in ds.frames] == pytest.approx(np.array(img_t) + 0.1, abs=1e-3)  # since the bag's first message
    img = read_image_checked(ds.image_path(ds.frames[3]), SIZE)
    assert abs(int(img[..., 0].mean()) - 200) < 8 and abs(int(img[..., 2].mean()) - 50) < 8  # colour order kept


def test_compressed_images_and_tf_chain_ros1(tmp_path):
    bag = tmp_path / "tf.bag"
    b = Bag(bag, ros2=False)
    tool = np.array([0.0, 0.0, 0.1, 0, 0, 0, 1.0])  # ee -> tool, static
    b.tf(0.0, "ee", "tool", tool, static=True)
    for t in np.arange(0.0, 1.05, 0.02):
        b.tf(float(t), "/base", "ee", E_of(float(t)))
        b.tf(float(t), "base", "camera_link", np.array([1.0, 0, 0, 0, 0, 0, 1]))  # another branch
    for i in range(5):
        b.compressed(0.2 * i, colour(i))
    b.close()
    import_rosbag([bag], tmp_path / "out", "/camera/compressed", "cup", tf_parent="base", tf_child="tool")
    ds = Dataset.load(tmp_path / "out")
    assert validate_dataset(tmp_path / "out") == [] and len(ds.frames) == 5
    for i, f in enumerate(ds.frames):
        np.testing.assert_allclose(f.ee_pose, pose_compose(E_of(0.2 * i), tool), atol=1e-9)
    assert (
        np.abs(read_image_checked(ds.image_path(ds.frames[2])).astype(int) - [200, 20, 50]).max() <= 4
    )  # RGB order kept (JPEG)
    with pytest.raises(
        ImporterError, match="connect no frame 'gripper' to 'base'; their frames are base, camera_link, ee, tool"
    ):
        import_rosbag([bag], tmp_path / "o2", "/camera/compressed", "cup", tf_parent="base", tf_child="gripper")


def test_rounds_from_separate_bags_and_from_time_ranges(tmp_path):
    simple_bag(tmp_path / "r1.bag", ros2=False, n=8)
    simple_bag(tmp_path / "r2.bag", ros2=False, n=8, start=5.0)
    s = import_rosbag(
        [tmp_path / "r1.bag", tmp_path / "r2.bag"], tmp_path / "two", "/camera/image", "cup", pose_topic="/ee_pose"
    )
    ds = Dataset.load(tmp_path / "two")
    assert validate_dataset(tmp_path / "two") == [] and sorted(s["rounds"]) == [1, 2]
    for r in (1, 2):
        first = next(f for f in ds.frames if f.round == r)
        np.testing.assert_allclose(first.pose, [0, 0, 0, 0, 0, 0, 1], atol=1e-12)  # D = its own first frame
        assert len([f for f in ds.frames if f.round == r]) == 8

    simple_bag(tmp_path / "long", ros2=True, n=30)  # images at 0.0 .. 2.9 s, first message at -0.1 s
    given = "0.1,0,0,0,0,0,1"
    s = import_rosbag(
        [tmp_path / "long"],
        tmp_path / "ranges",
        "/camera/image",
        "cup",
        pose_topic="/ee_pose",
        rounds="0-1.05,2.05-3.5",
        round_origin=given,
    )
    ds = Dataset.load(tmp_path / "ranges")
    assert validate_dataset(tmp_path / "ranges") == []
    assert {r: v["frames"] for r, v in s["rounds"].items()} == {1: 10, 2: 10} and s["skipped"]["outside_rounds"] == 10
    assert all(r.D == [0.1, 0, 0, 0, 0, 0, 1] for r in ds.rounds)
    with pytest.raises(ImporterError, match="--rounds range 10-12 hold no synchronised image"):
        import_rosbag(
            [tmp_path / "long"], tmp_path / "bad", "/camera/image", "cup", pose_topic="/ee_pose", rounds="0-1,10-12"
        )


def test_images_without_a_pose_in_tolerance_are_left_out(tmp_path):
    simple_bag(tmp_path / "sparse.bag", ros2=False, n=20, hz=20.0, pose_hz=5.0)
    s = import_rosbag(
        [tmp_path / "sparse.bag"], tmp_path / "out", "/camera/image", "cup", pose_topic="/ee_pose", tolerance=0.02
    )
    assert 0 < s["frames"] < 20 and s["frames"] + s["skipped"]["no_pose_within_tolerance"] == 20
    assert validate_dataset(tmp_path / "out") == []


def test_missing_topic_names_the_topics_present(tmp_path):
    simple_bag(tmp_path / "a.bag", ros2=False, n=3)
    with pytest.raises(
        ImporterError,
        match=r"a\.bag: no topic /rgb; its topics are /camera/image \(sensor_msgs/msg/Image\), "
        r"/ee_pose \(geometry_msgs/msg/PoseStamped\)",
    ):
        import_rosbag([tmp_path / "a.bag"], tmp_path / "out", "/rgb", "cup", pose_topic="/ee_pose")
    with pytest.raises(ImporterError, match="no topic /pose; the topics are"):
        import_rosbag([tmp_path / "a.bag"], tmp_path / "out", "/camera/image", "cup", pose_topic="/pose")
    assert not (tmp_path / "out").exists()


def test_pose_stream_that_never_overlaps_the_images(tmp_path):
    simple_bag(tmp_path / "late", ros2=True, n=5, pose_span=(100.0, 110.0))
    with pytest.raises(ImporterError, match=r"the pose stream \(t=100\.000\.\.109\.980 s\) never overlaps the images"):
        import_rosbag([tmp_path / "late"], tmp_path / "out", "/camera/image", "cup", pose_topic="/ee_pose")


@pytest.mark.parametrize("ros2", [False, True])
def test_corrupt_image_names_bag_and_time(tmp_path, ros2):
    bag = tmp_path / ("c" if ros2 else "c.bag")
    b = Bag(bag, ros2)
    for t in np.arange(0, 1.0, 0.02):
        b.pose(float(t), E_of(float(t)))
    b.image(0.2, colour(0))
    b.image(0.4, colour(1), data=np.zeros(10, np.uint8))  # 10 bytes for a 16x12 rgb8 image
    b.compressed(0.2, colour(0))
    b.compressed(0.6, colour(1), data=np.frombuffer(b"\x89PNG garbage", np.uint8))
    b.close()
    with pytest.raises(
        ImporterError, match=r"topic /camera/image at t=0\.400 s \(stamp 1700000000\.400000000\): corrupt image"
    ):
        import_rosbag([bag], tmp_path / "out", "/camera/image", "cup", pose_topic="/ee_pose")
    assert not any((tmp_path / "out").iterdir())  # what was written is removed again
    with pytest.raises(ImporterError, match=rf"{bag.name} topic /camera/compressed at t=0\.600 s .*cannot be decoded"):
        import_rosbag([bag], tmp_path / "out2", "/camera/compressed", "cup", pose_topic="/ee_pose")


def test_parse_rounds_rejects_bad_ranges():
    assert parse_rounds("1-2") == [(1.0, 2.0)]
    for bad, msg in [("2-1", "ends before"), ("a-b", "not a time range"), ("0-5,4-6", "overlap")]:
        with pytest.raises(ImporterError, match=msg):
            parse_rounds(bad)


def test_cli_import_rosbag(tmp_path):
    simple_bag(tmp_path / "a.bag", ros2=False, n=6, encoding="mono8")
    runner = CliRunner()
    args = [
        "import",
        "rosbag",
        str(tmp_path / "a.bag"),
        str(tmp_path / "out"),
        "--image-topic",
        "/camera/image",
        "--pose-topic",
        "/ee_pose",
        "--object",
        "cup",
    ]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "wrote 6 frames of cup" in " ".join(res.output.split())
    assert validate_dataset(tmp_path / "out") == []
    res = runner.invoke(app, args[:-4] + ["--object", "cup"])
    assert res.exit_code == 1 and "--pose-topic or both --tf-parent and --tf-child" in " ".join(res.output.split())
