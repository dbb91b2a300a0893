"""Copy a recording without its Odometry topics: every other topic (``/tf`` and
``/tf_static`` among them), and its ``ground_truth.json`` beside it, as a recording of a robot
whose odometry is only on ``/tf``.

    .venv/bin/python scripts/without_odometry.py REC OUT
    .venv/bin/chair-perception detect OUT -o out.jsonl   # odometry from /tf, said
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from chair_perception.errors import BagError
from chair_perception.io.bags import ODOM_TYPE, BagReader, BagWriter


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("output", type=Path)
    args = parser.parse_args(argv)
    try:
        with BagReader(args.recording, typestore_types=True) as reader, \
                BagWriter(args.output) as writer:
            for m in reader.messages():
                if m.type_name != ODOM_TYPE:
                    writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
    except BagError as exc:
        print(f"without_odometry: {exc}", file=sys.stderr)
        return 2
    truth = args.recording / "ground_truth.json"
    if truth.is_file():
        shutil.copy(truth, args.output / "ground_truth.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
