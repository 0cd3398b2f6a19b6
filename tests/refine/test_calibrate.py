"""The refiner's scale of a carved model keeps the views it was carved from at their depth."""

import copy

import numpy as np

from mfpose.config import ModelConfig, RefineConfig
from mfpose.model import ObjectModel
from mfpose.refine.calibrate import silhouette_scale
from mfpose.refine.render_compare import PoseRefiner


def test_the_calibrated_scale_keeps_the_training_views_at_their_depth(box):
    views = box.views(30)
    model = ObjectModel.build(views, ModelConfig.for_profile("tiny", voxel_mm=2.0, search_half_extent_m=0.08))
    cfg = RefineConfig.for_profile("tiny")

    def depth_ratio(m) -> float:
        refiner = PoseRefiner(m, cfg)
        return float(np.median([refiner.refine(None, v.mask, v.K, v.pose).pose[2] / v.pose[2] for v in views[:12]]))

    before = depth_ratio(model)
    calibrated = copy.deepcopy(model)
    scale = silhouette_scale(calibrated, views, cfg)
    assert calibrated.card["silhouette_scale"] == scale and 0.9 < scale < 1.2
    after = depth_ratio(calibrated)
    assert abs(after - 1) < 0.005 and abs(after - 1) < abs(before - 1)
