import numpy as np
import pytest

from mfpose.geometry import position_error_cm, quat_multiply, rotation_error_deg, rotvec_to_quat
from mfpose.tracker.filters import ConstantVelocityFilter, PoseFilter, SlerpFilter, make_filter

POSE = np.array([0.1, -0.05, 0.7, *rotvec_to_quat([0.3, -0.2, 0.5])])


def noisy(pose, n, rng, cm=1.0, deg=3.0):
    """``n`` noisy measurements ``(n, 7)`` of one pose, with random quaternion signs."""
    p = pose[:3] + rng.normal(scale=cm / 100, size=(n, 3))
    q = quat_multiply(rotvec_to_quat(rng.normal(scale=np.radians(deg), size=(n, 3))), pose[3:])
    return np.concatenate([p, q * rng.choice([-1.0, 1.0], size=(n, 1))], 1)


def run(f, measurements):
    return np.stack([f(z) for z in measurements])


@pytest.mark.parametrize("name", ["slerp", "cv"])
def test_filters_reduce_the_jitter_of_a_noisy_constant_pose(name, rng):
    z = noisy(POSE, 300, rng)
    out, raw = run(make_filter(name), z)[50:], z[50:]
    cm = lambda a: position_error_cm(a[:, :3], POSE[:3]).mean()  # noqa: E731
    deg = lambda a: rotation_error_deg(a[:, 3:], POSE[3:]).mean()  # noqa: E731
    assert cm(out) < 0.75 * cm(raw) and deg(out) < 0.75 * deg(raw)
    step = lambda a: rotation_error_deg(a[1:, 3:], a[:-1, 3:]).mean()  # noqa: E731
    assert step(out) < 0.6 * step(raw)  # frame-to-frame jitter


def test_constant_velocity_filter_follows_a_constant_motion_without_lag(rng):
    v, w = np.array([0.01, 0.0, -0.005]), np.array([0.0, 0.02, 0.01])  # per frame: 1 cm, 1.3 deg
    truth = np.stack(
        [np.concatenate([POSE[:3] + k * v, quat_multiply(rotvec_to_quat(k * w), POSE[3:])]) for k in range(120)]
    )
    cv, slerp = run(ConstantVelocityFilter(), truth)[60:], run(SlerpFilter(), truth)[60:]
    assert position_error_cm(cv[:, :3], truth[60:, :3]).max() < 1e-3
    assert rotation_error_deg(cv[:, 3:], truth[60:, 3:]).max() < 1e-3
    assert position_error_cm(slerp[:, :3], truth[60:, :3]).mean() > 0.5  # smoothing alone lags
    # without lag bias under noise too: the mean signed position error stays near zero
    z = truth + np.concatenate([rng.normal(scale=0.005, size=(120, 3)), np.zeros((120, 4))], 1)
    bias = (run(ConstantVelocityFilter(), z)[60:, :3] - truth[60:, :3]).mean(0)
    assert np.abs(bias).max() < 0.002


def test_sign_flips_in_the_input_do_not_move_the_estimate():
    z = np.tile(POSE, (20, 1))
    z[1::2, 3:] *= -1
    for name in ("none", "slerp", "cv"):
        out = run(make_filter(name), z)
        assert np.allclose(out, out[0], atol=1e-9), name  # same pose, same sign, every frame


def test_reset_and_gate_restart_from_the_measurement(rng):
    f = ConstantVelocityFilter()
    run(f, noisy(POSE, 10, rng))
    far = POSE.copy()
    far[0] += 0.5
    assert position_error_cm(f(far)[:3], far[:3]) > 10  # smoothed towards the old pose
    f.reset()
    assert np.allclose(f(far), far)
    gated = ConstantVelocityFilter(gate=(10.0, 30.0))
    run(gated, noisy(POSE, 10, rng))
    assert np.allclose(gated(far), far)
    with pytest.raises(ValueError, match="unknown filter"):
        make_filter("kalman")
    assert type(make_filter("none")) is PoseFilter
