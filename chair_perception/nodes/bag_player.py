"""``bag_player``: replay a recording on its topics with ``/clock``, as ``ros2 bag play`` does.

Plays a rosbag2 folder (MCAP or sqlite3 storage) or a bare ``.mcap`` file. Messages are
published as the recorded CDR bytes (never deserialised) when their log time comes, against the
steady wall clock scaled by ``rate`` — the player's own timing never follows ``/clock``, even
with ``use_sim_time`` set. ``/clock`` carries the recorded time at about ``clock_rate_hz``,
also between messages, so simulated time advances smoothly; a recorded ``/clock`` topic is not
replayed when the player publishes its own. On ``loop`` the bag starts again and ``/clock``
jumps back (nodes reset on that jump).

QoS: the recorded offered profiles when the recording has them (reliable only when every
recorded publisher was, transient-local likewise), else the sensor-data QoS for PointCloud2 and
Odometry and reliable depth 10 for the rest.

With ``pace_topic`` (``launch --bag`` sets it to the verifier's ``/chairs``) the player holds
each cloud until the graph has answered the one before: a message on ``pace_topic`` stamped at
or after that cloud's stamp (the graph's outputs copy their input's stamp). The recording's
clock, ``/clock`` with it, stands still while a cloud is held, so a graph slower than the
recording loses no cloud and sees them at their recorded spacing in sim time; a graph that
keeps up is never held. While a cloud is held, the other topics recorded up to
``pace_lookahead_s`` after it play on (the cloud before may wait for odometry recorded after
this one: odometry slower than the camera). A cloud the graph drops gets no answer: one that a
node says on ``/diagnostics`` it dropped (``dropped_cloud_stamp_ns``: the preprocessor's
clouds no odometry covers) is not waited for, nor one stamped further past every odometry
played than ``pace_extrapolation_s`` once the look-ahead is done (a recording whose odometry
ends first); any other is held ``pace_timeout_s`` at most, and after ``PACE_MISSES`` such
clouds in a row the player stops holding (said once) until an answer comes again. At the end
the last cloud's answer is waited for as well. With ``wait_for_inputs_of`` (``launch --bag``)
the player starts once those nodes say on ``/diagnostics`` that every input someone publishes
has matched their subscription (``unmatched_inputs``).

A bad recording stops the node with one line on stderr and exit code 1; a bad parameter with
exit code 2. With ``exit_on_end`` the process exits 0 when the bag ends (and ``loop`` is off).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Iterator, Sequence
from typing import Any, Literal

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node, NodeNameNonExistentError
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2

from chair_perception.core.config import param, validate
from chair_perception.errors import BagError, CloudFormatError, ConfigError
from chair_perception.io.bags import ODOM_TYPE, BagMessage, BagReader, QosDict, message_class
from chair_perception.io.depth_image import DepthClouds, depth_source
from chair_perception.io.messages import pose_to_odometry
from chair_perception.io.pointcloud import make_cloud
from chair_perception.io.tf_names import TF_TOPIC, TF_TYPE
from chair_perception.io.tf_odometry import TfOdometry
from chair_perception.nodes.common import (
    DROPPED_STAMP_KEY,
    OUTPUT_QOS,
    OWN_TOPICS,
    SENSOR_QOS,
    UNMATCHED_KEY,
    Diagnostics,
    declare_config,
    run_node,
    watch_config,
)

NODE_NAME = "bag_player"

#: Types that get the sensor-data QoS when the recording has no offered profiles.
SENSOR_TYPES = frozenset({"sensor_msgs/msg/PointCloud2", "nav_msgs/msg/Odometry"})

#: Longest a single tick may spend publishing before it lets the executor run.
_MAX_TICK_WORK_S = 0.05
#: Time given to reliable subscribers to receive the last messages before the process exits.
_LINGER_S = 0.5
#: Clouds in a row held to ``pace_timeout_s`` without an answer before the player stops
#: holding (a graph that answers no cloud, e.g. one without odometry, is not waited for
#: cloud by cloud).
PACE_MISSES = 3
#: Slack on ``pace_extrapolation_s`` (float stamps).
_EXTRAPOLATION_SLACK_NS = 1_000_000


def header_stamp_ns(data: bytes | memoryview) -> int | None:
    """The header stamp (ns) of a serialised message whose first field is a
    ``std_msgs/Header`` (PointCloud2, Image, Odometry): CDR's 4-byte encapsulation, then the
    stamp's int32 seconds and uint32 nanoseconds. None when ``data`` is too short or not CDR."""
    raw = bytes(data[:12])
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        return None
    order: Literal["little", "big"] = "little" if raw[1] == 1 else "big"
    sec = int.from_bytes(raw[4:8], order, signed=True)
    nanosec = int.from_bytes(raw[8:12], order)
    if nanosec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nanosec


@dataclasses.dataclass(frozen=True)
class BagPlayerConfig:
    """Parameters of ``bag_player`` (one ROS parameter a field)."""

    bag: str = param("", "recording to play: rosbag2 folder or .mcap file", read_only=True)
    rate: float = param(1.0, "playback rate (2.0 = twice as fast)", low=1e-3, high=1000.0)
    loop: bool = param(False, "start again at the end (/clock jumps back)")
    start_offset_s: float = param(
        0.0, "seconds into the recording to start from", low=0.0, high=1e9, read_only=True
    )
    topics: tuple[str, ...] = param((), "topics to play; empty = all", read_only=True)
    remap: tuple[str, ...] = param(
        (), "topic renames as 'from:=to' (recorded name := published name)", read_only=True
    )
    clock_topic: str = param("/clock", "where to publish the recorded time; empty = no clock",
                             read_only=True)
    clock_rate_hz: float = param(100.0, "rate of /clock messages (wall clock)", low=1.0,
                                 high=1000.0, read_only=True)
    wait_for_subscribers_s: float = param(
        0.0, "wait up to this long for subscribers before playing (see wait_for_every_topic, "
        "_nodes, _topics); 0 = no wait",
        low=0.0, high=3600.0, read_only=True,
    )
    wait_for_nodes: tuple[str, ...] = param(
        (), "with wait_for_subscribers_s: also wait until each of these nodes (names, as "
        "'voxel_preprocessor' or '/ns/name') subscribes to a topic besides /clock (nodes "
        "subscribe once warmed up); empty = none", read_only=True,
    )
    wait_for_inputs_of: tuple[str, ...] = param(
        (), "with wait_for_subscribers_s: also wait until each of these nodes says on "
        "/diagnostics (unmatched_inputs) that every input topic someone publishes has matched "
        "its subscription (launch --bag: the graph's nodes; a message published before a "
        "subscription matched is lost to it); empty = none", read_only=True,
    )
    wait_for_topics: tuple[str, ...] = param(
        (), "with wait_for_subscribers_s: also wait until each of these topics (the graph's "
        "outputs, e.g. '/chairs' for a recorder) has a subscriber; empty = none",
        read_only=True,
    )
    wait_for_every_topic: bool = param(
        True, "with wait_for_subscribers_s: wait for a subscriber on every played topic "
        "(false: only on wait_for_topics and for wait_for_nodes, so that a recording's topics "
        "nobody takes do not hold it back)", read_only=True,
    )
    wait_settle_s: float = param(
        1.0, "with wait_for_subscribers_s: once the subscribers are there, wait this much "
        "longer before playing (a subscription is seen before every publisher of the graph "
        "has matched it: a node's first outputs, or a recorder's first /chairs, were lost)",
        low=0.0, high=60.0, read_only=True,
    )
    exit_on_end: bool = param(True, "exit (code 0) when the recording ends and loop is off")
    cloud_from_depth: str = param(
        "", "a recorded topic of depth images (sensor_msgs/Image, 16UC1, mono16, 32FC1 or "
        "64FC1, with its camera_info beside it) to also publish as organised PointCloud2 on "
        "cloud_from_depth_topic; empty = off", read_only=True,
    )
    cloud_from_depth_topic: str = param("/camera/points", "where cloud_from_depth publishes",
                                        read_only=True)
    odom_from_tf: str = param(
        "", "also publish the recorded /tf's odom -> robot frame transforms as "
        "nav_msgs/Odometry on this topic (a recording without odometry); empty = off",
        read_only=True,
    )

    pace_topic: str = param(
        "", "hold each cloud until the graph has answered the one before on this topic "
        "(geometry_msgs/PoseArray stamped with its input's stamp: the verifier's /chairs), "
        "the recording's clock standing still meanwhile, so that a graph slower than the "
        "recording loses no cloud; empty = play on the recording's clock alone",
        read_only=True,
    )
    pace_inputs: tuple[str, ...] = param(
        ("/camera/points",), "with pace_topic: the published topics whose messages are "
        "held (the graph's cloud input; with cloud_from_depth, the depth images are held "
        "when cloud_from_depth_topic is one of these)", read_only=True,
    )
    pace_timeout_s: float = param(
        5.0, "with pace_topic: the longest a cloud is held (one the graph dropped gets no "
        "answer; a reliable message the transport lost is sent again at the writer's next "
        "heartbeat, Fast DDS's 3 s by default)",
        low=0.01, high=600.0, read_only=True,
    )
    pace_lookahead_s: float = param(
        0.5, "with pace_topic: while a cloud is held, the recording's other messages (the "
        "odometry) up to this long after it are played on, so that a cloud waiting for "
        "odometry recorded after the next cloud (odometry slower than the camera) gets it; "
        "0 = hold everything", low=0.0, high=10.0, read_only=True,
    )
    pace_extrapolation_s: float = param(
        0.02, "with pace_topic: how far past its newest odometry the graph's preprocessor "
        "registers a cloud (its max_extrapolation_s; launch --bag passes it): once a hold's "
        "look-ahead is done, a cloud stamped further past every odometry played gets no "
        "answer and is not waited for (odometry that ends or stops before the clouds)",
        low=0.0, high=10.0, read_only=True,
    )

    def __post_init__(self) -> None:
        validate(self)
        if not self.bag:
            raise ConfigError("parameter 'bag' is empty; allowed: a rosbag2 folder or .mcap")
        for rule in self.remap:
            src, sep, dst = rule.partition(":=")
            if not sep or not src.strip() or not dst.strip():
                raise ConfigError(
                    f"parameter 'remap' has {rule!r}; allowed: entries of the form 'from:=to'"
                )

    def remap_table(self) -> dict[str, str]:
        """Recorded topic -> published topic."""
        out = {}
        for rule in self.remap:
            src, _, dst = rule.partition(":=")
            out[src.strip()] = dst.strip()
        return out


def qos_for(type_name: str, offered: Sequence[QosDict]) -> QoSProfile:
    """Publisher QoS for a recorded topic (see the module docstring)."""
    if not offered:
        if type_name in SENSOR_TYPES:
            return SENSOR_QOS
        return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    reliable = all(q.get("reliability") == "reliable" for q in offered)
    latched = all(q.get("durability") == "transient_local" for q in offered)
    depth = max(int(q.get("depth", 0) or 0) for q in offered) or 10
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class BagPlayer(Node):
    """The player node. ``defaults`` override the parameter defaults (for the command line)."""

    def __init__(self, **defaults: Any) -> None:
        super().__init__(NODE_NAME)
        self.config: BagPlayerConfig = declare_config(self, BagPlayerConfig, **defaults)
        cfg = self.config
        self.finished = False
        self.exit_code = 0
        self.reader = BagReader(cfg.bag, topics=list(cfg.topics) or None,
                                typestore_types=bool(cfg.odom_from_tf))
        for problem in self.reader.problems:
            self.get_logger().warning(problem)
        self._problems_seen = len(self.reader.problems)

        self._begin_ns = self.reader.start_ns + round(cfg.start_offset_s * 1e9)
        if self._begin_ns > self.reader.end_ns:
            raise BagError(
                f"{cfg.bag}: start_offset_s {cfg.start_offset_s:g} is past the end of the "
                f"recording ({self.reader.duration_ns * 1e-9:.3f} s long)"
            )
        remaps = self.config.remap_table()
        clock_out = cfg.clock_topic.strip()
        self._topic_pubs: dict[str, Publisher] = {}
        skipped = []
        for topic, type_name in sorted(self.reader.topics.items()):
            name = remaps.get(topic, topic)
            if clock_out and name == clock_out:
                skipped.append(topic)  # our /clock follows the log times; don't publish twice
                continue
            try:
                cls = message_class(type_name)
            except BagError as exc:  # read for odom_from_tf only (tf2_msgs is not installed)
                if not (cfg.odom_from_tf and topic == TF_TOPIC):
                    self.get_logger().warning(f"skipped {topic}: {exc}")
                continue
            qos = qos_for(type_name, self.reader.offered_qos(topic))
            self._topic_pubs[topic] = self.create_publisher(cls, name, qos)
        self._depth: tuple[DepthClouds, str] | None = None
        self._cloud_pub: Publisher | None = None
        if cfg.cloud_from_depth:
            self._depth = depth_source(cfg.bag, cfg.cloud_from_depth)
            if self._depth is None:
                raise BagError(f"{cfg.bag}: cloud_from_depth names {cfg.cloud_from_depth}, "
                               f"not an Image topic of the recording")
            if self._depth[1] not in self.reader.topics:
                raise BagError(f"{cfg.bag}: cloud_from_depth needs {self._depth[1]} played "
                               "too (it is not among the selected topics)")
            published = {remaps.get(t, t) for t in self._topic_pubs}
            if cfg.cloud_from_depth_topic in published:
                raise BagError(f"{cfg.bag}: cloud_from_depth_topic {cfg.cloud_from_depth_topic} "
                               "is also a recorded topic played under that name; remap it "
                               "aside (remap: ['<topic>:=/recorded<topic>'])")
            self._cloud_pub = self.create_publisher(PointCloud2, cfg.cloud_from_depth_topic,
                                                    SENSOR_QOS)
        self._tf: TfOdometry | None = None
        self._odom_pub: Publisher | None = None
        if cfg.odom_from_tf:
            if self.reader.topics.get(TF_TOPIC) != TF_TYPE:
                raise BagError(f"{cfg.bag}: odom_from_tf is set but the recording has no "
                               f"{TF_TOPIC} of type {TF_TYPE}")
            self._tf = TfOdometry()
            self._odom_pub = self.create_publisher(Odometry, cfg.odom_from_tf, SENSOR_QOS)
        if skipped:
            self.get_logger().info(
                f"not replaying recorded {', '.join(skipped)}: publishing {clock_out} instead"
            )
        if not self._topic_pubs and not clock_out:
            raise BagError(f"{cfg.bag}: nothing to play on the selected topics")
        self._clock_pub = (
            self.create_publisher(
                ClockMsg, clock_out, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            )
            if clock_out
            else None
        )

        # Pacing by the graph's answers (pace_topic): which recorded topics are held, and what
        # a pass learns of the answers (_reset_pacing).
        self._held_topics: frozenset[str] = frozenset()
        self._reset_pacing()
        self._held_bag_ns = 0
        self._held_total_s = 0.0
        self._misses = 0
        if cfg.pace_topic.strip():
            inputs = set(cfg.pace_inputs)
            held = {t for t in self._topic_pubs if remaps.get(t, t) in inputs}
            if self._depth is not None and cfg.cloud_from_depth_topic in inputs:
                held.add(cfg.cloud_from_depth)
            self._held_topics = frozenset(held)
            self.create_subscription(PoseArray, cfg.pace_topic.strip(), self._on_answer,
                                     OUTPUT_QOS)
            if not held:
                self.get_logger().warning(
                    f"pace_topic {cfg.pace_topic}: none of pace_inputs "
                    f"{list(cfg.pace_inputs)} is played; playing on the recording's clock")
        # The graph's nodes' unmatched inputs (wait_for_inputs_of), dropped clouds (pacing).
        self._unmatched: dict[str, list[str]] = {}
        if cfg.pace_topic.strip() or cfg.wait_for_inputs_of:
            self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)

        self.diagnostics = Diagnostics(self)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._iter: Iterator[BagMessage] | None = None
        self._next: BagMessage | None = None
        # Messages read past a held cloud and not yet played (pace_lookahead_s), in order.
        self._ahead: list[BagMessage] = []
        self._wall_ref = 0.0  # wall (monotonic) time at which the bag was at _bag_ref_ns
        self._bag_ref_ns = self._begin_ns
        self._loops = 0
        self._published = 0
        self._waiting_since = time.monotonic()
        self._ready_since: float | None = None
        self._end_time = 0.0
        self._state = "waiting" if cfg.wait_for_subscribers_s > 0 else "starting"
        self._timer = self.create_timer(1.0 / cfg.clock_rate_hz, self._tick, clock=self._steady)
        watch_config(self, lambda: self.config, self._set_config)
        self.get_logger().info(
            f"playing {cfg.bag}: {len(self._topic_pubs)} topics, {self.reader.message_count} "
            f"messages, {self.reader.duration_ns * 1e-9:.2f} s at rate {cfg.rate:g}"
            + (", looping" if cfg.loop else "")
            + (f", each cloud held until {cfg.pace_topic} answers the one before"
               if self._held_topics else "")
        )

    # -- playback

    def close(self) -> None:
        """Close the recording (called by ``run_node`` before the node is destroyed)."""
        self.reader.close()

    def _restart(self, now: float) -> None:
        self._iter = self.reader.messages(start_ns=self._begin_ns)
        self._ahead = []
        self._next = next(self._iter, None)
        self._wall_ref = now
        self._bag_ref_ns = self._begin_ns
        self._reset_pacing()

    def _reset_pacing(self) -> None:
        """What a pass of the recording learns about the graph's answers, forgotten."""
        self._awaiting_ns: int | None = None  # the last held message out, not yet answered
        self._answered_ns = -1  # the newest answer
        self._dropped_ns = -1  # the last cloud a node of the graph said it dropped
        self._odometry_ns = -1  # the newest odometry stamp played
        self._read_all = False  # the recording has been read to its end
        self._held_since: float | None = None
        self._ahead_to_ns = -1  # how far the hold's look-ahead has played the recording
        self._past_end_ns = 0  # /clock after the end while the last answer is awaited

    def _bag_now_ns(self, now: float) -> int:
        if self._held_since is not None:  # the recording's clock stands while a cloud waits
            return self._held_bag_ns
        return self._bag_ref_ns + round((now - self._wall_ref) * self.config.rate * 1e9)

    # -- pacing by the graph's answers

    def _on_answer(self, msg: PoseArray) -> None:
        self._answered_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self._misses >= PACE_MISSES:
            self.get_logger().info(f"{self.config.pace_topic} answers again: holding clouds "
                                   "for the graph again")
        self._misses = 0

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        """A node's word that it dropped a cloud (the preprocessor's, for a cloud no
        odometry covers): that cloud gets no answer, and is not waited for; and which of
        its inputs no publisher has matched yet (``wait_for_inputs_of``)."""
        for status in msg.status:
            for kv in status.values:
                if kv.key == UNMATCHED_KEY:
                    node = status.name.rpartition("/")[2]
                    self._unmatched[node] = [t for t in kv.value.split(",") if t]
                if kv.key == DROPPED_STAMP_KEY:
                    try:
                        self._dropped_ns = int(kv.value)
                    except ValueError:
                        pass

    def _must_hold(self, now: float, bag_now: int) -> bool:
        """True while the cloud before is unanswered (and within ``pace_timeout_s``) and no
        node said it dropped it; the recording's clock then stands at ``bag_now``. Starts
        and ends holds."""
        if (self._awaiting_ns is None or self._answered_ns >= self._awaiting_ns
                or self._dropped_ns == self._awaiting_ns or self._beyond_odometry()):
            self._resume(now)
            return False
        if self._misses >= PACE_MISSES:  # the graph answers nothing: not waited for
            self._awaiting_ns = None
            return False
        if self._held_since is None:
            self._held_since, self._held_bag_ns, self._ahead_to_ns = now, bag_now, -1
            return True
        if now - self._held_since < self.config.pace_timeout_s:
            return True
        self.diagnostics.count("pace_timeouts")
        self.diagnostics.warn(
            f"no answer on {self.config.pace_topic} to the cloud of "
            f"{self._awaiting_ns * 1e-9:.3f} s within {self.config.pace_timeout_s:g} s: "
            "played on", key="pace_timeout")
        self._misses += 1
        if self._misses == PACE_MISSES:
            self.diagnostics.warn(
                f"no answer on {self.config.pace_topic} for {PACE_MISSES} clouds in a row "
                f"({self.config.pace_timeout_s:g} s each): playing on the recording's clock "
                "until one comes")
        self._resume(now)
        return False

    def _resume(self, now: float) -> None:
        self._awaiting_ns = None
        if self._held_since is not None:
            self._held_total_s += now - self._held_since
            self._bag_ref_ns, self._wall_ref = self._held_bag_ns, now
            self._held_since = None

    def _set_config(self, cfg: BagPlayerConfig) -> None:
        # Rebase so that a new rate changes the speed from now on, not the position.
        now = time.monotonic()
        if self._state == "playing":
            self._bag_ref_ns, self._wall_ref = self._bag_now_ns(now), now
        self.config = cfg

    def _publish_clock(self, stamp_ns: int) -> None:
        if self._clock_pub is None:
            return
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = divmod(max(0, stamp_ns), 1_000_000_000)
        self._clock_pub.publish(msg)

    def _subscribers_ready(self) -> bool:
        pubs = list(self._topic_pubs.values())
        if self.config.wait_for_every_topic and not all(
                p.get_subscription_count() > 0 for p in pubs):
            return False
        if not all(self.count_subscribers(t) > 0 for t in self.config.wait_for_topics):
            return False
        for name in self.config.wait_for_inputs_of:
            unmatched = self._unmatched.get(name.rpartition("/")[2])
            # Not heard from yet, or an input that a publisher of the graph has not matched.
            if unmatched is None or any(self.count_publishers(t) > 0 for t in unmatched):
                return False
        return all(self._node_subscribes(n) for n in self.config.wait_for_nodes)

    def _node_subscribes(self, name: str) -> bool:
        """True once node ``name`` (``name`` or ``/ns/name``) has a subscription of its own:
        one other than the ``/clock`` and ``/parameter_events`` rclpy makes for every node
        with ``use_sim_time`` when it is created, before it has warmed up."""
        ns, _, base = name.rpartition("/")
        try:
            topics = self.get_subscriber_names_and_types_by_node(base, ns or "/")
        except NodeNameNonExistentError:  # not discovered yet
            return False
        return any(topic not in OWN_TOPICS for topic, _ in topics)

    def _tick(self) -> None:
        now = time.monotonic()
        if self._state == "done":
            if now - self._end_time >= _LINGER_S:
                self.finished = True
            return
        if self._state == "waiting":
            waited = now - self._waiting_since
            ready = self._subscribers_ready()
            if not ready and waited < self.config.wait_for_subscribers_s:
                return
            if ready:
                if self._ready_since is None:
                    self._ready_since = now
                if now - self._ready_since < self.config.wait_settle_s:
                    return
            self.get_logger().info(
                f"starting after {waited:.1f} s" + ("" if ready else
                                                    ": not every subscriber is there yet"))
            self._state = "starting"
        if self._state == "starting":
            self._restart(now)
            self._state = "playing"
        self._play(now)

    def _play(self, now: float) -> None:
        bag_now = min(max(self._bag_now_ns(now), self._begin_ns), self.reader.end_ns)
        # /clock first: a subscriber's clock is at the message's time when the message arrives.
        self._publish_clock(max(bag_now, self._past_end_ns))
        deadline = now + _MAX_TICK_WORK_S
        while self._next is not None and self._next.stamp_ns <= bag_now:
            m = self._next
            held = m.topic in self._held_topics
            if held and self._must_hold(now, bag_now):
                self._play_ahead(now)
                break
            self._publish(m, held)
            self._next = self._advance()
            if time.monotonic() > deadline:
                self.diagnostics.count("late_ticks")
                break
        self.diagnostics.timing(1e3 * (time.monotonic() - now))
        self._report_problems()
        self.diagnostics.set("bag_time_s", f"{bag_now * 1e-9:.3f}")
        self.diagnostics.set("published", self._published)
        self.diagnostics.set("loops", self._loops)
        if self._held_topics:
            self.diagnostics.set("held_s", f"{self._held_total_s:.1f}")
        if self._next is None and self._held_topics and self._must_hold(now, bag_now):
            # The last cloud's answer, before the end. Nothing is left to play, so the
            # recording's time runs on past its end: a node waiting on it for the cloud (no
            # odometry after it: dropped after odom_timeout_s) stops waiting.
            assert self._held_since is not None
            self._past_end_ns = self.reader.end_ns + round(
                (now - self._held_since) * self.config.rate * 1e9)
            self._publish_clock(self._past_end_ns)
            return
        if self._next is None:
            self._publish_clock(max(self.reader.end_ns, self._past_end_ns))
            self._at_end()

    def _advance(self) -> BagMessage | None:
        """The next message to play: one read ahead of a held cloud, else the recording's."""
        if self._ahead:
            return self._ahead.pop(0)
        return self._read()

    def _read(self) -> BagMessage | None:
        m = next(self._iter, None) if self._iter is not None else None
        self._read_all = m is None
        return m

    def _beyond_odometry(self) -> bool:
        """True when the cloud awaited will get no answer for want of odometry: the hold's
        look-ahead has played (on an earlier tick) what the recording has up to
        ``pace_lookahead_s`` past it, or the whole recording, and no odometry played is
        stamped within ``pace_extrapolation_s`` before it (the preprocessor's reach; it
        drops the cloud once its node clock passes ``odom_timeout_s``, as ``detect`` does).
        A recording whose odometry ends, or stops for a while, before its clouds."""
        if self._awaiting_ns is None or self._held_since is None or self._odometry_ns < 0:
            return False
        looked = self._read_all or (self._next is not None and self._ahead_to_ns >= (
            self._next.stamp_ns + round(self.config.pace_lookahead_s * 1e9)))
        reach = round(self.config.pace_extrapolation_s * 1e9) + _EXTRAPOLATION_SLACK_NS
        return looked and self._awaiting_ns > self._odometry_ns + reach

    def _publish(self, m: BagMessage, held: bool) -> None:
        """Play one recorded message; for a held topic's, await its answer."""
        pub = self._topic_pubs.get(m.topic)
        if pub is not None:
            pub.publish(m.data)
            self._published += 1
            self.diagnostics.tick(m.topic)
            if m.type_name == ODOM_TYPE:
                self._odometry_ns = max(self._odometry_ns, header_stamp_ns(m.data) or -1)
        if self._tf is not None and m.topic == TF_TOPIC:
            self._publish_tf_odometry(m)
        made = False
        if self._depth is not None and m.topic in (self.config.cloud_from_depth,
                                                   self._depth[1]):
            made = self._publish_depth_cloud(m)
        if held:  # a cloud went out (a depth image: once made into one), answer awaited
            depth = self._depth is not None and m.topic == self.config.cloud_from_depth
            sent = made if depth else pub is not None
            if sent:
                self._awaiting_ns = header_stamp_ns(m.data)

    def _play_ahead(self, now: float) -> None:
        """While a cloud (``_next``) is held: the other topics play on at the recording's
        pace, for up to ``pace_lookahead_s`` past its log time, in order, the held topics'
        messages staying in place. The cloud before the held one may be waiting for
        odometry recorded after it (odometry slower than the camera, or late): without it
        the graph could not answer."""
        assert self._held_since is not None and self._next is not None
        ahead_s = min(self.config.pace_lookahead_s, (now - self._held_since) * self.config.rate)
        # From the held cloud's own log time: a late tick's clock may be well past it, and
        # odometry played that far ahead would age the cloud's own out of the graph's buffers.
        limit = self._next.stamp_ns + round(ahead_s * 1e9)
        self._ahead_to_ns = limit  # played up to it when this returns
        i = 0
        while True:
            if i == len(self._ahead):
                m = self._read()
                if m is None:
                    return
                self._ahead.append(m)
            m = self._ahead[i]
            if m.stamp_ns > limit:
                return
            if m.topic in self._held_topics:
                i += 1
                continue
            self._publish(m, False)
            del self._ahead[i]

    def _publish_depth_cloud(self, m: BagMessage) -> bool:
        """``cloud_from_depth``: a camera_info gives the intrinsics; a depth image is
        published as the organised cloud it makes (an unusable one is counted and warned of,
        never published). True when a cloud was published."""
        assert self._depth is not None and self._cloud_pub is not None
        clouds, info = self._depth
        try:
            msg: Any = self.reader.deserialize(m)
            if m.topic == info:
                clouds.add_info(msg)
                return False
            if clouds.intrinsics is None:
                self.diagnostics.count("no_camera_info")
                return False
            points = clouds.points(msg)
        except (BagError, CloudFormatError) as exc:
            self.diagnostics.warn(f"{m.topic}: {exc}")
            self.diagnostics.count("bad_camera_info" if m.topic == info else "bad_depth_image")
            return False
        self._cloud_pub.publish(make_cloud(
            {"x": points[..., 0], "y": points[..., 1], "z": points[..., 2]}, msg.header,
            organised_shape=points.shape[:2]))
        self._published += 1
        self.diagnostics.tick(self.config.cloud_from_depth_topic)
        return True

    def _publish_tf_odometry(self, m: BagMessage) -> None:
        """``odom_from_tf``: the odom -> robot transforms of one recorded ``/tf`` message as
        Odometry messages (a bad transform is counted and warned of, never published)."""
        assert self._tf is not None and self._odom_pub is not None
        try:
            msg = self.reader.deserialize_typestore(m)
        except BagError as exc:
            self.diagnostics.warn(str(exc))
            self.diagnostics.count("undecodable_tf")
            return
        poses, refused = self._tf.poses(msg)
        for problem in refused:
            self.diagnostics.warn(problem)
            self.diagnostics.count("bad_tf_odometry")
        for stamp_s, position, quat in poses:
            try:
                odom = pose_to_odometry(stamp_s, position, quat, self._tf.odom_frame,
                                        str(self._tf.robot_frame))
            except ValueError as exc:  # a negative stamp
                self.diagnostics.warn(f"{TF_TOPIC}: {exc}")
                self.diagnostics.count("bad_tf_odometry")
                continue
            self._odom_pub.publish(odom)
            self._odometry_ns = max(self._odometry_ns, round(stamp_s * 1e9))
            self._published += 1
            self.diagnostics.tick(self.config.odom_from_tf)

    def _report_problems(self) -> None:
        problems = self.reader.problems
        if len(problems) > self._problems_seen:
            for p in problems[self._problems_seen:]:
                self.diagnostics.warn(p)
                self.diagnostics.count("bag_problems")
            self._problems_seen = len(problems)

    def _at_end(self) -> None:
        if self.config.loop:
            self._loops += 1
            self.get_logger().info(f"end of recording; loop {self._loops}")
            self._restart(time.monotonic())
            return
        self.get_logger().info(f"end of recording: {self._published} messages published")
        if self.config.exit_on_end:
            self._state = "done"
            self._end_time = time.monotonic()
        else:
            self._state = "idle"
            self._timer.cancel()


def run_player(args: Sequence[str] | None = None, **defaults: Any) -> int:
    """Run the player until the recording ends (``exit_on_end``), Ctrl-C or shutdown.

    Returns the exit code: 0 at the end or on Ctrl-C, 1 for a bad recording, 2 for a bad
    parameter; both errors are one line on stderr.
    """
    return run_node(lambda: BagPlayer(**defaults), args, name=NODE_NAME, bag_error_code=1)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of the ``bag_player`` executable."""
    return run_player(args)


if __name__ == "__main__":
    sys.exit(main())
