"""core.geometry against scipy's Rotation and analytic cases."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from chair_perception.core import geometry as g


def test_quaternion_matrix_round_trip(rng):
    q = Rotation.random(50, random_state=1).as_quat()  # x y z w
    for qi in q:
        m = g.quat_to_matrix(qi)
        np.testing.assert_allclose(m, Rotation.from_quat(qi).as_matrix(), atol=1e-12)
        back = g.matrix_to_quat(m)
        assert abs(abs(np.dot(back, qi)) - 1.0) < 1e-9


def test_rpy_matches_scipy():
    r = g.rpy_to_matrix(0.1, -0.4, 2.0)
    ref = Rotation.from_euler("xyz", [0.1, -0.4, 2.0]).as_matrix()  # extrinsic x, y, z
    np.testing.assert_allclose(r, ref, atol=1e-12)


def test_yaw_round_trip():
    for yaw in np.linspace(-3.1, 3.1, 13):
        assert g.quat_to_yaw(g.yaw_to_quat(yaw)) == pytest.approx(yaw)


def test_slerp_halfway_and_ends():
    q0 = g.yaw_to_quat(0.0)
    q1 = g.yaw_to_quat(1.0)
    assert g.quat_to_yaw(g.slerp(q0, q1, 0.5)) == pytest.approx(0.5)
    np.testing.assert_allclose(g.slerp(q0, q1, 0.0), q0, atol=1e-12)
    np.testing.assert_allclose(g.slerp(q0, -q1, 1.0), q1, atol=1e-12)  # shorter arc


def test_bad_quaternion_raises():
    with pytest.raises(ValueError):
        g.normalize_quaternion([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        g.normalize_quaternion([np.nan, 0.0, 0.0, 1.0])


def test_camera_mount_points_forward_and_down():
    t = g.camera_mount_transform([0.0, 0.0, 1.1], [0.0, np.deg2rad(15.0), 0.0])
    # The optical axis (z of the optical frame) points forward and 15 degrees down.
    axis = t[:3, :3] @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(axis, [np.cos(np.deg2rad(15)), 0.0, -np.sin(np.deg2rad(15))],
                               atol=1e-12)
    # Image x (right) is -y of base_link, image y (down) is mostly -z.
    np.testing.assert_allclose(t[:3, :3] @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], atol=1e-12)
    assert (t[:3, :3] @ [0.0, 1.0, 0.0])[2] < -0.9
    np.testing.assert_allclose(t[:3, 3], [0.0, 0.0, 1.1])


def test_transform_inverse(rng):
    r = Rotation.random(random_state=3).as_matrix()
    t = g.make_transform(r, [1.0, -2.0, 0.5])
    p = rng.normal(size=(20, 3))
    back = g.transform_points(g.invert_transform(t), g.transform_points(t, p))
    np.testing.assert_allclose(back, p, atol=1e-12)


def test_wrap_angle():
    np.testing.assert_allclose(g.wrap_angle([np.pi * 3, -np.pi * 3 + 0.1]), [-np.pi, -np.pi + 0.1])


def test_occupied_cells_count_what_a_segment_crosses() -> None:
    wall = np.mgrid[1.0:1.04:0.015, -0.5:0.5:0.015, 0.0:1.0:0.07].reshape(3, -1).T  # 7 cm tall
    cells = g.OccupiedCells(wall, 0.05, 0.07)
    start = np.array([0.0, 0.0, 0.5])
    gaps = g.OccupiedCells(wall, 0.05)                     # centres only: gaps between rows
    assert gaps.crossed(start, np.array([2.0, 0.0, 0.5]), 0.1) == 0
    assert cells.crossed(start, np.array([2.0, 0.0, 0.5]), 0.1) >= 1    # through the wall
    assert cells.crossed(start, np.array([1.02, 0.0, 0.5]), 0.1) == 0   # ends at the wall
    assert cells.crossed(start, np.array([0.0, 2.0, 0.5]), 0.1) == 0    # beside it
    assert cells.crossed(start, start, 0.0) == 0
    assert len(g.OccupiedCells(np.zeros((0, 3)), 0.05)) == 0
    with pytest.raises(ValueError, match="cell_m"):
        g.OccupiedCells(wall, 0.0)
    with pytest.raises(ValueError, match="height_m"):
        g.OccupiedCells(wall, 0.05, -0.1)


def _crossed_by_hand(points: np.ndarray, cell: float, height: float, start: np.ndarray,
                     end: np.ndarray, stop_before: float) -> int:
    """Distinct cells of the sampled segment holding (within half a voxel height) a point."""
    occupied = {tuple(k) for p in points
                for k in np.floor((p + np.array([[0.0, 0.0, dz] for dz in
                                                  np.linspace(-height / 2, height / 2, 9)]))
                                  / cell).astype(int)}
    length = np.linalg.norm(end - start) - stop_before
    hit = set()
    for s in np.arange(0.0, length, 0.5 * cell) if length > 0 else []:
        q = start + s / np.linalg.norm(end - start) * (end - start)
        if tuple(np.floor(q / cell).astype(int)) in occupied:
            hit.add(tuple(np.floor(q / cell).astype(int)))
    return len(hit)


def test_occupied_cells_count_many_segments_at_once() -> None:
    rng = np.random.default_rng(5)
    points = rng.uniform([0.0, -1.0, 0.0], [2.0, 1.0, 1.2], (400, 3))
    cells = g.OccupiedCells(points, 0.05)
    start = np.array([-0.5, 0.0, 1.1])
    ends = rng.uniform([0.5, -1.0, 0.0], [2.5, 1.0, 1.2], (60, 3))
    ends[0] = start  # a segment of length 0
    many = cells.crossed_many(start, ends, 0.2)
    assert many.shape == (60,) and many.max() >= 2
    assert list(many) == [cells.crossed(start, e, 0.2) for e in ends]
    assert list(many) == [_crossed_by_hand(points, 0.05, 0.0, start, e, 0.2) for e in ends]
    assert not g.OccupiedCells(np.zeros((0, 3)), 0.05).crossed_many(start, ends, 0.2).any()


def test_finite_rows_and_in_square_are_numpys_row_reductions(rng):
    pts = rng.normal(0.0, 1.0, (500, 3))
    pts[rng.integers(0, 500, 40), rng.integers(0, 3, 40)] = np.nan
    pts[rng.integers(0, 500, 10), rng.integers(0, 3, 10)] = np.inf
    pts[rng.integers(0, 500, 10), rng.integers(0, 3, 10)] = -np.inf
    np.testing.assert_array_equal(g.finite_rows(pts), np.isfinite(pts).all(axis=1))
    assert g.finite_rows(np.zeros((0, 3))).shape == (0,)
    centre = np.array([0.2, -0.3, 5.0])  # z is not read
    for half in (0.0, 0.5, 1.0, 3.0):
        ref = np.abs(pts[:, 0:2] - centre[None, 0:2]).max(axis=1) < half  # NaN: False
        np.testing.assert_array_equal(g.in_square(pts, centre, half), ref)
    edge = np.array([[0.75, -0.25], [0.25, 0.25], [0.74, 0.24]])  # on the edge: outside
    np.testing.assert_array_equal(g.in_square(edge, (0.25, -0.25), 0.5), [False, False, True])
