"""Oriented boxes turned about z: corners, containment, separating-axis overlap, IoU.

A box is a row ``[cx, cy, cz, sx, sy, sz, yaw]`` (float64, metres and radians): centre in the
frame of the points (``odom``), full extents along the box's own x, y, z axes, and the rotation
of the box's x axis about +z. Arrays of boxes have shape ``(..., 7)``; every function here
broadcasts over the leading dimensions.

Because boxes only turn about z, two boxes overlap iff their z intervals overlap and their
footprints (rectangles in the xy plane) overlap; the footprints are tested with the separating
axis theorem on the four edge normals (two of each rectangle). Touching faces do not count as
overlap (interiors must meet).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Column names of a box row.
BOX_FIELDS: tuple[str, ...] = ("cx", "cy", "cz", "sx", "sy", "sz", "yaw")


def as_boxes(boxes: ArrayLike) -> NDArray[np.float64]:
    """``boxes`` as a float64 array of shape (..., 7); raises ValueError otherwise."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.ndim == 0 or b.shape[-1] != 7:
        raise ValueError(f"boxes must have shape (..., 7), got {b.shape}")
    return b


def make_boxes(
    centers_m: ArrayLike, sizes_m: ArrayLike, yaws_rad: ArrayLike
) -> NDArray[np.float64]:
    """Stack centres (..., 3), sizes (..., 3) and yaws (...) into boxes (..., 7)."""
    c = np.asarray(centers_m, dtype=np.float64)
    s = np.asarray(sizes_m, dtype=np.float64)
    y = np.asarray(yaws_rad, dtype=np.float64)
    c, s = np.broadcast_arrays(c, s)
    return np.concatenate([c, s, np.broadcast_to(y, c.shape[:-1])[..., None]], axis=-1)


def box_volume(boxes: ArrayLike) -> NDArray[np.float64]:
    """(...) volume in m³."""
    b = as_boxes(boxes)
    return np.asarray(b[..., 3] * b[..., 4] * b[..., 5])


def box_corners_xy(boxes: ArrayLike) -> NDArray[np.float64]:
    """(..., 4, 2) footprint corners, counter-clockwise, in the points' frame."""
    b = as_boxes(boxes)
    c, s = np.cos(b[..., 6]), np.sin(b[..., 6])
    hx, hy = 0.5 * b[..., 3], 0.5 * b[..., 4]
    local = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    lx = local[:, 0] * hx[..., None]
    ly = local[:, 1] * hy[..., None]
    x = b[..., 0, None] + c[..., None] * lx - s[..., None] * ly
    y = b[..., 1, None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([x, y], axis=-1)


def box_corners(boxes: ArrayLike) -> NDArray[np.float64]:
    """(..., 8, 3) corners: the footprint at the bottom (0..3), then at the top (4..7)."""
    b = as_boxes(boxes)
    xy = box_corners_xy(b)
    z0 = (b[..., 2] - 0.5 * b[..., 5])[..., None, None]
    z1 = (b[..., 2] + 0.5 * b[..., 5])[..., None, None]
    bottom = np.concatenate([xy, np.broadcast_to(z0, (*xy.shape[:-1], 1))], axis=-1)
    top = np.concatenate([xy, np.broadcast_to(z1, (*xy.shape[:-1], 1))], axis=-1)
    return np.concatenate([bottom, top], axis=-2)


def to_box_frame(points_m: ArrayLike, box: ArrayLike) -> NDArray[np.float64]:
    """Points (P, 3) in the frame of one box (7,): origin at its centre, its axes."""
    p = np.asarray(points_m, dtype=np.float64)
    b = as_boxes(box)
    if b.ndim != 1:
        raise ValueError("to_box_frame takes one box of shape (7,)")
    d = p - b[:3]
    c, s = np.cos(b[6]), np.sin(b[6])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)


def points_in_box(points_m: ArrayLike, box: ArrayLike) -> NDArray[np.bool_]:
    """(P,) True where a point (P, 3) lies inside one box (7,) (closed on the low faces,
    open on the high faces, as voxels are)."""
    b = as_boxes(box)
    local = to_box_frame(points_m, b)
    half = 0.5 * b[3:6]
    return np.asarray(np.all((local >= -half) & (local < half), axis=1))


def boxes_intersect(a: ArrayLike, b: ArrayLike) -> NDArray[np.bool_]:
    """(...) True where box ``a`` (..., 7) and box ``b`` (..., 7) overlap (broadcast).

    Separating-axis test: z intervals, then the footprints projected on the four edge
    normals. One box against many is ``boxes_intersect(box[None], many)``.
    """
    a = as_boxes(a)
    b = as_boxes(b)
    dz = np.abs(a[..., 2] - b[..., 2])
    overlap = dz < 0.5 * (a[..., 5] + b[..., 5])
    ca, sa = np.cos(a[..., 6]), np.sin(a[..., 6])
    cb, sb = np.cos(b[..., 6]), np.sin(b[..., 6])
    dx = b[..., 0] - a[..., 0]
    dy = b[..., 1] - a[..., 1]
    hax, hay = 0.5 * a[..., 3], 0.5 * a[..., 4]
    hbx, hby = 0.5 * b[..., 3], 0.5 * b[..., 4]
    # Rotation of b relative to a: cos and sin of (yaw_b - yaw_a).
    c = ca * cb + sa * sb
    s = ca * sb - sa * cb
    ac, as_ = np.abs(c), np.abs(s)
    # Axes of a: centre offset in a's frame.
    da_x = ca * dx + sa * dy
    da_y = -sa * dx + ca * dy
    overlap &= np.abs(da_x) < hax + hbx * ac + hby * as_
    overlap &= np.abs(da_y) < hay + hbx * as_ + hby * ac
    # Axes of b.
    db_x = cb * dx + sb * dy
    db_y = -sb * dx + cb * dy
    overlap &= np.abs(db_x) < hbx + hax * ac + hay * as_
    overlap &= np.abs(db_y) < hby + hax * as_ + hay * ac
    return np.asarray(overlap)


def pairwise_intersections(boxes: ArrayLike, valid: ArrayLike | None = None) -> NDArray[np.bool_]:
    """(N, M, M) overlap of every pair of boxes within each of N sets of M boxes (N, M, 7).

    The diagonal is False; pairs with an invalid box (``valid`` (N, M) False) are False.
    """
    b = as_boxes(boxes)
    if b.ndim != 3:
        raise ValueError(f"boxes must have shape (N, M, 7), got {b.shape}")
    out = boxes_intersect(b[:, :, None, :], b[:, None, :, :])
    m = b.shape[1]
    out &= ~np.eye(m, dtype=bool)[None]
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        out &= v[:, :, None] & v[:, None, :]
    return out


def boxes_too_close(a: ArrayLike, b: ArrayLike, min_separation_m: float = 0.0,
                    min_separation_z_m: float = 0.0) -> NDArray[np.bool_]:
    """(...) True where boxes ``a`` and ``b`` (..., 7) may not both be parts of one particle.

    Two parts of one kind cannot share space (first paper, section IV-D: "a minimum distance
    constraint between parts is imposed during the sampling ... verified by an intersection
    check"). A pair conflicts when the boxes overlap (:func:`boxes_intersect`), or when their
    centres are closer than ``min_separation_m`` horizontally while closer than
    ``min_separation_z_m`` vertically (metres). With both separations 0 this is the plain
    overlap test.
    """
    a = as_boxes(a)
    b = as_boxes(b)
    close = (np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1]) < min_separation_m) & (
        np.abs(a[..., 2] - b[..., 2]) < min_separation_z_m)
    return np.asarray(close | boxes_intersect(a, b))


@numba.njit(cache=True, inline="always")
def pair_conflict(a: NDArray[np.float64], b: NDArray[np.float64], sep_xy: float,
                  sep_z: float) -> bool:
    """Scalar :func:`boxes_too_close` of two box rows (7,) (same arithmetic)."""
    dx = b[0] - a[0]
    dy = b[1] - a[1]
    dz = abs(a[2] - b[2])
    if dz < sep_z and math.hypot(dx, dy) < sep_xy:
        return True
    if not dz < 0.5 * (a[5] + b[5]):
        return False
    ca, sa = math.cos(a[6]), math.sin(a[6])
    cb, sb = math.cos(b[6]), math.sin(b[6])
    hax, hay = 0.5 * a[3], 0.5 * a[4]
    hbx, hby = 0.5 * b[3], 0.5 * b[4]
    c = ca * cb + sa * sb
    s = ca * sb - sa * cb
    ac, as_ = abs(c), abs(s)
    if not abs(ca * dx + sa * dy) < hax + hbx * ac + hby * as_:
        return False
    if not abs(-sa * dx + ca * dy) < hay + hbx * as_ + hby * ac:
        return False
    if not abs(cb * dx + sb * dy) < hbx + hax * ac + hay * as_:
        return False
    return bool(abs(-sb * dx + cb * dy) < hby + hax * as_ + hay * ac)


@numba.njit(cache=True)
def _clip(poly: NDArray[np.float64], n: int, ax: float, ay: float, bx: float, by: float,
          out: NDArray[np.float64]) -> int:
    """Sutherland–Hodgman: keep the part of polygon ``poly[:n]`` left of edge a->b."""
    m = 0
    for i in range(n):
        px, py = poly[i, 0], poly[i, 1]
        qx, qy = poly[(i + 1) % n, 0], poly[(i + 1) % n, 1]
        sp = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
        sq = (bx - ax) * (qy - ay) - (by - ay) * (qx - ax)
        if sp >= 0.0:
            out[m, 0], out[m, 1] = px, py
            m += 1
        if (sp >= 0.0) != (sq >= 0.0):
            t = sp / (sp - sq)
            out[m, 0] = px + t * (qx - px)
            out[m, 1] = py + t * (qy - py)
            m += 1
    return m


@numba.njit(cache=True)
def _intersection_areas(pa: NDArray[np.float64], pb: NDArray[np.float64]) -> NDArray[np.float64]:
    """Areas of the intersections of convex quads pa[i] and pb[i] (K, 4, 2), both CCW."""
    k = pa.shape[0]
    areas = np.zeros(k)
    buf0 = np.empty((16, 2))
    buf1 = np.empty((16, 2))
    for i in range(k):
        for j in range(4):
            buf0[j, 0], buf0[j, 1] = pa[i, j, 0], pa[i, j, 1]
        n = 4
        for e in range(4):
            ax, ay = pb[i, e, 0], pb[i, e, 1]
            bx, by = pb[i, (e + 1) % 4, 0], pb[i, (e + 1) % 4, 1]
            n = _clip(buf0, n, ax, ay, bx, by, buf1)
            for j in range(n):
                buf0[j, 0], buf0[j, 1] = buf1[j, 0], buf1[j, 1]
            if n == 0:
                break
        a = 0.0
        for j in range(n):
            a += buf0[j, 0] * buf0[(j + 1) % n, 1] - buf0[(j + 1) % n, 0] * buf0[j, 1]
        areas[i] = 0.5 * abs(a)
    return areas


def intersection_volume(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """(...) volume (m³) shared by boxes ``a`` and ``b`` (..., 7), broadcast."""
    a, b = np.broadcast_arrays(as_boxes(a), as_boxes(b))
    shape = a.shape[:-1]
    fa = box_corners_xy(a.reshape(-1, 7))
    fb = box_corners_xy(b.reshape(-1, 7))
    area = _intersection_areas(np.ascontiguousarray(fa), np.ascontiguousarray(fb))
    za0 = a[..., 2] - 0.5 * a[..., 5]
    zb0 = b[..., 2] - 0.5 * b[..., 5]
    za1 = a[..., 2] + 0.5 * a[..., 5]
    zb1 = b[..., 2] + 0.5 * b[..., 5]
    dz = np.clip(np.minimum(za1, zb1) - np.maximum(za0, zb0), 0.0, None)
    return np.asarray(area.reshape(shape) * dz)


def box_iou(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """(...) intersection over union of the volumes of boxes ``a`` and ``b`` (..., 7)."""
    inter = intersection_volume(a, b)
    union = box_volume(a) + box_volume(b) - inter
    return np.asarray(np.where(union > 0, inter / np.maximum(union, 1e-300), 0.0))


def overlap_fraction(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """(...) share of box ``b``'s volume that lies inside box ``a`` (0..1)."""
    inter = intersection_volume(a, b)
    vb = box_volume(b)
    return np.asarray(np.where(vb > 0, inter / np.maximum(vb, 1e-300), 0.0))


def warmup() -> None:
    """Compile the numba kernels (cached on disk)."""
    box = np.array([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.3]])
    intersection_volume(box, box)
    pair_conflict(box[0], box[0], 0.1, 0.1)
