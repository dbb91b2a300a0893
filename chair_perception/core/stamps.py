"""Stamps of one input stream: newer, older, or a jump back (a looping bag, a restarted
simulator). One rule for the nodes' inputs and for ``evaluate``'s passes of a looping run."""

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
