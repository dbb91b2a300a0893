"""run_node: a stop that races rclpy's own shutdown is a clean stop, other rcl errors are not."""

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import sys
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.node import Node
    from chair_perception.nodes.common import run_node

    SHUT_DOWN_FIRST = sys.argv[1] == "shutdown"
    PYBIND = sys.argv[2] == "pybind"

    class Racing(Node):
        def __init__(self):
            super().__init__("racing")
            self.create_timer(0.01, self.tick)

        def tick(self):
            # What Ctrl-C does while the executor builds its wait set: the context is shut
            # down under it and rcl refuses the invalid context.
            if SHUT_DOWN_FIRST:
                rclpy.shutdown()
            if PYBIND:  # ... or while it turns a message into Python objects
                raise RuntimeError("Unable to convert call argument '0' to Python object")
            raise _rclpy.RCLError("failed to initialize wait set: the given context is not valid")

    sys.exit(run_node(Racing, [], name="racing"))
""")


@pytest.mark.parametrize("error", ["rcl", "pybind"])
@pytest.mark.parametrize("case, code", [("shutdown", 0), ("valid", 1)])
def test_rcl_error_after_shutdown_is_a_clean_stop(case, code, error):
    out = subprocess.run([sys.executable, "-c", SCRIPT, case, error], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == code, out.stderr
    assert ("Traceback" in out.stderr) == (code != 0)


SLOW = textwrap.dedent("""
    import sys, time
    from rclpy.node import Node
    from std_msgs.msg import String
    from chair_perception.nodes.common import run_node

    class Slow(Node):
        executor_threads = int(sys.argv[2])

        def __init__(self):
            super().__init__("slow")
            self.pub = self.create_publisher(String, "slow", 1)
            self.create_timer(0.01, self.tick)

        def tick(self):
            print("busy", flush=True)
            time.sleep(float(sys.argv[1]))
            self.pub.publish(String(data="done"))  # fails on a node destroyed meanwhile
            print("done", flush=True)

        def close(self):
            print("closed", flush=True)

    sys.exit(run_node(Slow, [], name="slow"))
""")


def _start_slow(seconds: float, threads: int = 1) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", SLOW, str(seconds), str(threads)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "busy"  # inside the callback now
    return proc


@pytest.mark.parametrize("threads", [1, 2])
def test_ctrl_c_lets_the_running_callback_finish_and_stops_cleanly(threads):
    """SIGINT (and SIGTERM) only ask the spin loop to stop: the callback that runs finishes,
    close() runs, the exit code is 0 and nothing is printed from inside rclpy. On two
    executor threads (the verifier) the callback runs on a thread of the executor's own, and
    the node is not destroyed under it (rclpy would print "The following exception was never
    retrieved: cannot use Destroyable because destruction was requested")."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        proc = _start_slow(0.5, threads)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert out.split() == ["done", "closed"]  # the callback was not cut short
        assert "Traceback" not in err and "xception" not in err, err


def test_a_second_ctrl_c_stops_at_once():
    import signal
    import time

    proc = _start_slow(60.0)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)  # well before the 60 s callback ends
    assert proc.returncode == 0, err
    assert "done" not in out.split() and "closed" in out.split()


def test_the_threaded_executor_runs_one_group_while_another_is_busy_without_spinning():
    """A callback of one group runs on while another group's sleeps: a 100 Hz topic is
    taken as it comes, and the executor waits for work instead of handing a callback to its
    threads again and again (rclpy's MultiThreadedExecutor in Jazzy took 3 of the 100
    messages here)."""
    import threading
    import time

    import rclpy
    from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
    from std_msgs.msg import String

    from chair_perception.nodes.common import ThreadedExecutor

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    executor = None
    try:
        node = rclpy.create_node("busy", context=ctx)
        fast_calls: list[float] = []
        during: list[int] = []

        def slow() -> None:
            before = len(fast_calls)
            time.sleep(1.0)
            during.append(len(fast_calls) - before)
            slow_timer.cancel()

        slow_timer = node.create_timer(0.05, slow)
        node.create_timer(0.05, lambda: None)  # in the slow one's group, as the verifier's flush
        node.create_subscription(String, "fast", lambda _: fast_calls.append(time.monotonic()),
                                 50, callback_group=MutuallyExclusiveCallbackGroup())
        source = rclpy.create_node("source", context=ctx)
        pub = source.create_publisher(String, "fast", 50)
        sending = threading.Event()

        def send() -> None:  # 100 Hz until the slow callback is over
            while not sending.is_set():
                pub.publish(String(data="x"))
                time.sleep(0.01)

        sender = threading.Thread(target=send, daemon=True)
        sender.start()
        executor = ThreadedExecutor(2, context=ctx)
        executor.add_node(node)
        wakes = 0
        deadline = time.monotonic() + 10.0
        while not during and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
            wakes += 1
        sending.set()
        sender.join()
        assert during, "the slow callback never ended"
        assert during[0] >= 50, during  # about 100 while the other group slept a second
        assert wakes < 20 * len(fast_calls), (wakes, len(fast_calls))
        assert executor.wait_for_callbacks(2.0) == []
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=ctx)


BEHIND = textwrap.dedent("""
    import sys, threading, time
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import String
    from chair_perception.nodes.common import node_executor

    rclpy.init()
    node = Node("behind")
    taken = {"frames": 0, "odom": 0}

    def on_frame(_):  # a part filter's step, slower than the frames come
        taken["frames"] += 1
        time.sleep(0.06)

    node.create_subscription(String, "frames", on_frame, 2)
    node.create_subscription(String, "odom", lambda _: taken.__setitem__(
        "odom", taken["odom"] + 1), 50)
    executor = node_executor(node)
    executor.add_node(node)
    print(type(executor).__name__, flush=True)
    source = rclpy.create_node("source")
    frames = source.create_publisher(String, "frames", 2)
    odom = source.create_publisher(String, "odom", 50)
    done = threading.Event()

    def send():  # 30 Hz frames, 60 Hz odometry, for 2 s
        while frames.get_subscription_count() == 0 or odom.get_subscription_count() == 0:
            time.sleep(0.01)
        time.sleep(0.2)
        for k in range(120):
            odom.publish(String(data="o"))
            if k % 2 == 0:
                frames.publish(String(data="f"))
            time.sleep(1 / 60)
        done.set()

    threading.Thread(target=send, daemon=True).start()
    while not done.is_set():
        executor.spin_once(timeout_sec=0.1)
    during = (taken["odom"], taken["frames"])
    end = time.monotonic() + 3.0  # the frames stop: the queues drain
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    print(*during, taken["odom"], flush=True)
    executor.shutdown(timeout_sec=1.0)
    rclpy.try_shutdown()
""")


@pytest.mark.parametrize("executor", ["events", "wait_set"])
def test_a_node_behind_its_frames_keeps_taking_its_odometry(executor):
    """A one-thread node (the preprocessor, a part filter) whose frames take longer than they
    come: rclpy's events executor (the default) takes each message in the order it arrived,
    about two odometry messages a frame here and none lost; its wait-set executor
    (CHAIR_PERCEPTION_EXECUTOR=wait_set) took one message a subscription each time it
    waited, one odometry message a frame, and its 50-deep odometry queue overflowed."""
    import os

    env = dict(os.environ, CHAIR_PERCEPTION_EXECUTOR=executor)
    out = subprocess.run([sys.executable, "-c", BEHIND], capture_output=True, text=True,
                         timeout=60, env=env)
    assert out.returncode == 0, out.stderr
    kind, counts = out.stdout.split("\n")[:2]
    odom_during, frames, odom_in_all = map(int, counts.split())
    assert 20 <= frames <= 45, out.stdout  # 60 sent, 60 ms each: behind all along
    if executor == "events":
        assert kind == "EventsExecutor"
        assert odom_during >= 1.6 * frames, out.stdout
        assert odom_in_all >= 115, out.stdout  # of 120 sent
    else:
        assert kind == "SingleThreadedExecutor"
        assert odom_during <= frames + 5, out.stdout
        assert odom_in_all < 110, out.stdout


REFUSING = textwrap.dedent("""
    import atexit, sys, threading
    import rclpy
    from rclpy.node import Node
    from chair_perception.errors import ConfigError
    from chair_perception.nodes import common

    # A teardown that never ends, as the middleware's has been seen to do.
    rclpy.try_shutdown = lambda *a, **k: threading.Event().wait()
    common.rclpy.try_shutdown = rclpy.try_shutdown
    atexit.register(lambda: threading.Event().wait())

    class Refusing(Node):
        def __init__(self):
            super().__init__("refusing")
            raise ConfigError("parameter 'max_parts' is 0; allowed: >= 1")

    sys.exit(common.run_node(Refusing, [], name="refusing"))
""")


def test_a_node_that_refuses_to_start_exits_without_the_middleware_teardown():
    out = subprocess.run([sys.executable, "-c", REFUSING], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert lines == ["[FATAL] refusing: parameter 'max_parts' is 0; allowed: >= 1"], lines


HELD_UP = textwrap.dedent("""
    import sys, threading, time
    import rclpy
    from rclpy.node import Node
    from chair_perception.nodes import common

    common.STOP_DEADLINE_S = 2.0
    if sys.argv[1] == "teardown":  # a teardown that never ends, as the middleware's once did
        common.rclpy.try_shutdown = lambda *a, **k: threading.Event().wait()

    class HeldUp(Node):
        def __init__(self):
            super().__init__("held_up")
            self.create_timer(0.01, self.tick)
            self.ticks = 0

        def tick(self):
            self.ticks += 1
            if self.ticks == 1:
                print("running", flush=True)
            if sys.argv[1] == "callback":  # a callback that never returns, signal or not
                while True:
                    time.sleep(0.05)

        def close(self):
            print("closed", flush=True)

    sys.exit(common.run_node(HeldUp, [], name="held_up"))
""")


def _stop_held_up(where: str) -> tuple[int, str, str]:
    import signal

    proc = subprocess.Popen([sys.executable, "-c", HELD_UP, where], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "running"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, out, err


def test_a_callback_that_never_returns_ends_after_the_deadline_with_the_node_closed():
    """A callback that never returns, so the spin loop never reads the stop flag: after the
    stop deadline the process says where each thread is, runs close() once and exits 0."""
    code, out, err = _stop_held_up("callback")
    assert code == 0, err
    assert out.split() == ["closed"], out
    assert "[WARN] held_up: did not stop within 2 s" in err, err
    assert "most recent call first" in err, err  # faulthandler's dump of the threads


def test_a_node_process_ends_without_the_middleware_teardown():
    """The teardown (here never returning, as the middleware's once did) is not run by a
    node process: it closes its node and ends at once, with nothing held to the deadline."""
    code, out, err = _stop_held_up("teardown")
    assert code == 0, err
    assert out.split() == ["closed"], out
    assert "did not stop" not in err and "most recent call first" not in err, err


def test_a_clean_stop_says_nothing_of_the_deadline():
    import signal

    proc = _start_slow(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "did not stop" not in err and "most recent call first" not in err, err
