"""Pose losses (SPEC §6): MSE+MSE, MSE+QuatDif, and the geodesic loss for 6-D / 9-D rotation heads.

Poses follow :mod:`mfpose.geometry`: position ``(B, 3)`` and unit xyzw quaternion ``(B, 4)``. Every
rotation term is zero for ``q`` and ``-q`` and has a finite gradient at zero error.
"""

from __future__ import annotations

import torch

from mfpose.geometry import quat_canonical, rotation_error_deg

LOSSES = ("mse+mse", "mse+quatdif")


def quatdif(pred_q: torch.Tensor, true_q: torch.Tensor) -> torch.Tensor:
    """Mean geodesic angle (radians) between quaternions ``(B, 4)``; the thesis' QuatDif, sign-fixed.

    >>> q = torch.tensor([[0.0, 0.0, 0.0, 1.0]])
    >>> float(quatdif(q, -q))
    0.0
    """
    return torch.deg2rad(rotation_error_deg(pred_q, true_q)).mean()


def mse_mse(pred_p, pred_q, true_p, true_q) -> tuple[torch.Tensor, torch.Tensor]:
    """MSE on position and on the quaternion, the target canonicalised to ``w >= 0`` (thesis §4.3.3).

    Returns ``(position_term, rotation_term)``.
    """
    return torch.mean((pred_p - true_p) ** 2), torch.mean((pred_q - quat_canonical(true_q)) ** 2)


def mse_quatdif(pred_p, pred_q, true_p, true_q) -> tuple[torch.Tensor, torch.Tensor]:
    """MSE on position and the geodesic angle (QuatDif) on rotation; sign-invariant.

    >>> p = torch.zeros(1, 3); q = torch.tensor([[0.6, 0.0, 0.0, 0.8]])
    >>> [float(t) for t in mse_quatdif(p, q, p, -q)]
    [0.0, 0.0]
    """
    return torch.mean((pred_p - true_p) ** 2), quatdif(pred_q, true_q)


def pose_loss(name: str, pred_p, pred_q, true_p, true_q) -> tuple[torch.Tensor, torch.Tensor]:
    """``(position_term, rotation_term)`` of loss ``name`` (one of :data:`LOSSES`)."""
    if name == "mse+mse":
        return mse_mse(pred_p, pred_q, true_p, true_q)
    if name == "mse+quatdif":
        return mse_quatdif(pred_p, pred_q, true_p, true_q)
    raise ValueError(f"unknown loss {name!r}; choose from {', '.join(LOSSES)}")


def rotmat_geodesic(pred_R: torch.Tensor, true_R: torch.Tensor) -> torch.Tensor:
    """Mean geodesic angle (radians) between rotation matrices ``(B, 3, 3)``, for 6-D / 9-D heads.

    Computed through quaternions (roma) so the gradient stays finite at zero error.
    """
    import roma

    return quatdif(roma.rotmat_to_unitquat(pred_R), roma.rotmat_to_unitquat(true_R))
