"""Refinement from a perturbed pose recovers the true pose of a rendered frame."""

import numpy as np
import pytest

from mfpose.config import ModelConfig
from mfpose.geometry import pose_compose, rotation_error_deg, rotvec_to_quat
from mfpose.model import ObjectModel
from mfpose.model.figure import look_at
from mfpose.refine import refine_pose, silhouette_iou


@pytest.fixture(scope="module")
def box_model(box):
    return ObjectModel.build(box.views(40), ModelConfig.for_profile("tiny", voxel_mm=2.0, search_half_extent_m=0.08))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_refinement_recovers_a_perturbed_pose(box, box_model, seed):
    rng = np.random.default_rng(seed)
    truth = look_at(0.4 * np.array([0.6, 0.5, 0.62]))
    mask, image = box.render(truth)
    delta = np.concatenate([rng.normal(0, 0.006, 3), rotvec_to_quat(np.radians(8) * _unit(rng))])
    start = np.concatenate([truth[:3] + delta[:3], pose_compose(np.concatenate([np.zeros(3), delta[3:]]), truth)[3:]])
    r = refine_pose(box_model, image, mask, box.K, start)
    before, after = rotation_error_deg(start[3:], truth[3:]), rotation_error_deg(r.pose[3:], truth[3:])
    assert after < 3 and after < before / 2, (before, after)
    error = r.pose[:3] - truth[:3]  # the camera looks along its z: depth is what a silhouette pins down least
    assert np.linalg.norm(error[:2]) < 0.002 and abs(error[2]) < 0.015, error
    assert r.iou > silhouette_iou(box_model, truth, box.K, mask) - 0.05  # explains the mask as the true pose does


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)
