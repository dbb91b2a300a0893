"""Registration, accumulation, quantisation and shape factors of one camera's clouds.

DESIGN 2.1–2.3 and the first paper's sections III and IV-A: each cloud (camera optical frame)
is filtered (finite, range; organised clouds are smoothed along the rays within depth edges,
see :func:`smooth_ranges`), transformed through the camera mount and the robot pose at its
stamp into ``odom``, cropped in height, and its voxel counts are kept for the last K clouds;
the merged voxels with at least n points get shape factors. :class:`Preprocessor` is the
stateful form (one call a cloud), :func:`preprocess_clouds` the pure one (the last K clouds
at once); they give the same frame.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core import shape_factors as _sf
from chair_perception.core.cloud_axes import OPTICAL, AxesReader, CloudAxes, cloud_axes
from chair_perception.core.config import param, validate
from chair_perception.core.geometry import camera_mount_transform
from chair_perception.core.voxels import VoxelAccumulator, VoxelFrame
from chair_perception.errors import CloudFormatError, ConfigError


@dataclass(frozen=True)
class PreprocessorConfig:
    """Parameters of the voxel preprocessor (node ``voxel_preprocessor``)."""

    accumulate_clouds: int = param(
        5, "registered clouds accumulated into one voxel set (K)", low=1, high=100
    )
    voxel_size_m: tuple[float, ...] = param(
        (0.015, 0.015, 0.07), "voxel edge lengths along x, y, z of odom, metres",
        low=0.001, high=1.0, length=3,
    )
    min_points_per_voxel: int = param(
        3, "voxels with fewer points over the K clouds are dropped (n)", low=1, high=100000
    )
    support_reference_range_m: float = param(
        0.0,
        "0: every point counts 1 towards min_points_per_voxel (the paper); r0 > 0: a point "
        "measured at range r > r0 counts (r / r0)^2, the share of a near surface's points a "
        "far one still gives a voxel (a camera's rays spread as r^2)",
        low=0.0, high=100.0,
    )
    support_reference_focal_px: float = param(
        0.0,
        "the camera support_reference_range_m is for, as its focal length sqrt(fx fy) in "
        "pixels (the SR-3000-like 176x144 camera: 200); a cloud's own focal length "
        "(read from its rays) scales r0, a camera with twice the pixels a radian giving a "
        "surface four times the points; 0 = r0 as it is",
        low=0.0, high=100000.0,
    )
    support_max_weight: float = param(
        0.0,
        "the most a point counts towards min_points_per_voxel (0 = no bound); below n, a "
        "single far point never makes a voxel on its own (with r0 = 3 m, 2.78 stops the "
        "weight growing at 5 m), and a far wall costs a fraction of the voxels",
        low=0.0, high=100000.0,
    )
    window_voxels: tuple[int, ...] = param(
        (21, 21, 15), "shape-factor window along x, y, z, in voxels (odd)",
        low=1, high=201, length=3, odd=True,
    )
    normalization: str = param(
        "sum", "shape-factor normalisation: sum (eq. 2), max (eq. 1), volume (eq. 3)",
        choices=_sf.NORMALIZATIONS,
    )
    camera_mount_xyz: tuple[float, ...] = param(
        (0.0, 0.0, 1.1), "camera position in base_link, metres", low=-10.0, high=10.0, length=3
    )
    camera_mount_rpy: tuple[float, ...] = param(
        (0.0, 0.2618, 0.0),
        "roll, pitch, yaw of the camera body frame (x forward) in base_link, radians "
        "(pitch > 0 looks down)",
        low=-3.2, high=3.2, length=3,
    )
    max_range_m: float = param(7.5, "points further from the camera are dropped, metres",
                               low=0.01, high=100.0)
    min_range_m: float = param(0.1, "points nearer to the camera are dropped, metres",
                               low=0.0, high=100.0)
    pixel_stride: int = param(
        1, "keep every s-th row and column of an organised cloud (of an unorganised one, "
        "the points of every s-th row and column of the pixel grid its rays lie on, or "
        "every s-th point) before anything else: a camera of many more pixels than the "
        "SR-3000 at about its cost (1 = every pixel); 0 = from the cloud's own focal "
        "length f: the largest s with f / s >= 1.5 support_reference_focal_px (1 for the "
        "176x144 and 352x288 cameras, 2 for 640x480)", low=0, high=16,
    )
    range_smoothing_px: int = param(
        0,
        "organised clouds: each range is averaged with the ranges of its (2r+1)^2 image "
        "neighbours on the same surface (0 = off); unorganised clouds (height 1) are never "
        "smoothed",
        low=0, high=5,
    )
    range_smoothing_gate: float = param(
        0.03,
        "neighbours whose range differs from the pixel's by more than this share of it lie "
        "across a depth edge and are left out of the average",
        low=0.001, high=1.0,
    )
    range_min_support: int = param(
        1,
        "pixels with fewer neighbours on their surface are dropped (isolated outliers, "
        "flying pixels); 0 keeps them; only with range_smoothing_px > 0",
        low=0, high=120,
    )
    z_min_m: float = param(-0.5, "registered points below this height in odom are dropped, m",
                           low=-100.0, high=100.0)
    z_max_m: float = param(2.0, "registered points above this height in odom are dropped, m",
                           low=-100.0, high=100.0)
    floor_crop_m: float = param(
        0.0,
        "points with |z| below this in odom (the floor band) are dropped, metres; 0 keeps the "
        "floor, as the papers do",
        low=0.0, high=1.0,
    )
    odom_timeout_s: float = param(
        0.5, "how long a cloud waits for odometry covering its stamp, seconds", low=0.0, high=10.0
    )
    odom_buffer_s: float = param(2.0, "odometry kept for interpolation, seconds",
                                 low=0.1, high=60.0)
    max_interpolation_gap_s: float = param(
        0.2, "odometry samples further apart than this do not cover the stamps between, s",
        low=0.001, high=10.0,
    )
    max_extrapolation_s: float = param(
        0.02, "a stamp at most this much after the newest odometry is still covered, s",
        low=0.0, high=0.2,
    )
    max_pending_clouds: int = param(
        10, "clouds waiting for odometry; more drop the oldest (overrun): a 30 Hz camera's "
        "third of a second, for odometry slower than the camera", low=1, high=50
    )
    static_base: bool = param(
        False, "no /odom: the robot stands still at the odom origin (a camera on a desk or a "
        "tripod); every input stamp gets the identity pose"
    )
    shape_factor_threads: int = param(
        1, "numba threads for the shape-factor sweep (1 = serial)", low=1, high=64
    )
    publish_markers: bool = param(
        True, "publish /voxels/markers (only while someone subscribes)"
    )
    odom_frame: str = param("odom", "fixed frame of the output and of /odom")
    base_frame: str = param("base_link", "robot frame, child frame of /odom")
    camera_frame: str = param("camera_optical_frame", "frame of /camera/points")
    cloud_axes: str = param(
        "auto",
        "axes of the clouds' frame: optical (z forward, x right, y down, the topic contract) "
        "or auto: read from the first cloud that tells (an organised cloud's rays; an "
        "unorganised one's +x forward taken as x forward, y left, z up), a cloud in a camera "
        "body frame as Gazebo's depth camera gives it turned into the optical convention; the "
        "camera mount is the optical frame's either way",
        choices=("auto", "optical"),
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.min_range_m >= self.max_range_m:
            raise ConfigError(
                f"parameter 'min_range_m' ({self.min_range_m}) must be below 'max_range_m' "
                f"({self.max_range_m})"
            )
        if self.z_min_m >= self.z_max_m:
            raise ConfigError(
                f"parameter 'z_min_m' ({self.z_min_m}) must be below 'z_max_m' ({self.z_max_m})"
            )
        if 0.0 < self.support_max_weight < 1.0:
            raise ConfigError(
                f"parameter 'support_max_weight' ({self.support_max_weight}) must be 0 (no "
                "bound) or at least 1 (a point counts at least once)"
            )

    @property
    def T_base_optical(self) -> NDArray[np.float64]:
        """4×4 transform of the optical frame into base_link (the mount)."""
        return camera_mount_transform(self.camera_mount_xyz, self.camera_mount_rpy)


def _check_pose(T_odom_base: ArrayLike) -> NDArray[np.float64]:
    t = np.asarray(T_odom_base, dtype=np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError("T_odom_base must be a finite 4×4 transform")
    return t


@numba.njit(cache=True)
def _smooth_kernel(p: NDArray[np.float32], radius: int, gate: float, min_support: int
                   ) -> NDArray[np.float32]:
    h, w = p.shape[0], p.shape[1]
    r = np.full((h, w), np.nan, dtype=np.float64)
    for i in range(h):
        for j in range(w):
            x, y, z = p[i, j, 0], p[i, j, 1], p[i, j, 2]
            if np.isfinite(x) and np.isfinite(y) and np.isfinite(z):
                r[i, j] = math.sqrt(x * x + y * y + z * z)
    out = np.full((h, w, 3), np.nan, dtype=np.float32)
    for i in range(h):
        for j in range(w):
            ri = r[i, j]
            if not ri > 0.0:  # NaN or zero
                continue
            lim = gate * ri
            total = ri
            support = 0
            for a in range(max(i - radius, 0), min(i + radius + 1, h)):
                for b in range(max(j - radius, 0), min(j + radius + 1, w)):
                    rj = r[a, b]
                    if (a != i or b != j) and abs(rj - ri) <= lim:  # NaN compares False
                        total += rj
                        support += 1
            if support < min_support:
                continue
            scale = total / (support + 1) / ri
            for c in range(3):
                out[i, j, c] = p[i, j, c] * scale
    return out


def smooth_ranges(points_optical: ArrayLike, radius_px: int = 1, gate: float = 0.03,
                  min_support: int = 1) -> NDArray[np.float32]:
    """An organised cloud with each range averaged over its surface's image neighbours.

    Time-of-flight range noise is independent from pixel to pixel and along the ray, so the
    mean range of the pixel and its neighbours in a (2·radius+1)² image window that lie on the
    same surface — range within ``gate`` × the pixel's range, which keeps depth edges and
    one-pixel-wide legs apart from what lies behind them — divides the noise by up to
    2·radius+1 while keeping each point on its own ray. Pixels with fewer than
    ``min_support`` such neighbours (isolated outliers, mixed pixels between two surfaces)
    become NaN. Returns (H, W, 3) float32, NaN where invalid.
    """
    p = np.asarray(points_optical)
    if p.ndim != 3 or p.shape[-1] != 3 or not np.issubdtype(p.dtype, np.number):
        raise CloudFormatError(f"an organised cloud is (H, W, 3) numbers, got {p.shape}")
    return _smooth_kernel(np.ascontiguousarray(p, dtype=np.float32), int(radius_px),
                          float(gate), int(min_support))


def decimate(points_optical: ArrayLike, stride: int,
             lattice: RayLattice | None = None, read_lattice: bool = True) -> NDArray[Any]:
    """Every ``stride``-th row and column of an organised cloud (H, W, 3) with H > 1; of an
    unorganised one ((P, 3) or (1, P, 3)) the points of every ``stride``-th row and column
    of the camera's pixels, read from its rays (``lattice``, or :func:`ray_lattice` of this
    cloud unless ``read_lattice`` is false), or every ``stride``-th point when its rays tell
    no pixels; the cloud itself for a stride of 1."""
    p = np.asarray(points_optical)
    if stride <= 1 or p.ndim not in (2, 3) or p.shape[-1] != 3:
        return p  # what registration refuses, it refuses whole
    if p.ndim == 3 and p.shape[0] > 1:
        return p[::stride, ::stride]
    flat = p.reshape(-1, 3)
    if lattice is None and read_lattice:
        lattice = ray_lattice(flat)
    if lattice is None:
        return flat[::stride]
    col, row = lattice.pixels(flat)
    return flat[(col % stride == 0) & (row % stride == 0)]


@dataclass(frozen=True)
class RayLattice:
    """The pixel grid of a pinhole camera's unorganised cloud: a point of pixel (u, v) lies on
    x/z = (u - cx) / fx and y/z = (v - cy) / fy whatever its range, so x/z takes one value a
    column, ``1 / fx`` apart (and y/z one a row); ``phase_*`` is where the grid sits."""

    fx: float
    fy: float
    phase_x: float
    phase_y: float

    @property
    def focal_px(self) -> float:
        return math.sqrt(self.fx * self.fy)

    def pixels(self, points: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Column and row of each point (N, 3), counted from near the optical axis (with the
        principal point at the image's centre, an even image's column W/2 is 0); an invalid
        point gets -1 in both. Cache one lattice a camera (as :class:`Preprocessor` does): a
        grid whose phase lies near 0.25 may be numbered one apart from cloud to cloud."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = p[:, 0] / p[:, 2] * self.fx - self.phase_x
            ty = p[:, 1] / p[:, 2] * self.fy - self.phase_y
        ok = np.isfinite(tx) & np.isfinite(ty) & (p[:, 2] > 0.0)
        col = np.where(ok, np.rint(np.where(ok, tx, 0.0)), -1).astype(np.int64)
        row = np.where(ok, np.rint(np.where(ok, ty, 0.0)), -1).astype(np.int64)
        return col, row


def _lattice_axis(t: NDArray[np.float64], max_focal_px: float = 20000.0,
                  tolerance: float = 0.05) -> tuple[float, float] | None:
    """(focal, phase) of one axis's ray slopes ``t`` (x/z or y/z of the valid points), or None
    when they are not on one lattice (a lens's distortion, a cloud made of several)."""
    if t.size < 200:
        return None
    u = np.unique(t)
    gaps = np.diff(u)
    gaps = gaps[gaps > 1.0 / max_focal_px]  # float noise inside a column is far below
    if gaps.size < 10:
        return None
    focal = 1.0 / float(np.median(gaps))
    k = t * focal
    angle = 2.0 * np.pi * k
    phase = math.atan2(float(np.mean(np.sin(angle))), float(np.mean(np.cos(angle))))
    # One representative of the phase, in [0.25, 1.25): a grid with its principal point at
    # the image's centre sits at 0 (an odd image width) or 0.5 (an even one), far from the
    # representation's edge, so its numbering does not flip between clouds on float noise.
    phase = (phase / (2.0 * np.pi) - 0.25) % 1.0 + 0.25
    off = k - phase
    if np.mean(np.abs(off - np.rint(off)) < tolerance) < 0.95:
        return None
    return focal, phase


def ray_lattice(points_optical: ArrayLike, max_points: int = 100_000) -> RayLattice | None:
    """The pixel grid an unorganised pinhole cloud was made on (:class:`RayLattice`), or None
    when its rays are on none (too few valid points, or no one lattice a axis)."""
    p = np.asarray(points_optical)
    if p.shape[-1:] != (3,) or not np.issubdtype(p.dtype, np.number):
        return None
    flat = p.reshape(-1, 3)[:max_points].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = np.isfinite(flat).all(axis=1) & (flat[:, 2] > 0.0)
        flat = flat[ok]
        tx, ty = flat[:, 0] / flat[:, 2], flat[:, 1] / flat[:, 2]
    ax, ay = _lattice_axis(tx), _lattice_axis(ty)
    if ax is None or ay is None:
        return None
    return RayLattice(ax[0], ay[0], ax[1], ay[1])


#: Unorganised clouds that may fail to tell the camera's figures before the fallback is kept
#: (reading them costs tens of milliseconds a cloud).
UNORGANISED_TRIES = 10
#: The key every unorganised cloud's figures are kept under (:func:`_camera_key`).
UNORGANISED = (-1,)


class CameraFigures:
    """What a camera's clouds tell of it (a focal length, a stride, a pixel grid), kept by
    cloud shape once read. A shape whose clouds cannot tell reads the next cloud again; an
    unorganised camera's fallback is kept after UNORGANISED_TRIES of them (an organised
    cloud is cheap to read again)."""

    def __init__(self) -> None:
        self._values: dict[tuple[int, ...], Any] = {}
        self._fails: dict[tuple[int, ...], int] = {}

    def get(self, key: tuple[int, ...], read: Callable[[], Any], fallback: Any) -> Any:
        """The figure kept under ``key``, else ``read()`` (kept unless None), else
        ``fallback``."""
        if key in self._values:
            return self._values[key]
        value = read()
        if value is not None:
            self._values[key] = value
            return value
        if key == UNORGANISED:
            self._fails[key] = self._fails.get(key, 0) + 1
            if self._fails[key] >= UNORGANISED_TRIES:
                self._values[key] = fallback
        return fallback


def _read(cache: CameraFigures | None, key: tuple[int, ...], read: Callable[[], Any],
          fallback: Any) -> Any:
    if cache is None:
        value = read()
        return fallback if value is None else value
    return cache.get(key, read, fallback)


def _camera_key(points_optical: ArrayLike) -> tuple[int, ...]:
    """What a camera's cached figures are kept under: an organised cloud's (H, W); every
    unorganised cloud (its point count changes from cloud to cloud) under one key."""
    shape = tuple(np.shape(points_optical)[:-1])
    return shape if len(shape) == 2 and min(shape) >= 2 else UNORGANISED


def auto_pixel_stride(config: PreprocessorConfig, points_optical: ArrayLike) -> int | None:
    """``pixel_stride`` 0: the largest stride s at which the cloud's camera, its focal length
    f read from its rays (:func:`cloud_focal_px`), keeps f / s >= 1.5
    ``support_reference_focal_px``; None when the cloud cannot tell (nearly empty, or
    unorganised on no pixel grid) or the reference is off."""
    if config.support_reference_focal_px <= 0.0:
        return None
    focal = cloud_focal_px(points_optical)
    if focal is None:
        return None
    return max(1, math.floor(focal / (1.5 * config.support_reference_focal_px)))


def pixel_stride_for(config: PreprocessorConfig, points_optical: ArrayLike,
                     cache: CameraFigures | None = None) -> int:
    """The stride this cloud is decimated by: ``pixel_stride``, or for 0 the one of its
    camera (:func:`auto_pixel_stride`; 1 when the cloud cannot tell). ``cache`` keeps it
    once a cloud shape's focal length has been read, as :func:`support_range_m` does."""
    if config.pixel_stride > 0:
        return int(config.pixel_stride)
    return int(_read(cache, _camera_key(points_optical),
                     lambda: auto_pixel_stride(config, points_optical), 1))


def register_points(
    points_optical: ArrayLike,
    T_odom_base: ArrayLike,
    config: PreprocessorConfig,
) -> NDArray[np.float32]:
    """Registered points of one cloud (DESIGN 2.1).

    Args:
        points_optical: (H, W, 3) organised or (P, 3) points in the camera optical frame,
            metres; NaN/Inf rows are invalid and dropped.
        T_odom_base: (4, 4) robot pose at the cloud's stamp.
        config: mount, range and height crops.

    An organised cloud (H and W over 1) is first smoothed along the rays
    (:func:`smooth_ranges`, parameters ``range_smoothing_*``) when ``range_smoothing_px`` > 0.

    Returns:
        (Q, 3) float32 points in odom, metres: finite, min_range_m ≤ range ≤ max_range_m
        from the camera, z_min_m ≤ z ≤ z_max_m and |z| ≥ floor_crop_m.

    Raises ``CloudFormatError`` when the array is not (..., 3) numeric.
    """
    return register_cloud(points_optical, T_odom_base, config)[0]


def register_cloud(
    points_optical: ArrayLike,
    T_odom_base: ArrayLike,
    config: PreprocessorConfig,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """:func:`register_points` and the range (Q,) float32 at which each kept point was
    measured (its distance from the camera, metres)."""
    pts = np.asarray(points_optical)
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3 or not np.issubdtype(pts.dtype, np.number):
        raise CloudFormatError(f"cloud must be (H, W, 3) or (P, 3) numbers, got {pts.shape}")
    if pts.ndim == 3 and min(pts.shape[:2]) > 1 and config.range_smoothing_px > 0:
        pts = smooth_ranges(pts, config.range_smoothing_px, config.range_smoothing_gate,
                            config.range_min_support)
    p = pts.reshape(-1, 3).astype(np.float32, copy=False)
    t = _check_pose(T_odom_base) @ config.T_base_optical
    with np.errstate(invalid="ignore"):
        r2 = np.einsum("ij,ij->i", p, p)  # NaN/Inf rows fail both comparisons below
        keep = (r2 >= np.float32(config.min_range_m) ** 2) & (
            r2 <= np.float32(config.max_range_m) ** 2
        )
    p = p[keep]
    r2 = r2[keep]
    out = p @ t[:3, :3].T.astype(np.float32) + t[:3, 3].astype(np.float32)
    z = out[:, 2]
    keep = (z >= config.z_min_m) & (z <= config.z_max_m)
    if config.floor_crop_m > 0.0:
        keep &= np.abs(z) >= config.floor_crop_m
    return np.ascontiguousarray(out[keep]), np.sqrt(r2[keep])


def cloud_focal_px(points_optical: ArrayLike, min_pairs: int = 50) -> float | None:
    """The focal length sqrt(fx fy), pixels, of the pinhole camera that made a cloud, or None
    (fewer than ``min_pairs`` pairs of valid neighbours along a row or a column, or an
    unorganised cloud whose rays lie on no pixel grid).

    A pixel's point lies on its ray whatever its range (noise, flying pixels and outliers
    move it along the ray), so x/z grows by exactly 1/fx from a pixel to its right-hand
    neighbour and y/z by 1/fy from a pixel to the one below: the medians of those steps over
    valid neighbours (every eighth row or column) give fx and fy. An unorganised cloud (a
    RealSense driver's default, valid points only) gives them through its grid of x/z and y/z
    values (:func:`ray_lattice`).
    """
    p = np.asarray(points_optical)
    if p.ndim in (2, 3) and p.shape[-1] == 3 and (p.ndim == 2 or min(p.shape[:2]) < 2):
        lattice = ray_lattice(p)  # unorganised: the pixel grid from the rays
        return None if lattice is None else lattice.focal_px
    if p.ndim != 3 or min(p.shape[:2]) < 2 or p.shape[2] != 3:
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        rows = p[::8].astype(np.float64)
        cols = p[:, ::8].astype(np.float64)
        tx = rows[..., 0] / rows[..., 2]
        ty = cols[..., 1] / cols[..., 2]
        dx = np.diff(tx, axis=1)
        dy = np.diff(ty, axis=0)
    dx = dx[np.isfinite(dx) & (dx > 0.0)]
    dy = dy[np.isfinite(dy) & (dy > 0.0)]
    if dx.size < min_pairs or dy.size < min_pairs:
        return None
    return float(1.0 / math.sqrt(float(np.median(dx)) * float(np.median(dy))))


def support_range_m(config: PreprocessorConfig, points_optical: ArrayLike,
                    cache: CameraFigures | None = None) -> float:
    """``support_reference_range_m`` for this cloud: scaled by the cloud's focal length over
    ``support_reference_focal_px`` (the ratio rounded to 0.01) when both are known.

    ``cache`` keeps the result once a cloud shape's focal length has been read: a camera's
    rays do not change, and a cloud that cannot tell leaves it to the next one."""
    r0 = config.support_reference_range_m
    if r0 <= 0.0 or config.support_reference_focal_px <= 0.0:
        return r0

    def scaled() -> float | None:
        focal = cloud_focal_px(points_optical)
        return None if focal is None else r0 * round(
            focal / config.support_reference_focal_px, 2)

    return float(_read(cache, _camera_key(points_optical), scaled, r0))


def cloud_point_support(config: PreprocessorConfig, points_optical: ArrayLike,
                        range_m: ArrayLike, cache: CameraFigures | None = None
                        ) -> NDArray[np.float64] | None:
    """:func:`point_support` of a registered cloud's points (``range_m`` from
    :func:`register_cloud`) with ``config``'s range (:func:`support_range_m`) and bound."""
    return point_support(range_m, support_range_m(config, points_optical, cache),
                         config.support_max_weight)


def point_support(range_m: ArrayLike, reference_range_m: float, max_weight: float = 0.0
                  ) -> NDArray[np.float64] | None:
    """What each point counts towards ``min_points_per_voxel``: ``max(1, (r / r0)^2)``, at
    most ``max_weight`` when that is > 0, or None (every point 1) when ``reference_range_m``
    is 0.

    A camera's rays spread as r^2, so a surface at range r gives a voxel (r0 / r)^2 of the
    points it gives at r0: weighted so, a far surface's voxels pass the same threshold as a
    near one's instead of thinning out into scattered voxels (range noise at a few metres
    spreads a surface over several voxels along the rays, each holding one or two points).
    """
    if reference_range_m <= 0.0:
        return None
    r = np.asarray(range_m, dtype=np.float64)
    w = np.maximum(1.0, (r / float(reference_range_m)) ** 2)
    if max_weight > 0.0:
        np.minimum(w, float(max_weight), out=w)
    return w


class Preprocessor:
    """Registered clouds in, one :class:`VoxelFrame` a cloud out (the last K accumulated).

    ``last_timings_ms`` holds the time of each stage of the last :meth:`process` call:
    ``registration``, ``voxels`` (quantisation + accumulation), ``shape_factors``, ``total``.
    """

    def __init__(self, config: PreprocessorConfig | None = None) -> None:
        self.config = config if config is not None else PreprocessorConfig()
        self._accumulator = VoxelAccumulator(
            self.config.accumulate_clouds, self.config.voxel_size_m
        )
        self.last_timings_ms: dict[str, float] = {}
        # the camera's figures read from its clouds, once each: the support range and the
        # stride (by cloud shape, as the focal length is read), an unorganised cloud's grid
        self._support_range = CameraFigures()
        self._strides = CameraFigures()
        self._lattice = CameraFigures()
        # cloud_axes auto: the axes of each cloud frame, once a cloud of it has told them
        self._axes = AxesReader(UNORGANISED_TRIES)
        #: The last cloud in the optical convention, before decimation.
        self.last_optical: Any = None

    def reset(self) -> None:
        """Forget the accumulated clouds."""
        self._accumulator.clear()

    @property
    def clouds_held(self) -> int:
        return len(self._accumulator)

    @property
    def axes(self) -> CloudAxes | None:
        """The axes of the last cloud's frame (optical, or read from the clouds with
        ``cloud_axes: auto``); None while no cloud of that frame has told them (it is taken
        as optical until one does)."""
        return OPTICAL if self.config.cloud_axes != "auto" else self._axes.last

    def to_optical(self, points: ArrayLike, frame_id: str = "") -> Any:
        """A cloud of frame ``frame_id`` in the optical convention (see
        :mod:`chair_perception.core.cloud_axes`); a frame's axes are read once."""
        if self.config.cloud_axes != "auto":
            return points
        out = self._axes.to_optical(points, frame_id)
        if self._axes.found_late:
            # the clouds before, taken as optical, were not: not among the last K
            self._accumulator.clear()
        return out

    def pixel_stride(self, points_optical: ArrayLike) -> int:
        """The stride this cloud is decimated by (:func:`pixel_stride_for`, read once a cloud
        shape)."""
        return pixel_stride_for(self.config, points_optical, self._strides)

    def process(
        self,
        points_optical: ArrayLike,
        T_odom_base: ArrayLike,
        stamp_s: float,
        frame_id: str = "",
    ) -> VoxelFrame:
        """Register one cloud, add it to the last K, return the voxel set with shape factors.

        Args:
            points_optical: (H, W, 3) or (P, 3) float points, optical frame, metres, NaN
                invalid (another frame's axes are turned with ``cloud_axes: auto``).
            T_odom_base: (4, 4) robot pose at ``stamp_s`` (interpolated odometry).
            stamp_s: the cloud's stamp, seconds; the frame's stamp.
            frame_id: the cloud's frame, whose axes are read once (``cloud_axes: auto``).

        Raises ``CloudFormatError``/``ValueError`` for a bad cloud or pose; the accumulated
        state is unchanged then.
        """
        cfg = self.config
        t0 = time.perf_counter()
        points_optical = self.last_optical = self.to_optical(points_optical, frame_id)
        stride = self.pixel_stride(points_optical)
        lattice = None
        if stride > 1 and _camera_key(points_optical) == UNORGANISED:
            cloud = points_optical
            lattice = self._lattice.get(UNORGANISED, lambda: ray_lattice(cloud), None)
        points_optical = decimate(points_optical, stride, lattice, read_lattice=False)
        pts, range_m = register_cloud(points_optical, T_odom_base, cfg)
        t1 = time.perf_counter()
        self._accumulator.add_points(
            pts, cloud_point_support(cfg, points_optical, range_m, self._support_range))
        ijk, counts = self._accumulator.voxels(cfg.min_points_per_voxel)
        t2 = time.perf_counter()
        factors = _sf.shape_factors(
            ijk, cfg.voxel_size_m, cfg.window_voxels, cfg.normalization,
            threads=cfg.shape_factor_threads,
        )
        t3 = time.perf_counter()
        self.last_timings_ms = {
            "registration": 1e3 * (t1 - t0),
            "voxels": 1e3 * (t2 - t1),
            "shape_factors": 1e3 * (t3 - t2),
            "total": 1e3 * (t3 - t0),
        }
        return VoxelFrame(stamp_s, np.asarray(cfg.voxel_size_m), ijk, counts, factors)


def preprocess_clouds(
    clouds: Sequence[tuple[ArrayLike, ArrayLike, float]],
    config: PreprocessorConfig | None = None,
) -> VoxelFrame:
    """Pure form of :class:`Preprocessor`: the frame of the last K of ``clouds``.

    ``clouds`` is a sequence of ``(points_optical, T_odom_base, stamp_s)``, oldest first;
    only the last ``accumulate_clouds`` count. The frame's stamp is the last cloud's.
    """
    cfg = config if config is not None else PreprocessorConfig()
    if not clouds:
        raise ValueError("preprocess_clouds needs at least one cloud")
    recent = list(clouds)[-cfg.accumulate_clouds:]
    acc = VoxelAccumulator(cfg.accumulate_clouds, cfg.voxel_size_m)
    lattice: RayLattice | None = None
    for p, t, _ in recent:
        if cfg.cloud_axes == "auto":
            axes = cloud_axes(p)
            p = p if axes is None else axes.to_optical(p)
        stride = pixel_stride_for(cfg, p)
        if stride > 1 and _camera_key(p) == UNORGANISED and lattice is None:
            lattice = ray_lattice(p)  # one grid for the camera, as the class keeps it
        p = decimate(p, stride, lattice, read_lattice=False)
        pts, range_m = register_cloud(p, t, cfg)
        acc.add_points(pts, cloud_point_support(cfg, p, range_m))
    ijk, counts = acc.voxels(cfg.min_points_per_voxel)
    factors = _sf.shape_factors(ijk, cfg.voxel_size_m, cfg.window_voxels, cfg.normalization)
    return VoxelFrame(recent[-1][2], np.asarray(cfg.voxel_size_m), ijk, counts, factors)


def warmup(threads: int = 1) -> None:
    """Compile/load the numba kernels used by :class:`Preprocessor` (call at node start)."""
    _sf.warmup(threads)
    smooth_ranges(np.ones((3, 3, 3), dtype=np.float32))
