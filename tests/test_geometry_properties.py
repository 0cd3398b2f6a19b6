"""Properties of the pose geometry and losses, over generated rotations (hypothesis): composition, inverse,
q / -q, round trips through matrix / 6-D / axis-angle, float32 and float64, angles near 180°, gradients."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mfpose.geometry import (
    matrix_to_quat,
    pose_compose,
    pose_inverse,
    quat_inverse,
    quat_multiply,
    quat_rotate,
    quat_to_matrix,
    quat_to_rotvec,
    rotation_error_deg,
    rotvec_to_quat,
)
from mfpose.losses import mse_quatdif, rotmat_geodesic
from mfpose.regressor.siblings import rotation_from_head

FINITE = st.floats(-1.0, 1.0, allow_nan=False, width=64)
IDENTITY = np.array([0, 0, 0, 0, 0, 0, 1.0])


@st.composite
def quaternions(draw):
    q = np.array([draw(FINITE) for _ in range(4)])
    if np.linalg.norm(q) < 0.1:
        q = q + np.array([0, 0, 0, 1.0])
    return q / np.linalg.norm(q)


@st.composite
def poses(draw):
    return np.concatenate([[draw(FINITE) for _ in range(3)], draw(quaternions())])


def same_rotation(a, b, tol=1e-6) -> bool:
    return float(rotation_error_deg(a, b)) < tol


@given(poses(), poses(), poses())
def test_composition_is_associative(a, b, c):
    left, right = pose_compose(pose_compose(a, b), c), pose_compose(a, pose_compose(b, c))
    assert np.allclose(left[:3], right[:3], atol=1e-9) and same_rotation(left[3:], right[3:], 1e-5)


@given(poses())
def test_a_pose_and_its_inverse_compose_to_the_identity(a):
    for both in (pose_compose(a, pose_inverse(a)), pose_compose(pose_inverse(a), a)):
        assert np.allclose(both[:3], 0, atol=1e-9) and same_rotation(both[3:], IDENTITY[3:], 1e-5)


@given(quaternions(), st.lists(FINITE, min_size=3, max_size=3))
def test_q_and_minus_q_are_one_rotation(q, v):
    assert float(rotation_error_deg(q, -q)) == pytest.approx(0, abs=1e-6)
    assert np.allclose(quat_to_matrix(q), quat_to_matrix(-q))
    assert np.allclose(quat_rotate(q, np.array(v)), quat_rotate(-q, np.array(v)))
    assert same_rotation(quat_multiply(q, quat_inverse(-q)), IDENTITY[3:], 1e-5)


@given(quaternions())
def test_round_trips_through_the_matrix_and_the_rotation_vector(q):
    R = quat_to_matrix(q)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
    assert same_rotation(matrix_to_quat(R), q, 1e-5)
    assert same_rotation(rotvec_to_quat(quat_to_rotvec(q)), q, 1e-5)


@given(quaternions())
def test_the_6d_and_9d_heads_give_back_the_rotation_they_encode(q):
    R = torch.as_tensor(quat_to_matrix(q))[None]
    for head, z in (("6d", R[:, :, :2].reshape(1, 6)), ("9d", R.reshape(1, 9))):
        assert same_rotation(rotation_from_head(z, head)[0].numpy(), q, 1e-4)


@given(st.lists(FINITE, min_size=3, max_size=3), st.floats(179.0, 180.0))
def test_angles_near_180_degrees_are_measured_exactly(axis, angle):
    axis = np.array(axis) + np.array([0, 0, 1e-3])
    axis = axis / np.linalg.norm(axis)
    q = rotvec_to_quat(np.radians(angle) * axis)
    assert float(rotation_error_deg(IDENTITY[3:], q)) == pytest.approx(angle, abs=1e-6)
    assert same_rotation(rotvec_to_quat(quat_to_rotvec(q)), q, 1e-5)


@settings(max_examples=25)
@given(poses(), poses())
def test_float32_agrees_with_float64_and_keeps_its_dtype(a, b):
    for dtype in (torch.float32, torch.float64):
        ta, tb = torch.as_tensor(a, dtype=dtype), torch.as_tensor(b, dtype=dtype)
        c = pose_compose(ta, tb)
        error = rotation_error_deg(ta[3:], tb[3:])
        assert c.dtype == dtype and error.dtype == dtype
        assert np.allclose(c.numpy(), pose_compose(a, b), atol=1e-5 if dtype == torch.float32 else 1e-12)
        # float32 loses about 1e-3 degrees near zero error (acos-free, but the sum of squares rounds)
        assert float(error) == pytest.approx(float(rotation_error_deg(a[3:], b[3:])), abs=0.05)


def test_the_losses_have_the_gradients_their_formulas_say():
    gen = torch.Generator().manual_seed(0)
    p, t = torch.randn(3, 3, generator=gen, dtype=torch.float64), torch.randn(3, 3, generator=gen, dtype=torch.float64)
    q = torch.nn.functional.normalize(torch.randn(3, 4, generator=gen, dtype=torch.float64), dim=-1)
    u = torch.nn.functional.normalize(torch.randn(3, 4, generator=gen, dtype=torch.float64), dim=-1)

    def loss(pred_p, pred_q):
        position, rotation = mse_quatdif(pred_p, pred_q / pred_q.norm(dim=-1, keepdim=True), t, u)
        return position + rotation

    assert torch.autograd.gradcheck(loss, (p.requires_grad_(), q.requires_grad_()))
    R = torch.as_tensor(np.stack([quat_to_matrix(x) for x in q.detach().numpy()]))
    S = torch.as_tensor(np.stack([quat_to_matrix(x) for x in u.numpy()]))
    assert torch.autograd.gradcheck(lambda a: rotmat_geodesic(a, S), (R.clone().requires_grad_(),))
