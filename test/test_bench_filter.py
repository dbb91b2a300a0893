"""bench-filter: filters with different classifier files timed in one run, in turn."""

import numpy as np
import pytest

from chair_perception.tools import bench_filter
from chair_perception.tools.train import _config_dir


@pytest.fixture(scope="module")
def frames():
    return bench_filter.simulated_frames("single_chair", 20001, "heldout", 8)


def test_filters_step_in_turn_from_the_same_random_stream(frames):
    leg = str(_config_dir() / "models" / "leg.json")
    a, b = bench_filter.bench_filters("leg", frames, [None, leg], particles=50)
    # The same classifier file and the same random stream: the same filter, step by step.
    assert a["steps"] == b["steps"] == len(frames)
    assert a["mean_map_count"] == b["mean_map_count"]
    assert a["ratio_median"] == 1.0
    assert np.isfinite(b["ratio_median"]) and b["ratio_median"] > 0


def test_model_comparison_needs_one_part_type(capsys):
    assert bench_filter.main(["--frames", "6", "--types", "leg,seat",
                              "--model", "x.json"]) == 2
    assert "single part type" in capsys.readouterr().err


def test_missing_model_file_is_a_clear_error(capsys):
    assert bench_filter.main(["--frames", "6", "--types", "leg",
                              "--model", "no_such_model.json"]) == 2
    assert "no_such_model.json" in capsys.readouterr().err
