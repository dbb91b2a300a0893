"""A short buffer of odometry samples, interpolated at a cloud's stamp (DESIGN 2.1).

Position is interpolated linearly, orientation by slerp, between the two samples around the
stamp. Nothing is extrapolated far: a stamp after the newest sample by more than
``max_extrapolation_s`` (tens of milliseconds) is not covered, and neither is a stamp inside a
gap between samples longer than ``max_interpolation_gap_s``; the caller waits for newer
odometry or drops the cloud — never a made-up pose.

Poses are ``T_odom_base``: 4×4 float64 mapping base_link points into odom. Stamps are float
seconds of one clock (the node's, sim time or not).
"""

from __future__ import annotations

import bisect
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.geometry import is_unit_quaternion, pose_to_transform, slerp
from chair_perception.errors import OdometryError

#: Slack of the gap and extrapolation limits: float seconds of an epoch stamp resolve to about
#: 0.24 µs, so the samples of a 5 Hz odometry are 0.2 s apart only to within that.
STAMP_SLACK_S = 1e-6


def _within(value_s: float, limit_s: float) -> bool:
    """``value_s <= limit_s``, with the slack of float stamps."""
    return value_s <= limit_s + STAMP_SLACK_S


#: What :meth:`OdometryBuffer.status` says about a stamp.
OdometryStatus = Literal["ok", "wait", "stale", "missing"]


class OdometryBuffer:
    """Time-ordered odometry samples over the last ``max_age_s`` seconds.

    Memory is bounded twice: samples older than ``max_age_s`` before the newest are dropped,
    and at most ``max_samples`` are kept (the oldest go first).

    Out-of-order samples: a sample older than the newest is inserted at its place when it is
    still inside the buffer's age window, and dropped otherwise (``add`` returns False); a
    sample with the stamp of a stored one replaces nothing and is dropped too.
    """

    def __init__(
        self,
        max_age_s: float = 2.0,
        max_interpolation_gap_s: float = 0.2,
        max_extrapolation_s: float = 0.02,
        max_samples: int = 2000,
    ) -> None:
        for name, value in (
            ("max_age_s", max_age_s),
            ("max_interpolation_gap_s", max_interpolation_gap_s),
            ("max_extrapolation_s", max_extrapolation_s),
        ):
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if max_samples < 2:
            raise ValueError(f"max_samples must be >= 2, got {max_samples}")
        self.max_age_s = float(max_age_s)
        self.max_interpolation_gap_s = float(max_interpolation_gap_s)
        self.max_extrapolation_s = float(max_extrapolation_s)
        self.max_samples = int(max_samples)
        self._stamps: list[float] = []
        self._positions: list[NDArray[np.float64]] = []
        self._quats: list[NDArray[np.float64]] = []

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def newest_stamp_s(self) -> float | None:
        """Stamp of the newest sample, seconds (None when empty)."""
        return self._stamps[-1] if self._stamps else None

    @property
    def oldest_stamp_s(self) -> float | None:
        return self._stamps[0] if self._stamps else None

    def age_s(self, now_s: float) -> float | None:
        """Seconds from the newest sample to ``now_s`` (None when empty)."""
        return None if not self._stamps else float(now_s) - self._stamps[-1]

    def clear(self) -> None:
        """Forget every sample (after a backward time jump, say)."""
        self._stamps.clear()
        self._positions.clear()
        self._quats.clear()

    def add(self, stamp_s: float, position: ArrayLike, quat: ArrayLike) -> bool:
        """Store one sample: position (3,) metres, orientation quaternion (4,) x y z w.

        Returns True when stored, False when dropped (too old or a duplicate stamp).
        Raises ``OdometryError`` for a non-finite stamp or position, or a quaternion whose
        norm is not 1 within 1e-3.
        """
        stamp = float(stamp_s)
        p = np.asarray(position, dtype=np.float64).reshape(-1)
        q = np.asarray(quat, dtype=np.float64).reshape(-1)
        if not np.isfinite(stamp):
            raise OdometryError(f"odometry stamp must be finite, got {stamp_s!r}")
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise OdometryError(f"odometry position must be 3 finite values, got {p.tolist()}")
        if q.shape != (4,) or not is_unit_quaternion(q):
            raise OdometryError(
                f"odometry orientation must be a unit quaternion (x, y, z, w), got {q.tolist()}"
            )
        q = q / np.linalg.norm(q)
        if self._stamps and stamp <= self._stamps[-1]:
            if stamp < self._stamps[-1] - self.max_age_s:
                return False
            idx = bisect.bisect_left(self._stamps, stamp)
            if idx < len(self._stamps) and self._stamps[idx] == stamp:
                return False
            self._stamps.insert(idx, stamp)
            self._positions.insert(idx, p)
            self._quats.insert(idx, q)
        else:
            self._stamps.append(stamp)
            self._positions.append(p)
            self._quats.append(q)
        self._trim()
        return True

    def _trim(self) -> None:
        limit = self._stamps[-1] - self.max_age_s
        drop = bisect.bisect_left(self._stamps, limit)
        drop = max(drop, len(self._stamps) - self.max_samples)
        if drop > 0:
            del self._stamps[:drop]
            del self._positions[:drop]
            del self._quats[:drop]

    def status(self, stamp_s: float) -> OdometryStatus:
        """``"ok"``: covered; ``"wait"``: after the newest sample (newer odometry may still
        cover it); ``"stale"``: before the oldest sample or inside a gap longer than
        ``max_interpolation_gap_s`` (never covered); ``"missing"``: no odometry at all."""
        if not self._stamps:
            return "missing"
        t = float(stamp_s)
        newest = self._stamps[-1]
        if t > newest:
            return "ok" if _within(t - newest, self.max_extrapolation_s) else "wait"
        if t < self._stamps[0]:
            return "stale"
        idx = bisect.bisect_left(self._stamps, t)
        if self._stamps[idx] == t:
            return "ok"
        gap = self._stamps[idx] - self._stamps[idx - 1]
        return "ok" if _within(gap, self.max_interpolation_gap_s) else "stale"

    def gap_s(self, stamp_s: float) -> float | None:
        """Spacing of the two samples around ``stamp_s`` (None outside the buffer): what a
        ``"stale"`` stamp inside the buffer fell into."""
        t = float(stamp_s)
        if len(self._stamps) < 2 or not self._stamps[0] < t < self._stamps[-1]:
            return None
        idx = bisect.bisect_left(self._stamps, t)
        return self._stamps[idx] - self._stamps[idx - 1]

    def pose_at(self, stamp_s: float) -> NDArray[np.float64] | None:
        """``T_odom_base`` (4, 4) at ``stamp_s``, or None when the stamp is not covered.

        Between samples: position linear, orientation slerp. Up to ``max_extrapolation_s``
        after the newest sample: the last two samples' motion continued (when they are no
        further apart than the gap limit; else the newest pose held).
        """
        if self.status(stamp_s) != "ok":
            return None
        t = float(stamp_s)
        stamps = self._stamps
        newest = stamps[-1]
        if t >= newest:
            if t == newest or len(stamps) < 2:
                return pose_to_transform(self._positions[-1], self._quats[-1])
            i0, i1 = len(stamps) - 2, len(stamps) - 1
            if not _within(stamps[i1] - stamps[i0], self.max_interpolation_gap_s):
                return pose_to_transform(self._positions[-1], self._quats[-1])
        else:
            i1 = bisect.bisect_left(stamps, t)
            if stamps[i1] == t:
                return pose_to_transform(self._positions[i1], self._quats[i1])
            i0 = i1 - 1
        u = (t - stamps[i0]) / (stamps[i1] - stamps[i0])
        p = self._positions[i0] + u * (self._positions[i1] - self._positions[i0])
        q = slerp(self._quats[i0], self._quats[i1], u)
        return pose_to_transform(p, q)
