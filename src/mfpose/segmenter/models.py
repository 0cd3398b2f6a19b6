"""The Segmenter's two networks (SPEC §5, thesis §3.4.2, §4.3.2).

Both take RGB images in ``[0, 1]`` ``(B, 3, H, W)`` of any size and return class logits
``(B, K, H, W)`` at the input size; class 0 is the background. Both split their trainable weights
into :meth:`new_parameters` (randomly initialised, the thesis' 1e-3) and :meth:`finetuned_parameters`
(pretrained and fine-tuned, 1e-4); everything else is frozen, batch-norm statistics included (the
thesis: "running means and variances for batchnorm layers were not updated"). ``.weights`` says
which weights were loaded.

- :class:`FastSegmenter`: EfficientNet-Lite0 (ImageNet weights from PyPI, :mod:`mfpose.backbones`)
  with torchvision's LR-ASPP head (``LRASPPHead``, Howard et al. 2019) on a stride-8 low-level map
  and a stride-16/32 high-level map; optionally fine-tunes the backbone's last stage.
- :class:`FaithfulSegmenter`: torchvision ``deeplabv3_resnet101`` with its last 1x1 classifier conv
  replaced for the library's classes (new), ``layer4`` and the ASPP fine-tuned, the rest frozen;
  torchvision's ``COCO_WITH_VOC_LABELS_V1`` weights when they can be had, else a local file.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
import torch.nn.functional as F
from torch import nn

from mfpose.backbones import ENDS, IMAGENET_MEAN, IMAGENET_STD, WeightsUnavailable, load_backbone, load_state_dict_file

BACKGROUND = "background"
MODELS = ("fast", "faithful")


class FastSegmenter(nn.Module):
    """EfficientNet-Lite0 + LR-ASPP head; logits at the stride of ``low_end``, upsampled bilinearly to the input.

    >>> m = FastSegmenter(2, pretrained=False)
    >>> m(torch.rand(1, 3, 48, 85)).shape
    torch.Size([1, 2, 48, 85])
    """

    def __init__(
        self,
        num_classes: int,
        low_end: str = "stride8",
        high_end: str = "stride32",
        head_channels: int = 128,
        finetune: bool = True,
        pretrained: bool = True,
        weights: str | None = None,
    ):
        from torchvision.models.segmentation.lraspp import LRASPPHead

        super().__init__()
        ends = list(ENDS["efficientnet_lite0"])
        if low_end not in ends or high_end not in ends or ends.index(low_end) >= ends.index(high_end):
            raise ValueError(
                f"the fast Segmenter needs a low_end before its high_end among {', '.join(ends)}; "
                f"got {low_end!r} and {high_end!r}"
            )
        self.low_end, self.high_end = low_end, high_end
        self.backbone = load_backbone("efficientnet_lite0", high_end, pretrained=pretrained, weights=weights)
        self.backbone.freeze()  # weights and statistics; a frozen backbone stays in eval mode
        if finetune:  # the last stage: the blocks after the end before high_end
            first = self.backbone.prefixes[ends[ends.index(high_end) - 1]]
            for p in self.backbone.body.blocks[first:].parameters():
                p.requires_grad_(True)
        self.head = LRASPPHead(
            ENDS["efficientnet_lite0"][low_end][0], self.backbone.channels, num_classes, head_channels
        )
        for conv in (self.head.low_classifier, self.head.high_classifier):
            # start from even odds: EfficientNet's unnormalised block outputs are large, and a randomly
            # initialised classifier on them starts at logits of several units (a cross-entropy of ~6)
            nn.init.zeros_(conv.weight)
            nn.init.zeros_(conv.bias)

    @property
    def weights(self) -> str:
        return f"backbone {self.backbone.weights}; LR-ASPP head new"

    def new_parameters(self) -> Iterator[nn.Parameter]:
        return iter(self.head.parameters())

    def finetuned_parameters(self) -> Iterator[nn.Parameter]:
        return (p for p in self.backbone.parameters() if p.requires_grad)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        low, high = self.backbone.features(images, [self.low_end, None])
        logits = self.head({"low": low, "high": high})
        return F.interpolate(logits, size=images.shape[-2:], mode="bilinear", align_corners=False)


class FaithfulSegmenter(nn.Module):
    """torchvision DeepLabV3-ResNet101 (output stride 8), last classifier conv new, ``layer4`` + ASPP
    fine-tuned, everything else and every batch-norm statistic frozen. Inputs are normalised with
    ImageNet's mean and std (the thesis subtracted a mean pixel).

    ``weights``: a local state dict of torchvision's ``deeplabv3_resnet101`` (any number of classes;
    its auxiliary head and last classifier conv are not used); ``pretrained`` without it loads
    torchvision's COCO-with-VOC-labels weights (online or from torch's cache) or says what to do.
    """

    def __init__(self, num_classes: int, finetune: bool = True, pretrained: bool = True, weights: str | None = None):
        from torchvision.models.segmentation import deeplabv3_resnet101

        super().__init__()
        net = deeplabv3_resnet101(weights=None, weights_backbone=None, num_classes=num_classes, aux_loss=False)
        if weights is not None:
            self.weights = f"file {weights}"
            _load_deeplab(net, load_state_dict_file(weights), str(weights))
        elif pretrained:
            from torchvision.models.segmentation import DeepLabV3_ResNet101_Weights

            try:
                sd = DeepLabV3_ResNet101_Weights.COCO_WITH_VOC_LABELS_V1.get_state_dict(progress=False)
            except Exception as e:  # noqa: BLE001  (no network, no cache: tell the user what to do)
                raise WeightsUnavailable(
                    f"torchvision's COCO-VOC DeepLabV3-ResNet101 weights cannot be loaded here ({type(e).__name__}); "
                    "pass a local copy of that state dict with --weights FILE, use --model fast, or ask for random "
                    "weights explicitly (--no-pretrained)"
                ) from None
            _load_deeplab(net, sd, "torchvision DeepLabV3_ResNet101_Weights.COCO_WITH_VOC_LABELS_V1")
            self.weights = "coco-voc (torchvision DeepLabV3_ResNet101_Weights.COCO_WITH_VOC_LABELS_V1)"
        else:
            self.weights = "random (pretrained=False)"
        self.net = net
        for p in net.parameters():
            p.requires_grad_(False)
        trained = [net.classifier[4]] + ([net.backbone.layer4, *list(net.classifier)[:4]] if finetune else [])
        for module in trained:
            for p in module.parameters():
                p.requires_grad_(True)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def train(self, mode: bool = True) -> FaithfulSegmenter:
        super().train(mode)
        for m in self.net.modules():  # frozen statistics, also in the fine-tuned layers
            if isinstance(m, nn.modules.batchnorm._BatchNorm):
                m.eval()
        return self

    def new_parameters(self) -> Iterator[nn.Parameter]:
        return iter(self.net.classifier[4].parameters())

    def finetuned_parameters(self) -> Iterator[nn.Parameter]:
        new = {id(p) for p in self.net.classifier[4].parameters()}
        return (p for p in self.net.parameters() if p.requires_grad and id(p) not in new)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net((images - self.mean) / self.std)["out"]


def _load_deeplab(net: nn.Module, sd: dict, what: str) -> None:
    """Load a ``deeplabv3_resnet101`` state dict except its auxiliary head and last classifier conv
    (the new layer); anything else missing means the file is another model."""
    sd = {k: v for k, v in sd.items() if not k.startswith(("aux_classifier.", "classifier.4."))}
    result = net.load_state_dict(sd, strict=False)
    missing = [k for k in result.missing_keys if not k.startswith("classifier.4.")]
    if missing or result.unexpected_keys:
        bad = missing[0] if missing else result.unexpected_keys[0]
        raise WeightsUnavailable(
            f"{what}: not a torchvision deeplabv3_resnet101 state dict "
            f"({len(missing)} tensors missing, {len(result.unexpected_keys)} unexpected, "
            f"such as {bad!r})"
        )


def build_model(cfg, num_classes: int) -> nn.Module:
    """The network a :class:`~mfpose.config.SegmenterConfig` names, with ``num_classes`` outputs."""
    if cfg.model == "fast":
        return FastSegmenter(
            num_classes, cfg.low_end, cfg.high_end, cfg.head_channels, cfg.finetune, cfg.pretrained, cfg.weights
        )
    if cfg.model == "faithful":
        return FaithfulSegmenter(num_classes, cfg.finetune, cfg.pretrained, cfg.weights)
    raise ValueError(f"unknown Segmenter model {cfg.model!r}; choose from {', '.join(MODELS)}")


__all__ = ["BACKGROUND", "MODELS", "FastSegmenter", "FaithfulSegmenter", "build_model"]
