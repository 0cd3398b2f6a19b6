import numpy as np
import pytest
import torch

from mfpose.library import PresenceHeads, fit_presence, pooled_features, presence_scores


def _clusters(n_pos, n_neg, d=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    neg = torch.randn(n_neg, d, generator=g)
    pos = torch.randn(n_pos, d, generator=g)
    pos[:, :3] += 3.0  # the object lights up three channels
    return torch.cat([pos, neg]), torch.cat([torch.ones(n_pos), torch.zeros(n_neg)])


def test_a_rare_object_is_found_and_the_rest_rejected():
    x, y = _clusters(6, 300)  # few object frames among many others: the classes are weighted equally
    w, b = fit_presence(x, y)
    s = presence_scores(torch.sigmoid(x @ w + b).numpy(), y.numpy().astype(bool), 0.5)
    assert s["recall"] == 1.0 and s["false_positive_rate"] < 0.05
    assert w.shape == (12,) and b.shape == () and w.dtype == torch.float32


def test_the_standardisation_is_folded_in_exactly():
    x, y = _clusters(40, 60)
    w, b = fit_presence(x, y)
    w2, b2 = fit_presence(10 * x + 3, y)  # the same features in other units: the same probabilities
    assert torch.allclose(torch.sigmoid(x @ w + b), torch.sigmoid((10 * x + 3) @ w2 + b2), atol=1e-4)


def test_stacked_heads_are_the_units_side_by_side():
    x, y = _clusters(30, 50, seed=1)
    units = [fit_presence(x, y), fit_presence(x, 1 - y)]
    heads = PresenceHeads(["a", "b"], torch.stack([u[0] for u in units]), torch.stack([u[1] for u in units]))
    probs = heads(x)
    for k, (w, b) in enumerate(units):
        assert torch.allclose(probs[:, k], torch.sigmoid(x @ w + b), atol=1e-6)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="with and without the object"):
        fit_presence(torch.randn(5, 3), torch.ones(5))
    with pytest.raises(ValueError, match=r"\(B, C, h, w\)"):
        pooled_features(torch.zeros(2, 3))
    f = torch.zeros(1, 2, 3, 3)
    f[0, 1, 2, 2] = 9.0  # one bright cell: the mean sees 1, the max 9
    assert np.allclose(pooled_features(f).numpy(), [[0, 1, 0, 9]])
