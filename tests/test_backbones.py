import numpy as np
import pytest
import torch
from PIL import Image

from mfpose.backbones import ENDS, WeightsUnavailable, imagenet_logits, load_backbone

# shared/data/backgrounds/skimage_{chelsea,coffee}.png (scikit-image's CC0 samples) resized to 224x224,
# shipped so that the check runs on any checkout
ASSETS = __import__("pathlib").Path(__file__).resolve().parent / "assets"


def _image(name):
    im = Image.open(ASSETS / name).convert("RGB")
    return torch.tensor(np.asarray(im), dtype=torch.float32).permute(2, 0, 1)[None] / 255


def test_efficientnet_lite0_imagenet_weights_recognise_a_cat_and_an_espresso():
    bb = load_backbone("efficientnet_lite0", "stride32")
    assert bb.weights.startswith("imagenet")
    bb.eval()
    with torch.no_grad():
        cat = imagenet_logits(bb, _image("skimage_chelsea_224.png")).argmax(1).item()
        coffee = imagenet_logits(bb, _image("skimage_coffee_224.png")).argmax(1).item()
    assert 281 <= cat <= 285  # tabby, tiger cat, Persian, Siamese, Egyptian cat
    assert coffee == 967  # espresso


@pytest.mark.parametrize("name", list(ENDS))
def test_feature_shapes_for_any_input_size(name):
    for end, (channels, stride) in ENDS[name].items():
        bb = load_backbone(name, end, pretrained=False)
        out = bb(torch.rand(2, 3, 50, 75))
        assert out.shape[:2] == (2, channels)
        assert abs(out.shape[2] - 50 / stride) < 1 and abs(out.shape[3] - 75 / stride) < 1


def test_vgg16_loads_a_local_state_dict(tmp_path):
    from torchvision.models import vgg16

    torch.manual_seed(0)
    ref = vgg16(weights=None)
    torch.save(ref.state_dict(), tmp_path / "vgg16.pth")
    bb = load_backbone("vgg16", "pool3", weights=tmp_path / "vgg16.pth")
    assert bb.weights == f"file {tmp_path / 'vgg16.pth'}"
    x = torch.rand(1, 3, 32, 32)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    assert torch.allclose(bb(x), ref.features[:17]((x - mean) / std), atol=1e-5)


def test_vgg16_without_weights_is_never_silently_random(tmp_path, monkeypatch):
    from torchvision.models import VGG16_Weights

    monkeypatch.setattr(
        type(VGG16_Weights.IMAGENET1K_V1),
        "get_state_dict",
        lambda *a, **k: (_ for _ in ()).throw(OSError("no network")),
    )
    with pytest.raises(WeightsUnavailable, match="--weights FILE"):
        load_backbone("vgg16", "pool3")
    (tmp_path / "bad.pth").write_bytes(b"garbage")
    with pytest.raises(WeightsUnavailable, match="not a PyTorch state dict"):
        load_backbone("vgg16", "pool3", weights=tmp_path / "bad.pth")
    torch.save({"foo": torch.zeros(1)}, tmp_path / "other.pth")
    with pytest.raises(WeightsUnavailable, match="does not fit the model"):
        load_backbone("vgg16", "pool3", weights=tmp_path / "other.pth")


def test_frozen_backbone_keeps_its_statistics():
    bb = load_backbone("efficientnet_lite0", "stride8", pretrained=False)
    before = bb.body.bn0.running_mean.clone()
    bb.freeze()
    bb(torch.rand(2, 3, 32, 32))
    bb.train()
    bb(torch.rand(2, 3, 32, 32))
    assert torch.equal(before, bb.body.bn0.running_mean)
    assert not any(p.requires_grad for p in bb.parameters())


def test_several_layers_from_one_pass_equal_separate_passes():
    bb = load_backbone("efficientnet_lite0", "stride32", pretrained=False).eval()
    x = torch.rand(1, 3, 40, 64)
    with torch.no_grad():
        low, high = bb.features(x, ["stride8", None])
        assert torch.equal(low, bb(x, end="stride8")) and torch.equal(high, bb(x))
    with pytest.raises(ValueError, match="no earlier layer"):
        bb.features(x, ["pool3"])


def _with_statistics(net: torch.nn.Module) -> torch.nn.Module:
    """``net`` in eval mode with batch norms whose statistics and affine terms are not the identity's, so that
    folding them has something to fold."""
    gen = torch.Generator().manual_seed(0)
    for m in net.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            n = m.num_features
            m.running_mean.copy_(torch.randn(n, generator=gen) * 0.1)
            m.running_var.copy_(torch.rand(n, generator=gen) + 0.5)
            m.weight.data.copy_(torch.rand(n, generator=gen) + 0.5)
            m.bias.data.copy_(torch.randn(n, generator=gen) * 0.1)
    return net.eval()


def test_the_inference_copy_of_a_segmenter_folds_every_norm_and_gives_its_logits_at_any_size():
    from mfpose.backbones import inference_copy
    from mfpose.segmenter import FastSegmenter

    net = FastSegmenter(3, low_end="stride4", pretrained=False)
    gen = torch.Generator().manual_seed(1)
    for conv in (net.head.low_classifier, net.head.high_classifier):  # built at zero: logits that say nothing
        conv.weight.data.copy_(torch.randn(conv.weight.shape, generator=gen) * 0.1)
    net = _with_statistics(net)
    fast = inference_copy(net, torch.rand(1, 3, 48, 85))
    norms = [n for n, m in fast.named_modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    assert norms == ["backbone.classifier.1"]  # every norm that runs follows a layer (ImageNet's head does not run)
    assert any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in net.modules())  # the original keeps its
    assert all(p.is_contiguous(memory_format=torch.channels_last) for p in fast.parameters() if p.dim() == 4)
    for size in [(48, 85), (37, 53), (64, 64)]:  # the padding of stride-1 convolutions holds at every size
        x = torch.rand(2, 3, *size)
        with torch.no_grad():
            assert torch.allclose(fast(x), net(x), atol=1e-4, rtol=1e-4)


class _ReadTwice(torch.nn.Module):
    """A convolution whose output its norm and the sum both read: the norm cannot be folded into it."""

    def __init__(self):
        super().__init__()
        self.conv, self.norm = torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4)

    def forward(self, x):
        y = self.conv(x)
        return self.norm(y) + y


def test_a_norm_whose_layer_output_is_read_elsewhere_is_not_folded():
    from mfpose.backbones import inference_copy

    net = _with_statistics(_ReadTwice())
    x = torch.rand(1, 3, 10, 12)
    fast = inference_copy(net, x)
    assert isinstance(fast.norm, torch.nn.BatchNorm2d)
    with torch.no_grad():
        assert torch.allclose(fast(x), net(x), atol=1e-6)


def test_a_shared_base_is_read_as_it_is_not_copied_or_changed():
    """An object library's networks read one base: each network's copy must keep that one instance."""
    from mfpose.backbones import inference_copy

    def block():
        return torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4), torch.nn.ReLU())

    base = _with_statistics(block())
    head = _with_statistics(torch.nn.Sequential(torch.nn.Conv2d(4, 2, 1), torch.nn.BatchNorm2d(2)))
    net = torch.nn.Sequential(base, head).eval()
    x = torch.rand(1, 3, 10, 12)
    with torch.no_grad():
        want = net(x)
    fast_base = inference_copy(base, x)
    net[0] = fast_base
    before = {k: v.clone() for k, v in fast_base.state_dict().items()}
    fast = inference_copy(net, x, shared=(fast_base,))
    assert fast[0] is fast_base and fast[1] is not head
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.modules())
    assert all(torch.equal(before[k], v) for k, v in fast_base.state_dict().items())
    with torch.no_grad():
        assert torch.allclose(fast(x), want, atol=1e-5)
