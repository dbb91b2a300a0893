"""Robustness of part_filter and structure_verifier: bad input and time going backwards.

Each node gets a first pass of inputs with malformed messages (and bogus stamps) mixed in, then
time jumps back (a looping bag) and the same inputs come again without the bad ones. The second
pass must give exactly the outputs of the first: the jump reset the node (and its random
stream), and the bad messages left no trace. Both nodes run at once, on one domain.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import test_verifier_node as verifier_data
from geometry_msgs.msg import PoseArray
from rostest_utils import CONFIG, NodeProcess, Probe, fake_models, private_domain, stamp_s
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Float32MultiArray

from chair_perception.io.messages import make_header
from chair_perception.io.pointcloud import make_cloud
from chair_perception.nodes.common import OUTPUT_QOS
from chair_perception.nodes.structure_verifier import PART_FIELDS

pytestmark = pytest.mark.graph

T0 = 50.0
STEP = 0.5  # > StampGuard's 1 s jump after a few frames
FRAMES = 5


def voxel_frame(k: int) -> dict[str, np.ndarray]:
    """/voxels columns: four vertical sticks (legs) and a patch of floor, moving a little."""
    size = np.array([0.015, 0.015, 0.07])
    cols = []
    for i, (x, y) in enumerate([(2.0, 0.0), (2.4, 0.0), (2.0, 0.4), (2.4, 0.4)]):
        for j in range(6):
            cols.append((x + 0.015 * (k % 2) * (i % 2), y, 0.035 + 0.07 * j, 1.0, 0.0, 0.0))
    for x in np.arange(1.5, 3.0, 0.06):
        for y in np.arange(-0.5, 1.0, 0.06):
            cols.append((x, y, 0.035, 0.0, 1.0, 0.0))
    a = np.array(cols)
    ijk = np.floor(a[:, :3] / size)
    centres = (ijk + 0.5) * size
    return {"x": centres[:, 0], "y": centres[:, 1], "z": centres[:, 2],
            "count": np.full(len(a), 4.0), "linear": a[:, 3], "planar": a[:, 4],
            "spherical": a[:, 5]}


def malformed(stamp: float, frame: str = "odom") -> PointCloud2:
    msg = PointCloud2()
    msg.header = make_header(frame, stamp)
    msg.height, msg.width = 1, 4
    msg.fields = [PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1)]
    msg.point_step, msg.row_step = 4, 16
    msg.data = bytes(7)
    return msg


@pytest.fixture(scope="module")
def nodes(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Probe, dict]]:
    tmp: Path = tmp_path_factory.mktemp("models")
    # A classifier that says 0.6 everywhere grows parts: a busy, random filter to reproduce.
    leg_model = fake_models(tmp, p=0.6)["leg"]
    domain = private_domain()
    procs = {
        "part_filter_leg": NodeProcess(
            "part_filter", domain, name="part_filter_leg",
            params_files=[CONFIG / "part_leg.yaml"],
            params={"model_path": str(leg_model), "num_particles": 300}),
        # The verifier's test is about part tables alone: the /voxels sent to the part filter
        # must not reach it (once a /voxels stream is seen, a stamp without voxels of its
        # own, or earlier ones within hold_voxels_s, verifies no chair).
        "structure_verifier": NodeProcess(
            "structure_verifier", domain, params_files=[CONFIG / "structure_verifier.yaml"],
            params={"sync_timeout_s": 0.2}, extra=["-r", "voxels:=voxels_unused"]),
    }
    probe = Probe(domain)
    try:
        yield probe, procs
    finally:
        probe.close()
        codes = {n: p.stop() for n, p in procs.items()}
        bad = {n: c for n, c in codes.items() if c != 0}
        assert not bad, "\n".join(f"{n} exit {c}:\n{procs[n].output[-3000:]}"
                                  for n, c in bad.items())


def test_part_filter_second_pass_equals_first_despite_bad_voxels(nodes) -> None:
    probe, procs = nodes
    pub = probe.publisher(PointCloud2, "voxels", OUTPUT_QOS)
    parts = probe.collect(PointCloud2, "parts/leg", OUTPUT_QOS)
    counts = probe.collect(Float32MultiArray, "parts/leg/count", OUTPUT_QOS)
    assert probe.wait_connected([pub], ["parts/leg"], 40.0), procs["part_filter_leg"].output
    probe.spin(1.0)  # discovery completes on the other side too

    def run_pass(with_bad: bool) -> list[tuple[float, bytes, tuple[float, ...]]]:
        out = []
        for k in range(FRAMES):
            t = T0 + STEP * k
            if with_bad:  # malformed, with a stamp from the future and one from the past
                pub.publish(malformed(t + 30.0))
                probe.spin(0.05)
                pub.publish(malformed(t - 20.0))
                probe.spin(0.05)
            n = len(parts)
            pub.publish(make_cloud(voxel_frame(k), make_header("odom", t)))
            assert probe.wait_for(lambda n=n: len(parts) > n and len(counts) > n, 15.0), \
                procs["part_filter_leg"].output[-2000:]
            assert abs(stamp_s(parts[-1]) - t) < 1e-6
            out.append((t, bytes(parts[-1].data), tuple(counts[-1].data)))
        return out

    first = run_pass(with_bad=True)
    second = run_pass(with_bad=False)  # time jumped back by STEP * (FRAMES - 1) s
    assert first == second
    assert any(len(p) > 0 or max(c) < 0.999 for _, p, c in first), first
    # (KEEP_LAST 2 on /voxels: a bad message may also be overwritten before it is taken.)
    # The diagnostics come about once a second and the second pass takes less: wait for
    # one made after its reset, not the last one of the first pass.
    values = probe.wait_diag(
        "part_filter_leg",
        lambda v: v.get("resets") == "1" and v.get("bad_voxels") == str(2 * FRAMES), 4.0)
    assert values.get("resets") == "1" and 1 <= int(values.get("bad_voxels", 0)) <= 2 * FRAMES
    assert "old_stamp" not in values


def test_verifier_second_pass_equals_first_despite_bad_parts(nodes) -> None:
    probe, procs = nodes
    tables = verifier_data.chair_tables()
    pubs = {t: probe.publisher(PointCloud2, f"parts/{t}", OUTPUT_QOS) for t in tables}
    chairs = probe.collect(PoseArray, "chairs", OUTPUT_QOS)
    assert probe.wait_connected(list(pubs.values()), ["chairs"], 40.0), \
        procs["structure_verifier"].output
    probe.spin(1.0)

    def run_pass(with_bad: bool) -> list[tuple[float, list[tuple[float, ...]]]]:
        out = []
        for k in range(FRAMES):
            t = T0 + STEP * k
            if with_bad:
                for p in pubs.values():
                    p.publish(malformed(t + 30.0))
            n = len(chairs)
            for name, p in pubs.items():
                cols = tables[name]
                p.publish(make_cloud({c: cols[c] for c in PART_FIELDS}, make_header("odom", t)))
            assert probe.wait_for(lambda n=n: len(chairs) > n, 15.0), \
                procs["structure_verifier"].output[-2000:]
            msg = chairs[-1]
            assert abs(stamp_s(msg) - t) < 1e-6
            out.append((t, [(q.position.x, q.position.y, q.position.z, q.orientation.z,
                             q.orientation.w) for q in msg.poses]))
        return out

    first = run_pass(with_bad=True)
    second = run_pass(with_bad=False)
    assert first == second
    last = first[-1][1]
    assert len(last) == 1, first
    x, y, _, qz, qw = last[0]
    assert math.hypot(x - verifier_data.SEAT[0], y - verifier_data.SEAT[1]) < 0.1
    yaw_error = math.remainder(2 * math.atan2(qz, qw) - verifier_data.YAW, 2 * math.pi)
    assert abs(yaw_error) < 0.3
    values = probe.wait_diag(  # one made after the second pass's reset (as above)
        "structure_verifier",
        lambda v: v.get("bad_parts") == str(3 * FRAMES) and int(v.get("resets", "0")) >= 1, 5.0)
    assert values.get("bad_parts") == str(3 * FRAMES)
    assert int(values.get("resets", "0")) >= 1
