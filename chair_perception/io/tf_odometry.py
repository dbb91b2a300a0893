"""Odometry from a recording's ``/tf``, for recordings without an Odometry topic.

A robot's recording often carries its odometry twice: as ``nav_msgs/Odometry`` on ``/odom`` and
as the ``odom`` → robot transform on ``/tf``. Some carry only the second (a bag recorded with
``/tf`` and the camera, a simulator whose odometry plugin only broadcasts). :class:`TfOdometry`
reads that transform from ``tf2_msgs/TFMessage`` messages (decoded by rosbags' typestore: the
pip environment has no ``tf2_msgs``) as the poses an Odometry message would give.

The robot frame is the child of ``odom`` that ``/tf`` names first (``base_footprint`` or
``base_link``), unless one is given; other transforms (``map`` → ``odom``, a turning head's
joints) are ignored.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from chair_perception.errors import OdometryError
from chair_perception.io.messages import checked_pose
from chair_perception.io.tf_names import TF_TOPIC
from chair_perception.io.tf_static import tf_messages

#: The odometry frame of the topic contract (the verifier's ``frame_id``).
ODOM_FRAME = "odom"

Pose = tuple[float, NDArray[np.float64], NDArray[np.float64]]


class TfOdometry:
    """The ``odom_frame`` → robot frame transforms of ``/tf`` messages, as odometry poses.

    ``robot_frame``: the child frame to take; None takes the first child of ``odom_frame``
    seen (then :attr:`robot_frame` says which).
    """

    def __init__(self, odom_frame: str = ODOM_FRAME, robot_frame: str | None = None) -> None:
        if not odom_frame.strip("/"):
            raise ValueError("odom_frame is empty")
        self.odom_frame = odom_frame.strip("/")
        self.robot_frame = robot_frame.strip("/") if robot_frame else None
        self._last_stamp_s: float | None = None

    def poses(self, msg: Any) -> tuple[list[Pose], list[str]]:
        """``(stamp_s, position (3,), quaternion (4,) x y z w)`` of each robot transform in one
        ``TFMessage``, and why any such transform was refused (not finite, not a rotation).
        A transform of the same stamp as the last one taken is a repeat (a broadcaster that
        sends it with every joint update), not a new pose: left out."""
        out: list[Pose] = []
        problems: list[str] = []
        for ts in getattr(msg, "transforms", ()):
            parent = str(ts.header.frame_id).strip("/")
            child = str(ts.child_frame_id).strip("/")
            if parent != self.odom_frame or not child:
                continue
            if self.robot_frame is None:
                self.robot_frame = child
            if child != self.robot_frame:
                continue
            stamp = ts.header.stamp
            stamp_s = float(stamp.sec) + 1e-9 * float(stamp.nanosec)
            if stamp_s == self._last_stamp_s:
                continue
            v, q = ts.transform.translation, ts.transform.rotation
            try:
                out.append(checked_pose(stamp_s, (v.x, v.y, v.z), (q.x, q.y, q.z, q.w),
                                        what=f"{TF_TOPIC} {parent} -> {child}"))
            except OdometryError as exc:
                problems.append(str(exc))
                continue
            self._last_stamp_s = stamp_s
        return out, problems


def first_tf_pose(bag: str | Path, odom_frame: str = ODOM_FRAME,
                  max_messages: int = 5000, topic: str = TF_TOPIC) -> tuple[str, Pose] | None:
    """The robot frame of a recording's ``/tf`` odometry (the first child of ``odom_frame``
    among the first ``max_messages`` messages of ``topic``) and its first valid pose; None
    when there is none or the topic cannot be read."""
    tf = TfOdometry(odom_frame)
    for msg in tf_messages(bag, topic, max_messages):
        poses, _ = tf.poses(msg)
        if poses and tf.robot_frame is not None:
            return tf.robot_frame, poses[0]
    return None
