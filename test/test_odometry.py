"""Odometry buffer: interpolation, slerp, coverage, ordering, bad samples."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from chair_perception.core.geometry import quat_to_yaw, yaw_to_quat
from chair_perception.core.odometry import OdometryBuffer
from chair_perception.errors import OdometryError


def constant_turn(t, v=0.5, w=0.4):
    """Unicycle at constant speed and turn rate: pose (x, y, yaw) at time t."""
    yaw = w * t
    return np.array([v / w * np.sin(yaw), v / w * (1 - np.cos(yaw)), 0.0]), yaw


def test_linear_motion_interpolation_exact():
    buf = OdometryBuffer(max_interpolation_gap_s=0.5)
    for t in np.arange(0.0, 2.0, 0.1):
        buf.add(t, [1.0 + 0.3 * t, -0.2 * t, 0.0], yaw_to_quat(0.7))
    for t in (0.0, 0.05, 0.333, 1.07, 1.9):
        pose = buf.pose_at(t)
        assert pose is not None
        np.testing.assert_allclose(pose[:3, 3], [1.0 + 0.3 * t, -0.2 * t, 0.0], atol=1e-12)
        np.testing.assert_allclose(quat_to_yaw_of(pose), 0.7, atol=1e-12)


def quat_to_yaw_of(pose):
    return np.arctan2(pose[1, 0], pose[0, 0])


def test_constant_turn_heading_exact():
    buf = OdometryBuffer(max_age_s=10.0, max_interpolation_gap_s=0.5)
    for t in np.arange(0.0, 3.0, 0.2):
        p, yaw = constant_turn(t)
        buf.add(t, p, yaw_to_quat(yaw))
    for t in (0.1, 0.55, 2.71):
        pose = buf.pose_at(t)
        assert pose is not None
        np.testing.assert_allclose(quat_to_yaw_of(pose), 0.4 * t, atol=1e-9)
        # position is linear between samples: chord of the arc
        t0 = np.floor(t / 0.2 + 1e-9) * 0.2
        p0, _ = constant_turn(t0)
        p1, _ = constant_turn(t0 + 0.2)
        u = (t - t0) / 0.2
        np.testing.assert_allclose(pose[:3, 3], p0 + u * (p1 - p0), atol=1e-9)


def test_slerp_matches_scipy_for_general_rotations():
    rng = np.random.default_rng(0)
    rots = Rotation.random(2, random_state=1)
    q = rots.as_quat()  # x y z w
    buf = OdometryBuffer(max_interpolation_gap_s=2.0)
    buf.add(0.0, np.zeros(3), q[0])
    buf.add(1.0, np.ones(3), q[1])
    ref = Slerp([0.0, 1.0], rots)
    for u in rng.uniform(0, 1, 10):
        pose = buf.pose_at(float(u))
        assert pose is not None
        np.testing.assert_allclose(pose[:3, :3], ref([u]).as_matrix()[0], atol=1e-9)


def test_no_far_extrapolation_and_status():
    buf = OdometryBuffer(max_interpolation_gap_s=0.2, max_extrapolation_s=0.02)
    assert buf.status(1.0) == "missing" and buf.pose_at(1.0) is None
    buf.add(1.0, [0.0, 0.0, 0.0], yaw_to_quat(0.0))
    buf.add(1.1, [0.1, 0.0, 0.0], yaw_to_quat(0.0))
    assert buf.status(0.9) == "stale" and buf.pose_at(0.9) is None
    assert buf.status(1.15) == "wait" and buf.pose_at(1.15) is None
    assert buf.status(1.11) == "ok"
    pose = buf.pose_at(1.11)  # short extrapolation continues the motion
    assert pose is not None
    np.testing.assert_allclose(pose[0, 3], 0.11, atol=1e-12)
    buf.add(1.6, [0.6, 0.0, 0.0], yaw_to_quat(0.0))  # gap 0.5 s > 0.2 s
    assert buf.status(1.3) == "stale" and buf.pose_at(1.3) is None
    assert buf.newest_stamp_s == 1.6 and buf.age_s(2.0) == pytest.approx(0.4)


def test_odometry_at_the_gap_limit_covers_epoch_stamps():
    """A 5 Hz odometry with wall-clock stamps: its samples are 0.2 s apart in nanoseconds,
    but as float seconds near 1.8e9 only to within 0.24 µs, either way. Every stamp between
    them is covered, under the 0.2 s gap limit; one in a longer gap is not, and the gap is
    told."""
    buf = OdometryBuffer(max_age_s=10.0, max_interpolation_gap_s=0.2)
    t0 = 1_798_000_000_123_456_789
    for k in range(20):
        buf.add((t0 + k * 200_000_000) * 1e-9, [0.1 * k, 0.0, 0.0], yaw_to_quat(0.0))
    gaps = np.diff([(t0 + k * 200_000_000) * 1e-9 for k in range(20)])
    assert np.any(gaps > 0.2)  # float rounding: some gaps are over the limit as floats
    for k in range(19):
        t = (t0 + k * 200_000_000 + 66_666_667) * 1e-9
        assert buf.status(t) == "ok", k
        assert buf.pose_at(t)[0, 3] == pytest.approx(0.1 * k + 0.0333333, abs=1e-4)
        assert buf.gap_s(t) == pytest.approx(0.2, abs=1e-6)
    buf.add((t0 + 19 * 200_000_000 + 300_000_000) * 1e-9, [2.2, 0.0, 0.0], yaw_to_quat(0.0))
    late = (t0 + 19 * 200_000_000 + 100_000_000) * 1e-9
    assert buf.status(late) == "stale" and buf.gap_s(late) == pytest.approx(0.3, abs=1e-6)
    assert buf.gap_s(t0 * 1e-9 - 1.0) is None


def test_out_of_order_inserted_or_dropped():
    buf = OdometryBuffer(max_age_s=1.0, max_interpolation_gap_s=0.15)
    buf.add(0.0, [0.0, 0.0, 0.0], yaw_to_quat(0.0))
    buf.add(0.2, [0.2, 0.0, 0.0], yaw_to_quat(0.0))
    assert buf.status(0.1) == "stale"
    assert buf.add(0.1, [0.1, 0.0, 0.0], yaw_to_quat(0.0))  # late but inside: inserted
    assert buf.status(0.05) == "ok"
    assert buf.pose_at(0.15)[0, 3] == pytest.approx(0.15)
    assert not buf.add(0.1, [5.0, 0.0, 0.0], yaw_to_quat(0.0))  # duplicate stamp
    buf.add(5.0, [5.0, 0.0, 0.0], yaw_to_quat(0.0))
    assert not buf.add(0.3, [0.3, 0.0, 0.0], yaw_to_quat(0.0))  # older than the age window
    assert len(buf) == 1  # the rest aged out


def test_bounded_memory():
    buf = OdometryBuffer(max_age_s=1.0, max_samples=50)
    for n in range(10000):
        buf.add(n * 0.001, [0.0, 0.0, 0.0], yaw_to_quat(0.0))
    assert len(buf) == 50


@pytest.mark.parametrize(
    "position, quat",
    [
        ([np.nan, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]),
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.5, 0.5]),
        ([0.0, 0.0, 0.0], [np.nan, 0.0, 0.0, 1.0]),
        ([0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
    ],
)
def test_bad_samples_rejected(position, quat):
    buf = OdometryBuffer()
    with pytest.raises(OdometryError):
        buf.add(0.0, position, quat)
    with pytest.raises(OdometryError):
        buf.add(float("nan"), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    assert len(buf) == 0


def test_clear():
    buf = OdometryBuffer()
    buf.add(0.0, [0.0, 0.0, 0.0], yaw_to_quat(0.3))
    buf.clear()
    assert len(buf) == 0 and buf.newest_stamp_s is None and buf.status(0.0) == "missing"
    buf.add(-5.0, [0.0, 0.0, 0.0], yaw_to_quat(0.3))  # any time after a clear
    assert quat_to_yaw(yaw_to_quat(0.3)) == pytest.approx(quat_to_yaw_of(buf.pose_at(-5.0)))
