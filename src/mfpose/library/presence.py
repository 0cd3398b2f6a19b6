"""The library's multi-label presence head: one sigmoid per object, read off the shared base's feature map.

Each object's unit is a logistic unit on the base's feature vector at each cell of the map (a 1x1
convolution), learnt from the object's masks: cells the object covers against cells it does not, in its
own frames and in every other frame. An image's score is its highest cell's logit, turned into a
probability by a per-object scale and offset fitted on whole images (:func:`fit_presence_map`). Learnt
per cell, a unit cannot call the object present from the room around it, and a small object that lights
up a few cells is not averaged away.

Each unit is learnt alone, when the object is added, so adding one never changes another's; the library
stacks them into one layer (:class:`PresenceHeads`), so that asking "which objects are here" costs one
1x1 convolution of the map whatever the number of objects.

Shapes: feature maps ``(N, C, h, w)``; coverage ``(N, h, w)``, the fraction of each cell the object's mask
covers (:func:`cell_coverage`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

POSITIVE_COVERAGE = 0.3  # a cell at least this much covered by the object is the object; one not at all, not
VISIBLE_FRACTION = 0.01  # an image shows the object when its mask covers this much of it (as evaluated)


@torch.no_grad()
def feature_maps(base: nn.Module, images: Sequence[np.ndarray], size: tuple[int, int], batch: int = 16) -> torch.Tensor:
    """Base feature maps ``(N, C, h, w)`` of RGB uint8 images ``(H, W, 3)``, resized to ``size`` ``(h, w)``
    with area interpolation (as the Regressor's training and the tracker do)."""
    out = []
    for i in range(0, len(images), batch):
        x = torch.from_numpy(np.stack(images[i : i + batch])).permute(0, 3, 1, 2).float().div_(255)
        if tuple(x.shape[-2:]) != tuple(size):
            x = F.interpolate(x, size=tuple(size), mode="area")
        out.append(base(x))
    return torch.cat(out) if out else torch.zeros(0, 0, 0, 0)


def cell_coverage(masks: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """Masks ``(N, H, W)`` or ``(N, 1, H, W)`` in [0, 1] -> the fraction of each of a ``grid`` ``(h, w)`` of
    cells they cover ``(N, h, w)``.

    >>> m = torch.zeros(1, 4, 4); m[0, :2, :2] = 1
    >>> cell_coverage(m, (2, 2))
    tensor([[[1., 0.],
             [0., 0.]]])
    """
    if masks.ndim == 3:
        masks = masks[:, None]
    if masks.ndim != 4 or masks.shape[1] != 1:
        raise ValueError(f"masks must be (N, H, W) or (N, 1, H, W), got {tuple(masks.shape)}")
    return F.adaptive_avg_pool2d(masks.float(), tuple(grid))[:, 0]


def fit_presence(
    features: torch.Tensor, labels: torch.Tensor, l2: float = 1e-3, steps: int = 200
) -> tuple[torch.Tensor, torch.Tensor]:
    """One logistic unit ``(weight (D,), bias ())`` on features ``(N, D)`` for 0/1 ``labels`` ``(N,)``.

    The features are standardised, the two classes weighted equally (the object is a minority among the
    rest), ``l2`` penalises the standardised weights; L-BFGS from zero. The standardisation is folded into
    the returned weight and bias: ``sigmoid(features @ w + b)``.
    """
    if features.ndim != 2 or labels.shape != (len(features),):
        raise ValueError(f"features must be (N, D) and labels (N,), got {tuple(features.shape)}, {tuple(labels.shape)}")
    y = labels.double()
    n_pos, n_neg = float(y.sum()), float(len(y) - y.sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"a presence head needs samples with and without the object, got {n_pos:.0f} and {n_neg:.0f}")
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


@dataclass(frozen=True)
class PresenceUnit:
    """One object's presence: cell logits ``maps @ weight + bias``; image probability
    ``sigmoid(scale * max_cell_logit + offset)``."""

    weight: torch.Tensor  # (C,)
    bias: torch.Tensor  # ()
    scale: torch.Tensor  # ()
    offset: torch.Tensor  # ()

    def cell_logits(self, maps: torch.Tensor) -> torch.Tensor:
        """``(N, C, h, w)`` -> ``(N, h, w)``."""
        return PresenceHeads([""], [self]).cell_logits(maps)[:, 0]

    def probability(self, maps: torch.Tensor) -> torch.Tensor:
        """``(N, C, h, w)`` -> ``(N,)``."""
        return PresenceHeads([""], [self])(maps)[:, 0]

    def to_state(self) -> dict:
        return {"weight": self.weight, "bias": self.bias, "scale": self.scale, "offset": self.offset}


def fit_presence_map(
    maps: torch.Tensor,
    coverage: torch.Tensor,
    l2: float = 1e-3,
    steps: int = 200,
    negatives: int = 64,
    hard_negatives: int = 16,
    seed: int = 0,
) -> PresenceUnit:
    """An object's :class:`PresenceUnit` from feature maps ``(N, C, h, w)`` and its coverage ``(N, h, w)``
    of their cells (all zero on images without it).

    The cell unit learns from every cell the object covers at least :data:`POSITIVE_COVERAGE` of (and the
    best-covered cell of each image it covers :data:`VISIBLE_FRACTION` of), against
    ``negatives`` cells it does not touch drawn at random from each image, then again with each image's
    ``hard_negatives`` highest-scoring such cells added (the cells its max would pick). The scale and offset
    fit the images' max cell logits to whether one of their cells is the object; images that show less of
    it (but some) are left out of that fit.
    """
    if maps.ndim != 4 or coverage.shape != (maps.shape[0], *maps.shape[2:]):
        raise ValueError(
            f"maps must be (N, C, h, w) and coverage (N, h, w), got {tuple(maps.shape)}, {tuple(coverage.shape)}"
        )
    cells = maps.flatten(2).transpose(1, 2)  # (N, L, C), a view
    cov = coverage.flatten(1)
    shown = cov.mean(1) >= VISIBLE_FRACTION  # an object smaller than a cell still gives its image its best cell
    positive = (cov >= POSITIVE_COVERAGE) | (shown[:, None] & (cov == cov.amax(1, keepdim=True)))
    negative = cov <= 0
    gen = torch.Generator().manual_seed(seed)
    draw = torch.rand(cov.shape, generator=gen).masked_fill(~negative, -1.0)
    chosen = _top_cells(draw, negatives) & negative
    unit = None
    for _ in range(2):
        if unit is not None:  # hard negatives: where the first unit's max would land on a wrong cell
            logits = (cells @ unit[0] + unit[1]).masked_fill(~negative, -torch.inf)
            chosen |= _top_cells(logits, hard_negatives) & negative
        picked = positive | chosen
        try:
            unit = fit_presence(cells[picked], positive[picked].float(), l2, steps)
        except ValueError:
            raise ValueError(
                f"a presence head needs cells with and without the object, got {int(positive.sum())} of the "
                f"object (in {int(shown.sum())} images that show it) and {int(negative.sum())} without"
            ) from None
    weight, bias = unit
    score = (cells @ weight + bias).amax(1)
    shows, absent = positive.any(1), ~(cov > 0).any(1)
    decided = shows | absent
    scale, offset = fit_presence(score[decided, None], shows[decided].float(), l2, steps)
    return PresenceUnit(weight, bias, scale[0], offset)


def _top_cells(scores: torch.Tensor, k: int) -> torch.Tensor:
    """``(N, L)`` -> a boolean mask of each row's ``k`` highest entries."""
    out = torch.zeros_like(scores, dtype=torch.bool)
    if k > 0:
        out.scatter_(1, scores.topk(min(k, scores.shape[1]), 1).indices, True)
    return out


class PresenceHeads(nn.Module):
    """Every object's :class:`PresenceUnit` as one layer: feature maps ``(B, C, h, w)`` -> probabilities ``(B, K)``.

    >>> one, zero = torch.tensor(1.0), torch.tensor(0.0)
    >>> units = [PresenceUnit(torch.zeros(6), torch.tensor(b), one, zero) for b in (2.0, -2.0)]
    >>> PresenceHeads(["mug", "box"], units)(torch.zeros(1, 6, 3, 4)).round(decimals=2)
    tensor([[0.8800, 0.1200]])
    """

    def __init__(self, names: Sequence[str], units: Sequence[PresenceUnit]):
        super().__init__()
        if len(names) != len(units) or len({tuple(u.weight.shape) for u in units}) > 1:
            raise ValueError(f"{len(names)} names need as many units reading features of one size")
        self.names = list(names)
        for field in ("weight", "bias", "scale", "offset"):  # weight (K, C), the others (K,)
            rows = [getattr(u, field).float().reshape(-1) for u in units]
            stacked = torch.stack(rows) if rows else torch.zeros(0, 1)
            self.register_buffer(field, stacked if field == "weight" else stacked[:, 0])

    def cell_logits(self, maps: torch.Tensor) -> torch.Tensor:
        """``(B, C, h, w)`` -> every object's cell logits ``(B, K, h, w)`` (where each one is)."""
        if maps.ndim != 4:
            raise ValueError(f"feature maps must be (B, C, h, w), got {tuple(maps.shape)}")
        return torch.einsum("bchw,kc->bkhw", maps, self.weight) + self.bias[:, None, None]

    def probabilities(self, cell_logits: torch.Tensor) -> torch.Tensor:
        """Cell logits ``(B, K, h, w)`` -> presence probabilities ``(B, K)``."""
        return torch.sigmoid(self.scale * cell_logits.flatten(2).amax(2) + self.offset)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        return self.probabilities(self.cell_logits(maps))


def object_region(cell_logits: torch.Tensor, size: tuple[int, int], grow: int = 1) -> np.ndarray:
    """Where an object is, from its cell logits ``(h, w)``: the cells at or above 0 joined (8-connected) to
    its best cell, grown by ``grow`` cells, as an ``(H, W)`` bool mask of an image of ``size``. One blob, not
    every confident cell: the objects beside it light some of its cells too (on the multi-object split,
    the mug's map on the pitcher and remote standing on the table).

    >>> logits = -torch.ones(3, 8); logits[1, 1] = 2.0; logits[1, 6] = 1.0   # the object, and another blob
    >>> region = object_region(logits, (6, 16), grow=0)
    >>> bool(region[2:4, 2:4].all()), bool(region[:, 8:].any())
    (True, False)
    """
    from scipy import ndimage

    logits = cell_logits.detach().cpu().numpy()
    if logits.ndim != 2:
        raise ValueError(f"cell logits must be (h, w), got {logits.shape}")
    best = np.unravel_index(logits.argmax(), logits.shape)
    parts, _ = ndimage.label(logits >= min(0.0, logits[best]), structure=np.ones((3, 3)))
    cells = parts == parts[best]
    if grow:
        cells = ndimage.binary_dilation(cells, structure=np.ones((3, 3)), iterations=grow)
    (h, w), (height, width) = cells.shape, size
    return cells[np.arange(height) * h // height][:, np.arange(width) * w // width]


def presence_scores(probabilities: np.ndarray, labels: np.ndarray, threshold: float) -> dict:
    """Recall on the images that show the object and false-positive rate on the rest at ``threshold``."""
    probabilities, labels = np.asarray(probabilities, float), np.asarray(labels, bool)
    called = probabilities >= threshold
    return {
        "n_object": int(labels.sum()),
        "n_other": int((~labels).sum()),
        "recall": float(called[labels].mean()) if labels.any() else None,
        "false_positive_rate": float(called[~labels].mean()) if (~labels).any() else None,
    }


__all__ = [
    "feature_maps",
    "cell_coverage",
    "fit_presence",
    "fit_presence_map",
    "PresenceUnit",
    "PresenceHeads",
    "presence_scores",
    "object_region",
    "POSITIVE_COVERAGE",
    "VISIBLE_FRACTION",
]
