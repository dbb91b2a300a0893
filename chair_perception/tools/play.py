"""Replay a recording on its topics with /clock, as `ros2 bag play` does.

Runs the ``bag_player`` node in this process. BAG is a rosbag2 folder (MCAP or sqlite3) or a
bare ``.mcap`` file. Exit code 0 at the end of the recording or on Ctrl-C, 2 for bad options or
a recording that cannot be played (one line on stderr).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", metavar="BAG", help="rosbag2 folder or .mcap file")
    parser.add_argument("--rate", type=float, default=1.0, help="playback rate (default 1.0)")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                        help="seconds into the recording to start from")
    parser.add_argument("--topics", nargs="+", default=[], metavar="T",
                        help="play only these topics")
    parser.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO",
                        help="publish recorded topic FROM as TO")
    parser.add_argument("--clock-topic", default="/clock",
                        help="publish the recorded time here; '' for none (default /clock)")
    parser.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                        help="wait up to S seconds for subscribers before playing")
    parser.add_argument("--pace-topic", default="", metavar="T",
                        help="hold each cloud (/camera/points) until a geometry_msgs/PoseArray "
                        "on T stamped at or after the cloud before has come, e.g. a running "
                        "graph's /chairs, so that a slow graph loses none (default: off)")
    parser.add_argument("--domain-id", type=int, default=None, metavar="N",
                        help="ROS_DOMAIN_ID to play on (default: the environment's)")


def _fail(text: str) -> int:
    print(f"chair-perception play: {text}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    if not Path(args.bag).exists():
        return _fail(f"{args.bag}: no such file or folder")
    if not args.rate > 0:
        return _fail(f"--rate must be > 0, got {args.rate}")
    if args.start_offset < 0:
        return _fail(f"--start-offset must be >= 0, got {args.start_offset}")
    for rule in args.remap:
        src, sep, dst = rule.partition(":=")
        if not sep or not src or not dst:
            return _fail(f"--remap {rule!r}: expected FROM:=TO")
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            return _fail(f"--domain-id must be in [0, 232], got {args.domain_id}")
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)

    from chair_perception.nodes.bag_player import run_player

    code = run_player(
        [],
        bag=str(Path(args.bag).resolve()),
        rate=float(args.rate),
        loop=bool(args.loop),
        start_offset_s=float(args.start_offset),
        topics=tuple(args.topics),
        remap=tuple(args.remap),
        clock_topic=str(args.clock_topic),
        wait_for_subscribers_s=float(args.wait_for_subscribers),
        pace_topic=str(args.pace_topic),
        exit_on_end=True,
    )
    # The node exits 1 for a recording it cannot play; for the command line that is bad input.
    return 2 if code == 1 else code
