"""Camera adapters against fakes of their libraries: intrinsics, dropped frames, reconnects, bad devices."""

import numpy as np
import pytest

from mfpose.robot import RobotError
from mfpose.robot.adapters.cameras import RealSenseCamera, camera_factory, open_camera, read_calibration


def test_realsense_takes_the_devices_intrinsics_and_reopens_after_dropped_frames(rig):
    import pyrealsense2

    rig.fail_reads = {2, 3}
    camera = RealSenseCamera(None, serial="123", width=71, height=40)
    assert np.allclose(camera.K, rig.camera.K) and camera.image_size == (40, 71)
    first, second = camera.grab(), camera.grab()
    assert first.image.shape == (40, 71, 3) and second.stamp > first.stamp
    assert (camera.dropped, camera.reconnects, len(pyrealsense2.starts)) == (2, 1, 2)
    with pytest.raises(RobotError, match="RealSense 999 cannot be started"):
        RealSenseCamera(None, serial="999")


def test_a_camera_without_a_hand_eye_calibration_cannot_collect(rig, tmp_path):
    with pytest.raises(RobotError, match="no camera_to_robot: --camera-option calibration=FILE"):
        open_camera("realsense:123", for_collection=True)
    bad = tmp_path / "calibration.json"
    bad.write_text('{"K": [1, 2, 3]}')
    with pytest.raises(RobotError, match="'K' must be 3x3"):
        read_calibration(bad)
    assert camera_factory("realsense:ab12")[1] == {"serial": "ab12"} and camera_factory("opencv")[1] == {}
