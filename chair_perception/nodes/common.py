"""Plumbing shared by every node: typed parameters, diagnostics, QoS, stamps, the entry point.

Nothing here knows about chairs; it turns the core's frozen config dataclasses into declared
ROS parameters (with descriptions and ranges), publishes ``/diagnostics`` at about 1 Hz, and
runs a node the Jazzy way (``rclpy.init(args=args)``, spin, clean shutdown).
"""

from __future__ import annotations

import dataclasses
import faulthandler
import os
import select
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import (
    Executor,
    ExternalShutdownException,
    ShutdownException,
    SingleThreadedExecutor,
    TimeoutException,
)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.signals import SignalHandlerOptions

try:
    from rclpy.experimental import EventsExecutor
except ImportError:  # an rclpy without it: the wait-set executor
    EventsExecutor = None

from chair_perception.core.config import from_mapping, param_spec
from chair_perception.core.odometry import OdometryBuffer
from chair_perception.core.stamps import StampGuard
from chair_perception.errors import BagError, ChairPerceptionError, ConfigError, OdometryError
from chair_perception.io.messages import odometry_to_pose

T = TypeVar("T")

#: Sensor inputs: best effort, keep last, small depth (what ``qos_profile_sensor_data`` is).
SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=5,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
#: Odometry arrives fast and small; a deeper queue keeps the interpolation buffer full.
ODOM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=50,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
#: Processed outputs between our own nodes: reliable, so a slow subscriber loses nothing
#: silently; keep last bounds the memory.
OUTPUT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: How long a stopping node waits for the callbacks running on its executor's threads.
CALLBACK_DRAIN_S = 5.0
#: How long a stop may take, from the signal (or the node's end) to the process's end, before
#: :class:`_StopWatch` ends it; the drain and the node's ``close()`` fit well inside. The
#: launcher waits longer than this before it sends SIGTERM.
STOP_DEADLINE_S = 8.0


def stamp_to_seconds(stamp: TimeMsg) -> float:
    """``builtin_interfaces/Time`` as float seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def seconds_to_stamp(seconds: float) -> TimeMsg:
    """Float seconds (>= 0) as ``builtin_interfaces/Time``."""
    return ns_to_stamp(max(0, round(seconds * 1e9)))


def stamp_to_ns(stamp: TimeMsg) -> int:
    """``builtin_interfaces/Time`` as integer nanoseconds (exact: a key for the stamp)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> TimeMsg:
    """Integer nanoseconds (>= 0) as ``builtin_interfaces/Time`` (:func:`stamp_to_ns` back)."""
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


# --------------------------------------------------------------------------- parameters


def _descriptor(name: str, field: dataclasses.Field[Any], default: Any) -> ParameterDescriptor:
    spec = param_spec(field)
    text = spec.description
    allowed = spec.range_text()
    if allowed != "any value":
        text = f"{text} (allowed: {allowed})"
    desc = ParameterDescriptor(name=name, description=text, read_only=spec.read_only)
    scalar = default if not isinstance(default, tuple) else None
    if spec.low is not None and spec.high is not None and scalar is not None:
        if isinstance(scalar, bool):
            pass
        elif isinstance(scalar, int):
            desc.integer_range = [
                IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=0)
            ]
        elif isinstance(scalar, float):
            desc.floating_point_range = [
                FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high), step=0.0)
            ]
    if spec.choices is not None:
        desc.additional_constraints = "one of: " + ", ".join(spec.choices)
    return desc


def _ros_default(value: Any) -> Any:
    if isinstance(value, tuple):
        return list(value)
    return value


def _array_type(default: tuple[Any, ...]) -> Parameter.Type:
    if default and isinstance(default[0], bool):
        return Parameter.Type.BOOL_ARRAY
    if default and isinstance(default[0], int):
        return Parameter.Type.INTEGER_ARRAY
    if default and isinstance(default[0], str):
        return Parameter.Type.STRING_ARRAY
    return Parameter.Type.DOUBLE_ARRAY


def declare_config(node: Node, cls: type[T], prefix: str = "", **defaults: Any) -> T:
    """Declare one ROS parameter a field of config dataclass ``cls``; return the config.

    ``defaults`` override the dataclass defaults (before parameter files and ``-p``).
    Raises ``ConfigError`` with the parameter's name and allowed values when a value is bad.
    """
    values: dict[str, Any] = {}
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        default = defaults.get(field.name, field.default)
        if default is dataclasses.MISSING:
            raise TypeError(f"{cls.__name__}.{field.name} needs a default to be a parameter")
        name = prefix + field.name
        desc = _descriptor(name, field, default)
        if isinstance(default, tuple) and len(default) == 0:
            declared = node.declare_parameter(name, Parameter.Type.STRING_ARRAY, desc)
        elif isinstance(default, tuple):
            # Declared by type so a YAML file may give integers where doubles are expected.
            declared = node.declare_parameter(name, _ros_default(default), desc)
        else:
            declared = node.declare_parameter(name, _ros_default(default), desc)
        value = declared.value
        if value is None:
            value = default
        values[field.name] = list(value) if isinstance(value, tuple | list) else value
    return from_mapping(cls, values)


def watch_config(
    node: Node,
    get_config: Callable[[], T],
    set_config: Callable[[T], None],
    prefix: str = "",
) -> None:
    """Accept live parameter changes that validate; reject the rest and keep the old value."""

    def on_set(params: Sequence[Parameter]) -> SetParametersResult:
        current = get_config()
        names = {f.name: f for f in dataclasses.fields(current)}  # type: ignore[arg-type]
        changes: dict[str, Any] = {}
        for p in params:
            key = p.name[len(prefix):] if p.name.startswith(prefix) else p.name
            if key not in names:
                continue  # use_sim_time and friends
            if param_spec(names[key]).read_only:
                return SetParametersResult(
                    successful=False, reason=f"parameter '{key}' cannot change while running"
                )
            value = p.value
            changes[key] = list(value) if isinstance(value, tuple | list) else value
        if not changes:
            return SetParametersResult(successful=True)
        try:
            merged = {f: getattr(current, f) for f in names}
            merged.update(changes)
            new = from_mapping(type(current), merged)
        except (ConfigError, TypeError, ValueError) as exc:
            node.get_logger().warning(f"rejected parameter change: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        set_config(new)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)


# --------------------------------------------------------------------------- diagnostics


class RateMeter:
    """Messages a second over a sliding window of arrival times (node clock, seconds)."""

    def __init__(self, window_s: float = 5.0) -> None:
        self._window_s = window_s
        self._times: deque[float] = deque()

    def tick(self, now_s: float) -> None:
        self._times.append(now_s)
        self._trim(now_s)

    def rate(self, now_s: float) -> float:
        self._trim(now_s)
        if len(self._times) < 2:
            return 0.0
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else 0.0

    def _trim(self, now_s: float) -> None:
        while self._times and (now_s - self._times[0] > self._window_s or now_s < self._times[0]):
            self._times.popleft()


#: Diagnostics key of the stamp (integer nanoseconds) of the last cloud a node dropped: a
#: paced replay (``bag_player``'s ``pace_topic``) waits for no answer to it.
DROPPED_STAMP_KEY = "dropped_cloud_stamp_ns"
#: Diagnostics key of a node's input topics whose subscription has no matched publisher yet
#: (comma-separated): a replay waits until it names only topics nobody publishes.
UNMATCHED_KEY = "unmatched_inputs"
#: Subscriptions rclpy makes for a node itself (sim time, parameters).
OWN_TOPICS = frozenset({"/clock", "/parameter_events"})


class Diagnostics:
    """Counters, rates and timings of one node, published on ``/diagnostics`` at about 1 Hz.

    ``count(reason)`` for drops and errors, ``tick(topic)`` for input rates,
    ``timing(ms)`` for processing time, ``set(key, value)`` for anything else (odometry age).
    ``warn(message)`` raises the level to WARN until the next publish; ``error`` to ERROR.
    Safe to call from callbacks on several executor threads (one lock).
    """

    def __init__(self, node: Node, name: str | None = None, period_s: float = 1.0) -> None:
        self._node = node
        self._name = name or node.get_fully_qualified_name()
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._counts: dict[str, int] = {}
        self._rates: dict[str, RateMeter] = {}
        self._times_ms: deque[float] = deque(maxlen=200)
        self._values: dict[str, str] = {}
        self._level = DiagnosticStatus.OK
        self._message = "ok"
        self._last_warning: dict[str, float] = {}
        self._published_at = -1e9
        self._lock = threading.RLock()
        # A wall-clock timer: diagnostics keep flowing when sim time stops (paused bag).
        self._timer = node.create_timer(period_s, self.publish, clock=rclpy.clock.Clock())
        self._unmatched: str | None = None

    def watch_inputs(self) -> None:
        """Report the node's input topics that no publisher has matched yet
        (``unmatched_inputs``), at once whenever that changes: a replay starts once every
        publisher of the graph has matched its subscriber (a message published before
        that is lost)."""
        self._check_inputs()
        self._node.create_timer(0.05, self._check_inputs, clock=rclpy.clock.Clock())

    def _check_inputs(self) -> None:
        topics = sorted({s.topic_name for s in self._node.subscriptions
                         if s.topic_name not in OWN_TOPICS and s.get_publisher_count() == 0})
        now = ",".join(topics)
        if now != self._unmatched:
            self._unmatched = now
            self.set(UNMATCHED_KEY, now)
            self.publish()

    def count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._counts[key] = self._counts.get(key, 0) + n

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def tick(self, topic: str) -> None:
        with self._lock:
            self._rates.setdefault(topic, RateMeter()).tick(time.monotonic())

    def timing(self, ms: float) -> None:
        with self._lock:
            self._times_ms.append(ms)

    def set(self, key: str, value: Any) -> None:
        with self._lock:
            self._values[key] = str(value)

    def warn(self, message: str, throttle_s: float = 5.0, key: str | None = None) -> None:
        """WARN level on the next publish; the message is logged at most every ``throttle_s``."""
        with self._lock:
            self._raise(DiagnosticStatus.WARN, message)
            self._log(message, throttle_s, key, self._node.get_logger().warning)

    def error(self, message: str, throttle_s: float = 5.0, key: str | None = None) -> None:
        with self._lock:
            self._raise(DiagnosticStatus.ERROR, message)
            self._log(message, throttle_s, key, self._node.get_logger().error)

    def _raise(self, level: bytes, message: str) -> None:
        if ord(level) > ord(self._level):
            self._level, self._message = level, message

    def _log(self, message: str, throttle_s: float, key: str | None, log: Any) -> None:
        k = key or message
        now = time.monotonic()
        if now - self._last_warning.get(k, -1e9) >= throttle_s:
            self._last_warning[k] = now
            log(message)

    def status(self) -> DiagnosticStatus:
        with self._lock:
            return self._status()

    def _status(self) -> DiagnosticStatus:
        now = time.monotonic()
        values = [KeyValue(key=f"{k} rate_hz", value=f"{m.rate(now):.2f}")
                  for k, m in sorted(self._rates.items())]
        values += [KeyValue(key=k, value=str(v)) for k, v in sorted(self._counts.items())]
        if self._times_ms:
            arr = sorted(self._times_ms)
            values.append(KeyValue(key="processing_ms_median", value=f"{arr[len(arr) // 2]:.2f}"))
            p95 = arr[min(len(arr) - 1, int(0.95 * len(arr)))]
            values.append(KeyValue(key="processing_ms_p95", value=f"{p95:.2f}"))
        values += [KeyValue(key=k, value=v) for k, v in sorted(self._values.items())]
        return DiagnosticStatus(
            level=self._level,
            name=self._name,
            message=self._message,
            hardware_id=self._node.get_name(),
            values=values,
        )

    def publish_soon(self, min_interval_s: float = 0.05) -> None:
        """Publish now unless a status went out within ``min_interval_s`` (then the timer's
        next one carries it): what another node waits on (a dropped cloud's stamp)."""
        if time.monotonic() - self._published_at >= min_interval_s:
            self.publish()

    def publish(self) -> None:
        self._published_at = time.monotonic()
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        with self._lock:
            msg.status = [self._status()]
            self._level, self._message = DiagnosticStatus.OK, "ok"
        self._pub.publish(msg)


def take_odometry(
    msg: Odometry,
    buffer: OdometryBuffer,
    guard: StampGuard,
    diag: Diagnostics,
    on_jump: Callable[[], None],
    *,
    old_key: str,
    drop_zero_stamp: bool = False,
) -> bool:
    """Odometry intake shared by the nodes: ticks ``odom``, orders the stamp, fills ``buffer``.

    A malformed message is counted and warned as ``bad_odometry``; with ``drop_zero_stamp`` a
    zero stamp as ``zero_stamp``; a stamp older than the previous one is counted as
    ``old_key``; a jump back calls ``on_jump`` before the pose is added. True when it was.
    """
    diag.tick("odom")
    try:
        stamp_s, position, quat = odometry_to_pose(msg)
    except OdometryError as exc:
        diag.count("bad_odometry")
        diag.warn(f"bad odometry dropped: {exc}", key="bad_odometry")
        return False
    if drop_zero_stamp and stamp_s <= 0.0:
        diag.count("zero_stamp")
        diag.warn("odometry with a zero stamp dropped", key="zero_stamp")
        return False
    check = guard.check(stamp_s)
    if check == "old":
        diag.count(old_key)
        return False
    if check == "jump":
        on_jump()
    try:
        buffer.add(stamp_s, position, quat)
    except OdometryError as exc:
        diag.count("bad_odometry")
        diag.warn(f"bad odometry dropped: {exc}", key="bad_odometry")
        return False
    return True


# --------------------------------------------------------------------------- entry point


def _caused_by_interrupt(exc: BaseException) -> bool:
    """True when a KeyboardInterrupt is anywhere in the cause (or context) chain of ``exc``."""
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, KeyboardInterrupt):
            return True
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return False


def undeclared_parameters(node: Node) -> list[str]:
    """The parameters the node was given (parameter files, ``-p``) that neither it nor any
    other node of the graph declares (a ``/**`` block gives each node its neighbours'): a
    misspelt name would otherwise change nothing, silently. Each line names one, with the
    nearest name the node declares."""
    from chair_perception.nodes.parameter_names import any_node_declares, nearest_hint

    given = getattr(node, "_parameter_overrides", None) or {}
    return [f"parameter {name!r} is not a parameter of this node, ignored"
            f"{nearest_hint(name, node.get_parameters_by_prefix(''))}"
            for name in sorted(given)
            if not node.has_parameter(name) and not any_node_declares(name)]


def node_executor(node: Node) -> Executor:
    """The executor a node runs on: one thread, or ``node.executor_threads`` of them.

    On one thread, rclpy's events executor (``rclpy.experimental.EventsExecutor``): it takes
    each message in the order it arrived, where the wait-set executor takes one message a
    subscription each time it waits — behind frames slower than they come, a node took one
    odometry message a frame and its queue overflowed (``test/test_node_common.py``) — and
    it costs less CPU a message. ``CHAIR_PERCEPTION_EXECUTOR=wait_set`` in the environment,
    or an rclpy without it, gives rclpy's ``SingleThreadedExecutor``.

    A node whose callbacks take long (the structure verifier) puts a small, frequent input
    (odometry) in a callback group of its own and asks for two threads, so that input is
    taken while a long callback runs instead of waiting in its queue. Callbacks of one group
    never run at once. The threads are a :class:`ThreadedExecutor`'s, not rclpy's
    ``MultiThreadedExecutor`` (see there).
    """
    threads = int(getattr(node, "executor_threads", 1))
    if threads > 1:
        return ThreadedExecutor(num_threads=threads, context=node.context)
    if EventsExecutor is not None and os.environ.get("CHAIR_PERCEPTION_EXECUTOR") != "wait_set":
        return EventsExecutor(context=node.context)
    return SingleThreadedExecutor(context=node.context)


class ThreadedExecutor(Executor):
    """Callbacks on a pool of threads, as rclpy's ``MultiThreadedExecutor``, without two of
    its faults in Jazzy. It hands a callback to its pool again each time it wakes until a
    thread has begun it, a busy loop that holds the interpreter while a long callback runs
    (in the verifier's test 0–29 of 50 odometry messages were taken during a one-second
    verification); here a callback handed once is waited for. And its ``shutdown`` returns
    while callbacks run: one that runs on while its node is destroyed fails ("cannot use
    Destroyable because destruction was requested", printed at exit); this one's waits for
    them, as rclpy's ``Executor.shutdown`` says it should, and ``run_node`` shuts the executor
    down before it closes the node. Built on ``wait_for_ready_callbacks``, the way rclpy's
    ``Executor`` says custom executors are."""

    def __init__(self, num_threads: int, *, context: Any = None) -> None:
        super().__init__(context=context)
        self._pool = ThreadPoolExecutor(max_workers=num_threads,
                                        thread_name_prefix="callbacks")
        self._handed: dict[Any, threading.Event] = {}  # task -> begun by a pool thread
        self._handed_lock = threading.Lock()

    def spin_once(self, timeout_sec: float | None = None) -> None:
        try:
            task, _, _ = self.wait_for_ready_callbacks(timeout_sec=timeout_sec)
        except (ShutdownException, TimeoutException):
            return
        with self._handed_lock:
            begun = self._handed.get(task)
            if begun is None or begun.is_set():  # new, or a coroutine to resume
                begun = threading.Event()
                self._handed[task] = begun
                self._pool.submit(self._run, task, begun)
                begun = None
        if begun is not None:
            begun.wait(0.1)  # handed already and not begun: wait instead of handing it again
        self._collect()

    def spin_once_until_future_complete(self, future: Any,
                                        timeout_sec: float | None = None) -> None:
        future.add_done_callback(lambda _: self.wake())
        self.spin_once(timeout_sec)

    @staticmethod
    def _run(task: Any, begun: threading.Event) -> None:
        begun.set()
        task()

    def _collect(self) -> None:
        """Forget finished callbacks; raise the first one's exception (as a spin would)."""
        with self._handed_lock:
            done = [t for t in self._handed if t.done()]
            for t in done:
                del self._handed[t]
        for t in done:
            t.result()

    def wait_for_callbacks(self, timeout_s: float) -> list[BaseException]:
        """Wait up to ``timeout_s`` for the running callbacks; the exceptions they raised."""
        end = time.monotonic() + timeout_s
        with self._handed_lock:
            tasks = list(self._handed)
        for task in tasks:
            while not task.done() and time.monotonic() < end:
                time.sleep(0.01)
        return [exc for task in tasks if task.done() and (exc := task.exception()) is not None]

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Wait up to ``timeout_sec`` (``None``: as long as it takes) for the running callbacks,
        logging what they raised, then stop; whether they all finished."""
        wait_s = float("inf") if timeout_sec is None or timeout_sec < 0 else timeout_sec
        for exc in self.wait_for_callbacks(wait_s):
            get_logger("executor").error(
                f"a callback failed while stopping: {exc!r}")
        with self._handed_lock:
            finished = all(t.done() for t in self._handed)
        finished = super().shutdown(0) and finished
        self._pool.shutdown(wait=False, cancel_futures=True)
        return finished


class _StopWatch:
    """Ends a stopping process that its runtime holds up, once the node's work is saved.

    A stop (Ctrl-C, SIGTERM, the node's end) takes well under a second: the spin loop ends,
    the executor drains, the node's ``close()`` saves what it holds, and the process ends
    (:func:`run_node`). In the test suite's runs a part filter was still there 10 s and more
    after SIGINT, twice, printing nothing, the second time with this watchdog running and
    never heard from: a thread held in the middleware with the GIL. A known lock-order
    inversion of rmw_fastrtps fits it (the events executor unsetting its event callbacks
    while a Fast DDS thread reports lost samples takes the same two locks the other way
    round), so a node process no longer tears the middleware down. A Python signal handler runs
    only when the main thread is back in Python, so a thread held in the middleware never
    sees it; the signal's byte on the wakeup fd (``signal.set_wakeup_fd``), written by the
    interpreter's C handler, reaches this thread whatever the main thread does (as long as
    the GIL is free: held, only faulthandler's C watchdog runs, see :func:`run_node`). From
    the signal, or from :meth:`stopping`, it waits :data:`STOP_DEADLINE_S`; if the process
    is still there it prints where each thread is (``faulthandler``), runs the node's
    ``close()`` if that has not run (waits for it if it runs), and ends the process with the
    stop's code (``os._exit``), as :func:`_end_process` does.
    """

    def __init__(self, prefix: str) -> None:
        self._prefix = prefix
        self._deadline_s = STOP_DEADLINE_S
        self._stopping = threading.Event()
        self._close_lock = threading.Lock()
        self._closed = False
        self.node: Node | None = None
        self.code = 0
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)
        signal.set_wakeup_fd(self._write_fd, warn_on_full_buffer=False)
        threading.Thread(target=self._watch, name="stop-watch", daemon=True).start()

    def stopping(self, code: int) -> None:
        """The main thread has begun to stop, with this exit code."""
        self.code = code
        self._stopping.set()

    def close_node(self) -> None:
        """The node's ``close()``, once, from whichever thread comes first."""
        with self._close_lock:
            if self._closed or self.node is None:
                return
            self._closed = True
            _close(self.node)

    def _watch(self) -> None:
        while not self._stopping.is_set():
            ready, _, _ = select.select([self._read_fd], [], [], 0.5)
            if ready and any(b in (signal.SIGINT, signal.SIGTERM)
                             for b in os.read(self._read_fd, 64)):
                break  # a stop: the Python handler sets the stop flag when it can
        # The process ends before this (run_node) unless something holds it up.
        time.sleep(self._deadline_s)
        print(f"{self._prefix}did not stop within {self._deadline_s:g} s; where each thread "
              "is:", file=sys.stderr, flush=True)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        try:
            self.close_node()
        except Exception as exc:  # its work cannot be saved; say so and end anyway
            print(f"{self._prefix}close() failed: {exc!r}", file=sys.stderr, flush=True)
        _end_process(self.code)


def _close(node: Node) -> None:
    """The node's ``close()``, if it has one."""
    close = getattr(node, "close", None)
    if callable(close):
        close()


def _end_process(code: int) -> None:
    """End the process now with ``code``: what it printed is flushed, nothing else runs (no
    ``finally`` blocks, no atexit handlers, no middleware teardown). Only for a process whose
    node was never built or has saved its work (see :func:`run_node`, :class:`_StopWatch`)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing more to say
            pass
    os._exit(code)


def run_node(
    factory: Callable[[], Node],
    args: Sequence[str] | None = None,
    *,
    name: str = "",
    bag_error_code: int = 2,
    linger_s: float = 0.0,
) -> int:
    """Run one node the Jazzy way; returns the process exit code.

    The node spins until Ctrl-C, an external shutdown, or — for nodes with a ``finished``
    attribute (the bag player, the recorder, a simulator with a frame limit) — until it turns
    true; its ``exit_code`` attribute (default 0) is then the exit code, after ``linger_s`` of
    spinning so the last messages leave. A node's ``close()``, if it has one, runs before it is
    destroyed, in every case (a recording is finalised on Ctrl-C too).

    Bad ROS arguments and bad parameters (our ``ConfigError``, or rclpy's own range and type
    checks) are printed in one line and exit 2; a recording that cannot be read exits
    ``bag_error_code``. Ctrl-C, also while a compiled kernel runs, is a clean stop with 0.

    A node that refuses to start (its constructor raised one of those errors) has sent
    nothing and holds nothing to save: on the process's main thread the process then ends
    at once with its code (:func:`_end_process`), without rclpy's shutdown and the
    middleware's teardown, which has been seen to block when many processes of a domain start
    and stop together (twice in the test suite's runs: the FATAL line printed, the process
    still there 90 s later). A node process that started ends the same way once its node
    has closed: its executor drained (two threads) and ``close()`` run, without the
    middleware's teardown, which has deadlocked (see :class:`_StopWatch`); a stop is held to
    :data:`STOP_DEADLINE_S` by :class:`_StopWatch`, which saves the node's work first, and
    the drain by faulthandler's watchdog (a dump of every thread, exit code 1). A node run on
    another thread (tests) is torn down in order: executor, ``close()``, node, context.
    """
    prefix = f"[FATAL] {name}: " if name else "[FATAL] "
    # SIGINT / SIGTERM set a flag that the spin loop reads between callbacks, so a stop never
    # lands inside rclpy (half-built executor tasks, a context shut down under a wait set) or
    # inside a callback; a second signal interrupts at once. Off the main thread (tests that
    # run a node in a thread) signals cannot be taken: rclpy's own handling stays.
    stop = threading.Event()
    own_signals = threading.current_thread() is threading.main_thread()

    def on_signal(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    try:
        rclpy.init(args=list(args) if args is not None else sys.argv,
                   signal_handler_options=SignalHandlerOptions.NO if own_signals else None)
    except Exception as exc:  # rcl's own error for unparsable --ros-args
        text = " ".join(str(exc).split())
        print(f"{prefix}bad ROS arguments: {text}", file=sys.stderr, flush=True)
        return 2
    previous = ({s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
                if own_signals else {})
    watch = _StopWatch(f"[WARN] {name}: " if name else "[WARN] ") if own_signals else None
    node: Node | None = None
    executor: Executor | None = None
    code = 0
    try:
        node = factory()
        if watch is not None:
            watch.node = node
        for line in undeclared_parameters(node):
            node.get_logger().warning(line)
        executor = node_executor(node)
        executor.add_node(node)
        while rclpy.ok() and not stop.is_set() and not getattr(node, "finished", False):
            executor.spin_once(timeout_sec=0.1)
        if getattr(node, "finished", False) and not stop.is_set():
            end = time.monotonic() + linger_s
            while rclpy.ok() and not stop.is_set() and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
        code = int(getattr(node, "exit_code", 0))
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except (_rclpy.RCLError, RuntimeError):
        # Ctrl-C shuts the context down (rclpy's signal handler); a spin that was building its
        # wait set just then fails on the invalid context, and one that was turning a message
        # into Python objects fails in pybind11 ("Unable to convert call argument"), the
        # interrupt lost on the way: a clean stop too, once the context is down.
        if rclpy.ok():
            raise
        code = 0
    except SystemError as exc:
        # Ctrl-C while a compiled (numba) kernel runs surfaces as a SystemError caused by the
        # KeyboardInterrupt, possibly through further SystemErrors: still a clean stop.
        if not _caused_by_interrupt(exc):
            raise
        code = 0
    except BagError as exc:
        print(f"{prefix}{exc}", file=sys.stderr, flush=True)
        code = bag_error_code
    except (ChairPerceptionError, ParameterException, NameValidationException) as exc:
        text = " ".join(str(exc).split())
        print(f"{prefix}{text}", file=sys.stderr, flush=True)
        code = 2
    finally:
        failing = sys.exc_info()[0] is not None  # an error not handled above propagates
        if node is None and code != 0 and own_signals:  # the node refused to start
            _end_process(code)
        if watch is not None:
            watch.stopping(code)
        # First, so no callback runs on as the node closes. A node process on one thread has
        # none running once its spin loop has ended, and its executor is not shut down: the
        # events executor's shutdown unsets the middleware's event callbacks, and that path
        # can deadlock with a middleware thread reporting lost samples (see _StopWatch).
        if executor is not None and (watch is None or isinstance(executor, ThreadedExecutor)):
            if watch is not None:
                # A thread that waits inside rclpy while holding the GIL stops every Python
                # thread, _StopWatch's too; faulthandler's watchdog is a C thread.
                faulthandler.dump_traceback_later(STOP_DEADLINE_S, exit=True)
            try:
                executor.shutdown(timeout_sec=CALLBACK_DRAIN_S)
            except KeyboardInterrupt:  # a second Ctrl-C: stop at once
                pass
            finally:
                if watch is not None:
                    faulthandler.cancel_dump_traceback_later()  # close() is never cut
        if node is not None:
            if watch is not None:
                watch.close_node()
            else:
                _close(node)
        if watch is not None and not failing:
            # A node process ends here, its work saved, without the middleware's teardown
            # (the operating system releases what the process holds; the other participants
            # see it leave). A fault on its way out keeps the teardown and its traceback.
            _end_process(code)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code
