import numpy as np
import pytest
import roma
import torch
from scipy.spatial.transform import Rotation

from mfpose.geometry import quat_canonical, random_quaternions
from mfpose.losses import mse_mse, mse_quatdif, pose_loss, quatdif, rotmat_geodesic

Q = torch.tensor(random_quaternions(16, np.random.default_rng(0)))
P = torch.randn(16, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))


def test_quatdif_is_zero_for_q_and_minus_q():
    assert quatdif(Q, -Q).item() == pytest.approx(0.0, abs=1e-6)
    lp, lq = mse_quatdif(P, Q, P, -Q)
    assert lp.item() == 0 and lq.item() == pytest.approx(0.0, abs=1e-6)


def test_mse_mse_trains_on_the_canonical_hemisphere():
    lp, lq = mse_mse(P, quat_canonical(Q), P, -Q)  # a canonical prediction of -q costs nothing
    assert lq.item() == pytest.approx(0.0, abs=1e-12)
    assert mse_mse(P, -quat_canonical(Q), P, Q)[1].item() == pytest.approx(1.0)  # the other hemisphere: |2q|²/4


def test_quatdif_is_the_geodesic_angle():
    other = torch.tensor(random_quaternions(16, np.random.default_rng(1)))
    ref = (Rotation.from_quat(Q.numpy()).inv() * Rotation.from_quat(other.numpy())).magnitude().mean()
    assert quatdif(Q, other).item() == pytest.approx(ref, abs=1e-9)


@pytest.mark.parametrize("sign", [1, -1])
def test_gradients_are_finite_at_zero_error(sign):
    q = Q.clone().requires_grad_()
    (mse_quatdif(P, q, P, sign * Q)[1]).backward()
    assert torch.isfinite(q.grad).all()
    R = roma.unitquat_to_rotmat(Q).clone().requires_grad_()
    rotmat_geodesic(R, roma.unitquat_to_rotmat(Q)).backward()
    assert torch.isfinite(R.grad).all()


def test_unknown_loss_is_named():
    with pytest.raises(ValueError, match="unknown loss 'l1'"):
        pose_loss("l1", P, Q, P, Q)
