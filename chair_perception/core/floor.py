"""The camera mount as the floor shows it: height, pitch and roll from the floor plane.

Without tf2, the camera mount is a parameter or a recording's ``/tf_static``; a recording of
another robot may carry none, and a mount a few centimetres or degrees off moves every voxel
(a 0.8 m camera taken for the default 1.1 m one made chairs of everything). The floor fixes
three of the mount's six numbers: the camera's height above it and the tilt of its optical
axis (pitch and roll). :func:`fit_floor` finds the floor in clouds (the camera optical frame)
by RANSAC, near where the assumed mount puts it, and :func:`mount_from_floor` turns the
assumed mount so that the floor is level and at z = 0 under ``base_link``, keeping its x, y
and yaw, which the floor cannot tell.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.geometry import camera_mount_from_transform, camera_mount_transform


@dataclass(frozen=True)
class FloorFit:
    """The floor plane in the camera optical frame: unit normal ``up`` (pointing to the
    camera's side) and the camera's ``height_m`` above it, from ``inliers`` points."""

    up: tuple[float, float, float]
    height_m: float
    inliers: int


@dataclass(frozen=True)
class FloorMount:
    """The mount the floor gives (parameters of ``camera_mount_xyz`` / ``camera_mount_rpy``)
    and how far it is from the assumed one."""

    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    height_change_m: float
    tilt_change_rad: float
    clouds: int

    def describe(self) -> str:
        return (f"the floor in {self.clouds} clouds puts the camera {self.xyz[2]:.3f} m high, "
                f"pitch {math.degrees(self.rpy[1]):.1f} deg, roll "
                f"{math.degrees(self.rpy[0]):.1f} deg")


def _valid_points(points_optical: ArrayLike, max_range_m: float) -> NDArray[np.float64]:
    p = np.asarray(points_optical, dtype=np.float64).reshape(-1, 3)
    with np.errstate(invalid="ignore"):
        r2 = np.einsum("ij,ij->i", p, p)
        return p[(r2 > 0.01) & (r2 <= max_range_m ** 2)]


def fit_floor(points_optical: ArrayLike, T_base_optical: ArrayLike,
              rng: np.random.Generator, *, max_range_m: float = 5.0,
              band_m: tuple[float, float] = (-0.8, 0.8),
              max_tilt_rad: float = math.radians(25.0),
              inlier_m: float = 0.03, below_m: float = 0.10, iterations: int = 150,
              min_inliers: int = 300,
              max_points: int = 20000) -> FloorFit | None:
    """The floor in one cloud, or None when it shows too little of one.

    Candidates are the valid points within ``max_range_m`` that the assumed mount
    ``T_base_optical`` puts at a height within ``band_m`` in ``base_link`` (a camera up to
    0.8 m higher or lower than assumed); a plane through three
    of them whose normal is within ``max_tilt_rad`` of the mount's up is scored by the points
    within ``inlier_m`` of it (``iterations`` draws from ``rng``) when at most a tenth as many
    lie more than ``below_m`` under it (a table top has the floor under it); the best,
    refitted to its inliers by least squares, is the floor when it holds ``min_inliers``
    points and lies below the camera.
    """
    t = np.asarray(T_base_optical, dtype=np.float64)
    p = _valid_points(points_optical, max_range_m)
    if len(p) == 0:
        return None
    up_prior = t[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # base +z in the optical frame
    z_base = p @ (t[:3, :3].T @ np.array([0.0, 0.0, 1.0])) + t[2, 3]
    cand = p[(z_base > band_m[0]) & (z_base < band_m[1])]
    if len(cand) < min_inliers:
        return None
    if len(cand) > max_points:
        cand = cand[rng.choice(len(cand), max_points, replace=False)]
    cos_tilt = math.cos(max_tilt_rad)
    planes: list[tuple[int, NDArray[np.float64], float]] = []
    picks = rng.integers(0, len(cand), size=(iterations, 3))
    for i, j, k in picks:
        n = np.cross(cand[j] - cand[i], cand[k] - cand[i])
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:
            continue
        n /= norm
        if float(n @ up_prior) < 0.0:
            n = -n
        if float(n @ up_prior) < cos_tilt:
            continue
        d = -float(n @ cand[i])  # plane n.x + d = 0; the camera (origin) is d above it
        dist = cand @ n + d
        count = int(np.count_nonzero(np.abs(dist) < inlier_m))
        # The floor has nothing under it but noise: a table top or a seat has the floor
        # under it, a plane across the floor half of it.
        below = int(np.count_nonzero(dist < -below_m))
        if count >= min_inliers and below <= 0.1 * count:
            planes.append((count, n, d))
    if not planes:
        return None
    _, best_n, best_d = max(planes, key=lambda p: p[0])
    inl = cand[np.abs(cand @ best_n + best_d) < inlier_m]
    centre = inl.mean(axis=0)
    _, _, vt = np.linalg.svd(inl - centre, full_matrices=False)
    n = vt[2]
    if float(n @ up_prior) < 0.0:
        n = -n
    d = -float(n @ centre)
    if d <= 0.0 or float(n @ up_prior) < cos_tilt:
        return None
    return FloorFit((float(n[0]), float(n[1]), float(n[2])), d, len(inl))


def _turn_onto(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """The smallest rotation taking unit vector ``a`` onto unit vector ``b``."""
    v = np.cross(a, b)
    c = float(a @ b)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return np.eye(3)
    k = v / s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    angle = math.atan2(s, c)
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx


def mount_from_floor(fits: Sequence[FloorFit], xyz: ArrayLike, rpy: ArrayLike,
                     min_clouds: int = 5, base_height_m: float = 0.0) -> FloorMount | None:
    """The assumed mount (``xyz``, ``rpy``) turned and raised so that the floor of ``fits``
    (the median height and the mean normal) is level and at z = 0 in ``odom``, the base
    frame being ``base_height_m`` high there (the odometry's z: 0 for a planar robot's); None
    with fewer than ``min_clouds`` fits."""
    if len(fits) < min_clouds:
        return None
    t = camera_mount_transform(xyz, rpy)
    r = t[:3, :3]
    ups = np.array([f.up for f in fits], dtype=np.float64)
    up = ups.mean(axis=0)
    up /= np.linalg.norm(up)
    height = float(np.median([f.height_m for f in fits]))
    turn = _turn_onto(r @ up, np.array([0.0, 0.0, 1.0]))  # about a level axis: yaw kept
    out = np.eye(4)
    out[:3, :3] = turn @ r
    out[:3, 3] = (float(t[0, 3]), float(t[1, 3]), height - float(base_height_m))
    new_xyz, new_rpy = camera_mount_from_transform(out)
    tilt = math.acos(max(-1.0, min(1.0, float((r @ up)[2]))))
    return FloorMount(tuple(round(v, 4) + 0.0 for v in new_xyz),  # type: ignore[arg-type]
                      tuple(round(v, 5) + 0.0 for v in new_rpy),  # type: ignore[arg-type]
                      height - float(base_height_m) - float(t[2, 3]), tilt, len(fits))


#: How far the floor's mount may lie from the assumed one before it counts as another mount.
FLOOR_HEIGHT_TOLERANCE_M = 0.05
FLOOR_TILT_TOLERANCE_RAD = math.radians(3.0)


def floor_disagrees(floor: FloorMount) -> bool:
    """Whether the floor says another mount than the one it was searched near (by more than
    5 cm in height or 3 degrees of tilt)."""
    return (abs(floor.height_change_m) > FLOOR_HEIGHT_TOLERANCE_M
            or floor.tilt_change_rad > FLOOR_TILT_TOLERANCE_RAD)
