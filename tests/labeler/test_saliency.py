import numpy as np
import pytest
import torch
from torch import nn

from mfpose.labeler.saliency import GuidedReLU, cam_and_csm, guided_relus

torch.set_num_threads(1)


@pytest.mark.parametrize("upper", [None, 6.0])
def test_guided_relu_backward_passes_only_positive_gradients_where_input_was_positive(upper):
    g = torch.Generator().manual_seed(0)
    x = (torch.randn(1000, generator=g) * 5).requires_grad_(True)
    grad_out = torch.randn(1000, generator=g)
    y = GuidedReLU(upper)(x)
    ref = x.detach().clamp(min=0) if upper is None else x.detach().clamp(0, upper)
    assert torch.equal(y.detach(), ref)  # the forward pass is the plain activation
    y.backward(grad_out)
    keep = (x.detach() > 0) & (grad_out > 0)
    if upper is not None:
        keep &= x.detach() < upper
    assert torch.equal(x.grad, grad_out * keep)
    assert (x.grad >= 0).all()
    assert (x.grad[x.detach() <= 0] == 0).all()


def test_guided_relus_swaps_and_restores_and_gives_the_guided_gradient():
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(5, 8), nn.ReLU(inplace=True), nn.Linear(8, 6), nn.ReLU6(), nn.Linear(6, 1))
    x = torch.randn(1, 5)
    plain_out = net(x)
    with guided_relus(net) as n:
        assert n == 2
        assert isinstance(net[1], GuidedReLU) and isinstance(net[3], GuidedReLU) and net[3].upper == 6.0
        xi = x.clone().requires_grad_(True)
        out = net(xi)
        out.sum().backward()
    assert isinstance(net[1], nn.ReLU) and isinstance(net[3], nn.ReLU6)
    assert torch.allclose(out, plain_out)
    # the same gradient by hand: at each activation keep positive gradients where the input was positive
    W1, W2, W3 = net[0].weight, net[2].weight, net[4].weight
    with torch.no_grad():
        a1 = net[0](x)
        a2 = net[2](a1.clamp(min=0))
        g = W3.clone()  # d out / d relu6 output
        g = g * ((a2 > 0) & (a2 < 6) & (g > 0))
        g = g @ W2
        g = g * ((a1 > 0) & (g > 0))
        g = g @ W1
    assert torch.allclose(xi.grad, g, atol=1e-6)


def test_efficientnet_relu6_are_guided_too():
    from mfpose.backbones import load_backbone

    bb = load_backbone("efficientnet_lite0", "stride16", pretrained=False)
    with guided_relus(bb) as n:
        assert n > 5
        assert not any(isinstance(m, (nn.ReLU, nn.ReLU6)) for m in bb.modules())
    assert any(isinstance(m, nn.ReLU6) for m in bb.modules())


def test_cam_and_csm_of_the_top_class():
    from mfpose.labeler.classifier import GapHiRes

    torch.manual_seed(0)
    model = GapHiRes(["noclass", "mug", "remote"], "efficientnet_lite0", "stride16", (8, 8), pretrained=False)
    img = torch.rand(3, 48, 85)
    s = cam_and_csm(model, img)
    logits, cams = model.eval()(img[None])
    assert s.top == s.cls == int(logits[0].argmax())
    assert s.cam.shape == (3, 6) and np.allclose(s.cam, cams[0, s.top].detach().numpy(), atol=1e-5)
    assert s.csm.shape == (48, 85, 3) and np.isfinite(s.csm).all()
    assert abs(s.probs.sum() - 1) < 1e-5
    other = cam_and_csm(model, img, cls=(s.top + 1) % 3)
    assert other.cls != s.top and other.top == s.top
    assert not any(isinstance(m, GuidedReLU) for m in model.modules())  # swapped back


def test_the_margin_over_noclass_cancels_what_every_class_shares():
    from mfpose.labeler.classifier import GapHiRes

    torch.manual_seed(0)
    model = GapHiRes(["noclass", "mug", "remote"], "efficientnet_lite0", "stride16", (8, 8), pretrained=False)
    img = torch.rand(3, 48, 85)
    own, margin = cam_and_csm(model, img, cls=2), cam_and_csm(model, img, cls=2, versus=0)
    with torch.no_grad():  # a term every class's logit shares: the softmax cannot see it
        model.fc8.weight += torch.randn_like(model.fc8.weight[:1])
        model.fc8.bias += 0.5
    own2, margin2 = cam_and_csm(model, img, cls=2), cam_and_csm(model, img, cls=2, versus=0)
    assert np.allclose(margin.cam, margin2.cam, atol=1e-5) and np.allclose(margin.csm, margin2.csm, atol=1e-6)
    assert not np.allclose(own.cam, own2.cam, atol=1e-3)  # the class's own CAM moves with it
    assert np.allclose(margin.probs, margin2.probs, atol=1e-5)
    same = cam_and_csm(model, img, cls=0, versus=0)  # noclass against itself: its own maps
    assert np.allclose(same.cam, cam_and_csm(model, img, cls=0).cam)


def test_auto_takes_the_margin_with_several_objects_only():
    from mfpose.config import LabelerConfig
    from mfpose.labeler.label import versus_class

    mol, sol = ["noclass", "mug", "remote"], ["noclass", "mug"]
    assert versus_class(mol, LabelerConfig()) == 0 and versus_class(sol, LabelerConfig()) is None
    assert versus_class(mol, LabelerConfig(cam_versus="none")) is None
    assert versus_class(sol, LabelerConfig(cam_versus="noclass")) == 0
