import numpy as np
import pytest
import torch

from mfpose.library import (
    PresenceHeads,
    PresenceUnit,
    cell_coverage,
    fit_presence,
    fit_presence_map,
    object_region,
    presence_scores,
)


def _clusters(n_pos, n_neg, d=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    neg = torch.randn(n_neg, d, generator=g)
    pos = torch.randn(n_pos, d, generator=g)
    pos[:, :3] += 3.0  # the object lights up three channels
    return torch.cat([pos, neg]), torch.cat([torch.ones(n_pos), torch.zeros(n_neg)])


def _scenes(n, room, with_object, size=1, seed=0, c=8, grid=(6, 8)):
    """Feature maps of ``n`` images: noise; ``room`` lights channel 5 on every cell; an object lights
    channels 0-2 on a ``size`` x ``size`` square of cells at a random place. Returns maps and coverage."""
    g = torch.Generator().manual_seed(seed)
    maps = torch.randn(n, c, *grid, generator=g)
    maps[:, 5] += 3.0 * room
    coverage = torch.zeros(n, *grid)
    if with_object:
        for i in range(n):
            y = int(torch.randint(0, grid[0] - size + 1, (1,), generator=g))
            x = int(torch.randint(0, grid[1] - size + 1, (1,), generator=g))
            maps[i, :3, y : y + size, x : x + size] += 3.0
            coverage[i, y : y + size, x : x + size] = 1.0
    return maps, coverage


def test_a_rare_object_is_found_and_the_rest_rejected():
    x, y = _clusters(6, 300)  # few object samples among many others: the classes are weighted equally
    w, b = fit_presence(x, y)
    s = presence_scores(torch.sigmoid(x @ w + b).numpy(), y.numpy().astype(bool), 0.5)
    assert s["recall"] == 1.0 and s["false_positive_rate"] < 0.05
    assert w.shape == (12,) and b.shape == () and w.dtype == torch.float32


def test_the_standardisation_is_folded_in_exactly():
    x, y = _clusters(40, 60)
    w, b = fit_presence(x, y)
    w2, b2 = fit_presence(10 * x + 3, y)  # the same features in other units: the same probabilities
    assert torch.allclose(torch.sigmoid(x @ w + b), torch.sigmoid((10 * x + 3) @ w2 + b2), atol=1e-4)


def test_the_unit_learns_the_object_not_the_room_it_was_learnt_in():
    # Learnt where every object image is in the "room" and every other image is not, an image-level
    # unit could call the room the object; learnt cell by cell, the room's cells are negatives too.
    maps_o, cov_o = _scenes(60, room=1, with_object=True, size=2, seed=1)
    maps_n, cov_n = _scenes(60, room=0, with_object=False, seed=2)
    unit = fit_presence_map(torch.cat([maps_o, maps_n]), torch.cat([cov_o, cov_n]))
    new_room_object, _ = _scenes(40, room=0, with_object=True, size=2, seed=3)
    room_alone, _ = _scenes(40, room=1, with_object=False, seed=4)
    assert (unit.probability(new_room_object) >= 0.5).float().mean() >= 0.95
    assert (unit.probability(room_alone) >= 0.5).float().mean() <= 0.05


def test_an_object_of_one_cell_is_not_averaged_away():
    maps_o, cov_o = _scenes(80, room=0, with_object=True, size=1, grid=(12, 16), seed=5)
    maps_n, cov_n = _scenes(80, room=0, with_object=False, grid=(12, 16), seed=6)
    unit = fit_presence_map(torch.cat([maps_o, maps_n]), torch.cat([cov_o, cov_n]))
    test_o, _ = _scenes(40, room=0, with_object=True, size=1, grid=(12, 16), seed=7)
    test_n, _ = _scenes(40, room=0, with_object=False, grid=(12, 16), seed=8)
    s = presence_scores(
        torch.cat([unit.probability(test_o), unit.probability(test_n)]).numpy(), np.r_[[1] * 40, [0] * 40], 0.5
    )
    assert s["recall"] >= 0.95 and s["false_positive_rate"] <= 0.05
    where = unit.cell_logits(test_o).flatten(1).argmax(1)  # its best cell is the object's
    _, cov = _scenes(40, room=0, with_object=True, size=1, grid=(12, 16), seed=7)
    assert (cov.flatten(1).gather(1, where[:, None]) == 1).float().mean() >= 0.95


def test_stacked_heads_are_the_units_side_by_side():
    maps_o, cov_o = _scenes(30, room=0, with_object=True, size=2, seed=9)
    maps_n, cov_n = _scenes(30, room=1, with_object=False, seed=10)
    maps, cov = torch.cat([maps_o, maps_n]), torch.cat([cov_o, cov_n])
    units = [fit_presence_map(maps, cov), fit_presence_map(maps, cov, seed=1)]
    probs = PresenceHeads(["a", "b"], units)(maps)
    for k, unit in enumerate(units):
        assert torch.allclose(probs[:, k], unit.probability(maps), atol=1e-5)
    state = units[0].to_state()
    assert set(state) == {"weight", "bias", "scale", "offset"} and state["weight"].shape == (8,)


def test_coverage_is_the_mask_fraction_of_each_cell():
    g = torch.Generator().manual_seed(0)
    masks = torch.rand(3, 24, 32, generator=g) > 0.7
    cov = cell_coverage(masks, (6, 8))
    assert cov.shape == (3, 6, 8) and cov.min() >= 0 and cov.max() <= 1
    assert torch.allclose(cov.mean((1, 2)), masks.float().mean((1, 2)), atol=1e-6)  # the grid divides the image


def test_the_region_is_the_best_cells_blob_grown_by_a_cell():
    logits = -torch.ones(6, 10)
    logits[1:3, 1:3] = torch.tensor([[1.0, 2.0], [0.5, 0.0]])  # the object: 4 cells, its best at (1, 2)
    logits[4, 7] = 0.5  # another blob, apart from it
    region = object_region(logits, (12, 20), grow=0)
    assert region.shape == (12, 20) and region.dtype == bool
    assert region[2:6, 2:6].all() and region.sum() == 16  # its 4 cells, 2 x 2 pixels each; not the other blob
    grown = object_region(logits, (12, 20), grow=1)
    assert grown[0:8, 0:8].all() and grown.sum() == 64 and not grown[8:, 12:].any()
    cold = -5 * torch.ones(3, 3)
    cold[2, 0] = -4.0  # no cell is confident: the best one still is the region
    assert object_region(cold, (3, 3), grow=0).sum() == 1 and object_region(cold, (3, 3), grow=0)[2, 0]


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="with and without the object"):
        fit_presence(torch.randn(5, 3), torch.ones(5))
    with pytest.raises(ValueError, match="cells with and without the object"):
        fit_presence_map(torch.randn(4, 3, 2, 2), torch.zeros(4, 2, 2))  # never covered
    with pytest.raises(ValueError, match=r"\(N, h, w\)"):
        fit_presence_map(torch.randn(4, 3, 2, 2), torch.zeros(4, 3, 3))
    with pytest.raises(ValueError, match=r"\(B, C, h, w\)"):
        PresenceHeads([], [])(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="units"):
        one = PresenceUnit(torch.zeros(3), torch.tensor(0.0), torch.tensor(1.0), torch.tensor(0.0))
        PresenceHeads(["a", "b"], [one])
