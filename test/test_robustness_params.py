"""Robustness of every node against bad parameters, and /diagnostics from every node.

Bad values at start: the node exits with code 2 and one line naming the parameter and what is
allowed (no traceback). Bad live changes (through the parameter services, as ``ros2 param set``
does): rejected, the old value kept. All processes of a test start at once (2 cores: startup
dominates).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from nav_msgs.msg import Odometry
from rostest_utils import CONFIG, NodeProcess, Probe, private_domain, write_recording
from sensor_msgs.msg import PointCloud2, PointField

from chair_perception.io.messages import make_header, pose_to_odometry
from chair_perception.nodes.common import ODOM_QOS, OUTPUT_QOS, SENSOR_QOS

pytestmark = pytest.mark.graph

#: Words that say what is allowed (for a file: that it must exist).
ALLOWED_WORDS = ("allowed", "must be", "one of", "expected", "range", ">=", "<=", "not found",
                 "no such")


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_recording(tmp_path_factory.mktemp("rec") / "rec", frames=10)


def wrong_layout_model(tmp: Path) -> Path:
    data = json.loads((CONFIG / "models" / "leg.json").read_text())
    data["feature_spec"]["n_bins"] = int(data["feature_spec"]["n_bins"]) + 2
    data["feature_names"] = data["feature_names"][:-3]
    path = tmp / "leg_other_layout.json"
    path.write_text(json.dumps(data))
    return path


LEG = [CONFIG / "part_leg.yaml"]
VERIFIER = [CONFIG / "structure_verifier.yaml"]

#: (id, module, params files, parameters, parameter the message must name)
BAD_START: list[tuple[str, str, list[Path], dict[str, Any], str]] = [
    ("negative voxel size", "voxel_preprocessor", [], {"voxel_size_m": [-0.015, 0.015, 0.07]},
     "voxel_size_m"),
    ("even window", "voxel_preprocessor", [], {"window_voxels": [20, 21, 15]}, "window_voxels"),
    ("zero window", "voxel_preprocessor", [], {"window_voxels": [0, 21, 15]}, "window_voxels"),
    ("K = 0", "voxel_preprocessor", [], {"accumulate_clouds": 0}, "accumulate_clouds"),
    ("M < 1", "part_filter", LEG, {"max_parts": 0}, "max_parts"),
    ("N = 0", "part_filter", LEG, {"num_particles": 0}, "num_particles"),
    ("transition not stochastic", "part_filter", LEG,
     {"transition_stay": 0.0, "transition_up": 0.0, "transition_other": 0.0}, "transition_"),
    ("missing model", "part_filter", LEG, {"model_path": "/nonexistent/leg.json"},
     "model_path"),
    ("model of another layout", "part_filter", LEG, {"model_path": "{wrong_layout}"},
     "model_path"),
    ("missing shape model", "structure_verifier", VERIFIER,
     {"shape_model_path": "/nonexistent/shape.json"}, "shape_model_path"),
    ("negative vote threshold", "structure_verifier", VERIFIER, {"vote_threshold": -1.0},
     "vote_threshold"),
    ("bad scene", "camera_sim", [], {"scene": "no_such_scene"}, "scene"),
    ("rate 0", "bag_player", [], {"bag": "{bag}", "rate": 0.0}, "rate"),
    ("missing bag", "bag_player", [], {"bag": "/nonexistent/bag"}, "/nonexistent/bag"),
]


def test_bad_parameters_refuse_to_start_with_one_line(tmp_path: Path, recording: Path) -> None:
    domain = private_domain()
    values = {"wrong_layout": str(wrong_layout_model(tmp_path)), "bag": str(recording)}
    procs = []
    for case_id, module, files, params, _ in BAD_START:
        p = {k: (v.format(**values) if isinstance(v, str) else v) for k, v in params.items()}
        procs.append((case_id, NodeProcess(module, domain, params=p, params_files=files)))
    failures = []
    for (case_id, proc), (_, module, _, _, name) in zip(procs, BAD_START, strict=True):
        code = proc.wait(90.0)
        out = proc.output
        errors = [ln for ln in out.splitlines()
                  if ln.strip() and ("FATAL" in ln or "rror" in ln or "Traceback" in ln)]
        # A recording that cannot be opened is bad input data for the player (exit 1, its
        # documented code); every other case is a bad parameter (exit 2).
        want = 1 if case_id == "missing bag" else 2
        ok = (code == want and "Traceback" not in out and len(errors) == 1
              and name in errors[0] and any(w in errors[0] for w in ALLOWED_WORDS))
        if not ok:
            failures.append(f"{case_id} ({module}): exit {code}, output:\n{out[-1500:]}")
    assert not failures, "\n\n".join(failures)


# --------------------------------------------------------------------------- running nodes

#: Node name -> (module, params files, parameters) for the running-graph tests.
RUNNING: dict[str, tuple[str, list[Path], dict[str, Any]]] = {
    "voxel_preprocessor": ("voxel_preprocessor", [CONFIG / "voxel_preprocessor.yaml"],
                           {"window_voxels": [11, 11, 3]}),
    # A neighbour's parameter, as a /** block gives it: no warning.
    "part_filter_leg": ("part_filter", LEG, {"num_particles": 200, "support_max_weight": 2.78}),
    # A misspelt name: named in a warning, the node runs on (ROS 2 leaves undeclared
    # parameters alone; a typo must not pass unseen).
    "structure_verifier": ("structure_verifier", VERIFIER, {"vote_treshold": 9.0}),
    "camera_sim": ("camera_sim", [], {"frame_rate_hz": 2.0, "publish_clock": False,
                                       "scene": "single_chair"}),
    "bag_player": ("bag_player", [], {"bag": "{bag}", "loop": True, "rate": 1.0,
                                      "remap": ["/camera/points:=/bag/points",
                                                "/odom:=/bag/odom"],
                                      "clock_topic": "/bag/clock"}),
}

#: Node -> (parameter, bad value, kind of badness); the old value must stay.
BAD_LIVE: dict[str, list[tuple[str, Any]]] = {
    "voxel_preprocessor": [("voxel_size_m", [-0.01, 0.015, 0.07]),
                           ("window_voxels", [10, 11, 3]), ("window_voxels", [0, 11, 3]),
                           ("normalization", "median"), ("min_range_m", 9.0)],
    "part_filter_leg": [("max_parts", 0), ("num_particles", -5), ("transition_stay", 1.5),
                        ("existence_threshold", 2.0)],
    "structure_verifier": [("vote_threshold", -1.0), ("nms_radius_m", -0.3)],
    "camera_sim": [("scene", "no_such_scene"), ("frame_rate_hz", 0.0)],
    "bag_player": [("rate", 0.0), ("rate", -2.0), ("bag", "/elsewhere")],
}


@pytest.fixture(scope="module")
def graph(recording: Path) -> Iterator[tuple[Probe, dict[str, NodeProcess]]]:
    domain = private_domain()
    procs = {}
    for name, (module, files, params) in RUNNING.items():
        p = {k: (v.format(bag=recording) if isinstance(v, str) else v)
             for k, v in params.items()}
        procs[name] = NodeProcess(module, domain, params=p, params_files=files, name=name)
    probe = Probe(domain)
    try:
        up = probe.wait_for(lambda: all(n in probe.diagnostics for n in RUNNING), 60.0)
        assert up, "no /diagnostics from " + ", ".join(
            f"{n}:\n{procs[n].output[-1500:]}" for n in RUNNING if n not in probe.diagnostics)
        yield probe, procs
    finally:
        probe.close()
        codes = {n: p.stop() for n, p in procs.items()}
        bad = {n: c for n, c in codes.items() if c != 0}
        assert not bad, "\n".join(f"{n} exit {c}:\n{procs[n].output[-2000:]}"
                                  for n, c in bad.items())


def test_bad_live_changes_are_rejected_and_the_old_value_kept(
        graph: tuple[Probe, dict[str, NodeProcess]]) -> None:
    probe, procs = graph
    failures = []
    for node, changes in BAD_LIVE.items():
        names = sorted({n for n, _ in changes})
        old = probe.get_parameters(node, names)
        for name, bad in changes:
            results = probe.set_parameters(node, {name: bad})
            if results[0].successful:
                failures.append(f"{node}: {name} := {bad!r} was accepted")
            elif not results[0].reason:
                failures.append(f"{node}: {name} := {bad!r} rejected without a reason")
        now = probe.get_parameters(node, names)
        if now != old:
            failures.append(f"{node}: values changed from {old} to {now}")
        assert procs[node].alive(), procs[node].output[-2000:]
    # A good live change is still taken.
    assert probe.set_parameters("voxel_preprocessor", {"window_voxels": [5, 5, 3]})[0].successful
    assert probe.get_parameters("voxel_preprocessor", ["window_voxels"]) == \
        {"window_voxels": [5, 5, 3]}
    assert not failures, "\n".join(failures)


def test_a_parameter_the_node_does_not_declare_is_named_with_the_nearest_one(
        graph: tuple[Probe, dict[str, NodeProcess]]) -> None:
    probe, procs = graph
    out = procs["structure_verifier"].output
    assert ("parameter 'vote_treshold' is not a parameter of this node, ignored; did you "
            "mean 'vote_threshold'?") in out, out[-2000:]
    assert probe.get_parameters("structure_verifier", ["vote_threshold"]) == \
        {"vote_threshold": 2.9}
    assert procs["structure_verifier"].alive()
    assert not any("is not a parameter" in procs[n].output for n in procs
                   if n != "structure_verifier")


def bad_table() -> PointCloud2:
    msg = PointCloud2()
    msg.height, msg.width = 1, 3
    msg.fields = [PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1)]
    msg.point_step, msg.row_step = 4, 12
    msg.data = bytes(5)
    return msg


def test_every_node_publishes_diagnostics_with_rates_timing_drops_and_odometry_age(
        graph: tuple[Probe, dict[str, NodeProcess]]) -> None:
    """One bad input to every consumer, so that its drop counter shows by reason."""
    probe, _ = graph
    bad_cloud = probe.publisher(PointCloud2, "camera/points", SENSOR_QOS)
    bad_voxels = probe.publisher(PointCloud2, "voxels", OUTPUT_QOS)
    bad_parts = probe.publisher(PointCloud2, "parts/leg", OUTPUT_QOS)
    bad_odom = probe.publisher(Odometry, "odom", ODOM_QOS)
    assert probe.wait_connected([bad_cloud, bad_voxels, bad_parts, bad_odom], timeout_s=20.0)
    probe.spin(0.5)
    for _ in range(3):
        msg = bad_table()
        msg.header = make_header("odom", 5000.0)
        bad_voxels.publish(msg)
        bad_parts.publish(msg)
        msg2 = bad_table()
        msg2.header = make_header("camera_optical_frame", 5000.0)
        bad_cloud.publish(msg2)
        bad_odom.publish(pose_to_odometry(5000.0, [float("nan"), 0, 0], [0, 0, 0, 1]))
        probe.spin(0.3)

    expected = {  # node -> keys (or key suffixes) its status must carry
        "voxel_preprocessor": ["camera/points rate_hz", "odom rate_hz", "processing_ms_median",
                               "bad_cloud", "bad_odometry", "odometry_age_s"],
        "part_filter_leg": ["voxels rate_hz", "processing_ms_median", "bad_voxels"],
        "structure_verifier": ["parts/leg rate_hz", "odom rate_hz", "processing_ms_median",
                               "bad_parts", "bad_odometry", "odometry_age_s"],
        "camera_sim": ["camera/points rate_hz", "odom rate_hz", "processing_ms_median"],
        # The player names its rates by recorded topic.
        "bag_player": ["/camera/points rate_hz", "/odom rate_hz", "processing_ms_median"],
    }
    missing = {}
    for node, keys in expected.items():
        values = probe.wait_diag(node, lambda v, keys=keys: all(k in v for k in keys), 8.0)
        lacking = [k for k in keys if k not in values]
        if lacking:
            missing[node] = (lacking, sorted(values))
    assert not missing, missing
    # About 1 Hz: count statuses of one node over the run so far.
    times = [t for t, st in probe.diagnostic_history if st.name.lstrip("/") == "camera_sim"]
    gaps = sorted(b - a for a, b in itertools.pairwise(times))
    assert gaps and 0.5 < gaps[len(gaps) // 2] < 2.0, gaps
