"""The library's multi-label presence head: one sigmoid per object on the shared base's pooled features.

Each object's unit is learnt alone (:func:`fit_presence`), when the object is added, so adding one never
changes another's; the library stacks them into one linear layer (:class:`PresenceHeads`), so the
cost of asking "which objects are here" is one small matrix product whatever the number of objects.

Features: the shared frozen base's map of the raw image ``(B, C, h, w)``, pooled to ``(B, 2C)`` (mean,
then max over the map): the mean says what the image holds, the max where a small object lights a
channel up.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


def pooled_features(features: torch.Tensor) -> torch.Tensor:
    """``(B, C, h, w)`` base features -> ``(B, 2C)``: mean, then max over the map.

    >>> pooled_features(torch.ones(2, 3, 4, 5)).shape
    torch.Size([2, 6])
    """
    if features.ndim != 4:
        raise ValueError(f"features must be (B, C, h, w), got {tuple(features.shape)}")
    return torch.cat([features.mean((2, 3)), features.amax((2, 3))], 1)


@torch.no_grad()
def image_features(
    base: nn.Module, images: Sequence[np.ndarray], size: tuple[int, int], batch: int = 16
) -> torch.Tensor:
    """Pooled base features ``(N, 2C)`` of RGB uint8 images ``(H, W, 3)``, resized to ``size`` ``(h, w)``
    with area interpolation (as the Regressor's training and the tracker do)."""
    out = []
    for i in range(0, len(images), batch):
        x = torch.from_numpy(np.stack(images[i : i + batch])).permute(0, 3, 1, 2).float().div_(255)
        if tuple(x.shape[-2:]) != tuple(size):
            x = F.interpolate(x, size=tuple(size), mode="area")
        out.append(pooled_features(base(x)))
    return torch.cat(out) if out else torch.zeros(0, 0)


def fit_presence(
    features: torch.Tensor, labels: torch.Tensor, l2: float = 1e-3, steps: int = 200
) -> tuple[torch.Tensor, torch.Tensor]:
    """One logistic unit ``(weight (D,), bias ())`` on features ``(N, D)`` for 0/1 ``labels`` ``(N,)``.

    The features are standardised, the two classes weighted equally (the object's frames are a minority
    among noclass and the other objects'), ``l2`` penalises the standardised weights; L-BFGS from zero.
    The standardisation is folded into the returned weight and bias: ``sigmoid(features @ w + b)``.
    """
    if features.ndim != 2 or labels.shape != (len(features),):
        raise ValueError(f"features must be (N, D) and labels (N,), got {tuple(features.shape)}, {tuple(labels.shape)}")
    y = labels.double()
    n_pos, n_neg = float(y.sum()), float(len(y) - y.sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"a presence head needs frames with and without the object, got {n_pos:.0f} and {n_neg:.0f}")
    x = features.double()
    mean, std = x.mean(0), x.std(0).clamp_min(1e-6)
    z = (x - mean) / std
    weights = torch.where(y > 0, 0.5 / n_pos, 0.5 / n_neg)
    w = torch.zeros(x.shape[1], dtype=torch.float64, requires_grad=True)
    b = torch.zeros((), dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], lr=1.0, max_iter=steps, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = (weights * F.binary_cross_entropy_with_logits(z @ w + b, y, reduction="none")).sum() + l2 * (w * w).sum()
        loss.backward()
        return loss

    opt.step(closure)
    w, b = w.detach(), b.detach()
    return (w / std).float(), (b - (mean * w / std).sum()).float()


class PresenceHeads(nn.Module):
    """Every object's presence unit as one linear layer: pooled features ``(B, D)`` -> probabilities ``(B, K)``.

    >>> heads = PresenceHeads(["mug", "box"], torch.zeros(2, 6), torch.tensor([2.0, -2.0]))
    >>> heads(torch.zeros(1, 6)).round(decimals=2)
    tensor([[0.8800, 0.1200]])
    """

    def __init__(self, names: Sequence[str], weight: torch.Tensor, bias: torch.Tensor):
        super().__init__()
        if weight.ndim != 2 or bias.shape != (len(weight),) or len(names) != len(weight):
            raise ValueError(
                f"{len(names)} names need a weight (K, D) and a bias (K,), "
                f"got {tuple(weight.shape)}, {tuple(bias.shape)}"
            )
        self.names = list(names)
        self.register_buffer("weight", weight.float())
        self.register_buffer("bias", bias.float())

    def forward(self, pooled: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(pooled @ self.weight.T + self.bias)


def presence_scores(probabilities: np.ndarray, labels: np.ndarray, threshold: float) -> dict:
    """Recall on the object's frames and false-positive rate on the rest at ``threshold``."""
    probabilities, labels = np.asarray(probabilities, float), np.asarray(labels, bool)
    called = probabilities >= threshold
    return {
        "n_object": int(labels.sum()),
        "n_other": int((~labels).sum()),
        "recall": float(called[labels].mean()) if labels.any() else None,
        "false_positive_rate": float(called[~labels].mean()) if (~labels).any() else None,
    }


__all__ = ["pooled_features", "image_features", "fit_presence", "PresenceHeads", "presence_scores"]
