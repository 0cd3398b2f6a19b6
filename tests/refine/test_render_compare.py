"""Refinement from a perturbed pose recovers the true pose of a rendered frame."""

import numpy as np
import pytest

from mfpose.config import RefineConfig
from mfpose.geometry import pose_compose, rotation_error_deg, rotvec_to_quat
from mfpose.model import ObjectModel
from mfpose.model.figure import look_at
from mfpose.refine import refine_pose, silhouette_iou


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_refinement_recovers_a_perturbed_pose(box, box_model, seed):
    rng = np.random.default_rng(seed)
    truth = look_at(0.4 * np.array([0.6, 0.5, 0.62]))
    mask, image = box.render(truth)
    delta = np.concatenate([rng.normal(0, 0.006, 3), rotvec_to_quat(np.radians(8) * _unit(rng))])
    start = np.concatenate([truth[:3] + delta[:3], pose_compose(np.concatenate([np.zeros(3), delta[3:]]), truth)[3:]])
    r = refine_pose(box_model, image, mask, box.K, start, RefineConfig(prior_deg=30))  # a weak hold on the start
    before, after = rotation_error_deg(start[3:], truth[3:]), rotation_error_deg(r.pose[3:], truth[3:])
    assert after < 3 and after < before / 2, (before, after)
    error = r.pose[:3] - truth[:3]  # the camera looks along its z: depth is what a silhouette pins down least
    assert np.linalg.norm(error[:2]) < 0.002 and abs(error[2]) < 0.015, error
    assert r.iou > silhouette_iou(box_model, truth, box.K, mask) - 0.05  # explains the mask as the true pose does


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


@pytest.fixture(scope="module")
def sphere():
    """A 5 cm sphere: its outline fixes the position and says nothing of its rotation."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.025)
    grey = np.full((len(mesh.vertices), 3), 128, np.uint8)
    return ObjectModel(np.asarray(mesh.vertices), np.asarray(mesh.faces), np.asarray(mesh.vertex_normals), grey)


def test_the_prior_holds_a_rotation_the_outline_cannot_see_and_the_position_converges(box, sphere, rng):
    truth = np.array([0.01, -0.005, 0.4, 0, 0, 0, 1.0])
    v, u = np.mgrid[: box.SIZE[0], : box.SIZE[1]] + 0.5
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(box.K).T
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    along = rays @ truth[:3]
    mask = np.linalg.norm(truth[:3] - along[..., None] * rays, axis=-1) < 0.025  # the sphere's exact silhouette
    start = np.concatenate([truth[:3] + [0.006, -0.004, 0.02], rotvec_to_quat(np.radians(30) * _unit(rng))])
    r = refine_pose(sphere, None, mask, box.K, start)
    assert rotation_error_deg(r.pose[3:], start[3:]) < 1.0  # nothing pulled it: it stays
    assert np.linalg.norm(r.pose[:3] - truth[:3]) < 0.004 and r.iou > 0.9


def test_an_empty_mask_leaves_the_pose_and_scores_zero(box, box_model):
    start = look_at(0.4 * np.array([0.6, 0.5, 0.62]))
    r = refine_pose(box_model, None, np.zeros(box.SIZE, bool), box.K, start)
    assert r.steps == 0 and r.iou == 0 and np.array_equal(r.pose, start)


def test_a_false_positive_far_from_the_object_is_left_out(box, box_model):
    truth = look_at(0.4 * np.array([0.6, 0.5, 0.62]))
    mask, image = box.render(truth)
    clean = refine_pose(box_model, image, mask, box.K, truth)
    mask = mask.copy()
    mask[110:120, 0:20] = True  # a blob on the floor, as a Segmenter gives in a new room
    r = refine_pose(box_model, image, mask, box.K, truth)
    assert r.iou == pytest.approx(clean.iou, abs=0.02) and np.linalg.norm(r.pose[:3] - clean.pose[:3]) < 0.002


def test_a_start_near_no_part_of_the_mask_keeps_its_largest_part():
    from mfpose.refine.render_compare import object_region

    mask = np.zeros((60, 80), bool)
    mask[5:25, 5:30] = True  # the largest part
    mask[40:45, 60:70] = True
    mask[50:52, 2:4] = True
    far = np.array([[75.0, 5.0], [78.0, 8.0]])  # the start projects into an empty corner
    kept = object_region(mask, far)
    assert kept.sum() == 20 * 25 and kept[5:25, 5:30].all()
    near = np.array([[62.0, 41.0], [66.0, 43.0]])
    assert (object_region(mask, near) == (mask & (np.arange(80) >= 40)[None] & (np.arange(60) >= 30)[:, None])).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_pose_jacobian_is_the_residuals_derivative_under_the_update(seed):
    """``_pose_jacobian`` against central differences of ``grad . project(exp(w) V + t + d)`` for a linear
    image ``grad . (u, v)``: the steps Gauss-Newton takes move the residuals as it predicts."""
    from mfpose.refine.render_compare import _exp, _pose_jacobian, _project

    rng = np.random.default_rng(seed)
    K = np.array([[300.0, 0, 48], [0, 280.0, 40], [0, 0, 1]])
    V = rng.normal(0, 0.05, (10, 3))  # the turned points, about the object's origin
    t = np.array([0.02, -0.03, 0.5])
    grad = rng.normal(0, 1, (10, 2))

    def residual(xi):
        return np.einsum("nk,nk->n", grad, _project(V @ _exp(xi[3:]).T + t + xi[:3], K))

    step = 1e-6
    numeric = np.stack(
        [(residual(step * np.eye(6)[i]) - residual(-step * np.eye(6)[i])) / (2 * step) for i in range(6)], 1
    )
    np.testing.assert_allclose(_pose_jacobian(grad, V + t, V, K), numeric, rtol=1e-5, atol=1e-6)


def test_bilinear_sampling_is_exact_on_pixel_centres_and_linear_images_and_clamps_at_the_border():
    from mfpose.refine.render_compare import bilinear

    rng = np.random.default_rng(0)
    a = rng.random((7, 9, 3))
    iy, ix = rng.integers(0, 6, 20), rng.integers(0, 8, 20)  # the last row and column blend a thousandth in
    np.testing.assert_allclose(bilinear(a, ix + 0.5, iy + 0.5), a[iy, ix], atol=1e-12)  # pixel i spans [i, i + 1)
    ramp = 2.0 * np.arange(9)[None, :] + 3.0 * np.arange(7)[:, None]  # value at pixel centre (x, y): 2x + 3y
    u, v = rng.uniform(0.5, 8.5, 50), rng.uniform(0.5, 6.5, 50)
    np.testing.assert_allclose(bilinear(ramp, u, v), 2 * (u - 0.5) + 3 * (v - 0.5), atol=0.01)
    np.testing.assert_allclose(bilinear(a, u, v)[:, 1], bilinear(a[..., 1], u, v))  # channels alike
    np.testing.assert_allclose(bilinear(ramp, np.array([-5.0]), np.array([-5.0])), [0.0])  # the corner pixel's


def _hand_over_the_top(box, mask, depth=0.3):
    """A depth map ``(H, W)`` of a plate ``depth`` m from the camera over the image's rows above 45 % of the mask's
    height (the robot's hand in front of what it holds), and the mask with those rows cut away."""
    ys, _ = np.nonzero(mask)
    top = int(ys.min() + 0.45 * (ys.max() - ys.min()))
    occluder = np.full(mask.shape, np.inf, np.float32)
    occluder[:top] = depth
    cut = mask.copy()
    cut[:top] = False
    return occluder, cut


@pytest.mark.parametrize("seed", [0, 1])
def test_a_known_occluder_in_front_is_left_out_of_the_position_and_the_turn_is_the_masks(box, box_model, seed):
    rng = np.random.default_rng(seed)
    truth = look_at(0.4 * np.array([0.6, 0.5, 0.62]))
    mask, image = box.render(truth)
    occluder, cut = _hand_over_the_top(box, mask)
    assert 0.3 < 1 - cut.sum() / mask.sum() < 0.6  # the plate hides a third to a half of the box
    delta = rotvec_to_quat(np.radians(8) * _unit(rng))
    start = np.concatenate([truth[:3] + rng.normal(0, 0.006, 3), pose_compose(np.r_[0, 0, 0, delta], truth)[3:]])
    cfg = RefineConfig(prior_deg=30)
    seen = refine_pose(box_model, image, cut, box.K, start, cfg, occluder=occluder)
    blind = refine_pose(box_model, image, cut, box.K, start, cfg)  # the cut edge taken for the box's
    assert blind.pose[2] - truth[2] > 0.02  # the cut mask, taken whole, puts the box too far away
    off = np.linalg.norm(seen.pose[:3] - truth[:3])
    assert off < 0.5 * np.linalg.norm(blind.pose[:3] - truth[:3]) and abs(seen.pose[2] - truth[2]) < 0.02
    assert rotation_error_deg(seen.pose[3:], blind.pose[3:]) < 0.01  # the turn is the whole mask's, as it was
    assert seen.iou > blind.iou + 0.03  # counted where the plate is not, the nearer box explains the cut mask better
    behind = refine_pose(box_model, image, cut, box.K, start, cfg, occluder=np.where(occluder < 1, 2.0, occluder))
    assert np.allclose(behind.pose, blind.pose)  # a plate 2 m away, behind the box, hides nothing


def test_the_position_pass_behind_an_occluder_takes_its_own_few_steps_and_lands_where_more_would(box, box_model):
    truth = look_at(0.4 * np.array([0.6, 0.5, 0.62]))
    mask, image = box.render(truth)
    occluder, cut = _hand_over_the_top(box, mask)
    start = np.concatenate([truth[:3] + [0.004, -0.003, 0.01], truth[3:]])
    first = refine_pose(box_model, image, cut, box.K, start, RefineConfig(prior_deg=30))  # no occluder: one pass
    few, many = (
        refine_pose(
            box_model, image, cut, box.K, start, RefineConfig(prior_deg=30, hand_iterations=n), occluder=occluder
        )
        for n in (6, 12)
    )
    assert few.steps - first.steps == 6 and many.steps - first.steps == 12  # the second pass's own budget
    assert np.linalg.norm(few.pose[:3] - many.pose[:3]) < 0.001  # within 1 mm of twelve steps
    assert np.linalg.norm(few.pose[:3] - truth[:3]) < 0.5 * np.linalg.norm(first.pose[:3] - truth[:3])
