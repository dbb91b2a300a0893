"""Node ``voxel_preprocessor``: /camera/points + /odom in, /voxels and /voxels/markers out.

Registration, accumulation, quantisation and shape factors (DESIGN 2.1–2.3) are
:class:`chair_perception.core.preprocess.Preprocessor`; this file is plumbing. A cloud waits at
most ``odom_timeout_s`` (node clock) for odometry covering its stamp in a small bounded queue
(``max_pending_clouds``: the oldest beyond it are dropped, ``overrun``); when odometry covers
several at once (odometry slower than the camera) they are processed oldest first. The floor
in the first clouds is compared with the camera mount parameters
(:mod:`chair_perception.core.floor`): a mount more than 5 cm or 3 degrees off the floor's
height and tilt is warned about, with the floor's numbers. Drops are counted by reason in
``/diagnostics``: ``no_odometry``, ``stale``,
``bad_cloud``, ``bad_odometry``, ``overrun``, ``old_stamp``. A backward time jump on either
input (a looping bag) clears the odometry, the pending clouds and the accumulated voxels.

With ``depth_images`` the clouds are made from depth images (``camera/depth/image``,
sensor_msgs/Image ``16UC1`` or ``32FC1``, with ``camera/depth/camera_info``; a RealSense
driver's default output) as :mod:`chair_perception.io.depth_image` makes them from a
recording; an image before any camera_info is dropped (``no_camera_info``).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from nav_msgs.msg import Odometry
from numpy.typing import NDArray
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from chair_perception.core.cloud_axes import CloudAxes
from chair_perception.core.config import param
from chair_perception.core.floor import FloorFit, fit_floor, floor_disagrees, mount_from_floor
from chair_perception.core.odometry import OdometryBuffer
from chair_perception.core.preprocess import Preprocessor, PreprocessorConfig, warmup
from chair_perception.core.voxels import VoxelFrame
from chair_perception.errors import CloudFormatError
from chair_perception.io.depth_image import DepthClouds
from chair_perception.io.messages import (
    cube_list_marker,
    make_header,
    marker_array,
    serialize_with_points,
)
from chair_perception.io.pointcloud import make_cloud, read_xyz
from chair_perception.nodes.common import (
    DROPPED_STAMP_KEY,
    ODOM_QOS,
    OUTPUT_QOS,
    SENSOR_QOS,
    Diagnostics,
    StampGuard,
    declare_config,
    run_node,
    stamp_to_seconds,
    take_odometry,
    watch_config,
)

_ODOM_FIELDS = ("odom_buffer_s", "max_interpolation_gap_s", "max_extrapolation_s")
#: Clouds whose floor is compared with the configured camera mount at the start.
FLOOR_CLOUDS = 30


@dataclass(frozen=True)
class PreprocessorNodeConfig:
    """Plumbing parameters of the node (the algorithm's are PreprocessorConfig)."""

    depth_images: bool = param(
        False, "take depth images (sensor_msgs/Image on camera/depth/image, with "
        "camera/depth/camera_info) in place of PointCloud2 on camera/points",
        read_only=True,
    )


@dataclass
class _Pending:
    stamp_s: float
    stamp: TimeMsg
    points: NDArray[np.float32]
    arrival_s: float
    frame_id: str = ""


class VoxelPreprocessorNode(Node):
    """Thin wrapper around :class:`Preprocessor` (see the module docstring)."""

    def __init__(self, node_name: str = "voxel_preprocessor") -> None:
        super().__init__(node_name)
        self._config = declare_config(self, PreprocessorConfig)
        self._node_config = declare_config(self, PreprocessorNodeConfig)
        self._depth = DepthClouds()
        self._pre = Preprocessor(self._config)
        self._axes_reported: CloudAxes | None = None
        self._floor_rng = np.random.default_rng(0)
        self._floor_fits: list[FloorFit] = []
        self._floor_seen = 0
        self._floor_base_z = 0.0
        self._odom = self._make_odometry_buffer(self._config)
        self._pending: list[_Pending] = []
        self._cloud_guard = StampGuard()
        self._odom_guard = StampGuard()
        self._diag = Diagnostics(self)
        warmup(self._config.shape_factor_threads)
        self._voxel_pub = self.create_publisher(PointCloud2, "voxels", OUTPUT_QOS)
        self._marker_pub = self.create_publisher(MarkerArray, "voxels/markers", OUTPUT_QOS)
        if self._node_config.depth_images:
            self.create_subscription(Image, "camera/depth/image", self._on_depth, SENSOR_QOS)
            self.create_subscription(CameraInfo, "camera/depth/camera_info", self._on_info,
                                     SENSOR_QOS)
        else:
            self.create_subscription(PointCloud2, "camera/points", self._on_cloud, SENSOR_QOS)
        self.create_subscription(Odometry, "odom", self._on_odom, ODOM_QOS)
        self._diag.watch_inputs()
        self.create_timer(0.05, self._expire)
        watch_config(self, lambda: self._config, self._set_config)
        self.get_logger().info(
            f"voxel_preprocessor ready: K={self._config.accumulate_clouds}, voxel "
            f"{self._config.voxel_size_m} m, window {self._config.window_voxels}, "
            f"{self._config.normalization} normalisation"
        )

    # ------------------------------------------------------------------ configuration

    @staticmethod
    def _make_odometry_buffer(cfg: PreprocessorConfig) -> OdometryBuffer:
        return OdometryBuffer(
            cfg.odom_buffer_s, cfg.max_interpolation_gap_s, cfg.max_extrapolation_s
        )

    def _set_config(self, cfg: PreprocessorConfig) -> None:
        old = self._config
        self._config = cfg
        self._pre = Preprocessor(cfg)
        self._floor_fits, self._floor_seen = [], 0  # check the new mount
        if any(getattr(old, f) != getattr(cfg, f) for f in _ODOM_FIELDS):
            self._odom = self._make_odometry_buffer(cfg)
        changed = [f.name for f in dataclasses.fields(cfg) if getattr(old, f.name) !=
                   getattr(cfg, f.name)]
        self.get_logger().info(f"parameters changed ({', '.join(changed)}); voxels reset")

    # ------------------------------------------------------------------ callbacks

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _reset(self, why: str) -> None:
        self._odom.clear()
        self._pre.reset()
        self._pending.clear()
        self._diag.set(DROPPED_STAMP_KEY, -1)  # stamps start again
        self._diag.count("resets")
        self._diag.warn(f"{why}: odometry and accumulated voxels cleared", key="reset")

    def _on_odom(self, msg: Odometry) -> None:
        if take_odometry(msg, self._odom, self._odom_guard, self._diag, self._on_odom_jump,
                         old_key="old_stamp", drop_zero_stamp=True):
            self._drain()

    def _on_odom_jump(self) -> None:
        self._cloud_guard.reset()
        self._reset("odometry time jumped back")

    def _on_info(self, msg: CameraInfo) -> None:
        try:
            self._depth.add_info(msg)
        except CloudFormatError as exc:  # the last good intrinsics are kept
            self._diag.count("bad_camera_info")
            self._diag.warn(f"camera_info ignored: {exc}", key="bad_camera_info")

    def _on_depth(self, msg: Image) -> None:
        self._diag.tick("camera/depth/image")
        if self._depth.intrinsics is None:
            self._dropped("no_camera_info", msg.header.stamp)
            self._diag.warn("depth image before any camera_info dropped",
                            key="no_camera_info")
            return
        try:
            points = self._depth.points(msg)
        except CloudFormatError as exc:
            self._dropped("bad_cloud", msg.header.stamp)
            self._diag.warn(f"malformed depth image dropped: {exc}", key="bad_cloud")
            return
        self._take(points, msg.header)

    def _on_cloud(self, msg: PointCloud2) -> None:
        self._diag.tick("camera/points")
        try:
            points = read_xyz(msg)
        except CloudFormatError as exc:
            self._dropped("bad_cloud", msg.header.stamp)
            self._diag.warn(f"malformed cloud dropped: {exc}", key="bad_cloud")
            return
        self._take(points, msg.header)

    def _take(self, points: NDArray[np.float32], header: Header) -> None:
        """A cloud of ``header``'s stamp and frame: queued until odometry covers it."""
        cfg = self._config
        if header.frame_id and header.frame_id != cfg.camera_frame:
            self._diag.warn(
                f"cloud in frame '{header.frame_id}', expected '{cfg.camera_frame}'; "
                "using the configured camera mount", key="frame",
            )
        stamp_s = stamp_to_seconds(header.stamp)
        if stamp_s <= 0.0:
            # An unset stamp cannot be registered; it is not a backward time jump either.
            self._dropped("zero_stamp", header.stamp)
            self._diag.warn("cloud with a zero stamp dropped", key="zero_stamp")
            return
        check = self._cloud_guard.check(stamp_s)
        if check == "old":
            self._dropped("old_stamp", header.stamp)
            return
        if check == "jump":
            self._odom_guard.reset()
            self._reset("cloud time jumped back")
        if cfg.static_base:  # the robot stands still: the identity at every cloud's stamp
            self._odom.add(stamp_s, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        self._pending.append(_Pending(stamp_s, header.stamp, points, self._now_s(),
                                      header.frame_id))
        while len(self._pending) > cfg.max_pending_clouds:
            self._dropped("overrun", self._pending.pop(0).stamp)
        self._drain()

    def _expire(self) -> None:
        """Drop clouds that waited longer than ``odom_timeout_s`` for odometry."""
        now = self._now_s()
        keep = []
        for p in self._pending:
            if now - p.arrival_s > self._config.odom_timeout_s or now < p.arrival_s:
                self._dropped("no_odometry", p.stamp)
                self._diag.warn(
                    f"no odometry covering cloud stamp {p.stamp_s:.3f} s within "
                    f"{self._config.odom_timeout_s} s; cloud dropped", key="no_odometry",
                )
            else:
                keep.append(p)
        self._pending = keep
        age = self._odom.age_s(now)
        self._diag.set("odometry_age_s", "none" if age is None else f"{age:.3f}")
        self._diag.set("pending_clouds", len(self._pending))

    def _drain(self) -> None:
        """Process every cloud whose stamp odometry covers, oldest first (odometry slower
        than the camera covers several at once); drop those it never will."""
        ready: list[_Pending] = []
        waiting = []
        for p in self._pending:  # in stamp order: older stamps are refused
            status = self._odom.status(p.stamp_s)
            if status == "stale":
                self._dropped("stale", p.stamp)
                gap = self._odom.gap_s(p.stamp_s)
                why = ("before the oldest odometry kept" if gap is None else
                       f"in a {gap:.3f} s gap of the odometry, longer than "
                       f"max_interpolation_gap_s {self._config.max_interpolation_gap_s:g} s")
                self._diag.warn(f"odometry does not cover cloud stamp {p.stamp_s:.3f} s: "
                                f"{why}; cloud dropped", key="stale")
            elif status == "ok":
                ready.append(p)
            else:
                waiting.append(p)
        self._pending = waiting
        for p in ready:
            self._process(p)

    def _dropped(self, reason: str, stamp: TimeMsg) -> None:
        """Count a dropped cloud and say at once which (``dropped_cloud_stamp_ns``): a
        replay holding the next cloud for this one's answer learns it will get none."""
        self._diag.count(reason)
        self._diag.set(DROPPED_STAMP_KEY, stamp.sec * 1_000_000_000 + stamp.nanosec)
        self._diag.publish_soon()

    # ------------------------------------------------------------------ processing

    def _process(self, item: _Pending) -> None:
        pose = self._odom.pose_at(item.stamp_s)
        if pose is None:  # not reachable after status() == "ok"; never a made-up pose
            self._dropped("no_odometry", item.stamp)
            return
        t0 = time.perf_counter()
        try:
            frame = self._pre.process(item.points, pose, item.stamp_s, item.frame_id)
        except (CloudFormatError, ValueError) as exc:
            self._dropped("bad_cloud", item.stamp)
            self._diag.warn(f"cloud could not be processed: {exc}", key="bad_cloud")
            return
        self._report_axes()
        self._check_floor(float(pose[2, 3]))
        self._publish(frame, item.stamp)
        self._diag.timing(1e3 * (time.perf_counter() - t0))
        for stage, ms in self._pre.last_timings_ms.items():
            self._diag.set(f"{stage}_ms", f"{ms:.2f}")
        self._diag.set("voxels", len(frame))
        self._diag.count("processed")

    def _check_floor(self, base_height_m: float) -> None:
        """Over the first FLOOR_CLOUDS clouds (the preprocessor's last one, in the optical
        convention), compare the floor they show with the configured mount; say once (log
        and ``/diagnostics``) what it says of it."""
        if self._floor_seen >= FLOOR_CLOUDS:
            return
        cfg = self._config
        if self._floor_seen == 0:
            self._floor_base_z = base_height_m  # the first pose's, as detect reads it
        self._floor_seen += 1
        try:
            fit = fit_floor(self._pre.last_optical, cfg.T_base_optical, self._floor_rng)
        except (ValueError, np.linalg.LinAlgError):
            fit = None
        if fit is not None:
            self._floor_fits.append(fit)
        if self._floor_seen < FLOOR_CLOUDS:
            return
        floor = mount_from_floor(self._floor_fits, cfg.camera_mount_xyz, cfg.camera_mount_rpy,
                                 base_height_m=self._floor_base_z)
        if floor is None:
            self._diag.set("camera_mount_check", f"floor not seen in {FLOOR_CLOUDS} clouds")
        elif floor_disagrees(floor):
            xyz, rpy = cfg.camera_mount_xyz, cfg.camera_mount_rpy
            self._diag.warn(
                f"{floor.describe()}, but camera_mount_xyz / camera_mount_rpy say "
                f"{xyz[2]:.3f} m high, pitch {math.degrees(rpy[1]):.1f} deg, roll "
                f"{math.degrees(rpy[0]):.1f} deg: check the camera mount (the floor gives "
                f"camera_mount_xyz [{', '.join(f'{v:.3f}' for v in floor.xyz)}], "
                f"camera_mount_rpy [{', '.join(f'{v:.4f}' for v in floor.rpy)}])",
                key="camera_mount")
            self._diag.set("camera_mount_check", "the floor disagrees")
        else:
            self._diag.set("camera_mount_check", f"the floor agrees ({floor.describe()})")

    def _report_axes(self) -> None:
        """Say once which axes the clouds' frame was found to have (``cloud_axes``)."""
        axes = self._pre.axes
        if axes is None:  # the clouds so far cannot tell (too few rays, unorganised)
            self._diag.set("cloud_axes", "not read from the clouds (taken as optical)")
            self._axes_reported = None
            return
        if axes == self._axes_reported:
            return
        self._axes_reported = axes
        self._diag.set("cloud_axes", "optical" if axes.is_optical else axes.describe())
        if not axes.is_optical:
            self.get_logger().info(
                f"clouds in a frame of axes {axes.describe()} (not optical, as the topic "
                "contract has them): turned into the optical convention; the camera mount is "
                "the optical frame's pose")

    def _publish(self, frame: VoxelFrame, stamp: TimeMsg) -> None:
        cfg = self._config
        self._voxel_pub.publish(frame_to_cloud(frame, make_header(cfg.odom_frame, stamp)))
        if cfg.publish_markers and self._marker_pub.get_subscription_count() > 0:
            # Serialized from numpy: tens of thousands of voxels as Point objects would cost
            # the node a quarter of a second a frame whenever rviz or a recorder listens.
            empty = cube_list_marker("voxels", 0, np.zeros((0, 3)), frame.voxel_size_m,
                                     np.zeros((0, 4)), cfg.odom_frame, stamp)
            self._marker_pub.publish(serialize_with_points(
                marker_array([empty], delete_all=True), frame.centers_m, frame.shape_factors))


def frame_to_cloud(frame: VoxelFrame, header: Header) -> PointCloud2:
    """The ``/voxels`` message of a frame: one point a voxel, float32 x y z (centre, odom),
    count, linear, planar, spherical (see ``part_filter.cloud_to_frame`` for the way back)."""
    centres = frame.centers_m
    sf = frame.shape_factors
    return make_cloud({
        "x": centres[:, 0], "y": centres[:, 1], "z": centres[:, 2],
        "count": frame.counts,
        "linear": sf[:, 0], "planar": sf[:, 1], "spherical": sf[:, 2],
    }, header)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``voxel_preprocessor``; returns the exit code."""
    return run_node(VoxelPreprocessorNode, args)


if __name__ == "__main__":
    sys.exit(main())
