"""The pick by the training views' features: the points a camera sees, a turn the outline cannot tell apart, and
the search of the turn."""

import dataclasses

import numpy as np
import pytest

from mfpose.config import RefineConfig
from mfpose.geometry import quat_multiply, rotation_error_deg, rotvec_to_quat
from mfpose.model.object_model import ModelError
from mfpose.model.retrieval import RetrievalBank
from mfpose.model.view_features import FILE, ViewFeatures
from mfpose.refine import Refiner
from mfpose.refine.agreement import ViewAgreement, seen_points
from mfpose.refine.render_compare import silhouette_iou


def _turned(pose: np.ndarray, deg: float) -> np.ndarray:
    """``pose`` turned by ``deg`` about the object's own z axis: the box's outline is the same at 180."""
    return np.concatenate([pose[:3], quat_multiply(pose[3:], rotvec_to_quat(np.radians(deg) * np.array([0, 0, 1.0])))])


@pytest.fixture(scope="module")
def frame_and_views(box, box_views):
    """The box seen as view 7 was, and the feature windows of the other 39 views (the frame's own left out)."""
    truth = box_views[7].pose
    mask, image = box.render(truth)
    return truth, mask, image, box_views[:7] + box_views[8:]


def test_a_surface_behind_another_is_seen_only_where_the_nearer_one_leaves_it_open():
    K = np.array([[400.0, 0, 80], [0, 400.0, 60], [0, 0, 1]])  # cells of 8 px: 1 cm at 0.5 m
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-1, 1, 41)), -1).reshape(-1, 2)
    front = np.c_[0.03 * grid, np.zeros(len(grid))]  # a 6 cm plate facing the camera
    back = np.c_[0.08 * grid, np.full(len(grid), 0.05)]  # a 16 cm one 5 cm behind it, facing it too
    points = np.r_[front, back]
    normals = np.tile([0, 0, -1.0], (len(points), 1))
    seen, _ = seen_points(points, normals, np.array([0, 0, 0.5, 0, 0, 0, 1]), K, (15, 20))
    assert seen[: len(front)].all()
    # the back plate's points seen from 0.5 m: behind the front plate's footprint (0.03 * 0.55 / 0.5 m across the
    # line of sight) where they are more than one cell (1.1 cm at 0.55 m) inside it, beside it beyond one cell
    reach = np.abs(back[:, :2]).max(1) * 0.5 / 0.55
    behind, beside = reach < 0.03 - 0.011, reach > 0.03 + 0.011
    on_image = np.abs(back[:, 0] * 400 / 0.55) < 80 - 8
    assert behind.sum() > 100 and not seen[len(front) :][behind].any()
    assert seen[len(front) :][beside & on_image].all()


def test_the_views_features_tell_apart_a_turn_the_outline_cannot(box, box_model, frame_and_views):
    truth, mask, image, others = frame_and_views
    turned = _turned(truth, 180)
    assert abs(silhouette_iou(box_model, truth, box.K, mask) - silhouette_iou(box_model, turned, box.K, mask)) < 0.02
    views = ViewFeatures.build(others)
    surface = Refiner(box_model).pose_refiner.surface
    agreement = ViewAgreement(views, surface.points, surface.normals)
    frame = views.describe(image)
    at_truth, at_turn = agreement(truth, box.K, frame, mask), agreement(turned, box.K, frame, mask)
    assert -1 <= at_turn < at_truth <= 1
    assert agreement(truth, box.K, frame, np.zeros_like(mask)) == -1  # no point in the mask: nothing agrees


def test_the_pick_by_features_keeps_the_start_whose_turn_the_views_show(box, box_model, frame_and_views):
    truth, mask, image, others = frame_and_views
    bank, views = RetrievalBank.build(others, 64), ViewFeatures.build(others)
    # a model whose colours are all grey, as a model carved from poor masks is half coloured: the score's colour
    # agreement cannot tell the box from its turn either
    grey = dataclasses.replace(box_model, colours=np.full_like(box_model.colours, 128))
    turned = _turned(truth, 180)
    found = {}
    for pick in ("outline", "features"):
        cfg = RefineConfig.for_profile("tiny", retrieval=3, pick=pick)
        found[pick] = Refiner(grey, cfg, bank, views).refine(image, mask, box.K, turned)
    assert found["outline"].start == 0 and rotation_error_deg(found["outline"].pose[3:], truth[3:]) > 170
    # the frame's own view is not among the training views: a retrieved one settles near the truth, on its side
    assert found["features"].start > 0 and rotation_error_deg(found["features"].pose[3:], truth[3:]) < 30
    cfg = RefineConfig.for_profile("tiny", retrieval=3, pick="features", pick_starts=1)
    one = Refiner(grey, cfg, bank, views).refine(image, mask, box.K, turned)
    assert rotation_error_deg(one.pose[3:], truth[3:]) < 30  # the start that agrees best before refinement


def test_the_search_moves_a_start_off_by_10_degrees_to_where_the_views_features_agree(box, box_model, frame_and_views):
    truth, mask, image, others = frame_and_views
    views = ViewFeatures.build(others)
    axis = np.array([0.6, 0.8, 0.0])  # not the box's z, about which its outline is the same at 180
    start = np.concatenate([truth[:3] + [0.01, 0, 0], quat_multiply(rotvec_to_quat(np.radians(10) * axis), truth[3:])])
    found = {}
    for rounds in (0, 1):
        cfg = RefineConfig.for_profile("tiny", pick="features", search_rounds=rounds)
        refiner = Refiner(box_model, cfg, None, views)
        found[rounds] = rotation_error_deg(refiner.refine(image, mask, box.K, start).pose[3:], truth[3:])
    # the outline alone leaves most of the turn (its IoU changes little with it); the features do not
    assert found[1] < 0.5 * found[0] and found[1] < 4
    agreement, frame = refiner.agreement, views.describe(image)
    turned = np.concatenate([truth[:3], start[3:]])  # where the outline puts it: the search turns it only
    searched = agreement.search(turned, box.K, frame, mask, 8.0)
    assert agreement(searched, box.K, frame, mask) > agreement(turned, box.K, frame, mask)
    assert rotation_error_deg(searched[3:], truth[3:]) < 8  # of 10; the outline's refinement takes it further
    np.testing.assert_array_equal(searched[:3], truth[:3])
    np.testing.assert_array_equal(agreement.search(searched, box.K, frame, mask, 8.0), searched)  # a maximum


def test_the_search_needs_the_pick_by_features():
    with pytest.raises(ValueError, match='refine setting search_rounds = 2: .* it needs pick = "features"'):
        RefineConfig(search_rounds=2)


def test_a_model_without_view_features_picks_by_the_outline_and_says_so(box_model, box_views, tmp_path):
    box_model.save(tmp_path)
    with pytest.warns(UserWarning, match=f"{FILE}: not there; the refiner picks by the outline"):
        assert Refiner.load(tmp_path, RefineConfig(pick="features")).agreement is None
    (tmp_path / FILE).write_bytes(b"not a zip")
    with pytest.raises(ModelError, match=f"{FILE}: not a file of training-view features"):
        Refiner.load(tmp_path, RefineConfig(pick="features"))
    ViewFeatures.build(box_views[:3]).save(tmp_path)
    assert Refiner.load(tmp_path, RefineConfig(pick="features")).agreement is not None
    assert Refiner.load(tmp_path).agreement is None  # the outline's pick reads no features
