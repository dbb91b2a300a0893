"""Quantisation of registered points into voxels and accumulation over the last K clouds.

First paper, section III: the last K registered clouds [K = 5] are quantised into voxels
elongated along z [15 × 15 × 70 mm]; voxels with fewer than n points [3] are dropped.

Voxel ``(i, j, k)`` of size ``s`` (metres, (3,)) spans ``[ijk * s, (ijk + 1) * s)`` in ``odom``;
its centre is ``(ijk + 0.5) * s``. Voxel indices are packed into one int64 key a voxel
(21 bits an axis, see :func:`pack_keys`), so sorting keys sorts voxels lexicographically by
``(i, j, k)`` and set operations are plain integer sorts.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Bits of one axis in a packed voxel key; indices must lie in [-2**20, 2**20).
KEY_BITS = 21
_OFFSET = 1 << (KEY_BITS - 1)
_MASK = (1 << KEY_BITS) - 1
#: Smallest and largest voxel index a key can hold (about ±15.7 km at 15 mm).
INDEX_MIN = -_OFFSET
INDEX_MAX = _OFFSET - 1


def _as_voxel_size(voxel_size_m: ArrayLike) -> NDArray[np.float64]:
    size = np.asarray(voxel_size_m, dtype=np.float64).reshape(-1)
    if size.size == 1:
        size = np.repeat(size, 3)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise ValueError(f"voxel_size_m must be 3 positive finite values, got {size.tolist()}")
    return size


@dataclass(frozen=True)
class VoxelFrame:
    """One accumulated, quantised voxel set in odom. Voxel (i,j,k) spans
    [ijk*voxel_size_m, (ijk+1)*voxel_size_m); centre = (ijk + 0.5) * voxel_size_m.

    Attributes:
        stamp_s: stamp of the newest cloud in the set, seconds.
        voxel_size_m: (3,) float64 voxel edge lengths along x, y, z of ``odom``, metres.
        ijk: (V, 3) int32 voxel indices, unique, sorted lexicographically by (i, j, k)
            when made by the preprocessor.
        counts: (V,) int32 points in the voxel over the accumulated clouds.
        shape_factors: (V, 3) float32 linear, planar, spherical (rows sum to one for every
            normalisation, see :mod:`chair_perception.core.shape_factors`).
    """

    stamp_s: float
    voxel_size_m: NDArray[np.float64]
    ijk: NDArray[np.int32]
    counts: NDArray[np.int32]
    shape_factors: NDArray[np.float32]

    def __post_init__(self) -> None:
        size = _as_voxel_size(self.voxel_size_m)
        ijk = np.ascontiguousarray(self.ijk, dtype=np.int32).reshape(-1, 3)
        counts = np.ascontiguousarray(self.counts, dtype=np.int32).reshape(-1)
        factors = np.ascontiguousarray(self.shape_factors, dtype=np.float32).reshape(-1, 3)
        if not (len(ijk) == len(counts) == len(factors)):
            raise ValueError(
                f"VoxelFrame arrays disagree: ijk {len(ijk)}, counts {len(counts)}, "
                f"shape_factors {len(factors)} rows"
            )
        object.__setattr__(self, "stamp_s", float(self.stamp_s))
        object.__setattr__(self, "voxel_size_m", size)
        object.__setattr__(self, "ijk", ijk)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "shape_factors", factors)

    def __len__(self) -> int:
        return int(self.ijk.shape[0])

    @functools.cached_property
    def centers_m(self) -> NDArray[np.float64]:
        """(V, 3) float64 voxel centres in odom, metres (computed once, read-only)."""
        c = (self.ijk.astype(np.float64) + 0.5) * self.voxel_size_m
        c.flags.writeable = False
        return c

    @staticmethod
    def from_centers(
        stamp_s: float,
        voxel_size_m: ArrayLike,
        centers_m: ArrayLike,
        counts: ArrayLike,
        shape_factors: ArrayLike,
    ) -> VoxelFrame:
        """Rebuild a frame from voxel centres (e.g. the float32 x, y, z of ``/voxels``).

        ``ijk = floor(centers_m / voxel_size_m)``, computed in float64; exact for centres of
        voxels within ±2**20 indices even after a float32 round trip. ``counts`` may be float
        (the ``count`` field of ``/voxels``); it is rounded.
        """
        size = _as_voxel_size(voxel_size_m)
        centers = np.asarray(centers_m, dtype=np.float64).reshape(-1, 3)
        ijk = np.floor(centers / size).astype(np.int32)
        cnt = np.rint(np.asarray(counts, dtype=np.float64)).astype(np.int32).reshape(-1)
        return VoxelFrame(stamp_s, size, ijk, cnt, np.asarray(shape_factors, np.float32))

    def to_float32_roundtrip(self) -> VoxelFrame:
        """The frame a subscriber of ``/voxels`` reconstructs (float32 centres and counts)."""
        return VoxelFrame.from_centers(
            self.stamp_s,
            self.voxel_size_m,
            self.centers_m.astype(np.float32),
            self.counts.astype(np.float32),
            self.shape_factors.astype(np.float32),
        )

    @staticmethod
    def empty(stamp_s: float, voxel_size_m: ArrayLike) -> VoxelFrame:
        """A frame without voxels."""
        return VoxelFrame(
            stamp_s,
            _as_voxel_size(voxel_size_m),
            np.zeros((0, 3), np.int32),
            np.zeros(0, np.int32),
            np.zeros((0, 3), np.float32),
        )


def warmup() -> None:
    """Compile (or load from the cache) the numba kernels of this module."""
    acc = VoxelAccumulator(2, (0.1, 0.1, 0.1))
    pts = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.3]])
    acc.add_points(pts)
    acc.add_points(pts.astype(np.float32), np.array([1.0, 2.0]))
    acc.voxels(1)


def pack_keys(ijk: ArrayLike) -> NDArray[np.int64]:
    """Pack voxel indices (V, 3) into int64 keys (V,); key order is (i, j, k) lexicographic.

    Raises ``ValueError`` for indices outside [INDEX_MIN, INDEX_MAX].
    """
    a = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    if a.size and (a.min() < INDEX_MIN or a.max() > INDEX_MAX):
        raise ValueError(
            f"voxel indices must lie in [{INDEX_MIN}, {INDEX_MAX}]; got "
            f"[{int(a.min())}, {int(a.max())}] (points too far from the origin)"
        )
    a = a + _OFFSET
    return (a[:, 0] << (2 * KEY_BITS)) | (a[:, 1] << KEY_BITS) | a[:, 2]


def unpack_keys(keys: ArrayLike) -> NDArray[np.int32]:
    """Inverse of :func:`pack_keys`: int64 keys (V,) -> int32 voxel indices (V, 3)."""
    k = np.asarray(keys, dtype=np.int64).reshape(-1)
    out = np.empty((k.size, 3), dtype=np.int32)
    out[:, 0] = (k >> (2 * KEY_BITS)) - _OFFSET
    out[:, 1] = ((k >> KEY_BITS) & _MASK) - _OFFSET
    out[:, 2] = (k & _MASK) - _OFFSET
    return out


@numba.njit(cache=True)
def _point_keys(points: NDArray[np.floating], size: NDArray[np.float64]) -> tuple[
    NDArray[np.int64], int
]:
    """Keys of points (P, 3); status 0 ok, 1 non-finite point, 2 index out of range."""
    n = points.shape[0]
    keys = np.empty(n, np.int64)
    for p in range(n):
        key = 0
        for a in range(3):
            x = float(points[p, a]) / size[a]
            if not np.isfinite(x):
                return keys, 1
            f = math.floor(x)
            if f < INDEX_MIN or f > INDEX_MAX:
                return keys, 2
            key = (key << KEY_BITS) | (int(f) + _OFFSET)
        keys[p] = key
    return keys, 0


@numba.njit(cache=True)
def _run_lengths(sorted_keys: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Unique keys and their multiplicities of a sorted key array."""
    n = sorted_keys.shape[0]
    uniq = np.empty(n, np.int64)
    counts = np.empty(n, np.int64)
    m = -1
    for p in range(n):
        if m < 0 or sorted_keys[p] != uniq[m]:
            m += 1
            uniq[m] = sorted_keys[p]
            counts[m] = 1
        else:
            counts[m] += 1
    return uniq[: m + 1].copy(), counts[: m + 1].copy()


@numba.njit(cache=True)
def _merge_counts(
    ka: NDArray[np.int64], ca: NDArray[np.int64], sa: NDArray[np.float64],
    kb: NDArray[np.int64], cb: NDArray[np.int64], sb: NDArray[np.float64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Union of two sorted unique key arrays, summing the counts and supports of common keys.

    Branch-free merge (the comparisons are unpredictable): an index advances by the truth
    value of "its key is the smallest", with a sentinel key (and count 0) past each end.
    Keys never reach the sentinel: packed keys are below 2**63 − 1.
    """
    na, nb = ka.shape[0], kb.shape[0]
    sentinel = np.iinfo(np.int64).max
    a = np.empty(na + 1, np.int64)
    a[:na] = ka
    a[na] = sentinel
    b = np.empty(nb + 1, np.int64)
    b[:nb] = kb
    b[nb] = sentinel
    wa = np.zeros(na + 1, np.int64)
    wa[:na] = ca
    wb = np.zeros(nb + 1, np.int64)
    wb[:nb] = cb
    ua = np.zeros(na + 1, np.float64)
    ua[:na] = sa
    ub = np.zeros(nb + 1, np.float64)
    ub[:nb] = sb
    keys = np.empty(na + nb, np.int64)
    counts = np.empty(na + nb, np.int64)
    support = np.empty(na + nb, np.float64)
    i = 0
    j = 0
    m = 0
    for _ in range(na + nb):
        x = a[i]
        y = b[j]
        if x == sentinel and y == sentinel:
            break
        key = x if x < y else y
        ta = 1 if x == key else 0
        tb = 1 if y == key else 0
        keys[m] = key
        counts[m] = ta * wa[i] + tb * wb[j]
        support[m] = ta * ua[i] + tb * ub[j]
        i += ta
        j += tb
        m += 1
    return keys[:m], counts[:m], support[:m]


@numba.njit(cache=True)
def _run_sums(sorted_keys: NDArray[np.int64], weights: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sum of ``weights`` over each run of equal keys of a sorted key array."""
    n = sorted_keys.shape[0]
    out = np.empty(n, np.float64)
    m = -1
    for p in range(n):
        if m < 0 or sorted_keys[p] != sorted_keys[p - 1]:
            m += 1
            out[m] = weights[p]
        else:
            out[m] += weights[p]
    return out[: m + 1].copy()


def voxel_keys(points_m: ArrayLike, voxel_size_m: ArrayLike) -> NDArray[np.int64]:
    """Packed voxel key (P,) int64 of every point (P, 3) metres; points must be finite."""
    size = _as_voxel_size(voxel_size_m)
    p = np.asarray(points_m)
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    keys, status = _point_keys(np.ascontiguousarray(p.reshape(-1, 3)), size)
    if status == 1:
        raise ValueError("points_m must be finite (filter NaN/Inf before voxelising)")
    if status == 2:
        raise ValueError(
            f"voxel indices must lie in [{INDEX_MIN}, {INDEX_MAX}] (points too far from the "
            "origin)"
        )
    return keys


def _unique_counts(keys: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Sorted unique keys and the number of each."""
    return _run_lengths(np.sort(keys))


_Cloud = tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]


def _merge_all(clouds: Sequence[_Cloud]) -> _Cloud:
    """Union of sorted unique (keys, counts, support) triples, counts and support summed
    (pairwise merges)."""
    parts = list(clouds)
    if not parts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64)
    while len(parts) > 1:  # balanced: each level halves the number of arrays
        merged = [_merge_counts(*parts[i], *parts[i + 1]) for i in range(0, len(parts) - 1, 2)]
        if len(parts) % 2:
            merged.append(parts[-1])
        parts = merged
    return parts[0]


def voxelize(
    points_m: ArrayLike, voxel_size_m: ArrayLike
) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """Quantise points into voxels.

    Args:
        points_m: (P, 3) finite points, metres (any frame; odom in the pipeline).
        voxel_size_m: (3,) voxel edge lengths, metres (a scalar means cubic voxels).

    Returns:
        ijk: (V, 3) int32 occupied voxel indices, unique, sorted by (i, j, k).
        counts: (V,) int32 points in each voxel (>= 1).
    """
    keys, counts = _unique_counts(voxel_keys(points_m, voxel_size_m))
    return unpack_keys(keys), counts.astype(np.int32)


class VoxelAccumulator:
    """Voxel counts of the last ``accumulate_clouds`` clouds (first paper, section III).

    Only each cloud's unique voxel keys, counts and supports are kept, never raw points, so
    memory is bounded by K times the voxels of one cloud whatever the run length. A voxel's
    support is the sum of its points' weights (1 each unless weights are given, see
    :func:`chair_perception.core.preprocess.point_support`); :meth:`voxels` keeps the voxels
    whose support reaches the threshold.
    """

    def __init__(self, accumulate_clouds: int, voxel_size_m: ArrayLike) -> None:
        if isinstance(accumulate_clouds, bool) or int(accumulate_clouds) != accumulate_clouds:
            raise ValueError(f"accumulate_clouds must be an integer, got {accumulate_clouds!r}")
        if accumulate_clouds < 1:
            raise ValueError(f"accumulate_clouds must be >= 1, got {accumulate_clouds}")
        self._k = int(accumulate_clouds)
        self._size = _as_voxel_size(voxel_size_m)
        self._clouds: deque[_Cloud] = deque(maxlen=self._k)

    @property
    def accumulate_clouds(self) -> int:
        return self._k

    @property
    def voxel_size_m(self) -> NDArray[np.float64]:
        return self._size.copy()

    def __len__(self) -> int:
        """Number of clouds held (at most ``accumulate_clouds``)."""
        return len(self._clouds)

    def clear(self) -> None:
        self._clouds.clear()

    def add_points(self, points_m: ArrayLike, weights: ArrayLike | None = None) -> None:
        """Add one registered cloud (P, 3) finite points in odom, metres; drops the oldest.

        ``weights`` (P,) finite, positive: what each point adds to its voxel's support
        (None: 1 each, the support is the point count).
        """
        keys = voxel_keys(points_m, self._size)
        if weights is None:
            uniq, counts = _unique_counts(keys)
            self._clouds.append((uniq, counts, counts.astype(np.float64)))
            return
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape != keys.shape:
            raise ValueError(f"weights must be one a point ({keys.size}), got {w.size}")
        if not np.all(np.isfinite(w) & (w > 0.0)):
            raise ValueError("weights must be finite and positive")
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
        uniq, counts = _run_lengths(sorted_keys)
        self._clouds.append((uniq, counts, _run_sums(sorted_keys, w[order])))

    def add_voxels(self, ijk: ArrayLike, counts: ArrayLike) -> None:
        """Add one cloud already voxelised with this accumulator's voxel size."""
        keys = pack_keys(ijk)
        cnt = np.asarray(counts, dtype=np.int64).reshape(-1)
        if cnt.shape != keys.shape:
            raise ValueError("ijk and counts must have the same number of rows")
        order = np.argsort(keys, kind="stable")
        uniq, inverse = np.unique(keys[order], return_inverse=True)
        summed = np.rint(np.bincount(inverse.reshape(-1), weights=cnt[order],
                                     minlength=uniq.size)).astype(np.int64)
        self._clouds.append((uniq.astype(np.int64), summed, summed.astype(np.float64)))

    def voxels(self, min_points_per_voxel: int = 1) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
        """Merged voxels of the held clouds whose support (the point count unless points
        were weighted) reaches ``min_points_per_voxel``.

        Returns ijk (V, 3) int32 sorted by (i, j, k) and counts (V,) int32 (points).
        """
        if not self._clouds:
            return np.zeros((0, 3), np.int32), np.zeros(0, np.int32)
        keys, counts, support = _merge_all(self._clouds)
        # a small tolerance: weights summed in another order must not flip a voxel
        keep = support >= min_points_per_voxel - 1e-9
        return unpack_keys(keys[keep]), counts[keep].astype(np.int32)
