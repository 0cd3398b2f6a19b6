"""The refiner's scale of a model, calibrated on the views it was carved from.

A voted hull is a little smaller than the masks it was carved from (a voxel stays only where 95 % of
them agree), so refinement against masks of that kind (the Segmenter learns the Labeler's) would move
the object closer to fill them: on the seed-0 mug's training views, from their true poses, 4.8 % of
the distance. ``silhouette_scale`` finds the scale (about the model's box centre) at which refinement
from the views' own poses leaves their distance unchanged (median), by fixed-point steps
``s <- s * z_true / z_refined``; the refiner reads it from the card (``silhouette_scale``).
"""

from __future__ import annotations

import numpy as np

from mfpose.config import RefineConfig
from mfpose.model.carve import View
from mfpose.model.object_model import ObjectModel
from mfpose.refine.render_compare import PoseRefiner


def silhouette_scale(
    model: ObjectModel, views: list[View], cfg: RefineConfig | None = None, n: int = 40, rounds: int = 3
) -> float:
    """The scale at which refining ``n`` of ``views`` (spread evenly) from their true poses keeps their depth."""
    picked = [views[i] for i in np.linspace(0, len(views) - 1, min(n, len(views))).round().astype(int)]
    scale = 1.0
    for _ in range(rounds):
        model.card["silhouette_scale"] = scale
        refiner = PoseRefiner(model, cfg)
        ratios = [r.pose[2] / v.pose[2] for v in picked if (r := refiner.refine(None, v.mask, v.K, v.pose)).steps]
        if not ratios:
            break
        scale /= float(np.median(ratios))
    model.card["silhouette_scale"] = round(scale, 4)
    return model.card["silhouette_scale"]


__all__ = ["silhouette_scale"]
