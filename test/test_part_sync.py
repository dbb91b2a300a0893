"""Part tables collected by stamp for the verifier: complete stamps, held types, timeouts."""

import numpy as np
import pytest

from chair_perception.core.part_sync import PartSync
from chair_perception.core.parts import PartEstimates

TYPES = ("leg", "seat", "back")
MS = 1_000_000


def table(part_type: str, key: int) -> PartEstimates:
    est = PartEstimates.empty(part_type, key * 1e-9, 2)
    # One part whose x tells which stamp it came from.
    return PartEstimates(part_type, key * 1e-9, np.array([[key * 1e-9, 0.0, 0.5]]),
                         np.full((1, 3), 0.1), np.zeros(1), np.full(1, 0.9),
                         np.full((1, 3), 0.01), est.count_probabilities)


def sync(hold_s: float = 0.5, timeout_s: float = 0.5, pending: int = 20) -> PartSync:
    return PartSync(TYPES, sync_timeout_s=timeout_s, hold_parts_s=hold_s,
                    max_pending=pending)


def feed(s: PartSync, part_type: str, key: int, now: float = 0.0) -> list[str]:
    return s.add(part_type, key, key * 1e-9, table(part_type, key), now)


def released(s: PartSync, now: float = 0.0):
    out, events = s.ready(now)
    return [(e.key_ns, sorted(e.held), e.missing,
             {t: float(p.centers_m[0, 0]) for t, p in e.parts.items()}) for e in out], events


def test_a_complete_stamp_is_released_at_once_in_order():
    s = sync()
    for t in TYPES:
        feed(s, t, 100 * MS)
    out, events = released(s)
    assert [o[0] for o in out] == [100 * MS] and out[0][1] == [] and out[0][2] == ()
    assert events == [] and s.pending == 0
    # A table for a released stamp is late.
    assert feed(s, "leg", 100 * MS) == ["late"]
    assert released(s) == ([], [])


def test_a_skipped_type_is_held_from_its_nearest_table():
    # The back filter processes every other frame: 100, 300 ms; legs and seats every one.
    s = sync()
    for key in (100, 200, 300):
        feed(s, "leg", key * MS)
        feed(s, "seat", key * MS)
    feed(s, "back", 100 * MS)
    out, _ = released(s)
    assert [o[0] for o in out] == [100 * MS]  # 200 ms: the back may still come
    feed(s, "back", 300 * MS)  # it did not: the back filter has moved on
    out, events = released(s)
    assert [o[0] for o in out] == [200 * MS, 300 * MS] and events == []
    held = out[0]
    assert held[1] == ["back"] and held[2] == ()
    assert held[3]["back"] == pytest.approx(0.1)  # 100 and 300 ms are as near: the older
    assert held[3]["leg"] == pytest.approx(0.2)
    assert out[1][1] == []


def test_without_holding_a_skipped_type_waits_for_the_timeout_or_is_superseded():
    s = sync(hold_s=0.0, timeout_s=0.5)
    for key in (100, 200):
        feed(s, "leg", key * MS, now=1.0)
        feed(s, "seat", key * MS, now=1.0)
    out, _ = released(s, now=1.2)
    assert out == []
    out, _ = released(s, now=1.6)  # 100 ms has waited 0.6 s and a newer stamp exists
    assert [(o[0], o[2]) for o in out] == [(100 * MS, ("back",))]
    for t in TYPES:
        feed(s, t, 300 * MS, now=1.7)
    out, events = released(s, now=1.7)
    assert [o[0] for o in out] == [300 * MS] and events == ["superseded"]  # 200 ms dropped


def test_holding_is_bounded_in_time():
    s = sync(hold_s=0.15)
    feed(s, "back", 100 * MS)
    for t in ("leg", "seat"):
        feed(s, t, 400 * MS)
    feed(s, "back", 700 * MS)
    for t in ("leg", "seat"):
        feed(s, t, 700 * MS)
    # 400 ms has no back within 150 ms; 700 ms is complete: 100 and 400 are superseded.
    out, events = released(s)
    assert [o[0] for o in out] == [700 * MS] and events == ["superseded", "superseded"]


def test_overrun_reset_and_bad_type():
    s = sync(pending=2)
    assert feed(s, "leg", 1 * MS) == []
    assert feed(s, "leg", 2 * MS) == []
    assert feed(s, "leg", 3 * MS) == ["overrun"]
    assert s.pending == 2
    s.reset()
    assert s.pending == 0 and s.last_done_ns is None
    with pytest.raises(ValueError, match="unknown part type 'arm'"):
        feed(s, "arm", 1 * MS)
    with pytest.raises(ValueError, match="at least one"):
        PartSync((), sync_timeout_s=0.5, hold_parts_s=0.5, max_pending=2)


def test_voxel_frames_give_a_stamp_its_own_or_the_newest_earlier_voxels() -> None:
    """A stamp takes its own /voxels; one whose voxels did not arrive takes the newest
    earlier frame within hold_s, and none beyond it; frames up to a stamp are dropped."""
    from chair_perception.core.part_sync import VoxelFrames

    ms = 1_000_000
    frames = VoxelFrames(hold_s=0.5, max_pending=3)
    assert not frames.seen
    assert frames.take(100 * ms) == (None, "none")  # nothing yet
    a, b = np.zeros((2, 3)), np.ones((3, 3))
    frames.add(100 * ms, a)
    frames.add(200 * ms, b)
    assert frames.seen
    got, which = frames.take(100 * ms)
    assert which == "own" and got is a
    got, which = frames.take(150 * ms)  # no own frame: the newest earlier one, 100 ms
    assert which == "held" and got is a
    got, which = frames.take(600 * ms)  # 200 ms arrived meanwhile: the newest, 400 ms old
    assert which == "held" and got is b
    assert frames.take(800 * ms) == (None, "none")  # 600 ms after the last frame
    for k in range(5):  # more than max_pending waiting: the oldest are dropped
        frames.add((900 + k) * ms, np.full((1, 3), k))
    assert frames.take(901 * ms) == (None, "none")  # 900 and 901 were dropped
    got, which = frames.take(903 * ms)
    assert which == "own" and got[0, 0] == 3
    got, which = frames.take(904 * ms)
    assert which == "own" and got[0, 0] == 4
    frames.clear()
    assert frames.take(904 * ms) == (None, "none") and frames.seen


def test_voxel_frames_tell_whether_a_stamps_own_frame_may_still_come() -> None:
    """The preprocessor publishes in stamp order: a stamp's own frame may still come until
    it or a later one has arrived (taken or not)."""
    from chair_perception.core.part_sync import VoxelFrames

    frames = VoxelFrames(hold_s=0.5, max_pending=3)
    assert not frames.arrived(100)
    frames.add(100, np.zeros((1, 3)))
    assert frames.arrived(100) and frames.arrived(50) and not frames.arrived(200)
    frames.take(100)
    assert frames.arrived(100) and not frames.arrived(200)  # taken: still its own
    frames.add(300, np.zeros((1, 3)))
    assert frames.arrived(200)  # a later frame came: 200's will not
    frames.clear()
    assert not frames.arrived(100)
    for k in (100, 200, 5_000):  # a jump back to 100: the old run's 5 000 goes, 100 and 200 stay
        frames.add(k, np.full((1, 3), k))
    frames.clear(keep_until_ns=600)
    assert frames.take(100)[1] == "own" and frames.take(200)[1] == "own"
    assert not frames.arrived(201)
