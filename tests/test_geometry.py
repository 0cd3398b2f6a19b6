import numpy as np
import pytest
import roma
import torch
from scipy.spatial.transform import Rotation

from mfpose import geometry as g


def random_poses(n, rng):
    return np.concatenate([rng.normal(size=(n, 3)), g.random_quaternions(n, rng)], -1)


def test_quat_multiply_agrees_with_scipy_and_roma(rng):
    a, b = g.random_quaternions(100, rng), g.random_quaternions(100, rng)
    ours = g.quat_multiply(a, b)
    ref = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()
    assert np.allclose(g.rotation_error_deg(ours, ref), 0, atol=1e-6)
    assert torch.allclose(
        g.quat_multiply(torch.tensor(a), torch.tensor(b)), roma.quat_product(torch.tensor(a), torch.tensor(b))
    )


def test_inverse_round_trips(rng):
    q = g.random_quaternions(50, rng)
    ident = g.quat_multiply(q, g.quat_inverse(q))
    assert np.allclose(g.quat_canonical(ident), [0, 0, 0, 1], atol=1e-12)
    a = random_poses(50, rng)
    ident = g.pose_compose(a, g.pose_inverse(a))
    assert np.allclose(ident[:, :3], 0, atol=1e-12) and np.allclose(
        g.quat_canonical(ident[:, 3:]), [0, 0, 0, 1], atol=1e-12
    )
    assert np.allclose(g.pose_inverse(g.pose_inverse(a)), a)


def test_canonical_is_a_function_of_the_rotation(rng):
    q = g.random_quaternions(200, rng)
    q[:5, 3] = 0.0  # ties on the w = 0 great circle
    q[:5] /= np.linalg.norm(q[:5], axis=1, keepdims=True)
    c = g.quat_canonical(q)
    assert np.all(c[:, 3] >= 0)
    assert np.allclose(c, g.quat_canonical(-q))
    assert np.allclose(c, g.quat_canonical(c))
    assert np.allclose(g.rotation_error_deg(c, q), 0, atol=1e-6)


def test_rotate_and_matrices_agree_with_scipy(rng):
    q, v = g.random_quaternions(100, rng), rng.normal(size=(100, 3))
    assert np.allclose(g.quat_rotate(q, v), Rotation.from_quat(q).apply(v))
    assert np.allclose(g.quat_to_matrix(q), Rotation.from_quat(q).as_matrix())
    assert np.allclose(g.quat_canonical(q), g.matrix_to_quat(g.quat_to_matrix(q)))
    qt = torch.tensor(q)
    assert torch.allclose(g.quat_canonical(qt), g.matrix_to_quat(g.quat_to_matrix(qt)))


def test_compose_agrees_with_homogeneous_matrices(rng):
    a, b = random_poses(30, rng), random_poses(30, rng)
    assert np.allclose(g.pose_to_matrix(g.pose_compose(a, b)), g.pose_to_matrix(a) @ g.pose_to_matrix(b))
    assert np.allclose(g.matrix_to_pose(g.pose_to_matrix(a)), np.concatenate([a[:, :3], g.quat_canonical(a[:, 3:])], 1))


def test_relative_object_pose_equals_the_object_pose_from_its_origin(rng):
    """E·D⁻¹·O is where the object is when the grasp D⁻¹·O is held; in O's frame it is O⁻¹·T_object."""
    O, grasp, E = random_poses(1, rng)[0], random_poses(1, rng)[0], random_poses(20, rng)
    D = g.pose_compose(O, g.pose_inverse(grasp))  # the gripper holding the object at O
    object_in_robot = g.pose_compose(E, grasp)
    expected = g.pose_compose(g.pose_inverse(O), object_in_robot)
    label = g.relative_object_pose(E, D, O)
    assert np.allclose(label[:, :3], expected[:, :3])
    assert np.allclose(g.rotation_error_deg(label[:, 3:], expected[:, 3:]), 0, atol=1e-6)


def test_two_grasps_give_one_label_for_one_object_pose(rng):
    O, object_pose = random_poses(1, rng)[0], random_poses(1, rng)[0]
    labels = []
    for grasp in random_poses(2, rng):
        D = g.pose_compose(O, g.pose_inverse(grasp))
        E = g.pose_compose(object_pose, g.pose_inverse(grasp))  # the gripper that puts the object there
        labels.append(g.relative_object_pose(E, D, O))
    assert g.position_error_cm(labels[0][:3], labels[1][:3]) < 1e-9
    assert g.rotation_error_deg(labels[0][3:], labels[1][3:]) < 1e-6


def test_rotation_error_agrees_with_scipy_to_1e_6_degrees(rng):
    a, b = g.random_quaternions(1000, rng), g.random_quaternions(1000, rng)
    ref = np.degrees((Rotation.from_quat(a).inv() * Rotation.from_quat(b)).magnitude())
    assert np.max(np.abs(g.rotation_error_deg(a, b) - ref)) < 1e-6
    assert np.max(np.abs(g.rotation_error_deg(torch.tensor(a), torch.tensor(b)).numpy() - ref)) < 1e-6


def test_rotation_error_is_sign_invariant_and_symmetric(rng):
    a, b = g.random_quaternions(100, rng), g.random_quaternions(100, rng)
    assert np.allclose(g.rotation_error_deg(a, -a), 0)
    assert np.allclose(g.rotation_error_deg(a, b), g.rotation_error_deg(-a, b))
    assert np.allclose(g.rotation_error_deg(a, b), g.rotation_error_deg(b, a))
    assert np.all(g.rotation_error_deg(a, b) <= 180 + 1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_rotation_error_gradient_is_finite_at_zero(sign, rng):
    q = torch.tensor(g.random_quaternions(4, rng), requires_grad=True)
    err = g.rotation_error_deg(q, sign * q.detach()).sum()
    err.backward()
    assert torch.isfinite(q.grad).all()
    assert err.item() < 1e-4


def test_rotation_error_gradient_points_downhill(rng):
    target = torch.tensor(g.random_quaternions(1, rng))
    q = (
        target + 0.3 * torch.randn(1, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    ).requires_grad_()
    before = g.rotation_error_deg(q, target).sum()
    before.backward()
    with torch.no_grad():
        after = g.rotation_error_deg(q - 1e-4 * q.grad, target).sum()
    assert after < before


def test_position_error_cm_and_broadcasting(rng):
    assert g.position_error_cm(np.zeros(3), np.array([0.0, 0.3, 0.4])) == pytest.approx(50.0)
    p = torch.zeros(5, 3, dtype=torch.float64, requires_grad=True)
    g.position_error_cm(p, torch.zeros(5, 3, dtype=torch.float64)).sum().backward()
    assert torch.isfinite(p.grad).all()
    q = g.random_quaternions(6, rng).reshape(2, 3, 4)
    assert g.rotation_error_deg(q, q[0:1]).shape == (2, 3)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match=r"q_a must have shape \(\.\.\., 4\)"):
        g.rotation_error_deg(np.zeros(3), np.zeros(4))


def test_quat_average_is_sign_invariant(rng):
    base = g.random_quaternions(1, rng)[0]
    small = np.concatenate([rng.normal(scale=0.01, size=(20, 3)), np.ones((20, 1))], 1)
    q = g.quat_multiply(base, small / np.linalg.norm(small, axis=1, keepdims=True))
    q[::2] *= -1
    assert g.rotation_error_deg(g.quat_average(q), base) < 1.0


def test_projection_of_a_point_on_the_axis_is_the_principal_point():
    K = np.array([[300.0, 0, 213.5], [0, 300.0, 120.0], [0, 0, 1]])
    assert np.allclose(
        g.project_points(np.array([[0.0, 0.0, 1.5], [0.1, 0.0, 1.0]]), K), [[213.5, 120.0], [243.5, 120.0]]
    )


def test_rotvec_round_trips_and_agrees_with_scipy(rng):
    q = g.random_quaternions(200, rng)
    v = g.quat_to_rotvec(q)
    assert np.allclose(v, Rotation.from_quat(q).as_rotvec(), atol=1e-9)
    assert np.allclose(g.quat_to_rotvec(-q), v, atol=1e-9)  # sign-invariant
    assert np.allclose(g.rotation_error_deg(g.rotvec_to_quat(v), q), 0, atol=1e-6)
    assert np.allclose(g.rotvec_to_quat(np.zeros(3)), [0, 0, 0, 1]) and np.allclose(g.quat_to_rotvec([0, 0, 0, 1.0]), 0)


def test_slerp_agrees_with_scipy_and_takes_the_short_arc(rng):
    from scipy.spatial.transform import Slerp

    a, b = g.random_quaternions(2, rng)
    t = np.linspace(0, 1, 7)
    ours = g.quat_slerp(np.broadcast_to(a, (7, 4)), np.broadcast_to(-b, (7, 4)), t)
    theirs = Slerp([0, 1], Rotation.from_quat([a, b]))(t).as_quat()
    assert np.allclose(g.rotation_error_deg(ours, theirs), 0, atol=1e-6)
    assert np.allclose(ours[0], a) and np.allclose(g.rotation_error_deg(ours[-1], b), 0, atol=1e-6)
