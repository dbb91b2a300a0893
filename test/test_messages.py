"""Message builders and odometry checks on hand-built messages (no rclpy.init)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float32MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from chair_perception.errors import OdometryError
from chair_perception.io import messages as m


def test_to_time_and_header() -> None:
    t = m.to_time(12.25)
    assert (t.sec, t.nanosec) == (12, 250_000_000)
    assert m.to_time(None) == Time()
    assert m.to_time(Time(sec=3, nanosec=4)) == Time(sec=3, nanosec=4)
    h = m.make_header("odom", 1.5)
    assert h.frame_id == "odom" and h.stamp.sec == 1
    with pytest.raises(ValueError, match="stamp"):
        m.to_time(-1.0)
    with pytest.raises(ValueError, match="stamp"):
        m.to_time(float("nan"))


def test_odometry_round_trip() -> None:
    q = np.array([0.0, 0.0, math.sin(0.3), math.cos(0.3)])
    twist = [0.5, 0, 0, 0, 0, 0.1]
    msg = m.pose_to_odometry(5.5, [1.0, 2.0, 0.0], q, "odom", "base_link", twist=twist)
    assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
    assert msg.twist.twist.linear.x == 0.5 and msg.twist.twist.angular.z == 0.1
    msg = deserialize_message(serialize_message(msg), Odometry)
    stamp, pos, quat = m.odometry_to_pose(msg)
    assert stamp == 5.5
    np.testing.assert_allclose(pos, [1.0, 2.0, 0.0])
    np.testing.assert_allclose(quat, q)


def test_odometry_normalises_near_unit_quaternion() -> None:
    msg = m.pose_to_odometry(1.0, [0, 0, 0], [0.0, 0.0, 0.0, 1.005])
    _, _, quat = m.odometry_to_pose(msg)
    np.testing.assert_allclose(quat, [0, 0, 0, 1.0])


@pytest.mark.parametrize(
    ("position", "quat", "words"),
    [
        ([np.nan, 0, 0], [0, 0, 0, 1], "position is not finite"),
        ([0, np.inf, 0], [0, 0, 0, 1], "position is not finite"),
        ([0, 0, 0], [0, 0, np.nan, 1], "orientation is not finite"),
        ([0, 0, 0], [0, 0, 0, 0], "zero quaternion"),
        ([0, 0, 0], [0, 0, 0, 2.0], "norm 2.0000"),
        ([0, 0, 0], [0, 0, 0.1, 0.5], "norm"),
    ],
)
def test_odometry_errors(position: list[float], quat: list[float], words: str) -> None:
    msg = m.pose_to_odometry(1.0, position, quat)
    with pytest.raises(OdometryError, match=words):
        m.odometry_to_pose(msg)


def test_pose_array_from_yaws_and_quaternions() -> None:
    pa = m.pose_array([[1, 2, 0.5], [3, 4, 0.5]], [0.0, math.pi / 2], "odom", 2.0)
    assert pa.header.frame_id == "odom" and len(pa.poses) == 2
    assert pa.poses[1].orientation.z == pytest.approx(math.sqrt(0.5))
    pa2 = m.pose_array([[0, 0, 0]], [[0, 0, 0, 1]], "odom", None)
    assert pa2.poses[0].orientation.w == 1.0
    assert len(m.pose_array(np.zeros((0, 3)), np.zeros(0), "odom", 0.0).poses) == 0
    with pytest.raises(ValueError, match="orientations"):
        m.pose_array([[0, 0, 0], [1, 1, 1]], [[0, 0, 0, 1]], "odom", 0.0)


def test_markers() -> None:
    d = m.delete_all_marker("odom", 1.0)
    assert d.action == Marker.DELETEALL
    box = m.box_marker(
        "seat", 3, [1, 2, 0.45], [0.4, 0.4, 0.05], math.pi, [0, 1, 0, 0.5], "odom", 1.0
    )
    assert (box.ns, box.id, box.type, box.action) == ("seat", 3, Marker.CUBE, Marker.ADD)
    assert box.scale.z == pytest.approx(0.05) and box.color.g == 1.0
    assert box.pose.orientation.z == pytest.approx(1.0)
    txt = m.text_marker("score", 0, [0, 0, 1], "3.2", 0.1, [1, 1, 1, 1], "odom", 1.0)
    assert txt.type == Marker.TEXT_VIEW_FACING and txt.text == "3.2"
    centers = np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2]], float)
    colors = np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1]], float)
    cubes = m.cube_list_marker("voxels", 0, centers, [0.015, 0.015, 0.07], colors, "odom", 1.0)
    assert cubes.type == Marker.CUBE_LIST and len(cubes.points) == 3 and len(cubes.colors) == 3
    assert cubes.points[2].x == 2.0 and cubes.colors[1].g == 1.0
    spheres = m.sphere_list_marker("c", 1, centers, 0.1, [1, 0, 0, 1], "odom", 1.0)
    assert spheres.scale.y == pytest.approx(0.1) and len(spheres.colors) == 3
    arrow = m.arrow_marker("h", 0, [0, 0, 0], [1, 0, 0], 0.02, [1, 1, 0, 1], "odom", 1.0)
    assert len(arrow.points) == 2
    lines = m.line_list_marker("l", 0, np.zeros((4, 3)), 0.01, [1, 1, 1, 1], "odom", 1.0)
    assert len(lines.points) == 4
    with pytest.raises(ValueError, match="even"):
        m.line_list_marker("l", 0, np.zeros((3, 3)), 0.01, [1, 1, 1, 1], "odom", 1.0)
    with pytest.raises(ValueError, match="colours"):
        m.cube_list_marker("v", 0, centers, 0.1, np.ones((2, 4)), "odom", 1.0)
    arr = m.marker_array([box, txt], delete_all=True)
    assert arr.markers[0].action == Marker.DELETEALL and len(arr.markers) == 3
    # Everything serializes (the types are valid for publishing).
    deserialize_message(serialize_message(arr), MarkerArray)


def test_float32_multiarray() -> None:
    msg = m.float32_multiarray([0.1, 0.2, 0.7], label="r")
    back = deserialize_message(serialize_message(msg), Float32MultiArray)
    np.testing.assert_allclose(np.asarray(back.data), [0.1, 0.2, 0.7], rtol=1e-6)
    assert back.layout.dim[0].size == 3 and back.layout.dim[0].label == "r"


@pytest.mark.parametrize("n", [0, 1, 2, 3, 5000])
@pytest.mark.parametrize("ns,frame", [("voxels", "odom"), ("leg_particles", "map"), ("v", "")])
def test_list_markers_serialized_from_numpy_read_back_as_built(n, ns, frame):
    """The bytes written from numpy are the message the Point objects would give, for cube
    and sphere lists, alone or after other markers, whatever the strings' lengths."""
    from chair_perception.io.messages import (
        box_marker,
        cube_list_marker,
        serialize_with_points,
        sphere_list_marker,
    )

    none3, none4 = np.zeros((0, 3)), np.zeros((0, 4))

    rng = np.random.default_rng(n)
    xyz, rgb = rng.normal(size=(n, 3)), rng.random((n, 3))
    stamp = Time(sec=12, nanosec=345)
    cubes = serialize_with_points(m.marker_array(
        [cube_list_marker(ns, 0, none3, (0.015, 0.015, 0.07), none4, frame, stamp)],
        delete_all=True), xyz, rgb)
    want = m.marker_array([cube_list_marker(ns, 0, xyz, (0.015, 0.015, 0.07), rgb, frame,
                                          stamp)], delete_all=True)
    assert deserialize_message(cubes, MarkerArray) == _round_trip(want)
    boxes = [box_marker("leg_parts", i, [i, 0.0, 0.2], [0.03, 0.03, 0.4], 0.1 * i,
                        (1.0, 0.0, 0.0, 0.6), frame, stamp) for i in range(n % 4)]
    spheres = serialize_with_points(m.marker_array(
        [*boxes, sphere_list_marker(ns, 7, none3, 0.015, none4, frame, stamp)],
        delete_all=True), xyz, (0.2, 0.4, 0.6, 1.0))
    want = m.marker_array([*boxes, sphere_list_marker(ns, 7, xyz, 0.015, (0.2, 0.4, 0.6, 1.0),
                                                    frame, stamp)], delete_all=True)
    assert deserialize_message(spheres, MarkerArray) == _round_trip(want)


def _round_trip(msg: MarkerArray) -> MarkerArray:
    """As a subscriber gets it (float32 colours)."""
    return deserialize_message(serialize_message(msg), MarkerArray)


def test_list_marker_colours_must_match_the_points():
    from chair_perception.io.messages import cube_list_marker, serialize_with_points

    empty = cube_list_marker("v", 0, np.zeros((0, 3)), 0.1, np.zeros((0, 4)), "odom", Time())
    with pytest.raises(ValueError, match="colours"):
        serialize_with_points(m.marker_array([empty]), np.zeros((4, 3)), np.zeros((3, 4)))
