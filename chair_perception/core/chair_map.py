"""The chair map: verified chairs kept in ``odom`` after they leave the field of view.

The papers verify chairs frame by frame; a robot needs to remember them. Each verified chair
starts or feeds a track (association by seat-centre distance, Hungarian assignment). A track
keeps a smoothed seat centre, a smoothed heading (weighted circular mean) and an evidence
score:

- every update in which a chair is verified at the track: ``score += hit_gain`` (capped at
  ``max_score``);
- every update in which the track's seat centre is in the camera's field of view (projected
  through ``T_odom_camera``, within range) but no chair is verified there:
  ``score -= miss_rate_per_s * dt`` (dt since the previous update, capped at ``max_dt_s``):
  absence of evidence where the camera looks contradicts the chair;
- out of view the score stays: the chair is remembered;
- the track is forgotten when its score falls below ``forget_below``.

A track is reported once it has been verified ``min_hits`` times. Occlusion is not modelled: a
chair hidden behind a table while in the field of view loses evidence as if it were gone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from chair_perception.core.config import param, validate
from chair_perception.core.geometry import camera_mount_transform, invert_transform
from chair_perception.core.verification import Chair, ChairPart
from chair_perception.errors import ConfigError


@dataclass(frozen=True)
class ChairMapConfig:
    """Parameters of the chair map (part of the ``structure_verifier`` node)."""

    association_distance_m: float = param(
        0.35, "a verified chair feeds the track whose seat centre is within this distance (m)",
        low=0.01, high=5.0,
    )
    merge_distance_m: float = param(
        0.25, "two tracks closer than this (m) are merged (one chair cannot stand in another)",
        low=0.0, high=5.0,
    )
    position_smoothing: float = param(
        0.3, "weight of a new detection in the track's seat centre (1 = latest only)",
        low=0.01, high=1.0,
    )
    yaw_smoothing: float = param(
        0.3, "weight of a new detection in the track's heading (circular mean)",
        low=0.01, high=1.0,
    )
    initial_score: float = param(1.0, "evidence of a new track", low=0.0, high=1000.0)
    hit_gain: float = param(
        1.0, "evidence added a verified detection", low=0.0, high=1000.0
    )
    max_score: float = param(10.0, "evidence cap", low=0.0, high=1000.0)
    miss_rate_per_s: float = param(
        0.5, "evidence lost a second while the track is in view and no chair is verified",
        low=0.0, high=1000.0,
    )
    max_dt_s: float = param(
        1.0, "longest time step counted for the evidence decay (s)", low=0.0, high=100.0
    )
    forget_below: float = param(
        0.0, "a track whose evidence falls below this is forgotten", low=-1000.0, high=1000.0
    )
    min_hits: int = param(
        2, "a track is reported once it has been verified this many times", low=1, high=1000
    )
    camera_mount_xyz: tuple[float, ...] = param(
        (0.0, 0.0, 1.1), "camera position in base_link, metres (in-view test)",
        low=-10.0, high=10.0, length=3,
    )
    camera_mount_rpy: tuple[float, ...] = param(
        (0.0, 0.2618, 0.0), "roll, pitch, yaw of the camera body frame in base_link, radians "
        "(pitch > 0 looks down; in-view test)", low=-3.2, high=3.2, length=3,
    )
    camera_hfov_rad: float = param(
        0.83, "horizontal field of view of the camera (rad; in-view test)", low=0.01, high=3.14
    )
    camera_vfov_rad: float = param(
        0.69, "vertical field of view of the camera (rad; in-view test)", low=0.01, high=3.14
    )
    camera_max_range_m: float = param(
        7.5, "seat centres further from the camera are not in view (m)", low=0.1, high=100.0
    )
    view_min_range_m: float = param(
        0.3, "seat centres nearer than this to the camera are not in view (m)",
        low=0.0, high=100.0,
    )
    view_margin_rad: float = param(
        0.05, "the seat centre must be this far inside the field of view to be in view (rad)",
        low=0.0, high=1.0,
    )

    def __post_init__(self) -> None:
        validate(self)
        if self.forget_below >= self.initial_score:
            raise ConfigError(
                f"parameter 'forget_below' ({self.forget_below}) must be below "
                f"'initial_score' ({self.initial_score})"
            )
        if self.max_score < self.initial_score:
            raise ConfigError("parameter 'max_score' must be at least 'initial_score'")

    @property
    def camera_fov(self) -> tuple[float, float, float]:
        """(horizontal fov rad, vertical fov rad, max range m) for the in-view test."""
        return (self.camera_hfov_rad, self.camera_vfov_rad, self.camera_max_range_m)

    @property
    def T_base_optical(self) -> NDArray[np.float64]:
        """4×4 pose of the camera optical frame in base_link (the mount)."""
        return camera_mount_transform(self.camera_mount_xyz, self.camera_mount_rpy)


@dataclass
class ChairTrack:
    """One remembered chair (odom)."""

    track_id: int
    position_m: NDArray[np.float64]
    yaw_rad: float
    score: float
    vote_score: float
    parts: tuple[ChairPart, ...]
    hits: int = 1
    first_stamp_s: float = 0.0
    last_seen_s: float = 0.0
    in_view: bool = True
    verified_now: bool = True
    _yaw_vec: NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))


def in_field_of_view(
    points_odom: NDArray[np.float64],
    T_odom_camera: NDArray[np.float64],
    camera_fov: tuple[float, float, float],
    *,
    min_range_m: float = 0.0,
    margin_rad: float = 0.0,
) -> NDArray[np.bool_]:
    """Which points (N, 3) in odom project into the camera (optical frame: z forward, x right,
    y down) of pose ``T_odom_camera`` (4, 4): in front, within ``[min_range_m, max_range]``
    (distance along the ray) and inside the field of view ``camera_fov = (hfov_rad, vfov_rad,
    max_range_m)`` shrunk by ``margin_rad`` on every side. Returns (N,) bool."""
    hfov, vfov, max_range = (float(v) for v in camera_fov)
    p = np.asarray(points_odom, dtype=np.float64).reshape(-1, 3)
    t = invert_transform(T_odom_camera)
    q = p @ t[:3, :3].T + t[:3, 3]
    rng = np.linalg.norm(q, axis=1)
    z = q[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        ax = np.abs(np.arctan2(q[:, 0], z))
        ay = np.abs(np.arctan2(q[:, 1], z))
    return np.asarray(
        (z > 0.0)
        & (rng >= min_range_m)
        & (rng <= max_range)
        & (ax <= 0.5 * hfov - margin_rad)
        & (ay <= 0.5 * vfov - margin_rad)
    )


class ChairMap:
    """Tracks of verified chairs in odom; see the module docstring for the rules."""

    def __init__(self, config: ChairMapConfig | None = None) -> None:
        self._config = config or ChairMapConfig()
        self._tracks: list[ChairTrack] = []
        self._next_id = 1
        self._last_stamp_s: float | None = None

    @property
    def config(self) -> ChairMapConfig:
        return self._config

    def set_config(self, config: ChairMapConfig) -> None:
        self._config = config

    @property
    def tracks(self) -> tuple[ChairTrack, ...]:
        return tuple(self._tracks)

    def reset(self) -> None:
        """Forget everything (time went backwards, a new recording)."""
        self._tracks = []
        self._next_id = 1
        self._last_stamp_s = None

    def update_from_base(
        self, chairs: Sequence[Chair], stamp_s: float, T_odom_base: NDArray[np.float64] | None
    ) -> list[Chair]:
        """:meth:`update` with the camera pose from the robot pose and the configured mount
        and field of view (``T_odom_base`` (4, 4) at ``stamp_s``, or None)."""
        if T_odom_base is None:
            return self.update(chairs, stamp_s)
        t_cam = np.asarray(T_odom_base, dtype=np.float64) @ self._config.T_base_optical
        return self.update(chairs, stamp_s, t_cam, self._config.camera_fov)

    def update(
        self,
        chairs: Sequence[Chair],
        stamp_s: float,
        T_odom_camera: NDArray[np.float64] | None = None,
        camera_fov: tuple[float, float, float] | None = None,
    ) -> list[Chair]:
        """Feed the chairs verified at ``stamp_s`` (odom); return all known chairs.

        ``T_odom_camera`` (4, 4) is the camera (optical frame) pose at ``stamp_s`` and
        ``camera_fov`` = (horizontal fov rad, vertical fov rad, max range m; e.g.
        ``config.camera_fov``); without them no track counts as in view (nothing decays).
        Returned chairs carry ``track_id``, ``in_view`` (seat centre in the field of view
        now) and the track's evidence as ``score``; sorted by track id.
        """
        cfg = self._config
        dt = 0.0
        if self._last_stamp_s is not None:
            dt = min(max(0.0, stamp_s - self._last_stamp_s), cfg.max_dt_s)
        self._last_stamp_s = stamp_s

        for tr in self._tracks:
            tr.verified_now = False
        self._associate(list(chairs), stamp_s)

        if T_odom_camera is not None and camera_fov is not None and self._tracks:
            pos = np.stack([t.position_m for t in self._tracks])
            view = in_field_of_view(
                pos, np.asarray(T_odom_camera, dtype=np.float64), camera_fov,
                min_range_m=cfg.view_min_range_m, margin_rad=cfg.view_margin_rad,
            )
        else:
            view = np.zeros(len(self._tracks), dtype=bool)
        for tr, v in zip(self._tracks, view, strict=True):
            tr.in_view = bool(v) or tr.verified_now
            if bool(v) and not tr.verified_now:
                tr.score -= cfg.miss_rate_per_s * dt
        self._tracks = [t for t in self._tracks if t.score >= cfg.forget_below]
        self._merge()
        return self.chairs()

    def chairs(self) -> list[Chair]:
        """The reported tracks as chairs (``score`` = the track's evidence)."""
        return [
            Chair(
                position_m=t.position_m.copy(),
                yaw_rad=t.yaw_rad,
                score=float(t.score),
                parts=t.parts,
                track_id=t.track_id,
                in_view=t.in_view,
            )
            for t in sorted(self._tracks, key=lambda t: t.track_id)
            if t.hits >= self._config.min_hits
        ]

    # ------------------------------------------------------------------ internals

    def _associate(self, chairs: list[Chair], stamp_s: float) -> None:
        cfg = self._config
        if not chairs:
            return
        unmatched = set(range(len(chairs)))
        if self._tracks:
            det = np.stack([np.asarray(c.position_m, dtype=np.float64) for c in chairs])
            trk = np.stack([t.position_m for t in self._tracks])
            dist = np.linalg.norm(det[:, None, :] - trk[None, :, :], axis=2)
            big = 1e6
            cost = np.where(dist <= cfg.association_distance_m, dist, big)
            rows, cols = linear_sum_assignment(cost)
            for r, c in zip(rows, cols, strict=True):
                if cost[r, c] >= big:
                    continue
                self._hit(self._tracks[int(c)], chairs[int(r)], stamp_s)
                unmatched.discard(int(r))
        for r in sorted(unmatched):
            ch = chairs[r]
            tr = ChairTrack(
                track_id=self._next_id,
                position_m=np.asarray(ch.position_m, dtype=np.float64).copy(),
                yaw_rad=float(ch.yaw_rad),
                score=cfg.initial_score,
                vote_score=float(ch.score),
                parts=ch.parts,
                hits=1,
                first_stamp_s=stamp_s,
                last_seen_s=stamp_s,
                verified_now=True,
                _yaw_vec=np.array([math.cos(ch.yaw_rad), math.sin(ch.yaw_rad)]),
            )
            self._next_id += 1
            self._tracks.append(tr)

    def _hit(self, tr: ChairTrack, ch: Chair, stamp_s: float) -> None:
        cfg = self._config
        a = cfg.position_smoothing
        tr.position_m = (1.0 - a) * tr.position_m + a * np.asarray(ch.position_m, np.float64)
        b = cfg.yaw_smoothing
        tr._yaw_vec = (1.0 - b) * tr._yaw_vec + b * np.array(
            [math.cos(ch.yaw_rad), math.sin(ch.yaw_rad)]
        )
        if float(np.hypot(*tr._yaw_vec)) > 1e-9:
            tr.yaw_rad = math.atan2(float(tr._yaw_vec[1]), float(tr._yaw_vec[0]))
        tr.score = min(cfg.max_score, tr.score + cfg.hit_gain)
        tr.vote_score = float(ch.score)
        tr.parts = ch.parts
        tr.hits += 1
        tr.last_seen_s = stamp_s
        tr.verified_now = True

    def _merge(self) -> None:
        """Tracks that drifted onto the same chair become one (the stronger keeps its id)."""
        d_max = self._config.merge_distance_m
        if d_max <= 0.0 or len(self._tracks) < 2:
            return
        order = sorted(self._tracks, key=lambda t: (-t.hits, -t.score, t.track_id))
        kept: list[ChairTrack] = []
        for t in order:
            twin = next(
                (k for k in kept if np.linalg.norm(k.position_m - t.position_m) < d_max), None
            )
            if twin is None:
                kept.append(t)
            else:
                twin.hits += t.hits
                twin.score = max(twin.score, t.score)
                twin.in_view = twin.in_view or t.in_view
                twin.verified_now = twin.verified_now or t.verified_now
        self._tracks = sorted(kept, key=lambda t: t.track_id)


def newly_reported(before: Sequence[Chair], after: Sequence[Chair]) -> list[Chair]:
    """Chairs of ``after`` whose track id is not in ``before`` (first reported now)."""
    seen = {c.track_id for c in before}
    return [replace(c) for c in after if c.track_id not in seen]
