"""evaluate-parts on a tiny simulated recording: the table is produced and sane."""

import argparse
import json

import numpy as np

from chair_perception.tools import evaluate_parts, simulate
from chair_perception.tools.evaluate_parts import GATES, TruePart, _match


class _Est:
    def __init__(self, centers, sizes=None, yaws=None):
        self.centers_m = np.asarray(centers, float).reshape(-1, 3)
        k = len(self.centers_m)
        self.sizes_m = np.tile([0.04, 0.04, 0.3], (k, 1)) if sizes is None else np.asarray(sizes)
        self.yaws_rad = np.zeros(k) if yaws is None else np.asarray(yaws)

    def __len__(self):
        return len(self.centers_m)


def test_matching_is_one_to_one_and_gated():
    leg = TruePart((1, 0), np.array([1.0, 0.0, 0.2, 0.04, 0.04, 0.4, 0.0]), 0.0, True)
    # Two boxes on the same leg: one match, the other is a false positive.
    m = _match(_Est([[1.01, 0.0, 0.2], [1.05, 0.0, 0.2], [1.3, 0.0, 0.2]]), [leg], "leg")
    assert m == {0: (0,)}
    assert GATES["leg"][0] == 0.08


def _simulated(bag, frames):
    """A single-chair recording of ``frames`` clouds at ``bag``."""
    parser = argparse.ArgumentParser()
    simulate.add_arguments(parser)
    args = parser.parse_args(["--scene", "single_chair", "--seed", "3", "--frames", str(frames),
                              "--output", str(bag), "--quiet"])
    assert simulate.run(args) == 0
    return bag


def test_evaluate_parts_on_a_tiny_recording(tmp_path):
    bag = _simulated(tmp_path / "rec", 14)
    out = tmp_path / "parts.json"
    assert evaluate_parts.main([str(bag), "--json", str(out), "--settle", "3",
                                "--types", "leg"]) == 0
    data = json.loads(out.read_text())
    leg = data["all"]["leg"]
    assert leg["established_chair_parts"] > 0
    for key in ("recall", "precision", "precision_chair_only"):
        assert 0.0 <= leg[key] <= 1.0 or leg[key] != leg[key]  # NaN when nothing to judge
    assert leg["precision_chair_only"] <= leg["precision"] + 1e-12
    by_range = leg["recall_by_range"]
    assert sum(v["parts"] for v in by_range.values()) == leg["established_chair_parts"]
    assert by_range["0-3 m"]["parts"] + by_range["3-5 m"]["parts"] > 0  # a chair ~3 m ahead
    assert evaluate_parts.main([str(tmp_path / "missing")]) == 2


def test_a_looping_recording_is_loaded_loop_by_loop(tmp_path):
    """The same 1.6 s run twice, its stamps starting again (a jump back of more than 1 s, as
    the recorder writes a looping run): the voxels start again with it, and both loops give
    the same frames."""
    import shutil

    from recording_helpers import write_looped

    from chair_perception.tools.detect import load_pipeline_config

    bag = _simulated(tmp_path / "rec", 24)
    looped = tmp_path / "looped"
    write_looped(bag, looped)
    shutil.copy(bag / "ground_truth.json", looped / "ground_truth.json")
    cfg = load_pipeline_config([]).preprocessor
    one = evaluate_parts.load_recording(bag, cfg, ["leg"])
    two = evaluate_parts.load_recording(looped, cfg, ["leg"])
    assert len(one) > 0 and len(two) == 2 * len(one)
    for a, b in zip(two[: len(one)], two[len(one):], strict=True):
        np.testing.assert_array_equal(a.voxels.centers_m, b.voxels.centers_m)
