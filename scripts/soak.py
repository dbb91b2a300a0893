#!/usr/bin/env python3
"""Long run: loop a recording through the whole graph and watch memory, drops and detections.

Starts ``chair-perception launch --bag BAG --loop --rate R --realtime`` on a private ROS domain
(the recording's clock, never held for the graph), and from this process listens to ``/clock``
(sim time covered, loop passes), ``/chairs`` (detections a pass) and ``/diagnostics`` (every
node's counters). Every ``--sample-s`` wall seconds it reads the resident memory (``VmRSS`` in
``/proc/<pid>/status``) of every node process (the launcher's children). It stops when
``--sim-hours`` of sim time have been played (or at ``--max-wall-s``), stops the graph with
SIGINT, and reports per node: RSS at start, at the warm-up point, peak after warm-up and at the
end, and the peak growth from the warm-up point (target < 10 %); the drops by reason; the rate
the graph sustained (clouds processed / clouds played); and whether the detections of the last
complete pass match those of the first.

Not part of the test suite. Example (about 15 minutes of wall time for an hour of sim time)::

    .venv/bin/python scripts/soak.py --bag bags/single_chair_short --rate 4 --sim-hours 1 \\
        --output soak.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]

#: Diagnostic counters that are drops (by reason), across the nodes.
DROP_KEYS = ("overrun", "no_odometry", "stale", "bad_cloud", "bad_odometry", "old_stamp",
             "zero_stamp", "bad_voxels", "bad_parts", "late_parts", "superseded", "incomplete",
             "old_odometry", "late_ticks", "bag_problems")


def children(pid: int) -> list[int]:
    """Direct children of ``pid`` (from /proc/*/stat)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        # The command name is in parentheses and may hold spaces: ppid follows the last ')'.
        fields = stat[stat.rfind(")") + 2:].split()
        if len(fields) > 1 and int(fields[1]) == pid:
            out.append(int(entry))
    return out


def node_name(pid: int) -> str:
    try:
        args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return str(pid)
    for a in args:
        if a.startswith(b"__node:="):
            return a.split(b":=", 1)[1].decode()
    return " ".join(x.decode() for x in args[:4])


def rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


@dataclass
class Memory:
    samples: list[tuple[float, int]] = field(default_factory=list)  # (wall s, KiB)

    def summary(self, warmup_s: float) -> dict[str, Any]:
        if not self.samples:
            return {}
        after = [kib for t, kib in self.samples if t >= warmup_s] or [self.samples[-1][1]]
        warm = after[0]
        peak = max(after)
        return {"start_mib": round(self.samples[0][1] / 1024, 1),
                "warm_mib": round(warm / 1024, 1), "peak_mib": round(peak / 1024, 1),
                "end_mib": round(self.samples[-1][1] / 1024, 1),
                "peak_growth_pct": round(100.0 * (peak - warm) / warm, 2)}


class Listener:
    """/clock, /chairs and /diagnostics on the soak's domain."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("soak_listener", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.sim_covered_s = 0.0
        self.last_clock: float | None = None
        self.passes: list[dict[float, list[tuple[float, float, float]]]] = [{}]
        self.diag: dict[str, dict[str, str]] = {}
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(Clock, "/clock", self._on_clock, reliable)
        self.node.create_subscription(PoseArray, "/chairs", self._on_chairs, reliable)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)

    def _on_clock(self, msg: Any) -> None:
        t = msg.clock.sec + 1e-9 * msg.clock.nanosec
        if self.last_clock is not None:
            if t >= self.last_clock:
                self.sim_covered_s += t - self.last_clock
            elif self.last_clock - t > 1.0:
                self.passes.append({})  # the bag looped
        self.last_clock = t

    def _on_chairs(self, msg: Any) -> None:
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.passes[-1][round(t, 3)] = [
            (p.position.x, p.position.y, 2.0 * math.atan2(p.orientation.z, p.orientation.w))
            for p in msg.poses]

    def _on_diag(self, msg: Any) -> None:
        for st in msg.status:
            self.diag[st.name.lstrip("/")] = {kv.key: kv.value for kv in st.values}

    def spin(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def bag_clouds(bag: Path) -> tuple[int, float]:
    """Clouds in one pass of the recording, and its length in seconds."""
    sys.path.insert(0, str(REPO))
    from chair_perception.io.bags import BagReader

    with BagReader(bag, topics=["/camera/points"]) as reader:
        n = sum(1 for _ in reader.messages())
    with BagReader(bag) as reader:
        return n, (reader.end_ns - reader.start_ns) * 1e-9


def compare_passes(first: dict[float, list], last: dict[float, list]) -> dict[str, Any]:
    """Detections of two passes at the stamps both processed, and their final chair maps."""
    common = sorted(set(first) & set(last))
    same_count = sum(len(first[t]) == len(last[t]) for t in common)
    errors = []
    for t in common:
        for a in first[t]:
            if last[t]:
                errors.append(min(math.hypot(a[0] - b[0], a[1] - b[1]) for b in last[t]))
    final_first = first[max(first)] if first else []
    final_last = last[max(last)] if last else []
    return {
        "stamps_first": len(first), "stamps_last": len(last), "stamps_common": len(common),
        "same_chair_count_fraction": round(same_count / len(common), 3) if common else None,
        "max_position_diff_m": round(max(errors), 4) if errors else None,
        "final_chairs_first": len(final_first), "final_chairs_last": len(final_last),
        "final_positions_first": [[round(v, 3) for v in c] for c in final_first],
        "final_positions_last": [[round(v, 3) for v in c] for c in final_last],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", default=str(REPO / "bags" / "single_chair_short"))
    ap.add_argument("--rate", type=float, default=4.0, help="playback rate")
    ap.add_argument("--sim-hours", type=float, default=1.0, help="sim time to cover")
    ap.add_argument("--max-wall-s", type=float, default=4 * 3600.0)
    ap.add_argument("--sample-s", type=float, default=5.0, help="RSS sampling period")
    ap.add_argument("--warmup-s", type=float, default=120.0,
                    help="wall seconds after start taken as the warm-up point")
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--graph", default=None, help="graph YAML (default: the package's)")
    ap.add_argument("--output", default=None, help="write the report as JSON here")
    args = ap.parse_args(argv)
    if not Path(args.bag).exists():
        print(f"soak: {args.bag}: no such recording", file=sys.stderr)
        return 2
    domain = args.domain_id if args.domain_id is not None else \
        random.SystemRandom().randint(100, 230)
    cmd = [sys.executable, "-m", "chair_perception.tools.cli", "launch", "--bag", args.bag,
           "--loop", "--rate", str(args.rate), "--realtime", "--domain-id", str(domain)]
    if args.graph:
        cmd.insert(5, args.graph)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    log_path = Path(args.output).with_suffix(".log") if args.output else Path(os.devnull)
    log = log_path.open("w")
    print(f"soak: {' '.join(cmd)}  (log: {log_path})", flush=True)
    t_start = time.monotonic()
    launcher = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    listener = Listener(domain)
    memory: dict[str, Memory] = {}
    target_s = 3600.0 * args.sim_hours
    next_sample = 0.0
    reason = ""
    try:
        while True:
            listener.spin(0.5)
            now = time.monotonic() - t_start
            if launcher.poll() is not None:
                reason = f"launcher exited with code {launcher.returncode}"
                break
            if now >= next_sample:
                next_sample = now + args.sample_s
                for pid in children(launcher.pid):
                    name = node_name(pid)
                    kib = rss_kib(pid)
                    if kib is not None:
                        memory.setdefault(name, Memory()).samples.append((now, kib))
                print(f"soak: wall {now:7.0f} s, sim {listener.sim_covered_s:7.0f} s, "
                      f"passes {len(listener.passes)}, RSS MiB "
                      + ", ".join(f"{n} {m.samples[-1][1] / 1024:.0f}"
                                  for n, m in sorted(memory.items()) if m.samples),
                      flush=True)
            if listener.sim_covered_s >= target_s:
                reason = f"{args.sim_hours:g} h of sim time covered"
                break
            if now >= args.max_wall_s:
                reason = "wall-time limit"
                break
        listener.spin(2.0)  # the last diagnostics
    except KeyboardInterrupt:
        reason = "interrupted"
    finally:
        wall_s = time.monotonic() - t_start
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGINT)
        try:
            code = launcher.wait(timeout=60)
        except subprocess.TimeoutExpired:
            launcher.kill()
            code = launcher.wait()
        listener.close()
        log.close()

    clouds_per_pass, bag_s = bag_clouds(Path(args.bag))
    clouds_played = clouds_per_pass * listener.sim_covered_s / bag_s if bag_s > 0 else 0.0
    complete = listener.passes[1:-1] or listener.passes  # first and last complete passes
    diag = listener.diag
    pre = diag.get("voxel_preprocessor", {})
    player = diag.get("bag_player", {})
    report = {
        "command": " ".join(["chair-perception", *cmd[3:]]),
        "stopped_because": reason,
        "launcher_exit_code": code,
        "wall_s": round(wall_s, 1),
        "sim_covered_s": round(listener.sim_covered_s, 1),
        "sim_per_wall": round(listener.sim_covered_s / max(wall_s, 1e-9), 3),
        "passes": len(listener.passes),
        "memory": {n: m.summary(args.warmup_s) for n, m in sorted(memory.items())},
        "drops": {n: {k: v for k, v in vals.items() if k in DROP_KEYS}
                  for n, vals in sorted(diag.items())},
        "processed": {n: vals.get("processed") for n, vals in sorted(diag.items())},
        "messages_published_by_player": player.get("published"),
        "clouds_played_estimate": round(clouds_played),
        "preprocessor_processed_fraction": round(int(pre.get("processed", 0)) / clouds_played, 3)
        if clouds_played else None,
        "detections_first_vs_last_pass": compare_passes(complete[0], complete[-1])
        if complete else None,
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.output:
        Path(args.output).write_text(text + "\n")
    growth = [m.get("peak_growth_pct", 0.0) for m in report["memory"].values()]
    return 0 if code == 0 and growth and max(growth) < 10.0 else 1


if __name__ == "__main__":
    sys.exit(main())
