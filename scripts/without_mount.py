"""Copy a recording without its camera mount: every topic but ``/tf`` and ``/tf_static``,
and its ``ground_truth.json`` beside it, as a recording of a robot that records no mount.

    .venv/bin/python scripts/without_mount.py REC OUT
    .venv/bin/chair-perception detect OUT -o out.jsonl   # the mount from the floor, said
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from recording_copy import copy_without

DROPPED = ("/tf", "/tf_static")


def main(argv: list[str] | None = None) -> int:
    return copy_without(argv, __doc__ or "", lambda m: m.topic not in DROPPED, "without_mount")


if __name__ == "__main__":
    sys.exit(main())
