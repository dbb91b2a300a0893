"""Graph tests: bag_player (and recorder) as real processes on a private ROS domain."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from itertools import groupby, pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2

from chair_perception.io.bags import BagReader, BagWriter
from chair_perception.io.messages import pose_to_odometry
from chair_perception.io.pointcloud import make_cloud

pytestmark = pytest.mark.graph

S = 1_000_000_000
START_NS = 100 * S
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sample_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 s: /odom at 20 Hz, /camera/points at 5 Hz, a recorded /clock (not to be replayed)."""
    path = tmp_path_factory.mktemp("bags") / "sample"
    with BagWriter(path) as w:
        for i in range(41):
            ns = START_NS + i * S // 20
            w.write("/odom", pose_to_odometry(ns / S, [0.05 * i, 0, 0], [0, 0, 0, 1]), ns)
            w.write("/clock", Clock(clock=Time(sec=1, nanosec=0)), ns)  # bogus on purpose
            if i % 4 == 0:
                cloud = make_cloud({"x": np.zeros(4), "y": np.zeros(4), "z": np.ones(4)})
                cloud.header.stamp = Time(sec=ns // S, nanosec=ns % S)
                w.write("/camera/points", cloud, ns)
    return path


class Listener:
    """Subscriptions in the test process, on their own context."""

    def __init__(self, domain: int) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("listener", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.clock: list[int] = []
        self.odom: list[int] = []
        self.clouds: list[int] = []
        self._answers: Any = None  # the /answers_test publisher, made at the first answer
        self.node.create_subscription(Clock, "/clock", self._on_clock, 100)
        self.node.create_subscription(Odometry, "/odom", self._on_odom, qos_profile_sensor_data)
        self.node.create_subscription(
            PointCloud2, "/camera/points", self._on_cloud, qos_profile_sensor_data
        )

    def answer(self, stamp_ns: int) -> None:
        """What a graph's verifier answers a cloud with (``pace_topic``): a PoseArray of its
        stamp, on /answers_test."""
        from geometry_msgs.msg import PoseArray

        if self._answers is None:
            self._answers = self.node.create_publisher(PoseArray, "/answers_test", 10)
        msg = PoseArray()
        msg.header.stamp = Time(sec=stamp_ns // S, nanosec=stamp_ns % S)
        self._answers.publish(msg)

    def _on_clock(self, m: Clock) -> None:
        self.clock.append(m.clock.sec * S + m.clock.nanosec)

    def _on_odom(self, m: Odometry) -> None:
        self.odom.append(m.header.stamp.sec * S + m.header.stamp.nanosec)

    def _on_cloud(self, m: PointCloud2) -> None:
        self.clouds.append(m.header.stamp.sec * S + m.header.stamp.nanosec)

    def spin_while(self, proc: subprocess.Popen[str], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
        for _ in range(20):  # what is still in flight
            self.executor.spin_once(timeout_sec=0.01)

    def spin_until(self, condition: object, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if callable(condition) and condition():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return False

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def listener(ros_domain: int) -> Iterator[Listener]:
    lst = Listener(ros_domain)
    yield lst
    lst.close()


def start(module: str, *params: str) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", f"chair_perception.nodes.{module}", "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(
        cmd, cwd=REPO, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True,
    )


def stop(proc: subprocess.Popen[str], timeout_s: float = 15.0) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f"process did not exit:\n{err}")
    return proc.returncode, err


def test_plays_recorded_stamps_in_order_with_clock(sample_bag: Path, listener: Listener) -> None:
    proc = start("bag_player", f"bag:={sample_bag}", "rate:=2.0", "wait_for_subscribers_s:=15.0")
    listener.spin_while(proc, 30.0)
    code, err = stop(proc)
    assert code == 0, err
    expected = [START_NS + i * S // 20 for i in range(41)]
    assert listener.odom == sorted(listener.odom)
    assert set(listener.odom) <= set(expected) and len(listener.odom) >= 35
    assert set(listener.clouds) <= set(expected[::4]) and len(listener.clouds) >= 8
    clock = np.array(listener.clock)
    assert len(clock) > 10 and np.all(np.diff(clock) >= 0)
    assert clock.min() >= START_NS and clock.max() == expected[-1]  # the recorded one is not
    # At rate 2 and ~100 /clock messages a wall second, sim time moves ~20 ms a message.
    step_ms = np.median(np.diff(clock)) / 1e6
    assert 10.0 < step_ms < 40.0, step_ms


def test_waits_for_the_named_nodes_to_subscribe(sample_bag: Path, listener: Listener) -> None:
    """Every topic has a subscriber (the listener) at once; the player still waits for the
    node it is told to wait for (a node warming up), and plays once that node subscribes to
    a topic of its own (its /clock subscription does not count)."""
    proc = start("bag_player", f"bag:={sample_bag}", "wait_for_subscribers_s:=30.0",
                 "wait_for_nodes:=[late_node]")
    try:
        listener.spin_until(lambda: False, 4.0)
        assert listener.odom == [] and proc.poll() is None
        late = Node("late_node", context=listener.context)
        # What rclpy subscribes a node with use_sim_time to when it is made, before any
        # warm-up: not yet the node's own.
        late.create_subscription(Clock, "/clock", lambda _m: None, 1)
        listener.executor.add_node(late)
        listener.spin_until(lambda: False, 3.0)
        assert listener.odom == [] and proc.poll() is None
        late.create_subscription(Clock, "/unrelated", lambda _m: None, 1)
        assert listener.spin_until(lambda: len(listener.odom) > 5, 20.0)
    finally:
        listener.spin_while(proc, 20.0)
        code, err = stop(proc)
    assert code == 0, err


def test_waits_for_the_named_topics_to_have_a_subscriber(sample_bag: Path,
                                                        listener: Listener) -> None:
    """Every played topic has a subscriber (the listener) at once; the player still waits for
    a graph output it is told to wait for (a recorder's subscription to /chairs)."""
    proc = start("bag_player", f"bag:={sample_bag}", "wait_for_subscribers_s:=30.0",
                 "wait_for_topics:=[/chairs_test]")
    try:
        listener.spin_until(lambda: False, 4.0)
        assert listener.odom == [] and proc.poll() is None
        listener.node.create_subscription(Clock, "/chairs_test", lambda _m: None, 1)
        assert listener.spin_until(lambda: len(listener.odom) > 5, 20.0)
    finally:
        listener.spin_while(proc, 20.0)
        code, err = stop(proc)
    assert code == 0, err


def test_sigint_while_looping_exits_cleanly_and_recorder_finalises(
    sample_bag: Path, listener: Listener, tmp_path: Path
) -> None:
    out = tmp_path / "recorded"
    recorder = start("recorder", f"output:={out}", "poll_period_s:=0.2",
                     "topics:=[/odom, /clock]", "use_sim_time:=true")
    player = start("bag_player", f"bag:={sample_bag}", "rate:=4.0", "loop:=true",
                   "wait_for_subscribers_s:=15.0", "topics:=[/odom]")
    jumped = listener.spin_until(
        lambda: any(b < a for a, b in zip(listener.clock, listener.clock[1:], strict=False)),
        40.0,
    )
    assert jumped, "looping: /clock should jump back to the start"
    listener.spin_until(lambda: False, 1.0)
    player.send_signal(signal.SIGINT)
    code, err = stop(player)
    assert code == 0, err
    assert "Traceback" not in err
    recorder.send_signal(signal.SIGINT)
    code, err = stop(recorder)
    assert code == 0, err
    # A valid MCAP with a summary after Ctrl-C, with /tf and /tf_static made from /odom and
    # the mount (decoded by rosbags' typestore: rclpy here has no tf2_msgs).
    r = BagReader(out, typestore_types=True)
    assert r.problems == []
    assert set(r.topics) == {"/odom", "/clock", "/tf", "/tf_static"}
    assert r.message_count > 20
    odom_x, tf_x, static = {}, {}, []
    for m in r.messages():
        if m.topic == "/odom":
            msg = r.deserialize(m)
            odom_x[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg.pose.pose.position.x
        elif m.topic in ("/tf", "/tf_static"):
            ts = r.deserialize_typestore(m).transforms[0]
            if m.topic == "/tf":
                assert (ts.header.frame_id, ts.child_frame_id) == ("odom", "base_link")
                tf_x[(ts.header.stamp.sec, ts.header.stamp.nanosec)] = ts.transform.translation.x
            else:
                static.append((ts.child_frame_id, ts.transform.translation.z))
    assert tf_x == odom_x  # one /tf a recorded odometry message, the same pose
    assert static == [("camera_optical_frame", pytest.approx(1.1))]
    # The recorded /clock jumps back with the loop; the log times never do, so the loops
    # follow each other in log time as they were written (players and Foxglove see them so).
    written = list(r.messages_as_written())
    log_ns = [m.stamp_ns for m in written]
    assert all(b >= a for a, b in pairwise(log_ns))
    clock_ns = [r.deserialize(m).clock.sec * 10**9 + r.deserialize(m).clock.nanosec
                for m in written if m.topic == "/clock"]
    assert any(b < a - 10**9 for a, b in pairwise(clock_ns))
    assert [m.stamp_ns for m in r.messages()] == log_ns


@pytest.mark.parametrize("via", ["node", "play"])
def test_each_cloud_waits_for_the_graphs_answer_to_the_one_before(
        sample_bag: Path, listener: Listener, via: str) -> None:
    """``pace_topic`` (the node's parameter, or ``chair-perception play --pace-topic``): the
    second cloud is held until the first is answered (a PoseArray of its stamp), the
    odometry before it still flows, and after it that of the next ``pace_lookahead_s``
    (0.5 s; the node here 0: none), and ``/clock`` stands meanwhile; answered cloud by
    cloud, every cloud is played, in order, and the player ends after the last answer. At
    rate 4 the 2 s recording would take half a second unheld."""
    answering = {"on": False}

    def on_cloud(m: PointCloud2) -> None:
        if answering["on"]:
            listener.answer(m.header.stamp.sec * S + m.header.stamp.nanosec)

    listener.node.create_subscription(PointCloud2, "/camera/points", on_cloud,
                                      qos_profile_sensor_data)
    if via == "node":
        proc = start("bag_player", f"bag:={sample_bag}", "rate:=4.0",
                     "wait_for_subscribers_s:=15.0", "pace_topic:=/answers_test",
                     "pace_timeout_s:=60.0", "pace_lookahead_s:=0.0")
    else:  # the command line's (pace_timeout_s 5 s: the hold below is 2 s)
        proc = subprocess.Popen(
            [sys.executable, "-m", "chair_perception.tools.cli", "play", str(sample_bag),
             "--rate", "4", "--wait-for-subscribers", "15", "--pace-topic", "/answers_test"],
            cwd=REPO, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True)
    try:
        assert listener.spin_until(lambda: len(listener.clouds) == 1, 20.0)
        listener.spin_until(lambda: False, 2.0)  # four times the whole recording's length
        assert listener.clouds == [START_NS] and proc.poll() is None
        # The odometry up to the second cloud's log time (the 5th message at 20 Hz comes
        # before it in the recording), and with the command line's 0.5 s look-ahead that
        # recorded up to 0.7 s, not after.
        ahead = 0 if via == "node" else 10
        assert listener.odom == [START_NS + i * S // 20 for i in range(5 + ahead)]
        held = listener.clock[-20:]
        assert len(set(held)) == 1 and START_NS + S // 5 <= held[0] < START_NS + S // 4
        answering["on"] = True
        listener.answer(START_NS)
        listener.spin_while(proc, 30.0)
    finally:
        code, err = stop(proc)
    assert code == 0, err
    assert listener.clouds == [START_NS + i * S // 5 for i in range(11)]
    assert len(listener.odom) == 41 and listener.odom == sorted(listener.odom)
    clock = np.array(listener.clock)
    # /clock reaches the recording's end, and runs past it only while the last cloud's answer
    # is awaited: answered at once here, but a loaded machine may take some ticks for it, and
    # at rate 4 each 10 ms of wall time is 40 ms of the recording's (half a second allowed).
    assert np.all(np.diff(clock) >= 0)
    assert START_NS + 2 * S <= clock.max() <= START_NS + 4 * S


def play_without_waits(listener: Listener, bag: Path, on_cloud: Any) -> None:
    """Play ``bag`` at rate 4, each cloud held for the answer to the one before on
    /answers_test (``on_cloud`` sees each cloud the listener receives), with a minute's
    ``pace_timeout_s``: every cloud must be played, in order, and no cloud waited for."""
    listener.node.create_subscription(PointCloud2, "/camera/points", on_cloud,
                                      qos_profile_sensor_data)
    proc = start("bag_player", f"bag:={bag}", "rate:=4.0", "wait_for_subscribers_s:=15.0",
                 "pace_topic:=/answers_test", "pace_timeout_s:=60.0")
    t0 = time.monotonic()
    listener.spin_while(proc, 40.0)
    code, err = stop(proc)
    assert code == 0, err
    assert listener.clouds == [START_NS + i * S // 5 for i in range(11)]
    assert time.monotonic() - t0 < 40.0 and "no answer on" not in err, err


def test_a_cloud_a_node_says_it_dropped_is_not_waited_for(
        sample_bag: Path, listener: Listener) -> None:
    """A node of the graph says on /diagnostics that it dropped a cloud (the preprocessor's
    ``dropped_cloud_stamp_ns``: no odometry covers it): the player does not wait the
    ``pace_timeout_s`` (a minute here) for that cloud's answer, which will not come."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from chair_perception.nodes.common import DROPPED_STAMP_KEY

    diagnostics = listener.node.create_publisher(DiagnosticArray, "/diagnostics", 10)

    def on_cloud(m: PointCloud2) -> None:  # the third cloud is dropped, the rest answered
        stamp = m.header.stamp.sec * S + m.header.stamp.nanosec
        if stamp != START_NS + 2 * S // 5:
            listener.answer(stamp)
            return
        status = DiagnosticStatus(name="/voxel_preprocessor", values=[
            KeyValue(key="stale", value="1"), KeyValue(key=DROPPED_STAMP_KEY, value=str(stamp))])
        diagnostics.publish(DiagnosticArray(status=[status]))

    play_without_waits(listener, sample_bag, on_cloud)


def test_clouds_after_the_recordings_last_odometry_are_not_waited_for(
        sample_bag: Path, listener: Listener, tmp_path: Path) -> None:
    """The recording's odometry ends at 1 s, its clouds at 2 s: a graph answers no cloud
    after its last odometry (none can be registered). Once nothing but such clouds is left,
    the player plays them without waiting for answers that will not come (a minute's
    ``pace_timeout_s`` here), and ends."""
    bag = tmp_path / "odometry_ends_early"
    with BagReader(sample_bag) as reader, BagWriter(bag) as writer:
        for m in reader.messages():
            if m.topic != "/odom" or m.stamp_ns <= START_NS + S:
                writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)

    def on_cloud(m: PointCloud2) -> None:
        stamp = m.header.stamp.sec * S + m.header.stamp.nanosec
        if stamp <= START_NS + S:
            listener.answer(stamp)

    play_without_waits(listener, bag, on_cloud)


def test_play_starts_once_the_graphs_inputs_are_matched(
        sample_bag: Path, listener: Listener) -> None:
    """``wait_for_inputs_of``: the player starts only once the node says on /diagnostics
    that no input someone publishes is unmatched (``unmatched_inputs``): not while it names
    /camera/points, which the player publishes; at once when it names only a topic nobody
    publishes."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from chair_perception.nodes.common import UNMATCHED_KEY

    diagnostics = listener.node.create_publisher(DiagnosticArray, "/diagnostics", 10)

    def say(unmatched: str) -> None:
        status = DiagnosticStatus(name="/fake_graph_node",
                                  values=[KeyValue(key=UNMATCHED_KEY, value=unmatched)])
        diagnostics.publish(DiagnosticArray(status=[status]))

    proc = start("bag_player", f"bag:={sample_bag}", "rate:=4.0", "wait_for_subscribers_s:=30.0",
                 "wait_for_inputs_of:=[fake_graph_node]", "wait_for_every_topic:=false")
    try:
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline:
            say("/camera/points,/odom")
            listener.spin_until(lambda: False, 0.2)
        assert listener.clouds == [] and proc.poll() is None
        say("/camera/points_of_nobody")
        assert listener.spin_until(lambda: len(listener.clouds) == 11, 20.0)
    finally:
        code, err = stop(proc)
    assert code == 0, err


WATCHING_NODE = """
import sys
from std_msgs.msg import String
from chair_perception.nodes.common import Diagnostics, run_node
from rclpy.node import Node

class Watching(Node):
    def __init__(self):
        super().__init__("watching")
        self.create_subscription(String, "/watched_input", lambda m: None, 10)
        Diagnostics(self).watch_inputs()

sys.exit(run_node(Watching, [], name="watching"))
"""


def test_a_node_says_which_inputs_no_publisher_has_matched(listener: Listener) -> None:
    """``Diagnostics.watch_inputs``: ``unmatched_inputs`` names a subscription without a
    matched publisher, and is empty soon after one matches (said at once, not at the next
    second's status)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import String

    from chair_perception.nodes.common import UNMATCHED_KEY

    said: list[str] = []

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name.endswith("watching"):
                said.extend(kv.value for kv in st.values if kv.key == UNMATCHED_KEY)

    listener.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    proc = subprocess.Popen([sys.executable, "-c", WATCHING_NODE], cwd=REPO,
                            env=dict(os.environ), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert listener.spin_until(lambda: "/watched_input" in said, 20.0)
        publisher = listener.node.create_publisher(String, "/watched_input", 10)
        t0 = time.monotonic()
        assert listener.spin_until(lambda: said[-1] == "", 10.0)
        assert time.monotonic() - t0 < 3.0
        listener.node.destroy_publisher(publisher)
    finally:
        proc.send_signal(signal.SIGINT)
        stop(proc)


def test_a_graph_that_never_answers_is_not_waited_for_cloud_by_cloud(
        sample_bag: Path, listener: Listener) -> None:
    """No answer ever on ``pace_topic`` (a graph that drops every cloud): three clouds are
    held ``pace_timeout_s`` each, then the rest play on the recording's clock, with a
    warning, and the player ends."""
    proc = start("bag_player", f"bag:={sample_bag}", "rate:=4.0", "wait_for_subscribers_s:=15.0",
                 "pace_topic:=/answers_test", "pace_timeout_s:=1.0")
    listener.spin_while(proc, 40.0)
    code, err = stop(proc)
    assert code == 0, err
    assert listener.clouds == [START_NS + i * S // 5 for i in range(11)]
    assert "no answer on /answers_test for 3 clouds in a row" in err
    # /clock (about 100 messages a wall second) stood still three times for about a second;
    # unheld, a cloud's 0.2 s pass in a twentieth of a second at rate 4.
    runs = [len(list(g)) for _, g in groupby(listener.clock)]
    assert sum(n > 40 for n in runs) == 3, runs


def test_bad_bag_is_one_line_and_nonzero(tmp_path: Path, ros_domain: int) -> None:
    garbage = tmp_path / "bad.mcap"
    garbage.write_bytes(b"not a recording at all" * 10)
    proc = start("bag_player", f"bag:={garbage}")
    code, err = stop(proc)
    assert code == 1
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "not an MCAP file" in lines[0], err
    proc = start("bag_player", f"bag:={garbage}", "rate:=0.0")
    code, err = stop(proc)
    assert code == 2 and "Traceback" not in err and "rate" in err


def test_recorder_writes_what_its_callbacks_queued_in_order(tmp_path) -> None:
    """The callbacks only stamp and queue; the writer thread writes, and close() writes what
    is still queued before the recording is finalised."""
    from rclpy.serialization import serialize_message

    from chair_perception.io.messages import pose_to_odometry
    from chair_perception.nodes.recorder import Recorder

    out = tmp_path / "rec"
    rclpy.init(args=["--ros-args", "-p", f"output:={out}", "-p", "tf_from_odom:=false"],
               domain_id=random.Random().randint(100, 230))
    try:
        node = Recorder()
        node.writer.add_topic("/odom", "nav_msgs/msg/Odometry", offered_qos=[])
        for k in range(300):
            msg = pose_to_odometry(1.0 + 0.01 * k, [0.01 * k, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
            node._enqueue("/odom", "nav_msgs/msg/Odometry", serialize_message(msg))
        node.close()
        node.close()  # idempotent
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    with BagReader(out, topics=["/odom"]) as reader:
        xs = [reader.deserialize(m).pose.pose.position.x for m in reader.messages()]
    assert xs == [0.01 * k for k in range(300)]
    # Chunks compressed with lz4 by default (less than half of zstd's CPU for the graph's output).
    from mcap.reader import make_reader

    (mcap_file,) = out.glob("*.mcap")
    with mcap_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    assert {c.compression for c in summary.chunk_indexes} == {"lz4"}


def test_odometry_made_from_tf(tmp_path: Path, listener: Listener) -> None:
    """odom_from_tf: each recorded /tf odom -> robot transform is published as Odometry (a
    bad one is left out), with its stamp; the player still ends cleanly."""
    from chair_perception.core.geometry import pose_to_transform
    from chair_perception.io.tf_static import TF_TYPE, tf_message_cdr

    path = tmp_path / "tf_only"
    stamps = []
    with BagWriter(path) as w:
        for i in range(21):
            ns = START_NS + i * S // 20
            t = pose_to_transform([0.05 * i, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
            if i == 10:
                t[0, 3] = float("nan")
            else:
                stamps.append(ns)
            w.write_raw("/tf", TF_TYPE, tf_message_cdr([("odom", "base_link", t)], ns), ns)
    got: list[tuple[int, float, str]] = []
    listener.node.create_subscription(
        Odometry, "/odom", lambda m: got.append((
            m.header.stamp.sec * S + m.header.stamp.nanosec, m.pose.pose.position.x,
            m.child_frame_id)), qos_profile_sensor_data)
    proc = start("bag_player", f"bag:={path}", "odom_from_tf:=/odom",
                 "wait_for_subscribers_s:=15.0", "wait_for_every_topic:=false",
                 "wait_for_topics:=[/odom]")
    listener.spin_while(proc, 30.0)
    code, err = stop(proc)
    assert code == 0, err
    assert [g[0] for g in got] == [ns for ns in stamps if ns in {g[0] for g in got}]
    assert len(got) >= len(stamps) - 2 and START_NS + 10 * S // 20 not in {g[0] for g in got}
    assert all(g[2] == "base_link" for g in got)
    for ns, x, _ in got:
        assert x == pytest.approx(0.05 * round((ns - START_NS) * 20 / S))
    # Without a /tf to make it from: refused in one line.
    bare = tmp_path / "bare"
    with BagWriter(bare) as w:
        w.write("/odom", pose_to_odometry(1.0, [0, 0, 0], [0, 0, 0, 1]), S)
    code, err = stop(start("bag_player", f"bag:={bare}", "odom_from_tf:=/odom"))
    assert code == 1 and "no /tf" in err


def test_clouds_made_from_depth_images(tmp_path: Path, listener: Listener) -> None:
    """cloud_from_depth: each recorded depth image becomes an organised PointCloud2 on
    /camera/points with the image's stamp and frame, through the newest camera_info; an
    image before any camera_info is left out."""
    from sensor_msgs.msg import CameraInfo, Image

    from chair_perception.io.pointcloud import read_xyz

    path = tmp_path / "depth"
    with BagWriter(path) as w:
        for i in range(11):
            ns = START_NS + i * S // 10
            stamp = Time(sec=ns // S, nanosec=ns % S)
            if i > 0:
                info = CameraInfo(width=4, height=3, k=[100.0, 0, 1.5, 0, 100.0, 1.0, 0, 0, 1])
                info.header.stamp = stamp
                w.write("/cam/depth/camera_info", info, ns)
            depth = np.full((3, 4), 1000 + i, dtype="<u2")
            img = Image(height=3, width=4, encoding="16UC1", step=8, data=depth.tobytes())
            img.header.stamp, img.header.frame_id = stamp, "cam_depth_optical_frame"
            w.write("/cam/depth/image_rect_raw", img, ns)
    got: list[tuple[int, str, np.ndarray]] = []
    listener.node.create_subscription(
        PointCloud2, "/depth_clouds", lambda m: got.append((
            m.header.stamp.sec * S + m.header.stamp.nanosec, m.header.frame_id, read_xyz(m))),
        qos_profile_sensor_data)
    proc = start("bag_player", f"bag:={path}", "cloud_from_depth:=/cam/depth/image_rect_raw",
                 "cloud_from_depth_topic:=/depth_clouds", "wait_for_subscribers_s:=15.0",
                 "wait_for_every_topic:=false", "wait_for_topics:=[/depth_clouds]")
    listener.spin_while(proc, 30.0)
    code, err = stop(proc)
    assert code == 0, err
    assert len(got) >= 8 and START_NS not in {g[0] for g in got}  # the first had no info
    for ns, frame, xyz in got:
        i = round((ns - START_NS) * 10 / S)
        assert frame == "cam_depth_optical_frame" and xyz.shape == (3, 4, 3)
        np.testing.assert_allclose(xyz[..., 2], (1000 + i) / 1000.0, rtol=1e-6)
        np.testing.assert_allclose(xyz[0, 0, 0], -1.5 / 100.0 * (1000 + i) / 1000.0,
                                   rtol=1e-5)
    code, err = stop(start("bag_player", f"bag:={path}", "cloud_from_depth:=/nothing"))
    assert code == 1 and "not an Image topic" in err

    # Paced by the answers to the clouds made: the image before any camera_info made none,
    # so none is awaited for it (with a 30 s hold the run would not end in time).
    paced: list[int] = []

    def on_cloud(m: PointCloud2) -> None:
        paced.append(m.header.stamp.sec * S + m.header.stamp.nanosec)
        listener.answer(paced[-1])

    listener.node.create_subscription(PointCloud2, "/depth_clouds", on_cloud,
                                      qos_profile_sensor_data)
    proc = start("bag_player", f"bag:={path}", "cloud_from_depth:=/cam/depth/image_rect_raw",
                 "cloud_from_depth_topic:=/depth_clouds", "wait_for_subscribers_s:=15.0",
                 "wait_for_every_topic:=false", "wait_for_topics:=[/depth_clouds,/answers_test]",
                 "rate:=10.0", "pace_topic:=/answers_test", "pace_inputs:=[/depth_clouds]",
                 "pace_timeout_s:=30.0")
    listener.spin_while(proc, 20.0)
    ended = proc.poll() is not None
    code, err = stop(proc, 60.0)
    assert ended and code == 0, err
    assert paced == [START_NS + i * S // 10 for i in range(1, 11)]
    assert "no answer" not in err
