"""Copy a recording keeping every N-th message of its Odometry topics (and every other topic,
and its ``ground_truth.json`` beside it), as a recording of a robot whose odometry is N times
slower: 30 Hz odometry under a 15 Hz camera becomes 5 Hz (``--every 6``).

    .venv/bin/python scripts/slower_odometry.py REC OUT --every 6
    .venv/bin/chair-perception detect OUT -o out.jsonl
    .venv/bin/chair-perception launch --bag OUT --record runs/slow
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from chair_perception.io.bags import ODOM_TYPE, BagMessage, BagReader, BagWriter

sys.path.insert(0, str(Path(__file__).resolve().parent))
from recording_copy import copy_as_is, copy_recording


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="slower_odometry",
                                     description=(__doc__ or "").splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("output", type=Path)
    parser.add_argument("--every", type=int, default=2, metavar="N",
                        help="keep the 1st, (N+1)-th, ... message of each Odometry topic")
    args = parser.parse_args(argv)
    if args.every < 1:
        parser.error("--every must be >= 1")
    seen: dict[str, int] = {}

    def rewrite(_: BagReader, writer: BagWriter, m: BagMessage) -> None:
        if m.type_name == ODOM_TYPE:
            k = seen.get(m.topic, 0)
            seen[m.topic] = k + 1
            if k % args.every:
                return
        copy_as_is(writer, m)

    return copy_recording(args.recording, args.output, rewrite, "slower_odometry")


if __name__ == "__main__":
    sys.exit(main())
