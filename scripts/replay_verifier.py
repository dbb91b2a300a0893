"""Replay what the structure verifier saw in a recording of the live graph, offline.

``python scripts/replay_verifier.py REC --output DIR [--params FILE ...]`` reads a recording
made with ``launch ... --record`` (its ``/parts/<type>``, ``/voxels`` and ``/odom``) and runs
the verifier's core on it as the node does — the part tables collected by stamp
(:class:`~chair_perception.core.part_sync.PartSync`, with the node's default ``hold_parts_s``
and ``sync_timeout_s``), each stamp's voxels (``VoxelFrames``), the odometry at the stamp and
:func:`~chair_perception.core.chair_map.verify_stamp` (the node's own step) — and writes
``DIR/detections.jsonl`` in ``detect``'s form, for ``evaluate DIR --truth REC_SOURCE``.

The same tables with other verifier or chair-map parameters (``--params``, as ``detect``
takes them) show what a setting would have done to that very run, without the run-to-run
spread of which clouds the graph's part filters skipped. The part tables come in the order
they were recorded; the odometry and the voxels are given by their stamps, up to
``--lead-s`` after each table's (the nodes had them then: the recorder's own log times can
lag). The camera mount is the recording's ``/tf_static`` one, as ``launch --bag`` gives it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from chair_perception.core.chair_map import ChairMap, verify_stamp
from chair_perception.core.odometry import OdometryBuffer
from chair_perception.core.part_sync import PartSync, VoxelFrames
from chair_perception.core.stamps import StampGuard
from chair_perception.core.verification import StructureVerifier, load_shape_model
from chair_perception.errors import ChairPerceptionError
from chair_perception.io.bags import BagReader
from chair_perception.io.messages import odometry_to_pose
from chair_perception.io.pointcloud import read_table
from chair_perception.nodes.structure_verifier import (
    PART_FIELDS,
    VerifierNodeConfig,
    parts_from_table,
)
from chair_perception.tools.detect import chair_to_json, load_pipeline_config, recorded_mount


def stamp_ns(msg: Any) -> int:
    """A message's header stamp, integer nanoseconds."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def recorded_messages(recording: Path, topics: list[str]) -> list[tuple[str, int, Any]]:
    """``(topic, log time ns, message)`` of ``topics``, in the order they were written.

    Not in log-time order: the recorder logs sim time, so the laps of a looping run share
    their log times and sorting by them would interleave the laps.
    """
    with BagReader(recording, topics=topics) as reader:
        return [(m.topic, m.stamp_ns, reader.deserialize(m))
                for m in reader.messages_as_written()]


def laps(messages: list[tuple[str, int, Any]], jump_s: float = 1.0) -> list[list]:
    """``messages`` cut into laps: a topic's lap ends where its stamps jump back by more
    than ``jump_s`` (:class:`~chair_perception.core.stamps.StampGuard`, as a node sees it).

    A looping run (``launch`` with a ``--duration`` longer than its scene, or a looping bag)
    starts again at the same stamps; the verifier node clears its map then, so each lap is
    replayed on its own. Each topic is cut by its own stamps, as each node input is: a node
    still finishing the last lap's cloud writes it after the other topics' jump, and it
    stays in its lap.
    """
    guards: dict[str, StampGuard] = {}
    lap_of: dict[str, int] = {}
    out: list[list] = []
    for item in messages:
        topic = item[0]
        guard = guards.setdefault(topic, StampGuard(jump_s))
        jumped = guard.check(stamp_ns(item[2]) * 1e-9) == "jump"
        lap_of[topic] = lap_of.get(topic, 0) + jumped
        while len(out) <= lap_of[topic]:
            out.append([])
        out[lap_of[topic]].append(item)
    return out


def replay(recording: Path, params: list[str], lead_s: float = 0.1) -> list[dict]:
    """The detection lines (one a verified stamp) of the verifier replayed on ``recording``."""
    cfg = recorded_mount(recording, load_pipeline_config(params), "replay_verifier",
                         quiet=True)
    node = VerifierNodeConfig()
    verifier = StructureVerifier(cfg.verifier, load_shape_model(cfg.verifier))
    part_topics = {f"/parts/{t}": t for t in cfg.verifier.part_types}
    messages = recorded_messages(recording, ["/odom", "/voxels", *part_topics])
    lines: list[dict] = []
    for lap in laps(messages):
        lines.extend(replay_lap(lap, verifier, cfg, node, part_topics, lead_s))
    return lines


def replay_lap(messages: list[tuple[str, int, Any]], verifier: StructureVerifier, cfg: Any,
               node: VerifierNodeConfig, part_topics: dict[str, str],
               lead_s: float) -> list[dict]:
    """The detection lines of one lap, from a fresh map, sync and buffers."""
    chair_map = ChairMap(cfg.chair_map)
    sync = PartSync(cfg.verifier.part_types, sync_timeout_s=node.sync_timeout_s,
                    hold_parts_s=node.hold_parts_s, max_pending=node.max_pending_stamps)
    voxels = VoxelFrames(node.hold_voxels_s, node.max_pending_stamps)
    odom = OdometryBuffer(node.odom_buffer_s, node.max_interpolation_gap_s,
                          node.max_extrapolation_s)
    inputs = sorted(((stamp_ns(msg), topic, msg) for topic, _, msg in messages
                     if topic not in part_topics), key=lambda item: item[0])
    lines: list[dict] = []
    i = 0
    for topic, log_ns, msg in messages:
        if topic not in part_topics:
            continue
        key = stamp_ns(msg)
        while i < len(inputs) and inputs[i][0] <= key + round(lead_s * 1e9):
            k, t, m = inputs[i]
            i += 1
            if t == "/odom":
                odom.add(*odometry_to_pose(m))
            else:
                cols = read_table(m, ("x", "y", "z"))
                xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
                voxels.add(k, xyz[np.isfinite(xyz).all(axis=1)])
        part_type = part_topics[topic]
        est = parts_from_table(part_type, key * 1e-9, read_table(msg, PART_FIELDS))
        sync.add(part_type, key, key * 1e-9, est, log_ns * 1e-9)
        ready, _ = sync.ready(log_ns * 1e-9)
        for entry in ready:
            occupied, _ = voxels.take(entry.key_ns)
            _, chairs = verify_stamp(verifier, chair_map, entry.parts, entry.stamp_s,
                                     odom.pose_at(entry.stamp_s), occupied,
                                     voxels_expected=voxels.seen)
            lines.append({"stamp": entry.stamp_s, "chairs": [chair_to_json(c) for c in chairs]})
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", help="a recording of the live graph (launch --record)")
    parser.add_argument("--output", required=True, help="folder for detections.jsonl")
    parser.add_argument("--params", action="append", default=[],
                        help="parameter YAML on top of the shipped files (repeatable)")
    parser.add_argument("--lead-s", type=float, default=0.1,
                        help="odometry and voxels given up to this long after a table's stamp")
    args = parser.parse_args(argv)
    try:
        lines = replay(Path(args.recording), args.params, args.lead_s)
    except ChairPerceptionError as exc:
        print(f"replay_verifier: {exc}", file=sys.stderr)
        return 2
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "detections.jsonl", "w", encoding="utf-8") as f:
        for line in lines:
            f.write(json.dumps(line) + "\n")
    with_chairs = sum(1 for line in lines if line["chairs"])
    print(f"replay_verifier: {len(lines)} stamps verified, {with_chairs} with a chair in the "
          f"map; wrote {out / 'detections.jsonl'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
