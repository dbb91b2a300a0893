"""``recorder``: write what the graph publishes to a rosbag2 folder with MCAP (Foxglove opens it).

Subscribes to the listed topics as they appear (the graph is polled every ``poll_period_s``),
each with raw (serialized) delivery and a QoS that matches its publishers, and writes the bytes
through :class:`~chair_perception.io.bags.BagWriter` with the receive time of the node's clock
as log time (sim time with ``use_sim_time``, as ``ros2 bag record --use-sim-time``). Log times
never go back: when the clock jumps back (``camera_sim`` starting its run again, a looping
player), the later ones are shifted to follow the last
(:class:`~chair_perception.core.stamps.ForwardTime`), so the recording holds each run after
the one before, as it came; the messages' own stamps are kept as they were. The
publishers' offered QoS profiles are recorded so that ``bag_player`` can offer them again.

The MCAP is finalised (summary, CRCs, ``metadata.yaml``) in the shutdown path: Ctrl-C, SIGTERM,
an external shutdown or the end of ``duration_s`` all leave a valid recording.

A callback only stamps a message and queues it; a thread of its own writes (and compresses)
the queue. rclpy takes one message a subscription each time it waits, so with the writing in
the callbacks the small, frequent topics (``/odom``, ``/clock``) waited behind the clouds'
compression, fell seconds behind, overflowed their queues and got late log times. The
chunks are lz4-compressed by default: the graph publishes some 35 MB/s (the voxels and their
markers most), which zstd took half a core to compress on a 2-core machine and lz4 less than
half as long (11.4 s against 25.3 s for a 60 s ``make demo``; ``compression``).

With ``tf_from_odom`` (default), while no node of the graph publishes ``/tf`` itself, each
recorded ``/odom`` message is also written as ``/tf`` (odom → base_link at the odometry's
stamp) and the camera mount parameters once as ``/tf_static`` (base_link → the camera's
optical frame): what rviz and Foxglove need to place the cloud among the markers (tf2 is not
available to the nodes, so nothing else publishes them). Both are serialized with rosbags'
``tf2_msgs`` definitions. A graph's own ``/tf`` and ``/tf_static`` (a robot's; a recording's,
replayed by ``bag_player`` on a full ROS install) are recorded as they come instead, where
``tf2_msgs`` can be imported (else a warning says they are not recorded).
"""

from __future__ import annotations

import dataclasses
import math
import queue
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from chair_perception.core.config import param, validate
from chair_perception.core.geometry import camera_mount_transform
from chair_perception.core.stamps import ForwardTime
from chair_perception.errors import BagError, ConfigError, OdometryError
from chair_perception.io import tf_static as tf
from chair_perception.io.bags import BagWriter, QosDict, message_class
from chair_perception.nodes.common import Diagnostics, declare_config, run_node, stamp_to_ns

NODE_NAME = "recorder"

#: What the graph publishes (see the topic table of the design).
DEFAULT_TOPICS: tuple[str, ...] = (
    "/camera/points",
    "/odom",
    "/clock",
    "/voxels",
    "/voxels/markers",
    "/parts/leg",
    "/parts/leg/count",
    "/parts/leg/markers",
    "/parts/seat",
    "/parts/seat/count",
    "/parts/seat/markers",
    "/parts/back",
    "/parts/back/count",
    "/parts/back/markers",
    "/chairs",
    "/chairs/markers",
    "/diagnostics",
    "/ground_truth/markers",
    "/tf",
    "/tf_static",
)


@dataclasses.dataclass(frozen=True)
class RecorderConfig:
    """Parameters of ``recorder`` (one ROS parameter a field)."""

    output: str = param("", "rosbag2 folder to create", read_only=True)
    topics: tuple[str, ...] = param(
        DEFAULT_TOPICS, "topics to record (subscribed when they appear)", read_only=True
    )
    all_topics: bool = param(False, "record every topic of the graph", read_only=True)
    overwrite: bool = param(False, "replace an existing recording folder", read_only=True)
    poll_period_s: float = param(
        1.0, "how often to look for new topics (wall clock)", low=0.05, high=60.0,
        read_only=True,
    )
    duration_s: float = param(
        0.0, "stop after this many wall-clock seconds; 0 = until shut down", low=0.0,
        high=1e7, read_only=True,
    )
    chunk_size_bytes: int = param(
        1 << 20, "MCAP chunk size: the most a crash can lose", low=4096, high=1 << 30,
        read_only=True,
    )
    compression: str = param(
        "lz4", "chunk compression: lz4 (less than half of zstd's CPU, a third more bytes), "
        "zstd or none", choices=("lz4", "zstd", "none"), read_only=True,
    )
    tf_from_odom: bool = param(
        True, "also write /odom as /tf and the camera mount as /tf_static (while nothing "
        "else publishes /tf)", read_only=True,
    )
    odom_topic: str = param("/odom", "odometry topic that /tf is made from", read_only=True)
    camera_mount_xyz: tuple[float, ...] = param(
        (0.0, 0.0, 1.1), "camera position in base_link, metres (as the voxel_preprocessor's)",
        read_only=True,
    )
    camera_mount_rpy: tuple[float, ...] = param(
        (0.0, 0.2618, 0.0), "camera body roll, pitch, yaw in base_link, radians",
        read_only=True,
    )
    base_frame: str = param("base_link", "robot frame of the mount when /odom names no "
                            "child frame (else the odometry's child frame)", read_only=True)
    camera_frame: str = param("camera_optical_frame", "frame of /camera/points",
                              read_only=True)
    write_queue_messages: int = param(
        2000, "messages received and not yet written (compressed) that are held; more are "
        "dropped and counted (queue_full)", low=1, high=1_000_000, read_only=True,
    )

    def __post_init__(self) -> None:
        validate(self)
        if not self.output:
            raise ConfigError("parameter 'output' is empty; allowed: a folder path to create")
        if not self.topics and not self.all_topics:
            raise ConfigError("parameter 'topics' is empty; allowed: topic names (or all_topics)")
        for name in ("camera_mount_xyz", "camera_mount_rpy"):
            values = getattr(self, name)
            if len(values) != 3 or not all(math.isfinite(v) for v in values):
                raise ConfigError(f"parameter '{name}' is {list(values)}; allowed: three "
                                  "finite numbers")


def _qos_dict(profile: QoSProfile) -> QosDict:
    return {
        "history": "keep_all" if profile.history == HistoryPolicy.KEEP_ALL else "keep_last",
        "depth": int(profile.depth),
        "reliability": (
            "best_effort" if profile.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable"
        ),
        "durability": (
            "transient_local"
            if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
            else "volatile"
        ),
    }


def subscription_qos(offered: Sequence[QosDict]) -> QoSProfile:
    """A subscription QoS that matches every offered profile and loses as little as it can:
    reliable only when every publisher is, transient-local only when every publisher is."""
    reliable = bool(offered) and all(q["reliability"] == "reliable" for q in offered)
    latched = bool(offered) and all(q["durability"] == "transient_local" for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=100,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class Recorder(Node):
    """The recorder node. ``defaults`` override the parameter defaults (for the command line)."""

    def __init__(self, **defaults: Any) -> None:
        super().__init__(NODE_NAME)
        self.config: RecorderConfig = declare_config(self, RecorderConfig, **defaults)
        cfg = self.config
        self.finished = False
        self.writer = BagWriter(
            cfg.output, overwrite=cfg.overwrite, chunk_size=cfg.chunk_size_bytes,
            compression=cfg.compression,
        )
        self._wanted = {self.resolve_topic_name(t) for t in cfg.topics}
        self._subscribed: dict[str, str] = {}
        self._self_topics = {"/rosout", "/parameter_events"}
        self._odom_topic = self.resolve_topic_name(cfg.odom_topic)
        self._static_written = False
        self._graph_tf = False
        self.diagnostics = Diagnostics(self)
        self._log_time = ForwardTime()
        self._log_time_lock = threading.Lock()
        # (topic, type, CDR bytes, receive time ns); None asks the writer thread to stop.
        self._queue: queue.Queue[tuple[str, str, bytes, int] | None] = queue.Queue(
            cfg.write_queue_messages)
        self._writer_thread = threading.Thread(target=self._drain, name="recorder-writer",
                                               daemon=True)
        self._writer_thread.start()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._started = time.monotonic()
        self._poll_timer = self.create_timer(cfg.poll_period_s, self._poll, clock=self._steady)
        self._poll()
        what = "every topic" if cfg.all_topics else f"{len(self._wanted)} topics"
        self.get_logger().info(f"recording {what} to {cfg.output}")

    def _poll(self) -> None:
        cfg = self.config
        if cfg.duration_s > 0 and time.monotonic() - self._started >= cfg.duration_s:
            self.finished = True
            return
        graph = self.get_topic_names_and_types()
        # /tf of the graph's own (a robot's tf publishers): no /tf made from /odom.
        self._graph_tf = self._graph_tf or any(t == tf.TF_TOPIC for t, _ in graph)
        for topic, types in graph:
            if topic in self._subscribed or not types:
                continue
            if cfg.all_topics:
                if topic in self._self_topics:
                    continue
            elif topic not in self._wanted:
                continue
            self._subscribe(topic, types)
        self.diagnostics.set("topics", len(self._subscribed))
        self.diagnostics.set("messages", self.writer.message_count)

    def _subscribe(self, topic: str, types: Sequence[str]) -> None:
        type_name = types[0]
        if len(types) > 1:
            self.diagnostics.warn(f"{topic} has several types {list(types)}; recording "
                                  f"{type_name}")
        try:
            cls = message_class(type_name)
        except BagError as exc:
            self.diagnostics.warn(f"not recording {topic}: {exc}", key=topic)
            return
        infos = self.get_publishers_info_by_topic(topic)
        offered = [_qos_dict(i.qos_profile) for i in infos if i.topic_type == type_name]
        if not offered:
            return  # publishers gone or not yet matched; the next poll tries again
        self.writer.add_topic(topic, type_name, offered_qos=offered)

        def on_message(data: bytes, topic: str = topic, type_name: str = type_name) -> None:
            self._enqueue(topic, type_name, data)

        self.create_subscription(cls, topic, on_message, subscription_qos(offered), raw=True)
        self._subscribed[topic] = type_name
        self.get_logger().info(f"subscribed to {topic} [{type_name}]")

    def _enqueue(self, topic: str, type_name: str, data: bytes) -> None:
        """A received message, stamped with the receive time, for the writer thread."""
        # One lock over the log time and the queueing: the queue holds the messages in the
        # order of their log times, whatever thread a callback runs on.
        with self._log_time_lock:
            jumps = self._log_time.jumps
            stamp_ns = self._log_time(max(0, self.get_clock().now().nanoseconds))
            jumped, offset_ns = self._log_time.jumps != jumps, self._log_time.offset_ns
            try:
                self._queue.put_nowait((topic, type_name, data, stamp_ns))
                queued = True
            except queue.Full:
                queued = False
        if jumped:
            self.diagnostics.count("clock_jumps")
            self.get_logger().info(f"the clock went back: log times go on from "
                                   f"{stamp_ns * 1e-9:.3f} s (shifted {offset_ns * 1e-9:.3f} s)")
        if not queued:
            self.diagnostics.count("queue_full")
            self.diagnostics.warn(f"{topic}: writing falls behind; message dropped",
                                  key="queue_full")
            return
        self.diagnostics.tick(topic)

    def _drain(self) -> None:
        """The writer thread: write the queued messages in order until asked to stop."""
        while True:
            item = self._queue.get()
            if item is None:
                return
            self._write(*item)

    def _write(self, topic: str, type_name: str, data: bytes, stamp_ns: int) -> None:
        try:
            self.writer.write_raw(topic, type_name, data, stamp_ns)
            if topic == self._odom_topic and self.config.tf_from_odom and not self._graph_tf:
                self._write_tf(data, stamp_ns)
        except BagError:
            self.diagnostics.count("dropped_after_close")

    def _write_tf(self, odom_data: bytes, stamp_ns: int) -> None:
        """/tf from one recorded odometry message (and /tf_static before the first)."""
        cfg = self.config
        try:
            odom = deserialize_message(odom_data, Odometry)
            tf_data = tf.odometry_tf_cdr(odom, cfg.base_frame)
        except OdometryError:
            self.diagnostics.count("odom_not_a_pose")
            return
        except Exception:  # rclpy raises assorted errors for bad CDR
            self.diagnostics.count("odom_not_decoded")
            return
        if not self._static_written:
            msg_ns = stamp_to_ns(odom.header.stamp)
            mount = camera_mount_transform(cfg.camera_mount_xyz, cfg.camera_mount_rpy)
            robot = odom.child_frame_id or cfg.base_frame
            self.writer.add_topic(tf.STATIC_TF_TOPIC, tf.TF_TYPE,
                                  offered_qos=[tf.STATIC_TF_QOS_DICT])
            self.writer.write_raw(
                tf.STATIC_TF_TOPIC, tf.TF_TYPE,
                tf.tf_message_cdr([(robot, cfg.camera_frame, mount)], msg_ns), stamp_ns)
            self.writer.add_topic(tf.TF_TOPIC, tf.TF_TYPE, offered_qos=[tf.TF_QOS_DICT])
            self._static_written = True
        self.writer.write_raw(tf.TF_TOPIC, tf.TF_TYPE, tf_data, stamp_ns)

    def close(self) -> None:
        """Write what is queued, then finalise the recording (idempotent)."""
        if self._writer_thread.is_alive():
            self._queue.put(None)
            self._writer_thread.join()
        self.writer.close()
        text = (f"wrote {self.writer.message_count} messages on {len(self.writer.topics)} topics "
                f"to {self.config.output}")
        if self.context.ok():
            self.get_logger().info(text)
        else:  # after Ctrl-C the context is gone and /rosout with it
            print(f"[INFO] [{NODE_NAME}]: {text}", file=sys.stderr, flush=True)


def run_recorder(args: Sequence[str] | None = None, **defaults: Any) -> int:
    """Record until Ctrl-C, shutdown or ``duration_s``; the recording is finalised in every case.

    Returns 0, or 2 (one line on stderr) for a bad parameter or an output that cannot be made.
    """
    return run_node(lambda: Recorder(**defaults), args, name=NODE_NAME)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of the ``recorder`` executable."""
    return run_recorder(args)


if __name__ == "__main__":
    sys.exit(main())
