"""Copy a recording without its Odometry topics: every other topic (``/tf`` and
``/tf_static`` among them), and its ``ground_truth.json`` beside it, as a recording of a robot
whose odometry is only on ``/tf``.

    .venv/bin/python scripts/without_odometry.py REC OUT
    .venv/bin/chair-perception detect OUT -o out.jsonl   # odometry from /tf, said
"""

from __future__ import annotations

import sys
from pathlib import Path

from chair_perception.io.bags import ODOM_TYPE

sys.path.insert(0, str(Path(__file__).resolve().parent))
from recording_copy import copy_without


def main(argv: list[str] | None = None) -> int:
    return copy_without(argv, __doc__ or "", lambda m: m.type_name != ODOM_TYPE,
                        "without_odometry")


if __name__ == "__main__":
    sys.exit(main())
