"""Temporal filters of a pose stream on SE(3) (SPEC §8, §10).

A filter takes one measured pose ``(7,)`` (``[x, y, z, qx, qy, qz, qw]``, see :mod:`mfpose.geometry`) per
frame and returns its estimate. Positions are filtered in R^3, rotations on SO(3) through rotation
vectors of relative rotations, so ``q`` and ``-q`` are the same measurement: a sign flip in the input
never moves the estimate, and the output keeps one sign from frame to frame (no flips).

``reset()`` forgets the state: the tracker calls it when the object is lost, so the first frame after
re-detection starts the filter afresh from its measurement instead of dragging a stale pose along.
``gate = (cm, deg)``: a measurement that far from the prediction also restarts the filter (a real jump,
e.g. between the discrete targets of a collection, rather than noise).
"""

from __future__ import annotations

import numpy as np

from mfpose.geometry import (
    position_error_cm,
    quat_inverse,
    quat_multiply,
    quat_normalize,
    quat_to_rotvec,
    rotation_error_deg,
    rotvec_to_quat,
)

FILTERS = ("none", "slerp", "cv")


class PoseFilter:
    """The identity filter (``none``) and the interface: ``filter(pose, dt=1.0) -> pose``, ``reset()``."""

    name = "none"  # its name in make_filter and in summaries

    def __init__(self, gate: tuple[float, float] | None = None):
        self.gate = gate
        self.state: np.ndarray | None = None

    def reset(self) -> None:
        self.state = None

    def __call__(self, pose: np.ndarray, dt: float = 1.0) -> np.ndarray:
        """The estimate ``(7,)`` after measuring ``pose`` ``(7,)``, ``dt`` frames after the previous one."""
        z = np.asarray(pose, dtype=np.float64).copy()
        z[3:] = quat_normalize(z[3:])
        if self.state is None or self._jumped(z, dt):
            self._start(z)
        else:
            self._step(z, dt)
        return self.state.copy()

    def _start(self, z: np.ndarray) -> None:
        self.state = z

    def _step(self, z: np.ndarray, dt: float) -> None:
        self.state = z if np.dot(z[3:], self.state[3:]) >= 0 else np.concatenate([z[:3], -z[3:]])

    def _predict(self, dt: float) -> np.ndarray:
        return self.state

    def _jumped(self, z: np.ndarray, dt: float) -> bool:
        if self.gate is None:
            return False
        p = self._predict(dt)
        return bool(position_error_cm(p[:3], z[:3]) > self.gate[0] or rotation_error_deg(p[3:], z[3:]) > self.gate[1])


class SlerpFilter(PoseFilter):
    """Exponential smoothing: position ``p += alpha (z - p)``, rotation ``q = slerp(q, z, alpha)``.

    Steady jitter shrinks by ``sqrt(alpha / (2 - alpha))``; a moving pose lags ``(1 - alpha) / alpha`` frames.
    """

    name = "slerp"  # its name in make_filter and in summaries

    def __init__(self, alpha: float = 0.5, gate: tuple[float, float] | None = None):
        super().__init__(gate)
        if not 0 < alpha <= 1:
            raise ValueError(f"alpha {alpha} must be in (0, 1]")
        self.alpha = alpha

    def _step(self, z: np.ndarray, dt: float) -> None:
        s = self.state
        r = quat_to_rotvec(quat_multiply(z[3:], quat_inverse(s[3:])))
        self.state = np.concatenate([s[:3] + self.alpha * (z[:3] - s[:3]), _turn(s[3:], self.alpha * r)])


class ConstantVelocityFilter(PoseFilter):
    """Alpha-beta filter on position and rotation: a constant-velocity motion is followed without lag.

    Predict ``p + v dt`` and ``exp(w dt) q``; correct by ``alpha`` of the residual, and the velocities
    ``v``, ``w`` (per frame; ``w`` a rotation vector, applied on the left) by ``beta / dt`` of it.
    """

    name = "cv"  # its name in make_filter and in summaries

    def __init__(self, alpha: float = 0.5, beta: float = 0.1, gate: tuple[float, float] | None = None):
        super().__init__(gate)
        if not (0 < alpha <= 1 and 0 <= beta < 2):
            raise ValueError(f"alpha {alpha} must be in (0, 1] and beta {beta} in [0, 2)")
        self.alpha, self.beta = alpha, beta

    def _start(self, z: np.ndarray) -> None:
        self.state, self.velocity = z, np.zeros(6)

    def _predict(self, dt: float) -> np.ndarray:
        s, v = self.state, self.velocity
        return np.concatenate([s[:3] + v[:3] * dt, _turn(s[3:], v[3:] * dt)])

    def _step(self, z: np.ndarray, dt: float) -> None:
        pred = self._predict(dt)
        r = np.concatenate([z[:3] - pred[:3], quat_to_rotvec(quat_multiply(z[3:], quat_inverse(pred[3:])))])
        self.state = np.concatenate([pred[:3] + self.alpha * r[:3], _turn(pred[3:], self.alpha * r[3:])])
        self.velocity = self.velocity + self.beta / max(dt, 1e-9) * r


def _turn(q: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    """``exp(rotvec) * q``, renormalised; keeps ``q``'s sign."""
    return quat_normalize(quat_multiply(rotvec_to_quat(rotvec), q))


def make_filter(
    name: str, alpha: float | None = None, beta: float | None = None, gate: tuple[float, float] | None = None
) -> PoseFilter:
    """The filter called ``name`` (``none``, ``slerp``, ``cv``) with its defaults unless given."""
    if name == "none":
        return PoseFilter(gate)
    if name == "slerp":
        return SlerpFilter(0.5 if alpha is None else alpha, gate)
    if name == "cv":
        return ConstantVelocityFilter(0.5 if alpha is None else alpha, 0.1 if beta is None else beta, gate)
    raise ValueError(f"unknown filter {name!r}; choose from {', '.join(FILTERS)}")
