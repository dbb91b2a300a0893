"""Graph test: the part_filter node as a real process on its own ROS domain."""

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

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_msgs.msg import Float32MultiArray  # noqa: E402

from chair_perception.core.classifier import PartClassifier  # noqa: E402
from chair_perception.core.features import FeatureSpec, feature_names  # noqa: E402
from chair_perception.io.messages import make_header  # noqa: E402
from chair_perception.io.pointcloud import make_cloud, read_table  # noqa: E402
from chair_perception.nodes.common import OUTPUT_QOS  # noqa: E402
from chair_perception.nodes.part_filter import PART_FIELDS  # noqa: E402

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]


def _model(path: Path) -> None:
    """A small valid leg model: column occupancy and linear bins mean 'leg'."""
    spec = FeatureSpec()
    names = feature_names(spec)
    w = np.zeros(len(names))
    w[names.index("column_occupancy")] = 2.0
    w[names.index("hist_linear_4")] = 2.0
    w[names.index("shell_side_occupancy")] = -2.0
    PartClassifier("leg", names, spec, np.zeros(len(names)), np.full(len(names), 0.2), w,
                   -1.0, -1.0, 0.0).save(path)


def _voxels(stamp):
    """Two vertical sticks of linear voxels."""
    rows = []
    for x, y in ((1.0, 0.2), (1.4, 0.2)):
        for k in range(1, 7):
            rows.append(((np.floor(np.array([x, y]) / 0.015) + 0.5) * 0.015, (k + 0.5) * 0.07))
    xy = np.array([r[0] for r in rows])
    z = np.array([r[1] for r in rows])
    n = len(z)
    return make_cloud({"x": xy[:, 0], "y": xy[:, 1], "z": z, "count": np.full(n, 5.0),
                       "linear": np.full(n, 0.9), "planar": np.full(n, 0.05),
                       "spherical": np.full(n, 0.05)}, make_header("odom", stamp))


def _wait(executor, cond, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
        if cond():
            return True
    return False


def _start(domain, *extra):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "chair_perception.nodes.part_filter", "--ros-args",
         "-r", "__node:=part_filter_leg", "--params-file", str(ROOT / "config" / "part_leg.yaml"),
         *extra],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )


def test_node_publishes_parts_with_input_stamp_and_exits_cleanly(ros_domain, tmp_path):
    model = tmp_path / "leg.json"
    _model(model)
    proc = _start(ros_domain, "-p", f"model_path:={model}", "-p", "num_particles:=300")
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        node = rclpy.create_node("part_filter_test", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        pub = node.create_publisher(PointCloud2, "voxels", OUTPUT_QOS)
        parts: list[PointCloud2] = []
        counts: list[Float32MultiArray] = []
        node.create_subscription(PointCloud2, "parts/leg", parts.append, OUTPUT_QOS)
        node.create_subscription(Float32MultiArray, "parts/leg/count", counts.append,
                                 OUTPUT_QOS)
        assert _wait(executor, lambda: pub.get_subscription_count() > 0
                     and node.count_publishers("parts/leg") > 0, 40.0), "node did not come up"
        time.sleep(0.3)
        stamps = []
        for k in range(6):
            stamp = 5.0 + 0.25 * k
            stamps.append(stamp)
            pub.publish(_voxels(stamp))
            _wait(executor, lambda k=k: len(parts) > k and len(counts) > k, 10.0)
        assert len(parts) >= 6 and len(counts) >= 6
        got = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in parts]
        np.testing.assert_allclose(got[:6], stamps, atol=1e-6)
        table = read_table(parts[-1], PART_FIELDS)
        assert set(table) == set(PART_FIELDS)
        p = np.asarray(counts[-1].data)
        # Tiled (config/part_leg.yaml): the distribution of the sum over the tiles.
        assert p.shape == (21,) and abs(p.sum() - 1.0) < 1e-4
        assert np.all(table["probability"] > 0.5)
    finally:
        rclpy.try_shutdown(context=context)
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    assert proc.returncode == 0, out


def test_node_refuses_to_start_without_model(ros_domain, tmp_path):
    proc = _start(ros_domain, "-p", f"model_path:={tmp_path / 'missing.json'}")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert "model_path" in out


def test_a_voxels_message_with_non_finite_values_loses_those_voxels_alone() -> None:
    """cloud_to_frame: a voxel with a NaN or Inf in any field is dropped, the others are the
    frame the preprocessor published (the float32 round trip of /voxels)."""
    from chair_perception.core.voxels import VoxelFrame
    from chair_perception.nodes.part_filter import VOXEL_FIELDS, cloud_to_frame

    size = (0.015, 0.015, 0.015)
    ijk = np.array([[0, 0, 0], [3, -2, 10], [40, 41, 42], [-7, 8, 9], [5, 5, 5]], np.int32)
    frame = VoxelFrame(12.5, size, ijk, np.array([3, 4, 5, 6, 7]),
                       np.tile(np.float32([0.2, 0.3, 0.5]), (5, 1)))
    c, sf = frame.centers_m, frame.shape_factors
    cols = {"x": c[:, 0], "y": c[:, 1], "z": c[:, 2], "count": frame.counts.astype(float),
            "linear": sf[:, 0], "planar": sf[:, 1], "spherical": sf[:, 2]}
    assert tuple(cols) == VOXEL_FIELDS
    header = make_header("odom", 12.5)
    whole = cloud_to_frame(make_cloud(cols, header), size)
    np.testing.assert_array_equal(whole.ijk, ijk)
    np.testing.assert_array_equal(whole.counts, frame.counts)
    assert whole.stamp_s == pytest.approx(12.5)
    bad = {k: v.astype(float).copy() for k, v in cols.items()}
    bad["y"][1] = np.nan
    bad["spherical"][3] = np.inf
    some = cloud_to_frame(make_cloud(bad, header), size)
    np.testing.assert_array_equal(some.ijk, ijk[[0, 2, 4]])
    np.testing.assert_array_equal(some.counts, [3, 5, 7])
    np.testing.assert_array_equal(some.shape_factors, sf[[0, 2, 4]])


def test_the_voxels_message_carries_the_frame_to_every_subscriber(rng) -> None:
    """/voxels as the preprocessor serializes it and a part filter and the verifier read it
    back: the frame's float32 round trip, and its voxel centres."""
    from rclpy.serialization import deserialize_message, serialize_message

    from chair_perception.core.voxels import VoxelFrame
    from chair_perception.nodes.part_filter import cloud_to_frame
    from chair_perception.nodes.structure_verifier import read_voxel_centres
    from chair_perception.nodes.voxel_preprocessor import frame_to_cloud

    size = (0.015, 0.015, 0.07)
    ijk = np.unique(rng.integers(-400, 400, (3000, 3)), axis=0).astype(np.int32)
    sf = rng.dirichlet(np.ones(3), len(ijk)).astype(np.float32)
    frame = VoxelFrame(7.25, size, ijk, rng.integers(3, 40, len(ijk)), sf)
    msg = deserialize_message(serialize_message(frame_to_cloud(frame, make_header("odom", 7.25))),
                              PointCloud2)
    back = cloud_to_frame(msg, size)
    want = frame.to_float32_roundtrip()
    np.testing.assert_array_equal(back.ijk, frame.ijk)
    np.testing.assert_array_equal(back.counts, frame.counts)
    np.testing.assert_array_equal(back.shape_factors, want.shape_factors)
    assert back.stamp_s == pytest.approx(7.25)
    np.testing.assert_array_equal(read_voxel_centres(msg),
                                  frame.centers_m.astype(np.float32).astype(np.float64))
