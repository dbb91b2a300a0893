"""The simulator: determinism, odometry drift, in-view flags, ground-truth JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from chair_perception.core.camera import CameraModel
from chair_perception.core.geometry import invert_transform
from chair_perception.core.ground_truth import load_ground_truth
from chair_perception.core.robot import RobotConfig, simulate_trajectory
from chair_perception.core.scenes import (
    Scene,
    build_scene,
    cabinet,
    make_plane,
    place,
)
from chair_perception.core.scenes import chair_four_leg_solid as chair_gen
from chair_perception.core.simulation import SimConfig, Simulator

SMALL = CameraModel(width=88, height=72)
CFG = SimConfig(frame_rate_hz=2.0, duration_s=12.0)


def test_same_seed_same_frames_in_any_order() -> None:
    a = Simulator.from_seed("cafeteria", 5, camera=SMALL, config=CFG)
    b = Simulator.from_seed("cafeteria", 5, camera=SMALL, config=CFG)
    fa = [a.frame(k) for k in (0, 3, 7)]
    fb = [b.frame(k) for k in (7, 3, 0)][::-1]
    for x, y in zip(fa, fb, strict=True):
        assert x.stamp_s == y.stamp_s
        assert x.points_optical.tobytes() == y.points_optical.tobytes()
        assert x.intensity.tobytes() == y.intensity.tobytes()
        np.testing.assert_array_equal(x.odom_T_odom_base, y.odom_T_odom_base)
        assert x.in_view == y.in_view
    # Noise differs between frames and between seeds.
    c = Simulator.from_seed("cafeteria", 6, camera=SMALL, config=CFG)
    assert fa[0].points_optical.tobytes() != c.frame(0).points_optical.tobytes()


def test_frame_contents_and_frames() -> None:
    sim = Simulator.from_seed("single_chair", 1, camera=SMALL, config=CFG)
    f = sim.frame(2)
    assert f.points_optical.shape == (72, 88, 3) and f.points_optical.dtype == np.float32
    assert f.stamp_s == pytest.approx(1.0 + 2 / 2.0)
    # world -> odom chains with the true pose to the odometry pose.
    np.testing.assert_allclose(f.T_odom_world @ f.true_T_world_base, f.odom_T_odom_base,
                               atol=1e-12)
    assert sim.frame_count == 24
    # Valid points are in front of the camera, within range.
    z = f.points_optical[..., 2]
    assert np.nanmin(z) > 0 and np.nanmax(np.linalg.norm(f.points_optical, axis=-1)) <= 7.5


def test_odometry_samples_cover_every_frame_stamp() -> None:
    sim = Simulator.from_seed("single_chair", 2, camera=SMALL,
                              config=SimConfig(frame_rate_hz=3.0, odom_rate_multiple=3,
                                               duration_s=5.0))
    stamps = []
    for k in range(sim.frame_count):
        samples = sim.odometry_for_frame(k)
        assert samples[-1].stamp_s == sim.frame_stamp(k)
        stamps += [s.stamp_s for s in samples]
    assert np.all(np.diff(stamps) > 0)
    np.testing.assert_allclose(np.diff(stamps), 1 / 9.0, atol=1e-9)
    between = sim.odometry_between(sim.frame_stamp(1), sim.frame_stamp(2))
    assert [s.stamp_s for s in between] == [s.stamp_s for s in sim.odometry_for_frame(2)]
    s = sim.odometry_sample(4)
    t = s.stamp_s - 1.0
    np.testing.assert_allclose(s.T_odom_base, sim.odom_T_odom_base(s.stamp_s), atol=1e-12)
    assert t > 0


def test_odometry_drift_grows_but_stays_bounded() -> None:
    robot = RobotConfig()
    early, late = [], []
    for seed in range(8):
        scene = build_scene("random", np.random.default_rng(seed))
        traj = simulate_trajectory(scene, robot, 20.0, np.random.default_rng(100 + seed))
        start = np.array(scene.start_pose)
        c, s = np.cos(start[2]), np.sin(start[2])
        rel = traj.true_xyyaw[:, :2] - start[:2]
        true_in_odom = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]],
                                1)
        err = np.linalg.norm(traj.odom_xyyaw[:, :2] - true_in_odom, axis=1)
        dist = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(rel, axis=0), axis=1))])
        assert err[0] == 0.0
        assert np.all(err <= 0.1 * dist + 0.05)  # bounded: well under 10 % of the path
        n = len(err)
        early.append(err[n // 10])
        late.append(err[-1])
        assert dist[-1] > 1.0  # the robot did drive
    assert np.mean(late) > 2 * np.mean(early) > 0


def test_robot_keeps_off_the_furniture() -> None:
    robot = RobotConfig()
    for name in ("cafeteria", "dining_set", "office", "no_chair"):
        scene = build_scene(name, np.random.default_rng(3))
        traj = simulate_trajectory(scene, robot, 25.0, np.random.default_rng(0))
        for fp in scene.footprints:
            assert fp.distance_to(traj.true_xyyaw[:, :2]).min() > 0.3
        speed = traj.velocity[:, 0]
        assert speed.max() <= robot.speed_mps + 1e-9 and speed.max() > 0.2


def _custom_scene(with_wall: bool) -> Scene:
    """A chair 3 m ahead of the robot, optionally hidden behind a cabinet."""
    rng = np.random.default_rng(0)
    chair = place(chair_gen(rng), 3.0, 0.0, np.pi, 0)
    furniture = [chair]
    if with_wall:
        big = place(cabinet(rng), 1.6, 0.0, 0.0, 1)
        # A wide, tall cabinet right in front: replace it with a bigger one.
        from chair_perception.core.scenes import Furniture, make_box

        box = make_box((1.6, 0.0, 0.9), (0.3, 2.5, 1.8)).with_object(1)
        furniture.append(Furniture(big.truth, (box,), big.footprint))
    return Scene("custom", (make_plane((0, 0, 0), (0, 0, 1)),), tuple(furniture),
                 (0.0, 0.0, 0.0), (3.0, 0.0), (2.0, 0.0), (5.0, 5.0))


def test_in_view_flags() -> None:
    robot = RobotConfig(speed_mps=0.01)  # nearly still
    cfg = SimConfig(frame_rate_hz=1.0, duration_s=2.0)
    rng = np.random.default_rng(0)
    seen = Simulator(_custom_scene(False), SMALL, robot, rng, cfg).frame(0)
    assert seen.in_view == (0,)
    assert seen.visible_pixels[0] > 50
    hidden = Simulator(_custom_scene(True), SMALL, robot, np.random.default_rng(0), cfg).frame(0)
    assert 0 not in hidden.in_view and 1 in hidden.in_view
    # Camera turned backwards: nothing in view.
    back = SimConfig(frame_rate_hz=1.0, duration_s=2.0, camera_mount_rpy=(0.0, 0.26, 3.1))
    away = Simulator(_custom_scene(False), SMALL, robot, np.random.default_rng(0), back).frame(0)
    assert away.in_view == ()


def test_ground_truth_json_round_trip(tmp_path) -> None:
    sim = Simulator.from_seed("dining_set", 9, camera=SMALL, config=CFG)
    frames = [sim.frame(k).truth() for k in range(3)]
    path = tmp_path / "ground_truth.json"
    sim.save_ground_truth(path, frames)
    data = json.loads(path.read_text())
    assert {"scene", "seed", "camera", "mount", "objects", "frames"} <= set(data)
    assert data["scene"] == "dining_set" and data["seed"] == 9
    assert data["camera"]["width"] == 88
    assert set(data["frames"][0]) == {"stamp", "T_odom_world", "true_pose", "odom_pose",
                                      "in_view"}
    assert set(data["objects"][0]) == {"id", "kind", "design", "position", "yaw", "parts"}
    gt = load_ground_truth(tmp_path)
    assert gt.scene == "dining_set" and gt.mount_xyz == (0.0, 0.0, 1.1)
    assert len(gt.objects) == len(sim.objects)
    for a, b in zip(gt.objects, sim.objects, strict=True):
        assert a.to_json() == b.to_json()
    for a, b in zip(gt.frames, frames, strict=True):
        assert a.to_json() == b.to_json()
    # Objects in odom: T_odom_world applied, yaw turned with it.
    f = gt.frames[2]
    obj = gt.objects_in_odom(f)[1]
    p = f.T_odom_world @ np.append(gt.objects[1].position_m, 1.0)
    np.testing.assert_allclose(obj.position_m, p[:3])
    T = invert_transform(f.T_odom_world)
    back = obj.transformed(T)
    assert back.yaw_rad == pytest.approx(gt.objects[1].yaw_rad)
    # Same inputs, same bytes.
    path2 = tmp_path / "again.json"
    sim.save_ground_truth(path2, frames)
    assert path.read_bytes() == path2.read_bytes()
    with pytest.raises(ValueError):
        (tmp_path / "bad.json").write_text("[1, 2]")
        load_ground_truth(tmp_path / "bad.json")


def test_simulate_tool_writes_a_recording(tmp_path) -> None:
    pytest.importorskip("rclpy")
    from chair_perception.io.bags import BagReader
    from chair_perception.io.pointcloud import read_fields, read_xyz
    from chair_perception.tools.simulate import write_recording

    out = tmp_path / "rec"
    counts = write_recording(out, scene="single_chair", seed=4, frames=3, rate_hz=2.0,
                             camera=SMALL)
    assert counts == {"/clock": 5, "/odom": 5, "/camera/points": 3, "/tf": 5, "/tf_static": 1}
    # The mount on /tf_static, the odometry on /tf (rosbags decodes tf2_msgs).
    from chair_perception.io.tf_static import mount_from_recording

    mount, notes = mount_from_recording(out, "base_link", "camera_optical_frame")
    assert notes == [] and mount is not None
    cfg = SimConfig()
    # The very numbers of the parameters: detect gives the same chairs either way.
    assert mount.xyz == tuple(cfg.camera_mount_xyz)
    assert mount.rpy == tuple(cfg.camera_mount_rpy)
    with BagReader(out, topics=["/tf", "/odom"], typestore_types=True) as tf_reader:
        pairs = {}
        for m in tf_reader.messages():
            if m.topic == "/tf":
                ts = tf_reader.deserialize_typestore(m).transforms[0]
                assert (ts.header.frame_id, ts.child_frame_id) == ("odom", "base_link")
                pairs.setdefault(m.stamp_ns, {})["tf"] = ts.transform.translation.x
            else:
                msg = tf_reader.deserialize(m)
                pairs.setdefault(m.stamp_ns, {})["odom"] = msg.pose.pose.position.x
        assert len(pairs) == 5
        assert all(p["tf"] == pytest.approx(p["odom"]) for p in pairs.values())
    reader = BagReader(out, topics=["/clock", "/odom", "/camera/points"])
    msgs = list(reader.messages())
    clouds = [m for m in msgs if m.topic == "/camera/points"]
    odom = [m.stamp_ns for m in msgs if m.topic == "/odom"]
    assert all(c.stamp_ns in odom for c in clouds)  # every cloud stamp has odometry
    cloud = reader.deserialize(clouds[1])
    assert cloud.header.frame_id == "camera_optical_frame"
    xyz = read_xyz(cloud)
    assert xyz.shape == (72, 88, 3)
    sim = Simulator.from_seed("single_chair", 4, camera=SMALL,
                              config=SimConfig(frame_rate_hz=2.0, duration_s=1.5 + 1e-6))
    np.testing.assert_array_equal(xyz, sim.frame(1).points_optical)
    assert read_fields(cloud, ["intensity"])["intensity"].shape == (72, 88)
    gt = load_ground_truth(out)
    assert [f.stamp_s for f in gt.frames] == [1.0, 1.5, 2.0]


def test_simulated_mount_reaches_tf_static_and_the_cloud(tmp_path) -> None:
    pytest.importorskip("rclpy")
    from chair_perception.io.tf_static import mount_from_recording
    from chair_perception.tools.simulate import write_recording

    out = tmp_path / "low"
    write_recording(out, scene="single_chair", seed=4, frames=2, rate_hz=2.0, camera=SMALL,
                    mount_xyz=(0.0, 0.05, 0.8), mount_rpy=(0.0, 0.4363, 0.0))
    mount, _ = mount_from_recording(out, "base_link", "camera_optical_frame")
    assert mount is not None
    assert mount.xyz == (0.0, 0.05, 0.8) and mount.rpy == (0.0, 0.4363, 0.0)
    gt = load_ground_truth(out)
    assert gt.mount_xyz == (0.0, 0.05, 0.8)


def test_simulate_writes_clouds_in_the_camera_link_frame_as_gazebo_does(tmp_path) -> None:
    """--cloud-axes x-forward: the same rays in camera_link (x forward, y left, z up), whose
    /tf_static pose gives back the optical mount once the clouds' axes are read."""
    pytest.importorskip("rclpy")
    from chair_perception.core.cloud_axes import X_FORWARD
    from chair_perception.io.bags import BagReader
    from chair_perception.io.pointcloud import read_xyz
    from chair_perception.io.tf_static import mount_from_recording, static_transforms
    from chair_perception.tools.cli import main

    clouds = {}
    for axes in ("optical", "x-forward"):
        out = tmp_path / axes
        assert main(["simulate", "--scene", "single_chair", "--seed", "4", "--frames", "2",
                     "--width", "88", "--height", "72", "--cloud-axes", axes,
                     "--output", str(out), "--quiet"]) == 0
        with BagReader(out, topics=["/camera/points"]) as reader:
            clouds[axes] = [reader.deserialize(m) for m in reader.messages()]
    assert clouds["x-forward"][0].header.frame_id == "camera_link"
    for a, b in zip(clouds["optical"], clouds["x-forward"], strict=True):
        np.testing.assert_array_equal(X_FORWARD.to_optical(read_xyz(b)), read_xyz(a))
    edges, _ = static_transforms(tmp_path / "x-forward")
    assert [(p, c) for p, c, _ in edges] == [("base_link", "camera_link")]
    mount, _ = mount_from_recording(tmp_path / "x-forward", "base_link",
                                    "camera_optical_frame")
    assert mount is not None and mount.axes == X_FORWARD
    assert mount.xyz == (0.0, 0.0, 1.1) and mount.rpy == (0.0, 0.2618, 0.0)
    assert (load_ground_truth(tmp_path / "x-forward").to_json()
            == load_ground_truth(tmp_path / "optical").to_json())


def test_simulate_writes_unorganised_clouds_of_the_valid_points(tmp_path) -> None:
    pytest.importorskip("rclpy")
    from chair_perception.io.bags import BagReader
    from chair_perception.io.pointcloud import read_fields, read_xyz
    from chair_perception.tools.cli import main

    clouds = {}
    for name, extra in (("organised", []), ("unorganised", ["--unorganised"])):
        assert main(["simulate", "--scene", "single_chair", "--seed", "4", "--frames", "2",
                     "--width", "88", "--height", "72", *extra,
                     "--output", str(tmp_path / name), "--quiet"]) == 0
        with BagReader(tmp_path / name, topics=["/camera/points"]) as reader:
            clouds[name] = [reader.deserialize(m) for m in reader.messages()]
    for a, b in zip(clouds["organised"], clouds["unorganised"], strict=True):
        assert b.height == 1 and b.is_dense
        pts = read_xyz(a).reshape(-1, 3)
        valid = np.isfinite(pts).all(axis=1)
        np.testing.assert_array_equal(read_xyz(b)[0], pts[valid])
        np.testing.assert_array_equal(read_fields(b, ["intensity"])["intensity"][0],
                                      read_fields(a, ["intensity"])["intensity"].ravel()[valid])


def test_simulate_takes_the_cameras_field_of_view(tmp_path) -> None:
    pytest.importorskip("rclpy")
    import math

    from chair_perception.core.preprocess import cloud_focal_px
    from chair_perception.io.bags import BagReader
    from chair_perception.io.pointcloud import read_xyz
    from chair_perception.tools.cli import main

    out = tmp_path / "wide"
    assert main(["simulate", "--scene", "single_chair", "--seed", "4", "--frames", "2",
                 "--width", "88", "--height", "72", "--hfov-deg", "70", "--vfov-deg", "55",
                 "--output", str(out), "--quiet"]) == 0
    with BagReader(out, topics=["/camera/points"]) as reader:
        cloud = reader.deserialize(next(iter(reader.messages())))
    fx = 44 / math.tan(math.radians(35.0))
    fy = 36 / math.tan(math.radians(27.5))
    assert cloud_focal_px(read_xyz(cloud)) == pytest.approx(math.sqrt(fx * fy), rel=0.02)
    assert main(["simulate", "--scene", "single_chair", "--frames", "2", "--hfov-deg", "0",
                 "--output", str(tmp_path / "bad"), "--quiet"]) == 2
