"""Graph test: the voxel_preprocessor node as a real process on its own ROS domain."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import PointCloud2, PointField  # noqa: E402

from chair_perception.core.cloud_axes import X_FORWARD  # noqa: E402
from chair_perception.io.messages import make_header, pose_to_odometry  # noqa: E402
from chair_perception.io.pointcloud import make_cloud, read_table  # noqa: E402
from chair_perception.nodes.common import ODOM_QOS, OUTPUT_QOS, SENSOR_QOS  # noqa: E402

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("x", "y", "z", "count", "linear", "planar", "spherical")


def synthetic_cloud(height=36, width=44):
    """Organised optical-frame cloud: a wall 3 m ahead and a post, NaN holes."""
    u, v = np.meshgrid(np.linspace(-0.4, 0.4, width), np.linspace(-0.3, 0.3, height))
    z = np.full_like(u, 3.0)
    post = np.abs(u) < 0.03
    z[post] = 2.0
    pts = np.stack([u * z, v * z, z], axis=-1).astype(np.float32)
    pts[::7, ::5] = np.nan
    return pts


def floor_cloud(xyz, rpy, height=36, width=44):
    """Organised optical-frame cloud of a camera at mount (xyz, rpy) over a bare floor."""
    from chair_perception.core.geometry import camera_mount_transform

    t = camera_mount_transform(xyz, rpy)
    u, v = np.meshgrid(np.linspace(-0.4, 0.4, width), np.linspace(-0.3, 0.3, height))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1)
    down = rays @ t[:3, :3].T  # ray directions in base_link
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(down[..., 2] < -1e-3, -t[2, 3] / down[..., 2], np.nan)
    pts = rays * scale[..., None]
    pts[scale > 6.0] = np.nan
    return pts.astype(np.float32)


def wait_for(executor, cond, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
        if cond():
            return True
    return False


def test_node_publishes_voxels_survives_bad_cloud_and_exits_cleanly(ros_domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "chair_perception.nodes.voxel_preprocessor", "--ros-args",
         "--params-file", str(ROOT / "config" / "voxel_preprocessor.yaml"),
         "-p", "accumulate_clouds:=1", "-p", "min_points_per_voxel:=1",
         "-p", "window_voxels:=[11, 11, 3]"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        node = rclpy.create_node("voxel_node_test", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        odom_pub = node.create_publisher(Odometry, "odom", ODOM_QOS)
        cloud_pub = node.create_publisher(PointCloud2, "camera/points", SENSOR_QOS)
        received: list[PointCloud2] = []
        node.create_subscription(PointCloud2, "voxels", received.append, OUTPUT_QOS)
        assert wait_for(
            executor,
            lambda: cloud_pub.get_subscription_count() > 0
            and odom_pub.get_subscription_count() > 0
            and node.count_publishers("voxels") > 0,
            30.0,
        ), "node did not come up"
        time.sleep(0.5)
        cloud = synthetic_cloud()

        def send(stamp_s, msg=None, points=None, frame="camera_optical_frame"):
            """Odometry around the stamp, then the cloud (``points``, the synthetic one by
            default, in ``frame``); the first /voxels with it."""
            pts = cloud if points is None else points
            for attempt in range(20):
                for dt in (-0.1, -0.05, 0.0, 0.05):
                    odom_pub.publish(pose_to_odometry(
                        stamp_s + dt + attempt * 1e-4, [1.0, 2.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                        frame_id="odom", child_frame_id="base_link"))
                wait_for(executor, lambda: False, 0.02)
                header = make_header(frame, stamp_s)
                if msg is None:
                    out = make_cloud({"x": pts[..., 0], "y": pts[..., 1],
                                      "z": pts[..., 2]}, header,
                                     organised_shape=pts.shape[:2])
                else:
                    out = msg
                    out.header = header
                cloud_pub.publish(out)
                if msg is not None:
                    return None
                def match(t=stamp_s):
                    return [r for r in received if abs(
                        r.header.stamp.sec + 1e-9 * r.header.stamp.nanosec - t) < 1e-6]

                if wait_for(executor, lambda: bool(match()), 1.5):
                    return match()[0]
                stamp_s += 0.2
            raise AssertionError("no /voxels for the cloud")

        first = send(100.0)
        assert first.header.frame_id == "odom"
        assert first.height == 1 and first.width > 100
        assert [f.name for f in first.fields] == list(FIELDS)
        table = read_table(first, FIELDS)
        sf = np.stack([table["linear"], table["planar"], table["spherical"]], axis=1)
        np.testing.assert_allclose(sf.sum(axis=1), 1.0, atol=1e-4)
        assert np.all(table["count"] >= 1)
        # the wall 3 m ahead of a robot at (1, 2): voxels ~ 3.9 m forward, camera 1.1 m high
        assert 3.5 < np.median(table["x"]) < 4.2 and 1.0 < np.median(table["y"]) < 3.0

        bad = PointCloud2()
        bad.height, bad.width = 2, 10
        bad.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                      for i, n in enumerate("xyz")]
        bad.point_step, bad.row_step = 12, 120
        bad.data = bytes(17)  # far shorter than 2 rows of 120 bytes
        send(101.0, bad)
        wait_for(executor, lambda: False, 0.3)
        second = send(102.0)
        after = read_table(second, FIELDS)
        for name in FIELDS:
            np.testing.assert_array_equal(after[name], table[name])
        # time jumps back (a looping bag): state cleared, processing goes on
        third = send(50.0)
        np.testing.assert_array_equal(read_table(third, FIELDS)["x"], table["x"])
        # the same rays in a camera body frame (x forward, y left, z up, as Gazebo's depth
        # camera gives them): read from the rays and turned, the same voxels
        body = (cloud @ X_FORWARD.R_cloud_optical.T).astype(np.float32)
        fourth = send(51.0, points=body, frame="camera_link")
        for name in FIELDS:
            np.testing.assert_array_equal(read_table(fourth, FIELDS)[name], table[name])
        # a floor seen from 0.8 m, 25 degrees down, by a node told 1.1 m, 15 degrees: once
        # its first 30 clouds are in, the node says the mount is off, with the floor's
        floor = floor_cloud((0.0, 0.0, 0.8), (0.0, 0.4363, 0.0))
        for k in range(30 - 4):
            send(60.0 + 0.2 * k, points=floor)
    finally:
        rclpy.try_shutdown(context=context)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    assert proc.returncode == 0, out
    assert "malformed cloud" in out
    assert "jumped back" in out
    assert "clouds in a frame of axes x forward, y left, z up" in out
    assert "check the camera mount (the floor gives camera_mount_xyz" in out


def test_a_node_with_static_base_needs_no_odometry(ros_domain):
    """static_base: clouds with no /odom at all are registered at the odom origin."""
    from rostest_utils import CONFIG, NodeProcess, Probe

    proc = NodeProcess("voxel_preprocessor", ros_domain,
                       params_files=[CONFIG / "voxel_preprocessor.yaml"],
                       params={"accumulate_clouds": 1, "min_points_per_voxel": 1,
                               "window_voxels": [11, 11, 3], "static_base": True})
    probe = Probe(ros_domain, "voxel_static_test")
    try:
        cloud_pub = probe.publisher(PointCloud2, "camera/points", SENSOR_QOS)
        received = probe.collect(PointCloud2, "voxels", OUTPUT_QOS)
        assert probe.wait_connected([cloud_pub]), proc.output
        cloud = synthetic_cloud()
        for k in range(20):
            cloud_pub.publish(make_cloud({"x": cloud[..., 0], "y": cloud[..., 1],
                                          "z": cloud[..., 2]},
                                         make_header("camera_optical_frame", 10.0 + 0.1 * k),
                                         organised_shape=cloud.shape[:2]))
            if probe.wait_for(lambda: bool(received), 0.5):
                break
        assert received, "no /voxels without odometry"
        table = read_table(received[0], FIELDS)
        # the wall 3 m ahead of a robot at the origin: voxels ~ 2.9 m forward
        assert 2.5 < np.median(table["x"]) < 3.2 and abs(np.median(table["y"])) < 0.5
    finally:
        probe.close()
        code = proc.stop()
    assert code == 0, proc.output
    assert "no odometry" not in proc.output


def test_a_node_takes_depth_images_with_their_camera_info(ros_domain):
    """depth_images: 16UC1 images and camera_info on camera/depth/... make the clouds (a
    wall 3 m ahead, its lower half 2 m ahead, comes out there), an image before any
    camera_info passing without harm."""
    from rostest_utils import CONFIG, NodeProcess, Probe
    from sensor_msgs.msg import CameraInfo, Image

    proc = NodeProcess("voxel_preprocessor", ros_domain,
                       params_files=[CONFIG / "voxel_preprocessor.yaml"],
                       params={"accumulate_clouds": 1, "min_points_per_voxel": 1,
                               "window_voxels": [11, 11, 3], "static_base": True,
                               "depth_images": True})
    probe = Probe(ros_domain, "voxel_depth_test")
    try:
        image_pub = probe.publisher(Image, "camera/depth/image", SENSOR_QOS)
        info_pub = probe.publisher(CameraInfo, "camera/depth/camera_info", SENSOR_QOS)
        received = probe.collect(PointCloud2, "voxels", OUTPUT_QOS)
        assert probe.wait_connected([image_pub, info_pub]), proc.output
        h, w = 36, 44
        depth = np.full((h, w), 3000, dtype="<u2")
        depth[h // 2:, :] = 2000  # the lower half 2 m ahead

        def image(stamp):
            return Image(header=make_header("camera_optical_frame", stamp), height=h,
                         width=w, encoding="16UC1", step=2 * w, data=depth.tobytes())

        image_pub.publish(image(9.9))  # no camera_info yet: dropped
        info = CameraInfo(header=make_header("camera_optical_frame", 10.0), height=h,
                          width=w, k=[50.0, 0, (w - 1) / 2, 0, 50.0, (h - 1) / 2, 0, 0, 1])
        for k in range(20):
            info_pub.publish(info)
            image_pub.publish(image(10.0 + 0.1 * k))
            if probe.wait_for(lambda: bool(received), 0.5):
                break
        assert received, "no /voxels from depth images"
        table = read_table(received[0], FIELDS)
        assert 1.7 < np.min(table["x"]) and np.max(table["x"]) < 3.3
        assert abs(np.median(table["y"])) < 0.5
    finally:
        probe.close()
        code = proc.stop()
    assert code == 0, proc.output
