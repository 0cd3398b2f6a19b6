"""Class Activation Maps and Class Saliency Maps (SPEC §4, thesis §3.3.2-3.3.3).

- **CAM**: the fc8 map of the top-scoring class (the layer just before global average pooling).
- **CSM**: the gradient of the top class score (its pre-softmax GAP logit, k = 1) with respect to
  the input pixels, back-propagated with **guided backpropagation** (Springenberg et al. 2014): at
  every ReLU the backward pass lets through only *positive* gradients, and only where the forward
  input was positive. EfficientNet-Lite's ReLU6 gets the same rule, also zero where the forward input
  was at or above 6 (where ReLU6 is flat).

Guided backprop is done by swapping every ``nn.ReLU`` / ``nn.ReLU6`` module of a network for a
:class:`GuidedReLU` for the duration of a ``with guided_relus(model):`` block (the forward pass is
unchanged). Networks that call ``F.relu`` directly are not covered; ours use modules throughout.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


class _GuidedReLUFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, upper: float | None) -> torch.Tensor:  # type: ignore[override]
        ctx.save_for_backward(x)
        ctx.upper = upper
        return x.clamp(min=0) if upper is None else x.clamp(0, upper)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        (x,) = ctx.saved_tensors
        keep = (x > 0) & (grad > 0)
        if ctx.upper is not None:
            keep &= x < ctx.upper
        return grad * keep.to(grad.dtype), None


class GuidedReLU(nn.Module):
    """ReLU (``upper=None``) or ReLU6 (``upper=6``) whose backward passes only positive gradients
    where the forward input was positive (and below ``upper``).

    >>> x = torch.tensor([-1.0, 2.0, 3.0], requires_grad=True)
    >>> GuidedReLU()(x).mul(torch.tensor([5.0, -5.0, 5.0])).sum().backward()
    >>> x.grad.abs().tolist()
    [0.0, 0.0, 5.0]
    """

    def __init__(self, upper: float | None = None):
        super().__init__()
        self.upper = upper

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _GuidedReLUFn.apply(x, self.upper)


@contextmanager
def guided_relus(model: nn.Module):
    """Within the block, every ``nn.ReLU`` / ``nn.ReLU6`` of ``model`` is a :class:`GuidedReLU`.

    Yields the number of activations swapped; the original modules are put back on exit.
    """
    swapped: list[tuple[nn.Module, str, nn.Module]] = []
    for parent in list(model.modules()):
        for name, child in list(parent.named_children()):
            if isinstance(child, nn.ReLU6):
                upper = 6.0
            elif isinstance(child, nn.ReLU):
                upper = None
            else:
                continue
            swapped.append((parent, name, child))
            setattr(parent, name, GuidedReLU(upper))
    try:
        yield len(swapped)
    finally:
        for parent, name, child in reversed(swapped):
            setattr(parent, name, child)


@dataclass
class Saliency:
    """One image's maps: ``cam`` ``(h, w)`` (the fc8 map, classifier resolution), ``csm`` ``(H, W, 3)``
    (the guided gradient at the classifier's input resolution), ``cls`` the class they are of, ``probs``
    the softmax over the classes, ``top`` the highest scoring class."""

    cam: np.ndarray
    csm: np.ndarray
    cls: int
    top: int
    probs: np.ndarray


def cam_and_csm(model: nn.Module, image: torch.Tensor, cls: int | None = None, versus: int | None = None) -> Saliency:
    """CAM and guided-backprop CSM of one image ``(3, H, W)`` in ``[0, 1]`` for class ``cls``
    (``None``: the top-scoring class, the thesis' choice); with ``versus``, of ``cls``'s margin over
    that class (its CAM and logit subtracted; none when ``cls`` is it). One forward and one backward pass.

    ``model(images)`` must return ``(logits (B, K), cams (B, K, h, w))`` like :class:`GapHiRes`.
    """
    was_training = model.training
    model.eval()
    x = image.detach().float().unsqueeze(0).clone().requires_grad_(True)
    try:
        with torch.enable_grad(), guided_relus(model):
            logits, cams = model(x)
            top = int(logits[0].argmax())
            k = top if cls is None else int(cls)
            cam, score = cams[0, k], logits[0, k]
            if versus is not None and versus != k:
                cam, score = cam - cams[0, versus], score - logits[0, versus]
            score.backward()
    finally:
        model.train(was_training)
    grad = x.grad[0].permute(1, 2, 0).numpy().astype(np.float32)
    probs = F.softmax(logits[0].detach(), 0).numpy()
    return Saliency(cam=cam.detach().numpy().astype(np.float32), csm=grad, cls=k, top=top, probs=probs)
