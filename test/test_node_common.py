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
