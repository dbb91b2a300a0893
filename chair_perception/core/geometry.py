"""Rigid transforms, quaternions and the camera mount.

Conventions (REP 103 / REP 105):

- Quaternions are ``(x, y, z, w)``, as in ``geometry_msgs/Quaternion``.
- ``base_link``: x forward, y left, z up, on the floor under the robot's centre.
- Camera body frame: x forward, y left, z up. Camera optical frame: z forward, x right, y down.
- ``T_a_b`` is a 4×4 homogeneous matrix that maps points in frame ``b`` to frame ``a``.
- Yaw is the rotation about +z, in radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Rotation taking optical-frame coordinates (z forward, x right, y down) to camera-body
#: coordinates (x forward, y left, z up): x_b = z_o, y_b = -x_o, z_b = -y_o.
R_BODY_OPTICAL: NDArray[np.float64] = np.array(
    [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
)

_UNIT_TOLERANCE = 1e-3


def finite_rows(points: NDArray[np.floating] | Sequence[NDArray[np.floating]]
                ) -> NDArray[np.bool_]:
    """Whether each row of ``points`` is finite in every column: an (N, D) array, or its D
    columns of N values each (a table's columns, as ``io.pointcloud.read_table`` gives them).

    Column by column: ``np.isfinite(points).all(axis=1)`` reduces along the short axis and
    took 1.7 ms for 43k voxels against 0.1 ms so, a part of every frame of the graph's nodes.
    """
    columns = list(points.T) if isinstance(points, np.ndarray) else list(points)
    ok = np.ones(len(columns[0]) if columns else 0, dtype=bool)
    for values in columns:
        ok &= np.isfinite(values)
    return ok


def in_square(xy: NDArray[np.floating], centre: ArrayLike, half_m: float) -> NDArray[np.bool_]:
    """Whether each point of ``xy`` (N, >= 2; x and y are read) lies strictly within
    ``half_m`` of ``centre`` in x and in y (``max(|dx|, |dy|) < half_m``; NaN never does),
    column by column for the same reason as :func:`finite_rows`."""
    c = np.asarray(centre, dtype=np.float64).reshape(-1)
    return (np.abs(xy[:, 0] - c[0]) < half_m) & (np.abs(xy[:, 1] - c[1]) < half_m)


def normalize_quaternion(q: ArrayLike) -> NDArray[np.float64]:
    """Return ``q`` (shape (4,) or (N, 4), x y z w) scaled to unit norm.

    Raises ``ValueError`` for non-finite or (near) zero quaternions.
    """
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(norm < 1e-9):
        raise ValueError(f"quaternion must be finite and non-zero, got {q.tolist()}")
    return q / norm


def is_unit_quaternion(q: ArrayLike, tolerance: float = _UNIT_TOLERANCE) -> bool:
    """True when ``q`` is finite and its norm is within ``tolerance`` of one."""
    q = np.asarray(q, dtype=np.float64)
    return bool(np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) <= tolerance)


def quat_to_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix (3, 3) of a unit quaternion (x, y, z, w)."""
    x, y, z, w = normalize_quaternion(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(rotation: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (3, 3)."""
    m = np.asarray(rotation, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    out = normalize_quaternion(q)
    return out if out[3] >= 0 else -out


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """Rotation (3, 3) of fixed-axis roll, pitch, yaw: ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def matrix_to_rpy(rotation: ArrayLike) -> tuple[float, float, float]:
    """Fixed-axis (roll, pitch, yaw) of a rotation matrix, the inverse of
    :func:`rpy_to_matrix` (pitch in [-pi/2, pi/2]; at +-pi/2 the roll is taken as 0)."""
    m = np.asarray(rotation, dtype=np.float64)
    pitch = float(np.arcsin(np.clip(-m[2, 0], -1.0, 1.0)))
    if abs(m[2, 0]) < 1.0 - 1e-9:
        roll = float(np.arctan2(m[2, 1], m[2, 2]))
        yaw = float(np.arctan2(m[1, 0], m[0, 0]))
    else:  # gimbal lock: only roll - yaw (or roll + yaw) is defined
        roll = 0.0
        yaw = float(np.arctan2(-m[0, 1], m[1, 1]))
    return roll, pitch, yaw


def yaw_to_quat(yaw: float) -> NDArray[np.float64]:
    """Quaternion (x, y, z, w) of a rotation by ``yaw`` radians about +z."""
    return np.array([0.0, 0.0, np.sin(yaw / 2.0), np.cos(yaw / 2.0)])


def quat_to_yaw(q: ArrayLike) -> float:
    """Heading (rotation about +z, radians in (-pi, pi]) of a quaternion (x, y, z, w)."""
    x, y, z, w = normalize_quaternion(q)
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64]:
    """Angles wrapped to [-pi, pi)."""
    a = np.asarray(angle, dtype=np.float64)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def slerp(q0: ArrayLike, q1: ArrayLike, t: float) -> NDArray[np.float64]:
    """Spherical linear interpolation between unit quaternions, ``t`` in [0, 1]."""
    a = normalize_quaternion(q0)
    b = normalize_quaternion(q1)
    dot = float(np.dot(a, b))
    if dot < 0.0:  # the shorter arc
        b, dot = -b, -dot
    if dot > 0.9995:  # nearly parallel: linear interpolation is exact enough and stable
        return normalize_quaternion(a + t * (b - a))
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    s = np.sin(theta)
    return (np.sin((1.0 - t) * theta) * a + np.sin(t * theta) * b) / s


def make_transform(rotation: ArrayLike, translation: ArrayLike) -> NDArray[np.float64]:
    """4×4 homogeneous transform from a rotation (3, 3) and a translation (3,)."""
    t = np.eye(4)
    t[:3, :3] = np.asarray(rotation, dtype=np.float64)
    t[:3, 3] = np.asarray(translation, dtype=np.float64)
    return t


def pose_to_transform(position: ArrayLike, quaternion: ArrayLike) -> NDArray[np.float64]:
    """4×4 transform of a pose: position (3,) metres, orientation quaternion (x, y, z, w)."""
    return make_transform(quat_to_matrix(quaternion), position)


def invert_transform(t: ArrayLike) -> NDArray[np.float64]:
    """Inverse of a rigid 4×4 transform."""
    t = np.asarray(t, dtype=np.float64)
    r = t[:3, :3]
    return make_transform(r.T, -r.T @ t[:3, 3])


def transform_points(t: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """Apply a 4×4 transform to points (N, 3); returns float64 (N, 3)."""
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ t[:3, :3].T + t[:3, 3]


def camera_mount_transform(xyz: ArrayLike, rpy: ArrayLike) -> NDArray[np.float64]:
    """``T_base_optical``: the optical frame of a camera mounted at ``xyz`` (metres, base_link)
    with its body frame (x forward) turned by ``rpy`` (radians, fixed axes) in base_link.

    A positive pitch tilts the camera down: the default mount of the papers is
    ``xyz = (0, 0, 1.1)``, ``rpy = (0, 0.2618, 0)`` (1.1 m high, 15° down).
    """
    roll, pitch, yaw = (float(v) for v in np.asarray(rpy, dtype=np.float64))
    r_base_body = rpy_to_matrix(roll, pitch, yaw)
    return make_transform(r_base_body @ R_BODY_OPTICAL, xyz)


def yaw_rotation(yaw: ArrayLike) -> NDArray[np.float64]:
    """Rotations about z: (..., 2, 2) of angles ``yaw`` (...,) radians."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def camera_mount_from_transform(t_base_optical: ArrayLike
                                ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The ``(xyz, rpy)`` mount parameters of :func:`camera_mount_transform` that give the
    optical-frame pose ``t_base_optical`` (4, 4) in base_link (its inverse)."""
    t = np.asarray(t_base_optical, dtype=np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError("t_base_optical must be a finite 4x4 transform")
    rpy = matrix_to_rpy(t[:3, :3] @ R_BODY_OPTICAL.T)
    xyz = (float(t[0, 3]), float(t[1, 3]), float(t[2, 3]))
    return xyz, rpy


def chain_transform(edges: Sequence[tuple[str, str, ArrayLike]], target: str, source: str
                    ) -> NDArray[np.float64] | None:
    """``T_target_source`` (4, 4) through a tree of transforms, or None if the frames are not
    connected. ``edges``: (parent, child, ``T_parent_child``), as ``/tf_static`` holds them;
    an edge may be walked either way; a later edge of the same child replaces an earlier."""
    latest: dict[str, tuple[str, NDArray[np.float64]]] = {}
    for parent, child, t in edges:
        latest[str(child)] = (str(parent), np.asarray(t, dtype=np.float64))
    links: dict[str, list[tuple[str, NDArray[np.float64]]]] = {}
    for child, (parent, t) in latest.items():
        links.setdefault(parent, []).append((child, t))
        links.setdefault(child, []).append((parent, invert_transform(t)))
    # Breadth-first from the target: T_target_frame for every frame reached.
    reached: dict[str, NDArray[np.float64]] = {target: np.eye(4)}
    queue = [target]
    while queue:
        frame = queue.pop(0)
        if frame == source:
            return reached[frame]
        for other, t in links.get(frame, []):
            if other not in reached:
                reached[other] = reached[frame] @ t
                queue.append(other)
    return None


class OccupiedCells:
    """Occupied points binned on a lattice of ``cell_m`` cubes, for line-of-sight tests.

    ``crossed(start, end, stop_before_m)`` counts the distinct cells the segment from
    ``start`` to ``end`` passes through (sampled every half cell, up to ``stop_before_m``
    before ``end``: what lies at the end point itself does not hide it) that an occupied
    point blocks; ``crossed_many`` does so for many ends at once. ``height_m``: each point
    stands for a voxel of that height, centred on it, and blocks a sample of the segment
    within half its height above or below (a stack of voxels taller than the cells then
    leaves no gaps between its rows).
    """

    def __init__(self, points_m: ArrayLike, cell_m: float, height_m: float = 0.0) -> None:
        if not cell_m > 0.0:
            raise ValueError(f"cell_m is {cell_m}; allowed: > 0")
        if not height_m >= 0.0:
            raise ValueError(f"height_m is {height_m}; allowed: >= 0")
        p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        self.cell_m = float(cell_m)
        self._keys = np.unique(cell_keys(np.floor(p / self.cell_m).astype(np.int64)))
        half = 0.5 * float(height_m) * (1.0 - 1e-6)
        steps = max(1, math.ceil(2.0 * half / (0.5 * self.cell_m)))
        self._dz = np.linspace(-half, half, steps + 1) if half > 0.0 else np.zeros(1)

    def __len__(self) -> int:
        return int(self._keys.size)

    def crossed(self, start: ArrayLike, end: ArrayLike, stop_before_m: float) -> int:
        return int(self.crossed_many(start, np.asarray(end, dtype=np.float64).reshape(1, 3),
                                     stop_before_m)[0])

    def crossed_many(self, start: ArrayLike, ends: ArrayLike,
                     stop_before_m: float) -> NDArray[np.int64]:
        """:meth:`crossed` of the segments from ``start`` (3,) to each of ``ends`` (P, 3),
        all rays sampled at once; (P,) counts."""
        a = np.asarray(start, dtype=np.float64).reshape(3)
        d = np.asarray(ends, dtype=np.float64).reshape(-1, 3) - a
        full = np.linalg.norm(d, axis=1)
        length = full - stop_before_m
        step = 0.5 * self.cell_m
        # Samples 0, step, 2 step, ... below each ray's length (as np.arange counts them).
        n = np.where(length > 0.0, np.ceil(np.maximum(length, 0.0) / step), 0.0).astype(np.int64)
        if self._keys.size == 0 or not n.any():
            return np.zeros(len(d), dtype=np.int64)
        ray = np.repeat(np.arange(len(d)), n)
        k = np.arange(ray.size) - np.repeat(np.cumsum(n) - n, n)
        ray_pts = a + (k * step / full[ray])[:, None] * d[ray]
        blocked = np.zeros(ray.size, dtype=bool)
        for dz in self._dz:
            keys = cell_keys(np.floor((ray_pts + np.array([0.0, 0.0, dz])) / self.cell_m)
                             .astype(np.int64))
            pos = np.clip(np.searchsorted(self._keys, keys), 0, self._keys.size - 1)
            blocked |= self._keys[pos] == keys
        # Distinct cells of each ray that are blocked: a segment meets a (convex) cell in one
        # run of consecutive samples, so each run is a cell.
        own = cell_keys(np.floor(ray_pts / self.cell_m).astype(np.int64))
        first = np.ones(ray.size, dtype=bool)
        first[1:] = (ray[1:] != ray[:-1]) | (own[1:] != own[:-1])
        run = np.cumsum(first) - 1
        run_blocked = np.bincount(run, weights=blocked) > 0
        return np.bincount(ray[first][run_blocked], minlength=len(d)).astype(np.int64)


def cell_keys(ijk: NDArray[np.int64]) -> NDArray[np.int64]:
    """One int64 a lattice cell index (i, j, k) (N, 3), each within ±2**20."""
    b = np.int64(1 << 21)
    off = np.int64(1 << 20)
    return np.asarray(((ijk[:, 0] + off) * b + (ijk[:, 1] + off)) * b + (ijk[:, 2] + off))
