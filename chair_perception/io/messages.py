"""Message builders and readers the nodes need: odometry, poses, markers, arrays.

Pure functions on rclpy's generated message classes; none needs ``rclpy.init()``. Stamps are
accepted as ``builtin_interfaces/Time`` or as float seconds; positions in metres, angles in
radians, quaternions ``(x, y, z, w)``, colours RGBA in [0, 1].
"""

from __future__ import annotations

import array
import math
from collections.abc import Sequence
from typing import TypeAlias

import numpy as np
from builtin_interfaces.msg import Duration
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import Point, Pose, PoseArray, Quaternion, Twist, Vector3
from nav_msgs.msg import Odometry
from numpy.typing import ArrayLike, NDArray
from std_msgs.msg import ColorRGBA, Float32MultiArray, Header, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from chair_perception.errors import OdometryError

Stamp: TypeAlias = "TimeMsg | float | int | None"

#: Largest deviation of a quaternion's norm from one that is still normalised, not rejected.
UNIT_QUATERNION_TOLERANCE = 0.01

__all__ = [
    "UNIT_QUATERNION_TOLERANCE",
    "arrow_marker",
    "box_marker",
    "cube_list_marker",
    "delete_all_marker",
    "float32_multiarray",
    "line_list_marker",
    "make_header",
    "marker_array",
    "odometry_to_pose",
    "pose_array",
    "pose_to_odometry",
    "sphere_list_marker",
    "text_marker",
    "to_time",
    "yaw_quaternion",
]


# --------------------------------------------------------------------------- stamps, headers


def to_time(stamp: Stamp) -> TimeMsg:
    """A ``builtin_interfaces/Time`` from a Time message (copied), float seconds or None (zero).

    Negative or non-finite seconds raise ``ValueError``.
    """
    if stamp is None:
        return TimeMsg()
    if isinstance(stamp, TimeMsg):
        return TimeMsg(sec=stamp.sec, nanosec=stamp.nanosec)
    seconds = float(stamp)
    if not math.isfinite(seconds) or seconds < 0.0:
        raise ValueError(f"stamp must be finite seconds >= 0, got {stamp!r}")
    ns = round(seconds * 1e9)
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def make_header(frame_id: str, stamp: Stamp) -> Header:
    """``std_msgs/Header`` with ``frame_id`` and ``stamp`` (see :func:`to_time`)."""
    return Header(frame_id=str(frame_id), stamp=to_time(stamp))


def yaw_quaternion(yaw_rad: float) -> Quaternion:
    """``geometry_msgs/Quaternion`` of a rotation by ``yaw_rad`` about +z."""
    half = 0.5 * float(yaw_rad)
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def _point(p: ArrayLike) -> Point:
    x, y, z = (float(v) for v in np.asarray(p, dtype=np.float64).reshape(3))
    return Point(x=x, y=y, z=z)


def _color(rgba: ArrayLike) -> ColorRGBA:
    c = np.asarray(rgba, dtype=np.float64).ravel()
    if c.size == 3:
        c = np.append(c, 1.0)
    if c.size != 4:
        raise ValueError(f"colour must be RGB or RGBA, got {c.tolist()}")
    r, g, b, a = (float(v) for v in np.clip(c, 0.0, 1.0))
    return ColorRGBA(r=r, g=g, b=b, a=a)


# --------------------------------------------------------------------------- odometry, poses


def odometry_to_pose(
    msg: Odometry, *, unit_tolerance: float = UNIT_QUATERNION_TOLERANCE
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """``(stamp_s, position (3,), quaternion (4,) x y z w)`` of an odometry message.

    The pose is of ``child_frame_id`` (``base_link``) in ``header.frame_id`` (``odom``), metres.
    A quaternion whose norm is within ``unit_tolerance`` of one is normalised; NaN/Inf values,
    a zero quaternion or one far from unit norm raise ``OdometryError`` (never a made-up pose).
    """
    stamp = msg.header.stamp
    p = msg.pose.pose.position
    o = msg.pose.pose.orientation
    return checked_pose(float(stamp.sec) + 1e-9 * float(stamp.nanosec), (p.x, p.y, p.z),
                        (o.x, o.y, o.z, o.w), unit_tolerance=unit_tolerance)


def checked_pose(
    stamp_s: float, position: ArrayLike, quat: ArrayLike, *, what: str = "odometry",
    unit_tolerance: float = UNIT_QUATERNION_TOLERANCE,
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """``(stamp_s, position (3,), quaternion (4,))`` as float64, the quaternion normalised;
    raises ``OdometryError`` (its message starting with ``what``) for NaN/Inf values, a zero
    quaternion or one whose norm is more than ``unit_tolerance`` from one."""
    position = np.asarray(position, dtype=np.float64).reshape(3)
    quat = np.asarray(quat, dtype=np.float64).reshape(4)
    if not np.isfinite(position).all():
        raise OdometryError(f"{what} position is not finite: {position.tolist()}")
    if not np.isfinite(quat).all():
        raise OdometryError(f"{what} orientation is not finite: {quat.tolist()}")
    norm = float(np.linalg.norm(quat))
    if norm < 1e-9:
        raise OdometryError(f"{what} orientation is a zero quaternion")
    if abs(norm - 1.0) > unit_tolerance:
        raise OdometryError(
            f"{what} orientation has norm {norm:.4f}; allowed 1 +- {unit_tolerance:g}"
        )
    return float(stamp_s), position, quat / norm


def _pose(position: ArrayLike, quat: ArrayLike) -> Pose:
    q = np.asarray(quat, dtype=np.float64).reshape(4)
    pose = Pose()
    pose.position = _point(position)
    pose.orientation = Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    return pose


def pose_to_odometry(
    stamp: Stamp,
    position: ArrayLike,
    quat: ArrayLike,
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
    twist: ArrayLike | Twist | None = None,
    *,
    pose_covariance: ArrayLike | None = None,
    twist_covariance: ArrayLike | None = None,
) -> Odometry:
    """``nav_msgs/Odometry`` of ``child_frame_id`` in ``frame_id``.

    ``position`` (3,) metres, ``quat`` (4,) x y z w; ``twist`` a ``Twist`` or (6,) ``vx vy vz wx
    wy wz`` in ``child_frame_id`` (m/s, rad/s); covariances (36,) row-major (zeros if None).
    """
    msg = Odometry()
    msg.header = make_header(frame_id, stamp)
    msg.child_frame_id = str(child_frame_id)
    msg.pose.pose = _pose(position, quat)
    if pose_covariance is not None:
        msg.pose.covariance = np.asarray(pose_covariance, dtype=np.float64).reshape(36)
    if isinstance(twist, Twist):
        msg.twist.twist = twist
    elif twist is not None:
        t = np.asarray(twist, dtype=np.float64).reshape(6)
        msg.twist.twist.linear = Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2]))
        msg.twist.twist.angular = Vector3(x=float(t[3]), y=float(t[4]), z=float(t[5]))
    if twist_covariance is not None:
        msg.twist.covariance = np.asarray(twist_covariance, dtype=np.float64).reshape(36)
    return msg


def pose_array(
    positions: ArrayLike,
    orientations: ArrayLike,
    frame_id: str,
    stamp: Stamp,
) -> PoseArray:
    """``geometry_msgs/PoseArray`` from positions (N, 3) metres and orientations.

    ``orientations`` is (N, 4) quaternions (x y z w) or (N,) yaws in radians about +z.
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    ori = np.asarray(orientations, dtype=np.float64)
    if ori.ndim == 1 and ori.size == len(pos):
        half = 0.5 * ori
        quats = np.zeros((len(pos), 4))
        quats[:, 2] = np.sin(half)
        quats[:, 3] = np.cos(half)
    else:
        quats = ori.reshape(-1, 4)
    if len(quats) != len(pos):
        raise ValueError(f"{len(pos)} positions but {len(quats)} orientations")
    msg = PoseArray()
    msg.header = make_header(frame_id, stamp)
    msg.poses = [_pose(p, q) for p, q in zip(pos, quats, strict=True)]
    return msg


# --------------------------------------------------------------------------- markers


def _marker(ns: str, marker_id: int, kind: int, frame_id: str, stamp: Stamp) -> Marker:
    m = Marker()
    m.header = make_header(frame_id, stamp)
    m.ns = str(ns)
    m.id = int(marker_id)
    m.type = kind
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.lifetime = Duration(sec=0, nanosec=0)  # forever: stale ones go by DELETEALL / DELETE
    return m


def delete_all_marker(frame_id: str = "", stamp: Stamp = None) -> Marker:
    """A DELETEALL marker: put it first in every MarkerArray so nothing stale lingers."""
    m = Marker()
    m.header = make_header(frame_id, stamp)
    m.action = Marker.DELETEALL
    return m


def marker_array(markers: Sequence[Marker], *, delete_all: bool = False) -> MarkerArray:
    """``MarkerArray`` of ``markers``, optionally preceded by a DELETEALL in the first's frame."""
    out = MarkerArray()
    items = list(markers)
    if delete_all:
        head = items[0].header if items else Header()
        items.insert(0, delete_all_marker(head.frame_id, head.stamp))
    out.markers = items
    return out


def box_marker(
    ns: str,
    marker_id: int,
    center: ArrayLike,
    size: ArrayLike,
    yaw: float,
    rgba: ArrayLike,
    frame_id: str,
    stamp: Stamp,
) -> Marker:
    """A CUBE marker: box centre (3,) m, full extents (3,) m along its own axes, yaw about z."""
    m = _marker(ns, marker_id, Marker.CUBE, frame_id, stamp)
    m.pose.position = _point(center)
    m.pose.orientation = yaw_quaternion(yaw)
    sx, sy, sz = (max(float(v), 1e-4) for v in np.asarray(size, dtype=np.float64).reshape(3))
    m.scale = Vector3(x=sx, y=sy, z=sz)
    m.color = _color(rgba)
    return m


def text_marker(
    ns: str,
    marker_id: int,
    position: ArrayLike,
    text: str,
    height_m: float,
    rgba: ArrayLike,
    frame_id: str,
    stamp: Stamp,
) -> Marker:
    """A TEXT_VIEW_FACING marker at ``position`` (3,) m with letters ``height_m`` tall."""
    m = _marker(ns, marker_id, Marker.TEXT_VIEW_FACING, frame_id, stamp)
    m.pose.position = _point(position)
    m.scale.z = max(float(height_m), 1e-3)
    m.color = _color(rgba)
    m.text = str(text)
    return m


def _points(xyz: ArrayLike) -> list[Point]:
    arr = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    return [Point(x=x, y=y, z=z) for x, y, z in arr.tolist()]


def _rgba(rgba: ArrayLike, n: int) -> NDArray[np.float64]:
    """(n, 4) colours in [0, 1] from (4,), (n, 3) (opaque) or (n, 4)."""
    c = np.clip(np.asarray(rgba, dtype=np.float64), 0.0, 1.0)
    if c.ndim == 1:
        c = np.broadcast_to(c, (n, c.size))
    if c.shape[1] == 3:
        c = np.concatenate([c, np.ones((len(c), 1))], axis=1)
    if c.shape != (n, 4):
        raise ValueError(f"colours must be (4,), ({n}, 3) or ({n}, 4), got {c.shape}")
    return c


def _colors(rgba: ArrayLike, n: int) -> list[ColorRGBA]:
    return [ColorRGBA(r=r, g=g, b=b, a=a) for r, g, b, a in _rgba(rgba, n).tolist()]


def _list_marker(
    kind: int,
    ns: str,
    marker_id: int,
    centers: ArrayLike,
    scale: ArrayLike,
    colors: ArrayLike,
    frame_id: str,
    stamp: Stamp,
) -> Marker:
    m = _marker(ns, marker_id, kind, frame_id, stamp)
    s = np.broadcast_to(np.asarray(scale, dtype=np.float64).ravel(), (3,))
    m.scale = Vector3(x=float(s[0]), y=float(s[1]), z=float(s[2]))
    m.points = _points(centers)
    m.colors = _colors(colors, len(m.points))
    m.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
    return m


def cube_list_marker(
    ns: str,
    marker_id: int,
    centers: ArrayLike,
    scale: ArrayLike,
    colors: ArrayLike,
    frame_id: str,
    stamp: Stamp,
) -> Marker:
    """A CUBE_LIST marker: cube centres (N, 3) m, one size (3,) m, colours (N, 4) or (4,)."""
    return _list_marker(Marker.CUBE_LIST, ns, marker_id, centers, scale, colors, frame_id, stamp)


def serialize_with_points(array: MarkerArray, centers: ArrayLike, colors: ArrayLike) -> bytes:
    """``array`` serialized (CDR) with ``centers`` (N, 3) and ``colors`` as the points and
    colours of its last marker, a list marker built without them (``cube_list_marker`` or
    ``sphere_list_marker`` of ``np.zeros((0, 3))`` and ``np.zeros((0, 4))``): the message
    ``deserialize_message`` reads back, for a publisher's ``publish(bytes)``.

    A message of tens of thousands of ``Point`` / ``ColorRGBA`` objects takes a quarter of a
    second to build and serialize in Python (43k voxels: ~0.26 s); here the message is
    serialized once without them, and the two arrays are written into it from numpy. Colours
    as the list markers take them ((N, 4), (N, 3) or (4,); clipped to [0, 1]).
    """
    from rclpy.serialization import serialize_message

    pts = np.ascontiguousarray(np.asarray(centers, dtype=np.float64).reshape(-1, 3))
    n = len(pts)
    c = _rgba(colors, n)
    last = array.markers[-1] if array.markers else None
    if last is None or last.points or last.colors:
        raise ValueError("the last marker must be a list marker without points or colours")
    # Serialized with a scale no other field holds: the scale's 24 bytes locate the fields
    # after it (Marker.msg: scale, color, lifetime, frame_locked, points, colors, ...),
    # whatever the strings before.
    scale = last.scale
    real_scale = np.array([scale.x, scale.y, scale.z], dtype=np.float64)
    last.scale = Vector3(x=float(_SENTINEL_SCALE[0]), y=float(_SENTINEL_SCALE[1]),
                         z=float(_SENTINEL_SCALE[2]))
    try:
        raw = bytes(serialize_message(array))
    finally:
        last.scale = scale
    key = _SENTINEL_SCALE.tobytes()
    at = raw.find(key)
    if at < 0 or raw.find(key, at + 1) >= 0:
        raise RuntimeError("unexpected Marker serialization (scale not found once)")
    # After the scale: color (4 float32), lifetime (int32 + uint32), frame_locked (1 byte),
    # then the points' count aligned on 4 (offsets count from the payload, after 4 bytes).
    count_at = at + 24 + 16 + 8 + 1
    count_at += (-(count_at - 4)) % 4
    if raw[count_at:count_at + 8] != bytes(8):
        raise RuntimeError("unexpected Marker serialization (no empty points and colours)")
    head = raw[:at] + real_scale.tobytes() + raw[at + 24:count_at]
    if n == 0:
        return head + raw[count_at:]
    pad = (-(count_at + 4 - 4)) % 8  # float64 aligned on 8 from the payload
    count = np.uint32(n).tobytes()
    return b"".join((head, count, bytes(pad), pts.tobytes(), count,
                     c.astype(np.float32).tobytes(), raw[count_at + 8:]))


#: A scale no Marker field holds by chance (three distinct subnormal-free tiny values).
_SENTINEL_SCALE = np.array([1.234567890123e-150, 2.345678901234e-151, 3.456789012345e-152])


def sphere_list_marker(
    ns: str,
    marker_id: int,
    centers: ArrayLike,
    scale: ArrayLike,
    colors: ArrayLike,
    frame_id: str,
    stamp: Stamp,
) -> Marker:
    """A SPHERE_LIST marker: centres (N, 3) m, diameters (3,) or a scalar m, colours."""
    return _list_marker(
        Marker.SPHERE_LIST, ns, marker_id, centers, scale, colors, frame_id, stamp
    )


def line_list_marker(
    ns: str,
    marker_id: int,
    points: ArrayLike,
    width_m: float,
    rgba: ArrayLike,
    frame_id: str,
    stamp: Stamp,
) -> Marker:
    """A LINE_LIST marker: segment end points (2K, 3) m, line width m, one colour."""
    m = _marker(ns, marker_id, Marker.LINE_LIST, frame_id, stamp)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) % 2:
        raise ValueError(f"a line list needs an even number of points, got {len(pts)}")
    m.points = _points(pts)
    m.scale.x = max(float(width_m), 1e-4)
    m.color = _color(rgba)
    return m


def arrow_marker(
    ns: str,
    marker_id: int,
    start: ArrayLike,
    end: ArrayLike,
    shaft_diameter_m: float,
    rgba: ArrayLike,
    frame_id: str,
    stamp: Stamp,
) -> Marker:
    """An ARROW marker from ``start`` (3,) to ``end`` (3,) m; the head is twice the shaft."""
    m = _marker(ns, marker_id, Marker.ARROW, frame_id, stamp)
    m.points = [_point(start), _point(end)]
    d = max(float(shaft_diameter_m), 1e-4)
    m.scale = Vector3(x=d, y=2.0 * d, z=2.0 * d)
    m.color = _color(rgba)
    return m


# --------------------------------------------------------------------------- arrays


def float32_multiarray(values: ArrayLike, label: str = "") -> Float32MultiArray:
    """``std_msgs/Float32MultiArray`` of a 1-D array (one dimension, labelled ``label``)."""
    v = np.ascontiguousarray(np.asarray(values, dtype=np.float32).ravel())
    msg = Float32MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=str(label), size=int(v.size), stride=int(v.size))]
    msg.layout.data_offset = 0
    msg.data = array.array("f", v.tobytes())
    return msg
