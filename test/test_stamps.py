"""The rules for time going back: StampGuard (inputs) and ForwardTime (log times)."""

from __future__ import annotations

from itertools import pairwise

from chair_perception.core.stamps import ForwardTime, StampGuard

S = 1_000_000_000


def test_stamp_guard_tells_newer_older_and_a_jump_back() -> None:
    g = StampGuard(jump_s=1.0)
    assert [g.check(t) for t in (10.0, 10.1, 9.6, 10.2, 3.0, 3.1)] == [
        "ok", "ok", "old", "ok", "jump", "ok"]
    g.reset()
    assert g.check(1.0) == "ok"


def test_forward_time_follows_the_clock_and_never_goes_back() -> None:
    f = ForwardTime(jump_s=1.0)
    # A run of 14 s, a restart at 0 s, a second run; a 0.2 s step back is held, not shifted.
    clock = [0, 7 * S, 14 * S, 0, 7 * S, 14 * S - S // 5, 14 * S]
    out = [f(t) for t in clock]
    assert out == [0, 7 * S, 14 * S, 14 * S, 21 * S, 28 * S - S // 5, 28 * S]
    assert all(b >= a for a, b in pairwise(out))
    assert f.jumps == 1 and f.offset_ns == 14 * S
    f2 = ForwardTime(jump_s=1.0)
    assert [f2(t) for t in (5 * S, 5 * S - S // 5, 6 * S)] == [5 * S, 5 * S, 6 * S]
    assert f2.jumps == 0 and f2.offset_ns == 0
