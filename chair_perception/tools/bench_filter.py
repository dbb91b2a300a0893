"""``chair-perception bench-filter``: time one part-filter step on simulated voxel frames.

``chair-perception bench-filter [--scene S] [--seed K] [--designs D] [--frames F]
[--types leg,seat,back] [--particles N] [--max-parts M] [--repeat R]`` simulates a run in
process (the scene's camera frames through the voxel preprocessor at the odometry pose, then
the ``/voxels`` float32 round trip), and times :meth:`PartFilter.step` of each part type on
every frame after the first ``accumulate_clouds`` (the voxel window is full from then on).
It prints, per part type, the median and 95th percentile step time in milliseconds over all
timed steps, the particles and parts used, and the machine load (``os.getloadavg``, what
``uptime`` shows), because the machine is shared: a loaded machine gives slower steps. The
process CPU time of a step is printed too (less sensitive to other processes, though not
to cache and memory-bandwidth contention).

The filters use the parameter files in ``config/`` (``part_<type>.yaml``, tiled) and their
models; ``--particles`` / ``--max-parts`` override N and M for every type, ``--paper`` runs one
filter over the whole view with the paper's N = 1000, M = 5 and 256 birth candidates (the
speed target of one step is stated for that filter). ``--model FILE`` (repeatable, one part
type) times further filters with other classifier files in the same run, stepping each
filter in turn on every frame, and prints each one's step time as a ratio to the configured
model's (median over frames): a comparison that the machine's changing speed does not bias.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from typing import Any

import numpy as np

PART_TYPES = ("leg", "seat", "back")


def simulated_frames(scene: str, seed: int, designs: str, frames: int) -> list[Any]:
    """Voxel frames (as a ``/voxels`` subscriber sees them) of ``frames`` simulated clouds."""
    from chair_perception.core.preprocess import Preprocessor, PreprocessorConfig
    from chair_perception.core.simulation import SimConfig, Simulator

    sim = Simulator.from_seed(scene, seed, designs=designs,
                              config=SimConfig(duration_s=frames / 15.0 + 1.0))
    pre = Preprocessor(PreprocessorConfig())
    out = []
    for k in range(min(frames, sim.frame_count)):
        f = sim.frame(k)
        vf = pre.process(f.points_optical, f.odom_T_odom_base, f.stamp_s)
        if k >= pre.config.accumulate_clouds - 1:
            out.append(vf.to_float32_roundtrip())
    return out


def _filter_config(part_type: str, particles: int | None, max_parts: int | None,
                   paper: bool, threads: int) -> Any:
    from chair_perception.tools.train import _config_dir, load_filter_config

    cfg = load_filter_config(part_type, _config_dir())
    if paper:
        from chair_perception.tools.bench import paper_filter

        cfg = paper_filter(cfg)
    if particles is not None:
        cfg = dataclasses.replace(cfg, num_particles=particles)
    if max_parts is not None:
        cfg = dataclasses.replace(cfg, max_parts=max_parts)
    return dataclasses.replace(cfg, feature_threads=max(1, int(threads)))


def bench_filters(part_type: str, frames: list[Any], models: list[str | None], *,
                  particles: int | None = None, max_parts: int | None = None,
                  repeat: int = 1, seed: int = 0, paper: bool = False,
                  threads: int = 1) -> list[dict[str, float]]:
    """Median / p95 step time (ms) of the ``part_type`` filter over ``frames`` (× repeat),
    one filter a model file (None: the configured model). The filters step in turn on each
    frame (in the opposite order every other frame), so that a change of the machine's speed
    during the run falls on all of them; ``ratio_median`` is the median over frames of each
    filter's step time over the first's."""
    from chair_perception.core.classifier import PartClassifier
    from chair_perception.core.particle_filter import warmup
    from chair_perception.core.pipeline import resolve_model_path
    from chair_perception.core.tiled_filter import make_part_filter
    from chair_perception.tools.train import _config_dir

    cfg = _filter_config(part_type, particles, max_parts, paper, threads)
    classifiers = [
        PartClassifier.load(resolve_model_path(m or cfg.model_path, _config_dir()),
                            part_type=part_type)
        for m in models]
    warmup(cfg.feature_threads)
    n = len(classifiers)
    times: list[list[float]] = [[] for _ in range(n)]
    cpu: list[list[float]] = [[] for _ in range(n)]
    r_hat: list[list[int]] = [[] for _ in range(n)]
    for r in range(repeat):
        # Every filter starts from the same random stream.
        pfs = [make_part_filter(cfg, clf, np.random.default_rng([seed, r]))
               for clf in classifiers]
        for k, frame in enumerate(frames):
            # The order turns every frame: no filter always meets the frame's data first.
            for i in (range(n) if k % 2 == 0 else range(n - 1, -1, -1)):
                pf = pfs[i]
                t0 = time.perf_counter()
                c0 = time.process_time()
                est = pf.step(frame)
                cpu[i].append(1e3 * (time.process_time() - c0))
                times[i].append(1e3 * (time.perf_counter() - t0))
                r_hat[i].append(int(np.argmax(est.count_probabilities)))
    first = np.asarray(times[0])
    out = []
    for i in range(n):
        t = np.asarray(times[i])
        out.append({"median_ms": float(np.median(t)), "p95_ms": float(np.percentile(t, 95)),
                    "mean_ms": float(t.mean()), "steps": float(t.size),
                    "cpu_median_ms": float(np.median(cpu[i])),
                    "ratio_median": float(np.median(t / first)),
                    "num_particles": float(cfg.num_particles),
                    "max_parts": float(cfg.max_parts),
                    "tile_size_m": float(cfg.tile_size_m),
                    "mean_map_count": float(np.mean(r_hat[i]))})
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", default="single_chair", help="built-in scene")
    parser.add_argument("--seed", type=int, default=20001, help="scene seed")
    parser.add_argument("--designs", default="heldout", help="chair designs (train|heldout|all)")
    parser.add_argument("--frames", type=int, default=120, help="simulated camera frames")
    parser.add_argument("--types", default=",".join(PART_TYPES), help="part types to time")
    parser.add_argument("--particles", type=int, default=None, help="override N")
    parser.add_argument("--max-parts", type=int, default=None, help="override M")
    parser.add_argument("--paper", action="store_true",
                        help="one filter for the view, N = 1000, M = 5 (the paper's)")
    parser.add_argument("--repeat", type=int, default=1, help="runs over the frames")
    parser.add_argument("--model", action="append", default=[], metavar="FILE",
                        help="a classifier file to time against the configured one (with "
                             "one type; repeatable): the filters step in turn, frame by frame")
    from chair_perception.tools.detect import add_threads_argument

    add_threads_argument(parser)


def run(args: argparse.Namespace) -> int:
    if args.frames < 6 or args.repeat < 1:
        print("bench-filter: --frames must be >= 6 and --repeat >= 1", file=sys.stderr)
        return 2
    types = [t.strip() for t in str(args.types).split(",") if t.strip()]
    frames = simulated_frames(args.scene, args.seed, args.designs, args.frames)
    voxels = np.median([len(f) for f in frames])
    print(f"bench-filter: {args.scene} seed {args.seed} ({args.designs}), {len(frames)} "
          f"frames, median {voxels:.0f} voxels a frame; {args.threads} numba threads")
    if args.model and len(types) != 1:
        print("bench-filter: --model needs a single part type (--types)", file=sys.stderr)
        return 2
    models: list[str | None] = [None, *args.model]
    for t in types:
        load = os.getloadavg()
        try:
            results = bench_filters(t, frames, models, particles=args.particles,
                                    max_parts=args.max_parts, repeat=args.repeat,
                                    paper=args.paper, threads=args.threads)
        except (OSError, ValueError) as exc:
            print(f"bench-filter: {exc}", file=sys.stderr)
            return 2
        for name, m in zip(models, results, strict=True):
            tiles = f" per {m['tile_size_m']:g} m tile" if m["tile_size_m"] > 0 else ""
            label = f" [{name}]" if name else (" [configured model]" if args.model else "")
            ratio = f", {m['ratio_median']:.2f}x the configured model's step" \
                if name else ""
            print(f"  {t:5s} N={m['num_particles']:.0f} M={m['max_parts']:.0f}{tiles}{label}: "
                  f"median {m['median_ms']:.2f} ms, p95 {m['p95_ms']:.2f} ms over "
                  f"{m['steps']:.0f} steps (CPU time median {m['cpu_median_ms']:.2f} ms"
                  f"{ratio}) (mean MAP count {m['mean_map_count']:.2f}); load average "
                  f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="chair-perception bench-filter", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
