"""Shape factors of occupied voxels: linear, planar, spherical (first paper, section IV-A).

For every occupied voxel, the occupied voxels in a window of ``window_voxels`` (odd counts
along x, y, z, the voxel itself included) around it are taken as points at their centres in
metres; λ1 ≥ λ2 ≥ λ3 are the eigenvalues of their covariance (unweighted: occupancy, not point
counts — DESIGN 2.3 "covariance of the occupied voxel positions"). The factors are

- ``"sum"`` (equation 2, the papers' choice): r_l = (λ1−λ2)/Σ, r_p = 2(λ2−λ3)/Σ, r_s = 3λ3/Σ,
  Σ = λ1+λ2+λ3 (the 6λ3 of the second paper is a misprint: with 3λ3 the rows sum to one);
- ``"max"`` (equation 1): r_l = (λ1−λ2)/λ1, r_p = (λ2−λ3)/λ1, r_s = λ3/λ1;
- ``"volume"`` (equation 3): x_l = λ1/sqrt(λ2 λ3), x_p = sqrt(λ1 λ2)/λ3 are unbounded and both
  equal 1 for a sphere; they are mapped to rows that sum to one by
  r_l = (x_l−1)/D, r_p = (x_p−1)/D, r_s = 1/D with D = x_l + x_p − 1
  (a line gives r_l → 1, a plane r_p → 1, a sphere r_s = 1).

Eigenvalues are floored at ``EPSILON`` times Σ before any ratio. A voxel whose window holds
fewer than ``MIN_WINDOW_VOXELS`` occupied voxels, or whose covariance vanishes, has no
structure to speak of and gets the fallback (0, 0, 1) — purely spherical. The covariance is
the population one (1/n); the factors are ratios of eigenvalues and do not depend on that.

Speed: the window sums of the ten moments 1, i, j, k, ii, ij, ik, jj, jk, kk of the integer
voxel indices are computed exactly in int64 by a sweep along x over a small (y, z) table — a
summed-volume table that is sparse along x: the table holds, for the voxels inside the
current x-slab of the window, six moments (1, i, k, ii, ik, kk; those with j follow from the
row index) already summed over the z-window; each voxel enters and leaves it once (w_z cells)
and is queried once (w_y rows). That costs O(V · (2·w_z + w_y)) and memory
O(extent_y · extent_z), however large the scene's bounding box. The covariance numerator
n·Σab − Σa·Σb is exact in integers, so there is no cancellation; it is scaled to metres with
the voxel size, and the eigenvalues come from the closed trigonometric form (Smith 1961),
batched in numba.
:func:`shape_factors_reference` is a plain-numpy dense summed-volume-table path with
``numpy.linalg.eigvalsh``, used as the test oracle and the benchmark baseline.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.voxels import pack_keys

#: Feature order of every (V, 3) shape-factor array.
FEATURE_NAMES: tuple[str, str, str] = ("linear", "planar", "spherical")
#: Supported normalisations: equations 2, 1 and 3 of the first paper.
NORMALIZATIONS: tuple[str, str, str] = ("sum", "max", "volume")
#: Eigenvalues are floored at EPSILON · (λ1+λ2+λ3) before forming ratios.
EPSILON = 1e-10
#: Windows with fewer occupied voxels than this get the fallback (0, 0, 1).
MIN_WINDOW_VOXELS = 3
#: Fallback shape factors of a voxel without structure.
FALLBACK = (0.0, 0.0, 1.0)

_N_TABLE = 6  # table moments 1, i, k, ii, ik, kk (j ones follow from the row)
_NORM_CODE = {"sum": 0, "max": 1, "volume": 2}
_TWO_PI_3 = 2.0 * math.pi / 3.0


# --------------------------------------------------------------------------- validation


def _check_inputs(
    ijk: ArrayLike, voxel_size_m: ArrayLike, window_voxels: ArrayLike, normalization: str
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
    a = np.asarray(ijk)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"ijk must have shape (V, 3), got {a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"ijk must be integer voxel indices, got dtype {a.dtype}")
    size = np.asarray(voxel_size_m, dtype=np.float64).reshape(-1)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise ValueError(f"voxel_size_m must be 3 positive values, got {size.tolist()}")
    win = np.asarray(window_voxels).reshape(-1)
    if (
        win.shape != (3,)
        or not np.all(np.equal(np.mod(win, 1), 0))
        or np.any(win < 1)
        or np.any(win.astype(np.int64) % 2 == 0)
    ):
        raise ValueError(f"window_voxels must be 3 odd positive integers, got {win.tolist()}")
    if normalization not in _NORM_CODE:
        raise ValueError(
            f"normalization must be one of {', '.join(NORMALIZATIONS)}, got {normalization!r}"
        )
    return a.astype(np.int64, copy=False), size, win.astype(np.int64)


def _sorted_order(ijk: NDArray[np.int64]) -> NDArray[np.intp] | None:
    """None when ``ijk`` is strictly (i, j, k)-sorted, else the sorting permutation.

    Raises ``ValueError`` for duplicate voxels (they would be counted twice).
    """
    keys = pack_keys(ijk)
    d = np.diff(keys)
    if np.all(d > 0):
        return None
    order = np.argsort(keys, kind="stable")
    if np.any(np.diff(keys[order]) == 0):
        raise ValueError("ijk contains duplicate voxels")
    return order


# --------------------------------------------------------------------------- numba kernels


@numba.njit(cache=True, inline="always")
def _eig3(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float
) -> tuple[float, float, float]:
    """Eigenvalues λ1 ≥ λ2 ≥ λ3 of a symmetric 3×3 matrix, trigonometric closed form
    (Smith 1961); λ2, λ3 of positive semi-definite matrices refined from the invariants."""
    q = (a00 + a11 + a22) / 3.0
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    if p2 <= 1e-300:
        return q, q, q
    p = math.sqrt(p2 / 6.0)
    det = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    )
    r = det / (2.0 * p * p * p)
    if r <= -1.0:
        phi = math.pi / 3.0
    elif r >= 1.0:
        phi = 0.0
    else:
        phi = math.acos(r) / 3.0
    l1 = q + 2.0 * p * math.cos(phi)
    l3 = q + 2.0 * p * math.cos(phi + _TWO_PI_3)
    l2 = 3.0 * q - l1 - l3
    if l1 <= 0.0 or l3 < -1e-6 * l1:  # not positive semi-definite: no refinement
        return l1, l2, l3
    # The trigonometric λ2, λ3 carry errors of ~1e-8·λ1 near a double root (acos is steep at
    # ±1), which the volume factors would amplify. Recover them from the invariants instead:
    # λ2 + λ3 = tr − λ1 and λ2·λ3 = det/λ1 are accurate to rounding of the matrix entries.
    det_a = (
        a00 * (a11 * a22 - a12 * a12)
        - a01 * (a01 * a22 - a12 * a02)
        + a02 * (a01 * a12 - a11 * a02)
    )
    s = 3.0 * q - l1
    prod = det_a / l1
    disc = s * s - 4.0 * prod
    r2 = 0.5 * (s + math.sqrt(disc)) if disc > 0.0 else 0.5 * s
    if r2 <= 0.0:
        return l1, l2, l3
    r3 = prod / r2
    r3 = min(max(r3, 0.0), r2) if r3 == r3 else l3
    return l1, r2, r3


@numba.njit(cache=True)
def eigvalsh3(cov: NDArray[np.float64]) -> NDArray[np.float64]:
    """Batched eigenvalues of symmetric 3×3 matrices.

    Args:
        cov: (N, 3, 3) float64 symmetric matrices.

    Returns:
        (N, 3) float64 eigenvalues, descending (λ1 ≥ λ2 ≥ λ3).
    """
    n = cov.shape[0]
    out = np.empty((n, 3), np.float64)
    for v in range(n):
        c = cov[v]
        l1, l2, l3 = _eig3(c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2])
        out[v, 0] = l1
        out[v, 1] = l2
        out[v, 2] = l3
    return out


@numba.njit(cache=True, inline="always")
def _factors(l1: float, l2: float, l3: float, norm: int) -> tuple[float, float, float]:
    """Shape factors of descending eigenvalues (see the module docstring)."""
    l3 = max(l3, 0.0)
    l2 = max(l2, l3)
    l1 = max(l1, l2)
    total = l1 + l2 + l3
    if total <= 0.0:
        return 0.0, 0.0, 1.0
    floor = EPSILON * total
    g1 = max(l1, floor)
    g2 = max(l2, floor)
    g3 = max(l3, floor)
    if norm == 0:
        s = g1 + g2 + g3
        return (g1 - g2) / s, 2.0 * (g2 - g3) / s, 3.0 * g3 / s
    if norm == 1:
        return (g1 - g2) / g1, (g2 - g3) / g1, g3 / g1
    xl = g1 / math.sqrt(g2 * g3)
    xp = math.sqrt(g1 * g2) / g3
    d = xl + xp - 1.0
    return (xl - 1.0) / d, (xp - 1.0) / d, 1.0 / d


@numba.njit(cache=True)
def _sweep_chunk(
    ijk: NDArray[np.int64],
    q_begin: int,
    q_end: int,
    hx: int,
    hy: int,
    hz: int,
    n_j: int,
    n_k: int,
    sx: float,
    sy: float,
    sz: float,
    norm: int,
    out: NDArray[np.float32],
) -> None:
    """Shape factors of voxels ``q_begin:q_end`` of (i, j, k)-sorted ``ijk`` into ``out``.

    ``ijk`` holds non-negative indices with j < n_j and k < n_k. ``table[j, k]`` holds the
    moments 1, i, k, ii, ik, kk of the voxels with their i inside the current x-slab of the
    window, at y index j, summed over the z-window centred on k. The moments that involve j
    follow from the row index at query time (j is constant along a row), which saves four of
    the ten moments in every table update.
    """
    v_total = ijk.shape[0]
    table = np.zeros((n_j, n_k, _N_TABLE), np.int64)
    i_first = ijk[q_begin, 0]
    # First voxel that can lie in the window of voxel q_begin.
    add = q_begin
    while add > 0 and ijk[add - 1, 0] >= i_first - hx:
        add -= 1
    rem = add
    q = q_begin
    while q < q_end:
        i0 = ijk[q, 0]
        while add < v_total and ijk[add, 0] <= i0 + hx:
            _table_update(table, ijk[add, 0], ijk[add, 1], ijk[add, 2], hz, n_k, 1)
            add += 1
        while ijk[rem, 0] < i0 - hx:
            _table_update(table, ijk[rem, 0], ijk[rem, 1], ijk[rem, 2], hz, n_k, -1)
            rem += 1
        while q < q_end and ijk[q, 0] == i0:
            j = ijk[q, 1]
            k = ijk[q, 2]
            n = 0
            s_i = 0
            s_j = 0
            s_k = 0
            s_ii = 0
            s_ij = 0
            s_ik = 0
            s_jj = 0
            s_jk = 0
            s_kk = 0
            for jj in range(max(0, j - hy), min(n_j, j + hy + 1)):
                c = table[jj, k, 0]
                ti = table[jj, k, 1]
                tk = table[jj, k, 2]
                n += c
                s_i += ti
                s_k += tk
                s_ii += table[jj, k, 3]
                s_ik += table[jj, k, 4]
                s_kk += table[jj, k, 5]
                s_j += jj * c
                s_ij += jj * ti
                s_jj += jj * jj * c
                s_jk += jj * tk
            if n < MIN_WINDOW_VOXELS:
                out[q, 0] = 0.0
                out[q, 1] = 0.0
                out[q, 2] = 1.0
            else:
                # Exact integer covariance numerators n·Σab − Σa·Σb, then metres² / n².
                scale = 1.0 / (float(n) * float(n))
                c00 = float(n * s_ii - s_i * s_i) * (sx * sx * scale)
                c01 = float(n * s_ij - s_i * s_j) * (sx * sy * scale)
                c02 = float(n * s_ik - s_i * s_k) * (sx * sz * scale)
                c11 = float(n * s_jj - s_j * s_j) * (sy * sy * scale)
                c12 = float(n * s_jk - s_j * s_k) * (sy * sz * scale)
                c22 = float(n * s_kk - s_k * s_k) * (sz * sz * scale)
                tr = c00 + c11 + c22
                if tr <= 0.0:
                    out[q, 0] = 0.0
                    out[q, 1] = 0.0
                    out[q, 2] = 1.0
                else:
                    inv = 1.0 / tr  # conditioning only; the factors are scale invariant
                    l1, l2, l3 = _eig3(
                        c00 * inv, c01 * inv, c02 * inv, c11 * inv, c12 * inv, c22 * inv
                    )
                    rl, rp, rs = _factors(l1, l2, l3, norm)
                    out[q, 0] = rl
                    out[q, 1] = rp
                    out[q, 2] = rs
            q += 1


@numba.njit(cache=True, inline="always")
def _table_update(
    table: NDArray[np.int64], x: int, y: int, z: int, hz: int, n_k: int, sign: int
) -> None:
    """Add (sign 1) or remove (sign −1) one voxel's moments over its z-window."""
    m0 = sign
    m1 = sign * x
    m2 = sign * z
    m3 = sign * x * x
    m4 = sign * x * z
    m5 = sign * z * z
    for kk in range(max(0, z - hz), min(n_k, z + hz + 1)):
        table[y, kk, 0] += m0
        table[y, kk, 1] += m1
        table[y, kk, 2] += m2
        table[y, kk, 3] += m3
        table[y, kk, 4] += m4
        table[y, kk, 5] += m5


@numba.njit(cache=True, parallel=True)
def _sweep_parallel(
    ijk: NDArray[np.int64],
    bounds: NDArray[np.int64],
    hx: int,
    hy: int,
    hz: int,
    n_j: int,
    n_k: int,
    sx: float,
    sy: float,
    sz: float,
    norm: int,
    out: NDArray[np.float32],
) -> None:
    for c in numba.prange(bounds.shape[0] - 1):
        if bounds[c + 1] > bounds[c]:
            _sweep_chunk(
                ijk, bounds[c], bounds[c + 1], hx, hy, hz, n_j, n_k, sx, sy, sz, norm, out
            )


# --------------------------------------------------------------------------- public API


def shape_factors(
    ijk: ArrayLike,
    voxel_size_m: ArrayLike,
    window_voxels: ArrayLike = (21, 21, 15),
    normalization: str = "sum",
    *,
    threads: int = 1,
) -> NDArray[np.float32]:
    """Shape factors of every occupied voxel (first paper, section IV-A, equations 1–3).

    Args:
        ijk: (V, 3) integer indices of the occupied voxels, unique (any order; sorted by
            (i, j, k) is fastest — what :func:`~chair_perception.core.voxels.voxelize` gives).
        voxel_size_m: (3,) voxel edge lengths along x, y, z, metres.
        window_voxels: (3,) odd window extents along x, y, z, in voxels [21, 21, 15].
        normalization: ``"sum"`` (eq. 2), ``"max"`` (eq. 1) or ``"volume"`` (eq. 3, mapped
            to [0, 1] as described in the module docstring).
        threads: split the sweep into this many chunks along x run in parallel (numba
            threads); 1 runs it serially.

    Returns:
        (V, 3) float32 linear, planar, spherical factors, rows summing to one; voxels whose
        window holds fewer than ``MIN_WINDOW_VOXELS`` occupied voxels get (0, 0, 1).
    """
    a, size, win = _check_inputs(ijk, voxel_size_m, window_voxels, normalization)
    v = a.shape[0]
    out = np.empty((v, 3), np.float32)
    if v == 0:
        return out
    order = _sorted_order(a)
    sa = np.ascontiguousarray(a if order is None else a[order])
    hx, hy, hz = (int(w) // 2 for w in win)
    # Relative indices keep the integer moments small; gaps wider than the window are shrunk
    # so the (y, z) table stays small whatever the scene's extent.
    sa = np.ascontiguousarray(np.stack(
        [_compress_axis(sa[:, a], h) for a, h in enumerate((hx, hy, hz))], axis=1
    ))
    extent = int(sa.max()) + 1
    window_n = float(np.prod(win.astype(np.float64)))
    if (min(window_n, v) * extent) ** 2 >= 2.0**62:
        raise ValueError("voxel set too large for exact int64 window moments")
    n_j = int(sa[:, 1].max()) + 1
    n_k = int(sa[:, 2].max()) + 1
    norm = _NORM_CODE[normalization]
    if threads <= 1 or v < 1000:
        _sweep_chunk(sa, 0, v, hx, hy, hz, n_j, n_k, size[0], size[1], size[2], norm, out)
    else:
        bounds = _chunk_bounds(sa[:, 0], int(threads))
        _sweep_parallel(sa, bounds, hx, hy, hz, n_j, n_k, size[0], size[1], size[2], norm, out)
    if order is not None:
        unsorted = np.empty_like(out)
        unsorted[order] = out
        out = unsorted
    return out


def _compress_axis(values: NDArray[np.int64], half: int, max_extent: int = 2048) -> NDArray[
    np.int64
]:
    """Indices shifted to start at 0; when they span more than ``max_extent``, every gap
    between occupied values wider than 2·half + 1 is shrunk to 2·half + 1.

    Voxels no further apart than 2·half keep their exact difference (no wide gap lies between
    them) and voxels further apart stay further apart, so every window holds the same voxels
    with the same relative positions: the covariances are unchanged.
    """
    lo = values.min()
    rel = values - lo
    if int(rel.max()) < max_extent:
        return rel
    uniq, inverse = np.unique(rel, return_inverse=True)
    steps = np.minimum(np.diff(uniq), 2 * half + 1)
    return np.concatenate(([0], np.cumsum(steps)))[inverse.reshape(-1)]


def _chunk_bounds(i_sorted: NDArray[np.int64], chunks: int) -> NDArray[np.int64]:
    """Chunk starts (chunks+1,) at equal voxel counts, moved to the start of an x-slice."""
    v = i_sorted.shape[0]
    raw = (np.arange(chunks + 1) * v) // chunks
    bounds = np.searchsorted(i_sorted, i_sorted[np.minimum(raw, v - 1)], side="left")
    bounds[-1] = v
    return np.maximum.accumulate(bounds).astype(np.int64)


def factors_from_eigenvalues(
    eigenvalues: ArrayLike, normalization: str = "sum"
) -> NDArray[np.float64]:
    """Plain-numpy shape factors of descending eigenvalues (N, 3) -> (N, 3) float64.

    Same formulas, flooring and fallback as the numba kernel (module docstring).
    """
    if normalization not in _NORM_CODE:
        raise ValueError(
            f"normalization must be one of {', '.join(NORMALIZATIONS)}, got {normalization!r}"
        )
    lam = np.asarray(eigenvalues, dtype=np.float64).reshape(-1, 3)
    l3 = np.maximum(lam[:, 2], 0.0)
    l2 = np.maximum(lam[:, 1], l3)
    l1 = np.maximum(lam[:, 0], l2)
    total = l1 + l2 + l3
    floor = EPSILON * total
    g1, g2, g3 = np.maximum(l1, floor), np.maximum(l2, floor), np.maximum(l3, floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        if normalization == "sum":
            s = g1 + g2 + g3
            out = np.stack([(g1 - g2) / s, 2.0 * (g2 - g3) / s, 3.0 * g3 / s], axis=1)
        elif normalization == "max":
            out = np.stack([(g1 - g2) / g1, (g2 - g3) / g1, g3 / g1], axis=1)
        else:
            xl = g1 / np.sqrt(g2 * g3)
            xp = np.sqrt(g1 * g2) / g3
            d = xl + xp - 1.0
            out = np.stack([(xl - 1.0) / d, (xp - 1.0) / d, 1.0 / d], axis=1)
    out[total <= 0.0] = FALLBACK
    return out


def window_covariances_reference(
    ijk: ArrayLike, voxel_size_m: ArrayLike, window_voxels: ArrayLike = (21, 21, 15)
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Plain-numpy dense summed-volume tables: per voxel, the number n (V,) of occupied
    voxels in its window and the population covariance (V, 3, 3) of their centres, metres².

    Memory is a few dense int64 grids over the voxels' bounding box plus the window.
    """
    a, size, win = _check_inputs(ijk, voxel_size_m, window_voxels, "sum")
    v = a.shape[0]
    if v == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3, 3))
    half = win // 2
    rel = a - a.min(axis=0)
    shape = tuple(int(e) for e in rel.max(axis=0) + 1)
    # Box [c - h, c + h] in the prefix table P (one leading zero plane an axis):
    # sum = Σ± P[hi or lo corners] with lo = max(c - h, 0), hi = min(c + h + 1, extent).
    lo = np.maximum(rel - half, 0)
    hi = np.minimum(rel + half + 1, np.asarray(shape))
    coords = [rel[:, 0], rel[:, 1], rel[:, 2]]
    values = [np.ones(v, np.int64), *coords]
    values += [coords[a_] * coords[b_] for a_ in range(3) for b_ in range(a_, 3)]
    sums = np.empty((len(values), v), np.int64)
    grid = np.zeros(shape, np.int64)
    prefix = np.zeros(tuple(s + 1 for s in shape), np.int64)
    for m, val in enumerate(values):
        grid[rel[:, 0], rel[:, 1], rel[:, 2]] = val
        prefix[1:, 1:, 1:] = grid.cumsum(0).cumsum(1).cumsum(2)
        total = np.zeros(v, np.int64)
        for cx in (0, 1):
            for cy in (0, 1):
                for cz in (0, 1):
                    ix = hi[:, 0] if cx else lo[:, 0]
                    iy = hi[:, 1] if cy else lo[:, 1]
                    iz = hi[:, 2] if cz else lo[:, 2]
                    sign = 1 if (cx + cy + cz) % 2 == 1 else -1
                    total += sign * prefix[ix, iy, iz]
        sums[m] = total
    n = sums[0]
    s1 = sums[1:4]
    s2 = sums[4:]
    cov = np.zeros((v, 3, 3))
    idx = 0
    for a_ in range(3):
        for b_ in range(a_, 3):
            num = (n * s2[idx] - s1[a_] * s1[b_]).astype(np.float64)
            with np.errstate(divide="ignore", invalid="ignore"):
                c = num * size[a_] * size[b_] / (n.astype(np.float64) ** 2)
            cov[:, a_, b_] = c
            cov[:, b_, a_] = c
            idx += 1
    return n, cov


def shape_factors_reference(
    ijk: ArrayLike,
    voxel_size_m: ArrayLike,
    window_voxels: ArrayLike = (21, 21, 15),
    normalization: str = "sum",
) -> NDArray[np.float32]:
    """Plain-numpy :func:`shape_factors`: dense summed-volume tables + ``eigvalsh``."""
    n, cov = window_covariances_reference(ijk, voxel_size_m, window_voxels)
    if n.size == 0:
        return np.zeros((0, 3), np.float32)
    lam = np.linalg.eigvalsh(cov)[:, ::-1]
    out = factors_from_eigenvalues(lam, normalization)
    out[n < MIN_WINDOW_VOXELS] = FALLBACK
    return out.astype(np.float32)


def warmup(threads: int = 1) -> None:
    """Compile (or load from the cache) the numba kernels of this module and of the voxel
    accumulator; the parallel sweep only when ``threads`` > 1. Call at node start."""
    from chair_perception.core import voxels

    voxels.warmup()
    rng = np.random.default_rng(0)
    ijk = np.unique(rng.integers(0, 12, size=(1200, 3)), axis=0).astype(np.int32)
    size = (0.015, 0.015, 0.07)
    for norm in NORMALIZATIONS:
        shape_factors(ijk, size, (5, 5, 3), norm)
    if threads > 1:
        shape_factors(ijk, size, (5, 5, 3), "sum", threads=threads)
    eigvalsh3(np.eye(3)[None])
