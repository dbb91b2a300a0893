"""The whole graph, every node its own process, through the launcher (as launch_testing does).

One run of the simulator scene with a recording: every node starts, data flows through every
topic of DESIGN.md's contract, and every process exits cleanly when the run ends.
"""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from chair_perception.io.bags import BagReader

pytestmark = pytest.mark.graph

GRAPH_TOPICS = (
    "/camera/points", "/odom", "/clock", "/voxels", "/voxels/markers",
    "/parts/leg", "/parts/seat", "/parts/back", "/parts/leg/count", "/parts/leg/markers",
    "/chairs", "/chairs/markers", "/diagnostics",
)


def test_launch_runs_the_graph_and_stops_cleanly(tmp_path, ros_domain):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "chair_perception.tools.cli", "launch", "--scene",
           "single_chair", "--duration", "25", "--domain-id", str(ros_domain),
           "--record", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    for node in ("camera_sim", "voxel_preprocessor", "part_filter_leg", "part_filter_seat",
                 "part_filter_back", "structure_verifier", "recorder"):
        assert f"[{node}]" in log, f"no output from {node}"
    assert "Traceback" not in log, log[-3000:]

    with BagReader(out) as reader:
        counts = Counter(m.topic for m in reader.messages())
        types = reader.topics
    for topic in GRAPH_TOPICS:
        assert counts[topic] > 0, f"nothing recorded on {topic}: {dict(counts)}"
    assert types["/chairs"] == "geometry_msgs/msg/PoseArray"
    assert types["/voxels"] == "sensor_msgs/msg/PointCloud2"
    # Outputs copy the input stamp: /parts/leg stamps are /voxels stamps (from the first
    # /voxels the recorder saw: it subscribes to topics as they appear). A node stamping with
    # its own clock would match none. (With the voxel markers built as objects the recorder
    # missed up to a sixth of the /voxels clouds on two loaded cores; none since.)
    with BagReader(out, topics=["/voxels", "/parts/leg"]) as reader:
        stamps: dict[str, set[int]] = {"/voxels": set(), "/parts/leg": set()}
        for m in reader.messages():
            s = reader.deserialize(m).header.stamp
            stamps[m.topic].add(s.sec * 1_000_000_000 + s.nanosec)
    first = min(stamps["/voxels"])
    parts = {s for s in stamps["/parts/leg"] if s >= first}
    assert parts
    assert len(parts & stamps["/voxels"]) >= 0.9 * len(parts)


def test_launch_replays_a_recording_of_other_topics(tmp_path, ros_domain):
    """A recording of another robot: its clouds on /depth/points and a topic no node takes.
    `launch --bag --cloud-topic` plays the clouds as /camera/points, the player starts once
    the graph is up (not after waiting for a subscriber on every recorded topic), and the
    graph's output is recorded."""
    from std_msgs.msg import String

    from chair_perception.io.bags import BagWriter

    sample = Path(__file__).resolve().parents[1] / "bags" / "single_chair_short"
    rec = tmp_path / "other_robot"
    with BagReader(sample) as reader, BagWriter(rec) as writer:
        for m in reader.messages():
            topic = "/depth/points" if m.topic == "/camera/points" else m.topic
            writer.write_raw(topic, m.type_name, m.data, m.stamp_ns)
            if m.topic == "/odom":
                writer.write("/notes", String(data="nobody listens"), m.stamp_ns)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "chair_perception.tools.cli", "launch", "--bag", str(rec),
           "--cloud-topic", "/depth/points", "--domain-id", str(ros_domain),
           "--record", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=150)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    assert "starting after" in log and "not every subscriber is there yet" not in log, log[-3000:]
    with BagReader(out) as reader:
        counts = Counter(m.topic for m in reader.messages())
    assert counts["/camera/points"] > 0 and counts["/voxels"] > 0, dict(counts)
    assert counts["/chairs"] > 0, dict(counts)
    assert counts["/depth/points"] == 0, dict(counts)


def _slow_odometry_copy(sample: Path, out: Path) -> Path:
    """``sample`` (a 3 Hz camera, 6 Hz odometry) with a quarter of its odometry: samples
    0.67 s apart, the one that covers a cloud recorded after the next cloud."""
    from chair_perception.io.bags import BagWriter

    n = 0
    with BagReader(sample) as reader, BagWriter(out) as writer:
        for m in reader.messages():
            if m.topic == "/odom":
                n += 1
                if n % 4 != 2:
                    continue
            writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
    return out


@pytest.mark.parametrize("odometry", ["recorded", "slower than the camera"])
def test_a_replay_through_the_graph_gives_detects_chairs(tmp_path, ros_domain, odometry):
    """`launch --bag` at 50 times the recording's rate (its 34 clouds in a quarter second,
    far faster than the graph): each cloud waits for the graph's /chairs of the one before,
    so every cloud reaches /chairs, and the chairs are those `detect` writes for the same
    recording, cloud by cloud. With odometry at half the camera's rate (the gap limit
    raised for it), every cloud but the first waits for odometry recorded after the next
    cloud: the player plays the odometry on while it holds a cloud, and the preprocessor
    takes every cloud the odometry covers, two at a time; the first, before any odometry,
    is dropped, said on /diagnostics and not waited for, and so is the last, stamped after
    the recording's last odometry."""
    import json

    import numpy as np

    from chair_perception.tools.evaluate import read_detections

    sample = Path(__file__).resolve().parents[1] / "bags" / "cafeteria_short"
    params: list[str] = []
    clouds = 34
    if odometry != "recorded":
        sample = _slow_odometry_copy(sample, tmp_path / "slow_odometry")
        slow = tmp_path / "slow.yaml"
        slow.write_text("/**:\n  ros__parameters:\n    max_interpolation_gap_s: 0.7\n"
                        "    odom_timeout_s: 1.0\n")
        params = ["--params", str(slow)]
        clouds = 32  # the first before any odometry, the last after the last
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "chair_perception.tools.cli", "launch", "--bag", str(sample),
           "--rate", "50", "--domain-id", str(ros_domain), "--record", str(out), *params]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    lines = tmp_path / "detect.jsonl"
    done = subprocess.run([sys.executable, "-m", "chair_perception.tools.cli", "detect",
                           str(sample), "-o", str(lines), "--quiet", *params],
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    offline = [json.loads(x) for x in lines.read_text().splitlines()]
    graph = read_detections(out)
    assert len(offline) == clouds
    assert [d["stamp"] for d in graph] == pytest.approx([d["stamp"] for d in offline])
    assert sum(bool(d["chairs"]) for d in offline) > 5  # chairs to compare
    for got, want in zip(graph, offline, strict=True):
        a = np.array([c["position"] for c in got["chairs"]]).reshape(-1, 3)
        b = np.array([c["position"] for c in want["chairs"]]).reshape(-1, 3)
        np.testing.assert_allclose(a, b, atol=1e-4)
    # No cloud was waited for to pace_timeout_s: not the first (dropped before any
    # odometry, which the preprocessor says), nor the last (after the last odometry).
    assert "no answer on /chairs" not in log, log[-3000:]


def test_launch_live_runs_the_graph_on_a_robots_topics(tmp_path, ros_domain):
    """`launch --live`: no simulator and no player of its own; the nodes take a running
    robot's topics (here a bag player standing in for it, its clouds on /depth/points, its
    /clock for --use-sim-time) and the recorder keeps them under the robot's names."""
    import os

    sample = Path(__file__).resolve().parents[1] / "bags" / "single_chair_short"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), PYTHONUNBUFFERED="1")
    robot = subprocess.Popen(
        [sys.executable, "-m", "chair_perception.nodes.bag_player", "--ros-args",
         "-p", f"bag:={sample}", "-p", "remap:=['/camera/points:=/depth/points']",
         "-p", "wait_for_subscribers_s:=90.0", "-p", "wait_for_topics:=[/depth/points,/odom]",
         "-p", "wait_for_every_topic:=false"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = tmp_path / "run"
    try:
        cmd = [sys.executable, "-m", "chair_perception.tools.cli", "launch", "--live",
               "--use-sim-time", "--cloud-topic", "/depth/points", "--duration", "45",
               "--domain-id", str(ros_domain), "--record", str(out)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=150, env=env)
        robot_log, _ = robot.communicate(timeout=30)
    finally:
        if robot.poll() is None:
            robot.kill()
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    assert "[camera_sim]" not in log and "[bag_player]" not in log
    assert "starting after" in robot_log, robot_log[-2000:]
    with BagReader(out) as reader:
        counts = Counter(m.topic for m in reader.messages())
    assert counts["/depth/points"] > 0 and counts["/voxels"] > 0, dict(counts)
    assert counts["/chairs"] > 0, dict(counts)
    assert counts["/camera/points"] == 0, dict(counts)
