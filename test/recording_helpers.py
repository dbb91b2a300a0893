"""Recordings made from others for the tests."""

from __future__ import annotations

from pathlib import Path


def write_looped(src: Path, dst: Path, loops: int = 2) -> None:
    """``src`` written ``loops`` times into ``dst`` as the recorder writes a looping run: the
    messages' stamps start again each loop, the log times go on (10 ms after the last)."""
    from chair_perception.io.bags import BagReader, BagWriter

    with BagReader(src) as reader, BagWriter(dst) as writer:
        messages = list(reader.messages())
        shift = messages[-1].stamp_ns - messages[0].stamp_ns + 10_000_000
        for k in range(loops):
            for m in messages:
                writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns + k * shift)
