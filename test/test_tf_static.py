"""The camera mount from a recording's /tf_static: chaining, reading, detect and launch."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from chair_perception.core.cloud_axes import X_FORWARD, CloudAxes
from chair_perception.core.geometry import (
    camera_mount_from_transform,
    camera_mount_transform,
    chain_transform,
    make_transform,
    matrix_to_quat,
    matrix_to_rpy,
    rpy_to_matrix,
)
from chair_perception.errors import ConfigError
from chair_perception.io.bags import BagReader, BagWriter, _typestore
from chair_perception.io.pointcloud import make_cloud, read_xyz
from chair_perception.io.tf_static import STATIC_TF_TOPIC, mount_from_recording
from chair_perception.tools import cli, launch

BAG = Path(__file__).resolve().parents[1] / "bags" / "single_chair_short"
#: camera_link (x forward) -> camera_optical_frame (z forward), as camera drivers publish it.
OPTICAL_QUAT = (-0.5, 0.5, -0.5, 0.5)


@pytest.mark.parametrize("rpy", [(0.0, 0.2618, 0.0), (0.1, -0.4, 2.0), (-0.3, 0.5, -3.0)])
def test_rpy_and_mount_round_trip(rpy):
    np.testing.assert_allclose(matrix_to_rpy(rpy_to_matrix(*rpy)), rpy, atol=1e-12)
    t = camera_mount_transform((0.1, -0.2, 0.8), rpy)
    xyz, back = camera_mount_from_transform(t)
    np.testing.assert_allclose(camera_mount_transform(xyz, back), t, atol=1e-12)


def test_chain_walks_edges_both_ways_and_reports_disconnected_frames():
    a = make_transform(rpy_to_matrix(0.0, 0.0, 0.5), (1.0, 0.0, 0.0))
    b = make_transform(rpy_to_matrix(0.0, 0.3, 0.0), (0.0, 0.2, 0.5))
    edges = [("base_link", "mast", a), ("mast", "cam", b), ("other", "thing", np.eye(4))]
    np.testing.assert_allclose(chain_transform(edges, "base_link", "cam"), a @ b)
    np.testing.assert_allclose(chain_transform(edges, "cam", "base_link"),
                               np.linalg.inv(a @ b), atol=1e-12)
    assert chain_transform(edges, "base_link", "thing") is None
    # A later transform of the same child replaces the earlier one.
    moved = make_transform(np.eye(3), (0.0, 0.0, 9.0))
    np.testing.assert_allclose(chain_transform([*edges, ("mast", "cam", moved)],
                                               "base_link", "cam"), a @ moved)


def _tf_message(transforms):
    store = _typestore()
    ts_cls = store.types["geometry_msgs/msg/TransformStamped"]
    hdr_cls = store.types["std_msgs/msg/Header"]
    time_cls = store.types["builtin_interfaces/msg/Time"]
    tf_cls = store.types["geometry_msgs/msg/Transform"]
    vec_cls = store.types["geometry_msgs/msg/Vector3"]
    quat_cls = store.types["geometry_msgs/msg/Quaternion"]
    out = []
    for parent, child, xyz, q in transforms:
        out.append(ts_cls(header=hdr_cls(stamp=time_cls(sec=0, nanosec=0), frame_id=parent),
                          child_frame_id=child,
                          transform=tf_cls(translation=vec_cls(x=xyz[0], y=xyz[1], z=xyz[2]),
                                           rotation=quat_cls(x=q[0], y=q[1], z=q[2], w=q[3]))))
    msg = store.types["tf2_msgs/msg/TFMessage"](transforms=out)
    return store.serialize_cdr(msg, "tf2_msgs/msg/TFMessage")


def _copy_with_tf(out: Path, transforms, max_clouds: int = 12, *, odom_child: str = "",
                  cloud_topic: str = "/camera/points", cloud_axes: CloudAxes | None = None,
                  cloud_frame: str = "camera_link") -> Path:
    """The sample recording's first clouds and their odometry, plus a /tf_static message;
    ``odom_child`` renames the odometry's child frame, ``cloud_topic`` the clouds' topic;
    with ``cloud_axes`` each cloud's points are written in a frame of those axes, named
    ``cloud_frame``."""
    clouds = 0
    with BagReader(BAG) as reader, BagWriter(out) as writer:
        first = True
        for m in reader.messages():
            if first:
                writer.write_raw(STATIC_TF_TOPIC, "tf2_msgs/msg/TFMessage",
                                 _tf_message(transforms), m.stamp_ns)
                first = False
            if m.topic == "/camera/points":
                clouds += 1
                if clouds > max_clouds:
                    break
                if cloud_axes is None:
                    writer.write_raw(cloud_topic, m.type_name, m.data, m.stamp_ns)
                    continue
                msg = reader.deserialize(m)
                pts = read_xyz(msg) @ cloud_axes.R_cloud_optical.T.astype(np.float32)
                msg.header.frame_id = cloud_frame
                writer.write(cloud_topic, make_cloud(
                    {"x": pts[..., 0], "y": pts[..., 1], "z": pts[..., 2]}, msg.header,
                    organised_shape=pts.shape[:2]), m.stamp_ns)
            elif m.topic == "/odom" and odom_child:
                odom = reader.deserialize(m)
                odom.child_frame_id = odom_child
                writer.write(m.topic, odom, m.stamp_ns)
            else:
                writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
    return out


def _mount_edges(xyz, pitch):
    body = matrix_to_quat(rpy_to_matrix(0.0, pitch, 0.0))
    return [("base_link", "camera_link", xyz, tuple(body)),
            ("camera_link", "camera_optical_frame", (0.0, 0.0, 0.0), OPTICAL_QUAT)]


def test_mount_read_from_a_two_hop_tf_static(tmp_path):
    bag = _copy_with_tf(tmp_path / "rec", _mount_edges((0.05, 0.0, 0.8), 0.4))
    mount, notes = mount_from_recording(bag, "base_link", "camera_optical_frame")
    assert notes == []
    assert mount is not None and mount.camera_frame == "camera_optical_frame"
    np.testing.assert_allclose(mount.xyz, (0.05, 0.0, 0.8), atol=1e-9)
    np.testing.assert_allclose(mount.rpy, (0.0, 0.4, 0.0), atol=1e-9)
    assert "0.800" in mount.describe() and "22.9" in mount.describe()


def test_bad_or_unconnected_transforms_give_no_mount_and_say_why(tmp_path):
    nan = [("base_link", "camera_link", (math.nan, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0)),
           ("camera_link", "camera_optical_frame", (0.0, 0.0, 0.0), OPTICAL_QUAT)]
    mount, notes = mount_from_recording(_copy_with_tf(tmp_path / "nan", nan, 2),
                                        "base_link", "camera_optical_frame")
    assert mount is None
    assert any("not a finite rigid transform" in n for n in notes)
    assert any("/tf_static does not connect base_link" in n for n in notes)
    # A recording without /tf_static: no mount, nothing to say.
    assert mount_from_recording(BAG, "base_link", "camera_optical_frame") == (None, [])


def test_detect_uses_the_recorded_mount_as_the_parameters_would(tmp_path, capsys):
    # 3 cm and 1.3 degrees off the sample's own mount: within what the floor lets stand.
    bag = _copy_with_tf(tmp_path / "rec", _mount_edges((0.0, 0.0, 1.13), 0.285))
    params = tmp_path / "mount.yaml"
    mount = {"camera_mount_xyz": [0.0, 0.0, 1.13], "camera_mount_rpy": [0.0, 0.285, 0.0]}
    params.write_text(yaml.safe_dump({"voxel_preprocessor": {"ros__parameters": mount},
                                      "structure_verifier": {"ros__parameters": mount}}))
    outs = {}
    for name, extra in (("recorded", []),
                        ("params", ["--camera-mount", "parameters", "--params", str(params)]),
                        ("default", ["--camera-mount", "parameters"])):
        out = tmp_path / f"{name}.jsonl"
        assert cli.main(["detect", str(bag), "-o", str(out), "--threads", "1", *extra]) == 0
        outs[name] = [json.loads(line) for line in out.read_text().splitlines()]
    err = capsys.readouterr().err
    assert "camera mount from /tf_static (base_link -> camera_optical_frame)" in err
    assert outs["recorded"] == outs["params"]
    assert len(outs["recorded"]) > 0
    assert outs["recorded"] != outs["default"]  # the mount did change what was seen


def test_launch_gives_the_mount_nodes_the_recorded_mount(tmp_path, capsys):
    bag = _copy_with_tf(tmp_path / "rec", _mount_edges((0.0, 0.1, 0.9), 0.2), 2)
    parser = argparse.ArgumentParser()
    launch.add_arguments(parser)
    specs = launch.plan(parser.parse_args(["--bag", str(bag), "--record",
                                           str(tmp_path / "out")]))
    by_kind = {s.executable: s for s in specs}
    for kind in launch.MOUNT_NODES:
        cmd = " ".join(by_kind[kind].command())
        assert "camera_mount_xyz:=[0.000000000, 0.100000000, 0.900000000]" in cmd
        assert "camera_mount_rpy:=[0.000000000, 0.200000000, 0.000000000]" in cmd
    assert "camera_mount" not in " ".join(by_kind["part_filter"].command())
    assert "camera_frame:=camera_optical_frame" in by_kind["recorder"].command()
    assert "camera mount from /tf_static" in capsys.readouterr().err
    plain = launch.plan(parser.parse_args(["--bag", str(bag), "--camera-mount", "parameters"]))
    assert not any("camera_mount" in " ".join(s.command()) for s in plain)


def test_the_odometry_frame_is_where_the_chain_starts(tmp_path):
    """Odometry of base_footprint, the camera on base_link 0.1 m above it: the mount is the
    camera's pose in base_footprint (the frame the poses are of)."""
    edges = [("base_footprint", "base_link", (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0)),
             *_mount_edges((0.0, 0.0, 1.0), 0.2618)]
    bag = _copy_with_tf(tmp_path / "rec", edges, 2, odom_child="base_footprint")
    mount, notes = mount_from_recording(bag, "base_link", "camera_optical_frame")
    assert notes == [] and mount is not None
    assert mount.base_frame == "base_footprint"
    np.testing.assert_allclose(mount.xyz, (0.0, 0.0, 1.1), atol=1e-9)
    # Odometry of a frame /tf_static does not know: the chain starts at base_frame.
    other = _copy_with_tf(tmp_path / "other", edges, 2, odom_child="chassis")
    mount, _ = mount_from_recording(other, "base_link", "camera_optical_frame")
    assert mount is not None and mount.base_frame == "base_link"
    np.testing.assert_allclose(mount.xyz, (0.0, 0.0, 1.0), atol=1e-9)


def test_detect_reads_clouds_from_another_topic(tmp_path, capsys):
    bag = _copy_with_tf(tmp_path / "rec", _mount_edges((0.0, 0.0, 1.1), 0.2618), 6,
                        cloud_topic="/depth/points")
    out = tmp_path / "o.jsonl"
    assert cli.main(["detect", str(bag), "-o", str(out), "--threads", "1",
                     "--cloud-topic", "/depth/points"]) == 0
    given = out.read_text()
    assert len(given.splitlines()) > 0
    # Its only PointCloud2 topic is taken without being named, and said.
    assert cli.main(["detect", str(bag), "-o", str(out), "--threads", "1"]) == 0
    assert out.read_text() == given
    assert ("PointCloud2 from /depth/points (the recording's only "
            "sensor_msgs/msg/PointCloud2 topic" in capsys.readouterr().err)
    assert cli.main(["detect", str(bag), "-o", str(out), "--threads", "1",
                     "--cloud-topic", "/nothing"]) == 2
    assert "no /nothing topic" in capsys.readouterr().err


def test_several_cloud_topics_and_none_of_the_contracts_name_are_refused(tmp_path, capsys):
    bag = tmp_path / "two"
    with BagReader(BAG) as reader, BagWriter(bag) as writer:
        for m in reader.messages():
            if m.topic == "/camera/points":
                writer.write_raw("/front/points", m.type_name, m.data, m.stamp_ns)
                writer.write_raw("/rear/points", m.type_name, m.data, m.stamp_ns)
            else:
                writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
    out = tmp_path / "o.jsonl"
    assert cli.main(["detect", str(bag), "-o", str(out), "--threads", "1"]) == 2
    err = capsys.readouterr().err
    assert ("no /camera/points topic of type sensor_msgs/msg/PointCloud2 and several others "
            "(/front/points, /rear/points)") in err
    assert "--cloud-topic" in err
    parser = argparse.ArgumentParser()
    launch.add_arguments(parser)
    with pytest.raises(ConfigError, match="several"):
        launch.plan(parser.parse_args(["--bag", str(bag)]))
    specs = launch.plan(parser.parse_args(["--bag", str(bag), "--cloud-topic", "/rear/points"]))
    player = " ".join(next(s for s in specs if s.executable == "bag_player").command())
    assert "/rear/points:=/camera/points" in player


def test_clouds_in_the_camera_link_frame_give_the_optical_frames_mount(tmp_path, capsys):
    """Clouds in camera_link itself (x forward, y left, z up: Gazebo's depth camera) with
    /tf_static base_link -> camera_link only: the mount is the optical frame's, and detect
    finds the very chairs of the same recording in camera_optical_frame."""
    body = matrix_to_quat(rpy_to_matrix(0.0, 0.2618, 0.0))
    link = [("base_link", "camera_link", (0.0, 0.0, 1.1), tuple(body))]
    bag = _copy_with_tf(tmp_path / "link", link, 10, cloud_axes=X_FORWARD)
    mount, notes = mount_from_recording(bag, "base_link", "camera_optical_frame")
    assert notes == [] and mount is not None
    assert mount.camera_frame == "camera_link" and mount.axes == X_FORWARD
    np.testing.assert_allclose(mount.xyz, (0.0, 0.0, 1.1), atol=1e-9)
    np.testing.assert_allclose(mount.rpy, (0.0, 0.2618, 0.0), atol=1e-9)
    assert "x forward, y left, z up" in mount.describe()
    # The recorder's /tf_static names camera_link with camera_link's own pose.
    frame = mount.frame_parameters()
    np.testing.assert_allclose(
        camera_mount_transform(frame["camera_mount_xyz"], frame["camera_mount_rpy"]),
        make_transform(rpy_to_matrix(0.0, 0.2618, 0.0), (0.0, 0.0, 1.1)), atol=1e-9)
    # Taken as optical (cloud_axes: optical), the chain's pose is camera_link's as it is.
    trusted, _ = mount_from_recording(bag, "base_link", "camera_optical_frame", axes="optical")
    assert trusted is not None and trusted.axes.is_optical
    assert trusted.parameters() == frame

    optical = _copy_with_tf(tmp_path / "optical", _mount_edges((0.0, 0.0, 1.1), 0.2618), 10)
    lines = {}
    for name, rec in (("link", bag), ("optical", optical)):
        out = tmp_path / f"{name}.jsonl"
        assert cli.main(["detect", str(rec), "-o", str(out), "--threads", "1"]) == 0
        lines[name] = out.read_text().splitlines()
    assert "the clouds' frame has axes x forward, y left, z up" in capsys.readouterr().err
    assert len(lines["link"]) == 10
    assert lines["link"] == lines["optical"]
    assert any(json.loads(line)["chairs"] for line in lines["link"])  # the sample's chair


def test_launch_gives_the_recorder_the_clouds_own_frame(tmp_path, capsys):
    body = matrix_to_quat(rpy_to_matrix(0.0, 0.20, 0.0))
    bag = _copy_with_tf(tmp_path / "rec", [("base_link", "camera_link", (0.0, 0.1, 0.9),
                                            tuple(body))], 2, cloud_axes=X_FORWARD)
    parser = argparse.ArgumentParser()
    launch.add_arguments(parser)
    specs = launch.plan(parser.parse_args(["--bag", str(bag), "--record",
                                           str(tmp_path / "out")]))
    by_kind = {s.executable: s for s in specs}
    for kind in ("voxel_preprocessor", "structure_verifier"):
        cmd = " ".join(by_kind[kind].command())
        assert "camera_mount_rpy:=[0.000000000, 0.200000000, 0.000000000]" in cmd
    assert "camera_frame:=camera_link" in by_kind["voxel_preprocessor"].command()
    recorder = " ".join(by_kind["recorder"].command())
    assert "camera_frame:=camera_link" in recorder
    assert recorder.count("camera_mount_rpy:=") == 1
    assert "camera_mount_rpy:=[0.000000000, 0.200000000, 0.000000000]" not in recorder
    assert "turned to optical" in capsys.readouterr().err
