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


def test_evaluate_parts_on_a_tiny_recording(tmp_path):
    bag = tmp_path / "rec"
    parser = argparse.ArgumentParser()
    simulate.add_arguments(parser)
    args = parser.parse_args(["--scene", "single_chair", "--seed", "3", "--frames", "14",
                              "--output", str(bag), "--quiet"])
    assert simulate.run(args) == 0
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
