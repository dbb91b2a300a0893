"""``chair-perception bench-voxels``: speed of registration, voxels and shape factors.

At the paper's parameters (K = 5 clouds of 176×144 px, 15×15×70 mm voxels, n = 3, window
21×21×15, sum normalisation) on a ray-cast room, one :class:`Preprocessor` call a frame;
median and p95 of each stage over the frames. In the same process, on the last frame's voxel
centres: pgeof (k-NN and radius neighbourhoods, when installed) and the plain-numpy dense
summed-volume-table path, each as a ratio to our shape-factor stage.

The room is built here from boxes (floor, walls, chairs, tables, a shelf) and ray cast with
range noise and dropouts, so the benchmark depends on nothing else.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from chair_perception.core.geometry import camera_mount_transform, pose_to_transform, yaw_to_quat
from chair_perception.core.preprocess import Preprocessor, PreprocessorConfig
from chair_perception.core.shape_factors import shape_factors, shape_factors_reference, warmup
from chair_perception.core.voxels import VoxelFrame

SCENES = ("room", "cafeteria", "empty")
WIDTH, HEIGHT = 176, 144
FOV_RAD = (np.deg2rad(47.0), np.deg2rad(40.0))
RATE_HZ = 15.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=200,
                        help="timed frames (after K warm-up frames), default 200")
    parser.add_argument("--scene", default="room", choices=SCENES, help="synthetic scene")
    parser.add_argument("--threads", type=int, default=1,
                        help="numba threads for the shape-factor sweep (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed")


# --------------------------------------------------------------------------- scene


def _box(center: Sequence[float], size: Sequence[float]) -> NDArray[np.float64]:
    c, s = np.asarray(center, float), np.asarray(size, float)
    return np.stack([c - s / 2, c + s / 2])


def _chair(x: float, y: float, facing: int) -> list[NDArray[np.float64]]:
    """Four legs, a seat, a back; ``facing`` 0..3 quarter turns (back opposite)."""
    out = []
    for dx in (-0.19, 0.19):
        for dy in (-0.19, 0.19):
            out.append(_box((x + dx, y + dy, 0.225), (0.03, 0.03, 0.45)))
    out.append(_box((x, y, 0.465), (0.44, 0.44, 0.03)))
    back = [(-0.21, 0.0), (0.0, -0.21), (0.21, 0.0), (0.0, 0.21)][facing % 4]
    size = (0.03, 0.44, 0.45) if facing % 2 == 0 else (0.44, 0.03, 0.45)
    out.append(_box((x + back[0], y + back[1], 0.705), size))
    return out


def _table(x: float, y: float, sx: float = 1.2, sy: float = 0.8, h: float = 0.72) -> list:
    out = [_box((x + dx * (sx / 2 - 0.05), y + dy * (sy / 2 - 0.05), h / 2), (0.05, 0.05, h))
           for dx in (-1, 1) for dy in (-1, 1)]
    out.append(_box((x, y, h - 0.015), (sx, sy, 0.03)))
    return out


def scene_boxes(name: str) -> NDArray[np.float64]:
    """Axis-aligned boxes (B, 2, 3) (min, max corners) of a room 8 × 6 m, walls 2.5 m."""
    boxes = [
        _box((4.0, -0.05, 1.25), (8.2, 0.1, 2.5)), _box((4.0, 6.05, 1.25), (8.2, 0.1, 2.5)),
        _box((-0.05, 3.0, 1.25), (0.1, 6.2, 2.5)), _box((8.05, 3.0, 1.25), (0.1, 6.2, 2.5)),
    ]
    if name in ("room", "cafeteria"):
        boxes += _chair(3.0, 2.6, 2) + _chair(3.2, 3.6, 1) + _chair(4.6, 2.2, 3)
        boxes += _table(4.0, 3.0) + _table(5.5, 4.8, 0.6, 0.6, 0.45)
        boxes.append(_box((7.7, 1.5, 0.9), (0.4, 1.2, 1.8)))  # shelf
    if name == "cafeteria":
        for k, (x, y) in enumerate([(5.5, 1.2), (6.2, 1.2), (5.5, 2.0), (6.3, 3.5), (2.2, 4.5),
                                    (2.8, 1.3), (6.8, 2.6)]):
            boxes += _chair(x, y, k)
        boxes += _table(6.0, 1.6)
    return np.array(boxes)


def _raycast(origin: NDArray[np.float64], dirs: NDArray[np.float64],
             boxes: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance along unit rays (N, 3) to the first hit of the floor z = 0 or a box."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        t_floor = np.where(dirs[:, 2] < 0, -origin[2] * inv[:, 2], np.inf)
        best = t_floor
        for lo, hi in boxes:
            t0 = (lo - origin) * inv
            t1 = (hi - origin) * inv
            tmin = np.nanmax(np.minimum(t0, t1), axis=1)
            tmax = np.nanmin(np.maximum(t0, t1), axis=1)
            hit = (tmax >= np.maximum(tmin, 0.0)) & (tmin > 0)
            best = np.where(hit & (tmin < best), tmin, best)
    return best


def make_frames(name: str, frames: int, seed: int) -> list[tuple[NDArray[np.float32],
                                                                 NDArray[np.float64], float]]:
    """(cloud (H, W, 3) optical float32 with NaN, T_odom_base, stamp_s) for each frame."""
    rng = np.random.default_rng(seed)
    boxes = scene_boxes(name)
    fx = (WIDTH / 2) / np.tan(FOV_RAD[0] / 2)
    fy = (HEIGHT / 2) / np.tan(FOV_RAD[1] / 2)
    u, v = np.meshgrid(np.arange(WIDTH) + 0.5 - WIDTH / 2, np.arange(HEIGHT) + 0.5 - HEIGHT / 2)
    rays = np.stack([u / fx, v / fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    mount = camera_mount_transform((0.0, 0.0, 1.1), (0.0, 0.2618, 0.0))
    out = []
    for n in range(frames):
        t = n / RATE_HZ
        x = 0.4 + 0.3 * t % 2.5  # walking pace towards the furniture, looping
        yaw = 0.25 * np.sin(0.4 * t)
        pose = pose_to_transform([x, 2.8 + 0.3 * np.sin(0.2 * t), 0.0], yaw_to_quat(yaw))
        t_odom_optical = pose @ mount
        dirs = rays @ t_odom_optical[:3, :3].T
        dist = _raycast(t_odom_optical[:3, 3], dirs, boxes)
        dist = dist + rng.normal(size=dist.shape) * (0.005 + 0.005 * dist)
        dist[(dist > 7.5) | (rng.random(dist.shape) < 0.03)] = np.nan
        cloud = (rays * dist[:, None]).astype(np.float32).reshape(HEIGHT, WIDTH, 3)
        out.append((cloud, pose, t))
    return out


# --------------------------------------------------------------------------- timing


def _stats(values: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=np.float64)
    return float(np.median(a)), float(np.percentile(a, 95))


def _time_ms(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(times))


def _pgeof_times(centres: NDArray[np.float32]) -> dict[str, float]:
    try:
        import pgeof
    except ImportError:
        return {}
    xyz = np.ascontiguousarray(centres, dtype=np.float32)
    k = 50

    def knn() -> None:
        nn, _ = pgeof.knn_search(xyz, xyz, k)
        ptr = np.arange(0, len(xyz) * k + 1, k, dtype=np.uint32)
        pgeof.compute_features(xyz, nn.astype(np.uint32).ravel(), ptr, k_min=3)

    feats = [pgeof.EFeatureID.Linearity, pgeof.EFeatureID.Planarity,
             pgeof.EFeatureID.Scattering]

    def radius() -> None:
        pgeof.compute_features_selected(xyz, 0.16, 100, feats)

    return {"pgeof k-NN (k=50)": _time_ms(knn, 5),
            "pgeof radius 0.16 m (max 100)": _time_ms(radius, 5)}


def _message_times(frames: Sequence[VoxelFrame],
                   voxel_size_m: Sequence[float]) -> dict[str, list[float]]:
    """Milliseconds a frame for the ``/voxels`` message of each of ``frames``: the
    preprocessor builds and serializes it, each part filter and the verifier deserialize and
    read it."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2

    from chair_perception.io.messages import make_header
    from chair_perception.nodes.part_filter import cloud_to_frame
    from chair_perception.nodes.structure_verifier import read_voxel_centres
    from chair_perception.nodes.voxel_preprocessor import frame_to_cloud

    times: dict[str, list[float]] = {"build + serialize (preprocessor)": [],
                                     "deserialize (each subscriber)": [],
                                     "to a VoxelFrame (part filter)": [],
                                     "to voxel centres (verifier)": []}
    for frame in frames:
        t0 = time.perf_counter()
        data = serialize_message(frame_to_cloud(frame, make_header("odom", frame.stamp_s)))
        t1 = time.perf_counter()
        msg = deserialize_message(data, PointCloud2)
        t2 = time.perf_counter()
        cloud_to_frame(msg, voxel_size_m)
        t3 = time.perf_counter()
        read_voxel_centres(msg)
        t4 = time.perf_counter()
        for key, a, b in zip(times, (t0, t1, t2, t3), (t1, t2, t3, t4), strict=True):
            times[key].append(1e3 * (b - a))
    return times


def run(args: argparse.Namespace) -> int:
    if args.frames < 1:
        print("bench-voxels: --frames must be >= 1", file=sys.stderr)
        return 2
    cfg = PreprocessorConfig(shape_factor_threads=max(1, int(args.threads)))
    warmup(2)
    frames = make_frames(args.scene, args.frames + cfg.accumulate_clouds, args.seed)
    pre = Preprocessor(cfg)
    stages: dict[str, list[float]] = {"registration": [], "voxels": [], "shape_factors": [],
                                      "total": []}
    timed: list[VoxelFrame] = []
    frame = None
    for n, (cloud, pose, stamp) in enumerate(frames):
        frame = pre.process(cloud, pose, stamp)
        if n >= cfg.accumulate_clouds:
            for key in stages:
                stages[key].append(pre.last_timings_ms[key])
            timed.append(frame)
    if frame is None:
        return 2
    points = sum(int(np.isfinite(c[..., 2]).sum()) for c, _, _ in frames[-cfg.accumulate_clouds:])
    print(f"bench-voxels: scene {args.scene}, {args.frames} frames, K={cfg.accumulate_clouds} "
          f"clouds of {WIDTH}x{HEIGHT} px ({points} valid points in the last K), "
          f"voxel {cfg.voxel_size_m} m, window {cfg.window_voxels}, "
          f"n>={cfg.min_points_per_voxel}, threads {cfg.shape_factor_threads}")
    voxels = [len(f) for f in timed]
    print(f"voxels a frame: median {np.median(voxels):.0f}, max {np.max(voxels)}")
    print(f"{'stage':<34}{'median ms':>10}{'p95 ms':>10}")
    for key, values in stages.items():
        med, p95 = _stats(values)
        print(f"{key:<34}{med:>10.2f}{p95:>10.2f}")
    print("\nthe /voxels message of each frame (what the graph's nodes do with it):")
    print(f"{'step':<34}{'median ms':>10}{'p95 ms':>10}")
    for key, values in _message_times(timed, cfg.voxel_size_m).items():
        med, p95 = _stats(values)
        print(f"{key:<34}{med:>10.2f}{p95:>10.2f}")
    ours = _stats(stages["shape_factors"])[0]
    ijk, size = frame.ijk, frame.voxel_size_m
    print(f"\non the last frame's {len(frame)} voxels (median of 5), vs our shape factors "
          f"({ours:.2f} ms):")
    others = _pgeof_times(frame.centers_m.astype(np.float32))
    others["numpy summed-volume tables"] = _time_ms(
        lambda: shape_factors_reference(ijk, size, cfg.window_voxels, cfg.normalization), 5)
    other_threads = 2 if cfg.shape_factor_threads == 1 else 1
    others[f"ours, threads={other_threads}"] = _time_ms(
        lambda: shape_factors(ijk, size, cfg.window_voxels, cfg.normalization,
                              threads=other_threads), 20)
    print(f"{'method':<34}{'ms':>10}{'ratio':>10}")
    for key, ms in others.items():
        print(f"{key:<34}{ms:>10.2f}{ms / max(ours, 1e-9):>9.1f}x")
    if not any(k.startswith("pgeof") for k in others):
        print("(pgeof not installed: no comparison)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="chair-perception bench-voxels", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
