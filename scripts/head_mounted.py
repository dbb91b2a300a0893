"""Copy a recording with its camera on a head: the ``/tf_static`` mount re-expressed through
a tilting head joint on ``/tf``, as a robot whose camera sits on a pan-tilt head records it.

The copy's ``/tf_static`` has ``base_link -> head_pan`` (the pivot, ``--pivot X Y Z``) and
``head_tilt -> <camera frame>``; its ``/tf`` carries ``head_pan -> head_tilt`` (pitch
``--tilt``) beside each odometry message, chosen so that the chain is the original mount.
Every other topic, and ``ground_truth.json``, is copied as it is.

    .venv/bin/python scripts/head_mounted.py REC OUT [--tilt 0.2] [--pivot 0 0 1.0]
    .venv/bin/chair-perception detect OUT -o out.jsonl   # mount from /tf_static and /tf
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from chair_perception.core.geometry import invert_transform, pose_to_transform, rpy_to_matrix
from chair_perception.errors import OdometryError
from chair_perception.io.bags import ODOM_TYPE, BagMessage, BagReader, BagWriter
from chair_perception.io.messages import odometry_to_pose
from chair_perception.io.tf_static import (
    STATIC_TF_TOPIC,
    TF_TOPIC,
    TF_TYPE,
    static_transforms,
    tf_message_cdr,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from recording_copy import copy_as_is, copy_recording


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("output", type=Path)
    parser.add_argument("--tilt", type=float, default=0.2, help="the head joint's pitch, rad")
    parser.add_argument("--pivot", type=float, nargs=3, default=(0.0, 0.0, 1.0),
                        metavar=("X", "Y", "Z"), help="the head's pivot in base_link, m")
    args = parser.parse_args(argv)
    edges, problems = static_transforms(args.recording)
    mounts = [(p, c, t) for p, c, t in edges if p == "base_link"]
    if problems or len(mounts) != 1:
        print(f"head_mounted: {args.recording} needs one base_link -> camera transform on "
              f"{STATIC_TF_TOPIC} (has {[(p, c) for p, c, _ in edges]})", file=sys.stderr)
        return 2
    _, camera, t_base_camera = mounts[0]
    t_base_pan = pose_to_transform(list(args.pivot), [0.0, 0.0, 0.0, 1.0])
    t_pan_tilt = np.eye(4)
    t_pan_tilt[:3, :3] = rpy_to_matrix(0.0, args.tilt, 0.0)
    t_tilt_camera = invert_transform(t_base_pan @ t_pan_tilt) @ t_base_camera
    kept = [(p, c, t) for p, c, t in edges if (p, c) != ("base_link", camera)]
    head = [("base_link", "head_pan", t_base_pan), ("head_tilt", camera, t_tilt_camera)]

    def rewrite(reader: BagReader, writer: BagWriter, m: BagMessage) -> None:
        if m.topic == STATIC_TF_TOPIC:
            writer.write_raw(m.topic, m.type_name, tf_message_cdr([*kept, *head], m.stamp_ns),
                             m.stamp_ns)
            return
        copy_as_is(writer, m)
        if m.type_name == ODOM_TYPE:
            try:
                stamp_ns = round(odometry_to_pose(reader.deserialize(m))[0] * 1e9)
            except OdometryError:
                return  # a bad odometry message: no head joint beside it
            writer.write_raw(TF_TOPIC, TF_TYPE, tf_message_cdr(
                [("head_pan", "head_tilt", t_pan_tilt)], stamp_ns), m.stamp_ns)

    return copy_recording(args.recording, args.output, rewrite, "head_mounted")

if __name__ == "__main__":
    sys.exit(main())
