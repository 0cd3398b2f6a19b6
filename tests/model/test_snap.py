"""Masks snapped onto the image's edges: a soft border moves onto the object's, specks and tiny masks stay."""

import cv2
import numpy as np
import pytest

from mfpose.model.snap import snap_mask


def _scene(seed: int = 0, handle: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A noisy background with a lit disc and a thin handle (a mug's outline): image, its true mask."""
    rng = np.random.default_rng(seed)
    image = rng.integers(20, 90, (120, 160, 3)).astype(np.uint8)
    truth = np.zeros((120, 160), np.uint8)
    cv2.circle(truth, (70, 60), 22, 1, -1)
    if handle:
        cv2.ellipse(truth, (90, 60), (16, 18), 0, -90, 90, 1, 5)  # 5 px thick, its hole 11 px across
    image[truth > 0] = (200, 160, 40) + rng.integers(-15, 15, (int(truth.sum()), 3))
    return image, truth > 0


def _grown(mask: np.ndarray, px: int) -> np.ndarray:
    kernel = np.ones((2 * abs(px) + 1,) * 2, np.uint8)
    return (cv2.dilate if px > 0 else cv2.erode)(mask.astype(np.uint8), kernel) > 0


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


@pytest.mark.parametrize("grow", [3, -2])
def test_a_border_too_wide_or_too_tight_moves_onto_the_objects_edge(grow):
    image, truth = _scene(handle=False)
    soft = _grown(truth, grow)
    assert _iou(snap_mask(image, soft, 3, band_px=3), truth) > 0.97 > _iou(soft, truth) + 0.15  # its error < band


def test_a_thin_part_the_mask_holds_is_kept_and_its_hole_stays_open():
    image, truth = _scene()
    soft = _grown(truth, 2)  # the handle's hole narrowed to 7 px: GrabCut's smoothness alone would fill it
    snapped = snap_mask(image, soft, 3, band_px=2)
    handle = truth.copy()
    handle[:, :94] = False
    assert snapped[handle].all() and _iou(snapped, truth) > 0.95 > 0.9 > _iou(soft, truth)


def test_specks_away_from_the_object_and_tiny_masks_are_left_as_they_are():
    image, truth = _scene(1)
    soft = _grown(truth, 1)
    soft[100:103, 5:8] = True  # a speck in a corner: outside the window around the largest part
    snapped = snap_mask(image, soft, 2)
    assert snapped[100:103, 5:8].all() and _iou(snapped, truth) > 0.95
    tiny = np.zeros_like(truth)
    tiny[60:64, 70:74] = True  # its eroded core is too small to fit a colour model
    assert (snap_mask(image, tiny, 2) == tiny).all()
    assert (snap_mask(image, soft, 0) == soft).all() and not snap_mask(image, np.zeros_like(truth), 2).any()


def test_snapping_is_deterministic_and_checks_shapes():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (120, 160, 3)).astype(np.uint8)  # noise: GrabCut's k-means start then matters
    soft = np.zeros((120, 160), bool)
    soft[30:90, 40:120] = True
    image[soft] = (image[soft] * 0.6 + 60).astype(np.uint8)
    snapped = []
    for seed in (1, 2, 3, 123):  # whatever OpenCV's global RNG holds before
        cv2.setRNGSeed(seed)
        snapped.append(snap_mask(image, soft, 2, band_px=3))
    assert all((s == snapped[0]).all() for s in snapped)  # without its own reseed, 27-74 pixels differ
    with pytest.raises(ValueError, match="the mask is"):
        snap_mask(image, soft[:-1], 2)
