"""Write a simulated recording: a rosbag2 folder with /camera/points, /odom, /clock, and its
ground truth beside it (``DIR/ground_truth.json``).

Usage: ``chair-perception simulate --scene NAME [--seed K] [--frames N] [--rate HZ]
--output DIR [--designs train|heldout|all]``. The same arguments give the same messages, byte
for byte: the scene, the robot's path and every frame's noise follow from the seed.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from chair_perception.core.camera import CameraModel, warmup
from chair_perception.core.cloud_axes import OPTICAL, X_FORWARD, CloudAxes
from chair_perception.core.robot import RobotConfig
from chair_perception.core.scenes import DESIGN_SETS, SCENE_NAMES
from chair_perception.errors import ConfigError

#: Offered QoS recorded with each topic (what the camera_sim node offers).
SENSOR_QOS_DICT = {"history": "keep_last", "depth": 5, "reliability": "best_effort",
                   "durability": "volatile"}
ODOM_QOS_DICT = {"history": "keep_last", "depth": 50, "reliability": "best_effort",
                 "durability": "volatile"}
CLOCK_QOS_DICT = {"history": "keep_last", "depth": 10, "reliability": "reliable",
                  "durability": "volatile"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", required=True, choices=SCENE_NAMES, help="built-in scene")
    parser.add_argument("--seed", type=int, default=0, help="seed of scene, path and noise")
    parser.add_argument("--frames", type=int, default=60, help="camera frames to write")
    parser.add_argument("--rate", type=float, default=15.0, help="camera frame rate, Hz")
    parser.add_argument("--output", required=True, help="recording folder to create")
    parser.add_argument("--designs", default="all", choices=tuple(DESIGN_SETS),
                        help="chair designs the scene draws from")
    parser.add_argument("--odom-multiple", type=int, default=2,
                        help="odometry messages per frame (>= 2)")
    parser.add_argument("--width", type=int, default=176, help="image width, pixels")
    parser.add_argument("--height", type=int, default=144, help="image height, pixels")
    parser.add_argument("--hfov-deg", type=float, default=47.5,
                        help="horizontal field of view, degrees (default: the SR-3000's)")
    parser.add_argument("--vfov-deg", type=float, default=39.6,
                        help="vertical field of view, degrees")
    parser.add_argument("--speed", type=float, default=None, help="robot speed, m/s")
    parser.add_argument("--noise-scale", type=float, default=1.0,
                        help="range noise sigma as a multiple of the ToF model's (0: exact "
                             "ranges; default 1)")
    parser.add_argument("--ideal", action="store_true",
                        help="a camera without the ToF artefacts: no mixed (flying) pixels, "
                             "outliers, dropouts, range wiggle or vignetting (a game engine's "
                             "depth camera); combine with --noise-scale")
    parser.add_argument("--mount-xyz", type=float, nargs=3, default=None,
                        metavar=("X", "Y", "Z"),
                        help="camera position in base_link, m (default 0 0 1.1)")
    parser.add_argument("--mount-rpy", type=float, nargs=3, default=None,
                        metavar=("ROLL", "PITCH", "YAW"),
                        help="camera body rotation in base_link, rad; pitch > 0 looks down "
                             "(default 0 0.2618 0); written on /tf_static")
    parser.add_argument("--cloud-axes", choices=("optical", "x-forward"), default="optical",
                        help="optical (default): clouds in camera_optical_frame (z forward, x "
                             "right, y down), as the topic contract has them; x-forward: in "
                             "camera_link (x forward, y left, z up), as Gazebo's depth camera "
                             "publishes them, /tf_static naming camera_link")
    parser.add_argument("--unorganised", action="store_true",
                        help="clouds of the valid points only, height 1, as a RealSense "
                             "driver publishes them by default (organised H x W by default)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing recording at --output")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def write_recording(
    output: str | Path,
    *,
    scene: str,
    seed: int,
    frames: int,
    rate_hz: float,
    designs: str = "all",
    odom_multiple: int = 2,
    camera: CameraModel | None = None,
    robot: RobotConfig | None = None,
    overwrite: bool = False,
    progress: bool = False,
    mount_xyz: tuple[float, ...] | None = None,
    mount_rpy: tuple[float, ...] | None = None,
    cloud_axes: str = "optical",
    organised: bool = True,
) -> dict[str, int]:
    """Simulate ``frames`` frames and write the recording and its ground truth
    (``cloud_axes``: ``optical`` or ``x-forward``, see ``--cloud-axes``; ``organised`` false:
    clouds of the valid points only, see ``--unorganised``).

    Returns the message count per topic. Raises ``ConfigError`` for bad settings and
    ``BagError`` when the folder cannot be written.
    """
    # Heavy imports here: rclpy messages.
    from chair_perception.nodes.camera_sim import CameraSimConfig, make_simulator

    if frames < 1:
        raise ConfigError(f"--frames is {frames}; allowed: >= 1")
    mount: dict[str, tuple[float, ...]] = {}
    if mount_xyz is not None:
        mount["camera_mount_xyz"] = tuple(float(v) for v in mount_xyz)
    if mount_rpy is not None:
        mount["camera_mount_rpy"] = tuple(float(v) for v in mount_rpy)
    cfg = CameraSimConfig(scene=scene, seed=seed, designs=designs, frame_rate_hz=rate_hz,
                          odom_rate_multiple=odom_multiple, **mount)
    camera = camera or CameraModel()
    robot = robot or RobotConfig()
    duration_s = frames / rate_hz + 1e-6
    sim = make_simulator(cfg, camera, robot, duration_s)
    if cloud_axes not in ("optical", "x-forward"):
        raise ConfigError(f"--cloud-axes is {cloud_axes!r}; allowed: optical, x-forward")
    axes = X_FORWARD if cloud_axes == "x-forward" else OPTICAL
    camera_frame = "camera_link" if cloud_axes == "x-forward" else cfg.camera_frame
    return write_simulator(sim, Path(output), frames=frames, overwrite=overwrite,
                           extra={"designs": designs}, progress=progress,
                           frame_ids=(camera_frame, cfg.odom_frame, cfg.base_frame),
                           cloud_axes=axes, organised=organised)


def write_simulator(
    sim: Any,
    out: Path,
    *,
    frames: int | None = None,
    overwrite: bool = False,
    extra: dict[str, Any] | None = None,
    progress: bool = False,
    frame_ids: tuple[str, str, str] = ("camera_optical_frame", "odom", "base_link"),
    cloud_axes: CloudAxes = OPTICAL,
    organised: bool = True,
) -> dict[str, int]:
    """Write the first ``frames`` frames of a :class:`Simulator` (all by default) as a
    recording — /clock, /odom and /camera/points with their offered QoS, the camera mount on
    /tf_static and the odometry as /tf (what rviz and Foxglove place the cloud with) — and
    its ``ground_truth.json``. ``frame_ids``: camera, odom and base frame names; the clouds
    are written in a camera frame of ``cloud_axes``, whose pose /tf_static gives, organised
    or of their valid points only.

    Returns the message count per topic.
    """
    from chair_perception.core.geometry import camera_mount_transform
    from chair_perception.io import tf_static as tf
    from chair_perception.io.bags import BagWriter, canonical_cdr
    from chair_perception.nodes.camera_sim import clock_message, cloud_message, odometry_message

    camera_frame, odom_frame, base_frame = frame_ids
    n_frames = sim.frame_count if frames is None else frames
    truth_path = out / "ground_truth.json"
    if overwrite and truth_path.is_file():
        truth_path.unlink()  # else the bag writer refuses a folder with other files
    warmup()
    truths = []
    counts = {"/clock": 0, "/odom": 0, "/camera/points": 0, tf.TF_TOPIC: 0,
              tf.STATIC_TF_TOPIC: 0}
    t0 = time.monotonic()
    clock_t, odom_t, cloud_t = ("rosgraph_msgs/msg/Clock", "nav_msgs/msg/Odometry",
                                "sensor_msgs/msg/PointCloud2")
    with BagWriter(out, overwrite=overwrite) as bag:
        bag.add_topic("/clock", clock_t, offered_qos=[CLOCK_QOS_DICT])
        bag.add_topic("/odom", odom_t, offered_qos=[ODOM_QOS_DICT])
        bag.add_topic("/camera/points", cloud_t, offered_qos=[SENSOR_QOS_DICT])
        bag.add_topic(tf.TF_TOPIC, tf.TF_TYPE, offered_qos=[tf.TF_QOS_DICT])
        bag.add_topic(tf.STATIC_TF_TOPIC, tf.TF_TYPE, offered_qos=[tf.STATIC_TF_QOS_DICT])
        mount = cloud_axes.cloud_pose(  # the pose of the clouds' own frame
            camera_mount_transform(sim.config.camera_mount_xyz, sim.config.camera_mount_rpy))
        for k in range(n_frames):
            for sample in sim.odometry_for_frame(k):
                ns = round(sample.stamp_s * 1e9)
                if counts[tf.STATIC_TF_TOPIC] == 0:
                    bag.write_raw(tf.STATIC_TF_TOPIC, tf.TF_TYPE,
                                  tf.tf_message_cdr([(base_frame, camera_frame, mount)], ns), ns)
                    counts[tf.STATIC_TF_TOPIC] += 1
                clock = clock_message(sample.stamp_s)
                bag.write_raw("/clock", clock_t, canonical_cdr(clock, clock_t), ns)
                odom = odometry_message(sample, odom_frame, base_frame)
                bag.write_raw("/odom", odom_t, canonical_cdr(odom, odom_t), ns)
                bag.write_raw(tf.TF_TOPIC, tf.TF_TYPE, tf.odometry_tf_cdr(odom), ns)
                counts["/clock"] += 1
                counts["/odom"] += 1
                counts[tf.TF_TOPIC] += 1
            frame = sim.frame(k)
            cloud = cloud_message(frame, camera_frame, cloud_axes, organised)
            bag.write_raw("/camera/points", cloud_t, canonical_cdr(cloud, cloud_t),
                          sim.frame_stamp_ns(k))
            counts["/camera/points"] += 1
            truths.append(frame.truth())
            if progress and (k + 1) % 10 == 0:
                print(f"  {k + 1}/{n_frames} frames", file=sys.stderr, flush=True)
    sim.save_ground_truth(truth_path, truths, extra=extra)
    if progress:
        print(f"wrote {out} ({n_frames} frames, {time.monotonic() - t0:.1f} s)", file=sys.stderr)
    return counts


def run(args: argparse.Namespace) -> int:
    if args.rate <= 0:
        raise ConfigError(f"--rate is {args.rate}; allowed: > 0")
    if not args.noise_scale >= 0.0 or args.noise_scale == float("inf"):
        raise ConfigError(f"--noise-scale is {args.noise_scale}; allowed: >= 0, finite")
    try:
        camera = CameraModel(width=args.width, height=args.height, hfov_deg=args.hfov_deg,
                             vfov_deg=args.vfov_deg).with_noise(args.noise_scale, args.ideal)
        robot = RobotConfig() if args.speed is None else replace(RobotConfig(),
                                                                 speed_mps=args.speed)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    write_recording(args.output, scene=args.scene, seed=args.seed, frames=args.frames,
                    rate_hz=args.rate, designs=args.designs, odom_multiple=args.odom_multiple,
                    camera=camera, robot=robot, overwrite=args.overwrite,
                    progress=not args.quiet, mount_xyz=args.mount_xyz,
                    mount_rpy=args.mount_rpy, cloud_axes=args.cloud_axes,
                    organised=not args.unorganised)
    return 0
