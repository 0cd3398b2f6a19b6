import numpy as np
import pytest
import torch
from torch import nn

from mfpose.backbones import load_backbone
from mfpose.regressor.siblings import VGGSibs
from mfpose.tracker.tracker import PoseNet


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


class StandInSegmenter:
    """The Segmenter contract (``model``, ``classes``, ``logits``, ``predict``): a 1x1 conv that calls
    pixels brighter than ``threshold`` in the red channel the object."""

    def __init__(self, threshold: float = 0.5, classes=("background", "mug")):
        self.classes = list(classes)
        self.model = nn.Conv2d(3, 2, 1).eval()
        with torch.no_grad():
            self.model.weight.zero_()
            self.model.weight[1, 0] = 10.0
            self.model.bias.copy_(torch.tensor([0.0, -10.0 * threshold]))

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)

    def predict(self, images: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255
        return self.logits(x).argmax(1).to(torch.uint8).numpy()


@pytest.fixture
def stand_in_segmenter():
    return StandInSegmenter()


@pytest.fixture
def random_posenet() -> PoseNet:
    """A randomly initialised PoseNet (tiny VGGSibs on EfficientNet-Lite0), positions around 0.5 m."""
    torch.manual_seed(0)
    model = VGGSibs(load_backbone("efficientnet_lite0", "stride16", pretrained=False), width=16)
    return PoseNet(model, (torch.tensor([0.0, 0.0, 0.5]), torch.full((3,), 0.1))).eval()
