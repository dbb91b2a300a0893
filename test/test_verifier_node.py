"""Graph test: the structure_verifier node as a real process on its own ROS domain."""

from __future__ import annotations

import math
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseArray  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from chair_perception.core.shape_model import ShapeModel  # noqa: E402
from chair_perception.io.messages import make_header  # noqa: E402
from chair_perception.io.pointcloud import make_cloud  # noqa: E402
from chair_perception.nodes.structure_verifier import PART_FIELDS  # noqa: E402

pytestmark = pytest.mark.graph
REPO = Path(__file__).resolve().parents[1]
SEAT = np.array([2.0, -1.0, 0.45])
YAW = 0.6


def chair_tables() -> dict[str, dict[str, np.ndarray]]:
    """Part tables of a chair at SEAT facing YAW, at the shape model's mean offsets."""
    model = ShapeModel.load(REPO / "config" / "models" / "shape_model.json")
    leg, back = model["leg"], model["back"]
    tables: dict[str, dict[str, np.ndarray]] = {}

    def table(centres: np.ndarray, size: tuple[float, float, float],
              yaw: float = YAW) -> dict[str, np.ndarray]:
        k = len(centres)
        cols = {"x": centres[:, 0], "y": centres[:, 1], "z": centres[:, 2]}
        cols |= {"size_x": np.full(k, size[0]), "size_y": np.full(k, size[1]),
                 "size_z": np.full(k, size[2]), "yaw": np.full(k, yaw),
                 "probability": np.full(k, 0.9)}
        cols |= {f"std_{a}": np.full(k, 0.02) for a in "xyz"}
        return {n: cols[n] for n in PART_FIELDS}

    angles = YAW + np.array([1, 3, 5, 7]) * math.pi / 4
    legs = np.stack([SEAT[0] + leg.radial_mean_m * np.cos(angles),
                     SEAT[1] + leg.radial_mean_m * np.sin(angles),
                     np.full(4, SEAT[2] + leg.dz_mean_m)], 1)
    b = SEAT + np.array([back.radial_mean_m * math.cos(YAW + math.pi),
                         back.radial_mean_m * math.sin(YAW + math.pi), back.dz_mean_m])
    tables["leg"] = table(legs, leg.size_m)
    tables["seat"] = table(SEAT[None, :], model["seat"].size_m)
    # The back box's own x is the plate's long side, across the heading.
    tables["back"] = table(b[None, :], back.size_m, YAW + math.pi / 2)
    return tables


def test_verifier_node_publishes_chairs_with_input_stamp() -> None:
    domain = random.Random().randint(100, 230)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "chair_perception.nodes.structure_verifier", "--ros-args",
         "--params-file", str(REPO / "config" / "structure_verifier.yaml")],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("verifier_test", context=ctx)
    try:
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {t: node.create_publisher(PointCloud2, f"parts/{t}", qos)
                for t in ("leg", "seat", "back")}
        got: list[PoseArray] = []
        markers: list[MarkerArray] = []
        node.create_subscription(PoseArray, "chairs", got.append, qos)
        node.create_subscription(MarkerArray, "chairs/markers", markers.append, qos)
        executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        tables = chair_tables()
        sent: list[float] = []
        deadline = time.monotonic() + 40.0
        k = 0
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                break
            stamp = 100.0 + 0.1 * k
            k += 1
            sent.append(stamp)
            for t, pub in pubs.items():
                pub.publish(make_cloud(tables[t], make_header("odom", stamp)))
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
            if any(len(m.poses) for m in got) and markers:
                break
        with_chairs = [m for m in got if m.poses]
        assert with_chairs, "no chair received on /chairs"
        msg = with_chairs[0]
        stamp_s = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        assert min(abs(stamp_s - s) for s in sent) < 1e-6
        assert msg.header.frame_id == "odom"
        p = msg.poses[0]
        np.testing.assert_allclose([p.position.x, p.position.y, p.position.z], SEAT, atol=0.03)
        yaw = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
        assert abs(math.remainder(yaw - YAW, 2 * math.pi)) < math.radians(10)
        assert markers[-1].markers[0].action == 3  # DELETEALL first
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    assert proc.returncode == 0, out
    report = re.search(r"chair 1 verified at \(.*\) yaw=-?\d+deg vote=(\d+\.\d+) "
                       r"evidence=(\d+\.\d+) parts=(\d+)", out)
    assert report, out
    assert float(report[1]) >= 2.9  # above the vote threshold of the shipped file
    assert float(report[2]) > 0 and int(report[3]) >= 3


@contextmanager
def verifier_in_process(make_verify: Callable[[Any], Callable[..., list]]
                        ) -> Iterator[rclpy.context.Context]:
    """A StructureVerifierNode (the shipped parameter file) spinning on its own threads in
    this process, its verifier's ``verify`` replaced by ``make_verify(node)``; yields a
    second context on the same domain for the test's own nodes."""
    from chair_perception.nodes.common import node_executor
    from chair_perception.nodes.structure_verifier import StructureVerifierNode

    domain = random.Random().randint(100, 230)
    rclpy.init(args=["--ros-args", "--params-file",
                     str(REPO / "config" / "structure_verifier.yaml")], domain_id=domain)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    executor = None
    try:
        node = StructureVerifierNode()
        node._verifier.verify = make_verify(node)  # type: ignore[method-assign]
        executor = node_executor(node)
        executor.add_node(node)
        threading.Thread(target=executor.spin, daemon=True).start()
        yield ctx
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=2.0)
        rclpy.try_shutdown(context=ctx)
        rclpy.try_shutdown()


def test_odometry_is_taken_while_a_stamp_is_being_verified() -> None:
    """rclpy takes one message a subscription each time it waits, so behind a slow
    verification a 30 Hz /odom fell behind and overflowed its queue; on its own callback group
    and thread it keeps being taken while a stamp is verified."""
    from nav_msgs.msg import Odometry

    from chair_perception.io.messages import pose_to_odometry
    from chair_perception.nodes.common import ODOM_QOS, OUTPUT_QOS

    taken_while_verifying: list[int] = []

    def make_slow_verify(node: Any) -> Callable[..., list]:
        def slow_verify(*args: object) -> list:
            before = len(node._odom)
            time.sleep(1.0)
            taken_while_verifying.append(len(node._odom) - before)
            return []
        return slow_verify

    with verifier_in_process(make_slow_verify) as ctx:
        source = rclpy.create_node("odom_and_parts", context=ctx)
        odom_pub = source.create_publisher(Odometry, "odom", ODOM_QOS)
        part_pubs = {t: source.create_publisher(PointCloud2, f"parts/{t}", OUTPUT_QOS)
                     for t in ("leg", "seat", "back")}
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and (
                odom_pub.get_subscription_count() == 0
                or any(p.get_subscription_count() == 0 for p in part_pubs.values())):
            time.sleep(0.05)
        time.sleep(0.3)
        stop_odom = threading.Event()

        def publish_odom() -> None:  # 50 Hz until the verification is over (at most 4 s:
            for k in range(200):     # the buffer keeps 5 s, so none is dropped meanwhile)
                if stop_odom.is_set():
                    return
                odom_pub.publish(pose_to_odometry(10.0 + 0.02 * k, [0.02 * k, 0.0, 0.0],
                                                  [0.0, 0.0, 0.0, 1.0]))
                time.sleep(0.02)

        odom_thread = threading.Thread(target=publish_odom, daemon=True)
        odom_thread.start()
        tables = chair_tables()
        for t, pub in part_pubs.items():
            pub.publish(make_cloud(tables[t], make_header("odom", 10.0)))
        deadline = time.monotonic() + 10.0
        while not taken_while_verifying and time.monotonic() < deadline:
            time.sleep(0.05)
        stop_odom.set()
        odom_thread.join()
        assert taken_while_verifying, "the parts' stamp was never verified"
        # About 50 messages arrive during the second the verification sleeps.
        assert taken_while_verifying[0] >= 30, taken_while_verifying


def test_a_stamp_waits_for_its_own_voxels_after_its_last_table() -> None:
    """The last part table of a frame can be taken before the frame's /voxels (a larger
    message, or a busy moment): the stamp waits for its own voxels (within sync_timeout_s)
    rather than being checked against the frame before's; after a jump back in time, the new
    run's first voxels, come before its first table, are kept. Each stamp's voxels here lie
    at x = the stamp."""
    from chair_perception.nodes.common import OUTPUT_QOS

    given: list[tuple[float, float]] = []  # (stamp of the tables, x of the voxels)

    def seen_verify(parts: dict, occupied: object = None, camera_xyz: object = None) -> list:
        xs = np.zeros(0) if occupied is None else np.asarray(occupied)[:, 0]
        given.append((parts["leg"].stamp_s, float(xs.min()) if xs.size else math.nan))
        return []

    with verifier_in_process(lambda _node: seen_verify) as ctx:
        source = rclpy.create_node("parts_then_voxels", context=ctx)
        part_pubs = {t: source.create_publisher(PointCloud2, f"parts/{t}", OUTPUT_QOS)
                     for t in ("leg", "seat", "back")}
        voxel_pub = source.create_publisher(PointCloud2, "voxels", OUTPUT_QOS)
        pubs = [*part_pubs.values(), voxel_pub]
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and any(p.get_subscription_count() == 0
                                                  for p in pubs):
            time.sleep(0.05)
        time.sleep(0.3)
        tables = chair_tables()
        stamps = [10.0 + 0.2 * k for k in range(5)]
        # A frame before, so that the node knows the graph has a voxel stream.
        voxel_pub.publish(make_cloud({"x": np.full(4, 9.8), "y": np.zeros(4),
                                      "z": np.zeros(4)}, make_header("odom", 9.8)))
        time.sleep(0.2)
        for stamp in stamps:
            for t, pub in part_pubs.items():
                pub.publish(make_cloud(tables[t], make_header("odom", stamp)))
            time.sleep(0.1)
            voxel_pub.publish(make_cloud({"x": np.full(4, stamp), "y": np.zeros(4),
                                          "z": np.zeros(4)}, make_header("odom", stamp)))
            time.sleep(0.3)
        # Time jumps back (a looping recording): the new run's first voxels come before its
        # first table, which resets the verifier; they are its own, not the old run's.
        voxel_pub.publish(make_cloud({"x": np.full(4, 2.0), "y": np.zeros(4),
                                      "z": np.zeros(4)}, make_header("odom", 2.0)))
        time.sleep(0.1)
        for t, pub in part_pubs.items():
            pub.publish(make_cloud(tables[t], make_header("odom", 2.0)))
        stamps.append(2.0)
        deadline = time.monotonic() + 5.0
        while len(given) < len(stamps) and time.monotonic() < deadline:
            time.sleep(0.05)
    assert [s for s, _ in given] == pytest.approx(stamps)
    assert [x for _, x in given] == pytest.approx(stamps, abs=1e-4)  # each its own
