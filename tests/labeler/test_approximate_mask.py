import cv2
import numpy as np

from mfpose.config import LabelerConfig
from mfpose.labeler.approximate_mask import Prior, approximate_mask, largest_component, minmax, process_csm


def _iou(a, b):
    return np.logical_and(a, b).sum() / max(1, np.logical_or(a, b).sum())


def test_thesis_constants_are_the_defaults():
    c = LabelerConfig()
    assert (
        c.cam_threshold,
        c.csm_std_factor,
        c.csm_blur_kernel,
        c.close_kernel,
        c.close_iterations,
        c.bg_threshold,
        c.min_mask_pixels,
    ) == (0.35, 4.0, 5, 3, 2, 0.20, 200)
    assert LabelerConfig.for_profile("thesis").min_mask_pixels == 200


def test_bright_square_on_noise_gives_a_mask_with_high_iou(square_scene):
    image, cam, csm, truth = square_scene()
    r = approximate_mask(image, cam, csm, LabelerConfig())
    assert r.source == "grabcut"
    assert _iou(r.mask, truth) > 0.85
    assert _iou(r.cam_mask, truth) < _iou(r.mask, truth)  # GrabCut sharpens the blurry CAM
    assert r.mask.shape == truth.shape and r.mask.dtype == bool
    assert 0 <= r.csm.min() and r.csm.max() <= 1 and r.cam_norm.max() == 1
    assert not (r.foreground_mask & ~r.cam_mask).any()  # foreground = CSM masked by the CAM
    assert not (r.background & r.cam_mask).any()
    whole = approximate_mask(image, cam, csm, LabelerConfig(grabcut_margin=None))  # GrabCut on the whole image
    assert whole.source == "grabcut" and _iou(whole.mask, truth) > 0.85


def test_small_grabcut_result_falls_back_to_the_foreground_model(square_scene):
    image, cam, csm, truth = square_scene()
    cfg = LabelerConfig(min_mask_pixels=10**6)  # every GrabCut result is "too small"
    r = approximate_mask(image, cam, csm, cfg)
    assert r.source == "foreground" and r.grabcut_pixels > 0
    assert np.array_equal(r.mask, r.foreground_mask) and r.mask.any()


def test_fallback_at_the_200_pixel_threshold(square_scene):
    # a 12x12 object (144 px <= 200): whatever GrabCut finds is at most a few hundred pixels
    image, cam, csm, truth = square_scene(squares=((40, 50, 12),))
    r = approximate_mask(image, cam, csm, LabelerConfig())
    if r.grabcut_pixels <= 200:
        assert r.source == "foreground" and np.array_equal(r.mask, r.foreground_mask)
    else:
        assert r.source == "grabcut"


def test_a_flat_cam_gives_an_empty_fallback_not_an_error(square_scene):
    image, _, csm, _ = square_scene()
    r = approximate_mask(image, np.zeros((12, 16), np.float32), csm)
    assert r.source == "foreground" and not r.mask.any() and r.grabcut_pixels == -1


def test_kinematic_prior_picks_the_object_near_the_robot(square_scene):
    image, cam, csm, truth = square_scene(squares=((10, 10, 36), (50, 90, 24)))
    near = np.zeros_like(truth)
    near[50:74, 90:114] = True
    cfg = LabelerConfig(cam_threshold=0.1)
    without = approximate_mask(image, cam, csm, cfg)
    assert _iou(without.mask, near) < 0.5  # the larger square wins without the prior
    r = approximate_mask(image, cam, csm, cfg, Prior(u=102, v=62, radius=18))
    assert _iou(r.mask, near) > 0.7


def test_csm_processing_orders():
    rng = np.random.default_rng(0)
    sparse = np.zeros((60, 80), np.float32)
    sparse[rng.integers(0, 60, 15), rng.integers(0, 80, 15)] = 1.0  # isolated hot pixels
    assert process_csm(sparse, sparse.shape, LabelerConfig()).max() == 1.0
    # the pseudocode's literal order (blur, then the pre-blur threshold) empties a sparse map
    assert process_csm(sparse, sparse.shape, LabelerConfig(csm_blur_before_threshold=True)).max() == 0.0


def test_helpers():
    assert np.array_equal(minmax(np.array([2.0, 4.0])), [0.0, 1.0])
    assert not minmax(np.ones(3)).any()
    b = np.zeros((10, 10), bool)
    b[0:2, 0:2] = True
    b[5:9, 5:9] = True
    assert largest_component(b).sum() == 16
    assert largest_component(b, Prior(0.5, 0.5, 1.0)).sum() == 4
    assert not largest_component(np.zeros((4, 4), bool)).any()


def test_kinematic_prior_from_the_robot_pose_covers_the_object(tiny_collection):
    from mfpose.data.ground_truth import load_gt_mask  # the test may look at ground truth; the labeler may not
    from mfpose.labeler import kinematic_prior

    ds, cfg = tiny_collection, LabelerConfig()
    frames = [f for f in ds.frames if f.object != "noclass"]
    covered = []
    for f in frames:
        p = kinematic_prior(ds, f, cfg)
        gt = load_gt_mask(ds.root, f)
        if gt.any():
            covered.append((gt & (p.distance(gt.shape) <= p.radius)).sum() / gt.sum())
    assert np.mean(covered) > 0.9


def test_the_same_frame_gives_the_same_mask_whatever_opencvs_rng_did_before(square_scene):
    # a textured object on texture: GrabCut's k-means start (OpenCV's global RNG) changes the result
    rng = np.random.default_rng(3)
    image, cam, csm, truth = square_scene(seed=3)
    image[truth] = rng.integers(60, 255, (int(truth.sum()), 3)).astype(np.uint8)
    masks = []
    for seed in (1, 2, 3):
        cv2.setRNGSeed(seed)
        cv2.randu(np.zeros((seed, 7)), 0, 1)
        masks.append(approximate_mask(image, cam, csm, LabelerConfig()).mask)
    assert all((m == masks[0]).all() for m in masks[1:])
