"""Features of a box on a voxel frame: shape-factor histogram plus geometric features.

For a box (centre, extents, yaw about z; see :mod:`chair_perception.core.boxes`) on a
:class:`~chair_perception.core.voxels.VoxelFrame`, the *cells* of the box are the voxel cells
whose centres lie inside it, occupied or not (a box thinner than a voxel layer that holds
no cell centre along z takes the layer of its own centre, so thin plates are never empty).
The feature vector (layout fixed by :func:`feature_names`) is

- ``hist_<factor>_<b>`` (3·N_b values): the histogram of the shape factors (linear, planar,
  spherical; first paper eq. 2 and 4) of the occupied cells in the box, N_b equal bins on
  [0, 1] per factor, divided by the number of CELLS in the box. Empty cells count in the
  normalisation, so each factor's bins sum to the occupancy: the histogram carries occupancy
  (first paper, section IV-B). This differs from eq. 4's K only by the constant factor 3.
- the second paper's geometric features: ``occupancy`` (occupied cells / cells),
  ``column_occupancy`` (footprint columns with an occupied cell / footprint columns),
  eccentricity of the occupied-voxel distribution in the box: ``centroid_major_abs``,
  ``centroid_minor_abs``, ``centroid_z`` (centroid offset in units of the half extent, along the
  box's longer and shorter horizontal axes, unsigned because a box is symmetric; z signed),
  ``spread_major``, ``spread_minor``, ``spread_z`` (standard deviation in units of the half
  extent; a uniformly filled box gives 1/√3), ``eccentricity_xy`` (1 − λ_min/λ_max of the
  horizontal covariance in metres);
- box geometry that generalises across designs: ``size_major_m``, ``size_minor_m``,
  ``size_z_m`` (extents), ``center_height_m`` (centre z above the floor, z = 0 in odom);
- context: ``shell_side_occupancy`` (occupancy of a ring of width ``shell_margin_m`` around the
  footprint, same z range: a leg is isolated, a wall or a plate is not),
  ``shell_above_occupancy`` / ``shell_below_occupancy`` (the footprint's cells within
  ``shell_height_m`` above the top / below the bottom face);
- shape mix of what is there, independent of how densely it was seen:
  ``mean_linear_occupied``, ``mean_planar_occupied`` (mean linear / planar shape factor of the
  occupied cells, from their histogram bin centres). A seat plate is planar however sparse its
  voxels; occupancy varies with range and viewing angle, the mix much less.

The histogram is not PCA-compressed (the second paper's compression is not used: with
N_b = 5 the linear SVM copes with 15 bins and the layout stays readable).

Speed: :class:`VoxelIndex` sorts the voxels once per frame into a dense (i, j) column table
(int32 start offsets over the occupied bounding box, a counting sort), and a numba kernel visits,
for each box, the rows of the axis-aligned cover of its footprint (plus the shell) and in each
row only the span of columns that can fall in the turned box, tests each column centre against
the oriented footprint, and walks the few voxels of that column. Where the index holds a
64-bit word of occupied layers a column (:attr:`VoxelIndex.layer_masks`), a ring column's
count and a footprint column's counts above and below the box are the set bits of its word
in those layers, and a footprint column is read only when it holds a voxel in the box's
layers (the ring is most of a thin box's columns). With the voxels in grid order (k rising
within a column, as the preprocessor gives them) each set bit is one voxel, in layer order,
so a column's voxels in the box are one run, located from the word and added without
a test a voxel. A part filter indexes only the voxels its boxes can count (its type's
height band, see :func:`chair_perception.core.particle_filter.feature_band_m`): same
features, shorter walks.
Empty cells are counted analytically (columns inside × cells per column), so the cost of a box
grows with its footprint columns and the voxels it holds, not with its empty volume. The same
kernel serves axis-aligned boxes (legs) and boxes turned about z (seats, backs). Large boxes
can be read on a coarser grid (``FeatureSpec.sample_step_m`` > 0): the footprint and the ring
are sampled in the box's own frame (a rotated sampling), each sample reading the column it
falls in, and every share is taken over samples instead of columns. A 45 cm seat then costs
~15 × 15 samples instead of ~30 × 30 columns; the shares are the same in expectation, and the
model is trained with the same step (it is part of the layout stored in the model file).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.boxes import as_boxes

if TYPE_CHECKING:  # pragma: no cover - typing only
    from chair_perception.core.voxels import VoxelFrame

SHAPE_FACTOR_NAMES: tuple[str, ...] = ("linear", "planar", "spherical")

_GEOMETRIC_NAMES: tuple[str, ...] = (
    "occupancy",
    "column_occupancy",
    "centroid_major_abs",
    "centroid_minor_abs",
    "centroid_z",
    "spread_major",
    "spread_minor",
    "spread_z",
    "eccentricity_xy",
    "size_major_m",
    "size_minor_m",
    "size_z_m",
    "center_height_m",
    "shell_side_occupancy",
    "shell_above_occupancy",
    "shell_below_occupancy",
    "mean_linear_occupied",
    "mean_planar_occupied",
)
_N_GEOMETRIC = len(_GEOMETRIC_NAMES)


@dataclass(frozen=True)
class FeatureSpec:
    """What defines the feature layout; stored in each model file and checked on load.

    ``n_bins``: histogram bins per shape factor (N_b; 3·N_b bins in all).
    ``shell_margin_m``: width of the horizontal ring around the footprint (metres).
    ``shell_height_m``: height of the slabs above and below the box (metres).
    ``sample_step_m``: 0 visits every voxel column whose centre lies in the footprint (exact);
    > 0 samples the footprint (and the shell ring) on a grid of about this spacing in the
    box's own frame, each sample reading the column it falls in (large, turned boxes: seats).
    """

    n_bins: int = 5
    shell_margin_m: float = 0.045
    shell_height_m: float = 0.07
    sample_step_m: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.n_bins, bool) or not isinstance(self.n_bins, int) or not (
            1 <= self.n_bins <= 64
        ):
            raise ValueError(
                f"FeatureSpec.n_bins must be an integer in [1, 64], got {self.n_bins}"
            )
        for name in ("shell_margin_m", "shell_height_m", "sample_step_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"FeatureSpec.{name} must be in [0, 1] m, got {v}")

    def to_mapping(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_mapping(values: dict[str, Any]) -> FeatureSpec:
        known = {f.name for f in dataclasses.fields(FeatureSpec)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown FeatureSpec field(s): {sorted(unknown)}")
        kwargs: dict[str, Any] = dict(values)
        if "n_bins" in kwargs:
            kwargs["n_bins"] = int(kwargs["n_bins"])
        for name in ("shell_margin_m", "shell_height_m", "sample_step_m"):
            if name in kwargs:
                kwargs[name] = float(kwargs[name])
        return FeatureSpec(**kwargs)


def feature_names(spec: FeatureSpec | None = None) -> tuple[str, ...]:
    """The fixed, ordered names of the feature vector for ``spec``."""
    spec = spec or FeatureSpec()
    hist = tuple(f"hist_{f}_{b}" for f in SHAPE_FACTOR_NAMES for b in range(spec.n_bins))
    return hist + _GEOMETRIC_NAMES


def n_features(spec: FeatureSpec | None = None) -> int:
    spec = spec or FeatureSpec()
    return 3 * spec.n_bins + _N_GEOMETRIC


# --------------------------------------------------------------------------- frame index


@numba.njit(cache=True, inline="always")
def _in_band(k: int, dz: float, z_lo: float, z_hi: float) -> bool:
    """Whether voxel layer ``k``'s centre z lies in [z_lo, z_hi] (as numpy computes it)."""
    z = (k + 0.5) * dz
    return z_lo <= z <= z_hi


@numba.njit(cache=True)
def _band_bounds(ijk: NDArray[np.int32], dz: float, z_lo: float, z_hi: float
                 ) -> tuple[int, int, int, int, int, int, int]:
    """(voxels, i min, i max, j min, j max, k min, k max) of the voxels in the band."""
    count = 0
    i_lo = j_lo = k_lo = 2**31 - 1
    i_hi = j_hi = k_hi = -(2**31)
    for n in range(ijk.shape[0]):
        if not _in_band(ijk[n, 2], dz, z_lo, z_hi):
            continue
        count += 1
        i_lo, i_hi = min(i_lo, ijk[n, 0]), max(i_hi, ijk[n, 0])
        j_lo, j_hi = min(j_lo, ijk[n, 1]), max(j_hi, ijk[n, 1])
        k_lo, k_hi = min(k_lo, ijk[n, 2]), max(k_hi, ijk[n, 2])
    return count, i_lo, i_hi, j_lo, j_hi, k_lo, k_hi


@numba.njit(cache=True, inline="always")
def _bin_of(x: float, n_bins: int) -> int:
    """The histogram bin of a shape factor: ``clip(int(x·n_bins), 0, n_bins − 1)`` for a
    finite x (the cast truncates, as numpy's), bin 0 for NaN."""
    if not x > 0.0:
        return 0
    y = x * n_bins
    if y >= n_bins - 1:
        return n_bins - 1
    return int(y)


@numba.njit(cache=True)
def _build_columns(ijk: NDArray[np.int32],
                   shape_factors: NDArray[np.float32] | NDArray[np.float64], n_bins: int,
                   dz: float, z_lo: float, z_hi: float, count: int, imin: int, jmin: int,
                   ni: int, nj: int, k_base: int, with_masks: bool,
                   ) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.int32], bool,
                              NDArray[np.uint64]]:
    """The column table of the ``count`` voxels in the band (in their order within each
    column), their shape-factor bins, whether k rises within every column, and (with
    ``with_masks``) each column's word of occupied layers."""
    start = np.zeros(ni * nj + 1, dtype=np.int32)
    for n in range(ijk.shape[0]):
        if _in_band(ijk[n, 2], dz, z_lo, z_hi):
            start[(ijk[n, 0] - imin) * nj + (ijk[n, 1] - jmin) + 1] += 1
    for c in range(ni * nj):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    k_sorted = np.empty(count, dtype=np.int32)
    bins = np.empty((count, 3), dtype=np.int32)
    masks = np.zeros(ni * nj if with_masks else 0, dtype=np.uint64)
    ascending = True
    for n in range(ijk.shape[0]):
        k = ijk[n, 2]
        if not _in_band(k, dz, z_lo, z_hi):
            continue
        col = (ijk[n, 0] - imin) * nj + (ijk[n, 1] - jmin)
        dst = fill[col]
        fill[col] += 1
        if dst > start[col] and k < k_sorted[dst - 1]:
            ascending = False
        k_sorted[dst] = k
        for f in range(3):
            bins[dst, f] = _bin_of(np.float64(shape_factors[n, f]), n_bins)
        if with_masks:
            masks[col] |= np.uint64(1) << np.uint64(k - k_base)
    return start, k_sorted, bins, ascending, masks


#: Layers a column's word of :attr:`VoxelIndex.layer_masks` holds.
_MASK_LAYERS = 64
#: The most columns given words (8 bytes each); a wider index walks its columns.
_MAX_MASK_COLUMNS = 8_000_000


@dataclass(frozen=True)
class VoxelIndex:
    """Per-frame lookup of a voxel set by (i, j) column, built once and shared by all boxes.

    ``col_start`` (ni·nj + 1,) int32: voxels of column (i, j) are ``[col_start[c],
    col_start[c+1])`` of ``k_sorted``/``bins`` with ``c = (i − i0)·nj + (j − j0)``.
    ``bins`` (V, 3) int32: histogram bin of each shape factor. ``k_ascending``: k never
    decreases within a column (voxels given in grid order, as the preprocessor's are); the
    kernels then stop a column's walk above the last layer a box counts. ``layer_masks``
    (ni·nj,) uint64: bit k − ``k_base`` of a column set when it holds a voxel of layer k, when
    the voxels span at most 64 layers and 8M columns (empty otherwise); a box's ring is counted
    from them.
    """

    voxel_size_m: NDArray[np.float64]
    i0: int
    j0: int
    ni: int
    nj: int
    col_start: NDArray[np.int32]
    k_sorted: NDArray[np.int32]
    bins: NDArray[np.int32]
    n_bins: int
    k_ascending: bool = False
    layer_masks: NDArray[np.uint64] = field(
        default_factory=lambda: np.zeros(0, dtype=np.uint64))
    k_base: int = 0

    @staticmethod
    def build(ijk: ArrayLike, shape_factors: ArrayLike, voxel_size_m: ArrayLike,
              n_bins: int) -> VoxelIndex:
        """Index voxels ``ijk`` (V, 3) int with ``shape_factors`` (V, 3) in [0, 1]."""
        ijk_a = np.ascontiguousarray(np.asarray(ijk), dtype=np.int32).reshape(-1, 3)
        given = np.asarray(shape_factors)
        # float32 as a frame holds them; any other type binned in float64, as given.
        sf: NDArray[np.float32] | NDArray[np.float64] = (
            np.ascontiguousarray(given, dtype=np.float32) if given.dtype == np.float32
            else np.ascontiguousarray(given, dtype=np.float64)).reshape(-1, 3)
        if sf.shape[0] != ijk_a.shape[0]:
            raise ValueError(
                f"ijk has {ijk_a.shape[0]} rows but shape_factors has {sf.shape[0]}"
            )
        return VoxelIndex._of_band(ijk_a, sf, voxel_size_m, n_bins, (-math.inf, math.inf))

    @staticmethod
    def from_frame(frame: VoxelFrame, spec: FeatureSpec | None = None,
                   z_band_m: tuple[float, float] | None = None) -> VoxelIndex:
        """The index of ``frame``; with ``z_band_m`` (lo, hi) only of the voxels whose centre
        z lies in it. A box whose layers and shell slabs lie inside the band gets the features
        of the whole frame, to the bit (the voxels left out are those it never counts; the
        others are visited in the same order), from a smaller index walked faster."""
        spec = spec or FeatureSpec()
        band = (-math.inf, math.inf) if z_band_m is None else (float(z_band_m[0]),
                                                                 float(z_band_m[1]))
        return VoxelIndex._of_band(frame.ijk, frame.shape_factors, frame.voxel_size_m,
                                   spec.n_bins, band)

    @staticmethod
    def _of_band(ijk: NDArray[np.int32],
                 shape_factors: NDArray[np.float32] | NDArray[np.float64],
                 voxel_size_m: ArrayLike, n_bins: int,
                 band: tuple[float, float]) -> VoxelIndex:
        """The index of the voxels whose centre z lies in ``band``, in two passes over them
        (no copy of the band's voxels)."""
        size = np.asarray(voxel_size_m, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(size) & (size > 0)):
            raise ValueError(f"voxel_size_m must be positive, got {size}")
        dz, (z_lo, z_hi) = float(size[2]), band
        count, i_lo, i_hi, j_lo, j_hi, k_lo, k_hi = _band_bounds(ijk, dz, z_lo, z_hi)
        if count == 0:
            i_lo = i_hi = j_lo = j_hi = k_lo = k_hi = 0
        ni, nj = i_hi - i_lo + 1, j_hi - j_lo + 1
        if ni * nj > 50_000_000:
            raise ValueError(
                f"voxel set spans {ni}×{nj} columns; too large to index (outliers?)"
            )
        with_masks = bool(count and k_hi - k_lo < _MASK_LAYERS
                          and ni * nj <= _MAX_MASK_COLUMNS)
        start, k_sorted, bins, ascending, masks = _build_columns(
            ijk, shape_factors, n_bins, dz, z_lo, z_hi, count, i_lo, j_lo, ni, nj, k_lo,
            with_masks)
        return VoxelIndex(size, i_lo, j_lo, ni, nj, start, k_sorted, bins, n_bins,
                          bool(ascending), masks, k_lo)


# --------------------------------------------------------------------------- kernel


@numba.njit(cache=True, inline="always")
def _krange(lo: float, hi: float, dz: float) -> tuple[int, int]:
    """Cells k whose centre (k + 0.5)·dz lies in [lo, hi): k0..k1 inclusive."""
    k0 = int(math.ceil(lo / dz - 0.5))  # noqa: RUF046 (numba: keep the int explicit)
    k1 = int(math.ceil(hi / dz - 0.5)) - 1  # noqa: RUF046
    return k0, k1



# (su, sv, sw, suu, svv, sww, suv, slin, spla) of a box, carried through ``_walk_column``.
_Sums = tuple[float, float, float, float, float, float, float, float, float]


@numba.njit(cache=True, inline="always")
def _layers(cz: float, hz: float, dz: float, shell_h: float
            ) -> tuple[int, int, int, int, int, int]:
    """Voxel layers (first, last) of a box of centre height ``cz`` and half height ``hz``,
    of the shell above it and of the shell below it (``shell_h`` high each)."""
    k0, k1 = _krange(cz - hz, cz + hz, dz)
    if k1 < k0:
        # A box thinner than a voxel layer (a seat plate) holds the layer of its centre.
        k0 = int(math.floor(cz / dz))  # noqa: RUF046
        k1 = k0
    ka0, ka1 = _krange(cz + hz, cz + hz + shell_h, dz)
    kb0, kb1 = _krange(cz - hz - shell_h, cz - hz, dz)
    return k0, k1, max(ka0, k1 + 1), ka1, kb0, min(kb1, k0 - 1)


@numba.njit(cache=True, inline="always")
def _popcount(x: np.uint64) -> int:
    """Set bits of a 64-bit word."""
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return int((x * np.uint64(0x0101010101010101)) >> np.uint64(56))


@numba.njit(cache=True, inline="always")
def _layer_bits(k0: int, k1: int, k_base: int) -> np.uint64:
    """The word of :attr:`VoxelIndex.layer_masks` with the bits of layers k0..k1."""
    lo = max(k0 - k_base, 0)
    hi = min(k1 - k_base, _MASK_LAYERS - 1)
    if hi < lo:
        return np.uint64(0)
    width = hi - lo + 1
    if width >= _MASK_LAYERS:
        return ~np.uint64(0)
    return ((np.uint64(1) << np.uint64(width)) - np.uint64(1)) << np.uint64(lo)


#: A layer no column reaches.
_NO_STOP = 2**31 - 1


@numba.njit(cache=True, inline="always")
def _stops(k1: int, ka1: int, k_ascending: bool) -> tuple[int, int]:
    """The last layer a footprint column and a ring column of a box count (its top layer, or
    the top of the shell above it): a column's walk ends over it when k ascends."""
    if not k_ascending:
        return _NO_STOP, _NO_STOP
    return max(k1, ka1), k1


@numba.njit(cache=True, inline="always")
def _add_run(out: NDArray[np.float64], b: int, k_sorted: NDArray[np.int32],
             bins: NDArray[np.int32], n_bins: int, m0: int, m1: int, u: float, v: float,
             dz: float, cz: float, sums: _Sums) -> _Sums:
    """Adds voxels ``m0`` … ``m1`` − 1 of a footprint column at (u, v), all of them in box
    ``b``'s layers, to its histograms (``out[b]``) and moment sums (``sums``, see
    :func:`_walk_column`), without a test a voxel: a run found from the column's layer word,
    or the one voxel :func:`_walk_column` found in the layers."""
    su, sv, sw, suu, svv, sww, suv, slin, spla = sums
    for n in range(m0, m1):
        out[b, bins[n, 0]] += 1.0
        out[b, n_bins + bins[n, 1]] += 1.0
        out[b, 2 * n_bins + bins[n, 2]] += 1.0
        slin += bins[n, 0] + 0.5
        spla += bins[n, 1] + 0.5
        w = (k_sorted[n] + 0.5) * dz - cz
        su += u
        sv += v
        sw += w
        suu += u * u
        svv += v * v
        sww += w * w
        suv += u * v
    return (su, sv, sw, suu, svv, sww, suv, slin, spla)


@numba.njit(cache=True, inline="always")
def _walk_column(out: NDArray[np.float64], b: int, col_start: NDArray[np.int32],
                 k_sorted: NDArray[np.int32], bins: NDArray[np.int32], n_bins: int, col: int,
                 inside: bool, u: float, v: float, k0: int, k1: int, ka0: int, ka1: int,
                 kb0: int, kb1: int, dz: float, cz: float,
                 counts: tuple[int, int, int, int], sums: _Sums, k_stop: int,
                 ) -> tuple[bool, tuple[int, int, int, int], _Sums]:
    """Adds the voxels of column ``col`` at (u, v) in box ``b``'s frame.

    Inside the footprint: occupancy, histograms (into ``out[b]``) and moments of the voxels in
    the box's layers, counts above and below; outside it (the ring): the side count.
    ``counts`` is (occ, side, above, below), ``sums`` (su, sv, sw, suu, svv, sww, suv, slin,
    spla); returns whether a voxel of the column is in the box, and both updated (scalars
    rather than an array, so that the sums stay in registers once inlined). The walk ends at
    a layer over ``k_stop`` (the column's k ascending: none after it counts).
    """
    occ, side, above, below = counts
    hit = False
    m = col_start[col]
    end = col_start[col + 1]
    while m < end and k_sorted[m] <= k_stop:
        n = m
        m += 1
        k = k_sorted[n]
        if inside:
            if k0 <= k <= k1:
                occ += 1
                hit = True
                sums = _add_run(out, b, k_sorted, bins, n_bins, n, n + 1, u, v, dz, cz, sums)
            elif ka0 <= k <= ka1:
                above += 1
            elif kb0 <= k <= kb1:
                below += 1
        elif k0 <= k <= k1:
            side += 1
    return hit, (occ, side, above, below), sums


@numba.njit(cache=True, inline="always")
def _write_features(out: NDArray[np.float64], b: int, n_bins: int,
                    counts: tuple[int, int, int, int], sums: _Sums, ncol_in: int,
                    ncol_hit: int, ncol_shell: int, nk: int, nka: int, nkb: int,
                    hx: float, hy: float, hz: float, cz: float) -> None:
    """Row ``b`` of ``out`` from the counts and moment sums of one box (both kernels)."""
    nh = 3 * n_bins
    occ, side, above, below = counts
    su, sv, sw, suu, svv, sww, suv, slin, spla = sums
    ncells = ncol_in * nk
    g = nh
    if ncells > 0:
        inv = 1.0 / ncells
        for h in range(nh):
            out[b, h] *= inv
        out[b, g] = occ * inv
        out[b, g + 1] = ncol_hit / ncol_in
    if occ > 0:
        mu, mv, mw = su / occ, sv / occ, sw / occ
        vu = max(suu / occ - mu * mu, 0.0)
        vv = max(svv / occ - mv * mv, 0.0)
        vw = max(sww / occ - mw * mw, 0.0)
        cuv = suv / occ - mu * mv
        if hx >= hy:
            hmaj, hmin, mmaj, mmin, vmaj, vmin = hx, hy, mu, mv, vu, vv
        else:
            hmaj, hmin, mmaj, mmin, vmaj, vmin = hy, hx, mv, mu, vv, vu
        out[b, g + 2] = abs(mmaj) / hmaj
        out[b, g + 3] = abs(mmin) / hmin
        out[b, g + 4] = mw / hz
        out[b, g + 5] = math.sqrt(vmaj) / hmaj
        out[b, g + 6] = math.sqrt(vmin) / hmin
        out[b, g + 7] = math.sqrt(vw) / hz
        tr = 0.5 * (vu + vv)
        det = math.sqrt(max(0.25 * (vu - vv) ** 2 + cuv * cuv, 0.0))
        lmax = tr + det
        lmin = max(tr - det, 0.0)
        if lmax > 1e-12:
            out[b, g + 8] = 1.0 - lmin / lmax
        out[b, g + 16] = slin / (occ * n_bins)
        out[b, g + 17] = spla / (occ * n_bins)
    out[b, g + 9] = 2.0 * max(hx, hy)
    out[b, g + 10] = 2.0 * min(hx, hy)
    out[b, g + 11] = 2.0 * hz
    out[b, g + 12] = cz
    if ncol_shell * nk > 0:
        out[b, g + 13] = side / (ncol_shell * nk)
    if ncol_in * nka > 0:
        out[b, g + 14] = above / (ncol_in * nka)
    if ncol_in * nkb > 0:
        out[b, g + 15] = below / (ncol_in * nkb)


@numba.njit(cache=True, inline="always")
def _row_span(x: float, c: float, s: float, ex: float, ey: float, cy: float, dy: float,
              ja: int, jb: int) -> tuple[int, int]:
    """Columns j (within ja..jb) of a row at offset ``x`` from the box centre whose centres
    can satisfy |u| <= ex and |v| <= ey for u = c·x + s·y, v = −s·x + c·y (a hair wider:
    the caller's exact test decides). An empty span has jhi < jlo."""
    if s == 0.0:
        return ja, jb  # axis-aligned: the cover is the ring's outline
    eps = 1e-9
    ylo, yhi = -math.inf, math.inf
    if abs(s) > 1e-12:
        a, b = (-ex - c * x) / s, (ex - c * x) / s
        ylo, yhi = max(ylo, min(a, b)), min(yhi, max(a, b))
    elif abs(c * x) > ex + eps:
        return ja, ja - 1
    if abs(c) > 1e-12:
        a, b = (-ey + s * x) / c, (ey + s * x) / c
        ylo, yhi = max(ylo, min(a, b)), min(yhi, max(a, b))
    elif abs(s * x) > ey + eps:
        return ja, ja - 1
    if ylo > yhi:
        return ja, ja - 1
    jlo, jhi = ja, jb
    if ylo > -math.inf:
        jlo = max(ja, int(math.ceil((cy + ylo - eps) / dy - 0.5)))  # noqa: RUF046
    if yhi < math.inf:
        jhi = min(jb, int(math.floor((cy + yhi + eps) / dy - 0.5)))  # noqa: RUF046
    return jlo, jhi


@numba.njit(cache=True)
def _box_features_kernel(boxes: NDArray[np.float64], voxel_size: NDArray[np.float64], i0: int,
                         j0: int, ni: int, nj: int, col_start: NDArray[np.int32],
                         k_sorted: NDArray[np.int32], bins: NDArray[np.int32], n_bins: int,
                         margin: float, shell_h: float, k_ascending: bool,
                         masks: NDArray[np.uint64], k_base: int) -> NDArray[np.float64]:
    # The output is allocated here, not passed in: LLVM then knows it aliases no input and
    # keeps the column tables out of the inner loop's reloads (~25 % faster).
    nb = boxes.shape[0]
    out = np.zeros((nb, 3 * n_bins + _N_GEOMETRIC))
    dx, dy, dz = voxel_size[0], voxel_size[1], voxel_size[2]
    use_masks = masks.shape[0] > 0
    for b in range(nb):
        cx, cy, cz = boxes[b, 0], boxes[b, 1], boxes[b, 2]
        hx, hy, hz = 0.5 * boxes[b, 3], 0.5 * boxes[b, 4], 0.5 * boxes[b, 5]
        c, s = math.cos(boxes[b, 6]), math.sin(boxes[b, 6])
        ex, ey = hx + margin, hy + margin
        rx = abs(c) * ex + abs(s) * ey
        ry = abs(s) * ex + abs(c) * ey
        ia = int(math.ceil((cx - rx) / dx - 0.5))  # noqa: RUF046
        ib = int(math.floor((cx + rx) / dx - 0.5))  # noqa: RUF046
        ja = int(math.ceil((cy - ry) / dy - 0.5))  # noqa: RUF046
        jb = int(math.floor((cy + ry) / dy - 0.5))  # noqa: RUF046
        k0, k1, ka0, ka1, kb0, kb1 = _layers(cz, hz, dz, shell_h)
        stop_in, stop_ring = _stops(k1, ka1, k_ascending)
        box_bits = _layer_bits(k0, k1, k_base)
        above_bits = _layer_bits(ka0, ka1, k_base)
        below_bits = _layer_bits(kb0, kb1, k_base)
        lower_bits = _layer_bits(k_base, k0 - 1, k_base)
        nk = max(0, k1 - k0 + 1)
        nka = max(0, ka1 - ka0 + 1)
        nkb = max(0, kb1 - kb0 + 1)
        ncol_in = 0
        ncol_shell = 0
        ncol_hit = 0
        counts = (0, 0, 0, 0)
        sums = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        for i in range(ia, ib + 1):
            x = (i + 0.5) * dx - cx
            # The columns of this row that can lie in the footprint or the ring (a turned box
            # covers a fraction of its axis-aligned cover); each is still tested exactly.
            jlo, jhi = _row_span(x, c, s, ex, ey, cy, dy, ja, jb)
            for j in range(jlo, jhi + 1):
                y = (j + 0.5) * dy - cy
                u = c * x + s * y
                v = -s * x + c * y
                inside = -hx <= u < hx and -hy <= v < hy
                if inside:
                    ncol_in += 1
                elif -ex <= u < ex and -ey <= v < ey:
                    ncol_shell += 1
                else:
                    continue
                ii = i - i0
                jj = j - j0
                if ii < 0 or ii >= ni or jj < 0 or jj >= nj:
                    continue
                col = ii * nj + jj
                if use_masks:
                    # The ring and the shells count their voxels from the column's word;
                    # a footprint column is walked (up to the box's top layer) only when
                    # it holds a voxel in the box's layers. (Written out here and in the
                    # sampled kernel: an inlined helper returning the counts cost 10-15 %,
                    # and 20-30 % on a back's boxes with the run below in it.)
                    word = masks[col]
                    occ, side, above, below = counts
                    if not inside:
                        counts = (occ, side + _popcount(word & box_bits), above, below)
                        continue
                    counts = (occ, side, above + _popcount(word & above_bits),
                              below + _popcount(word & below_bits))
                    in_box = word & box_bits
                    if in_box == 0:
                        continue
                    if k_ascending:
                        # One voxel a set bit, in layer order: those of the box's layers
                        # follow the ones under them.
                        m0 = col_start[col] + _popcount(word & lower_bits)
                        run = _popcount(in_box)
                        sums = _add_run(out, b, k_sorted, bins, n_bins, m0, m0 + run, u, v,
                                        dz, cz, sums)
                        occ, side, above, below = counts
                        counts = (occ + run, side, above, below)
                        ncol_hit += 1
                        continue
                    hit, counts, sums = _walk_column(
                        out, b, col_start, k_sorted, bins, n_bins, col, True, u, v,
                        k0, k1, 1, 0, 1, 0, dz, cz, counts, sums, stop_ring)
                else:
                    hit, counts, sums = _walk_column(
                        out, b, col_start, k_sorted, bins, n_bins, col, inside, u, v,
                        k0, k1, ka0, ka1, kb0, kb1, dz, cz, counts, sums,
                        stop_in if inside else stop_ring)
                if hit:
                    ncol_hit += 1
        _write_features(out, b, n_bins, counts, sums, ncol_in, ncol_hit, ncol_shell, nk, nka,
                        nkb, hx, hy, hz, cz)
    return out


@numba.njit(cache=True)
def _box_features_sampled_kernel(boxes: NDArray[np.float64], voxel_size: NDArray[np.float64],
                                 i0: int, j0: int, ni: int, nj: int,
                                 col_start: NDArray[np.int32], k_sorted: NDArray[np.int32],
                                 bins: NDArray[np.int32], n_bins: int, margin: float,
                                 shell_h: float, k_ascending: bool,
                                 masks: NDArray[np.uint64], k_base: int,
                                 step: float) -> NDArray[np.float64]:
    """:func:`_box_features_kernel` on a sampled footprint (``FeatureSpec.sample_step_m``)."""
    nb = boxes.shape[0]
    out = np.zeros((nb, 3 * n_bins + _N_GEOMETRIC))
    dx, dy, dz = voxel_size[0], voxel_size[1], voxel_size[2]
    use_masks = masks.shape[0] > 0
    for b in range(nb):
        cx, cy, cz = boxes[b, 0], boxes[b, 1], boxes[b, 2]
        hx, hy, hz = 0.5 * boxes[b, 3], 0.5 * boxes[b, 4], 0.5 * boxes[b, 5]
        c, s = math.cos(boxes[b, 6]), math.sin(boxes[b, 6])
        ex, ey = hx + margin, hy + margin
        k0, k1, ka0, ka1, kb0, kb1 = _layers(cz, hz, dz, shell_h)
        stop_in, stop_ring = _stops(k1, ka1, k_ascending)
        box_bits = _layer_bits(k0, k1, k_base)
        above_bits = _layer_bits(ka0, ka1, k_base)
        below_bits = _layer_bits(kb0, kb1, k_base)
        lower_bits = _layer_bits(k_base, k0 - 1, k_base)
        nk = max(0, k1 - k0 + 1)
        nka = max(0, ka1 - ka0 + 1)
        nkb = max(0, kb1 - kb0 + 1)
        ncol_in = 0
        ncol_shell = 0
        ncol_hit = 0
        counts = (0, 0, 0, 0)
        sums = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        for ring in range(2):
            # The footprint, then the ring, on a grid of about ``step`` in the box's frame
            # (at least one sample a side); each sample reads the column it falls in.
            gx, gy = (hx, hy) if ring == 0 else (ex, ey)
            nu = max(1, int(math.ceil(2.0 * gx / step)))  # noqa: RUF046
            nv = max(1, int(math.ceil(2.0 * gy / step)))  # noqa: RUF046
            du, dv = 2.0 * gx / nu, 2.0 * gy / nv
            for a in range(nu):
                u = -gx + (a + 0.5) * du
                for q in range(nv):
                    v = -gy + (q + 0.5) * dv
                    inside = ring == 0
                    if inside:
                        ncol_in += 1
                    elif -hx <= u < hx and -hy <= v < hy:
                        continue
                    else:
                        ncol_shell += 1
                    i = int(math.floor((cx + c * u - s * v) / dx))  # noqa: RUF046
                    j = int(math.floor((cy + s * u + c * v) / dy))  # noqa: RUF046
                    ii = i - i0
                    jj = j - j0
                    if ii < 0 or ii >= ni or jj < 0 or jj >= nj:
                        continue
                    col = ii * nj + jj
                    if use_masks:  # as in _box_features_kernel
                        word = masks[col]
                        occ, side, above, below = counts
                        if not inside:
                            counts = (occ, side + _popcount(word & box_bits), above, below)
                            continue
                        counts = (occ, side, above + _popcount(word & above_bits),
                                  below + _popcount(word & below_bits))
                        in_box = word & box_bits
                        if in_box == 0:
                            continue
                        if k_ascending:
                            m0 = col_start[col] + _popcount(word & lower_bits)
                            run = _popcount(in_box)
                            sums = _add_run(out, b, k_sorted, bins, n_bins, m0, m0 + run, u,
                                            v, dz, cz, sums)
                            occ, side, above, below = counts
                            counts = (occ + run, side, above, below)
                            ncol_hit += 1
                            continue
                        hit, counts, sums = _walk_column(
                            out, b, col_start, k_sorted, bins, n_bins, col, True, u, v,
                            k0, k1, 1, 0, 1, 0, dz, cz, counts, sums, stop_ring)
                    else:
                        hit, counts, sums = _walk_column(
                            out, b, col_start, k_sorted, bins, n_bins, col, inside, u, v,
                            k0, k1, ka0, ka1, kb0, kb1, dz, cz, counts, sums,
                            stop_in if inside else stop_ring)
                    if hit:
                        ncol_hit += 1
        _write_features(out, b, n_bins, counts, sums, ncol_in, ncol_hit, ncol_shell, nk, nka,
                        nkb, hx, hy, hz, cz)
    return out


@numba.njit(cache=True, parallel=True)
def _box_features_parallel(boxes: NDArray[np.float64], bounds: NDArray[np.int64],
                           out: NDArray[np.float64], voxel_size: NDArray[np.float64], i0: int,
                           j0: int, ni: int, nj: int, col_start: NDArray[np.int32],
                           k_sorted: NDArray[np.int32], bins: NDArray[np.int32], n_bins: int,
                           margin: float, shell_h: float, k_ascending: bool,
                           masks: NDArray[np.uint64], k_base: int, step: float) -> None:
    """Either kernel over the chunks ``bounds[c]`` … ``bounds[c + 1]`` of the boxes, one
    numba thread a chunk (every row depends on its box alone: the result is the serial one)."""
    for c in numba.prange(bounds.shape[0] - 1):
        lo, hi = bounds[c], bounds[c + 1]
        if step > 0.0:
            out[lo:hi] = _box_features_sampled_kernel(boxes[lo:hi], voxel_size, i0, j0, ni, nj,
                                                      col_start, k_sorted, bins, n_bins,
                                                      margin, shell_h, k_ascending, masks,
                                                      k_base, step)
        else:
            out[lo:hi] = _box_features_kernel(boxes[lo:hi], voxel_size, i0, j0, ni, nj,
                                              col_start, k_sorted, bins, n_bins, margin,
                                              shell_h, k_ascending, masks, k_base)


#: Fewer boxes than this a thread are not worth a parallel launch.
_MIN_BOXES_A_THREAD = 64


def box_features(index: VoxelIndex, boxes: ArrayLike, spec: FeatureSpec | None = None,
                 *, threads: int = 1) -> NDArray[np.float64]:
    """Feature vectors (B, F) float64 of boxes (B, 7) on an indexed frame.

    Layout: :func:`feature_names` of ``spec`` (whose ``n_bins`` must match the index).
    ``threads`` > 1 splits the boxes into that many chunks computed on numba threads; the
    features are the same as serially.
    """
    spec = spec or FeatureSpec()
    if index.n_bins != spec.n_bins:
        raise ValueError(
            f"index was built with n_bins={index.n_bins}, features asked for {spec.n_bins}"
        )
    b = np.ascontiguousarray(as_boxes(boxes).reshape(-1, 7))
    if not np.all(np.isfinite(b)) or np.any(b[:, 3:6] <= 0):
        raise ValueError("boxes must be finite with positive extents")
    nb = b.shape[0]
    grid = (index.voxel_size_m, index.i0, index.j0, index.ni, index.nj, index.col_start,
            index.k_sorted, index.bins, spec.n_bins, float(spec.shell_margin_m),
            float(spec.shell_height_m), bool(index.k_ascending), index.layer_masks,
            int(index.k_base))
    step = float(spec.sample_step_m)
    chunks = min(int(threads), nb // _MIN_BOXES_A_THREAD)
    if chunks > 1:
        out = np.empty((nb, n_features(spec)))
        bounds = np.linspace(0, nb, chunks + 1).astype(np.int64)
        _box_features_parallel(b, bounds, out, *grid, step)
        return out
    if step > 0:
        return _box_features_sampled_kernel(b, *grid, step)
    return _box_features_kernel(b, *grid)


def frame_box_features(frame: VoxelFrame, boxes: ArrayLike,
                       spec: FeatureSpec | None = None) -> NDArray[np.float64]:
    """Convenience: index ``frame`` and compute the features (B, F) of ``boxes`` (B, 7)."""
    spec = spec or FeatureSpec()
    return box_features(VoxelIndex.from_frame(frame, spec), boxes, spec)


def warmup(threads: int = 1) -> None:
    """Compile (or load from the cache) the numba kernels, the parallel one only when
    ``threads`` > 1; nodes call this at start."""
    ijk = np.array([[0, 0, 0], [1, 0, 2]], dtype=np.int32)
    sf = np.array([[0.8, 0.1, 0.1], [0.2, 0.7, 0.1]])
    index = VoxelIndex.build(ijk, sf, (0.015, 0.015, 0.07), FeatureSpec().n_bins)
    box = np.array([[0.01, 0.01, 0.05, 0.05, 0.05, 0.2, 0.1]])
    box_features(index, box)
    box_features(index, box, FeatureSpec(sample_step_m=0.03))
    if threads > 1:
        many = np.repeat(box, 2 * _MIN_BOXES_A_THREAD, axis=0)
        box_features(index, many, threads=2)
