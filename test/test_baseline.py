"""The plain baseline detector on hand-made point sets."""

import numpy as np
import pytest

from chair_perception.core.baseline import BaselineConfig, detect_baseline


def _box_points(rng, lo, hi, n):
    return rng.uniform(lo, hi, size=(n, 3))


def test_chair_sized_cluster_is_found_and_floor_ignored(rng):
    floor = np.c_[rng.uniform(-2, 2, (5000, 2)), rng.normal(0, 0.005, 5000)]
    chair = _box_points(rng, [1.0, 0.0, 0.07], [1.45, 0.45, 0.9], 3000)
    table = _box_points(rng, [-1.5, -1.5, 0.07], [-0.3, -0.3, 0.75], 6000)
    found = detect_baseline(np.vstack([floor, chair, table]), BaselineConfig())
    assert len(found) == 1
    np.testing.assert_allclose(found[0].position_m[:2], [1.225, 0.225], atol=0.06)


def test_empty_and_bad_input():
    assert detect_baseline(np.zeros((0, 3)), BaselineConfig()) == []
    with pytest.raises(ValueError):
        detect_baseline(np.zeros((4, 2)), BaselineConfig())
