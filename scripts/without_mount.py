"""Copy a recording without its camera mount: every topic but ``/tf`` and ``/tf_static``,
and its ``ground_truth.json`` beside it, as a recording of a robot that records no mount.

    .venv/bin/python scripts/without_mount.py REC OUT
    .venv/bin/chair-perception detect OUT -o out.jsonl   # the mount from the floor, said
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from chair_perception.errors import BagError
from chair_perception.io.bags import BagReader, BagWriter

DROPPED = ("/tf", "/tf_static")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("output", type=Path)
    args = parser.parse_args(argv)
    try:
        with BagReader(args.recording) as reader, BagWriter(args.output) as writer:
            for m in reader.messages():
                if m.topic not in DROPPED:
                    writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
    except BagError as exc:
        print(f"without_mount: {exc}", file=sys.stderr)
        return 2
    truth = args.recording / "ground_truth.json"
    if truth.is_file():
        shutil.copy(truth, args.output / "ground_truth.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
