"""Node ``structure_verifier``: /parts/<type> (+ /odom) in, /chairs and /chairs/markers out.

Structure verification (second paper, DESIGN 2.7) is
:class:`chair_perception.core.verification.StructureVerifier`, the memory of chairs
:class:`chair_perception.core.chair_map.ChairMap`; this file is plumbing.

Synchronisation (:class:`chair_perception.core.part_sync.PartSync`): the part filters publish
the same stamp for the same voxel frame. Part tables are collected per stamp; a stamp is
processed as soon as every configured part type has arrived. A filter that falls behind skips
frames, each filter its own: a type that has published a later stamp will not come for this
one, and the stamp takes that type's table nearest in time within ``hold_parts_s`` (counted
as ``held_parts``). When some type is missing otherwise, the stamp is processed once a newer
stamp has been seen and ``sync_timeout_s`` has passed since its first table (then with the
types that came; counted as ``incomplete``). Stamps are processed in order; an incomplete
stamp overtaken by a complete newer one is dropped (``superseded``).

Outputs, with the input stamp, in ``frame_id`` (odom):

- ``/chairs`` (PoseArray): one pose a chair (seat centre, heading as a yaw quaternion). With
  ``publish_map`` (the default) these are all chairs the chair map knows (also those out of
  view); without it only the chairs verified at this stamp.
- ``/chairs/markers`` (MarkerArray, built only while something subscribes): DELETEALL, then
  per map chair (namespace ``chair_<id>``): legs red, seat green, back blue boxes, other
  parts grey, and a text with the id and the score (faded when the chair is out of view).

Each chair is printed when the map first reports it, with the vote of its latest
verification and the map's evidence. ``/odom`` gives the camera pose for the
map's in-view test (mount and field of view are parameters) and the verifier's seat cells the
camera cannot see (``seat_hidden_weight``); ``/voxels`` (the preprocessor's
voxel centres, same stamps as the part tables) the occupied space for the verifier's voxel
checks (a seat to sit on, room above it, open space under the back) and the map's occlusion
test (a chair hidden behind a table does not lose evidence). A stamp whose tables are all in
waits for its own voxels (a frame's last table can be taken before its larger voxel message)
until they or a later frame's arrive, or ``sync_timeout_s`` after its first table; a stamp
whose voxels did not arrive then is checked against the newest earlier ones within
``hold_voxels_s`` (``held_voxels``);
with none (``no_voxels``) it verifies no chair, as the voxel checks are what keep tables and
stools out — unless no ``/voxels`` ever arrived (a graph without the preprocessor's stream:
the parts alone are verified). A backward time jump (a looping bag) clears the map, the
pending tables, the odometry and the old run's voxels (the new run's, which can come before
its first table, are kept).

Odometry is taken on a thread of its own (its own callback group, ``executor_threads = 2``):
a verification takes tens of milliseconds, and rclpy takes one message a subscription each
time it waits, so behind it a 30 Hz ``/odom`` fell behind, overflowed its queue, and a stamp
found no odometry covering it — its in-view test and line of sight skipped. The two threads
are :class:`~chair_perception.nodes.common.ThreadedExecutor`'s: on rclpy's own
``MultiThreadedExecutor`` the node's test took as few as 0–29 of the 50 odometry messages
sent while a stamp was verified for a second (it hands a waiting callback to its threads
again each time it wakes: a busy loop that holds the interpreter).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from numpy.typing import NDArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from chair_perception.core.chair_map import ChairMap, ChairMapConfig, verify_stamp
from chair_perception.core.config import param, validate
from chair_perception.core.odometry import OdometryBuffer
from chair_perception.core.part_sync import PartSync, SyncedStamp, VoxelFrames
from chair_perception.core.parts import PartEstimates
from chair_perception.core.verification import (
    Chair,
    StructureVerifier,
    VerifierConfig,
    load_shape_model,
    warmup,
)
from chair_perception.errors import CloudFormatError, ConfigError, ModelError
from chair_perception.io.messages import (
    box_marker,
    marker_array,
    pose_array,
    text_marker,
)
from chair_perception.io.pointcloud import read_finite_table, read_table
from chair_perception.nodes.common import (
    ODOM_QOS,
    OUTPUT_QOS,
    Diagnostics,
    StampGuard,
    declare_config,
    ns_to_stamp,
    run_node,
    stamp_to_ns,
    stamp_to_seconds,
    take_odometry,
    watch_config,
)

#: Columns of a /parts/<type> table.
PART_FIELDS = ("x", "y", "z", "size_x", "size_y", "size_z", "yaw", "probability",
               "std_x", "std_y", "std_z")
#: Marker colours (r, g, b) by part type.
PART_COLOURS = {"leg": (1.0, 0.1, 0.1), "seat": (0.1, 0.9, 0.1), "back": (0.2, 0.3, 1.0)}
_OTHER_COLOUR = (0.7, 0.7, 0.7)
#: After a parts stamp jumped back (by more than StampGuard's 1 s) to t, the waiting voxel
#: frames stamped up to t + this are the new run's and kept (its first /voxels can come
#: before its first table; the old run's waiting frames are later).
JUMP_KEEP_NS = 500_000_000


@dataclass(frozen=True)
class VerifierNodeConfig:
    """Plumbing parameters of the node (the algorithm's are VerifierConfig, ChairMapConfig)."""

    sync_timeout_s: float = param(
        0.5, "a stamp missing a part type is processed without it this long after its first "
        "table, once a newer stamp arrived; a stamp whose tables are in waits at most this "
        "long for its own /voxels (s)", low=0.0, high=10.0,
    )
    hold_parts_s: float = param(
        0.5, "a part type whose filter skipped a stamp (it published a later one) is taken "
        "from its table nearest in time within this many seconds (0: processed without it)",
        low=0.0, high=10.0,
    )
    hold_voxels_s: float = param(
        0.5, "a stamp whose /voxels did not arrive (within sync_timeout_s) is checked "
        "against the newest voxels "
        "received before it, at most this many seconds older (the odom-frame voxels of a "
        "frame before); with none, the voxel checks that keep tables and stools out cannot "
        "run and the stamp verifies no chair, unless no /voxels ever arrived (0: only its "
        "own voxels)",
        low=0.0, high=10.0,
    )
    publish_map: bool = param(
        True, "/chairs carries every chair of the map (true) or only the chairs verified at "
        "this stamp (false)"
    )
    odom_buffer_s: float = param(5.0, "odometry kept for the in-view test (s)", low=0.1,
                                 high=60.0)
    max_interpolation_gap_s: float = param(
        0.2, "odometry samples further apart do not cover the stamps between (s)",
        low=0.001, high=10.0,
    )
    max_extrapolation_s: float = param(
        0.02, "a stamp this much after the newest odometry is still covered (s)",
        low=0.0, high=0.2,
    )
    frame_id: str = param("odom", "frame of the parts and of the outputs")
    static_base: bool = param(
        False, "no /odom: the robot stands still at the odom origin (a camera on a desk or a "
        "tripod); every input stamp gets the identity pose"
    )
    max_pending_stamps: int = param(
        20, "stamps waiting for their part tables; more drop the oldest", low=1, high=1000
    )

    def __post_init__(self) -> None:
        validate(self)


def parts_from_table(part_type: str, stamp_s: float, columns: dict[str, Any]) -> PartEstimates:
    """A /parts/<type> table (columns of :data:`PART_FIELDS`, float64 (K,)) as estimates."""
    def col(*names: str) -> np.ndarray:
        return np.stack([np.asarray(columns[n], dtype=np.float64) for n in names], axis=1)

    return PartEstimates(
        part_type=part_type,
        stamp_s=stamp_s,
        centers_m=col("x", "y", "z"),
        sizes_m=col("size_x", "size_y", "size_z"),
        yaws_rad=np.asarray(columns["yaw"], dtype=np.float64),
        probabilities=np.asarray(columns["probability"], dtype=np.float64),
        position_std_m=col("std_x", "std_y", "std_z"),
        count_probabilities=np.zeros(0),
    )


def read_voxel_centres(msg: PointCloud2) -> NDArray[np.float64]:
    """The occupied voxel centres (V, 3) of a ``/voxels`` message; a voxel with a non-finite
    coordinate is dropped. Raises ``CloudFormatError`` for a malformed message."""
    cols = read_finite_table(msg, ("x", "y", "z"))
    return np.stack([cols["x"], cols["y"], cols["z"]], axis=1)


class StructureVerifierNode(Node):
    """Thin wrapper around :class:`StructureVerifier` + :class:`ChairMap` (module docstring)."""

    #: Odometry on one thread, everything else on the other (see :func:`node_executor`).
    executor_threads = 2

    def __init__(self, node_name: str = "structure_verifier") -> None:
        super().__init__(node_name)
        self._vcfg = declare_config(self, VerifierConfig)
        warmup()
        self._mcfg = declare_config(self, ChairMapConfig)
        self._ncfg = declare_config(self, VerifierNodeConfig)
        try:
            model = load_shape_model(self._vcfg)
        except ModelError as exc:
            raise ConfigError(f"parameter 'shape_model_path': {exc}") from exc
        self._verifier = StructureVerifier(self._vcfg, model)
        self._map = ChairMap(self._mcfg)
        self._odom = self._make_odometry()
        # The odometry buffer and its stamp guard are shared with the odometry thread.
        self._odom_lock = threading.Lock()
        self._diag = Diagnostics(self)
        self._sync = self._make_sync()
        self._part_guards = {t: StampGuard() for t in self._vcfg.part_types}
        self._odom_guard = StampGuard()
        self._reported: set[int] = set()
        self._chairs_pub = self.create_publisher(PoseArray, "chairs", OUTPUT_QOS)
        self._marker_pub = self.create_publisher(MarkerArray, "chairs/markers", OUTPUT_QOS)
        for t in self._vcfg.part_types:
            self.create_subscription(
                PointCloud2, f"parts/{t}", lambda msg, t=t: self._on_parts(t, msg), OUTPUT_QOS
            )
        self.create_subscription(Odometry, "odom", self._on_odom, ODOM_QOS,
                                 callback_group=MutuallyExclusiveCallbackGroup())
        self._voxels = VoxelFrames(self._ncfg.hold_voxels_s, self._ncfg.max_pending_stamps)
        self._voxel_wait: list[SyncedStamp] = []  # complete stamps waiting for their voxels
        # /voxels: the verifier's voxel checks and the map's occlusion test.
        self.create_subscription(PointCloud2, "voxels", self._on_voxels, OUTPUT_QOS)
        self._diag.watch_inputs()
        self.create_timer(0.05, self._flush)
        watch_config(self, lambda: self._vcfg, self._set_verifier_config)
        watch_config(self, lambda: self._mcfg, self._set_map_config)
        self.get_logger().info(
            f"structure_verifier ready: parts {', '.join(self._vcfg.part_types)}, threshold "
            f"{self._vcfg.vote_threshold}, required {', '.join(self._vcfg.required_part_types)}"
        )

    # ------------------------------------------------------------------ configuration

    def _make_odometry(self) -> OdometryBuffer:
        c = self._ncfg
        return OdometryBuffer(c.odom_buffer_s, c.max_interpolation_gap_s, c.max_extrapolation_s)

    def _make_sync(self) -> PartSync:
        c = self._ncfg
        return PartSync(self._vcfg.part_types, sync_timeout_s=c.sync_timeout_s,
                        hold_parts_s=c.hold_parts_s, max_pending=c.max_pending_stamps)

    def _set_verifier_config(self, cfg: VerifierConfig) -> None:
        self._verifier.set_config(cfg)
        self._vcfg = cfg

    def _set_map_config(self, cfg: ChairMapConfig) -> None:
        self._map.set_config(cfg)
        self._mcfg = cfg

    # ------------------------------------------------------------------ callbacks

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _reset(self, why: str, keep_voxels_until_ns: int | None = None) -> None:
        self._map.reset()
        self._sync.reset()
        self._voxels.clear(keep_voxels_until_ns)
        self._voxel_wait = []
        with self._odom_lock:
            self._odom.clear()
            self._odom_guard.reset()
        self._reported.clear()
        for g in self._part_guards.values():
            g.reset()
        self._diag.count("resets")
        self._diag.warn(f"{why}: chair map cleared", key="reset")

    def _on_odom(self, msg: Odometry) -> None:
        with self._odom_lock:
            take_odometry(msg, self._odom, self._odom_guard, self._diag, self._odom.clear,
                          old_key="old_odometry")

    def _on_voxels(self, msg: PointCloud2) -> None:
        self._diag.tick("voxels")
        try:
            centres = read_voxel_centres(msg)
        except (CloudFormatError, ValueError) as exc:
            self._diag.count("bad_voxels")
            self._diag.warn(f"malformed voxels dropped: {exc}", key="bad_voxels")
            return
        self._voxels.add(stamp_to_ns(msg.header.stamp), centres)
        if self._voxel_wait:
            self._flush()

    def _on_parts(self, part_type: str, msg: PointCloud2) -> None:
        self._diag.tick(f"parts/{part_type}")
        stamp_s = stamp_to_seconds(msg.header.stamp)
        # Read first: a malformed table must not move the stamp guard (or clear the map).
        try:
            est = parts_from_table(part_type, stamp_s, read_table(msg, PART_FIELDS))
        except (CloudFormatError, ValueError) as exc:
            self._diag.count("bad_parts")
            self._diag.warn(f"malformed parts/{part_type} dropped: {exc}", key="bad_parts")
            return
        check = self._part_guards[part_type].check(stamp_s)
        if check == "old":
            self._diag.count("old_stamp")
            return
        key = stamp_to_ns(msg.header.stamp)
        if check == "jump":
            # The new run's voxels that came before this table are kept (the old run's are
            # all more than the jump later).
            self._reset(f"parts/{part_type} time jumped back",
                        keep_voxels_until_ns=key + JUMP_KEEP_NS)
            self._part_guards[part_type].check(stamp_s)
        for event in self._sync.add(part_type, key, stamp_s, est, self._now_s()):
            self._diag.count("late_parts" if event == "late" else event)
        self._flush()

    def _flush(self) -> None:
        """Process the stamps that are ready, in order (see the module docstring)."""
        now = self._now_s()
        with self._odom_lock:
            age = self._odom.age_s(now)
        self._diag.set("odometry_age_s", "none" if age is None else f"{age:.3f}")
        ready, events = self._sync.ready(now)
        for event in events:
            self._diag.count(event)
        queue, self._voxel_wait = self._voxel_wait + ready, []
        for i, entry in enumerate(queue):
            if self._awaits_voxels(entry, now):
                self._voxel_wait = queue[i:]  # in order: the later ones wait behind it
                break
            if entry.held:
                self._diag.count("held_parts")
            if entry.missing:
                self._diag.count("incomplete")
                self._diag.warn(f"no {', '.join(entry.missing)} parts at {entry.stamp_s:.3f} s; "
                                "verified without them", key="incomplete")
            self._process(entry)

    def _awaits_voxels(self, entry: SyncedStamp, now: float) -> bool:
        """True while the stamp's own /voxels may still come, within ``sync_timeout_s`` of
        its first table."""
        if not self._voxels.seen or self._voxels.arrived(entry.key_ns):
            return False
        waited = now - entry.first_seen_s
        return 0.0 <= waited <= self._ncfg.sync_timeout_s

    # ------------------------------------------------------------------ processing

    def _process(self, entry: SyncedStamp) -> None:
        t0 = time.perf_counter()
        key = entry.key_ns
        occupied, which = self._voxels.take(key)
        if which != "own":
            self._diag.count("held_voxels" if which == "held" else "no_voxels")
        if self._ncfg.static_base:
            pose: NDArray[np.float64] | None = np.eye(4)
        else:
            with self._odom_lock:
                pose = self._odom.pose_at(entry.stamp_s)
        verified, chairs = verify_stamp(self._verifier, self._map, entry.parts, entry.stamp_s,
                                        pose, occupied, voxels_expected=self._voxels.seen)
        if pose is None:
            self._diag.warn("no odometry at the parts' stamp; in-view test skipped, a far "
                            "verification counts as a near one (confirm_range_m)",
                            key="no_odometry")
            self._diag.count("no_odometry")
        self._publish(verified, chairs, ns_to_stamp(key))
        self._diag.timing(1e3 * (time.perf_counter() - t0))
        self._diag.count("processed")
        self._diag.set("chairs_known", len(chairs))
        self._diag.set("chairs_in_view", sum(1 for c in chairs if c.in_view))
        self._diag.set("chairs_verified", len(verified))
        self._diag.set("max_vote", f"{max((c.score for c in verified), default=0.0):.2f}")
        new = [c for c in chairs if c.track_id not in self._reported]
        if new:
            votes = {t.track_id: t.vote_score for t in self._map.tracks}  # latest verification
            for c in new:
                self._reported.add(c.track_id)
                x, y, z = (float(v) for v in c.position_m)
                print(f"chair {c.track_id} verified at ({x:.2f}, {y:.2f}, {z:.2f}) "
                      f"yaw={math.degrees(c.yaw_rad):.0f}deg vote={votes[c.track_id]:.2f} "
                      f"evidence={c.score:.2f} parts={len(c.parts)}", flush=True)
        self._reported &= {c.track_id for c in chairs}

    def _publish(self, verified: list[Chair], chairs: list[Chair], stamp: TimeMsg) -> None:
        frame = self._ncfg.frame_id
        shown = chairs if self._ncfg.publish_map else verified
        pos = np.array([c.position_m for c in shown]).reshape(-1, 3)
        yaws = np.array([c.yaw_rad for c in shown], dtype=np.float64)
        self._chairs_pub.publish(pose_array(pos, yaws, frame, stamp))
        if self._marker_pub.get_subscription_count() == 0:
            return  # markers are slow to build in Python; nobody is looking
        markers = []
        for c in chairs:
            ns = f"chair_{c.track_id}"
            alpha = 0.8 if c.in_view else 0.35
            for i, p in enumerate(c.parts):
                rgb = PART_COLOURS.get(p.part_type, _OTHER_COLOUR)
                markers.append(box_marker(ns, i, p.center_m, p.size_m, p.yaw_rad,
                                          (*rgb, alpha), frame, stamp))
            top = np.asarray(c.position_m, dtype=np.float64) + np.array([0.0, 0.0, 0.6])
            markers.append(text_marker(ns, 1000, top, f"chair {c.track_id}: {c.score:.1f}",
                                       0.12, (1.0, 1.0, 1.0, 0.9 if c.in_view else 0.5),
                                       frame, stamp))
        array = marker_array(markers, delete_all=True)
        # The DELETEALL leads, in the output frame and stamp (also when no chair is known).
        array.markers[0].header.frame_id = frame
        array.markers[0].header.stamp = stamp
        self._marker_pub.publish(array)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``structure_verifier``; returns the exit code."""
    return run_node(StructureVerifierNode, args)


if __name__ == "__main__":
    sys.exit(main())
