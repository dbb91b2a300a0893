"""A differential-drive robot that approaches furniture at walking pace, and its odometry.

The path: from the scene's start pose the robot drives towards the furniture, stops short of
it (``approach_distance_m`` from the nearest footprint), turns to one side and passes along
the furniture at about the same distance, then stops. The waypoints are followed by a
unicycle controller (speed and yaw-rate limits, acceleration ramps), so the path is smooth;
the robot never comes closer than ``stop_distance_m`` to a footprint (it slows and turns).

Odometry drifts like wheel odometry: the commanded velocities (v, ω) of the true motion are
measured with a per-run scale error on each, white noise, and a random-walk bias on ω
(``gyro``/wheel-base error), and integrated from the identity pose at t = 0. The true pose is
``T_world_base``; the odometry pose ``T_odom_base`` with ``odom`` equal to ``world`` moved to
the start pose only at t = 0.

Frames: ``world`` (floor z = 0), ``base_link`` (x forward, z up), 2D poses (x, y, yaw).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from chair_perception.core.config import param, validate
from chair_perception.core.scenes import Footprint, Scene


@dataclass(frozen=True)
class RobotConfig:
    """Path and odometry parameters of the simulated robot."""

    speed_mps: float = param(0.4, "cruise speed, m/s", low=0.01, high=3.0)
    max_yaw_rate_rps: float = param(0.5, "yaw rate limit, rad/s", low=0.01, high=5.0)
    accel_mps2: float = param(0.5, "acceleration and braking, m/s^2", low=0.01, high=10.0)
    approach_distance_m: float = param(
        1.0, "distance to the nearest furniture where the approach ends, metres",
        low=0.3, high=5.0,
    )
    pass_distance_m: float = param(
        1.6, "lateral travel of the pass after the approach, metres", low=0.0, high=10.0
    )
    stop_distance_m: float = param(0.45, "never closer to a footprint than this, metres",
                                   low=0.1, high=5.0)
    dt_s: float = param(0.01, "integration step, seconds", low=0.001, high=0.1)
    odom_speed_scale_std: float = param(0.02, "1σ of the wheel speed scale error",
                                        low=0.0, high=0.5)
    odom_yaw_scale_std: float = param(0.01, "1σ of the yaw rate scale error",
                                      low=0.0, high=0.5)
    odom_speed_noise_std: float = param(0.01, "white noise on the measured speed, m/s",
                                        low=0.0, high=1.0)
    odom_yaw_noise_std: float = param(0.01, "white noise on the measured yaw rate, rad/s",
                                      low=0.0, high=1.0)
    odom_yaw_bias_walk: float = param(
        0.001, "random walk of the yaw rate bias, rad/s per sqrt(s)", low=0.0, high=1.0
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Sampled true motion and odometry, every ``dt_s`` from t = 0 to ``duration_s``.

    ``true_xyyaw`` (N, 3) world poses of base_link, ``odom_xyyaw`` (N, 3) odometry poses in
    odom, ``velocity`` (N, 2) true (v m/s, ω rad/s), ``times_s`` (N,).
    """

    times_s: NDArray[np.float64]
    true_xyyaw: NDArray[np.float64]
    odom_xyyaw: NDArray[np.float64]
    velocity: NDArray[np.float64]
    waypoints: NDArray[np.float64]

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    def _interp(self, poses: NDArray[np.float64], t: float) -> NDArray[np.float64]:
        ts = self.times_s
        t = min(max(t, 0.0), float(ts[-1]))
        i = min(int(np.searchsorted(ts, t, side="right")) - 1, len(ts) - 2)
        i = max(i, 0)
        w = (t - ts[i]) / (ts[i + 1] - ts[i]) if ts[i + 1] > ts[i] else 0.0
        a, b = poses[i], poses[i + 1]
        dyaw = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
        yaw = a[2] + w * dyaw
        return np.array([a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]),
                         math.atan2(math.sin(yaw), math.cos(yaw))])

    def true_pose(self, t: float) -> NDArray[np.float64]:
        """(x, y, yaw) of base_link in world at time ``t`` (clamped to the run)."""
        return self._interp(self.true_xyyaw, t)

    def odom_pose(self, t: float) -> NDArray[np.float64]:
        """(x, y, yaw) of base_link in odom at time ``t``."""
        return self._interp(self.odom_xyyaw, t)

    def velocity_at(self, t: float) -> NDArray[np.float64]:
        """True (v, ω) at time ``t`` (the sample before ``t``)."""
        i = int(np.clip(np.searchsorted(self.times_s, t, side="right") - 1, 0,
                        len(self.times_s) - 1))
        return self.velocity[i].copy()


def pose_matrix(xyyaw: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
    """4×4 transform of a planar pose (x, y, yaw)."""
    x, y, yaw = (float(v) for v in xyyaw)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]])


class _Obstacles:
    """Footprints as arrays, for a fast distance from one point to the nearest of them."""

    def __init__(self, footprints: Sequence[Footprint]) -> None:
        self.n = len(footprints)
        self.center = np.array([fp.center_xy for fp in footprints]).reshape(-1, 2)
        self.half = np.array([fp.half_xy for fp in footprints]).reshape(-1, 2)
        yaw = np.array([fp.yaw_rad for fp in footprints])
        self.c, self.s = np.cos(yaw), np.sin(yaw)

    def clearance(self, p: NDArray[np.float64]) -> float:
        """Distance (m) from point ``p`` (2,) to the nearest footprint (inf when none)."""
        if self.n == 0:
            return math.inf
        dx, dy = p[0] - self.center[:, 0], p[1] - self.center[:, 1]
        lx = np.abs(self.c * dx + self.s * dy) - self.half[:, 0]
        ly = np.abs(-self.s * dx + self.c * dy) - self.half[:, 1]
        return float(np.min(np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))))


def _clearance(footprints: Sequence[Footprint], p: NDArray[np.float64]) -> float:
    return _Obstacles(footprints).clearance(p)


def _in_room(scene: Scene, p: NDArray[np.float64], margin_m: float) -> bool:
    c, h = np.asarray(scene.room_center_xy), np.asarray(scene.room_half_m)
    return bool(np.all(np.abs(p - c) <= h - margin_m))


def plan_waypoints(scene: Scene, config: RobotConfig, rng: np.random.Generator,
                   ) -> NDArray[np.float64]:
    """Waypoints (K, 2): the start, a bend of the approach (an S-curve, so the view angle
    changes), the end of the approach ``approach_distance_m`` (±) from the nearest footprint
    on the way to the furniture, and a pass that bends 30–50° to a random side for
    ``pass_distance_m``. Waypoints stay inside the room and clear of every footprint; a pass
    that does not fit on either side is left out."""
    start = np.array(scene.start_pose[:2])
    focus = np.array(scene.focus_xy)
    obstacles = _Obstacles(scene.footprints)
    keep_off = config.stop_distance_m + 0.15
    heading = focus - start
    dist = float(np.linalg.norm(heading))
    if dist < 1e-6:
        heading = np.array([math.cos(scene.start_pose[2]), math.sin(scene.start_pose[2])])
        dist = 1.0
    heading /= np.linalg.norm(heading)
    normal = np.array([-heading[1], heading[0]])
    # Walk along the line to the focus until the nearest footprint is the approach distance.
    approach = start.copy()
    target = max(config.approach_distance_m + float(rng.uniform(-0.15, 0.25)), keep_off)
    for s in np.arange(0.0, dist, 0.05):
        p = start + s * heading
        if obstacles.clearance(p) < target:
            break
        approach = p
    points = [start]
    bend = 0.5 * (start + approach) + float(rng.uniform(-0.5, 0.5)) * normal
    if (np.linalg.norm(approach - start) > 1.5 and obstacles.clearance(bend) > keep_off
            and _in_room(scene, bend, 0.4)):
        points.append(bend)
    points.append(approach)
    if config.pass_distance_m > 0:
        first = 1.0 if rng.random() < 0.5 else -1.0
        angle = math.radians(float(rng.uniform(30.0, 50.0)))
        candidates = [(side, length) for length in (1.0, 0.6) for side in (first, -first)]
        for side, length in candidates:
            a = side * angle
            d = np.array([math.cos(a) * heading[0] - math.sin(a) * heading[1],
                          math.sin(a) * heading[0] + math.cos(a) * heading[1]])
            path = [approach + f * length * config.pass_distance_m * d
                    for f in (0.25, 0.5, 0.75, 1.0)]
            if all(obstacles.clearance(q) > keep_off and _in_room(scene, q, 0.4)
                   for q in path):
                points.append(path[-1])
                break
    return np.array(points)


def simulate_trajectory(
    scene: Scene, config: RobotConfig, duration_s: float, rng: np.random.Generator,
) -> Trajectory:
    """Drive the waypoint path for ``duration_s`` seconds and integrate the odometry.

    Deterministic for the state of ``rng``. After the last waypoint the robot stands still.
    """
    if not duration_s > 0:
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    wps = plan_waypoints(scene, config, rng)
    obstacles = _Obstacles(scene.footprints)
    dt = config.dt_s
    n = math.ceil(duration_s / dt) + 1
    times = np.arange(n, dtype=np.float64) * dt
    true = np.zeros((n, 3))
    vel = np.zeros((n, 2))
    x, y, yaw = scene.start_pose
    v = 0.0
    k_target = 1
    focus = scene.focus_xy
    for i in range(n):
        true[i] = (x, y, yaw)
        omega = 0.0
        v_cmd = 0.0
        if k_target >= len(wps):
            # At the end of the path: turn in place to face the furniture, then stand.
            err = math.atan2(focus[1] - y, focus[0] - x) - yaw
            err = math.atan2(math.sin(err), math.cos(err))
            if abs(err) > 0.05:
                omega = float(np.clip(1.5 * err, -config.max_yaw_rate_rps,
                                      config.max_yaw_rate_rps))
        else:
            tx, ty = wps[k_target]
            dx, dy = tx - x, ty - y
            d = math.hypot(dx, dy)
            last = k_target == len(wps) - 1
            if d < (0.05 if last else 0.3):
                k_target += 1
            else:
                err = math.atan2(math.sin(math.atan2(dy, dx) - yaw),
                                 math.cos(math.atan2(dy, dx) - yaw))
                omega = float(np.clip(1.5 * err, -config.max_yaw_rate_rps,
                                      config.max_yaw_rate_rps))
                v_cmd = config.speed_mps * max(0.0, math.cos(err)) ** 2
                if last:  # brake to stop at the last waypoint
                    v_cmd = min(v_cmd, math.sqrt(2.0 * config.accel_mps2 * max(d - 0.03, 0.0)))
        # Keep off the furniture: no forward step into the stop distance (slow and turn).
        ahead = np.array([x + math.cos(yaw) * (v + 0.1), y + math.sin(yaw) * (v + 0.1)])
        if v_cmd > 0 and obstacles.clearance(ahead) < config.stop_distance_m:
            v_cmd = 0.0
            if omega == 0.0:
                omega = config.max_yaw_rate_rps * 0.5
        dv = float(np.clip(v_cmd - v, -config.accel_mps2 * dt, config.accel_mps2 * dt))
        v += dv
        vel[i] = (v, omega)
        # Exact unicycle step (arc) for constant (v, ω) over dt.
        if abs(omega) > 1e-9:
            x += v / omega * (math.sin(yaw + omega * dt) - math.sin(yaw))
            y += -v / omega * (math.cos(yaw + omega * dt) - math.cos(yaw))
        else:
            x += v * dt * math.cos(yaw)
            y += v * dt * math.sin(yaw)
        yaw = math.atan2(math.sin(yaw + omega * dt), math.cos(yaw + omega * dt))
    odom = integrate_odometry(vel, dt, config, rng)
    return Trajectory(times, true, odom, vel, wps)


def standing_trajectory(pose: Sequence[float], duration_s: float, dt_s: float) -> Trajectory:
    """A robot that stands at ``pose`` (x, y, yaw) for ``duration_s``: odometry equals the
    truth (the wheels do not turn), for runs where only the camera moves."""
    if not duration_s > 0:
        raise ValueError(f"duration_s must be > 0, got {duration_s}")
    n = math.ceil(duration_s / dt_s) + 1
    times = np.arange(n, dtype=np.float64) * dt_s
    true = np.tile(np.asarray(pose, dtype=np.float64), (n, 1))
    odom = np.zeros((n, 3))
    return Trajectory(times, true, odom, np.zeros((n, 2)), true[:1, :2].copy())


def integrate_odometry(velocity: NDArray[np.float64], dt_s: float, config: RobotConfig,
                       rng: np.random.Generator) -> NDArray[np.float64]:
    """Odometry poses (N, 3) in odom from true velocities (N, 2) (v, ω) sampled every ``dt_s``.

    Measured ``v_m = (1 + e_v) v + n_v``, ``ω_m = (1 + e_ω) ω + b + n_ω`` with per-run scale
    errors e ~ N(0, σ²), white noise n (σ per sample, only while moving: wheel encoders
    read zero when the wheels stand), bias b a random walk (σ_b √dt per step).
    """
    n = len(velocity)
    e_v = rng.normal(0.0, config.odom_speed_scale_std)
    e_w = rng.normal(0.0, config.odom_yaw_scale_std)
    n_v = rng.normal(0.0, config.odom_speed_noise_std, n)
    n_w = rng.normal(0.0, config.odom_yaw_noise_std, n)
    bias = np.cumsum(rng.normal(0.0, config.odom_yaw_bias_walk * math.sqrt(dt_s), n))
    v, w = velocity[:, 0], velocity[:, 1]
    moving = (np.abs(v) > 1e-4) | (np.abs(w) > 1e-4)
    v_m = np.where(moving, (1.0 + e_v) * v + n_v, 0.0)
    w_m = np.where(moving, (1.0 + e_w) * w + bias + n_w, 0.0)
    out = np.zeros((n, 3))
    yaw = np.concatenate([[0.0], np.cumsum(w_m[:-1] * dt_s)])
    mid = yaw + 0.5 * w_m * dt_s
    step_x = v_m * dt_s * np.cos(mid)
    step_y = v_m * dt_s * np.sin(mid)
    out[1:, 0] = np.cumsum(step_x[:-1])
    out[1:, 1] = np.cumsum(step_y[:-1])
    out[:, 2] = np.arctan2(np.sin(yaw), np.cos(yaw))
    return out
