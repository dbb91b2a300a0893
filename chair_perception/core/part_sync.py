"""Collecting the part filters' tables by stamp for the structure verifier.

Every part filter publishes, for each voxel frame it processes, one table with the frame's
stamp, in stamp order. When the filters keep up, every stamp gets a table of every type and
is released as soon as the last one arrives. On a loaded machine each filter drops frames of
its own (it takes the newest frame when it is done with the last), so most stamps get only
some of the types. A type that has skipped a stamp is known to have skipped it once its
filter has published a later stamp (filters publish in order): the stamp then takes that
type's table nearest in time, within ``hold_parts_s`` (the parts are in the odom frame and
furniture stands still; 0 = never), and is released with the type named in ``held``.

Otherwise, as before: a stamp still missing a type is released without it once a newer stamp
has been seen and ``sync_timeout_s`` has passed since its first table (``missing``; a filter
that stopped, say); stamps are released in order, and an incomplete stamp overtaken by a
complete newer one is dropped (``superseded``). A table for a stamp at or before the last
released one is refused (``late``); more than ``max_pending`` waiting stamps drop the oldest
(``overrun``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from chair_perception.core.parts import PartEstimates


@dataclass
class SyncedStamp:
    """A stamp and the tables it is verified with."""

    key_ns: int
    stamp_s: float
    first_seen_s: float
    parts: dict[str, PartEstimates] = field(default_factory=dict)
    held: set[str] = field(default_factory=set)  # types taken from a neighbouring stamp
    missing: tuple[str, ...] = ()  # types it is verified without


class PartSync:
    """Tables in with :meth:`add`, stamps out in order with :meth:`ready` (module doc)."""

    def __init__(self, part_types: Sequence[str], *, sync_timeout_s: float,
                 hold_parts_s: float, max_pending: int) -> None:
        if not part_types:
            raise ValueError("PartSync needs at least one part type")
        self.part_types = tuple(part_types)
        self.sync_timeout_s = float(sync_timeout_s)
        self.hold_ns = round(float(hold_parts_s) * 1e9)
        self.max_pending = int(max_pending)
        self.reset()

    def reset(self) -> None:
        """Forget every table and the last released stamp."""
        self._pending: dict[int, SyncedStamp] = {}
        # Each type's newest tables (key -> table); the newest key is always among them.
        self._recent: dict[str, dict[int, PartEstimates]] = {t: {} for t in self.part_types}
        self.last_done_ns: int | None = None

    @property
    def pending(self) -> int:
        return len(self._pending)

    def add(self, part_type: str, key_ns: int, stamp_s: float, parts: PartEstimates,
            now_s: float) -> list[str]:
        """Take one table; returns the events it caused (``late``, ``overrun``)."""
        if part_type not in self._recent:
            raise ValueError(f"unknown part type {part_type!r}; expected one of "
                             f"{', '.join(self.part_types)}")
        recent = self._recent[part_type]
        recent[key_ns] = parts
        while len(recent) > self.max_pending:
            del recent[min(recent)]
        if self.last_done_ns is not None and key_ns <= self.last_done_ns:
            return ["late"]
        events = []
        entry = self._pending.get(key_ns)
        if entry is None:
            entry = SyncedStamp(key_ns, float(stamp_s), float(now_s))
            self._pending[key_ns] = entry
            while len(self._pending) > self.max_pending:
                del self._pending[min(self._pending)]
                events.append("overrun")
        entry.parts[part_type] = parts
        return events

    def ready(self, now_s: float) -> tuple[list[SyncedStamp], list[str]]:
        """The stamps that can be verified now, oldest first, and the events (``superseded``
        for each dropped stamp)."""
        out: list[SyncedStamp] = []
        events: list[str] = []
        wanted = set(self.part_types)
        for entry in self._pending.values():
            self._hold(entry, wanted)
        while self._pending:
            keys = sorted(self._pending)
            complete = [k for k in keys if wanted <= set(self._pending[k].parts)]
            oldest = keys[0]
            entry = self._pending[oldest]
            if complete and complete[0] != oldest:
                # A newer stamp is complete: older incomplete ones can only be dropped now.
                for k in keys:
                    if k >= complete[0]:
                        break
                    del self._pending[k]
                    events.append("superseded")
                continue
            if oldest not in complete:
                timed_out = (now_s - entry.first_seen_s > self.sync_timeout_s
                             or now_s < entry.first_seen_s)
                if len(keys) == 1 or not timed_out:
                    break
                entry.missing = tuple(sorted(wanted - set(entry.parts)))
            del self._pending[oldest]
            self.last_done_ns = oldest
            out.append(entry)
        return out, events

    def _hold(self, entry: SyncedStamp, wanted: set[str]) -> None:
        """Fill the types that have moved past ``entry`` from their nearest table."""
        if self.hold_ns <= 0:
            return
        for t in wanted - set(entry.parts):
            recent = self._recent[t]
            if max(recent, default=entry.key_ns) <= entry.key_ns:
                continue  # its table may still come
            k = min(recent, key=lambda k: (abs(k - entry.key_ns), k))
            if abs(k - entry.key_ns) <= self.hold_ns:
                entry.parts[t] = recent[k]
                entry.held.add(t)


class VoxelFrames:
    """The frames of ``/voxels`` (odom-frame voxel centres, keyed by stamp in ns) waiting for
    the stamp the verifier processes.

    :meth:`arrived` tells whether a stamp's own frame may still come (the verifier waits for
    it: a frame's last part table can be taken before its voxels, which are larger);
    :meth:`take` gives a stamp its own voxels, else the newest earlier frame within
    ``hold_s`` (the voxels are in odom and the furniture stands still), else None, and names
    which (``"own"``, ``"held"``, ``"none"``); the frames up to the stamp are dropped, the
    newest of them kept for the stamps after. ``seen`` is True once any frame has arrived
    (a graph without a voxel stream verifies the parts alone). More than ``max_pending``
    waiting frames drop the oldest.
    """

    def __init__(self, hold_s: float, max_pending: int) -> None:
        self.hold_s = float(hold_s)
        self.max_pending = int(max_pending)
        self.seen = False
        self._pending: dict[int, NDArray[np.float64]] = {}
        self._held: tuple[int, NDArray[np.float64]] | None = None

    def add(self, key_ns: int, occupied: NDArray[np.float64]) -> None:
        self._pending[int(key_ns)] = occupied
        self.seen = True
        while len(self._pending) > self.max_pending:
            del self._pending[min(self._pending)]

    def arrived(self, key_ns: int) -> bool:
        """True once the stamp's own frame, or a later one, has arrived: it will not come
        after a later one (the preprocessor publishes in stamp order)."""
        if self._held is not None and self._held[0] >= key_ns:
            return True
        return any(k >= key_ns for k in self._pending)

    def take(self, key_ns: int) -> tuple[NDArray[np.float64] | None, str]:
        earlier = [k for k in self._pending if k <= key_ns]
        if earlier:
            newest = max(earlier)
            self._held = (newest, self._pending[newest])
        for k in earlier:
            del self._pending[k]
        if self._held is not None and self._held[0] == key_ns:
            return self._held[1], "own"
        if self._held is not None and 0 <= (key_ns - self._held[0]) * 1e-9 <= self.hold_s:
            return self._held[1], "held"
        return None, "none"

    def clear(self, keep_until_ns: int | None = None) -> None:
        """Forget the frames (a time jump); ``seen`` stays. With ``keep_until_ns``, the
        waiting frames stamped at or before it are kept: after a jump back they are the new
        run's, come before its first part table."""
        self._pending = {} if keep_until_ns is None else {
            k: v for k, v in self._pending.items() if k <= keep_until_ns}
        self._held = None
