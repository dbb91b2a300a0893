"""The scripts: compare_options (options against the shipped files), classifier_size_profile
and replay_verifier (the verifier on a live run's recorded part tables)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT / "bags" / "single_chair_short"


def _load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def _load():
    return _load_script("compare_options")


def test_an_option_is_scored_beside_the_shipped_files(tmp_path, capsys):
    mod = _load()
    # A verifier that never verifies: the option must find no chair where shipped ones do.
    never = tmp_path / "never.yaml"
    never.write_text("structure_verifier:\n  ros__parameters:\n    vote_threshold: 100.0\n")
    out = tmp_path / "figures.json"
    assert mod.main([str(BAG), "--option", f"never={never}", "--seed-sets", "0,100",
                     "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "shipped" in text and "never" in text and "mean" in text
    figures = json.loads(out.read_text())
    assert set(figures) == {"shipped", "never"} and set(figures["never"]) == {"0", "100"}
    assert figures["shipped"]["0"]["in_view_recall"] > 0.0
    for s in ("0", "100"):
        assert figures["never"][s]["in_view_recall"] == 0.0
        assert figures["never"][s]["counts"]["reported"] == 0


def test_options_alone_with_their_detections_kept(tmp_path, capsys):
    mod = _load()
    never = tmp_path / "never.yaml"
    never.write_text("structure_verifier:\n  ros__parameters:\n    vote_threshold: 100.0\n")
    out = tmp_path / "figures.json"
    kept = tmp_path / "det"
    assert mod.main([str(BAG), "--option", f"never={never}", "--no-shipped", "--json", str(out),
                     "--detections", str(kept)]) == 0
    assert set(json.loads(out.read_text())) == {"never"}
    name = f"{BAG.resolve().parent.name}+{BAG.name}.jsonl"  # two sets may share a name
    lines = (kept / "never" / "0" / name).read_text().splitlines()
    assert lines and all(json.loads(line)["chairs"] == [] for line in lines)
    with pytest.raises(SystemExit):
        mod.main([str(BAG), "--no-shipped"])


def test_seed_sets_give_the_filters_their_seeds():
    mod = _load()
    cfg = mod.configure([], 100)
    assert [f.seed for f in cfg.part_filters] == [101, 102, 103]
    shipped = mod.configure([], 0)
    assert [f.seed for f in shipped.part_filters] == [1, 2, 3]


@pytest.mark.parametrize("argv", [
    ["--option", "noequals"],
    ["--option", "shipped=x.yaml"],
    ["--seed-sets", "a,b"],
    ["--seed-sets", "-1"],
    ["--jobs", "0"],
])
def test_bad_arguments_are_refused(argv):
    with pytest.raises(SystemExit) as exc:
        _load().main([str(BAG), *argv])
    assert exc.value.code == 2


def test_an_unreadable_parameter_file_is_a_clear_error(tmp_path, capsys):
    assert _load().main([str(BAG), "--option", f"x={tmp_path / 'missing.yaml'}"]) == 2
    assert "missing.yaml" in capsys.readouterr().err


def test_the_size_profile_scores_scaled_boxes_at_true_parts(capsys):
    mod = _load_script("classifier_size_profile")
    assert mod.main(["back", str(BAG), "--every", "10", "--scales", "0.5,1.0"]) == 0
    out = capsys.readouterr().out
    assert "best width scale: 0.50" in out and "parts; mean score" in out
    with pytest.raises(SystemExit):
        mod.main(["wheel", str(BAG)])


def test_the_size_profile_by_design_scores_each_part_at_its_own_box(tmp_path, capsys):
    """The by-design mean is the profile's mean at scale 1 (one design here), and the share
    over the bar follows the filter's likelihood_b and likelihood_c."""
    mod = _load_script("classifier_size_profile")
    assert mod.main(["back", str(BAG), "--every", "3", "--scales", "1.0"]) == 0
    grid = capsys.readouterr().out.splitlines()
    near = grid.index(next(line for line in grid if line.startswith("0-3 m:")))
    profile_mean = float(grid[near + 2].split()[1])
    assert mod.main(["back", str(BAG), "--every", "3", "--by-design"]) == 0
    out = capsys.readouterr().out
    assert "a score over 0.650" in out
    row = next(line.split() for line in out.splitlines() if "0-3" in line)
    assert row[0] == "chair/four_leg_solid"
    assert float(row[4]) == pytest.approx(profile_mean, abs=0.006)
    high = tmp_path / "high.yaml"
    high.write_text("part_filter_back:\n  ros__parameters:\n    likelihood_c: -1.8\n")
    assert mod.main(["back", str(BAG), "--every", "3", "--by-design",
                     "--params", str(high)]) == 0
    out = capsys.readouterr().out
    assert "a score over 0.950" in out
    strict = next(line.split() for line in out.splitlines() if "0-3" in line)
    assert strict[3:5] == row[3:5] and float(strict[5]) < float(row[5])


def test_verified_parts_lists_every_verification_by_its_parts(tmp_path, capsys):
    mod = _load_script("verified_parts")
    rows = tmp_path / "rows.jsonl"
    assert mod.main([str(BAG), "--jsonl", str(rows)]) == 0
    out = capsys.readouterr().out
    table = [json.loads(line) for line in rows.read_text().splitlines()]
    assert table and {r["label"] for r in table} == {"true"}  # the one chair, nothing else
    assert all(r["parts"] == r["legs"] + r["seats"] + r["backs"] >= 2 for r in table)
    assert f"true {len(table)}, false 0" in out
    never = tmp_path / "never.yaml"
    never.write_text("structure_verifier:\n  ros__parameters:\n    vote_threshold: 100.0\n")
    assert mod.main([str(BAG), "--params", str(never), "--jsonl", str(rows)]) == 0
    assert rows.read_text() == "" and "verifications: 0" in capsys.readouterr().out
    assert mod.main([str(BAG), "--params", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        mod.main([str(BAG), "--jobs", "0"])


def test_replay_verifier_runs_the_verifier_on_recorded_part_tables(tmp_path):
    """Three part tables of a chair at three stamps, and odometry, as a live graph's
    recording holds them: the replay verifies the chair (the map reports it once seen twice)
    and a parameter file that raises the threshold out of reach verifies nothing. The same
    run looped: each lap on its own."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import serialize_message
    from test_verifier_node import SEAT, chair_tables

    from chair_perception.io.bags import BagWriter
    from chair_perception.io.messages import make_header, pose_to_odometry
    from chair_perception.io.pointcloud import make_cloud

    rec = tmp_path / "graph"
    tables = chair_tables()

    def lap(writer: BagWriter) -> None:
        for k in range(36):
            s = 10.0 + 0.05 * k
            odom = pose_to_odometry(s, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
            writer.write_raw("/odom", "nav_msgs/msg/Odometry", serialize_message(odom),
                             round(s * 1e9))
        for k, s in enumerate((10.1, 10.2, 11.6)):
            for t, table in tables.items():
                cloud = make_cloud(table, make_header("odom", s))
                writer.write_raw(f"/parts/{t}", "sensor_msgs/msg/PointCloud2",
                                 serialize_message(cloud), round((s + 0.3) * 1e9) + k)

    with BagWriter(rec) as writer:
        writer.add_topic("/odom", "nav_msgs/msg/Odometry", offered_qos=[])
        for t in tables:
            writer.add_topic(f"/parts/{t}", "sensor_msgs/msg/PointCloud2", offered_qos=[])
        lap(writer)
    mod = _load_script("replay_verifier")
    assert mod.main([str(rec), "--output", str(tmp_path / "a")]) == 0
    lines = [json.loads(x) for x in (tmp_path / "a" / "detections.jsonl").read_text().splitlines()]
    assert [line["stamp"] for line in lines] == pytest.approx([10.1, 10.2, 11.6])
    assert lines[0]["chairs"] == []  # seen once
    chair = lines[-1]["chairs"][0]
    assert chair["position"] == pytest.approx(list(SEAT), abs=0.03)
    never = tmp_path / "never.yaml"
    never.write_text("structure_verifier:\n  ros__parameters:\n    vote_threshold: 100.0\n")
    assert mod.main([str(rec), "--output", str(tmp_path / "b"), "--params", str(never)]) == 0
    assert all(not json.loads(x)["chairs"]
               for x in (tmp_path / "b" / "detections.jsonl").read_text().splitlines())

    # A looping run: the same lap recorded again after it, the recorder's log times (sim
    # time) jumping back with the stamps. Each lap is replayed from a fresh map, in the order
    # written (sorted by log time, the laps would interleave).
    looped = tmp_path / "looped"
    with BagWriter(looped) as writer:
        writer.add_topic("/odom", "nav_msgs/msg/Odometry", offered_qos=[])
        for t in tables:
            writer.add_topic(f"/parts/{t}", "sensor_msgs/msg/PointCloud2", offered_qos=[])
        lap(writer)
        lap(writer)
    assert mod.main([str(looped), "--output", str(tmp_path / "c")]) == 0
    lines = [json.loads(x) for x in (tmp_path / "c" / "detections.jsonl").read_text().splitlines()]
    assert [line["stamp"] for line in lines] == pytest.approx([10.1, 10.2, 11.6] * 2)
    assert [bool(line["chairs"]) for line in lines] == [False, True, True] * 2


def test_without_odometry_keeps_every_topic_but_the_odometry(tmp_path):
    """scripts/without_odometry.py: /odom gone, /tf and the rest copied byte for byte."""
    without_odometry = _load_script("without_odometry")
    from chair_perception.core.geometry import pose_to_transform
    from chair_perception.io.bags import BagReader, BagWriter
    from chair_perception.io.tf_static import TF_TYPE, tf_message_cdr

    rec = tmp_path / "rec"
    with BagReader(BAG) as reader, BagWriter(rec) as writer:
        for m in reader.messages():
            writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
        tf = tf_message_cdr([("odom", "base_link", pose_to_transform([0, 0, 0], [0, 0, 0, 1]))],
                            m.stamp_ns)
        writer.write_raw("/tf", TF_TYPE, tf, m.stamp_ns)
    assert without_odometry.main([str(rec), str(tmp_path / "out")]) == 0
    with BagReader(rec, typestore_types=True) as a, \
            BagReader(tmp_path / "out", typestore_types=True) as b:
        kept = [m for m in a.messages() if m.topic != "/odom"]
        assert "/odom" in a.topics and "/odom" not in b.topics and "/tf" in b.topics
        assert [(m.topic, m.data) for m in b.messages()] == [(m.topic, m.data) for m in kept]
    assert without_odometry.main([str(tmp_path / "missing"), str(tmp_path / "o2")]) == 2


def test_slower_odometry_keeps_every_nth_odometry_message(tmp_path):
    """scripts/slower_odometry.py --every 3: a third of /odom, in order; the rest as it was."""
    slower = _load_script("slower_odometry")
    from chair_perception.io.bags import BagReader

    assert slower.main([str(BAG), str(tmp_path / "out"), "--every", "3"]) == 0
    with BagReader(BAG) as a, BagReader(tmp_path / "out") as b:
        odom = [m.data for m in a.messages() if m.topic == "/odom"]
        rest = [(m.topic, m.data) for m in a.messages() if m.topic != "/odom"]
        assert [m.data for m in b.messages() if m.topic == "/odom"] == odom[::3]
        assert [(m.topic, m.data) for m in b.messages() if m.topic != "/odom"] == rest
    assert slower.main([str(tmp_path / "missing"), str(tmp_path / "o2")]) == 2


def test_head_mounted_re_expresses_the_mount_through_a_joint(tmp_path):
    """scripts/head_mounted.py: the copy's mount, chained through the head's joint on /tf,
    is the original /tf_static mount."""
    head_mounted = _load_script("head_mounted")

    from chair_perception.core.geometry import camera_mount_transform
    from chair_perception.io.bags import BagReader, BagWriter
    from chair_perception.io.tf_static import TF_TYPE, mount_from_recording, tf_message_cdr

    rec = tmp_path / "rec"
    t = camera_mount_transform([0.1, 0.0, 1.4], [0.0, 0.35, 0.0])
    with BagReader(BAG) as reader, BagWriter(rec) as writer:
        writer.write_raw("/tf_static", TF_TYPE, tf_message_cdr(
            [("base_link", "camera_optical_frame", t)], 1), 1)
        for m in reader.messages():
            writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
    assert head_mounted.main([str(rec), str(tmp_path / "head"), "--tilt", "0.3"]) == 0
    before, _ = mount_from_recording(rec, "base_link", "camera_optical_frame")
    after, notes = mount_from_recording(tmp_path / "head", "base_link", "camera_optical_frame")
    assert before is not None and after is not None and notes == []
    assert before.source == "tf_static" and after.source == "tf"
    assert after.xyz == before.xyz and after.rpy == before.rpy
    assert head_mounted.main([str(BAG), str(tmp_path / "h2")]) == 2  # no mount to move


def test_the_oracle_gives_the_true_boxes_the_voxels_show():
    """verifier_options --oracle: a true part is given (in odom, probability 1) exactly when
    enough of the frame's voxels lie in its box."""
    import numpy as np

    from chair_perception.core.ground_truth import load_ground_truth

    mod = _load_script("verifier_options")
    truth = load_ground_truth(BAG)
    frame = truth.frames[10]
    T = frame.T_odom_world
    legs = [p for o in truth.objects for p in o.parts if p.part_type == "leg"]
    assert len(legs) >= 4
    centres = np.array([T[:3, :3] @ p.center_m + T[:3, 3] for p in legs])
    # Three voxels in the first two legs' boxes, two in the third's, none in the others'.
    occupied = np.concatenate([np.repeat(centres[:2], 3, axis=0), np.repeat(centres[2:3], 2,
                                                                           axis=0)])
    est = mod.oracle_parts(truth, frame.stamp_s, "leg", occupied, 5, 3)
    assert len(est) == 2
    assert np.allclose(np.sort(est.centers_m, axis=0), np.sort(centres[:2], axis=0))
    assert np.all(est.probabilities == 1.0) and est.count_probabilities[2] == 1.0
    assert len(mod.oracle_parts(truth, frame.stamp_s, "leg", occupied, 5, 2)) == 3
    assert len(mod.oracle_parts(truth, frame.stamp_s, "leg", np.zeros((0, 3)), 5, 3)) == 0
    # An unknown type is refused before anything runs.
    assert mod.main([str(BAG), "--cache", "unused", "--oracle", "bak"]) == 2
