"""The live graph's latency and drops at a camera rate (``chair-perception bench --graph``).

Starts the graph with the launcher (:func:`chair_perception.tools.launch.run_graph`: every node
its own process, camera_sim as the source at ``--rate`` Hz, every other node on sim time) on a
private ``ROS_DOMAIN_ID``, and listens in the same process, on its own thread, to
``/clock``, ``/camera/points``, ``/voxels``, ``/parts/<type>``, ``/chairs`` and
``/diagnostics``.

Latency, and why it is measured this way: ``/chairs`` copies the stamp of the cloud it comes
from, and that stamp is sim time. camera_sim is the clock source: on every tick of its wall
timer it publishes ``/clock`` with the tick's sim time, then the odometry, and on every
second tick the cloud with the same stamp. So the wall time at which the ``/clock`` message
carrying stamp ``s`` arrives here is when the cloud of stamp ``s`` was sent, to within the
delivery time of a tiny message — and it stays right when the simulator's timer runs late
(its sim time then lags the wall clock, and a fixed sim-to-wall offset would count the lag
as latency). End-to-end latency of a frame = arrival (wall, monotonic) of the ``/chairs``
message with stamp ``s`` − arrival of ``/clock`` = ``s``. Comparing with the ``/clock`` value
at arrival instead would quantise to the clock period (33 ms at 15 Hz × 2); it is printed
too, as a check. The arrival of the cloud itself here is reported as well (it includes
moving ~400 kB to one more subscriber).

Drops: per stage, the stamps that reached the previous topic but never the next one
(camera → voxels → each part type → chairs), and every node's counters from
``/diagnostics`` at the end (overrun, no_odometry, superseded, ...). Measurement starts a
settling time after the first ``/chairs`` message (the nodes warm their numba kernels at
start), and lasts ``--duration`` seconds.

What else ran: the machine's CPU over the same window (``/proc/stat``) is split into the
graph's node processes, this benchmark's own listener, everything else, and the time the
hypervisor of a virtual machine took from it (steal). On two cores a run's drops move more
with what else ran than with the code, so a run without that figure cannot be compared with
another. ``--repeat N`` runs the graph N times, one process a run, and prints each run's
figures and their median, minimum and maximum.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

#: Targets of issue 7 (live graph).
TARGET_P95_MS = 150.0
SETTLE_S = 3.0
#: camera_sim's start_time_s (config/camera_sim.yaml): the stamp of frame 0.
START_NS = 1_000_000_000
STARTUP_BUDGET_S = 60.0


def header_stamp_ns(serialized: bytes) -> int:
    """The ``header.stamp`` (ns) of a serialized message whose first field is a
    ``std_msgs/Header`` (CDR: a 4-byte encapsulation header, then the stamp's int32 seconds
    and uint32 nanoseconds in the byte order it names), read without deserializing the rest:
    the listener times clouds and voxels of up to a megabyte, and turning each into Python
    objects cost it 0.04 of a core, taken from the graph it measures."""
    if len(serialized) < 12:
        raise ValueError(f"a serialized message of {len(serialized)} bytes has no header stamp")
    order = "<" if serialized[1] & 1 else ">"
    sec, nanosec = struct.unpack_from(order + "iI", serialized, 4)
    return sec * 1_000_000_000 + nanosec


class _Listener:
    """Subscriptions and their wall-clock arrival times (one rclpy node, own thread). The
    clouds, voxels and part tables are taken serialized (:func:`header_stamp_ns`)."""

    def __init__(self, part_types: tuple[str, ...]) -> None:
        import rclpy.executors
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import PointCloud2

        from chair_perception.nodes.common import OUTPUT_QOS, SENSOR_QOS, EventsExecutor

        self.node = Node("bench_graph_listener")
        self.lock = threading.Lock()
        self.clock_arrival: dict[int, float] = {}
        self.arrivals: dict[str, dict[int, float]] = {"camera": {}, "voxels": {}, "chairs": {}}
        self.clock_at_chairs: dict[int, int] = {}
        self.last_clock_ns = 0
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.first_chairs_wall: float | None = None
        self.part_types = part_types
        for t in part_types:
            self.arrivals[f"parts/{t}"] = {}
        clock_qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        n = self.node
        n.create_subscription(Clock, "/clock", self._on_clock, clock_qos)
        n.create_subscription(PointCloud2, "camera/points", self._stamp_cb("camera"), SENSOR_QOS,
                              raw=True)
        n.create_subscription(PointCloud2, "voxels", self._stamp_cb("voxels"), OUTPUT_QOS,
                              raw=True)
        for t in part_types:
            n.create_subscription(PointCloud2, f"parts/{t}", self._stamp_cb(f"parts/{t}"),
                                  OUTPUT_QOS, raw=True)
        n.create_subscription(PoseArray, "chairs", self._on_chairs, OUTPUT_QOS)
        n.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        # The events executor costs less a message than the wait-set one: what the listener
        # spends, the graph it measures lacks.
        self._executor = (EventsExecutor() if EventsExecutor is not None
                          else rclpy.executors.SingleThreadedExecutor())
        self._executor.add_node(n)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._stop = threading.Event()

    @staticmethod
    def _ns(stamp: Any) -> int:
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)

    def _on_clock(self, msg: Any) -> None:
        now = time.monotonic()
        ns = self._ns(msg.clock)
        with self.lock:
            self.clock_arrival.setdefault(ns, now)
            self.last_clock_ns = ns

    def _stamp_cb(self, key: str) -> Any:
        def cb(serialized: bytes) -> None:
            now = time.monotonic()
            try:
                ns = header_stamp_ns(serialized)
            except ValueError:
                return  # not a message of the graph's: no stamp to time
            with self.lock:
                self.arrivals[key].setdefault(ns, now)
        return cb

    def _on_chairs(self, msg: Any) -> None:
        now = time.monotonic()
        ns = self._ns(msg.header.stamp)
        with self.lock:
            self.arrivals["chairs"].setdefault(ns, now)
            self.clock_at_chairs.setdefault(ns, self.last_clock_ns)
            if self.first_chairs_wall is None:
                self.first_chairs_wall = now

    def _on_diag(self, msg: Any) -> None:
        with self.lock:
            for st in msg.status:
                self.diagnostics[st.hardware_id or st.name] = {kv.key: kv.value
                                                               for kv in st.values}

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.1)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._executor.remove_node(self.node)
        self.node.destroy_node()


def node_cpu_s(parent: int | None = None) -> dict[str, float]:
    """CPU seconds (user + system) so far of each node process started by ``parent`` (this
    process by default), by its node name (``__node:=NAME``); read from ``/proc``, so empty
    where there is none (not Linux)."""
    parent = os.getpid() if parent is None else parent
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    out: dict[str, float] = {}
    proc = Path("/proc")
    for d in proc.iterdir() if proc.is_dir() else ():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()  # from the state on (a name has spaces)
            if int(fields[1]) != parent:
                continue
            args = (d / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue  # ended meanwhile, or not ours to read
        name = next((a[len(b"__node:="):].decode() for a in args if a.startswith(b"__node:=")),
                    None)
        if name:
            out[name] = (int(fields[11]) + int(fields[12])) / tick  # utime + stime
    return out


def machine_cpu_s() -> tuple[float, float] | None:
    """CPU seconds so far of the whole machine, all cores: (busy, stolen), from ``/proc/stat``
    (busy: user, nice, system, irq and softirq time; stolen: the hypervisor's steal time);
    None where there is none (not Linux)."""
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
        tick = os.sysconf("SC_CLK_TCK")
        v = [int(x) for x in first[1:9]]
    except (OSError, ValueError, IndexError, AttributeError):
        return None
    if first[0] != "cpu" or len(v) < 8:
        return None
    user, nice, system, _idle, _iowait, irq, softirq, steal = v[:8]
    return (user + nice + system + irq + softirq) / tick, steal / tick


def machine_share(before: tuple[float, tuple[float, float] | None, float],
                  after: tuple[float, tuple[float, float] | None, float],
                  node_cores: dict[str, float]) -> dict[str, float] | None:
    """The machine's CPU over a window, cores: ``busy`` (every process), ``graph_nodes``
    (``node_cores`` summed), ``bench`` (this process), ``other`` (the rest of the busy time)
    and ``steal``. ``before`` / ``after``: (monotonic s, :func:`machine_cpu_s`, this process's
    CPU s) at the window's ends; None without ``/proc/stat``."""
    (t0, m0, p0), (t1, m1, p1) = before, after
    if m0 is None or m1 is None or t1 <= t0:
        return None
    dt = t1 - t0
    busy = (m1[0] - m0[0]) / dt
    nodes = float(sum(node_cores.values()))
    bench = (p1 - p0) / dt
    return {"busy": busy, "graph_nodes": nodes, "bench": bench,
            "other": max(0.0, busy - nodes - bench), "steal": (m1[1] - m0[1]) / dt}


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def analyse(listener: _Listener, t_from: float, t_to: float, rate_hz: float,
            source: str = "sim") -> dict[str, Any]:
    """Latency and drop figures of the clouds sent in the wall window [t_from, t_to)."""
    with listener.lock:
        clock = dict(listener.clock_arrival)
        arr = {k: dict(v) for k, v in listener.arrivals.items()}
        clock_at = dict(listener.clock_at_chairs)
        diag = {k: dict(v) for k, v in listener.diagnostics.items()}
    # The clouds of the window: every clock tick is an odometry sample, every second (the
    # camera's odom_rate_multiple) one also a cloud, on the grid start + k / rate.
    cam = arr["camera"]
    period_ns = 1e9 / rate_hz
    sent = sorted(ns for ns, w in clock.items() if t_from <= w < t_to)
    frame_stamps = []
    if source == "sim":
        for ns in sent:
            k = (ns - START_NS) / period_ns
            if abs(k - round(k)) * period_ns < 1e6:
                frame_stamps.append(ns)
        sent_at = clock
    else:
        # A replayed bag: /clock is the player's own, not a tick a frame; the cloud's
        # arrival here is its sending time.
        frame_stamps = sorted(ns for ns, w in cam.items() if t_from <= w < t_to)
        sent_at = cam
    latency = [1e3 * (arr["chairs"][ns] - sent_at[ns]) for ns in frame_stamps
               if ns in arr["chairs"] and ns in sent_at]
    from_cloud = [1e3 * (arr["chairs"][ns] - cam[ns]) for ns in frame_stamps
                  if ns in arr["chairs"] and ns in cam]
    latency_clock = [1e-6 * (clock_at[ns] - ns) for ns in frame_stamps if ns in clock_at]
    cam_latency = [1e3 * (cam[ns] - sent_at[ns]) for ns in frame_stamps
                   if ns in cam and ns in sent_at]
    stage_latency = {}
    for key in arr:
        if key in ("camera", "chairs"):
            continue
        v = [1e3 * (arr[key][ns] - sent_at[ns]) for ns in frame_stamps
             if ns in arr[key] and ns in sent_at]
        stage_latency[key] = {"median_ms": _pct(v, 50), "p95_ms": _pct(v, 95), "n": len(v)}
    chain = ["voxels", *[f"parts/{t}" for t in listener.part_types], "chairs"]
    reached = {k: sum(1 for ns in frame_stamps if ns in arr[k]) for k in ["camera", *chain]}
    lost: dict[str, int] = {}
    prev_set = set(frame_stamps)
    lost["voxel_preprocessor (sent -> /voxels)"] = sum(1 for ns in prev_set
                                                       if ns not in arr["voxels"])
    vox = {ns for ns in prev_set if ns in arr["voxels"]}
    for t in listener.part_types:
        lost[f"part_filter_{t} (/voxels -> /parts/{t})"] = sum(
            1 for ns in vox if ns not in arr[f"parts/{t}"])
    allparts = {ns for ns in vox
                if all(ns in arr[f"parts/{t}"] for t in listener.part_types)}
    lost["structure_verifier (all parts -> /chairs)"] = sum(
        1 for ns in allparts if ns not in arr["chairs"])
    span = (t_to - t_from)
    return {
        "window_s": span,
        "frames_sent": len(frame_stamps),
        "camera_rate_hz": len(frame_stamps) / span if span > 0 else 0.0,
        "chairs_rate_hz": reached["chairs"] / span if span > 0 else 0.0,
        "frames_reaching": reached,
        "latency_ms": {"median": _pct(latency, 50), "p95": _pct(latency, 95),
                       "max": max(latency) if latency else float("nan"), "n": len(latency)},
        "latency_from_cloud_sent_ms": {"median": _pct(from_cloud, 50),
                                       "p95": _pct(from_cloud, 95), "n": len(from_cloud)},
        "latency_vs_clock_at_arrival_ms": {"median": _pct(latency_clock, 50),
                                           "p95": _pct(latency_clock, 95)},
        "source": source,
        "cloud_delivery_ms": {"median": _pct(cam_latency, 50), "p95": _pct(cam_latency, 95)},
        "stage_arrival_ms": stage_latency,
        "lost_by_stage": lost,
        "diagnostics": diag,
    }


_DROP_KEYS = ("overrun", "no_odometry", "stale", "superseded", "incomplete", "late_parts",
              "old_stamp", "bad_cloud", "bad_voxels", "bad_parts", "resets", "processed",
              "late_ticks")


def report(fig: dict[str, Any], rate_hz: float) -> str:
    lat = fig["latency_ms"]
    sim = fig.get("source", "sim") == "sim"
    start = "stamp" if sim else "sent"
    src = f"camera_sim asked for {rate_hz:g} Hz" if sim else "bag_player replaying a recording"
    fc = fig["latency_from_cloud_sent_ms"]
    rows = [f"graph timing: {src}, {fig['window_s']:.0f} s measured "
            f"(domain {fig.get('domain_id')}); machine load {fig.get('loadavg')}",
            f"frames sent {fig['frames_sent']} ({fig['camera_rate_hz']:.2f} Hz wall), /chairs "
            f"{fig['frames_reaching']['chairs']} ({fig['chairs_rate_hz']:.2f} Hz)",
            "",
            f"{'end-to-end latency (cloud ' + start + ' -> /chairs)':<46}median "
            f"{lat['median']:7.1f} ms   p95 {lat['p95']:7.1f} ms   max {lat['max']:7.1f} ms"
            f"   ({lat['n']} frames)"]
    if sim:
        rows += [f"{'  from the cloud sent (render time excluded)':<46}median "
                 f"{fc['median']:7.1f} ms   p95 {fc['p95']:7.1f} ms   ({fc['n']} frames)",
                 f"{'  in sim time (/clock at arrival - stamp)':<46}median "
                 f"{fig['latency_vs_clock_at_arrival_ms']['median']:7.1f} ms   p95 "
                 f"{fig['latency_vs_clock_at_arrival_ms']['p95']:7.1f} ms",
                 f"{'  stamp -> cloud here (camera_sim render)':<46}median "
                 f"{fig['cloud_delivery_ms']['median']:7.1f} ms   p95 "
                 f"{fig['cloud_delivery_ms']['p95']:7.1f} ms"]
    for k, v in fig["stage_arrival_ms"].items():
        rows.append(f"{'  cloud ' + start + ' -> /' + k:<46}median {v['median_ms']:7.1f} ms"
                    f"   p95 {v['p95_ms']:7.1f} ms   ({v['n']} frames)")
    rows += ["", "frames lost between topics (stamps that reached one topic, not the next):"]
    rows += [f"  {k:<48}{v:>6}" for k, v in fig["lost_by_stage"].items()]
    rows += ["", "node counters from /diagnostics (at the end of the run):"]
    for node, values in sorted(fig["diagnostics"].items()):
        kv = [f"{k}={values[k]}" for k in _DROP_KEYS if k in values]
        rates = [f"{k}={v}" for k, v in values.items() if k.endswith("rate_hz")]
        pm = values.get("processing_ms_median"), values.get("processing_ms_p95")
        proc = f" processing median/p95 {pm[0]}/{pm[1]} ms" if pm[0] else ""
        rows.append(f"  {node}: {' '.join(kv + rates) or '-'}{proc}")
    cores = fig.get("node_cpu_cores")
    if cores:
        rows += ["", f"CPU of each node over the measured window, cores (of {os.cpu_count()}):",
                 "  " + "  ".join(f"{n} {c:.3f}" for n, c in cores.items())
                 + f"  total {sum(cores.values()):.2f}"]
    m = fig.get("machine_cpu_cores")
    if m:
        rows.append(f"  the machine: busy {m['busy']:.2f} = graph nodes {m['graph_nodes']:.2f} "
                    f"+ this benchmark {m['bench']:.2f} + other processes {m['other']:.2f}; "
                    f"taken by the hypervisor (steal) {m['steal']:.2f}")
    lost_total = sum(fig["lost_by_stage"].values())
    ok_rate = fig["frames_sent"] > 0 and lost_total == 0 and (
        not sim or fig["camera_rate_hz"] >= 0.95 * rate_hz)
    if sim and fig["camera_rate_hz"] < 0.95 * rate_hz:
        rows.append(f"  camera_sim itself delivered {fig['camera_rate_hz']:.1f} of {rate_hz:g} Hz "
                    "(its ray casting shares the two cores); sim time ran slow accordingly")
    ok_lat = lat["p95"] < TARGET_P95_MS
    rows += ["", "targets (issue 7):",
             f"  keeps up with {rate_hz:g} Hz, no drops: {lost_total} frames lost -> "
             f"{'met' if ok_rate else 'NOT met'}",
             f"  p95 latency < {TARGET_P95_MS:.0f} ms: {lat['p95']:.1f} ms -> "
             f"{'met' if ok_lat else 'NOT met'}"]
    return "\n".join(rows)


#: A run's figures that decide the targets, in the order of :func:`summary_report`'s columns.
RUN_FIGURES = ("frames_lost", "chairs_reached", "latency_p95_ms", "latency_median_ms",
               "graph_nodes_cores", "other_cores", "steal_cores")


def run_figures(fig: dict[str, Any]) -> dict[str, float]:
    """One run's :data:`RUN_FIGURES`: frames lost, clouds reaching ``/chairs``, p95 and median
    latency, the graph nodes' CPU and what else the machine ran (NaN where not measured)."""
    m = fig.get("machine_cpu_cores") or {}
    return {"frames_lost": float(sum(fig["lost_by_stage"].values())),
            "chairs_reached": float(fig["frames_reaching"]["chairs"]),
            "latency_p95_ms": float(fig["latency_ms"]["p95"]),
            "latency_median_ms": float(fig["latency_ms"]["median"]),
            "graph_nodes_cores": float(sum((fig.get("node_cpu_cores") or {}).values())),
            "other_cores": float(m.get("other", float("nan"))),
            "steal_cores": float(m.get("steal", float("nan")))}


def run_summary(figs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Median, minimum and maximum over runs of each of :func:`run_figures`."""
    rows = [run_figures(f) for f in figs]
    out: dict[str, dict[str, float]] = {}
    for key in RUN_FIGURES if rows else ():
        v = np.array([r[key] for r in rows])
        out[key] = {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}
    return out


def summary_report(figs: list[dict[str, Any]], rate_hz: float) -> str:
    """One line a run and the median / min / max over them (:func:`run_summary`)."""
    def line(label: str, lost: float, reached: float, p95: float, med: float, nodes: float,
             other: float, steal: float) -> str:
        return (f"{label:<8}{lost:>6.0f}{reached:>9.0f}{p95:>10.0f}{med:>10.0f}{nodes:>8.2f}"
                f"{other:>8.2f}{steal:>8.2f}")

    runs = [run_figures(f) for f in figs]
    summary = run_summary(figs)
    rows = [f"graph timing, {len(figs)} runs (one process each):",
            f"{'run':<8}{'lost':>6}{'/chairs':>9}{'p95 ms':>10}{'med ms':>10}{'nodes':>8}"
            f"{'other':>8}{'steal':>8}"]
    rows += [line(str(i), *(r[k] for k in RUN_FIGURES)) for i, r in enumerate(runs, start=1)]
    rows += [line(stat, *(summary[k][stat] for k in RUN_FIGURES))
             for stat in ("median", "min", "max")]
    lost = summary["frames_lost"]
    p95 = summary["latency_p95_ms"]
    no_drop = sum(1 for r in runs if r["frames_lost"] == 0)
    fast = sum(1 for r in runs if r["latency_p95_ms"] < TARGET_P95_MS)
    rows += ["(nodes, other, steal: cores over the measured window; other: every process but "
             "the graph's and this benchmark's)",
             "", "targets (issue 7), over the runs:",
             f"  keeps up with {rate_hz:g} Hz, no drops: {lost['min']:.0f}-{lost['max']:.0f} "
             f"frames lost -> met in {no_drop} of {len(figs)} runs",
             f"  p95 latency < {TARGET_P95_MS:.0f} ms: median of the runs {p95['median']:.1f} ms"
             f" -> met in {fast} of {len(figs)} runs"]
    return "\n".join(rows)


def _repeat_graph_bench(args: argparse.Namespace) -> int:
    """``bench --graph --repeat N``: N runs, each a ``bench --graph`` process of its own (its
    report printed as it ends), then :func:`summary_report`."""
    import subprocess

    figs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench_graph_runs_") as tmp:
        for i in range(args.repeat):
            out = Path(tmp) / f"run_{i}.json"
            argv = ["bench", "--graph", "--rate", repr(float(args.rate)), "--duration",
                    repr(float(args.duration)), "--scene", str(args.scene), "--json", str(out)]
            if getattr(args, "bag", None):
                argv += ["--bag", str(args.bag)]
            for f in args.params:
                argv += ["--params", str(f)]
            print(f"bench: run {i + 1} of {args.repeat}", file=sys.stderr, flush=True)
            code = subprocess.run([sys.executable, "-m", "chair_perception.tools.cli", *argv],
                                  check=False).returncode
            if code != 0 or not out.exists():
                print(f"bench: run {i + 1} of {args.repeat} failed (exit code {code})",
                      file=sys.stderr)
                return code or 1
            figs.append(json.loads(out.read_text()))
            print(flush=True)
    print(summary_report(figs, args.rate))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"runs": figs, "summary": run_summary(figs)},
                                              indent=1, default=float) + "\n")
    return 0


def run_graph_bench(args: argparse.Namespace) -> int:
    """``bench --graph``: start, listen, stop, print (exit code 0, or 2 for bad input)."""
    import rclpy

    from chair_perception.tools import launch
    from chair_perception.tools.detect import load_pipeline_config

    if args.rate <= 0 or args.duration <= 0:
        print("bench: --rate and --duration must be > 0", file=sys.stderr)
        return 2
    repeat = int(getattr(args, "repeat", 1))
    if repeat < 1:
        print(f"bench: --repeat must be >= 1, got {repeat}", file=sys.stderr)
        return 2
    if repeat > 1:
        if args.domain_id is not None:
            print("bench: --domain-id is for one run; --repeat gives each run a free one",
                  file=sys.stderr)
            return 2
        return _repeat_graph_bench(args)
    domain = args.domain_id if args.domain_id is not None else \
        random.SystemRandom().randint(100, 230)
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    part_types = load_pipeline_config(args.params).part_types
    bag = getattr(args, "bag", None)
    ns = argparse.Namespace(graph=None, bag=str(bag) if bag else None,
                            scene=None if bag else args.scene, seed=None, rate=1.0,
                            loop=False, record=None, params=list(args.params),
                            realtime=True)  # timing: the recording's clock, never held
    specs = launch.plan(ns)
    run_s = STARTUP_BUDGET_S + SETTLE_S + args.duration + 10.0
    for s in specs:
        # (with a bag, the plan has the player wait for the nodes' warm-up)
        if s.source and not bag:
            s.extra += ["-p", f"frame_rate_hz:={float(args.rate)}",
                        "-p", f"duration_s:={run_s + 30.0}", "-p", "markers_period_s:=0.0"]
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # the launcher has Ctrl-C
    listener = _Listener(part_types)
    listener.start()
    log = tempfile.NamedTemporaryFile("w", prefix="bench_graph_", suffix=".log", delete=False)
    print(f"bench: graph of {len(specs)} node processes on ROS_DOMAIN_ID {domain}; node output "
          f"in {log.name}", file=sys.stderr, flush=True)
    window: dict[str, float] = {}

    cpu: list[tuple[float, dict[str, float]]] = []  # (monotonic s, node -> CPU s)
    machine: list[tuple[float, tuple[float, float] | None, float]] = []

    def watch() -> None:
        t_start = time.monotonic()
        while time.monotonic() - t_start < STARTUP_BUDGET_S + SETTLE_S + args.duration + 5:
            first = listener.first_chairs_wall
            if first is not None and "from" not in window:
                window["from"] = first + SETTLE_S
                window["to"] = window["from"] + args.duration
            now = time.monotonic()
            if "from" in window and len(cpu) == 0 and now >= window["from"]:
                cpu.append((now, node_cpu_s()))
                machine.append((now, machine_cpu_s(), time.process_time()))
            if "to" in window and len(cpu) == 1 and now >= window["to"]:
                cpu.append((now, node_cpu_s()))
                machine.append((now, machine_cpu_s(), time.process_time()))
            if "to" in window and now > window["to"] + 1.0:
                os.kill(os.getpid(), signal.SIGINT)  # run_graph stops every node on it
                return
            time.sleep(0.2)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        code = launch.run_graph(specs, duration_s=run_s, domain_id=domain, out=log)
    finally:
        log.close()
        listener.stop()
        rclpy.try_shutdown()
    if "from" not in window:
        problems = [ln.strip() for ln in Path(log.name).read_text().splitlines()
                    if "FATAL" in ln or "[launch] error" in ln][:3]
        print(f"bench: the graph gave no /chairs message (launcher exit code {code}); "
              f"{' | '.join(problems) or 'no error in the node output'}; see {log.name}",
              file=sys.stderr)
        return 1
    fig = analyse(listener, window["from"], window["to"], args.rate,
                  "bag" if bag else "sim")
    if len(cpu) == 2:
        (t0, a), (t1, b) = cpu
        fig["node_cpu_cores"] = {n: (b[n] - a[n]) / (t1 - t0) for n in sorted(b) if n in a}
        share = machine_share(machine[0], machine[1], fig["node_cpu_cores"])
        if share is not None:
            fig["machine_cpu_cores"] = share
    fig["domain_id"] = domain
    fig["loadavg"] = " ".join(f"{v:.2f}" for v in os.getloadavg())
    fig["launch_exit_code"] = code
    print(report(fig, args.rate))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(fig, indent=1, default=float) + "\n")
    return 0
