"""The camera mount the floor shows: height, pitch and roll from the floor plane."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from chair_perception.core.camera import CameraModel
from chair_perception.core.floor import FloorFit, fit_floor, mount_from_floor
from chair_perception.core.geometry import camera_mount_transform, invert_transform

PAPER_XYZ, PAPER_RPY = (0.0, 0.0, 1.1), (0.0, 0.2618, 0.0)


def _scene_cloud(xyz, rpy, rng, n=6000):
    """Points a camera at mount (xyz, rpy) sees: the floor ahead, a table top 0.72 m high
    larger than the floor's share of the view, a wall; 1 cm noise; optical frame."""
    floor = np.column_stack([rng.uniform(1.0, 4.5, n), rng.uniform(-1.5, 1.5, n),
                             np.zeros(n)])
    top = np.column_stack([rng.uniform(1.2, 2.6, 2 * n), rng.uniform(-0.8, 0.8, 2 * n),
                           np.full(2 * n, 0.72)])
    wall = np.column_stack([np.full(n, 4.5), rng.uniform(-1.5, 1.5, n), rng.uniform(0, 2, n)])
    base = np.vstack([floor, top, wall]) + rng.normal(0.0, 0.01, (4 * n, 3))
    t = invert_transform(camera_mount_transform(xyz, rpy))
    return (base @ t[:3, :3].T + t[:3, 3]).astype(np.float32)


@pytest.mark.parametrize("xyz,rpy", [((0.0, 0.0, 0.8), (0.0, 0.4363, 0.0)),
                                     ((0.1, 0.0, 1.4), (0.02, 0.349, 0.3)),
                                     ((0.0, 0.2, 1.0), (0.1, 0.4, 0.8)),
                                     ((0.0, 0.0, 0.6), (0.0, 0.1745, 0.0))])
def test_the_floor_gives_the_height_and_tilt_of_a_mount_far_from_the_assumed_one(xyz, rpy):
    rng = np.random.default_rng(3)
    prior = camera_mount_transform(PAPER_XYZ, PAPER_RPY)
    fits = [fit_floor(_scene_cloud(xyz, rpy, rng), prior, rng) for _ in range(6)]
    assert all(isinstance(f, FloorFit) for f in fits)
    mount = mount_from_floor(fits, (xyz[0], xyz[1], 1.1), (0.0, 0.2618, rpy[2]))
    assert mount is not None
    assert mount.xyz[2] == pytest.approx(xyz[2], abs=0.01)
    assert mount.xyz[:2] == pytest.approx(xyz[:2], abs=1e-9)  # the floor cannot tell x, y
    assert mount.rpy[1] == pytest.approx(rpy[1], abs=math.radians(0.5))
    assert mount.rpy[0] == pytest.approx(rpy[0], abs=math.radians(0.5))
    assert mount.rpy[2] == rpy[2]  # the yaw as assumed, whatever the roll
    assert mount.clouds == 6 and abs(mount.height_change_m) == pytest.approx(
        abs(1.1 - xyz[2]), abs=0.01)


def test_no_floor_no_fit_and_too_few_clouds_no_mount():
    rng = np.random.default_rng(0)
    prior = camera_mount_transform(PAPER_XYZ, PAPER_RPY)
    # Only a wall ahead: no level plane below the camera.
    wall = np.column_stack([rng.uniform(-1, 1, 3000), rng.uniform(-0.5, 0.5, 3000),
                            np.full(3000, 2.0)]).astype(np.float32)
    assert fit_floor(wall, prior, rng) is None
    assert fit_floor(np.full((10, 10, 3), np.nan, np.float32), prior, rng) is None
    cloud = _scene_cloud(PAPER_XYZ, PAPER_RPY, rng)
    fits = [fit_floor(cloud, prior, rng) for _ in range(3)]
    assert mount_from_floor([f for f in fits if f is not None], PAPER_XYZ, PAPER_RPY) is None


def _recording(tmp_path: Path, name: str, xyz, rpy, *, tf: bool) -> Path:
    from chair_perception.io.bags import BagReader
    from chair_perception.tools.simulate import write_recording

    out = tmp_path / name
    write_recording(out, scene="cafeteria", seed=20001, frames=8, rate_hz=15.0,
                    camera=CameraModel(width=88, height=72), mount_xyz=xyz, mount_rpy=rpy)
    if tf:
        return out
    bare = tmp_path / f"{name}_bare"
    assert _script("without_mount").main([str(out), str(bare)]) == 0
    with BagReader(out, typestore_types=True) as reader:
        assert "/tf_static" in reader.topics
    with BagReader(bare, typestore_types=True) as reader:
        assert "/tf_static" not in reader.topics
    assert (bare / "ground_truth.json").is_file()
    return bare


def _with_mount(rec: Path, out: Path, t_base_optical: np.ndarray) -> Path:
    """A copy of ``rec`` whose /tf_static says ``t_base_optical`` (base_link ->
    camera_optical_frame), without /tf."""
    from chair_perception.io.bags import BagReader, BagWriter
    from chair_perception.io.tf_static import STATIC_TF_TOPIC, tf_message_cdr

    with BagReader(rec, typestore_types=True) as reader, BagWriter(out) as writer:
        for m in reader.messages():
            if m.topic == STATIC_TF_TOPIC:
                writer.write_raw(m.topic, m.type_name, tf_message_cdr(
                    [("base_link", "camera_optical_frame", t_base_optical)], m.stamp_ns),
                    m.stamp_ns)
            elif m.topic != "/tf":
                writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
    return out


def _script(name: str):
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(name, root / "scripts" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_recording_without_a_mount_takes_the_floors_where_the_parameters_are_off(tmp_path):
    pytest.importorskip("rclpy")
    from chair_perception.io.tf_static import choose_mount

    low = _recording(tmp_path, "low", (0.0, 0.0, 0.8), (0.0, 0.4363, 0.0), tf=False)
    mount, notes = choose_mount(low, "base_link", "camera_optical_frame", PAPER_XYZ, PAPER_RPY)
    assert mount is not None and mount.source == "floor"
    assert mount.xyz[2] == pytest.approx(0.8, abs=0.02)
    assert mount.rpy[1] == pytest.approx(0.4363, abs=math.radians(1.0))
    assert any("camera mount from the floor" in n and "disagree" in n for n in notes)
    # The parameters when asked for, the floor's when asked for.
    assert choose_mount(low, "base_link", "camera_optical_frame", PAPER_XYZ, PAPER_RPY,
                        "parameters") == (None, [])
    # A recording at the parameters' own mount keeps them: the floor agrees.
    paper = _recording(tmp_path, "paper", PAPER_XYZ, PAPER_RPY, tf=False)
    mount, notes = choose_mount(paper, "base_link", "camera_optical_frame", PAPER_XYZ,
                                PAPER_RPY)
    assert mount is None and notes == []
    forced, _ = choose_mount(paper, "base_link", "camera_optical_frame", PAPER_XYZ,
                             PAPER_RPY, "floor")
    assert forced is not None and forced.xyz[2] == pytest.approx(1.1, abs=0.02)


def test_a_recorded_mount_the_floor_contradicts_is_kept_and_warned_about(tmp_path):
    pytest.importorskip("rclpy")
    from chair_perception.io.tf_static import choose_mount

    rec = _recording(tmp_path, "right", (0.0, 0.0, 0.8), (0.0, 0.4363, 0.0), tf=True)
    mount, notes = choose_mount(rec, "base_link", "camera_optical_frame", PAPER_XYZ, PAPER_RPY)
    assert mount is not None and mount.source == "tf_static" and mount.xyz[2] == 0.8
    assert not any("warning" in n for n in notes)
    # A recording whose /tf_static says 1.1 m for a camera 0.8 m high.
    wrong = _with_mount(rec, tmp_path / "wrong", camera_mount_transform(PAPER_XYZ, PAPER_RPY))
    mount, notes = choose_mount(wrong, "base_link", "camera_optical_frame", PAPER_XYZ,
                                PAPER_RPY)
    assert mount is not None and mount.xyz[2] == 1.1  # the recording's word stands
    assert any(n.startswith("warning: the floor") and "check the recording's camera mount"
               in n for n in notes)


def test_a_base_frame_above_the_floor_takes_the_floors_height(tmp_path):
    """/tf_static with the camera 0.9 m over a base_link that the robot's planar odometry
    holds at z = 0, 0.2 m above the floor (at the wheels' axle): every height of the
    pipeline is the floor's, so the camera is taken 1.1 m high, the tilt as recorded."""
    pytest.importorskip("rclpy")
    from chair_perception.io.tf_static import choose_mount

    rec = _recording(tmp_path, "rec", PAPER_XYZ, PAPER_RPY, tf=True)
    raised = _with_mount(rec, tmp_path / "raised",
                         camera_mount_transform((0.0, 0.0, 0.9), PAPER_RPY))
    mount, notes = choose_mount(raised, "base_link", "camera_optical_frame", PAPER_XYZ,
                                PAPER_RPY)
    assert mount is not None and mount.source == "tf_static"
    assert mount.xyz[2] == pytest.approx(1.1, abs=0.02)
    assert mount.rpy == pytest.approx(PAPER_RPY, abs=1e-9)
    assert any("the camera's height is taken from the floor" in n for n in notes)
