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
    from chair_perception.nodes.common import run_node

    class Slow(Node):
        def __init__(self):
            super().__init__("slow")
            self.create_timer(0.01, self.tick)

        def tick(self):
            print("busy", flush=True)
            time.sleep(float(sys.argv[1]))
            print("done", flush=True)

        def close(self):
            print("closed", flush=True)

    sys.exit(run_node(Slow, [], name="slow"))
""")


def _start_slow(seconds: float) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", SLOW, str(seconds)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "busy"  # inside the callback now
    return proc


def test_ctrl_c_lets_the_running_callback_finish_and_stops_cleanly():
    """SIGINT (and SIGTERM) only ask the spin loop to stop: the callback that runs finishes,
    close() runs, the exit code is 0 and nothing is printed from inside rclpy."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        proc = _start_slow(0.5)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert out.split() == ["done", "closed"]  # the callback was not cut short
        assert "Traceback" not in err and "Exception" not in err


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
