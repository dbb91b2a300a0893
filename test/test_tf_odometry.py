"""Odometry read from /tf (io.tf_odometry) and how the tools choose it."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from chair_perception.core.geometry import pose_to_transform
from chair_perception.io.bags import BagReader, BagWriter, input_topics
from chair_perception.io.messages import make_header, pose_to_odometry
from chair_perception.io.pointcloud import make_cloud
from chair_perception.io.tf_odometry import TfOdometry, first_tf_pose
from chair_perception.io.tf_static import TF_TYPE, tf_message_cdr

OPTICAL = [-0.5, 0.5, -0.5, 0.5]  # camera_optical_frame in a body frame (x forward)
ONE = [0.0, 0.0, 0.0, 1.0]


def tf_frames_recording(path: Path, static: list[tuple[str, str, list[float], list[float]]],
                        moving: Any, frames: int) -> None:
    """``static`` (parent, child, xyz, quat) once on /tf_static (none if empty), then
    ``frames`` steps at 10 Hz of /tf ``moving(i)`` (the same tuples) and a 4-point
    /camera/points in camera_optical_frame."""

    def cdr(edges: Any, ns: int) -> bytes:
        return tf_message_cdr([(p, c, pose_to_transform(x, q)) for p, c, x, q in edges], ns)

    with BagWriter(path) as w:
        if static:
            w.write_raw("/tf_static", TF_TYPE, cdr(static, 1_000_000_000), 1_000_000_000)
        for i in range(frames):
            ns = 1_000_000_000 + i * 100_000_000
            w.write_raw("/tf", TF_TYPE, cdr(moving(i), ns), ns)
            w.write("/camera/points", make_cloud(
                {"x": np.zeros(4), "y": np.zeros(4), "z": np.ones(4)},
                make_header("camera_optical_frame", ns * 1e-9)), ns)


def transform(parent: str, child: str, xyz: tuple[float, float, float],
              quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
              stamp_s: float = 2.5) -> SimpleNamespace:
    sec = int(stamp_s)
    return SimpleNamespace(
        header=SimpleNamespace(frame_id=parent, stamp=SimpleNamespace(
            sec=sec, nanosec=round((stamp_s - sec) * 1e9))),
        child_frame_id=child,
        transform=SimpleNamespace(translation=SimpleNamespace(x=xyz[0], y=xyz[1], z=xyz[2]),
                                  rotation=SimpleNamespace(x=quat[0], y=quat[1], z=quat[2],
                                                           w=quat[3])))


def test_takes_the_first_child_of_odom_and_ignores_the_rest() -> None:
    tf = TfOdometry()
    msg = SimpleNamespace(transforms=[
        transform("map", "odom", (9.0, 9.0, 0.0)),
        transform("/odom", "base_footprint", (1.0, 2.0, 0.0), (0.0, 0.0, 0.6, 0.8)),
        transform("base_footprint", "base_link", (0.0, 0.0, 0.1)),
    ])
    poses, problems = tf.poses(msg)
    assert problems == [] and tf.robot_frame == "base_footprint"
    assert len(poses) == 1
    stamp, position, quat = poses[0]
    assert stamp == pytest.approx(2.5)
    np.testing.assert_allclose(position, [1.0, 2.0, 0.0])
    np.testing.assert_allclose(quat, [0.0, 0.0, 0.6, 0.8])
    # Later a second child of odom (another robot, a marker) is not the robot; the same
    # transform again at the same stamp is a repeat; a later stamp is a new pose.
    poses, _ = tf.poses(SimpleNamespace(transforms=[transform("odom", "other", (5, 5, 5))]))
    assert poses == []
    again = transform("odom", "base_footprint", (1.0, 2.0, 0.0), (0.0, 0.0, 0.6, 0.8))
    assert tf.poses(SimpleNamespace(transforms=[again]))[0] == []
    later = transform("odom", "base_footprint", (1.5, 2.0, 0.0), stamp_s=2.6)
    assert [p[0] for p in tf.poses(SimpleNamespace(transforms=[later]))[0]] == [
        pytest.approx(2.6)]


def test_a_bad_transform_is_refused_with_its_frames() -> None:
    tf = TfOdometry(robot_frame="base_link")
    poses, problems = tf.poses(SimpleNamespace(transforms=[
        transform("odom", "base_link", (float("nan"), 0.0, 0.0)),
        transform("odom", "base_link", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)),
        transform("odom", "base_link", (1.0, 0.0, 0.0), stamp_s=3.0),
    ]))
    assert len(poses) == 1 and poses[0][0] == pytest.approx(3.0)
    assert len(problems) == 2 and all("odom -> base_link" in p for p in problems)
    assert "not finite" in problems[0] and "zero quaternion" in problems[1]


def test_an_empty_odom_frame_is_refused() -> None:
    with pytest.raises(ValueError):
        TfOdometry(odom_frame="/")


def tf_recording(path: Path, *, odometry: bool = False, other_odom: bool = False,
                 mount: bool = False) -> None:
    """A little recording: /tf odom -> base_footprint and a 4-point /camera/points at 10 Hz
    (and an Odometry /wheel_odom, or a /odom of another type)."""
    from std_msgs.msg import String

    with BagWriter(path) as w:
        if mount:  # base_footprint -> base_link 0.1 m up -> the camera 1 m over base_link
            w.write_raw("/tf_static", TF_TYPE, tf_message_cdr([
                ("base_footprint", "base_link", pose_to_transform([0, 0, 0.1], [0, 0, 0, 1])),
                ("base_link", "camera_optical_frame", pose_to_transform(
                    [0.2, 0, 1.0], [-0.5, 0.5, -0.5, 0.5]))], 1_000_000_000), 1_000_000_000)
        for i in range(5):
            ns = 1_000_000_000 + i * 100_000_000
            w.write("/camera/points", make_cloud(
                {"x": np.zeros(4), "y": np.zeros(4), "z": np.ones(4)},
                make_header("camera_optical_frame", ns * 1e-9)), ns)
            t = pose_to_transform([0.1 * i, 0.0, 0.02], [0.0, 0.0, 0.0, 1.0])
            w.write_raw("/tf", TF_TYPE, tf_message_cdr([("odom", "base_footprint", t)], ns), ns)
            if odometry:
                w.write("/wheel_odom", pose_to_odometry(ns * 1e-9, [0.1 * i, 0, 0],
                                                        [0, 0, 0, 1]), ns)
            if other_odom:
                w.write("/odom", String(data="not odometry"), ns)


def test_input_topics_take_tf_only_without_any_odometry_topic(tmp_path: Path) -> None:
    tf_recording(tmp_path / "a")
    cloud, odom, notes = input_topics(tmp_path / "a")
    assert cloud == "/camera/points"
    assert odom == "/tf" and any("odometry from /tf" in n for n in notes)
    tf_recording(tmp_path / "b", odometry=True)
    assert input_topics(tmp_path / "b")[1] == "/wheel_odom"  # an Odometry topic comes first
    assert input_topics(tmp_path / "a", odom_topic="/odom")[1] == "/odom"  # as given
    first = first_tf_pose(tmp_path / "a")
    assert first is not None and first[0] == "base_footprint"
    assert first[1][1][2] == pytest.approx(0.02)
    with BagReader(tmp_path / "a", typestore_types=True) as r:
        assert r.topics["/tf"] == TF_TYPE


def test_the_mount_is_chained_from_the_tf_odometrys_robot_frame(tmp_path: Path) -> None:
    """/tf gives base_footprint's pose: the camera mount is read from base_footprint (0.1 m
    under base_link), as for an Odometry topic whose child frame it is."""
    from chair_perception.io.tf_static import mount_from_recording

    tf_recording(tmp_path / "a", mount=True)
    mount, notes = mount_from_recording(tmp_path / "a", "base_link", "camera_optical_frame",
                                        odom_topic="/tf", axes="optical")
    assert mount is not None, notes
    assert mount.base_frame == "base_footprint"
    np.testing.assert_allclose(mount.xyz, [0.2, 0.0, 1.1], atol=1e-9)


def head_recording(path: Path, tilts: list[float], wheel: bool = True) -> None:
    """A camera on a head: /tf_static base_link -> head_pan (1.0 m up) and head_tilt ->
    camera_optical_frame, the head's tilt joint (head_pan -> head_tilt, pitch ``tilts[i]``)
    and a spinning wheel on /tf, with the odometry there too."""
    from chair_perception.core.geometry import matrix_to_quat, rpy_to_matrix
    from chair_perception.io.messages import make_header
    from chair_perception.io.pointcloud import make_cloud

    def quat(roll: float, pitch: float, yaw: float) -> list[float]:
        return list(matrix_to_quat(rpy_to_matrix(roll, pitch, yaw)))

    optical = [-0.5, 0.5, -0.5, 0.5]
    with BagWriter(path) as w:
        w.write_raw("/tf_static", TF_TYPE, tf_message_cdr([
            ("base_link", "head_pan", pose_to_transform([0.1, 0, 1.0], [0, 0, 0, 1])),
            ("head_tilt", "camera_optical_frame", pose_to_transform([0.05, 0, 0.1], optical)),
        ], 1_000_000_000), 1_000_000_000)
        for i, tilt in enumerate(tilts):
            ns = 1_000_000_000 + i * 100_000_000
            joints = [("odom", "base_link", pose_to_transform([0.1 * i, 0, 0], [0, 0, 0, 1])),
                      ("head_pan", "head_tilt", pose_to_transform([0, 0, 0],
                                                                  quat(0, tilt, 0)))]
            if wheel:
                joints.append(("base_link", "wheel_left", pose_to_transform(
                    [0, 0.2, 0.05], quat(0, 0.7 * i, 0))))
            w.write_raw("/tf", TF_TYPE, tf_message_cdr(joints, ns), ns)
            w.write("/camera/points", make_cloud(
                {"x": np.zeros(4), "y": np.zeros(4), "z": np.ones(4)},
                make_header("camera_optical_frame", ns * 1e-9)), ns)


def test_a_camera_on_a_head_is_mounted_through_its_joints_on_tf(tmp_path: Path) -> None:
    """/tf_static does not reach the camera; the head's tilt joint on /tf does: the mount is
    chained through its first value, said; a wheel spinning on /tf is no concern of it."""
    from chair_perception.io.tf_static import mount_from_recording

    head_recording(tmp_path / "still", [0.3] * 5)
    mount, notes = mount_from_recording(tmp_path / "still", "base_link",
                                        "camera_optical_frame", odom_topic="/tf",
                                        axes="optical")
    assert mount is not None and notes == [], notes
    assert mount.source == "tf" and "from /tf_static and /tf" in mount.describe()
    assert mount.base_frame == "base_link"
    # The head's pivot 1.0 m up; the camera 5 cm forward and 10 cm up of it, tilted 0.3 rad.
    c, s = np.cos(0.3), np.sin(0.3)
    np.testing.assert_allclose(mount.xyz, [0.1 + 0.05 * c + 0.1 * s, 0.0,
                                           1.0 - 0.05 * s + 0.1 * c], atol=1e-9)
    np.testing.assert_allclose(mount.rpy, [0.0, 0.3, 0.0], atol=1e-9)
    # The head nodding through the first messages: warned of, the first pose kept.
    head_recording(tmp_path / "nodding", [0.3, 0.3, 0.4, 0.5, 0.3], wheel=False)
    moved, notes = mount_from_recording(tmp_path / "nodding", "base_link",
                                        "camera_optical_frame", odom_topic="/tf",
                                        axes="optical")
    assert moved is not None and moved.rpy == mount.rpy
    assert len(notes) == 1 and "the camera moves on the robot" in notes[0]
    assert "head_pan -> head_tilt" in notes[0] and "11.5 deg" in notes[0]


def test_a_whole_tf_static_chain_is_not_bent_by_tf(tmp_path: Path) -> None:
    """/tf_static reaches the camera: the mount is its own (not read through /tf), and a /tf
    edge to a frame /tf_static places (a drifting duplicate) is never taken."""
    from chair_perception.io.tf_static import mount_from_recording

    path = tmp_path / "both"
    tf_frames_recording(path, [("base_link", "camera_optical_frame", [0, 0, 1.1], OPTICAL)],
                        lambda i: [("odom", "base_link", [0.1 * i, 0, 0], ONE),
                                   ("head", "camera_optical_frame", [0.05 * i, 0, 0.3],
                                    OPTICAL),
                                   ("base_link", "head", [0, 0, 0.5], ONE)], 5)
    mount, notes = mount_from_recording(path, "base_link", "camera_optical_frame",
                                        odom_topic="/tf", axes="optical")
    assert mount is not None and notes == [] and mount.source == "tf_static"
    np.testing.assert_allclose(mount.xyz, [0.0, 0.0, 1.1], atol=1e-9)


def test_odometry_topics_of_no_use_are_refused_in_one_line(tmp_path: Path) -> None:
    """A /tf without an odom -> robot transform, or an odometry topic of another type:
    detect and launch --bag say so and stop (exit 2), nothing is run on no odometry."""
    import subprocess
    import sys

    from chair_perception.errors import ConfigError
    from chair_perception.tools import launch

    path = tmp_path / "world"
    tf_frames_recording(path, [], lambda i: [("world", "robot", [0, 0, 0], ONE)], 5)

    def detect(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "chair_perception.tools.cli", "detect",
                               *args, "-o", str(tmp_path / "x.jsonl"), "--threads", "1"],
                              capture_output=True, text=True, timeout=120)

    res = detect(str(path))
    assert res.returncode == 2 and "/tf has no odom -> robot frame transform" in res.stderr
    res = detect(str(path), "--odom-topic", "/camera/points", "--camera-mount", "parameters")
    assert res.returncode == 2 and "holds sensor_msgs/msg/PointCloud2, not" in res.stderr
    assert "Traceback" not in res.stderr
    parser = launch.argparse.ArgumentParser()
    launch.add_arguments(parser)
    args = parser.parse_args(["--bag", str(path), "--camera-mount", "parameters"])
    with pytest.raises(ConfigError, match="no odom -> robot frame transform"):
        launch.plan(args)


def test_a_frame_placed_on_tf_static_is_not_moved_by_tf(tmp_path: Path) -> None:
    """/tf_static: camera_link -> camera_optical_frame; /tf: base_link -> head -> camera_link
    and a stray head -> camera_optical_frame. The chain goes through camera_link, as
    /tf_static places the optical frame there; the stray edge is not taken."""
    from chair_perception.io.tf_static import mount_from_recording

    path = tmp_path / "stray"
    tf_frames_recording(path, [("camera_link", "camera_optical_frame", [0, 0, 0], OPTICAL)],
                        lambda i: [("odom", "base_link", [0.1 * i, 0, 0], ONE),
                                   ("base_link", "head", [0, 0, 1.0], ONE),
                                   ("head", "camera_link", [0, 0, 0.1], ONE),
                                   ("head", "camera_optical_frame", [0.5, 0, 0.3], OPTICAL)],
                        3)
    mount, notes = mount_from_recording(path, "base_link", "camera_optical_frame",
                                        odom_topic="/tf", axes="optical")
    assert mount is not None and notes == [] and mount.source == "tf"
    np.testing.assert_allclose(mount.xyz, [0.0, 0.0, 1.1], atol=1e-9)
