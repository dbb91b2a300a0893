"""A recording copied message by message, with its ``ground_truth.json`` beside it: what the
scripts that make a recording as another robot would record it (``without_mount.py``,
``without_odometry.py``, ``head_mounted.py``, ``as_depth_images.py``) share."""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable
from pathlib import Path

from chair_perception.errors import BagError, CloudFormatError
from chair_perception.io.bags import BagMessage, BagReader, BagWriter

#: What a script does with one message: writes it (or something else, or nothing).
Rewrite = Callable[[BagReader, BagWriter, BagMessage], None]


def copy_recording(recording: Path, output: Path, rewrite: Rewrite, tool: str) -> int:
    """Every message of ``recording`` (the typestore's types too: ``/tf``, ``/tf_static``)
    through ``rewrite`` into a new recording ``output``, and ``ground_truth.json`` when there
    is one. 0, or 2 after one line on stderr when a recording cannot be read or written."""
    try:
        with BagReader(recording, typestore_types=True) as reader, \
                BagWriter(output) as writer:
            for m in reader.messages():
                rewrite(reader, writer, m)
    except (BagError, CloudFormatError) as exc:
        print(f"{tool}: {exc}", file=sys.stderr)
        return 2
    truth = recording / "ground_truth.json"
    if truth.is_file():
        shutil.copy(truth, output / "ground_truth.json")
    return 0


def copy_as_is(writer: BagWriter, m: BagMessage) -> None:
    """One message written as it was recorded."""
    writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)


def copy_without(argv: list[str] | None, doc: str, keep: Callable[[BagMessage], bool],
                 tool: str) -> int:
    """The command ``tool REC OUT`` (described by the first line of ``doc``): ``REC`` copied
    to ``OUT`` with only the messages ``keep`` keeps."""
    import argparse

    parser = argparse.ArgumentParser(prog=tool, description=doc.splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("output", type=Path)
    args = parser.parse_args(argv)

    def rewrite(_: BagReader, writer: BagWriter, m: BagMessage) -> None:
        if keep(m):
            copy_as_is(writer, m)

    return copy_recording(args.recording, args.output, rewrite, tool)
