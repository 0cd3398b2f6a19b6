"""The bootstrap intervals of a few frames' errors (mfpose.evaluation.metrics.bootstrap_interval)."""

import numpy as np
import pytest

from mfpose.evaluation.metrics import bootstrap_interval


@pytest.mark.parametrize("statistic", [np.mean, np.median])
def test_the_interval_holds_the_statistic_and_narrows_with_more_frames(rng, statistic):
    errors = rng.lognormal(1.0, 0.8, 400)  # errors of a method: positive, a long tail
    few, many = bootstrap_interval(errors[:20], statistic), bootstrap_interval(errors, statistic)
    assert few[0] <= statistic(errors[:20]) <= few[1] and many[0] <= statistic(errors) <= many[1]
    assert many[1] - many[0] < (few[1] - few[0]) / 2  # 20x the frames: about 1/sqrt(20) of the width
    assert bootstrap_interval(errors[:20], statistic) == few  # seeded: the same frames, the same interval


def test_a_paired_interval_is_of_the_difference_on_the_same_frames(rng):
    peer = rng.lognormal(1.0, 0.8, 20)
    assert bootstrap_interval(peer - 0.5, paired=peer) == pytest.approx((-0.5, -0.5))  # better on every frame
    other = rng.lognormal(1.0, 0.8, 20)  # as good, on other frames: the interval holds 0
    lo, hi = bootstrap_interval(other, paired=peer)
    assert lo < 0 < hi
    with pytest.raises(ValueError, match="paired"):
        bootstrap_interval(peer, paired=peer[:5])
    with pytest.raises(ValueError, match="needs values"):
        bootstrap_interval(np.array([]))
