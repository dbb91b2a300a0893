"""Stamps of one input stream: newer, older, or a jump back (a looping bag, a restarted
simulator). One rule for the nodes' inputs and for ``evaluate``'s passes of a looping run,
and log times that never go back for the recorder."""

from __future__ import annotations


class StampGuard:
    """Orders the stamps of one input topic.

    ``check(stamp_s)`` returns ``"ok"`` for a newer stamp, ``"old"`` for one older than the
    previous (drop it), ``"jump"`` for a jump back of more than ``jump_s`` (a looping bag or a
    restarted simulator: the caller resets its state and takes the message).
    """

    def __init__(self, jump_s: float = 1.0) -> None:
        self._jump_s = jump_s
        self._last: float | None = None

    def check(self, stamp_s: float) -> str:
        last = self._last
        if last is None or stamp_s > last:
            self._last = stamp_s
            return "ok"
        if last - stamp_s > self._jump_s:
            self._last = stamp_s
            return "jump"
        return "old"

    def reset(self) -> None:
        self._last = None


class ForwardTime:
    """A clock's readings made never to go back: a recording's log times.

    ``__call__(now_ns)`` returns ``now_ns`` shifted by the jumps seen so far. A reading more
    than ``jump_s`` before the last one (a restarted simulator, a looping bag: sim time jumps
    back) shifts it and every later one to follow the last (the first reading after the
    jump gets the last one's time), so a recording's log times keep the order its messages
    came in and a player or Foxglove shows each run after the one before, not over it; a
    smaller step back is held at the last reading (so a run shorter than ``jump_s``, looped,
    piles up at one time). ``jumps`` counts the shifts, ``offset_ns`` is the shift now.

    The shifted times are no longer the messages' stamps: a player's ``/clock``, which
    follows the log times, runs ahead of the stamps from the first jump on (by the runs
    before), so a clock-minus-stamp figure such as a node's ``odometry_age_s`` shows the
    shift while replaying such a recording.
    """

    def __init__(self, jump_s: float = 1.0) -> None:
        self._jump_ns = round(jump_s * 1e9)
        self._last_ns: int | None = None
        self.offset_ns = 0
        self.jumps = 0

    def __call__(self, now_ns: int) -> int:
        t = now_ns + self.offset_ns
        last = self._last_ns
        if last is not None and t < last:
            if last - t > self._jump_ns:
                self.offset_ns += last - t
                self.jumps += 1
            t = last
        self._last_ns = t
        return t
