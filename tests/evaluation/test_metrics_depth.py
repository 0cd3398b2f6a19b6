"""The position error along and across the line of sight (mfpose.evaluation.metrics.depth_error_summary)."""

import numpy as np
import pytest

from mfpose.data.contact_sheet import label_in_camera, labels_to_camera
from mfpose.evaluation.evaluate import split_metrics
from mfpose.evaluation.metrics import depth_error_summary
from mfpose.geometry import pose_compose, random_quaternions


def _poses(n, rng, centre=(0.0, 0.0, 0.0), scale=0.2):
    return np.concatenate([np.asarray(centre) + rng.normal(scale=scale, size=(n, 3)), random_quaternions(n, rng)], -1)


def test_depth_and_lateral_errors_are_the_parts_along_and_across_the_ray(rng):
    to_camera = _poses(200, rng, centre=(0, 0, 1.0), scale=0.05)
    true = _poses(200, rng, scale=0.1)
    pred = true.copy()
    pred[:, :3] += rng.normal(scale=0.03, size=(200, 3))
    for i in range(5):  # frame by frame: the two parts make up the whole error, in any camera
        one = depth_error_summary(pred[i : i + 1], true[i : i + 1], to_camera[i : i + 1])
        whole = 100 * np.linalg.norm(pred[i, :3] - true[i, :3])
        assert one["depth_cm_mean"] ** 2 + one["lateral_cm_mean"] ** 2 == pytest.approx(whole**2)
        assert one["depth_cm_mean"] == pytest.approx(abs(one["depth_cm_signed_mean"]))
    # the same poses written in the camera give the same split: only the camera's view of the error matters
    in_camera = np.stack([pose_compose(a, p) for a, p in zip(to_camera, pred)])
    true_in_camera = np.stack([pose_compose(a, t) for a, t in zip(to_camera, true)])
    eye = np.tile([0, 0, 0, 0, 0, 0, 1.0], (200, 1))
    a, b = depth_error_summary(pred, true, to_camera), depth_error_summary(in_camera, true_in_camera, eye)
    assert a == pytest.approx(b)


def test_a_pose_moved_along_its_ray_errs_in_depth_only(rng):
    true = _poses(50, rng, centre=(0, 0, 0.8), scale=0.1)
    eye = np.tile([0, 0, 0, 0, 0, 0, 1.0], (50, 1))
    farther = true.copy()
    farther[:, :3] *= 1.05  # 5 % farther along the ray through each object
    s = depth_error_summary(farther, true, eye)
    expected = 100 * 0.05 * np.linalg.norm(true[:, :3], axis=1).mean()
    assert s["depth_cm_signed_mean"] == pytest.approx(expected) and s["depth_cm_mean"] == pytest.approx(expected)
    assert s["lateral_cm_mean"] < 1e-9
    nearer = depth_error_summary(true * [0.95, 0.95, 0.95, 1, 1, 1, 1], true, eye)
    assert nearer["depth_cm_signed_mean"] == pytest.approx(-expected)  # too near: negative


def test_split_metrics_add_the_depth_split_where_the_camera_is_known(tiny_collection):
    ds = tiny_collection
    frames = [f for f in ds.frames if f.object != "noclass" and f.pose is not None][:6]
    true = np.stack([f.pose for f in frames])
    pred = true + [0.01, 0, 0, 0, 0, 0, 0]
    to_camera = labels_to_camera(ds, frames)
    for a, f in zip(to_camera, frames):  # the label taken into the camera, as the contact sheets draw it
        assert np.allclose(pose_compose(a, f.pose)[:3], label_in_camera(ds, f)[:3], atol=1e-9)
    m = split_metrics(pred, true, to_camera)
    assert 0 < m["depth_cm_mean"] < 1 and 0 < m["lateral_cm_mean"] < 1 and m["position_cm_mean"] == pytest.approx(1)
    assert "depth_cm_mean" not in split_metrics(pred, true)  # no camera: no split


def test_the_shapes_are_checked():
    with pytest.raises(ValueError, match="must all be"):
        depth_error_summary(np.zeros((2, 7)), np.zeros((2, 7)), np.zeros((3, 7)))
