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

from chair_perception.core.geometry import R_BODY_OPTICAL, camera_mount_transform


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


def _valid_points(points_optical: ArrayLike, max_range_m: float,
                  max_points: int) -> NDArray[np.float64]:
    """Valid points within range, of at most about ``max_points`` evenly spread points."""
    p = np.asarray(points_optical).reshape(-1, 3)
    if len(p) > max_points:
        p = p[:: len(p) // max_points + 1]
    p = p.astype(np.float64)
    with np.errstate(invalid="ignore"):
        r2 = np.einsum("ij,ij->i", p, p)
        return p[(r2 > 0.01) & (r2 <= max_range_m ** 2)]


def fit_floor(points_optical: ArrayLike, T_base_optical: ArrayLike,
              rng: np.random.Generator, *, max_range_m: float = 5.0,
              band_m: tuple[float, float] = (-0.8, 0.8),
              max_tilt_rad: float = math.radians(25.0),
              inlier_m: float = 0.03, below_m: float = 0.10, iterations: int = 120,
              min_inliers: int = 300,
              max_points: int = 6000) -> FloorFit | None:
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
    p = _valid_points(points_optical, max_range_m, 8 * max_points)
    if len(p) == 0:
        return None
    up_prior = t[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # base +z in the optical frame
    z_base = p @ (t[:3, :3].T @ np.array([0.0, 0.0, 1.0])) + t[2, 3]
    cand = p[(z_base > band_m[0]) & (z_base < band_m[1])]
    if len(cand) < min_inliers:
        return None
    if len(cand) > max_points:
        cand = cand[rng.integers(0, len(cand), max_points)]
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


def mount_from_floor(fits: Sequence[FloorFit], xyz: ArrayLike, rpy: ArrayLike,
                     min_clouds: int = 5, base_height_m: float = 0.0) -> FloorMount | None:
    """The assumed mount (``xyz``, ``rpy``) with the roll, pitch and height the floor of
    ``fits`` gives (the mean normal, the median height), so that the floor is level and at
    z = 0 in ``odom``, the base frame being ``base_height_m`` high there (the odometry's z: 0
    for a planar robot's); x, y and yaw as assumed. None with fewer than ``min_clouds``
    fits."""
    if len(fits) < min_clouds:
        return None
    x0, y0, z0 = (float(v) for v in np.asarray(xyz, dtype=np.float64))
    yaw = float(np.asarray(rpy, dtype=np.float64)[2])
    ups = np.array([f.up for f in fits], dtype=np.float64)
    up = ups.mean(axis=0)
    up /= np.linalg.norm(up)
    height = float(np.median([f.height_m for f in fits]))
    # The floor's up in the camera body frame is R^T e_z = (-sin p, sin r cos p, cos r cos p)
    # for R = Rz(yaw) Ry(p) Rx(r): roll and pitch whatever the yaw.
    ub = R_BODY_OPTICAL @ up
    roll = math.atan2(float(ub[1]), float(ub[2]))
    pitch = math.atan2(-float(ub[0]), math.hypot(float(ub[1]), float(ub[2])))
    assumed_up = camera_mount_transform(xyz, rpy)[:3, :3] @ up  # the floor's up, in base
    tilt = math.acos(max(-1.0, min(1.0, float(assumed_up[2]))))
    new_z = height - float(base_height_m)
    return FloorMount((round(x0, 4) + 0.0, round(y0, 4) + 0.0, round(new_z, 4) + 0.0),
                      (round(roll, 5) + 0.0, round(pitch, 5) + 0.0, yaw),
                      new_z - z0, tilt, len(fits))


#: How far the floor's mount may lie from the assumed one before it counts as another mount.
FLOOR_HEIGHT_TOLERANCE_M = 0.05
FLOOR_TILT_TOLERANCE_RAD = math.radians(3.0)


def floor_disagrees(floor: FloorMount) -> bool:
    """Whether the floor says another mount than the one it was searched near (by more than
    5 cm in height or 3 degrees of tilt)."""
    return (abs(floor.height_change_m) > FLOOR_HEIGHT_TOLERANCE_M
            or floor.tilt_change_rad > FLOOR_TILT_TOLERANCE_RAD)
