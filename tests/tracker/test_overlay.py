import numpy as np

from mfpose.data.contact_sheet import label_in_camera
from mfpose.data.dataset import read_image_checked
from mfpose.geometry import project_points
from mfpose.tracker.overlay import CameraModel, OverlayWriter, draw_estimate
from mfpose.tracker.tracker import PoseEstimate


def estimate(pose, lost=False, mask=None):
    return PoseEstimate(np.asarray(pose, float), 0.9, lost, {"total": 1.0}, np.asarray(pose, float), mask)


def test_axes_are_drawn_where_the_camera_model_projects_the_pose(tiny_collection):
    ds = tiny_collection
    frame = ds.select("test", ["mug"])[0]
    camera = CameraModel.from_dataset(ds)
    assert np.allclose(camera.in_camera(frame.pose, "mug"), label_in_camera(ds, frame))
    img = read_image_checked(ds.image_path(frame))
    big = np.repeat(np.repeat(img, 2, 0), 2, 1)  # the same camera at twice the resolution
    out = draw_estimate(big, estimate(frame.pose), camera, "mug")
    u, v = np.round(project_points(label_in_camera(ds, frame)[:3], camera.K_for(96, 170))).astype(int)
    assert np.abs(out[v - 1 : v + 2, u - 1 : u + 2].astype(int) - big[v - 1 : v + 2, u - 1 : u + 2]).sum() > 0
    lost = draw_estimate(big, estimate(frame.pose, lost=True), camera, "mug")
    assert np.array_equal(lost[v - 1 : v + 2, u - 1 : u + 2], big[v - 1 : v + 2, u - 1 : u + 2])  # no axes when lost


def test_mask_is_tinted_and_overlays_are_written_as_video_or_images(tmp_path):
    import cv2

    img = np.full((32, 48, 3), 100, np.uint8)
    mask = np.zeros((32, 48), bool)
    mask[20:, 30:] = True
    out = draw_estimate(img, estimate([0, 0, 1.0, 0, 0, 0, 1], mask=mask))
    assert (out[25, 40] != img[25, 40]).any() and (out[25, 5] == img[25, 5]).all()
    with OverlayWriter(tmp_path / "v.mp4", fps=5) as w:
        for i in range(3):
            w.write(f"f{i}", out)
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3 and not list(tmp_path.glob(".*tmp*"))
    with OverlayWriter(tmp_path / "frames") as w:
        w.write("a.png", out)
    assert (tmp_path / "frames" / "a.jpg").is_file()


def test_a_video_of_an_odd_width_keeps_every_column(tmp_path):
    """mp4v stores even sizes: an 85-wide frame lost its last column (issue 17); it gets a black one instead."""
    import cv2

    img = np.full((49, 85, 3), 40, np.uint8)
    img[:, -1] = (255, 255, 255)  # the column an even crop would lose
    with OverlayWriter(tmp_path / "v.mp4", fps=5) as w:
        for i in range(3):
            w.write(f"f{i}", img)
    ok, frame = cv2.VideoCapture(str(tmp_path / "v.mp4")).read()
    assert ok and frame.shape[:2] == (50, 86)
    assert frame[:49, 84].mean() > 200 and frame[:49, :83].mean() < 60 and frame[:, 85].mean() < 60
