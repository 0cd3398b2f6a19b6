import pytest
import roma
import torch

from mfpose.backbones import load_backbone
from mfpose.regressor.siblings import ROTATION_HEADS, UnifiedRegressor, VGGSibs


@pytest.fixture(scope="module")
def base():
    return load_backbone("efficientnet_lite0", "stride16")  # ImageNet: a random one maps every image alike


@pytest.mark.parametrize("head", ROTATION_HEADS)
def test_outputs_are_unit_quaternions_for_any_input_size(base, head):
    m = VGGSibs(base, rotation_head=head, width=16).eval()
    for size in ((48, 85), (96, 160)):
        p, q = m(torch.rand(3, 3, *size))
        assert p.shape == (3, 3) and q.shape == (3, 4)
        assert torch.allclose(q.norm(dim=1), torch.ones(3), atol=1e-5)
        assert roma.is_rotation_matrix(roma.unitquat_to_rotmat(q), epsilon=1e-4)


def test_siblings_share_no_weights(base):
    m = VGGSibs(base, width=16).train()
    pos = {id(p) for p in m.position.parameters()}
    assert not pos & {id(p) for p in m.orientation.parameters()}
    p, q = m(torch.rand(4, 3, 48, 85))
    p.sum().backward()  # the position loss alone reaches no orientation weight
    assert all(t.grad is None or not t.grad.any() for t in m.orientation.parameters())
    assert any(t.grad is not None and t.grad.any() for t in m.position.parameters())


def test_orientation_sibling_takes_its_own_augmented_copy(base):
    m = VGGSibs(base, width=16).eval()
    x, y = torch.rand(2, 3, 48, 85), torch.rand(2, 3, 48, 85)
    p1, q1 = m(x, images_ori=y)
    p2, q2 = m(x)
    assert torch.allclose(p1, p2) and not torch.allclose(q1, q2)


def test_vgg16_base_and_unified_ablation():
    vgg = load_backbone("vgg16", "pool3", pretrained=False)
    p, q = VGGSibs(vgg, width=16).eval()(torch.rand(2, 3, 40, 64))
    assert p.shape == (2, 3) and q.shape == (2, 4)
    p, q = UnifiedRegressor(vgg, width=16).eval()(torch.rand(2, 3, 40, 64))
    assert p.shape == (2, 3) and torch.allclose(q.norm(dim=1), torch.ones(2), atol=1e-5)


def test_orientation_sibling_can_read_an_earlier_layer(base):
    m = VGGSibs(base, width=16, orientation_end="stride8").eval()
    x = torch.rand(2, 3, 64, 96)
    assert m.orientation_features(x).shape == (2, 40, 8, 12)
    p, q = m(x)
    assert p.shape == (2, 3) and torch.allclose(q.norm(dim=1), torch.ones(2), atol=1e-5)
    with pytest.raises(ValueError, match="no earlier layer 'stride32'"):
        base(x, "stride32")


@pytest.mark.parametrize("head", ROTATION_HEADS)
def test_rotation_head_can_start_at_a_given_rotation(base, head):
    q = roma.random_unitquat(1, generator=torch.Generator().manual_seed(0))[0]
    m = VGGSibs(base, rotation_head=head, width=16).eval()
    m.orientation.start_at(-q, weight_scale=0.0)  # the sign of q does not matter
    _, out = m(torch.rand(2, 3, 48, 85))
    assert torch.allclose(
        roma.rotmat_geodesic_distance(roma.unitquat_to_rotmat(out), roma.unitquat_to_rotmat(q)),
        torch.zeros(2),
        atol=1e-3,
    )
    m2 = VGGSibs(base, rotation_head=head, width=16).eval()
    m2.orientation.start_at(q)  # the default keeps a tenth of the random weights: outputs near q, not equal
    _, out2 = m2(torch.rand(2, 3, 48, 85))
    err = roma.rotmat_geodesic_distance(roma.unitquat_to_rotmat(out2), roma.unitquat_to_rotmat(q))
    assert (err < 0.5).all()


class _Fixed(torch.nn.Module):
    """A member that outputs a given tensor whatever its input."""

    def __init__(self, out):
        super().__init__()
        self.out = out

    def forward(self, f):
        return self.out


def test_ensemble_rotation_mean_ignores_each_members_sign():
    from mfpose.regressor.siblings import SiblingEnsemble

    q = roma.random_unitquat(3)
    near = roma.quat_product(roma.rotvec_to_unitquat(torch.tensor([[0.0, 0.0, 0.2]]).expand(3, 3)), q)
    outs = iter([q, -near, near])  # the second member: the same rotation as the third, opposite sign
    e = SiblingEnsemble(lambda: _Fixed(next(outs)), 3, rotation=True).eval()
    mean = e(torch.zeros(3, 1))
    assert torch.allclose(mean.norm(dim=-1), torch.ones(3), atol=1e-6)
    # two members at +0.2 rad about z, one at 0: the mean lies between, nearer the pair (0.2 * 2/3 rad)
    angle = roma.rotvec_geodesic_distance(roma.unitquat_to_rotvec(q), roma.unitquat_to_rotvec(mean))
    assert torch.allclose(angle, torch.full((3,), 0.2 * 2 / 3), atol=1e-3)
    same = SiblingEnsemble(lambda: _Fixed(-q), 2, rotation=True).eval()  # equal members: that rotation
    same = same(torch.zeros(3, 1))
    assert torch.allclose(roma.unitquat_to_rotmat(same), roma.unitquat_to_rotmat(q), atol=1e-6)


def test_heads_are_separate_siblings_whose_mean_is_the_pose(base):
    m = VGGSibs(base, width=16, heads=3).train()
    x = torch.rand(4, 3, 48, 85)
    p, q = m(x)
    assert p.shape == (3, 4, 3) and q.shape == (3, 4, 4)  # training: every head's own output
    assert not torch.allclose(p[0], p[1])  # each from its own initialisation
    m.eval()
    p, q = m(x)
    assert p.shape == (4, 3) and q.shape == (4, 4)
    f = base(x)
    members = torch.stack([s(f) for s in m.position.members])
    assert torch.allclose(p, members.mean(0), atol=1e-6)


def test_each_head_can_learn_from_its_own_batch(base):
    m = VGGSibs(base, width=16, heads=2, dropout=0.0).train()
    with torch.no_grad():
        f = torch.stack([base(torch.rand(4, 3, 48, 85)), base(torch.rand(4, 3, 48, 85))])  # (heads, B, C, h, w)
        p = m.position(f)
        assert p.shape == (2, 4, 3)
        for i, member in enumerate(m.position.members):
            assert torch.allclose(p[i], member(f[i]), atol=1e-6)
        assert not torch.allclose(m.position(f[0])[1], p[1])  # head 1 saw its own batch, not head 0's
