"""The training views' feature windows: around each mask, of unit features, saved and read back, bad files named."""

import numpy as np
import pytest

from mfpose.model.view_features import FILE, STRIDE, FeatureMap, ViewFeatures


def test_each_view_keeps_its_unit_features_around_its_mask_and_they_round_trip(box_views, tmp_path):
    views = box_views[:5]
    features = ViewFeatures.build(views)
    assert len(features.poses) == 5 and np.allclose(features.poses, [v.pose for v in views])
    whole = FeatureMap()(views[2].image)
    h, w = views[2].mask.shape
    assert whole.shape[:2] == (-(-h // STRIDE), -(-w // STRIDE))
    assert np.allclose(np.linalg.norm(whole, axis=2), 1, atol=1e-5)
    x0, y0, bw, bh = features.boxes[2]
    ys, xs = np.nonzero(views[2].mask)
    assert x0 * STRIDE <= xs.min() and (x0 + bw) * STRIDE > xs.max()  # the mask's box lies within the window
    assert y0 * STRIDE <= ys.min() and (y0 + bh) * STRIDE > ys.max()
    assert np.allclose(features.windows[2], whole[y0 : y0 + bh, x0 : x0 + bw], atol=2e-3)  # float16
    features.save(tmp_path)
    loaded = ViewFeatures.load(tmp_path)
    assert np.array_equal(loaded.boxes, features.boxes) and np.allclose(loaded.K, features.K)
    assert all(np.array_equal(a, b.astype(np.float32)) for a, b in zip(loaded.windows, features.windows))


def test_a_missing_file_is_none_and_a_broken_one_is_named(box_views, tmp_path):
    assert ViewFeatures.load(tmp_path) is None
    (tmp_path / FILE).write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=f"{FILE}: not a file of training-view features"):
        ViewFeatures.load(tmp_path)
    ViewFeatures.build(box_views[:2]).save(tmp_path)
    with np.load(tmp_path / FILE) as z:
        parts = {k: z[k] for k in z.files}
    np.savez(tmp_path / FILE, **{**parts, "cells": parts["cells"][:-1]})  # one cell short of the windows
    with pytest.raises(ValueError, match=f"{FILE}: not a file of training-view features"):
        ViewFeatures.load(tmp_path)
