"""camera_sim: the simulated ToF camera on a robot, and the clock of the simulated world.

Publishes ``/camera/points`` (sensor_msgs/PointCloud2, organised H×W, float32 x, y, z,
intensity, NaN invalid, in ``camera_frame``; sensor-data QoS), ``/odom`` (nav_msgs/Odometry
``odom_frame`` → ``base_frame``, drifting, ``odom_rate_multiple`` × the frame rate), ``/clock``
(rosgraph_msgs/Clock, sim time from ``start_time_s``), ``/ground_truth/markers``
(visualization_msgs/MarkerArray: every object's part boxes in the odom frame, DELETEALL first)
and ``/diagnostics``.

The node is the clock source: it runs on a steady wall timer at odometry rate ×
``real_time_factor`` and never on sim time itself. Each tick publishes ``/clock`` and one
odometry sample; every ``odom_rate_multiple``-th tick also a cloud with the same stamp, so each
cloud stamp is covered by odometry. A run lasts ``duration_s`` (0: until the robot has stopped,
plus 2 s) and then starts again (sim time jumps back to ``start_time_s``, as a looping bag
does); ``frames`` > 0 stops after that many clouds (and exits with ``exit_on_end``).

Parameters: the fields of :class:`CameraSimConfig`, plus ``camera.*`` (:class:`CameraModel`)
and ``robot.*`` (:class:`RobotConfig`). Changing one while running restarts the run.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry
from rclpy._rclpy_pybind11 import RCLError
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from chair_perception.core.camera import CameraModel, warmup
from chair_perception.core.cloud_axes import OPTICAL, CloudAxes
from chair_perception.core.config import param, validate
from chair_perception.core.ground_truth import ObjectTruth
from chair_perception.core.robot import RobotConfig
from chair_perception.core.scenes import DESIGN_SETS, SCENE_NAMES
from chair_perception.core.simulation import OdomSample, SimConfig, SimFrame, Simulator
from chair_perception.io.messages import (
    box_marker,
    delete_all_marker,
    make_header,
    marker_array,
    pose_to_odometry,
    to_time,
)
from chair_perception.io.pointcloud import make_cloud
from chair_perception.nodes.common import (
    ODOM_QOS,
    OUTPUT_QOS,
    SENSOR_QOS,
    Diagnostics,
    declare_config,
    run_node,
    watch_config,
)

NODE_NAME = "camera_sim"

#: /clock: reliable, so both best-effort (rclpy's time source) and reliable subscribers match.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

#: Marker colours a part type (legs red, seat green, back blue, as the detector's markers).
PART_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "leg": (0.9, 0.1, 0.1, 0.5),
    "seat": (0.1, 0.8, 0.1, 0.5),
    "back": (0.1, 0.3, 0.9, 0.5),
    "arm": (0.9, 0.8, 0.1, 0.5),
    "plate": (0.6, 0.6, 0.6, 0.4),
}
OTHER_COLOUR = (0.5, 0.5, 0.5, 0.3)


@dataclass(frozen=True)
class CameraSimConfig:
    """Parameters of the camera_sim node (camera.* and robot.* are separate dataclasses)."""

    scene: str = param("cafeteria", "built-in scene", choices=SCENE_NAMES)
    seed: int = param(0, "seed of the scene, the path and the noise", low=0, high=2**31 - 1)
    designs: str = param("all", "chair designs the scene draws from",
                         choices=tuple(DESIGN_SETS))
    frame_rate_hz: float = param(15.0, "camera frames a second (sim time)", low=0.1, high=100.0)
    odom_rate_multiple: int = param(2, "odometry messages per camera frame", low=2, high=20)
    frames: int = param(0, "clouds to publish, then stop; 0 = forever (the run loops)",
                        low=0, high=100_000_000)
    duration_s: float = param(
        0.0, "length of one run in sim seconds; 0 = until the robot stops, plus 2 s",
        low=0.0, high=3600.0,
    )
    start_time_s: float = param(1.0, "sim time of the first frame, seconds", low=0.0, high=1e9)
    camera_mount_xyz: tuple[float, ...] = param(
        (0.0, 0.0, 1.1), "camera position in base_link, metres", length=3, low=-10.0, high=10.0
    )
    camera_mount_rpy: tuple[float, ...] = param(
        (0.0, 0.2618, 0.0), "camera roll, pitch (>0 down), yaw in base_link, radians",
        length=3, low=-math.pi, high=math.pi,
    )
    camera_frame: str = param("camera_optical_frame", "frame_id of /camera/points")
    odom_frame: str = param("odom", "frame_id of /odom and of the ground-truth markers")
    base_frame: str = param("base_link", "child_frame_id of /odom")
    publish_clock: bool = param(True, "publish /clock (sim time) for use_sim_time nodes")
    real_time_factor: float = param(1.0, "sim seconds per wall second", low=0.01, high=100.0)
    markers_period_s: float = param(0.5, "sim seconds between ground-truth marker arrays; "
                                    "0 = none", low=0.0, high=3600.0)
    exit_on_end: bool = param(True, "exit (code 0) after the last of 'frames'")

    def __post_init__(self) -> None:
        validate(self)


# --------------------------------------------------------------------------- messages


def cloud_message(frame: SimFrame, frame_id: str, axes: CloudAxes = OPTICAL,
                  organised: bool = True) -> PointCloud2:
    """Organised PointCloud2 (x, y, z, intensity float32; NaN invalid) of a simulated frame,
    in a frame of ``axes`` (optical, the topic contract's, by default); with ``organised``
    false, of the valid points only, height 1 (as a RealSense driver publishes by default)."""
    pts = frame.points_optical
    if not axes.is_optical:
        pts = (pts @ axes.R_cloud_optical.T).astype(np.float32)
    h, w = pts.shape[:2]
    fields = {"x": pts[..., 0], "y": pts[..., 1], "z": pts[..., 2],
              "intensity": frame.intensity}
    header = make_header(frame_id, frame.stamp_s)
    if organised:
        return make_cloud(fields, header, organised_shape=(h, w))
    valid = np.isfinite(pts).all(axis=-1)
    return make_cloud({k: np.asarray(v)[valid] for k, v in fields.items()}, header)


def odometry_message(sample: OdomSample, odom_frame: str, base_frame: str) -> Odometry:
    """nav_msgs/Odometry of one odometry sample (twist in base_link)."""
    cov = np.zeros(36)
    cov[[0, 7, 35]] = (1e-3, 1e-3, 1e-3)  # grows with distance in truth; order of magnitude
    cov[[14, 21, 28]] = 1e6  # z, roll, pitch: not measured by a planar robot
    twist = (sample.linear_mps, 0.0, 0.0, 0.0, 0.0, sample.angular_rps)
    return pose_to_odometry(sample.stamp_s, sample.position_m, sample.quaternion, odom_frame,
                            base_frame, twist, pose_covariance=cov)


def clock_message(stamp_s: float) -> ClockMsg:
    return ClockMsg(clock=to_time(stamp_s))


def truth_markers(objects: Sequence[ObjectTruth], T_odom_world: np.ndarray, frame_id: str,
                  stamp_s: float) -> MarkerArray:
    """Every object's part boxes moved into odom (DELETEALL first; ns "ground_truth",
    id = 100 × object id + part index)."""
    markers = [delete_all_marker(frame_id, stamp_s)]
    for obj in objects:
        moved = obj.transformed(T_odom_world)
        for i, part in enumerate(moved.parts):
            rgba = PART_COLOURS.get(part.part_type, OTHER_COLOUR) if obj.kind == "chair" else \
                OTHER_COLOUR
            markers.append(box_marker("ground_truth", 100 * obj.object_id + i, part.center_m,
                                      part.size_m, part.yaw_rad, rgba, frame_id, stamp_s))
    return marker_array(markers)


def make_simulator(cfg: CameraSimConfig, camera: CameraModel, robot: RobotConfig,
                   duration_s: float) -> Simulator:
    """The core simulator for the node's (and the tools') configuration."""
    sim_cfg = SimConfig(frame_rate_hz=cfg.frame_rate_hz,
                        odom_rate_multiple=cfg.odom_rate_multiple,
                        duration_s=duration_s, start_time_s=cfg.start_time_s,
                        camera_mount_xyz=cfg.camera_mount_xyz,
                        camera_mount_rpy=cfg.camera_mount_rpy)
    return Simulator.from_seed(cfg.scene, cfg.seed, designs=cfg.designs, camera=camera,
                               robot=robot, config=sim_cfg)


# --------------------------------------------------------------------------- node

#: Longest run simulated when ``duration_s`` is 0 (the run ends earlier, at the robot's stop).
MAX_AUTO_RUN_S = 120.0


class CameraSim(Node):
    """The simulator node (see the module docstring)."""

    def __init__(self, **defaults: Any) -> None:
        super().__init__(NODE_NAME)
        self.config = declare_config(self, CameraSimConfig, **defaults)
        self.camera = declare_config(self, CameraModel, prefix="camera.")
        self.robot = declare_config(self, RobotConfig, prefix="robot.")
        watch_config(self, lambda: self.config, self._set_config)
        watch_config(self, lambda: self.camera, self._set_camera, prefix="camera.")
        watch_config(self, lambda: self.robot, self._set_robot, prefix="robot.")
        self.diagnostics = Diagnostics(self)
        self._pub_cloud = self.create_publisher(PointCloud2, "camera/points", SENSOR_QOS)
        self._pub_odom = self.create_publisher(Odometry, "odom", ODOM_QOS)
        self._pub_clock = self.create_publisher(ClockMsg, "/clock", CLOCK_QOS)
        self._pub_markers = self.create_publisher(MarkerArray, "ground_truth/markers",
                                                  OUTPUT_QOS)
        t0 = time.monotonic()
        warmup()
        self.get_logger().info(f"ray caster ready in {time.monotonic() - t0:.1f} s")
        self.finished = False
        self._published = 0
        self._restart_needed = True
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(self._period_s(), self._tick, clock=self._steady)
        self._start()

    # ---------------------------------------------------------------- config
    def _period_s(self) -> float:
        c = self.config
        return 1.0 / (c.frame_rate_hz * c.odom_rate_multiple * c.real_time_factor)

    def _set_config(self, cfg: CameraSimConfig) -> None:
        self.config = cfg
        self._restart_needed = True

    def _set_camera(self, cam: CameraModel) -> None:
        self.camera = cam
        self._restart_needed = True

    def _set_robot(self, robot: RobotConfig) -> None:
        self.robot = robot
        self._restart_needed = True

    def _start(self) -> None:
        """(Re)build the simulator and start a run at its first odometry tick."""
        cfg = self.config
        auto = cfg.duration_s <= 0
        self.sim = make_simulator(cfg, self.camera, self.robot,
                                  MAX_AUTO_RUN_S if auto else cfg.duration_s)
        run_s = min(self.sim.path_end_s() + 2.0, MAX_AUTO_RUN_S) if auto else cfg.duration_s
        self._frames_per_run = max(1, math.floor(run_s * cfg.frame_rate_hz + 1e-9))
        self._tick_index = 0
        self._last_markers_s = -math.inf
        self._restart_needed = False
        self._timer.cancel()
        self._timer = self.create_timer(self._period_s(), self._tick, clock=self._steady)
        self.diagnostics.set("scene", cfg.scene)
        self.diagnostics.set("run_s", f"{run_s:.1f}")
        self.get_logger().info(
            f"scene {cfg.scene} (seed {cfg.seed}, designs {cfg.designs}): "
            f"{len(self.sim.objects)} objects, {self._frames_per_run} frames a run at "
            f"{cfg.frame_rate_hz:g} Hz, odometry at {self.sim.odom_rate_hz:g} Hz")

    # ---------------------------------------------------------------- tick
    def _tick(self) -> None:
        if self.finished or not self.context.ok():
            return  # done, or shutting down (SIGTERM): nothing may be published any more
        try:
            self._step()
        except RCLError:
            if self.context.ok():
                raise

    def _step(self) -> None:
        if self._restart_needed:
            self._start()
        cfg = self.config
        m = cfg.odom_rate_multiple
        j = self._tick_index
        if j >= self._frames_per_run * m:
            self.diagnostics.count("runs")
            self.get_logger().info("end of the run; starting again (sim time jumps back)")
            self._tick_index = j = 0
            self._last_markers_s = -math.inf
        sample = self.sim.odometry_sample(j)
        if cfg.publish_clock:
            self._pub_clock.publish(clock_message(sample.stamp_s))
        self._pub_odom.publish(odometry_message(sample, cfg.odom_frame, cfg.base_frame))
        self.diagnostics.tick("odom")
        if j % m == 0:
            self._publish_frame(j // m)
        self._tick_index = j + 1

    def _publish_frame(self, k: int) -> None:
        cfg = self.config
        t0 = time.perf_counter()
        frame = self.sim.frame(k)
        self._pub_cloud.publish(cloud_message(frame, cfg.camera_frame))
        self.diagnostics.timing(1e3 * (time.perf_counter() - t0))
        self.diagnostics.tick("camera/points")
        self.diagnostics.set("frame", k)
        self.diagnostics.set("sim_time_s", f"{frame.stamp_s:.3f}")
        self.diagnostics.set("in_view", ",".join(str(i) for i in frame.in_view) or "-")
        if cfg.markers_period_s > 0 and frame.stamp_s - self._last_markers_s >= \
                cfg.markers_period_s - 1e-9:
            self._last_markers_s = frame.stamp_s
            self._pub_markers.publish(truth_markers(self.sim.objects, frame.T_odom_world,
                                                    cfg.odom_frame, frame.stamp_s))
        self._published += 1
        if cfg.frames > 0 and self._published >= cfg.frames:
            self.get_logger().info(f"published {self._published} frames; done")
            self._timer.cancel()
            if cfg.exit_on_end:
                self.finished = True


def run_sim(args: Sequence[str] | None = None, **defaults: Any) -> int:
    """Run the node until ``frames`` are published (``exit_on_end``), Ctrl-C or shutdown.

    Returns the exit code: 0 at the end or on Ctrl-C, 2 for a bad parameter (one line).
    """
    # Linger a moment at the end so the last messages leave before the process goes.
    return run_node(lambda: CameraSim(**defaults), args, name=NODE_NAME, linger_s=0.3)


def main(args: Sequence[str] | None = None) -> int:
    return run_sim(args)


if __name__ == "__main__":
    sys.exit(main())
