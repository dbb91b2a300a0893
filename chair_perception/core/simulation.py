"""The simulator: a scene, a ToF camera on a robot, frames with odometry and ground truth.

Time: frame k is stamped ``start_time_s + k / frame_rate_hz``; odometry samples come at
``odom_rate_multiple`` times the frame rate on the same grid (integer nanoseconds), so every
frame stamp is also an odometry stamp. Stamps are float seconds in the core.

Determinism: everything follows from the injected generator; each frame's sensor noise comes
from its own generator seeded by (run seed, k), so ``frame(k)`` gives the same result in any
order and on any call.

Frames: ``world`` (the scene), ``odom`` (where odometry starts: the start pose), ``base_link``,
``camera_optical_frame`` (``T_base_optical`` from :func:`camera_mount_transform`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from chair_perception.core.camera import CameraModel, RayHits
from chair_perception.core.config import param, validate
from chair_perception.core.geometry import (
    camera_mount_transform,
    invert_transform,
    yaw_to_quat,
)
from chair_perception.core.ground_truth import FrameTruth, ObjectTruth, save_ground_truth
from chair_perception.core.robot import (
    RobotConfig,
    Trajectory,
    pose_matrix,
    simulate_trajectory,
    standing_trajectory,
)
from chair_perception.core.scenes import Scene, build_scene
from chair_perception.errors import ConfigError


@dataclass(frozen=True)
class SimConfig:
    """Timing, camera mount and ground-truth settings of a simulation run."""

    frame_rate_hz: float = param(15.0, "camera frames a second", low=0.1, high=100.0)
    odom_rate_multiple: int = param(
        2, "odometry samples per camera frame (odometry rate / frame rate)", low=2, high=100
    )
    duration_s: float = param(
        30.0, "length of the simulated run (the robot stops at its last waypoint), seconds",
        low=0.1, high=3600.0,
    )
    start_time_s: float = param(1.0, "stamp of the first frame, seconds", low=0.0, high=1e9)
    camera_mount_xyz: tuple[float, ...] = param(
        (0.0, 0.0, 1.1), "camera position in base_link, metres", length=3
    )
    camera_mount_rpy: tuple[float, ...] = param(
        (0.0, 0.2618, 0.0), "camera roll, pitch (>0 down), yaw in base_link, radians",
        length=3, low=-math.pi, high=math.pi,
    )
    min_visible_pixels: int = param(
        8, "pixels of an object that must be seen for it to count as in view",
        low=1, high=100000,
    )
    trajectory: str = param(
        "drive", "drive: the robot approaches the furniture; rise: it stands at the start "
        "pose and base_link is lifted from rise_start_z_m to rise_end_z_m (a camera moved "
        "from the bottom to the top, first paper section V)", choices=("drive", "rise"),
    )
    rise_start_z_m: float = param(0.0, "height of base_link at the start (rise), metres",
                                  low=-5.0, high=5.0)
    rise_end_z_m: float = param(0.0, "height of base_link at the end of the run (rise), m",
                                low=-5.0, high=5.0)

    def __post_init__(self) -> None:
        validate(self)
        if int(self.odom_rate_multiple) != self.odom_rate_multiple:
            raise ConfigError("parameter 'odom_rate_multiple' must be an integer")

    def base_height_m(self, t_s: float) -> float:
        """Height of base_link above the floor ``t_s`` seconds into the run: 0 when driving;
        linear from ``rise_start_z_m`` to ``rise_end_z_m`` over ``duration_s`` when rising
        (odometry measures it exactly: the lift is a calibrated rig)."""
        if self.trajectory != "rise":
            return 0.0
        w = min(max(t_s / self.duration_s, 0.0), 1.0)
        return float(self.rise_start_z_m + w * (self.rise_end_z_m - self.rise_start_z_m))

    @property
    def frame_count(self) -> int:
        return math.floor(self.duration_s * self.frame_rate_hz + 1e-9)


@dataclass(frozen=True, eq=False)
class OdomSample:
    """One odometry reading: pose of base_link in odom and the twist in base_link."""

    stamp_s: float
    position_m: NDArray[np.float64]     # (3,)
    quaternion: NDArray[np.float64]     # (4,) x y z w
    linear_mps: float                   # forward speed
    angular_rps: float                  # yaw rate

    @property
    def T_odom_base(self) -> NDArray[np.float64]:
        yaw = 2.0 * math.atan2(self.quaternion[2], self.quaternion[3])
        T = pose_matrix((self.position_m[0], self.position_m[1], yaw))
        T[2, 3] = float(self.position_m[2])
        return T


@dataclass(frozen=True, eq=False)
class SimFrame:
    """One simulated camera frame and its ground truth.

    ``points_optical`` (H, W, 3) float32 in ``camera_optical_frame``, NaN where invalid;
    ``intensity`` (H, W) float32; ``object_ids`` (H, W) int32, the object each pixel's
    noise-free ray hit (-1: room or nothing); poses as 4×4 float64.
    """

    index: int
    stamp_s: float
    points_optical: NDArray[np.float32]
    intensity: NDArray[np.float32]
    object_ids: NDArray[np.int32]
    true_T_world_base: NDArray[np.float64]
    odom_T_odom_base: NDArray[np.float64]
    T_odom_world: NDArray[np.float64]
    true_pose: tuple[float, float, float]
    odom_pose: tuple[float, float, float]
    in_view: tuple[int, ...]
    visible_pixels: dict[int, int] = field(default_factory=dict)

    def truth(self) -> FrameTruth:
        """The frame's record for ``ground_truth.json``."""
        return FrameTruth(self.stamp_s, self.T_odom_world, self.true_pose, self.odom_pose,
                          self.in_view)


class Simulator:
    """A ToF camera on a robot driving through ``scene``.

    ``rng`` seeds the trajectory, the odometry errors and the per-frame sensor noise;
    ``seed`` (optional) is only recorded in the ground truth.
    """

    def __init__(
        self,
        scene: Scene,
        camera: CameraModel | None = None,
        robot: RobotConfig | None = None,
        rng: np.random.Generator | None = None,
        config: SimConfig | None = None,
        *,
        seed: int | None = None,
    ) -> None:
        if rng is None:
            raise ValueError("Simulator needs an injected numpy Generator (rng)")
        self.scene = scene
        self.camera = camera or CameraModel()
        self.robot = robot or RobotConfig()
        self.config = config or SimConfig()
        self.seed = seed
        seeds = rng.integers(0, 2**62, size=2)
        self._noise_seed = int(seeds[1])
        traj_rng = np.random.default_rng(int(seeds[0]))
        if self.config.trajectory == "rise":
            self.trajectory: Trajectory = standing_trajectory(
                scene.start_pose, self.config.duration_s, self.robot.dt_s)
        else:
            self.trajectory = simulate_trajectory(
                scene, self.robot, self.config.duration_s, traj_rng)
        self.T_base_optical = camera_mount_transform(self.config.camera_mount_xyz,
                                                     self.config.camera_mount_rpy)
        self.T_world_odom = pose_matrix(scene.start_pose)
        self._packed = scene.packed()
        self._objects = scene.objects

    @classmethod
    def from_seed(
        cls,
        scene_name: str,
        seed: int,
        *,
        designs: str | list[str] | tuple[str, ...] | None = None,
        camera: CameraModel | None = None,
        robot: RobotConfig | None = None,
        config: SimConfig | None = None,
    ) -> Simulator:
        """Build scene ``scene_name`` and the run from one integer seed (what the tools do)."""
        ss = np.random.SeedSequence(int(seed))
        scene_ss, run_ss = ss.spawn(2)
        scene = build_scene(scene_name, np.random.default_rng(scene_ss), designs)
        return cls(scene, camera, robot, np.random.default_rng(run_ss), config, seed=seed)

    # ---------------------------------------------------------------- time
    @property
    def frame_count(self) -> int:
        return self.config.frame_count

    @property
    def odom_rate_hz(self) -> float:
        return self.config.frame_rate_hz * self.config.odom_rate_multiple

    def _odom_stamp_ns(self, j: int) -> int:
        start_ns = round(self.config.start_time_s * 1e9)
        return start_ns + round(j * 1e9 / self.odom_rate_hz)

    def frame_stamp_ns(self, k: int) -> int:
        """Stamp of frame ``k`` in integer nanoseconds."""
        return self._odom_stamp_ns(k * self.config.odom_rate_multiple)

    def frame_stamp(self, k: int) -> float:
        return self.frame_stamp_ns(k) * 1e-9

    def path_end_s(self) -> float:
        """Run time (s from the start) at which the robot has stopped for good."""
        v = np.abs(self.trajectory.velocity).sum(1)
        moving = np.nonzero(v > 1e-4)[0]
        if len(moving) == 0:
            return 0.0
        return float(self.trajectory.times_s[moving[-1]])

    # ---------------------------------------------------------------- poses
    def _lifted(self, xyyaw: NDArray[np.float64], t_s: float) -> NDArray[np.float64]:
        T = pose_matrix(xyyaw)
        T[2, 3] = self.config.base_height_m(t_s)
        return T

    def true_T_world_base(self, stamp_s: float) -> NDArray[np.float64]:
        t = stamp_s - self.config.start_time_s
        return self._lifted(self.trajectory.true_pose(t), t)

    def odom_T_odom_base(self, stamp_s: float) -> NDArray[np.float64]:
        t = stamp_s - self.config.start_time_s
        return self._lifted(self.trajectory.odom_pose(t), t)

    def T_odom_world(self, stamp_s: float) -> NDArray[np.float64]:
        """World → odom at ``stamp_s``: odom pose ∘ inverse true pose (drifts with time)."""
        return self.odom_T_odom_base(stamp_s) @ invert_transform(self.true_T_world_base(stamp_s))

    def odometry_sample(self, j: int) -> OdomSample:
        """Odometry sample ``j`` (stamp on the odometry grid)."""
        stamp = self._odom_stamp_ns(j) * 1e-9
        t = stamp - self.config.start_time_s
        pose = self.trajectory.odom_pose(t)
        dt = 1.0 / self.odom_rate_hz
        prev = self.trajectory.odom_pose(t - dt) if t > 0 else pose
        step = np.array([pose[0] - prev[0], pose[1] - prev[1]])
        c, s = math.cos(pose[2]), math.sin(pose[2])
        linear = (c * step[0] + s * step[1]) / dt if t > 0 else 0.0
        dyaw = math.atan2(math.sin(pose[2] - prev[2]), math.cos(pose[2] - prev[2]))
        z = self.config.base_height_m(t)
        return OdomSample(stamp, np.array([pose[0], pose[1], z]), yaw_to_quat(pose[2]),
                          float(linear), float(dyaw / dt) if t > 0 else 0.0)

    def odometry_for_frame(self, k: int) -> list[OdomSample]:
        """The odometry samples with stamps in (stamp(k-1), stamp(k)] (k = 0: just stamp(0)).
        Publishing these before frame k covers the frame's stamp exactly."""
        m = self.config.odom_rate_multiple
        first = 0 if k == 0 else (k - 1) * m + 1
        return [self.odometry_sample(j) for j in range(first, k * m + 1)]

    def odometry_between(self, t0_s: float, t1_s: float) -> list[OdomSample]:
        """Odometry samples with stamps in (t0_s, t1_s] (seconds)."""
        rate = self.odom_rate_hz
        start = self.config.start_time_s
        j0 = max(0, math.floor((t0_s - start) * rate) - 1)
        j1 = math.ceil((t1_s - start) * rate) + 1
        out = []
        for j in range(j0, j1 + 1):
            stamp_ns = self._odom_stamp_ns(j)
            if round(t0_s * 1e9) < stamp_ns <= round(t1_s * 1e9):
                out.append(self.odometry_sample(j))
        return out

    # ---------------------------------------------------------------- frames
    def frame(self, k: int) -> SimFrame:
        """Render frame ``k`` (0-based) with its noise and ground truth."""
        if k < 0:
            raise ValueError(f"frame index must be >= 0, got {k}")
        stamp = self.frame_stamp(k)
        t = stamp - self.config.start_time_s
        true_pose = self.trajectory.true_pose(t)
        odom_pose = self.trajectory.odom_pose(t)
        T_wb = self._lifted(true_pose, t)
        T_ob = self._lifted(odom_pose, t)
        T_world_optical = T_wb @ self.T_base_optical
        rng = np.random.default_rng([self._noise_seed, k])
        points, intensity, hits = self.camera.render(self._packed, T_world_optical, rng)
        in_view, pixels = self._in_view(hits, T_world_optical)
        return SimFrame(
            index=k,
            stamp_s=stamp,
            points_optical=points,
            intensity=intensity,
            object_ids=hits.object_id,
            true_T_world_base=T_wb,
            odom_T_odom_base=T_ob,
            T_odom_world=T_ob @ invert_transform(T_wb),
            true_pose=(float(true_pose[0]), float(true_pose[1]), float(true_pose[2])),
            odom_pose=(float(odom_pose[0]), float(odom_pose[1]), float(odom_pose[2])),
            in_view=in_view,
            visible_pixels=pixels,
        )

    def _in_view(self, hits: RayHits, T_world_optical: NDArray[np.float64],
                 ) -> tuple[tuple[int, ...], dict[int, int]]:
        """Objects whose reference point projects into the image within range and of which
        at least ``min_visible_pixels`` pixels are seen (not fully occluded)."""
        ids, counts = np.unique(hits.object_id[hits.object_id >= 0], return_counts=True)
        pixels = {int(i): int(c) for i, c in zip(ids, counts, strict=True)}
        if not self._objects:
            return (), pixels
        T_ow = invert_transform(T_world_optical)
        ref = np.array([o.position_m for o in self._objects])
        p = ref @ T_ow[:3, :3].T + T_ow[:3, 3]
        _, inside = self.camera.project(p)
        in_range = np.linalg.norm(p, axis=1) <= self.camera.max_range_m
        out = [o.object_id for o, ok, rr in zip(self._objects, inside, in_range, strict=True)
               if ok and rr and pixels.get(o.object_id, 0) >= self.config.min_visible_pixels]
        return tuple(out), pixels

    # ---------------------------------------------------------------- ground truth
    @property
    def objects(self) -> tuple[ObjectTruth, ...]:
        return self._objects

    def ground_truth_header(self) -> dict[str, Any]:
        return {
            "scene": self.scene.name,
            "seed": int(self.seed) if self.seed is not None else -1,
            "camera": self.camera.to_mapping(),
            "mount_xyz": tuple(self.config.camera_mount_xyz),
            "mount_rpy": tuple(self.config.camera_mount_rpy),
        }

    def save_ground_truth(self, path: str | Path, frames: list[FrameTruth],
                          extra: dict[str, Any] | None = None) -> None:
        """Write ``ground_truth.json`` for ``frames`` (from :meth:`SimFrame.truth`)."""
        h = self.ground_truth_header()
        info = {
            "frame_rate_hz": self.config.frame_rate_hz,
            "odom_rate_hz": self.odom_rate_hz,
            "T_world_odom": [[float(v) for v in row] for row in self.T_world_odom],
        }
        info.update(extra or {})
        save_ground_truth(path, scene=h["scene"], seed=h["seed"], camera=h["camera"],
                          mount_xyz=h["mount_xyz"], mount_rpy=h["mount_rpy"],
                          objects=self._objects, frames=frames, extra=info)
