"""Small harness for graph tests: node processes on a private ROS domain, and a test-side node.

``NodeProcess`` starts ``python -m chair_perception.nodes.<module> --ros-args ...`` with the
given domain, collects its output in a thread and stops it with SIGINT (the exit code is
returned, so a test can check for a clean 0). ``Probe`` is an rclpy node on its own context in
the test process: publishers, subscriptions that store what arrives, the latest
``DiagnosticStatus`` of every node, remote parameter get/set, and ``wait_for`` with a timeout.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"


def private_domain() -> int:
    """A random ROS_DOMAIN_ID (same range as the ``ros_domain`` fixture)."""
    return random.SystemRandom().randint(100, 230)


def node_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
    env.setdefault("NUMBA_NUM_THREADS", "2")
    return env


def node_command(module: str, *, params: Mapping[str, Any] | Sequence[str] = (),
                 params_files: Iterable[str | Path] = (), name: str | None = None,
                 extra: Sequence[str] = ()) -> list[str]:
    cmd = [sys.executable, "-m", f"chair_perception.nodes.{module}", "--ros-args"]
    if name:
        cmd += ["-r", f"__node:={name}"]
    for f in params_files:
        cmd += ["--params-file", str(f)]
    items = params.items() if isinstance(params, Mapping) else (p.split(":=", 1) for p in params)
    for k, v in items:
        cmd += ["-p", f"{k}:={ros_value(v)}"]
    return cmd + list(extra)


def ros_value(v: Any) -> str:
    """A Python value as a ``-p name:=value`` YAML text."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(json.dumps(x) if isinstance(x, str) else ros_value(x)
                               for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return str(v)


class NodeProcess:
    """One node process; stdout and stderr merged into ``output``."""

    def __init__(self, module: str, domain: int, **kwargs: Any) -> None:
        self.module = module
        self.cmd = node_command(module, **kwargs)
        self.proc = subprocess.Popen(
            self.cmd, cwd=REPO, env=node_env(domain), stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, bufsize=1,
        )
        self._lines: list[str] = []
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.append(line)

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def output(self) -> str:
        return "".join(self._lines)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait(self, timeout_s: float) -> int:
        """Exit code of a process expected to end by itself (killed after the timeout)."""
        try:
            code = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            code = -999
        self._thread.join(timeout=2.0)
        return code

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGINT, then the exit code (SIGKILL after the timeout: returns -999)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        return self.wait(timeout_s)


class Probe:
    """A test-side node on its own context and executor (see the module docstring)."""

    def __init__(self, domain: int, name: str = "robustness_probe") -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.diagnostics: dict[str, DiagnosticStatus] = {}
        self.diagnostic_history: list[tuple[float, DiagnosticStatus]] = []
        self._param_clients: dict[str, AsyncParameterClient] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            self.diagnostics[st.name.lstrip("/")] = st
            self.diagnostic_history.append((time.monotonic(), st))

    # -- topics

    def publisher(self, msg_type: type, topic: str, qos: Any) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def collect(self, msg_type: type, topic: str, qos: Any) -> list[Any]:
        """Subscribe; the returned list fills with every message that arrives."""
        box: list[Any] = []
        self.node.create_subscription(msg_type, topic, box.append, qos)
        return box

    def spin(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.02, max(0.0, end - time.monotonic())))

    def wait_for(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while True:
            if cond():
                return True
            if time.monotonic() >= end:
                return False
            self.executor.spin_once(timeout_sec=0.02)

    def wait_connected(self, pubs: Sequence[Any] = (), topics: Sequence[str] = (),
                       timeout_s: float = 30.0) -> bool:
        """Every publisher has a subscriber and every topic a (remote) publisher."""
        return self.wait_for(
            lambda: all(p.get_subscription_count() > 0 for p in pubs)
            and all(self.node.count_publishers(t) > 0 for t in topics),
            timeout_s,
        )

    # -- diagnostics

    def diag_values(self, node_name: str) -> dict[str, str]:
        st = self.diagnostics.get(node_name)
        return {} if st is None else {kv.key: kv.value for kv in st.values}

    def wait_diag(self, node_name: str, cond: Callable[[dict[str, str]], bool],
                  timeout_s: float = 5.0) -> dict[str, str]:
        """Latest diagnostic values of ``node_name`` once ``cond`` holds (or the last ones)."""
        self.wait_for(lambda: cond(self.diag_values(node_name)), timeout_s)
        return self.diag_values(node_name)

    def warnings_of(self, node_name: str) -> list[str]:
        return [st.message for _, st in self.diagnostic_history
                if st.name.lstrip("/") == node_name and st.level != DiagnosticStatus.OK]

    # -- parameters

    def _client(self, node_name: str) -> AsyncParameterClient:
        clients = self._param_clients
        client = clients.get(node_name)
        if client is None:
            client = AsyncParameterClient(self.node, node_name)
            if not self.wait_for(client.services_are_ready, 20.0):
                raise AssertionError(f"parameter services of {node_name} not available")
            clients[node_name] = client
        return client

    def _call(self, start: Callable[[], Any], attempts: int = 3, timeout_s: float = 8.0) -> Any:
        """A parameter service call, sent again when its answer does not come: with DDS the
        first request to a just-discovered service can be lost before the reply path is
        matched. The calls made here are idempotent."""
        for _ in range(attempts):
            future = start()
            if self.wait_for(future.done, timeout_s):
                return future.result()
        raise AssertionError("parameter service call timed out")

    def set_parameters(self, node_name: str, values: Mapping[str, Any]
                       ) -> list[SetParametersResult]:
        client = self._client(node_name)
        params = [Parameter(k, value=list(v) if isinstance(v, tuple) else v)
                  for k, v in values.items()]
        return list(self._call(lambda: client.set_parameters(params)).results)

    def get_parameters(self, node_name: str, names: Sequence[str]) -> dict[str, Any]:
        client = self._client(node_name)
        values = self._call(lambda: client.get_parameters(list(names))).values
        out = {}
        for n, v in zip(names, values, strict=True):
            value = Parameter.from_parameter_msg(_named(n, v)).value
            out[n] = list(value) if not isinstance(value, str | bytes) and hasattr(
                value, "__len__") else value
        return out

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _named(name: str, value: Any) -> Any:
    from rcl_interfaces.msg import Parameter as ParameterMsg

    return ParameterMsg(name=name, value=value)


def stamp_s(msg: Any) -> float:
    st = msg.header.stamp
    return float(st.sec) + 1e-9 * float(st.nanosec)


# --------------------------------------------------------------------------- test data


def fake_models(tmp: Path, p: float = 0.2) -> dict[str, Path]:
    """Classifier models of the shipped feature layout that say ``p`` everywhere."""
    from chair_perception.core.classifier import PartClassifier
    from chair_perception.core.features import FeatureSpec, feature_names

    spec = FeatureSpec()
    names = feature_names(spec)
    n = len(names)
    out = {}
    for t in ("leg", "seat", "back"):
        clf = PartClassifier(t, tuple(names), spec, np.zeros(n), np.ones(n), np.zeros(n), 0.0,
                             1.0, math.log(1.0 / p - 1.0))
        path = tmp / f"{t}.json"
        path.write_text(json.dumps(clf.to_mapping()))
        out[t] = path
    return out


def wall_cloud(height: int = 36, width: int = 44, z0: float = 3.0) -> np.ndarray:
    """Organised optical-frame points (H, W, 3) float32: a wall ``z0`` ahead, a post, holes."""
    u, v = np.meshgrid(np.linspace(-0.4, 0.4, width), np.linspace(-0.3, 0.3, height))
    z = np.full_like(u, z0)
    z[np.abs(u) < 0.03] = z0 - 1.0
    pts = np.stack([u * z, v * z, z], axis=-1).astype(np.float32)
    pts[::7, ::5] = np.nan
    return pts


def write_recording(path: Path, frames: int = 8, *, shape: tuple[int, int] = (12, 16),
                    extra_topics: bool = False, chunk_size: int | None = None) -> Path:
    """A robot creeping towards a wall: clouds at 10 Hz, odometry at 20 Hz (+ /clock)."""
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock

    from chair_perception.io.bags import BagWriter
    from chair_perception.io.messages import make_header, pose_to_odometry
    from chair_perception.io.pointcloud import make_cloud

    h, w = shape
    u, v = np.meshgrid(np.linspace(-0.4, 0.4, w), np.linspace(-0.3, 0.3, h))
    kwargs = {} if chunk_size is None else {"chunk_size": chunk_size}
    with BagWriter(path, **kwargs) as bag:
        for j in range(2 * frames + 4):
            t = 1.0 + 0.05 * j
            ns = round(t * 1e9)
            bag.write("/odom", pose_to_odometry(t, [0.1 * t, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
                      ns)
            if extra_topics:
                bag.write("/clock", Clock(clock=Time(sec=ns // 10**9, nanosec=ns % 10**9)), ns)
            if j % 2 == 1 and j // 2 < frames:
                ts = t - 0.05
                z = np.full((h, w), 3.0 - 0.1 * ts, dtype=np.float32)
                z[0, 0] = np.nan
                cloud = make_cloud({"x": u * z, "y": v * z, "z": z},
                                   make_header("camera_optical_frame", ts),
                                   organised_shape=(h, w))
                bag.write("/camera/points", cloud, ns)
    return path
