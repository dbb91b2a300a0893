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

from chair_perception.core.camera import CameraModel, warmup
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


class _CanonicalCdr:
    """CDR bytes with zeroed alignment padding, so that equal messages give equal bytes.

    rclpy's serializer leaves the padding between fields as whatever the buffer held; a
    round trip through rosbags' CDR codec (same wire format) writes zeros there instead.
    """

    def __init__(self) -> None:
        from rosbags.typesys import Stores, get_typestore

        self._store = get_typestore(Stores.ROS2_JAZZY)

    def __call__(self, msg: object, type_name: str) -> bytes:
        from rclpy.serialization import serialize_message

        raw = serialize_message(msg)
        data = self._store.serialize_cdr(self._store.deserialize_cdr(raw, type_name), type_name)
        return bytes(data)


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
    parser.add_argument("--speed", type=float, default=None, help="robot speed, m/s")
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
) -> dict[str, int]:
    """Simulate ``frames`` frames and write the recording and its ground truth.

    Returns the message count per topic. Raises ``ConfigError`` for bad settings and
    ``BagError`` when the folder cannot be written.
    """
    # Heavy imports here: rclpy messages and the bag writer.
    from chair_perception.io.bags import BagWriter
    from chair_perception.nodes.camera_sim import (
        CameraSimConfig,
        clock_message,
        cloud_message,
        make_simulator,
        odometry_message,
    )

    if frames < 1:
        raise ConfigError(f"--frames is {frames}; allowed: >= 1")
    cfg = CameraSimConfig(scene=scene, seed=seed, designs=designs, frame_rate_hz=rate_hz,
                          odom_rate_multiple=odom_multiple)
    camera = camera or CameraModel()
    robot = robot or RobotConfig()
    duration_s = frames / rate_hz + 1e-6
    sim = make_simulator(cfg, camera, robot, duration_s)
    out = Path(output)
    truth_path = out / "ground_truth.json"
    if overwrite and truth_path.is_file():
        truth_path.unlink()  # else the bag writer refuses a folder with other files
    warmup()
    truths = []
    counts = {"/clock": 0, "/odom": 0, "/camera/points": 0}
    t0 = time.monotonic()
    cdr = _CanonicalCdr()
    clock_t, odom_t, cloud_t = ("rosgraph_msgs/msg/Clock", "nav_msgs/msg/Odometry",
                                "sensor_msgs/msg/PointCloud2")
    with BagWriter(out, overwrite=overwrite) as bag:
        bag.add_topic("/clock", clock_t, offered_qos=[CLOCK_QOS_DICT])
        bag.add_topic("/odom", odom_t, offered_qos=[ODOM_QOS_DICT])
        bag.add_topic("/camera/points", cloud_t, offered_qos=[SENSOR_QOS_DICT])
        for k in range(frames):
            for sample in sim.odometry_for_frame(k):
                ns = round(sample.stamp_s * 1e9)
                bag.write_raw("/clock", clock_t, cdr(clock_message(sample.stamp_s), clock_t), ns)
                odom = odometry_message(sample, cfg.odom_frame, cfg.base_frame)
                bag.write_raw("/odom", odom_t, cdr(odom, odom_t), ns)
                counts["/clock"] += 1
                counts["/odom"] += 1
            frame = sim.frame(k)
            cloud = cloud_message(frame, cfg.camera_frame)
            bag.write_raw("/camera/points", cloud_t, cdr(cloud, cloud_t),
                          sim.frame_stamp_ns(k))
            counts["/camera/points"] += 1
            truths.append(frame.truth())
            if progress and (k + 1) % 10 == 0:
                print(f"  {k + 1}/{frames} frames", file=sys.stderr, flush=True)
    sim.save_ground_truth(truth_path, truths, extra={"designs": designs})
    if progress:
        print(f"wrote {out} ({frames} frames, {time.monotonic() - t0:.1f} s)", file=sys.stderr)
    return counts


def run(args: argparse.Namespace) -> int:
    if args.rate <= 0:
        raise ConfigError(f"--rate is {args.rate}; allowed: > 0")
    try:
        camera = CameraModel(width=args.width, height=args.height)
        robot = RobotConfig() if args.speed is None else replace(RobotConfig(),
                                                                 speed_mps=args.speed)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    write_recording(args.output, scene=args.scene, seed=args.seed, frames=args.frames,
                    rate_hz=args.rate, designs=args.designs, odom_multiple=args.odom_multiple,
                    camera=camera, robot=robot, overwrite=args.overwrite,
                    progress=not args.quiet)
    return 0
