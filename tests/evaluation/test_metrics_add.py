"""ADD, ADD-S and the BOP rotation / translation errors (mfpose.evaluation.metrics)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mfpose.evaluation.metrics import add_accuracy, add_metric, adds_metric, re, te
from mfpose.geometry import quat_to_matrix, random_quaternions, rotation_error_deg


def _poses(n, rng):
    return np.concatenate([rng.normal(scale=0.2, size=(n, 3)), random_quaternions(n, rng)], -1)


def test_re_agrees_with_rotation_error_deg_away_from_zero():
    rng = np.random.default_rng(0)
    qa, qb = random_quaternions(500, rng), random_quaternions(500, rng)
    qb[:50] = -qb[:50]  # the sign of a quaternion changes nothing
    ref = rotation_error_deg(qa, qb)
    keep = ref > 1.0  # arccos is ill-conditioned near 0 deg
    assert keep.sum() > 490
    got = re(quat_to_matrix(qa), quat_to_matrix(qb))
    np.testing.assert_allclose(got[keep], ref[keep], atol=1e-6, rtol=0)
    assert re(np.eye(3), Rotation.from_rotvec([0, 0, np.radians(30)]).as_matrix()) == pytest.approx(30.0)


def test_te_is_the_translation_distance():
    assert te([0.03, 0.04, 0.0], [0.0, 0.0, 0.0]) == pytest.approx(0.05)
    np.testing.assert_allclose(te(np.ones((4, 3)), np.zeros((4, 3))), np.sqrt(3) * np.ones(4))


def test_add_is_zero_for_identical_poses_and_the_shift_for_a_translation():
    rng = np.random.default_rng(1)
    pts = rng.normal(scale=0.05, size=(300, 3))
    poses = _poses(8, rng)
    np.testing.assert_allclose(add_metric(poses, poses, pts), 0.0, atol=1e-12)
    shift = np.array([0.01, -0.02, 0.03])
    moved = poses.copy()
    moved[:, :3] += shift
    np.testing.assert_allclose(add_metric(moved, poses, pts), np.linalg.norm(shift), atol=1e-12)
    assert isinstance(add_metric(moved[0], poses[0], pts), float)
    flipped = poses.copy()
    flipped[:, 3:] *= -1  # same rotations
    np.testing.assert_allclose(add_metric(flipped, poses, pts), 0.0, atol=1e-12)


def test_adds_forgives_a_symmetry_that_add_does_not():
    # A square ring of points is symmetric under 90 deg about z.
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    pts = 0.05 * np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], -1)
    true = np.array([0.0, 0.0, 0.5, 0, 0, 0, 1])
    pred = np.concatenate([true[:3], Rotation.from_rotvec([0, 0, np.pi / 2]).as_quat()])
    assert add_metric(pred, true, pts) > 0.05
    assert adds_metric(pred, true, pts) < 1e-3
    rng = np.random.default_rng(2)
    p, t = _poses(5, rng), _poses(5, rng)
    cloud = rng.normal(scale=0.05, size=(200, 3))
    assert np.all(adds_metric(p, t, cloud) <= add_metric(p, t, cloud) + 1e-12)


def test_add_accuracy_uses_ten_percent_of_the_diameter():
    assert add_accuracy(np.array([0.009, 0.011, 0.02, 0.0]), diameter=0.1) == 0.5
    assert add_accuracy(np.array([0.019]), diameter=0.1, fraction=0.2) == 1.0
    with pytest.raises(ValueError):
        add_metric(np.zeros((2, 7)), np.zeros((3, 7)), np.zeros((4, 3)))
