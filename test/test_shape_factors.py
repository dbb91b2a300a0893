"""Shape factors against brute-force np.cov + eigvalsh over the same window (oracle)."""

from __future__ import annotations

import numpy as np
import pytest

from chair_perception.core.shape_factors import (
    EPSILON,
    FALLBACK,
    MIN_WINDOW_VOXELS,
    NORMALIZATIONS,
    eigvalsh3,
    factors_from_eigenvalues,
    shape_factors,
    shape_factors_reference,
    window_covariances_reference,
)

SIZE = np.array([0.015, 0.015, 0.07])


def brute_force(ijk, size, window, normalization):
    """Per voxel: neighbours by explicit comparison, np.cov (bias=True), eigvalsh."""
    ijk = np.asarray(ijk)
    half = np.asarray(window) // 2
    centres = (ijk + 0.5) * size
    out = np.empty((len(ijk), 3))
    for v in range(len(ijk)):
        inside = np.all(np.abs(ijk - ijk[v]) <= half, axis=1)
        if inside.sum() < MIN_WINDOW_VOXELS:
            out[v] = FALLBACK
            continue
        cov = np.cov(centres[inside].T, bias=True)
        lam = np.linalg.eigvalsh(cov)[::-1]
        l1, l2, l3 = np.maximum(lam, 0.0)
        total = l1 + l2 + l3
        if total <= 0:
            out[v] = FALLBACK
            continue
        g1, g2, g3 = (max(x, EPSILON * total) for x in (l1, l2, l3))
        if normalization == "sum":
            s = g1 + g2 + g3
            out[v] = [(g1 - g2) / s, 2 * (g2 - g3) / s, 3 * g3 / s]
        elif normalization == "max":
            out[v] = [(g1 - g2) / g1, (g2 - g3) / g1, g3 / g1]
        else:
            xl, xp = g1 / np.sqrt(g2 * g3), np.sqrt(g1 * g2) / g3
            d = xl + xp - 1
            out[v] = [(xl - 1) / d, (xp - 1) / d, 1 / d]
    return out


def random_voxels(rng, n, extent):
    ijk = np.unique(rng.integers(0, extent, size=(n, 3)), axis=0)
    return ijk[rng.permutation(len(ijk))].astype(np.int32)


@pytest.mark.parametrize("normalization", NORMALIZATIONS)
@pytest.mark.parametrize("window", [(5, 5, 3), (7, 3, 5), (21, 21, 15), (1, 1, 1)])
def test_random_sets_match_brute_force(normalization, window):
    rng = np.random.default_rng(7)
    ijk = random_voxels(rng, 600, (25, 20, 12))
    got = shape_factors(ijk, SIZE, window, normalization)
    want = brute_force(ijk, SIZE, window, normalization)
    assert got.dtype == np.float32 and got.shape == (len(ijk), 3)
    # volume factors amplify eigenvalue rounding through the ratios; still tight
    np.testing.assert_allclose(got, want, atol=2e-5 if normalization == "volume" else 1e-5)
    np.testing.assert_allclose(got.sum(axis=1), 1.0, atol=1e-5)
    ref = shape_factors_reference(ijk, SIZE, window, normalization)
    np.testing.assert_allclose(ref, want, atol=2e-5)


def test_threads_agree_with_serial():
    rng = np.random.default_rng(3)
    ijk = random_voxels(rng, 5000, (60, 40, 15))
    a = shape_factors(ijk, SIZE, (9, 9, 5))
    b = shape_factors(ijk, SIZE, (9, 9, 5), threads=2)
    c = shape_factors(ijk, SIZE, (9, 9, 5), threads=7)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)


def test_covariances_reference_match_np_cov():
    rng = np.random.default_rng(11)
    ijk = random_voxels(rng, 300, (15, 15, 8))
    n, cov = window_covariances_reference(ijk, SIZE, (5, 7, 3))
    centres = (ijk + 0.5) * SIZE
    for v in range(0, len(ijk), 7):
        inside = np.all(np.abs(ijk - ijk[v]) <= [2, 3, 1], axis=1)
        assert n[v] == inside.sum()
        if inside.sum() > 1:
            np.testing.assert_allclose(cov[v], np.cov(centres[inside].T, bias=True), atol=1e-15)


def test_window_edges_and_far_coordinates():
    """Voxels at the bounding-box faces, negative and large indices, two far clusters."""
    rng = np.random.default_rng(5)
    a = random_voxels(rng, 200, (8, 8, 4)) - np.array([4, 4, 2])
    b = random_voxels(rng, 200, (8, 8, 4)) + np.array([100000, -90000, 300])
    ijk = np.concatenate([a, b]).astype(np.int32)
    got = shape_factors(ijk, SIZE, (21, 21, 15))
    np.testing.assert_allclose(got, brute_force(ijk, SIZE, (21, 21, 15), "sum"), atol=1e-5)


def test_line_plane_blob():
    size = np.array([0.015, 0.015, 0.07])
    line = np.stack([np.full(20, 3), np.full(20, 4), np.arange(20)], axis=1)
    plane = np.stack(np.meshgrid(np.arange(15), np.arange(15), [2], indexing="ij"), -1)
    plane = plane.reshape(-1, 3)
    # a blob isotropic in metres: 5x5 in x, y (7.5 cm) and ~2 in z (14 cm) is not; use cubes
    blob = np.stack(np.meshgrid(np.arange(15), np.arange(15), np.arange(3), indexing="ij"), -1)
    blob = blob.reshape(-1, 3)
    for norm in NORMALIZATIONS:
        r = shape_factors(line, size, (21, 21, 15), norm)
        assert np.all(r[:, 0] > 0.999), norm
        r = shape_factors(plane, size, (31, 31, 3), norm)
        assert np.all(r[:, 1] > 0.999), norm
    # A full cube of voxels, covariance in metres: isotropic when the cube is isotropic in m.
    cube = np.stack(np.meshgrid(np.arange(7), np.arange(7), np.arange(7), indexing="ij"), -1)
    r = shape_factors(cube.reshape(-1, 3), np.array([0.02, 0.02, 0.02]), (21, 21, 21))
    assert np.all(r[:, 2] > 0.999)
    # the elongated voxels make an index cube a flat slab in metres
    r = shape_factors(blob, size, (31, 31, 7), "sum")
    assert r.shape == (len(blob), 3)


def test_fallback_for_sparse_windows():
    ijk = np.array([[0, 0, 0], [1, 0, 0], [50, 50, 50]], np.int32)
    r = shape_factors(ijk, SIZE, (5, 5, 3))
    np.testing.assert_array_equal(r, np.tile(FALLBACK, (3, 1)).astype(np.float32))
    assert shape_factors(np.zeros((0, 3), np.int32), SIZE).shape == (0, 3)


def test_order_invariance_and_errors():
    rng = np.random.default_rng(2)
    ijk = random_voxels(rng, 400, (20, 20, 10))
    perm = rng.permutation(len(ijk))
    a = shape_factors(ijk, SIZE, (7, 7, 5))
    b = shape_factors(ijk[perm], SIZE, (7, 7, 5))
    np.testing.assert_array_equal(a[perm], b)
    with pytest.raises(ValueError, match="duplicate"):
        shape_factors(np.concatenate([ijk, ijk[:1]]), SIZE)
    with pytest.raises(ValueError, match="odd"):
        shape_factors(ijk, SIZE, (4, 5, 5))
    with pytest.raises(ValueError, match="normalization"):
        shape_factors(ijk, SIZE, normalization="median")
    with pytest.raises(TypeError):
        shape_factors(ijk.astype(float), SIZE)
    with pytest.raises(ValueError):
        shape_factors(ijk, (0.01, 0.0, 0.01))


def test_closed_form_eigenvalues_match_eigvalsh():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(2000, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2)
    # degenerate cases: repeated eigenvalues, rank one and two, zero, diagonal
    u = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    special = [np.zeros((3, 3)), np.eye(3), np.diag([3.0, 1.0, 1.0]), np.diag([2.0, 2.0, 0.0]),
               u @ np.diag([5.0, 0.0, 0.0]) @ u.T, u @ np.diag([1.0, 1.0, 1e-9]) @ u.T]
    cov = np.concatenate([cov, np.array(special)])
    got = eigvalsh3(cov)
    want = np.linalg.eigvalsh(cov)[:, ::-1]
    scale = np.maximum(want[:, :1], 1e-300)
    np.testing.assert_allclose(got / scale, want / scale, atol=1e-7)


def test_factors_from_eigenvalues_rows_sum_to_one():
    rng = np.random.default_rng(4)
    lam = np.sort(rng.exponential(size=(500, 3)), axis=1)[:, ::-1]
    lam[:10, 1:] = 0.0
    for norm in NORMALIZATIONS:
        r = factors_from_eigenvalues(lam, norm)
        assert np.all(r >= -1e-12) and np.all(r <= 1 + 1e-12)
        np.testing.assert_allclose(r.sum(axis=1), 1.0, atol=1e-9)
    np.testing.assert_array_equal(factors_from_eigenvalues(np.zeros((1, 3))), [FALLBACK])


def test_closed_form_indefinite_matrices():
    rng = np.random.default_rng(9)
    a = rng.normal(size=(500, 3, 3))
    sym = a + np.swapaxes(a, 1, 2)
    np.testing.assert_allclose(eigvalsh3(sym), np.linalg.eigvalsh(sym)[:, ::-1], atol=1e-9)


def test_far_apart_clusters_keep_the_table_small():
    """Clusters kilometres apart: gap compression gives the same factors as each alone."""
    rng = np.random.default_rng(8)
    a = random_voxels(rng, 400, (20, 20, 10))
    b = random_voxels(rng, 400, (20, 20, 10))
    far = np.concatenate([a, b + np.array([300000, -400000, 5000])]).astype(np.int32)
    got = shape_factors(far, SIZE, (21, 21, 15))
    np.testing.assert_allclose(got[: len(a)], shape_factors(a, SIZE, (21, 21, 15)), atol=1e-6)
    np.testing.assert_allclose(got[len(a):], shape_factors(b, SIZE, (21, 21, 15)), atol=1e-6)
