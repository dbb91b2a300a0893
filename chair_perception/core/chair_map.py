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
- occluded, the score stays too: when the registered voxels of this frame are given, a track
  whose seat centre has (almost) no occupied voxels around it while the ray from the camera
  to it passes through occupied space well before it is hidden (behind a table, a person),
  not gone — its place is not observable, so its absence is no evidence;
- the track is forgotten when its score falls below ``forget_below``.

A track is reported (confirmed) once it has been verified ``min_hits`` times, or at once when
one verification is as strong as ``confirm_vote_score`` (many parts in the model's relation
are rarely a coincidence; a weak hypothesis must repeat before a robot acts on it). With
``confirm_range_m``, a verification farther from the camera counts less towards ``min_hits``
((confirm_range_m / range)^2 of one): far away the voxels are sparse and noisy, and a stool's
or a table's legs and frame pass for a chair there more often than near. With
``rival_part_types``, one back belongs to one chair: of two reported tracks whose latest parts
share one (a back taken for a chair on either side of it), only the one verified more often
is reported; the other keeps its evidence. With ``rival_front_distance_m``, the same for two
reported tracks one in front of the other, closer than that: two chairs cannot stand so
close along their seats' depth (side by side they can), but a chair's front legs and arm
seen again as another chair's rear legs and back make such a double. With
``rival_hidden_until_verified``, an outranked track stays unreported until it is verified
again, even after its rival has moved a few centimetres off or gone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from chair_perception.core.config import param, validate
from chair_perception.core.geometry import (
    OccupiedCells,
    camera_mount_transform,
    invert_transform,
)
from chair_perception.core.parts import PartEstimates
from chair_perception.core.verification import Chair, ChairPart, StructureVerifier
from chair_perception.errors import ConfigError


@dataclass(frozen=True)
class ChairMapConfig:
    """Parameters of the chair map (part of the ``structure_verifier`` node)."""

    association_distance_m: float = param(
        0.35, "a verified chair feeds the track whose seat centre is within this distance (m)",
        low=0.01, high=5.0,
    )
    association_max_turn_rad: float = param(
        0.0, "a verified chair does not feed a track whose heading differs from its own by "
        "more than this (rad): a chair does not turn round between two frames; the "
        "same parts with the back on the other side (a table's edge taken for a back) are "
        "another hypothesis, a new track that merging (merge_distance_m) folds in by its few "
        "verifications, not by position_smoothing; 0 = off", low=0.0, high=math.pi,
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
    confirm_range_m: float = param(
        0.0, "a verification whose seat centre is farther than this from the camera "
        "(horizontally) counts (confirm_range_m / range)^2 of one towards min_hits: far, the "
        "voxels are sparse and noisy, and a stool's or a table's legs and frame pass for a "
        "chair more often; without a robot pose every verification counts one "
        "(0 = every verification counts one)", low=0.0, high=100.0,
    )
    confirm_vote_score: float = param(
        5.0, "... or once a single verification reaches this vote score (0 = only min_hits)",
        low=0.0, high=1000.0,
    )
    rival_part_types: tuple[str, ...] = param(
        ("",), "part types that belong to one chair only: of two reported tracks whose latest "
        "parts hold one of these types within rival_part_distance_m of each other (one back "
        "taken once for a chair and once for the same back's other side), only the one "
        "verified more often is reported; the other keeps its evidence and is reported again "
        "when it is verified more often or the rival is forgotten; [''] = off",
    )
    rival_part_distance_m: float = param(
        0.08, "parts of rival_part_types closer than this (m) are one part", low=0.0, high=1.0,
    )
    rival_front_distance_m: float = param(
        0.0, "two reported tracks whose seat centres are closer than this (m) and one in "
        "front of the other (the offset nearer the heading axis of either than its "
        "sideways axis) are rivals as two sharing a part: one chair seen twice, not two "
        "chairs (0 = off)", low=0.0, high=2.0,
    )
    rival_hidden_until_verified: bool = param(
        False, "a track outranked by a rival stays unreported until it is verified again, "
        "even once the rival has moved or gone: its evidence was the rival's, seen twice"
    )
    occlusion_check: bool = param(
        True, "with the frame's voxels, a track whose place is hidden does not lose evidence"
    )
    occlusion_radius_m: float = param(
        0.3, "horizontal radius around the seat centre that must be (nearly) empty of voxels "
        "for the chair to count as hidden (m)", low=0.01, high=2.0,
    )
    occlusion_max_voxels: int = param(
        2, "at most this many voxels near the seat centre (above the floor band) for a hidden "
        "chair", low=0, high=100000,
    )
    occlusion_floor_m: float = param(
        0.06, "voxels below this height are floor and do not count near the seat (m)",
        low=0.0, high=1.0,
    )
    occlusion_clearance_m: float = param(
        0.4, "the blocking voxels must be this much nearer to the camera than the seat "
        "centre (m)", low=0.0, high=5.0,
    )
    occlusion_cell_m: float = param(
        0.05, "cell of the occupancy lookup along the ray (m)", low=0.005, high=0.5
    )
    occlusion_min_cells: int = param(
        2, "occupied cells on the ray needed for it to count as blocked", low=1, high=1000
    )
    occlusion_voxel_height_m: float = param(
        0.0, "height of a voxel of /voxels (the preprocessor's voxel_size_m z): each voxel "
        "fills the cells over its height, so that a wall of voxels taller than the cells has "
        "no gaps between its rows for a ray to pass (m); 0 = the centres' cells only",
        low=0.0, high=1.0,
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
        # A ROS parameter file cannot hold an empty array: [""] stands for "none".
        object.__setattr__(self, "rival_part_types",
                           tuple(t for t in self.rival_part_types if t))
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
    confirmations: float = 1.0
    first_stamp_s: float = 0.0
    last_seen_s: float = 0.0
    in_view: bool = True
    verified_now: bool = True
    occluded: bool = False
    max_vote_score: float = 0.0
    _yaw_vec: NDArray[np.float64] = field(default_factory=lambda: np.zeros(2))

    def blend(self, position_m: NDArray[np.float64], position_weight: float,
              yaw_vec: NDArray[np.float64], yaw_weight: float) -> None:
        """Move the seat centre towards ``position_m`` and the heading's unit-vector sum
        towards ``yaw_vec`` by the given weights (1 = take the new one)."""
        a, b = position_weight, yaw_weight
        self.position_m = (1.0 - a) * self.position_m + a * position_m
        self._yaw_vec = (1.0 - b) * self._yaw_vec + b * yaw_vec
        if float(np.hypot(*self._yaw_vec)) > 1e-9:
            self.yaw_rad = math.atan2(float(self._yaw_vec[1]), float(self._yaw_vec[0]))


def one_in_front(a: ChairTrack | Chair, b: ChairTrack | Chair, distance_m: float) -> bool:
    """Whether the seat centres of ``a`` and ``b`` are closer than ``distance_m``
    horizontally with one in front of the other: the offset between them nearer the
    heading axis (forwards or backwards) of either than its sideways axis. Chairs side by
    side can stand that close; one in front of the other cannot (False for 0)."""
    if distance_m <= 0.0:
        return False
    d = np.asarray(a.position_m, dtype=np.float64)[:2] - np.asarray(b.position_m,
                                                                      dtype=np.float64)[:2]
    if float(np.hypot(d[0], d[1])) >= distance_m:
        return False
    for yaw in (a.yaw_rad, b.yaw_rad):
        c, s = math.cos(yaw), math.sin(yaw)
        if abs(d[0] * c + d[1] * s) >= abs(-d[0] * s + d[1] * c):
            return True
    return False


def hidden_from_camera(
    points_odom: NDArray[np.float64],
    camera_xyz: NDArray[np.float64],
    occupied_m: NDArray[np.float64],
    *,
    radius_m: float = 0.3,
    max_voxels: int = 2,
    floor_m: float = 0.06,
    clearance_m: float = 0.4,
    cell_m: float = 0.05,
    min_cells: int = 2,
    voxel_height_m: float = 0.0,
) -> NDArray[np.bool_]:
    """Which seat centres (N, 3) (odom) are hidden from a camera at ``camera_xyz`` (3,) given
    the occupied voxel centres ``occupied_m`` (V, 3) of the frame (odom, metres).

    A point is hidden when (a) at most ``max_voxels`` voxels above ``floor_m`` lie within
    ``radius_m`` of it horizontally and below 1.5 m — nothing of the chair is seen — and
    (b) the segment from the camera to it, up to ``clearance_m`` before it, passes through at
    least ``min_cells`` distinct occupied cells of a ``cell_m`` lattice (the cells the voxels
    fill, each ``voxel_height_m`` tall about its centre). Returns (N,) bool.
    """
    pts = np.asarray(points_odom, dtype=np.float64).reshape(-1, 3)
    occ = np.asarray(occupied_m, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(pts), dtype=bool)
    if len(pts) == 0 or len(occ) == 0:
        return out
    cam = np.asarray(camera_xyz, dtype=np.float64).reshape(3)
    cells = OccupiedCells(occ, cell_m, voxel_height_m)
    above = occ[(occ[:, 2] >= floor_m) & (occ[:, 2] <= 1.5)]
    unseen = np.array([int(np.count_nonzero(
        np.hypot(above[:, 0] - p[0], above[:, 1] - p[1]) <= radius_m)) <= max_voxels
        for p in pts], dtype=bool)
    if unseen.any():
        out[unseen] = cells.crossed_many(cam, pts[unseen], clearance_m) >= min_cells
    return out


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
        self._shown_ids: set[int] = set()  # the tracks reported after the last update
        # Outranked tracks (rival_hidden_until_verified): id -> its hits when outranked.
        self._beaten: dict[int, int] = {}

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
        self._shown_ids = set()
        self._beaten = {}

    def camera_position(self, T_odom_base: NDArray[np.float64] | None
                        ) -> NDArray[np.float64] | None:
        """The camera's position (3,) in odom for the robot pose ``T_odom_base`` (4, 4) and
        the configured mount; None without a pose."""
        if T_odom_base is None:
            return None
        return self._camera_pose(T_odom_base)[:3, 3].copy()

    def _camera_pose(self, T_odom_base: NDArray[np.float64]) -> NDArray[np.float64]:
        """T_odom_camera (4, 4): the robot pose and the configured mount."""
        return np.asarray(T_odom_base, dtype=np.float64) @ self._config.T_base_optical

    def update_from_base(
        self, chairs: Sequence[Chair], stamp_s: float, T_odom_base: NDArray[np.float64] | None,
        occupied_m: NDArray[np.float64] | None = None,
    ) -> list[Chair]:
        """:meth:`update` with the camera pose from the robot pose and the configured mount
        and field of view (``T_odom_base`` (4, 4) at ``stamp_s``, or None); ``occupied_m``
        (V, 3) the frame's voxel centres in odom for the occlusion test, or None."""
        if T_odom_base is None:
            return self.update(chairs, stamp_s)
        return self.update(chairs, stamp_s, self._camera_pose(T_odom_base),
                           self._config.camera_fov, occupied_m)

    def update(
        self,
        chairs: Sequence[Chair],
        stamp_s: float,
        T_odom_camera: NDArray[np.float64] | None = None,
        camera_fov: tuple[float, float, float] | None = None,
        occupied_m: NDArray[np.float64] | None = None,
    ) -> list[Chair]:
        """Feed the chairs verified at ``stamp_s`` (odom); return all known chairs.

        ``T_odom_camera`` (4, 4) is the camera (optical frame) pose at ``stamp_s`` and
        ``camera_fov`` = (horizontal fov rad, vertical fov rad, max range m; e.g.
        ``config.camera_fov``); without them no track counts as in view (nothing decays).
        Returned chairs carry ``track_id``, ``in_view`` (seat centre in the field of view
        now) and the track's evidence as ``score``; sorted by track id. ``occupied_m``
        (V, 3): the voxel centres registered for this frame (odom); with them (and
        ``occlusion_check``) tracks in view whose place is hidden do not decay.
        """
        cfg = self._config
        dt = 0.0
        if self._last_stamp_s is not None:
            dt = min(max(0.0, stamp_s - self._last_stamp_s), cfg.max_dt_s)
        self._last_stamp_s = stamp_s

        for tr in self._tracks:
            tr.verified_now = False
        self._associate(list(chairs), stamp_s, None if T_odom_camera is None
                        else np.asarray(T_odom_camera, dtype=np.float64)[:3, 3])

        if T_odom_camera is not None and camera_fov is not None and self._tracks:
            pos = np.stack([t.position_m for t in self._tracks])
            view = in_field_of_view(
                pos, np.asarray(T_odom_camera, dtype=np.float64), camera_fov,
                min_range_m=cfg.view_min_range_m, margin_rad=cfg.view_margin_rad,
            )
        else:
            view = np.zeros(len(self._tracks), dtype=bool)
        hidden = np.zeros(len(self._tracks), dtype=bool)
        missed = view & ~np.array([t.verified_now for t in self._tracks], dtype=bool)
        if (cfg.occlusion_check and occupied_m is not None and T_odom_camera is not None
                and missed.any()):
            idx = np.flatnonzero(missed)
            hidden[idx] = hidden_from_camera(
                np.stack([self._tracks[int(i)].position_m for i in idx]),
                np.asarray(T_odom_camera, dtype=np.float64)[:3, 3],
                np.asarray(occupied_m, dtype=np.float64),
                radius_m=cfg.occlusion_radius_m, max_voxels=cfg.occlusion_max_voxels,
                floor_m=cfg.occlusion_floor_m, clearance_m=cfg.occlusion_clearance_m,
                cell_m=cfg.occlusion_cell_m, min_cells=cfg.occlusion_min_cells,
                voxel_height_m=cfg.occlusion_voxel_height_m,
            )
        for tr, v, h in zip(self._tracks, view, hidden, strict=True):
            tr.in_view = bool(v) or tr.verified_now
            tr.occluded = bool(h)
            if bool(v) and not tr.verified_now and not bool(h):
                tr.score -= cfg.miss_rate_per_s * dt
        self._tracks = [t for t in self._tracks if t.score >= cfg.forget_below]
        self._merge()
        if cfg.rival_hidden_until_verified:
            hits = {t.track_id: t.hits for t in self._tracks}
            self._beaten = {i: h for i, h in self._beaten.items() if hits.get(i) == h}
            shown = [t for t in self._tracks
                     if self._confirmed(t) and self._beaten.get(t.track_id) != t.hits]
            for i in self._outranked(shown):
                self._beaten[i] = hits[i]
        out = self.chairs()
        self._shown_ids = {c.track_id for c in out}
        return out

    def chairs(self) -> list[Chair]:
        """The reported tracks as chairs (``score`` = the track's evidence)."""
        reported = [t for t in self._tracks if self._confirmed(t)]
        if self._config.rival_hidden_until_verified:  # beaten, not verified since
            reported = [t for t in reported if self._beaten.get(t.track_id) != t.hits]
        outranked = self._outranked(reported)
        return [
            Chair(
                position_m=t.position_m.copy(),
                yaw_rad=t.yaw_rad,
                score=float(t.score),
                parts=t.parts,
                track_id=t.track_id,
                in_view=t.in_view,
            )
            for t in sorted(reported, key=lambda t: t.track_id)
            if t.track_id not in outranked
        ]

    def _outranked(self, tracks: Sequence[ChairTrack]) -> set[int]:
        """Ids of the tracks that have a stronger reported rival: one sharing a part of
        ``rival_part_types`` (centres within ``rival_part_distance_m``), or one in front or
        behind within ``rival_front_distance_m`` (:func:`one_in_front`). Stronger: verified
        more often, then the one reported until now (a rival must be verified more often to
        take its place, or two rivals verified in turn would swap every frame), then one of
        more evidence, then the older."""
        cfg = self._config
        if (not cfg.rival_part_types and cfg.rival_front_distance_m <= 0.0) or len(tracks) < 2:
            return set()
        order = sorted(tracks, key=lambda t: (-t.hits, t.track_id not in self._shown_ids,
                                              -t.score, t.track_id))
        own = [np.array([p.center_m for p in t.parts if p.part_type in cfg.rival_part_types],
                        dtype=np.float64).reshape(-1, 3) for t in order]

        def rivals(i: int, k: int) -> bool:
            if len(own[i]) and len(own[k]) and float(np.min(np.linalg.norm(
                    own[i][:, None, :] - own[k][None, :, :], axis=2))) < cfg.rival_part_distance_m:
                return True
            return one_in_front(order[i], order[k], cfg.rival_front_distance_m)

        kept: list[int] = []
        out: set[int] = set()
        for i, t in enumerate(order):
            if any(rivals(i, k) for k in kept):
                out.add(t.track_id)
            else:
                kept.append(i)
        return out

    def _confirmed(self, t: ChairTrack) -> bool:
        cfg = self._config
        return t.confirmations >= cfg.min_hits - 1e-9 or (
            cfg.confirm_vote_score > 0.0 and t.max_vote_score >= cfg.confirm_vote_score
        )

    # ------------------------------------------------------------------ internals

    def _confirmation(self, ch: Chair, camera_xyz: NDArray[np.float64] | None) -> float:
        """What one verification of ``ch`` counts towards ``min_hits`` (see
        ``confirm_range_m``)."""
        r0 = self._config.confirm_range_m
        if r0 <= 0.0 or camera_xyz is None:
            return 1.0
        r = float(np.linalg.norm(np.asarray(ch.position_m, dtype=np.float64)[:2]
                                 - camera_xyz[:2]))
        return 1.0 if r <= r0 else (r0 / r) ** 2

    def _associate(self, chairs: list[Chair], stamp_s: float,
                   camera_xyz: NDArray[np.float64] | None = None) -> None:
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
            if cfg.association_max_turn_rad > 0.0:
                turn = np.abs(np.angle(np.exp(1j * (
                    np.array([c.yaw_rad for c in chairs], dtype=np.float64)[:, None]
                    - np.array([t.yaw_rad for t in self._tracks])[None, :]))))
                cost = np.where(turn > cfg.association_max_turn_rad, big, cost)
            rows, cols = linear_sum_assignment(cost)
            for r, c in zip(rows, cols, strict=True):
                if cost[r, c] >= big:
                    continue
                self._hit(self._tracks[int(c)], chairs[int(r)], stamp_s,
                          self._confirmation(chairs[int(r)], camera_xyz))
                unmatched.discard(int(r))
        for r in sorted(unmatched):
            ch = chairs[r]
            tr = ChairTrack(
                track_id=self._next_id,
                position_m=np.asarray(ch.position_m, dtype=np.float64).copy(),
                yaw_rad=float(ch.yaw_rad),
                score=cfg.initial_score,
                vote_score=float(ch.score),
                max_vote_score=float(ch.score),
                parts=ch.parts,
                hits=1,
                confirmations=self._confirmation(ch, camera_xyz),
                first_stamp_s=stamp_s,
                last_seen_s=stamp_s,
                verified_now=True,
                _yaw_vec=np.array([math.cos(ch.yaw_rad), math.sin(ch.yaw_rad)]),
            )
            self._next_id += 1
            self._tracks.append(tr)

    def _hit(self, tr: ChairTrack, ch: Chair, stamp_s: float, confirmation: float = 1.0
             ) -> None:
        cfg = self._config
        tr.blend(np.asarray(ch.position_m, np.float64), cfg.position_smoothing,
                 np.array([math.cos(ch.yaw_rad), math.sin(ch.yaw_rad)]), cfg.yaw_smoothing)
        tr.score = min(cfg.max_score, tr.score + cfg.hit_gain)
        tr.vote_score = float(ch.score)
        tr.max_vote_score = max(tr.max_vote_score, float(ch.score))
        tr.parts = ch.parts
        tr.hits += 1
        tr.confirmations += confirmation
        tr.last_seen_s = stamp_s
        tr.verified_now = True

    def _merge(self) -> None:
        """Tracks closer than ``merge_distance_m`` become one: the one verified more often
        keeps its id, the place and heading become the hits-weighted mean of both."""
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
                # One chair seen twice: the place and heading of both, weighted by how often
                # each was verified (the stronger alone would keep a first misplaced
                # verification forever, every later one within the merge distance folding
                # into it), the latest parts.
                w = t.hits / float(twin.hits + t.hits)
                twin.blend(t.position_m, w, t._yaw_vec, w)
                if t.verified_now and not twin.verified_now:
                    twin.parts, twin.vote_score = t.parts, t.vote_score
                    twin.last_seen_s = max(twin.last_seen_s, t.last_seen_s)
                twin.hits += t.hits
                twin.confirmations += t.confirmations
                twin.max_vote_score = max(twin.max_vote_score, t.max_vote_score)
                twin.score = max(twin.score, t.score)
                twin.in_view = twin.in_view or t.in_view
                twin.verified_now = twin.verified_now or t.verified_now
        self._tracks = sorted(kept, key=lambda t: t.track_id)


def newly_reported(before: Sequence[Chair], after: Sequence[Chair]) -> list[Chair]:
    """Chairs of ``after`` whose track id is not in ``before`` (first reported now)."""
    seen = {c.track_id for c in before}
    return [replace(c) for c in after if c.track_id not in seen]


def verify_stamp(
    verifier: StructureVerifier, chair_map: ChairMap, parts: dict[str, PartEstimates],
    stamp_s: float, T_odom_base: NDArray[np.float64] | None,
    occupied_m: NDArray[np.float64] | None, *, voxels_expected: bool,
) -> tuple[list[Chair], list[Chair]]:
    """One stamp of the graph's verifier: the chairs verified from ``parts`` and the chair
    map after them. ``occupied_m`` is the stamp's voxels (or None); when none came although
    the graph has a voxel stream (``voxels_expected``) and the verifier's voxel checks are
    on, no chair is verified — those checks are what keep a table or a stool out — and the
    map only ages."""
    if occupied_m is None and voxels_expected and verifier.config.uses_voxels:
        verified: list[Chair] = []
    else:
        verified = verifier.verify(parts, occupied_m, chair_map.camera_position(T_odom_base))
    return verified, chair_map.update_from_base(verified, stamp_s, T_odom_base, occupied_m)
