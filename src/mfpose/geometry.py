"""Pose geometry: quaternions, SE(3) poses and pose errors, for numpy arrays and torch tensors.

Conventions (SPEC §2), stated once for the whole package:

- A **pose** is 7 numbers ``[x, y, z, qx, qy, qz, qw]``: position in metres and a unit quaternion in
  **x-y-z-w** order (the ROS / scipy / roma order).
- Rotation matrices act on **column vectors**: ``v_world = R @ v_local``.
- ``compose(a, b)`` is ``a ∘ b``: first ``b``, expressed in ``a``'s frame. With poses as frame
  transforms ``T_AB`` (frame ``B`` seen from ``A``), ``compose(T_AB, T_BC) = T_AC``.
- ``q`` and ``-q`` are the same rotation: every error here is sign-invariant.

Every function takes batched inputs (``(..., 4)`` quaternions, ``(..., 3)`` vectors, ``(..., 7)``
poses), broadcasts leading dimensions, and returns the type it was given (numpy in, numpy out; torch
in, torch out, differentiable). Torch is imported only when a tensor is passed.
"""

from __future__ import annotations

import math  # noqa: F401  (used by the doctests)
from typing import Any

import numpy as np

Array = Any  # numpy.ndarray or torch.Tensor


def _is_torch(x: Array) -> bool:
    return type(x).__module__.startswith("torch")


def _as_array(x: Array) -> Array:
    if _is_torch(x):
        return x
    return np.asarray(x, dtype=np.float64)


def _stack(parts: list, x: Array) -> Array:
    if _is_torch(x):
        import torch

        return torch.stack(parts, -1)
    return np.stack(parts, -1)


def _cat(parts: list, x: Array) -> Array:
    if _is_torch(x):
        import torch

        return torch.cat(parts, -1)
    return np.concatenate(parts, -1)


def _check_last(x: Array, n: int, name: str) -> None:
    if x.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}), got {tuple(x.shape)}")


def _safe_norm(v: Array) -> Array:
    """Euclidean norm over the last axis whose gradient is finite (zero) at ``v = 0``."""
    if _is_torch(v):
        import torch

        sq = (v * v).sum(-1)
        nonzero = sq > 1e-30
        # Double `where`: sqrt never sees 0, so backward never divides by 0.
        return torch.where(nonzero, torch.sqrt(torch.where(nonzero, sq, torch.ones_like(sq))), torch.zeros_like(sq))
    return np.linalg.norm(v, axis=-1)


# ----------------------------------------------------------------------------- quaternions


def quat_normalize(q: Array) -> Array:
    """Scale quaternions ``(..., 4)`` to unit norm.

    >>> quat_normalize(np.array([0.0, 0.0, 0.0, 2.0]))
    array([0., 0., 0., 1.])
    """
    q = _as_array(q)
    _check_last(q, 4, "q")
    n = q.norm(dim=-1, keepdim=True) if _is_torch(q) else np.linalg.norm(q, axis=-1, keepdims=True)
    return q / n


def quat_multiply(a: Array, b: Array) -> Array:
    """Hamilton product ``a * b`` of xyzw quaternions ``(..., 4)``: rotating by ``b`` then by ``a``.

    >>> quat_multiply(np.array([0, 0, 0, 1.0]), np.array([1.0, 0, 0, 0]))
    array([1., 0., 0., 0.])
    """
    a, b = _as_array(a), _as_array(b)
    _check_last(a, 4, "a")
    _check_last(b, 4, "b")
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return _stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        a,
    )


def quat_inverse(q: Array) -> Array:
    """Inverse of unit quaternions ``(..., 4)`` (the conjugate ``[-x, -y, -z, w]``).

    >>> quat_inverse(np.array([0.0, 0.6, 0.0, 0.8]))
    array([-0. , -0.6, -0. ,  0.8])
    """
    q = _as_array(q)
    _check_last(q, 4, "q")
    return _cat([-q[..., :3], q[..., 3:]], q)


def quat_canonical(q: Array) -> Array:
    """Map each quaternion ``(..., 4)`` to the hemisphere ``w >= 0`` (``q`` and ``-q`` are one rotation).

    Ties at ``w == 0`` are broken by the first non-zero of ``x, y, z`` being positive, so the map is a
    function of the rotation alone.

    >>> quat_canonical(np.array([0.0, 0.0, 0.6, -0.8]))
    array([-0. , -0. , -0.6,  0.8])
    """
    q = _as_array(q)
    _check_last(q, 4, "q")
    # The sign of the first non-zero of w, z, y, x.
    sign = q[..., 3] * 0.0
    for i in (3, 2, 1, 0):
        sign = sign + (sign == 0) * _sign(q[..., i])
    sign = sign + (sign == 0) * 1.0
    return q * sign[..., None]


def _sign(x: Array) -> Array:
    if _is_torch(x):
        import torch

        return torch.sign(x)
    return np.sign(x)


def quat_rotate(q: Array, v: Array) -> Array:
    """Rotate vectors ``v`` ``(..., 3)`` by unit quaternions ``q`` ``(..., 4)``: ``R(q) @ v``.

    >>> np.round(quat_rotate(np.array([0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)]), np.array([1.0, 0, 0])), 6)
    array([0., 1., 0.])
    """
    q, v = _as_array(q), _as_array(v)
    _check_last(q, 4, "q")
    _check_last(v, 3, "v")
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _cross(a: Array, b: Array) -> Array:
    return _stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        a,
    )


def quat_to_matrix(q: Array) -> Array:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)`` (column-vector convention).

    >>> quat_to_matrix(np.array([0.0, 0.0, 0.0, 1.0]))
    array([[1., 0., 0.],
           [0., 1., 0.],
           [0., 0., 1.]])
    """
    q = _as_array(q)
    _check_last(q, 4, "q")
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    if _is_torch(q):
        import torch

        return torch.stack([torch.stack(r, -1) for r in rows], -2)
    return np.stack([np.stack(r, -1) for r in rows], -2)


def matrix_to_quat(m: Array) -> Array:
    """Unit xyzw quaternions ``(..., 4)`` of rotation matrices ``(..., 3, 3)``, canonical (``w >= 0``).

    Uses scipy for numpy input and roma for torch input.

    >>> matrix_to_quat(np.eye(3))
    array([0., 0., 0., 1.])
    """
    if _is_torch(m):
        import roma

        return quat_canonical(roma.rotmat_to_unitquat(m))
    from scipy.spatial.transform import Rotation

    m = np.asarray(m, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"m must have shape (..., 3, 3), got {m.shape}")
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat().reshape(m.shape[:-2] + (4,))
    return quat_canonical(q)


# ----------------------------------------------------------------------------- SE(3) poses


def pose_compose(a: Array, b: Array) -> Array:
    """Compose poses ``(..., 7)``: ``a ∘ b`` (``T_AB``, ``T_BC`` -> ``T_AC``).

    >>> a = np.array([1.0, 0, 0, 0, 0, 0, 1]); b = np.array([0, 2.0, 0, 0, 0, 0, 1])
    >>> pose_compose(a, b)
    array([1., 2., 0., 0., 0., 0., 1.])
    """
    a, b = _as_array(a), _as_array(b)
    _check_last(a, 7, "a")
    _check_last(b, 7, "b")
    p = a[..., :3] + quat_rotate(a[..., 3:], b[..., :3])
    q = quat_multiply(a[..., 3:], b[..., 3:])
    return _cat([p, q], p)


def pose_inverse(a: Array) -> Array:
    """Inverse of poses ``(..., 7)``: ``T_AB`` -> ``T_BA``.

    >>> pose_inverse(np.array([1.0, 0, 0, 0, 0, 0, 1]))
    array([-1., -0., -0., -0., -0., -0.,  1.])
    """
    a = _as_array(a)
    _check_last(a, 7, "a")
    qi = quat_inverse(a[..., 3:])
    return _cat([-quat_rotate(qi, a[..., :3]), qi], a)


def pose_to_matrix(a: Array) -> Array:
    """Homogeneous 4x4 matrices ``(..., 4, 4)`` of poses ``(..., 7)``.

    >>> pose_to_matrix(np.array([1.0, 2, 3, 0, 0, 0, 1]))[:3, 3]
    array([1., 2., 3.])
    """
    a = np.asarray(a, dtype=np.float64)
    _check_last(a, 7, "a")
    m = np.zeros(a.shape[:-1] + (4, 4))
    m[..., :3, :3] = quat_to_matrix(a[..., 3:])
    m[..., :3, 3] = a[..., :3]
    m[..., 3, 3] = 1.0
    return m


def matrix_to_pose(m: Array) -> Array:
    """Poses ``(..., 7)`` of homogeneous matrices ``(..., 4, 4)`` (canonical quaternion).

    >>> matrix_to_pose(np.eye(4))
    array([0., 0., 0., 0., 0., 0., 1.])
    """
    m = np.asarray(m, dtype=np.float64)
    return np.concatenate([m[..., :3, 3], matrix_to_quat(m[..., :3, :3])], -1)


def relative_object_pose(E: Array, D: Array, O: Array | None = None) -> Array:
    """The object's pose relative to its origin pose, from gripper poses (SPEC §3, thesis §4.1).

    ``E`` ``(..., 7)`` is the recorded end-effector pose at a frame, ``D`` ``(..., 7)`` the
    end-effector pose recorded while grasping the object at its origin pose (the round-origin
    difference pose), ``O`` ``(..., 7)`` the object's origin pose; all in the robot's frame. The
    grasp ``D⁻¹·O`` is fixed during a round, so the object is at ``E·D⁻¹·O`` in the robot frame, and
    ``O⁻¹·E·D⁻¹·O`` in ``O``'s frame. Without ``O`` (unknown on real robots) the label is ``E·D⁻¹``,
    the object's motion in the robot frame; both make rounds with different grasps agree.

    >>> E = np.array([0.1, 0, 0, 0, 0, 0, 1.0]); D = np.array([0, 0, 0, 0, 0, 0, 1.0])
    >>> relative_object_pose(E, D)
    array([0.1, 0. , 0. , 0. , 0. , 0. , 1. ])
    """
    motion = pose_compose(E, pose_inverse(D))
    if O is None:
        return motion
    return pose_compose(pose_compose(pose_inverse(O), motion), O)


# ----------------------------------------------------------------------------- errors


def rotation_error_deg(q_a: Array, q_b: Array) -> Array:
    """Geodesic angle in degrees between rotations ``(..., 4)``; sign-invariant (``q`` vs ``-q`` is 0°).

    ``2·atan2(‖v‖, |w|)`` of ``q_a⁻¹·q_b``: the thesis' ``2·atan2(‖v‖, w)`` gives 360° for
    ``q_b = -q_a`` (SPEC §2). Inputs need not be normalised. The torch gradient is finite at 0°.

    >>> float(rotation_error_deg(np.array([0, 0, 0, 1.0]), np.array([0, 0, 0, -1.0])))
    0.0
    """
    q_a, q_b = _as_array(q_a), _as_array(q_b)
    _check_last(q_a, 4, "q_a")
    _check_last(q_b, 4, "q_b")
    d = quat_multiply(quat_inverse(q_a), q_b)
    if _is_torch(d):
        import torch

        return torch.rad2deg(2.0 * torch.atan2(_safe_norm(d[..., :3]), d[..., 3].abs()))
    return np.degrees(2.0 * np.arctan2(_safe_norm(d[..., :3]), np.abs(d[..., 3])))


def position_error_cm(p_a: Array, p_b: Array) -> Array:
    """Euclidean distance in centimetres between positions ``(..., 3)`` given in metres.

    >>> float(position_error_cm(np.zeros(3), np.array([0.03, 0.04, 0.0])))
    5.0
    """
    p_a, p_b = _as_array(p_a), _as_array(p_b)
    _check_last(p_a, 3, "p_a")
    _check_last(p_b, 3, "p_b")
    return 100.0 * _safe_norm(p_a - p_b)


# ----------------------------------------------------------------------------- camera


def project_points(points_cam: Array, K: Array) -> np.ndarray:
    """Pixel coordinates ``(..., 2)`` of points ``(..., 3)`` in the OpenCV camera frame.

    The camera frame is OpenCV's (x right, y down, z forward); ``K`` is the 3x3 intrinsic matrix.

    >>> project_points(np.array([0.0, 0.0, 2.0]), np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]]))
    array([50., 40.])
    """
    p = np.asarray(points_cam, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    uvw = p @ K.T
    return uvw[..., :2] / uvw[..., 2:3]


def quat_average(q: Array) -> np.ndarray:
    """Chordal L2 mean ``(4,)`` of rotations ``(N, 4)`` (Markley et al. 2007), sign-invariant, ``w >= 0``.

    >>> quat_average(np.array([[0, 0, 0, 1.0], [0, 0, 0, -1.0]]))
    array([0., 0., 0., 1.])
    """
    q = np.asarray(q, dtype=np.float64)
    _check_last(q, 4, "q")
    _, vecs = np.linalg.eigh(q.T @ q)
    return quat_canonical(vecs[:, -1])


def rotvec_to_quat(v: Array) -> np.ndarray:
    """Unit xyzw quaternions ``(..., 4)`` of rotation vectors ``(..., 3)`` (axis x angle in radians); numpy.

    >>> np.round(rotvec_to_quat(np.array([0, 0, math.pi])), 6)
    array([0., 0., 1., 0.])
    """
    v = np.asarray(v, dtype=np.float64)
    _check_last(v, 3, "v")
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    # sin(a/2)/a without 0/0: numpy's sinc is sin(pi x)/(pi x)
    return np.concatenate([0.5 * np.sinc(angle / (2 * np.pi)) * v, np.cos(angle / 2)], -1)


def quat_to_rotvec(q: Array) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (angle in ``[0, pi]``) of quaternions ``(..., 4)``; sign-invariant; numpy.

    >>> np.round(quat_to_rotvec(np.array([0, 0, -1.0, 0])), 6) + 0.0
    array([0.      , 0.      , 3.141593])
    """
    q = quat_canonical(quat_normalize(np.asarray(q, dtype=np.float64)))
    s = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., 3:])
    small = s < 1e-12
    return q[..., :3] * np.where(small, 2.0 / np.where(small, q[..., 3:], 1.0), angle / np.where(small, 1.0, s))


def quat_slerp(a: Array, b: Array, t: Array) -> np.ndarray:
    """Spherical interpolation from ``a`` (``t = 0``) to ``b`` (``t = 1``), quaternions ``(..., 4)``; numpy.

    Always along the shorter arc, so ``b`` and ``-b`` give the same rotations; the result has ``a``'s sign.

    >>> np.round(quat_slerp(np.array([0, 0, 0, 1.0]), np.array([0, 0, -1.0, 0]), 0.5), 6)
    array([0.      , 0.      , 0.707107, 0.707107])
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[..., None]
    return quat_multiply(a, rotvec_to_quat(t * quat_to_rotvec(quat_multiply(quat_inverse(a), b))))


def random_quaternions(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` uniformly random unit quaternions ``(n, 4)`` (normalised Gaussians).

    >>> random_quaternions(2, np.random.default_rng(0)).shape
    (2, 4)
    """
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


__all__ = [
    "quat_normalize",
    "quat_multiply",
    "quat_inverse",
    "quat_canonical",
    "quat_rotate",
    "quat_to_matrix",
    "matrix_to_quat",
    "pose_compose",
    "pose_inverse",
    "pose_to_matrix",
    "matrix_to_pose",
    "relative_object_pose",
    "rotation_error_deg",
    "position_error_cm",
    "project_points",
    "quat_average",
    "rotvec_to_quat",
    "quat_to_rotvec",
    "quat_slerp",
    "random_quaternions",
]
