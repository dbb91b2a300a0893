"""The camera mount from a recording's ``/tf_static``.

A robot's recording usually carries its fixed frames on ``/tf_static``
(``tf2_msgs/msg/TFMessage``): base_link → camera_link → camera_optical_frame, or the like.
Without tf2 in the environment, the nodes take the mount as parameters (``camera_mount_xyz``,
``camera_mount_rpy``); :func:`mount_from_recording` reads the recording's static transforms
(decoded by rosbags' typestore), chains them from the base frame to the frame of the first
cloud and returns the mount parameters that give that pose, so that ``detect`` and the
launcher replaying a bag use the recording's own mount. The parameters are the optical frame's
pose (z forward, x right, y down: the topic contract); a cloud frame of other axes (Gazebo's
depth camera gives its points in the camera link's frame, x forward) is read from the clouds'
rays (:mod:`chair_perception.core.cloud_axes`) and the chained pose turned to its optical
frame, as the preprocessor turns the points.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.cloud_axes import OPTICAL, AxesReader, CloudAxes, cloud_axes
from chair_perception.core.floor import (
    FLOOR_TILT_TOLERANCE_RAD,
    FloorMount,
    fit_floor,
    floor_disagrees,
    mount_from_floor,
)
from chair_perception.core.geometry import (
    camera_mount_from_transform,
    camera_mount_transform,
    chain_transform,
    invert_transform,
    is_unit_quaternion,
    matrix_to_quat,
    pose_to_transform,
)
from chair_perception.errors import BagError, CloudFormatError
from chair_perception.io.tf_names import STATIC_TF_TOPIC, TF_TOPIC, TF_TYPE

#: A joint on the mount's chain that moves more than this in the first ``/tf`` messages
#: is warned of (the mount is taken as it first was).
JOINT_MOVED_M = 0.02
JOINT_TURNED_RAD = math.radians(1.0)

#: Offered QoS of the two, as tf2's broadcasters offer them (rosbag2 names).
STATIC_TF_QOS_DICT = {"history": "keep_last", "depth": 1, "reliability": "reliable",
                      "durability": "transient_local"}
TF_QOS_DICT = {"history": "keep_last", "depth": 100, "reliability": "reliable",
               "durability": "volatile"}


@dataclass(frozen=True)
class RecordedMount:
    """Mount parameters found in a recording, and the frames they join."""

    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    base_frame: str
    camera_frame: str
    #: The axes of the clouds' frame; the mount above is its optical frame's either way.
    axes: CloudAxes = OPTICAL
    #: The mount parameters of ``camera_frame`` itself (the chained pose as it is): what a
    #: ``/tf_static`` naming that frame must say. The same as ``xyz``/``rpy`` when optical.
    frame_xyz: tuple[float, float, float] | None = None
    frame_rpy: tuple[float, float, float] | None = None
    #: Where the mount was read: ``tf_static``; ``tf`` (through the robot's joints on
    #: ``/tf`` too); ``tf only`` (a recording with no ``/tf_static``); or ``floor``
    #: (:func:`choose_mount`).
    source: str = "tf_static"

    def describe(self) -> str:
        deg = ", ".join(f"{math.degrees(a):.1f}" for a in self.rpy)
        xyz = ", ".join(f"{v:.3f}" for v in self.xyz)
        axes = "" if self.axes.is_optical else (
            f"; the clouds' frame has axes {self.axes.describe()}, turned to optical")
        where = {"tf": f"{STATIC_TF_TOPIC} and {TF_TOPIC}", "tf only": TF_TOPIC}.get(
            self.source, STATIC_TF_TOPIC)
        return (f"camera mount from {where} ({self.base_frame} -> "
                f"{self.camera_frame}): xyz [{xyz}] m, rpy [{deg}] deg{axes}")

    def parameters(self) -> dict[str, list[float]]:
        """As the voxel_preprocessor's and structure_verifier's parameters."""
        return {"camera_mount_xyz": [float(v) for v in self.xyz],
                "camera_mount_rpy": [float(v) for v in self.rpy]}

    def frame_parameters(self) -> dict[str, list[float]]:
        """The recorder's mount parameters: its ``/tf_static`` (base -> ``camera_frame``)
        then places the recorded clouds as the recording's own did."""
        xyz = self.xyz if self.frame_xyz is None else self.frame_xyz
        rpy = self.rpy if self.frame_rpy is None else self.frame_rpy
        return {"camera_mount_xyz": [float(v) for v in xyz],
                "camera_mount_rpy": [float(v) for v in rpy]}


def tf_message_cdr(transforms: list[tuple[str, str, NDArray[np.float64]]],
                   stamp_ns: int) -> bytes:
    """CDR bytes of a ``tf2_msgs/msg/TFMessage`` of (parent, child, ``T_parent_child``), all
    stamped ``stamp_ns`` (serialized by rosbags' typestore: rclpy may lack tf2_msgs)."""
    from chair_perception.io.bags import _typestore

    store = _typestore()
    types = store.types
    stamp = types["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000),
                                                 nanosec=int(stamp_ns % 1_000_000_000))
    out = []
    for parent, child, t in transforms:
        t = np.asarray(t, dtype=np.float64)
        q = matrix_to_quat(t[:3, :3])
        out.append(types["geometry_msgs/msg/TransformStamped"](
            header=types["std_msgs/msg/Header"](stamp=stamp, frame_id=parent),
            child_frame_id=child,
            transform=types["geometry_msgs/msg/Transform"](
                translation=types["geometry_msgs/msg/Vector3"](
                    x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3])),
                rotation=types["geometry_msgs/msg/Quaternion"](
                    x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))))
    return bytes(store.serialize_cdr(types[TF_TYPE](transforms=out), TF_TYPE))


def odometry_tf_cdr(odom: Any, default_child: str = "base_link") -> bytes:
    """CDR bytes of the ``/tf`` message of one ``nav_msgs/Odometry`` (header frame → child
    frame at the odometry's stamp); ``OdometryError`` for a pose that is none (NaN, a zero or
    far from unit quaternion), as :func:`~chair_perception.io.messages.odometry_to_pose`."""
    from chair_perception.io.messages import odometry_to_pose

    _, position, quat = odometry_to_pose(odom)
    stamp = odom.header.stamp
    stamp_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    parent = odom.header.frame_id or "odom"
    child = odom.child_frame_id or default_child
    return tf_message_cdr([(parent, child, pose_to_transform(position, quat))], stamp_ns)


def _transform_of(t: Any) -> NDArray[np.float64] | None:
    """4×4 of a geometry_msgs/Transform (rosbags class); None if not finite or not a
    rotation (a zero or far from unit quaternion)."""
    v, q = t.translation, t.rotation
    xyz = np.array([v.x, v.y, v.z], dtype=np.float64)
    quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not (np.all(np.isfinite(xyz)) and is_unit_quaternion(quat, 0.01)):
        return None
    return pose_to_transform(xyz, quat)


def _nano(values: tuple[float, float, float]) -> tuple[float, float, float]:
    """Rounded to 1e-9 (and -0.0 made 0.0)."""
    return (round(values[0], 9) + 0.0, round(values[1], 9) + 0.0, round(values[2], 9) + 0.0)


def static_transforms(bag: str | Path) -> tuple[list[tuple[str, str, NDArray[np.float64]]],
                                                list[str]]:
    """Every transform on the recording's ``/tf_static``: (parent, child, ``T_parent_child``)
    in log-time order, and what could not be read. No ``/tf_static``: ([], [])."""
    from chair_perception.io.bags import BagReader

    edges: list[tuple[str, str, NDArray[np.float64]]] = []
    problems: list[str] = []
    try:
        reader = BagReader(bag, topics=[STATIC_TF_TOPIC], typestore_types=True)
    except BagError:
        return [], []  # no (readable) /tf_static
    with reader:
        for m in reader.messages():
            try:
                msg = reader.deserialize_typestore(m)
            except BagError as exc:
                problems.append(str(exc))
                continue
            for ts in getattr(msg, "transforms", []):
                t = _transform_of(ts.transform)
                parent = str(ts.header.frame_id).lstrip("/")
                child = str(ts.child_frame_id).lstrip("/")
                if t is None or not parent or not child:
                    problems.append(f"{STATIC_TF_TOPIC}: transform {parent!r} -> {child!r} "
                                    "is not a finite rigid transform; ignored")
                    continue
                edges.append((parent, child, t))
    return edges, problems


#: Frames whose transforms on ``/tf`` are the robot's motion (odometry, localisation), never
#: a part of the camera's mount on the robot.
WORLD_FRAMES = frozenset({"odom", "map", "world", "earth"})
#: ``/tf`` messages read for a mount through the robot's joints (a camera on a head).
BODY_TF_MESSAGES = 500


@dataclass(frozen=True)
class BodyTransform:
    """A transform on ``/tf`` between two of the robot's own frames (a joint), over the first
    ``/tf`` messages: its first value and how far later ones moved from it."""

    first: NDArray[np.float64]
    moved_m: float = 0.0
    turned_rad: float = 0.0


def body_transforms(bag: str | Path, max_messages: int = BODY_TF_MESSAGES
                    ) -> dict[tuple[str, str], BodyTransform]:
    """The robot's joints on ``/tf`` (a head's pan and tilt, a torso's lift): every
    (parent, child) pair of the first ``max_messages`` messages whose parent is not one of
    :data:`WORLD_FRAMES` (those are the robot's motion: the odometry, a localisation), with
    its first finite rigid transform and how far it moved after. Empty without a readable
    ``/tf``."""
    out: dict[tuple[str, str], BodyTransform] = {}
    for msg in tf_messages(bag, limit=max_messages):
        for ts in getattr(msg, "transforms", []):
            parent = str(ts.header.frame_id).strip("/")
            child = str(ts.child_frame_id).strip("/")
            t = _transform_of(ts.transform)
            if t is None or not parent or not child or parent in WORLD_FRAMES:
                continue
            key = (parent, child)
            known = out.get(key)
            if known is None:
                out[key] = BodyTransform(t)
                continue
            d = invert_transform(known.first) @ t
            angle = math.acos(max(-1.0, min(1.0, (float(np.trace(d[:3, :3])) - 1.0) / 2)))
            out[key] = dataclasses.replace(
                known, moved_m=max(known.moved_m, float(np.linalg.norm(d[:3, 3]))),
                turned_rad=max(known.turned_rad, angle))
    return out


def tf_messages(bag: str | Path, topic: str = TF_TOPIC, limit: int | None = None
                ) -> Iterator[Any]:
    """The decodable ``tf2_msgs/TFMessage`` messages (rosbags' typestore classes: rclpy may
    lack tf2_msgs) among the first ``limit`` (all with None) on ``topic``; nothing when the
    recording cannot be read or holds ``topic`` with another type."""
    return _first_messages(bag, topic, limit, tf=True)


def _first_messages(bag: str | Path, topic: str, limit: int | None = None, *,
                    tf: bool = False) -> Iterator[Any]:
    """The decodable messages among the first ``limit`` (all with None) on ``topic``
    (rclpy's classes; with ``tf``, TFMessages in the typestore's); nothing when the
    recording cannot be read."""
    from chair_perception.io.bags import BagReader

    try:
        reader = BagReader(bag, topics=[topic], typestore_types=tf)
    except BagError:
        return
    with reader:
        if tf and reader.topics.get(topic) != TF_TYPE:
            return
        decode = reader.deserialize_typestore if tf else reader.deserialize
        for seen, m in enumerate(reader.messages()):
            if limit is not None and seen >= limit:
                break
            try:
                yield decode(m)
            except BagError:  # an undecodable message tells nothing
                continue


def _first_frame(bag: str | Path, topic: str, child: bool = False) -> str | None:
    """``header.frame_id`` (``child_frame_id`` with ``child``) of the first readable message
    on ``topic`` (None if none, or empty)."""
    for msg in _first_messages(bag, topic):
        try:
            name = msg.child_frame_id if child else msg.header.frame_id
        except AttributeError:  # a topic of another type names no such frame
            return None
        return str(name).lstrip("/") or None
    return None


def first_clouds(bag: str | Path, topic: str, max_clouds: int = 30
                 ) -> Iterator[NDArray[np.float32]]:
    """The points of the readable clouds among the first ``max_clouds`` messages on
    ``topic`` (nothing when the recording cannot be read; an unreadable cloud is passed)."""
    from chair_perception.io.bags import BagReader
    from chair_perception.io.depth_image import depth_source
    from chair_perception.io.pointcloud import read_xyz

    try:
        depth = depth_source(bag, topic)
    except BagError:
        return
    if depth is None:
        for msg in _first_messages(bag, topic, max_clouds):
            try:
                yield read_xyz(msg)
            except CloudFormatError:  # an unreadable cloud tells nothing
                continue
        return
    clouds, info = depth
    try:
        reader = BagReader(bag, topics=[topic, info])
    except BagError:
        return
    with reader:
        seen = 0
        for m in reader.messages():
            if seen >= max_clouds:
                break
            try:
                msg = reader.deserialize(m)
            except BagError:
                continue
            try:
                if m.topic == info:
                    clouds.add_info(msg)
                    continue
                seen += 1
                points = clouds.points(msg)
            except CloudFormatError:  # an unusable image or camera_info tells nothing
                continue
            yield points


def clouds_axes(bag: str | Path, topic: str, max_clouds: int = 30) -> CloudAxes | None:
    """The axes of the frame of the clouds on ``topic`` (:func:`cloud_axes` of the first of
    the first ``max_clouds`` readable clouds that tells them), or None."""
    for points in first_clouds(bag, topic, max_clouds):
        axes = cloud_axes(points)
        if axes is not None:
            return axes
    return None


def _resolve_axes(bag: str | Path, cloud_topic: str, axes: str | CloudAxes) -> CloudAxes:
    """``axes`` as given, or for ``auto`` read from the clouds (:func:`clouds_axes`), or for
    ``optical`` and clouds that cannot tell, the topic contract's."""
    if isinstance(axes, CloudAxes):
        return axes
    found = clouds_axes(bag, cloud_topic) if axes == "auto" else None
    return OPTICAL if found is None else found


def mount_from_recording(bag: str | Path, base_frame: str, camera_frame: str,
                         cloud_topic: str = "/camera/points", odom_topic: str = "/odom",
                         axes: str | CloudAxes = "auto"
                         ) -> tuple[RecordedMount | None, list[str]]:
    """The mount of the recording's camera: ``/tf_static`` chained from the robot frame to
    the first cloud's frame (``camera_frame`` when the clouds name none). The robot frame is
    the odometry's ``child_frame_id`` (the frame whose pose the odometry gives, e.g.
    ``base_footprint``) when ``/tf_static`` reaches it, else ``base_frame``. With ``axes``
    ``auto`` (the preprocessor's ``cloud_axes``) a cloud frame whose axes are not optical
    (read from the clouds; or the axes themselves, when known) gives its optical frame's
    pose. A chain that ``/tf_static`` alone does not make may pass through the robot's
    joints on ``/tf`` (:func:`body_transforms`: a camera on a head, a torso's lift), taken at
    their first values; a joint of the chain that moves in the first ``/tf`` messages is
    warned of. (None, notes) when the recording
    has no such chain; notes say why, or what was ignored."""
    edges, problems = static_transforms(bag)
    frame = _first_frame(bag, cloud_topic) or camera_frame
    base = base_frame.lstrip("/")
    odom_child = _odometry_child(bag, odom_topic)
    bases = list(dict.fromkeys(b for b in (odom_child, base) if b))
    # /tf_static alone first; only then (it costs a read of /tf) through the robot's joints
    # on /tf as well (a camera on a head), at their first values. A frame /tf_static places
    # keeps its place: a /tf edge to it is not taken.
    source = "tf_static"
    found_chain = _chain_from(edges, bases, frame) if edges else None
    joint_edges: list[tuple[str, str, NDArray[np.float64]]] = []
    joints: dict[tuple[str, str], BodyTransform] = {}
    if found_chain is None:
        placed = {c for _, c, _ in edges}
        joints = {k: j for k, j in body_transforms(bag).items() if k[1] not in placed}
        joint_edges = [(p, c, j.first) for (p, c), j in joints.items()]
        if joint_edges:
            found_chain = _chain_from(edges + joint_edges, bases, frame)
            source = "tf" if edges else "tf only"
    if found_chain is None:
        if not edges and not joints:
            return None, problems
        sources = " and ".join(n for n, there in ((STATIC_TF_TOPIC, edges), (TF_TOPIC, joints))
                               if there)
        frames = sorted({p for p, _, _ in edges} | {c for _, c, _ in edges}
                        | {f for pair in joints for f in pair})
        problems.append(f"{sources} {'do' if edges and joints else 'does'} not connect "
                        f"{base} to the clouds' frame {frame} (frames: {', '.join(frames)})")
        return None, problems
    t, base = found_chain
    if joint_edges:
        # The joints on the chain (without one of them the chain parts or changes), and how
        # far they moved.
        moving = []
        for k, ((p, c), j) in enumerate(joints.items()):
            if j.moved_m <= JOINT_MOVED_M and j.turned_rad <= JOINT_TURNED_RAD:
                continue
            without = _chain_from(edges + joint_edges[:k] + joint_edges[k + 1:], [base], frame)
            if without is None or not np.allclose(without[0], t, atol=1e-9):
                moving.append(f"{p} -> {c} {j.moved_m:.3f} m, "
                              f"{math.degrees(j.turned_rad):.1f} deg")
        if moving:
            problems.append(f"warning: the camera moves on the robot in the first {TF_TOPIC} "
                            f"messages ({'; '.join(moving)}); its first pose is used for "
                            "the whole recording")
    frame_xyz, frame_rpy = camera_mount_from_transform(t)
    found = _resolve_axes(bag, cloud_topic, axes)
    xyz, rpy = camera_mount_from_transform(found.optical_pose(t))
    # To the nanometre and nanoradian: the mount a recording was made with comes back as the
    # very numbers of its parameters (the same voxels to the bit), not 1e-16 beside them.
    return RecordedMount(_nano(xyz), _nano(rpy), base, frame, found,
                         _nano(frame_xyz), _nano(frame_rpy), source), problems


def _chain_from(edges: list[tuple[str, str, NDArray[np.float64]]], bases: list[str],
                frame: str) -> tuple[NDArray[np.float64], str] | None:
    """``(T_base_frame, base)`` for the first of ``bases`` the ``edges`` connect to
    ``frame``; None if none."""
    for b in bases:
        t = chain_transform(edges, b, frame)
        if t is not None:
            return t, b
    return None


def _odometry_child(bag: str | Path, topic: str) -> str | None:
    """The frame whose pose the odometry gives: an Odometry topic's ``child_frame_id``, or
    the robot frame of odometry taken from ``/tf``."""
    from chair_perception.io.tf_odometry import first_tf_pose

    first = first_tf_pose(bag, topic=topic)  # (None for a topic that is not /tf-like)
    return first[0] if first is not None else _first_frame(bag, topic, child=True)


def _first_odometry_z(bag: str | Path, topic: str) -> float:
    """The z of the first readable odometry pose (0.0 when there is none)."""
    from chair_perception.errors import OdometryError
    from chair_perception.io.messages import odometry_to_pose
    from chair_perception.io.tf_odometry import first_tf_pose

    first = first_tf_pose(bag, topic=topic)  # (None for a topic that is not /tf-like)
    if first is not None:
        return float(first[1][1][2])
    for msg in _first_messages(bag, topic):
        try:
            return float(odometry_to_pose(msg)[1][2])
        except (OdometryError, AttributeError):  # (a topic of another type: none)
            continue
    return 0.0


def floor_of_recording(bag: str | Path, xyz: ArrayLike, rpy: ArrayLike,
                       cloud_topic: str = "/camera/points", axes: str | CloudAxes = "auto",
                       max_clouds: int = 30, seed: int = 0,
                       odom_topic: str = "/odom") -> tuple[FloorMount | None, int]:
    """The mount the floor of the first ``max_clouds`` readable clouds gives
    (:func:`chair_perception.core.floor.mount_from_floor`, with the first odometry pose's z
    as the base frame's height), searched near the assumed mount ``xyz`` / ``rpy`` (None
    when too few of them show the floor), and how many clouds were read."""
    prior = camera_mount_transform(xyz, rpy)
    rng = np.random.default_rng(seed)
    fits = []
    reader = AxesReader(max_clouds)
    read = 0
    for points in first_clouds(bag, cloud_topic, max_clouds):
        read += 1
        if isinstance(axes, CloudAxes):
            points = axes.to_optical(points)
        elif axes == "auto":
            points = reader.to_optical(points)
        fit = fit_floor(points, prior, rng)
        if fit is not None:
            fits.append(fit)
    return mount_from_floor(fits, xyz, rpy,
                            base_height_m=_first_odometry_z(bag, odom_topic)), read


def choose_mount(bag: str | Path, base_frame: str, camera_frame: str,
                 xyz: ArrayLike, rpy: ArrayLike, mode: str = "recording",
                 cloud_topic: str = "/camera/points", odom_topic: str = "/odom",
                 axes: str = "auto") -> tuple[RecordedMount | None, list[str]]:
    """The camera mount to process a recording with, and what to say about it; None keeps
    the parameters' ``xyz`` / ``rpy``.

    ``recording``: the ``/tf_static`` chain when there is one (a floor that disagrees with
    it is said); else the floor's mount when the floor of the first clouds disagrees with
    the parameters by more than 5 cm in height or 3 degrees of tilt. ``floor``: the floor's
    mount whenever the floor is seen. ``parameters``: the parameters."""
    if mode == "parameters":
        return None, []
    notes: list[str] = []
    mount = None
    found = _resolve_axes(bag, cloud_topic, axes)  # read once, for the chain and the floor
    if mode == "recording":
        mount, notes = mount_from_recording(bag, base_frame, camera_frame, cloud_topic,
                                            odom_topic, found)
    assumed = (mount.xyz, mount.rpy) if mount is not None else (xyz, rpy)
    floor, read = floor_of_recording(bag, assumed[0], assumed[1], cloud_topic, found,
                                     odom_topic=odom_topic)
    if mount is not None:
        notes.append(mount.describe())
        if floor is None or not floor_disagrees(floor):
            return mount, notes
        if floor.tilt_change_rad <= FLOOR_TILT_TOLERANCE_RAD:
            # The chain's tilt is the floor's, its height not: the base frame is not on the
            # floor (base_link at the wheels' axle), and every height here is the floor's.
            dz = floor.height_change_m
            frame_xyz = mount.frame_xyz or mount.xyz
            notes.append(f"the floor lies {-dz:+.3f} m from the base frame's z = 0: the "
                         f"camera's height is taken from the floor, {floor.xyz[2]:.3f} m")
            return dataclasses.replace(
                mount, xyz=_nano((mount.xyz[0], mount.xyz[1], mount.xyz[2] + dz)),
                frame_xyz=_nano((frame_xyz[0], frame_xyz[1], frame_xyz[2] + dz))), notes
        notes.append(f"warning: {floor.describe()}, not as {STATIC_TF_TOPIC} says: check "
                     "the recording's camera mount")
        return mount, notes
    if floor is None:
        if read:  # (a recording with no readable cloud is said so by what reads it next)
            notes.append("the floor is not seen well enough in the first clouds to check "
                         "the camera mount; the parameters' mount is used")
        return None, notes
    if mode == "recording" and not floor_disagrees(floor):
        return None, notes  # the parameters' mount, as the floor confirms
    frame = _first_frame(bag, cloud_topic) or camera_frame
    frame_xyz, frame_rpy = camera_mount_from_transform(
        found.cloud_pose(camera_mount_transform(floor.xyz, floor.rpy)))  # the clouds' frame
    why = ("" if mode == "floor" else
           f" (no {STATIC_TF_TOPIC} mount; the parameters' "
           f"{float(np.asarray(xyz)[2]):.3f} m, pitch "
           f"{math.degrees(float(np.asarray(rpy)[1])):.1f} deg disagree)")
    notes.append(f"camera mount from the floor: {floor.describe()}{why}")
    return RecordedMount(floor.xyz, floor.rpy, base_frame, frame, found,
                         _nano(frame_xyz), _nano(frame_rpy), source="floor"), notes
