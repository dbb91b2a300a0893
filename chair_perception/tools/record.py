"""Record what the graph publishes to a rosbag2 folder with MCAP (rosbags, Foxglove open it).

Runs the ``recorder`` node in this process until Ctrl-C or ``--duration``; the recording is
finalised (MCAP summary and CRCs, metadata.yaml) either way. Exit code 0, or 2 for bad options
or an output that exists (one line on stderr).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("output", metavar="OUT", help="rosbag2 folder to create")
    parser.add_argument("--topics", nargs="+", default=None, metavar="T",
                        help="topics to record (default: the graph's topics)")
    parser.add_argument("--all", action="store_true", help="record every topic")
    parser.add_argument("--duration", type=float, default=0.0, metavar="S",
                        help="stop after S seconds (default: until Ctrl-C)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing recording")
    parser.add_argument("--use-sim-time", action="store_true",
                        help="log times from /clock instead of the system clock")
    parser.add_argument("--domain-id", type=int, default=None, metavar="N",
                        help="ROS_DOMAIN_ID to record from (default: the environment's)")


def _fail(text: str) -> int:
    print(f"chair-perception record: {text}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    if out.exists() and not args.overwrite:
        return _fail(f"{out} exists already (use --overwrite)")
    if args.duration < 0:
        return _fail(f"--duration must be >= 0, got {args.duration}")
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            return _fail(f"--domain-id must be in [0, 232], got {args.domain_id}")
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)

    from chair_perception.nodes.recorder import run_recorder

    defaults: dict[str, object] = {
        "output": str(out.resolve()),
        "all_topics": bool(args.all),
        "overwrite": bool(args.overwrite),
        "duration_s": float(args.duration),
    }
    if args.topics:
        defaults["topics"] = tuple(args.topics)
    ros_args = ["--ros-args", "-p", "use_sim_time:=true"] if args.use_sim_time else []
    return run_recorder(ros_args, **defaults)
