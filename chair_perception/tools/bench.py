"""How fast the offline pipeline is, against a plain baseline (``chair-perception bench``).

``chair-perception bench [SUITE] [--frames N] [--json OUT] [--as-configured]`` runs the
offline pipeline (:class:`Pipeline` with the package's parameter files, loaded as ``detect``
loads them) over every recording of the benchmark suite (``SUITE``, default ``data/suite``,
made first by ``make-suite`` when missing; a single recording folder or ``.mcap`` works too)
and, in the same run and on the same registered clouds, the plain baseline
(:func:`chair_perception.core.baseline.detect_baseline`: floor removal, clustering, a
chair-sized cluster; it gets the last K registered clouds, as the pipeline's voxels do).

Printed: per stage (registration, voxels, shape factors, each part filter, verification, the
chair map) the median and p95 milliseconds a frame and its share of the time; frames a second
over all frames (sum of the stage times; reading and decoding the recording is shown apart,
it is the same for both); peak memory (``getrusage`` maxrss: the whole process's peak, which
includes the baseline and the recording reader; the baseline alone is measured in a fresh
child process of its own, by its ``VmHWM``); the pipeline/baseline speed ratio; the figures
against the targets of issue 7, and the quality of both detectors (``evaluate``'s figures
against the ground truth).

Parameters: by default the paper's (N = 1000 particles and M = 5 parts for every part type,
21×21×15 shape-factor window) on top of the package's files, as the targets are stated;
``--as-configured`` leaves the package's files as they are.

Graph timing: ``bench --graph [--rate HZ] [--duration S] [--repeat N]`` starts the live
graph instead (see :mod:`chair_perception.tools.bench_graph`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from chair_perception.core.pipeline import PipelineConfig

#: The targets of issue 7 (offline).
TARGET_FPS = 30.0
TARGET_RATIO = 3.0
#: The paper's parameters (first paper, section V).
PAPER_PARTICLES = 1000
PAPER_MAX_PARTS = 5
PAPER_BIRTH_CANDIDATES = 256
PAPER_WINDOW = (21, 21, 15)
PIPELINE_STAGES = ("registration", "voxels", "shape_factors")
BASELINE_STAGES = ("registration", "clustering")


def paper_filter(config: Any) -> Any:
    """A ``PartFilterConfig`` as the paper's filter: one for the whole view (no tiles),
    N = 1000, M = 5, 256 birth candidates."""
    return dataclasses.replace(config, num_particles=PAPER_PARTICLES, max_parts=PAPER_MAX_PARTS,
                               tile_size_m=0.0, birth_candidates=PAPER_BIRTH_CANDIDATES)


def paper_parameters(config: PipelineConfig) -> PipelineConfig:
    """``config`` with the paper's filter for every part type (:func:`paper_filter`) and the
    21×21×15 window."""
    filters = tuple(paper_filter(f) for f in config.part_filters)
    pre = dataclasses.replace(config.preprocessor, window_voxels=PAPER_WINDOW)
    return dataclasses.replace(config, preprocessor=pre, part_filters=filters)


def recordings(target: Path, *, build: bool = True) -> list[tuple[str, Path]]:
    """(name, folder) of every recording of a suite folder, or of one recording."""
    from chair_perception.tools.suite import MANIFEST, make_suite, read_manifest

    if target.is_file() or (target / "metadata.yaml").is_file():
        return [(target.stem if target.is_file() else target.name, target)]
    if not (target / MANIFEST).is_file():
        empty = not target.exists() or (target.is_dir() and not any(target.iterdir()))
        if not build or target.suffix or not empty:
            raise ValueError(f"{target}: not a recording and not a suite")
        print(f"bench: no suite at {target}; making it first", file=sys.stderr)
        make_suite(target)
    return [(e.name, p) for e, p in read_manifest(target)]


def _maxrss_mb(who: int = resource.RUSAGE_SELF) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0  # kB on Linux


def _own_peak_mb() -> float:
    """Peak resident set of this process's own address space (``VmHWM``). A child's
    ``ru_maxrss`` starts at its parent's peak (Linux keeps it across fork and exec), so
    a freshly spawned child measures itself with this instead; maxrss where it is missing."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return _maxrss_mb()


def _stats(values: list[float]) -> dict[str, float]:
    if not values:
        return {"median_ms": float("nan"), "p95_ms": float("nan"), "mean_ms": float("nan")}
    v = np.asarray(values)
    return {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95)),
            "mean_ms": float(v.mean())}


class _Baseline:
    """The plain detector with its own registration and a K-cloud buffer."""

    def __init__(self, config: PipelineConfig) -> None:
        from chair_perception.core.baseline import BaselineConfig

        self.pre = config.preprocessor
        self.config = BaselineConfig()
        from chair_perception.core.cloud_axes import AxesReader

        self.axes = AxesReader()  # the clouds' axes (cloud_axes auto), as the pipeline's
        self.clouds: deque[Any] = deque(maxlen=config.preprocessor.accumulate_clouds)

    def reset(self) -> None:
        self.clouds.clear()

    def __call__(self, points_optical: Any, T_odom_base: Any,
                 ) -> tuple[list[Any], dict[str, float]]:
        from chair_perception.core.baseline import detect_baseline
        from chair_perception.core.preprocess import register_points

        t0 = time.perf_counter()
        if self.pre.cloud_axes == "auto":
            points_optical = self.axes.to_optical(points_optical)
        self.clouds.append(register_points(points_optical, T_odom_base, self.pre))
        t1 = time.perf_counter()
        chairs = detect_baseline(np.concatenate(list(self.clouds)), self.config)
        t2 = time.perf_counter()
        ms = {"registration": 1e3 * (t1 - t0), "clustering": 1e3 * (t2 - t1)}
        ms["total"] = ms["registration"] + ms["clustering"]
        return chairs, ms


def _baseline_line(stamp_s: float, chairs: list[Any]) -> dict[str, Any]:
    return {"stamp": float(stamp_s), "chairs": [
        {"position": [float(v) for v in c.position_m], "yaw": 0.0, "score": float(c.points),
         "parts": []} for c in chairs]}


def _baseline_memory_child(paths: list[str], config: PipelineConfig, max_frames: int,
                           queue: Any) -> None:
    """Child process: the baseline alone over the recordings; reports its maxrss (MB)."""
    from chair_perception.tools.frames import FrameRunner

    base = _Baseline(config)
    for p in paths:
        base.reset()
        for _, ex in FrameRunner(p, config, max_frames=max_frames, run_pipeline=False):
            base(ex.points_optical, ex.T_odom_base)
    queue.put(_own_peak_mb())


def baseline_peak_memory_mb(paths: list[Path], config: PipelineConfig,
                            max_frames: int) -> float | None:
    """Peak memory of a fresh process that runs only the baseline (None if it fails)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    proc = ctx.Process(target=_baseline_memory_child,
                       args=([str(p) for p in paths], config, max_frames, q))
    proc.start()
    try:
        value = q.get(timeout=600)
    except Exception:  # the figure is optional; report it as missing
        value = None
    proc.join(timeout=30)
    return value


def run_bench(targets: list[tuple[str, Path]], config: PipelineConfig, *, max_frames: int = 0,
              quality: bool = True, progress: bool = True) -> dict[str, Any]:
    """Run pipeline and baseline over ``targets``; returns every figure (see module doc)."""
    from chair_perception.core.ground_truth import load_ground_truth
    from chair_perception.core.pipeline import Pipeline
    from chair_perception.tools.detect import frame_to_json
    from chair_perception.tools.frames import FrameRunner, warmup

    t_warm = time.perf_counter()
    warmup(config.preprocessor.shape_factor_threads)
    warm_s = time.perf_counter() - t_warm
    rss_start = _maxrss_mb()
    stage_ms: dict[str, list[float]] = {}
    base_ms: dict[str, list[float]] = {}
    read_ms: list[float] = []
    per_rec: list[dict[str, Any]] = []
    scores: list[Any] = []
    base_scores: list[Any] = []
    drops: dict[str, int] = {}
    voxel_counts: list[int] = []
    load0 = os.getloadavg()
    t_all = time.perf_counter()
    for name, path in targets:
        pipeline = Pipeline(config)
        baseline = _Baseline(config)
        runner = FrameRunner(path, config, pipeline=pipeline, max_frames=max_frames)
        lines, base_lines = [], []
        totals, btotals = [], []
        t0 = time.perf_counter()
        for result, ex in runner:
            for k, v in result.timings_ms.items():
                stage_ms.setdefault(k, []).append(v)
            totals.append(result.timings_ms["total"])
            read_ms.append(ex.read_ms)
            voxel_counts.append(len(result.voxels))
            chairs, bms = baseline(ex.points_optical, ex.T_odom_base)
            for k, v in bms.items():
                base_ms.setdefault(k, []).append(v)
            btotals.append(bms["total"])
            if quality:
                lines.append(frame_to_json(result))
                base_lines.append(_baseline_line(result.stamp_s, chairs))
        for k, v in runner.drops.items():
            drops[k] = drops.get(k, 0) + v
        n = len(totals)
        rec = {"name": name, "frames": n, "wall_s": time.perf_counter() - t0,
               "pipeline_fps": 1e3 * n / max(sum(totals), 1e-9),
               "baseline_fps": 1e3 * n / max(sum(btotals), 1e-9)}
        truth_path = Path(path) / "ground_truth.json"
        if quality and truth_path.is_file() and n:
            from chair_perception.tools.evaluate import evaluate_scene

            truth = load_ground_truth(truth_path)
            scores.append(evaluate_scene(name, lines, truth))
            base_scores.append(evaluate_scene(name, base_lines, truth))
        per_rec.append(rec)
        if progress:
            print(f"bench: {name}: {n} frames, pipeline {rec['pipeline_fps']:.1f} fps, "
                  f"baseline {rec['baseline_fps']:.1f} fps ({rec['wall_s']:.1f} s wall)",
                  file=sys.stderr, flush=True)
    wall_s = time.perf_counter() - t_all
    frames = sum(r["frames"] for r in per_rec)
    rss_end = _maxrss_mb()
    out: dict[str, Any] = {
        "frames": frames, "recordings": per_rec, "wall_s": wall_s, "warmup_s": warm_s,
        "stages": {k: _stats(v) for k, v in stage_ms.items()},
        "baseline_stages": {k: _stats(v) for k, v in base_ms.items()},
        "read_decode": _stats(read_ms),
        "pipeline_fps": 1e3 * frames / max(sum(stage_ms.get("total", [])), 1e-9),
        "baseline_fps": 1e3 * frames / max(sum(base_ms.get("total", [])), 1e-9),
        "stage_share": {k: sum(v) / max(sum(stage_ms.get("total", [])), 1e-9)
                        for k, v in stage_ms.items() if k != "total"},
        "peak_rss_mb": rss_end, "rss_after_warmup_mb": rss_start,
        "voxels_per_frame_median": float(np.median(voxel_counts)) if voxel_counts else 0.0,
        "drops": drops, "loadavg_start": load0, "loadavg_end": os.getloadavg(),
        "cpus": os.cpu_count(),
    }
    out["ratio"] = out["pipeline_fps"] / max(out["baseline_fps"], 1e-9)
    if quality and scores:
        from chair_perception.tools.evaluate import SceneScore

        def overall(ss: list[Any]) -> dict[str, Any]:
            total = SceneScore("overall")
            for s in ss:
                total.merge(s)
            return total.summary()

        out["quality"] = {"scenes": [s.summary() for s in scores], "overall": overall(scores)}
        out["baseline_quality"] = {"scenes": [s.summary() for s in base_scores],
                                   "overall": overall(base_scores)}
    return out


def _config_line(config: PipelineConfig) -> str:
    f = ", ".join(f"{c.part_type} N={c.num_particles} M={c.max_parts}"
                  + (f" per {c.tile_size_m:g} m tile" if c.tile_size_m > 0 else "")
                  for c in config.part_filters)
    w = "×".join(str(v) for v in config.preprocessor.window_voxels)
    return (f"{f}; window {w}; K={config.preprocessor.accumulate_clouds}; "
            f"{config.preprocessor.shape_factor_threads} numba threads")


def report(fig: dict[str, Any], config: PipelineConfig, memory_baseline_mb: float | None) -> str:
    """The printed table."""
    rows = []
    rows.append(f"bench: {fig['frames']} frames from {len(fig['recordings'])} recordings; "
                f"{_config_line(config)}")
    rows.append(f"machine: {fig['cpus']} cpus, load average "
                f"{' '.join(f'{v:.2f}' for v in fig['loadavg_start'])} at start, "
                f"{' '.join(f'{v:.2f}' for v in fig['loadavg_end'])} at end")
    head = f"{'stage':<26}{'median ms':>10}{'p95 ms':>9}{'mean ms':>9}{'share':>7}"
    rows += ["", "offline pipeline", head, "-" * len(head)]
    order = [*PIPELINE_STAGES,
             *sorted(k for k in fig["stages"] if k.startswith("part_filter_")),
             "verification", "chair_map"]
    order += [k for k in fig["stages"] if k not in order and k != "total"]
    for k in order:
        if k not in fig["stages"]:
            continue
        s = fig["stages"][k]
        rows.append(f"{k:<26}{s['median_ms']:>10.2f}{s['p95_ms']:>9.2f}{s['mean_ms']:>9.2f}"
                    f"{100 * fig['stage_share'].get(k, 0):>6.1f}%")
    s = fig["stages"].get("total", _stats([]))
    rows.append(f"{'total':<26}{s['median_ms']:>10.2f}{s['p95_ms']:>9.2f}{s['mean_ms']:>9.2f}"
                f"{100.0:>6.1f}%")
    rows += ["", "plain baseline (same clouds, same run)", head, "-" * len(head)]
    btot = sum(v["mean_ms"] for k, v in fig["baseline_stages"].items() if k != "total")
    for k in (*BASELINE_STAGES, "total"):
        s = fig["baseline_stages"].get(k, _stats([]))
        share = 100.0 if k == "total" else 100 * s["mean_ms"] / max(btot, 1e-9)
        rows.append(f"{k:<26}{s['median_ms']:>10.2f}{s['p95_ms']:>9.2f}{s['mean_ms']:>9.2f}"
                    f"{share:>6.1f}%")
    r = fig["read_decode"]
    rows += ["", f"reading + decoding the recording (both): median {r['median_ms']:.2f} ms, "
             f"p95 {r['p95_ms']:.2f} ms a frame (not in the figures above)"]
    rows.append(f"median voxels a frame: {fig['voxels_per_frame_median']:.0f}; "
                f"dropped clouds: {fig['drops'] or 'none'}")
    mem_b = "n/a" if memory_baseline_mb is None else f"{memory_baseline_mb:.0f} MB"
    rows += ["", f"{'':<26}{'pipeline':>12}{'baseline':>12}",
             f"{'frames per second':<26}{fig['pipeline_fps']:>12.1f}{fig['baseline_fps']:>12.1f}",
             f"{'peak memory (maxrss)':<26}{fig['peak_rss_mb']:>9.0f} MB{mem_b:>12}",
             "  (pipeline: the bench process's peak, recording reader and baseline included; "
             "baseline: a process running only it)",
             f"  of which imports and warm-up: {fig['rss_after_warmup_mb']:.0f} MB; growth "
             f"over the run: {fig['peak_rss_mb'] - fig['rss_after_warmup_mb']:.0f} MB",
             f"speed ratio pipeline/baseline: {fig['ratio']:.3f} "
             f"(the baseline is {1 / max(fig['ratio'], 1e-9):.1f}× faster)"]
    ok_fps = fig["pipeline_fps"] >= TARGET_FPS
    ok_ratio = fig["ratio"] >= TARGET_RATIO
    rows += ["", "targets (issue 7):",
             f"  pipeline >= {TARGET_FPS:.0f} frames/s: {fig['pipeline_fps']:.1f} -> "
             f"{'met' if ok_fps else 'NOT met'}",
             f"  pipeline >= {TARGET_RATIO:.0f}× the baseline's speed: {fig['ratio']:.3f}× -> "
             f"{'met' if ok_ratio else 'NOT met'}"]
    if not (ok_fps and ok_ratio):
        shares = sorted(fig["stage_share"].items(), key=lambda kv: -kv[1])
        costly = ", ".join(f"{k} {100 * v:.0f}% ({fig['stages'][k]['mean_ms']:.1f} ms)"
                           for k, v in shares[:4])
        rows.append(f"  where the time goes (mean ms a frame): {costly}")
        budget = 1e3 / TARGET_FPS
        rows.append(f"  budget at {TARGET_FPS:.0f} fps: {budget:.1f} ms a frame; the pipeline "
                    f"takes {fig['stages']['total']['mean_ms']:.1f} ms on average")
    if "quality" in fig:
        from chair_perception.tools.evaluate import table

        rows += ["", "quality, pipeline (evaluate's figures: chair map against ground truth)",
                 table([*fig["quality"]["scenes"], fig["quality"]["overall"]])]
        rows += ["", "quality, baseline (per-frame clusters; it has no yaw and no parts)",
                 table([fig["baseline_quality"]["overall"]])]
    return "\n".join(rows)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("suite", nargs="?", type=Path, default=None,
                        help="suite folder (default data/suite) or one recording")
    parser.add_argument("--frames", type=int, default=0, metavar="N",
                        help="at most N frames a recording (0 = all)")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT",
                        help="write every figure as JSON")
    parser.add_argument("--params", action="append", default=[], metavar="FILE",
                        help="parameter YAML overriding the nodes' files (repeatable)")
    parser.add_argument("--as-configured", action="store_true",
                        help="the package's parameters as they are, not the paper's N, M, window")
    parser.add_argument("--no-quality", action="store_true",
                        help="skip the quality figures (evaluate)")
    parser.add_argument("--no-baseline-memory", action="store_true",
                        help="skip the child process measuring the baseline's peak memory")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    from chair_perception.tools.detect import add_threads_argument

    add_threads_argument(parser)
    graph = parser.add_argument_group("graph timing (the live graph, node processes)")
    graph.add_argument("--graph", action="store_true",
                       help="time the live graph instead of the offline pipeline")
    graph.add_argument("--rate", type=float, default=15.0, help="camera rate, Hz (graph)")
    graph.add_argument("--duration", type=float, default=40.0,
                       help="seconds of measurement (graph)")
    graph.add_argument("--scene", default="cafeteria", help="camera_sim scene (graph)")
    graph.add_argument("--bag", type=Path, default=None,
                       help="replay this recording with bag_player instead of camera_sim "
                       "(graph; its own frame rate)")
    graph.add_argument("--domain-id", type=int, default=None,
                       help="ROS_DOMAIN_ID of the graph (default: a free one at random)")
    graph.add_argument("--repeat", type=int, default=1, metavar="N",
                       help="run the graph N times, one process a run, and print the median, "
                       "minimum and maximum of the runs' figures (graph)")


def run(args: argparse.Namespace) -> int:
    from chair_perception.errors import BagError, ChairPerceptionError
    from chair_perception.tools.detect import load_pipeline_config

    if args.graph:
        from chair_perception.tools.bench_graph import run_graph_bench

        return run_graph_bench(args)
    if args.frames < 0:
        print("bench: --frames must be >= 0", file=sys.stderr)
        return 2
    try:
        config = load_pipeline_config(args.params).with_threads(args.threads)
        if not args.as_configured:
            config = paper_parameters(config)
        targets = recordings(args.suite or Path("data") / "suite")
        fig = run_bench(targets, config, max_frames=args.frames, quality=not args.no_quality,
                        progress=not args.quiet)
    except (ChairPerceptionError, BagError, ValueError, OSError) as exc:
        print(f"bench: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    if fig["frames"] == 0:
        print(f"bench: no cloud could be processed (dropped: {fig['drops'] or 'none'})",
              file=sys.stderr)
        return 1
    mem_b = None
    if not args.no_baseline_memory:
        mem_b = baseline_peak_memory_mb([p for _, p in targets], config, args.frames)
    fig["baseline_peak_rss_mb"] = mem_b
    fig["config"] = _config_line(config)
    print(report(fig, config, mem_b))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(fig, indent=1, default=float) + "\n", encoding="utf-8")
    return 0
