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
