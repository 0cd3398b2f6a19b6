import cv2
import numpy as np
import pytest


def _square_scene(h=96, w=128, squares=((30, 40, 28),), seed=0):
    """Noise image with bright squares (top, left, size); a coarse blurry CAM on each, and a CSM that is
    strong on the squares and weak noise elsewhere."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 90, (h, w, 3)).astype(np.uint8)
    truth = np.zeros((h, w), bool)
    for t, l, s in squares:
        image[t : t + s, l : l + s] = (230, 220, 40)
        truth[t : t + s, l : l + s] = True
    small = cv2.resize(truth.astype(np.float32), (w // 8, h // 8), interpolation=cv2.INTER_AREA)
    cam = cv2.GaussianBlur(small, (3, 3), 0) * 5 - 1  # raw logits: any offset and scale
    csm = rng.normal(0, 0.01, (h, w, 3)).astype(np.float32)
    csm[truth] += rng.normal(0, 1.0, (int(truth.sum()), 3))
    return image, cam, csm, truth


@pytest.fixture
def square_scene():
    """``f(h, w, squares, seed) -> (image, cam, csm, truth)``: the synthetic scene of the Algorithm 1 tests."""
    return _square_scene
