"""Voxelisation and accumulation against brute force."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from chair_perception.core.voxels import (
    INDEX_MAX,
    VoxelAccumulator,
    VoxelFrame,
    pack_keys,
    unpack_keys,
    voxelize,
)

SIZE = np.array([0.015, 0.015, 0.07])


def brute_voxelize(points, size):
    c = Counter(tuple(int(np.floor(p[a] / size[a])) for a in range(3)) for p in points)
    keys = sorted(c)
    return np.array(keys, np.int32).reshape(-1, 3), np.array([c[k] for k in keys], np.int32)


def test_voxelize_matches_brute_force():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.3, -0.2, -0.5], [0.3, 0.2, 0.5], size=(3000, 3))
    ijk, counts = voxelize(pts, SIZE)
    want_ijk, want_counts = brute_voxelize(pts, SIZE)
    np.testing.assert_array_equal(ijk, want_ijk)
    np.testing.assert_array_equal(counts, want_counts)
    assert ijk.dtype == np.int32 and counts.dtype == np.int32
    assert counts.sum() == len(pts)


def test_voxel_boundaries_and_empty():
    pts = np.array([[0.0, 0.0, 0.0], [0.015, 0.0, 0.0], [-1e-9, 0.0, 0.0], [0.0149, 0.0, 0.069]])
    ijk, counts = voxelize(pts, SIZE)
    np.testing.assert_array_equal(ijk, [[-1, 0, 0], [0, 0, 0], [1, 0, 0]])
    np.testing.assert_array_equal(counts, [1, 2, 1])
    ijk, counts = voxelize(np.zeros((0, 3)), SIZE)
    assert ijk.shape == (0, 3) and counts.shape == (0,)
    with pytest.raises(ValueError):
        voxelize(np.array([[np.nan, 0.0, 0.0]]), SIZE)
    with pytest.raises(ValueError):
        voxelize(np.array([[1e6, 0.0, 0.0]]), SIZE)
    with pytest.raises(ValueError):
        voxelize(np.zeros((1, 3)), (0.0, 0.1, 0.1))


def test_key_packing_round_trip_and_order():
    rng = np.random.default_rng(1)
    ijk = rng.integers(-INDEX_MAX, INDEX_MAX, size=(1000, 3))
    np.testing.assert_array_equal(unpack_keys(pack_keys(ijk)), ijk)
    order = np.argsort(pack_keys(ijk))
    lex = np.lexsort((ijk[:, 2], ijk[:, 1], ijk[:, 0]))
    np.testing.assert_array_equal(order, lex)


def test_accumulator_keeps_exactly_last_k():
    rng = np.random.default_rng(2)
    clouds = [rng.uniform(-0.2, 0.2, size=(int(rng.integers(50, 400)), 3)) for _ in range(9)]
    acc = VoxelAccumulator(4, SIZE)
    for n, cloud in enumerate(clouds):
        acc.add_points(cloud)
        assert len(acc) == min(n + 1, 4)
        want = brute_voxelize(np.concatenate(clouds[max(0, n - 3): n + 1]), SIZE)
        got = acc.voxels()
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        for m in (2, 3, 7):
            keep = want[1] >= m
            got = acc.voxels(min_points_per_voxel=m)
            np.testing.assert_array_equal(got[0], want[0][keep])
            np.testing.assert_array_equal(got[1], want[1][keep])
            assert np.all(got[1] >= m)
    acc.clear()
    assert len(acc) == 0 and acc.voxels()[0].shape == (0, 3)


def test_accumulator_add_voxels_and_errors():
    acc = VoxelAccumulator(2, SIZE)
    acc.add_voxels([[0, 0, 0], [1, 0, 0], [0, 0, 0]], [1, 2, 3])
    acc.add_voxels([[1, 0, 0]], [5])
    ijk, counts = acc.voxels()
    np.testing.assert_array_equal(ijk, [[0, 0, 0], [1, 0, 0]])
    np.testing.assert_array_equal(counts, [4, 7])
    with pytest.raises(ValueError):
        VoxelAccumulator(0, SIZE)
    with pytest.raises(ValueError):
        acc.add_voxels([[0, 0, 0]], [1, 2])


def test_frame_from_centers_round_trip():
    rng = np.random.default_rng(3)
    ijk = np.unique(rng.integers(-50000, 50000, size=(5000, 3)), axis=0).astype(np.int32)
    counts = rng.integers(1, 1000, size=len(ijk)).astype(np.int32)
    factors = rng.dirichlet([1, 1, 1], size=len(ijk)).astype(np.float32)
    frame = VoxelFrame(12.5, SIZE, ijk, counts, factors)
    np.testing.assert_allclose(frame.centers_m, (ijk + 0.5) * SIZE)
    back = frame.to_float32_roundtrip()
    np.testing.assert_array_equal(back.ijk, frame.ijk)
    np.testing.assert_array_equal(back.counts, frame.counts)
    np.testing.assert_array_equal(back.shape_factors, frame.shape_factors)
    again = VoxelFrame.from_centers(12.5, SIZE, frame.centers_m, counts, factors)
    np.testing.assert_array_equal(again.ijk, ijk)
    assert back.stamp_s == 12.5 and len(back) == len(ijk)
    assert back.voxel_size_m.dtype == np.float64
    with pytest.raises(ValueError):
        VoxelFrame(0.0, SIZE, ijk, counts[:-1], factors)
    assert len(VoxelFrame.empty(1.0, SIZE)) == 0


def test_accumulator_with_empty_clouds():
    acc = VoxelAccumulator(3, SIZE)
    acc.add_points(np.zeros((0, 3)))
    acc.add_points(np.array([[0.01, 0.01, 0.01]]))
    acc.add_points(np.zeros((0, 3), np.float32))
    ijk, counts = acc.voxels()
    np.testing.assert_array_equal(ijk, [[0, 0, 0]])
    np.testing.assert_array_equal(counts, [1])


def test_weighted_support_keeps_by_support_and_counts_points():
    rng = np.random.default_rng(5)
    clouds = [rng.uniform(-0.1, 0.1, size=(300, 3)) for _ in range(3)]
    weights = [rng.uniform(0.5, 3.0, 300) for _ in range(3)]
    acc = VoxelAccumulator(3, SIZE)
    plain = VoxelAccumulator(3, SIZE)
    for cloud, w in zip(clouds, weights, strict=True):
        acc.add_points(cloud, w)
        plain.add_points(cloud)
    pts = np.concatenate(clouds)
    w = np.concatenate(weights)
    keys = np.floor(pts / np.asarray(SIZE)).astype(np.int64)
    support: dict[tuple[int, ...], float] = {}
    points: Counter[tuple[int, ...]] = Counter()
    for k, wk in zip(map(tuple, keys), w, strict=True):
        support[k] = support.get(k, 0.0) + wk
        points[k] += 1
    for m in (1, 2, 4):
        ijk, counts = acc.voxels(m)
        want = sorted(k for k, s in support.items() if s >= m - 1e-9)
        np.testing.assert_array_equal(ijk, np.array(want, dtype=np.int32).reshape(-1, 3))
        np.testing.assert_array_equal(counts, [points[k] for k in want])  # points, not support
    # weights of one are the plain count
    ones = VoxelAccumulator(3, SIZE)
    for cloud in clouds:
        ones.add_points(cloud, np.ones(len(cloud)))
    for m in (1, 3):
        for a, b in zip(ones.voxels(m), plain.voxels(m), strict=True):
            np.testing.assert_array_equal(a, b)


def test_weights_must_be_one_a_point_finite_and_positive():
    acc = VoxelAccumulator(2, SIZE)
    pts = np.zeros((3, 3))
    for bad in (np.ones(2), np.array([1.0, np.nan, 1.0]), np.array([1.0, 0.0, 1.0])):
        with pytest.raises(ValueError):
            acc.add_points(pts, bad)
    assert len(acc) == 0
