"""Robustness of a running voxel_preprocessor: malformed clouds, bad odometry, time jumps, load.

One node process for the whole module. The test keeps a reference model — the core
:class:`Preprocessor` and :class:`OdometryBuffer` fed exactly the clouds and odometry samples the
node should use — and checks every ``/voxels`` the node publishes against it. A malformed cloud
is either used correctly (its ``/voxels`` equals the reference fed the decoded points) or
dropped and counted; in both cases the next good cloud must give exactly the reference's output,
i.e. what it would have been had nothing bad arrived.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rostest_utils import (
    NodeProcess,
    Probe,
    private_domain,
    ros_value,
    stamp_s,
    wall_cloud,
)
from sensor_msgs.msg import PointCloud2, PointField

from chair_perception.core.odometry import OdometryBuffer
from chair_perception.core.preprocess import Preprocessor, PreprocessorConfig
from chair_perception.core.voxels import VoxelFrame
from chair_perception.io.messages import make_header, pose_to_odometry
from chair_perception.io.pointcloud import make_cloud, read_table
from chair_perception.nodes.common import ODOM_QOS, OUTPUT_QOS, SENSOR_QOS

pytestmark = pytest.mark.graph

NODE = "voxel_preprocessor"
FIELDS = ("x", "y", "z", "count", "linear", "planar", "spherical")
OVERRIDES: dict[str, Any] = {
    "accumulate_clouds": 2,  # > 1, so a wrongly accumulated bad cloud shows in the next output
    "min_points_per_voxel": 1,
    "window_voxels": (5, 5, 3),
    "publish_markers": False,
}
CFG = PreprocessorConfig(**OVERRIDES)
T0 = 100.0
DT = 0.1  # cloud period; odometry every DT / 2


def pose(t: float) -> tuple[list[float], list[float]]:
    """The robot drives and turns slowly: position (3,), quaternion (4,) xyzw at stamp t."""
    s = t - T0
    yaw = 0.05 * s
    return [0.3 * s, 0.1 * s, 0.0], [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


# --------------------------------------------------------------------------- cloud builders


def raw_cloud(points: np.ndarray, *, np_type: str = "f4", point_step: int | None = None,
              row_pad: int = 0, offsets: tuple[int, ...] | None = None,
              names: tuple[str, ...] = ("x", "y", "z"), datatype: int | None = None,
              count: int = 1, big_endian: bool = False, is_dense: bool = False) -> PointCloud2:
    """Any PointCloud2 layout around ``points`` (H, W, 3): datatypes, steps, padding, order."""
    h, w = points.shape[:2]
    item = np.dtype(np_type).itemsize
    offsets = offsets if offsets is not None else tuple(i * item for i in range(len(names)))
    point_step = point_step if point_step is not None else 3 * item
    row_step = w * point_step + row_pad
    order = ">" if big_endian else "<"
    buf = np.zeros((h, row_step), dtype=np.uint8)
    for name, off in zip(("x", "y", "z"), offsets, strict=False):
        k = "xyz".index(name)
        col = points[..., k].astype(np.dtype(np_type).newbyteorder(order))
        col_bytes = col.view(np.uint8).reshape(h, w, item)
        for b in range(item):
            idx = np.arange(w) * point_step + off + b
            ok = idx < row_step
            buf[:, idx[ok]] = col_bytes[:, ok, b]
    code = datatype if datatype is not None else {
        "f4": PointField.FLOAT32, "f8": PointField.FLOAT64, "i2": PointField.INT16}[np_type]
    msg = PointCloud2()
    msg.height, msg.width = h, w
    msg.fields = [PointField(name=n, offset=o, datatype=code, count=count)
                  for n, o in zip(names, offsets, strict=False)]
    msg.is_bigendian = big_endian
    msg.point_step, msg.row_step = point_step, row_step
    msg.data = buf.tobytes()
    msg.is_dense = is_dense
    return msg


def good_message(points: np.ndarray) -> PointCloud2:
    return make_cloud({"x": points[..., 0], "y": points[..., 1], "z": points[..., 2]},
                      organised_shape=points.shape[:2])


def finite_points(points: np.ndarray) -> np.ndarray:
    ok = np.isfinite(points).all(axis=-1)
    return np.where(ok[..., None], points, np.float32(np.nan)).astype(np.float32)


@dataclass
class Case:
    name: str
    make: Callable[[np.ndarray], PointCloud2]
    expect: str  # "used" | "dropped" | "either"
    used_points: Callable[[np.ndarray], np.ndarray] | None = None  # what the node should see
    frame_id: str = "camera_optical_frame"
    zero_stamp: bool = False


def _mutate(fn: Callable[[PointCloud2], None]) -> Callable[[np.ndarray], PointCloud2]:
    def make(points: np.ndarray) -> PointCloud2:
        msg = good_message(points)
        fn(msg)
        return msg
    return make


def _set(**kw: Any) -> Callable[[PointCloud2], None]:
    def fn(msg: PointCloud2) -> None:
        for k, v in kw.items():
            setattr(msg, k, v)
    return fn


def _fields(spec: list[tuple[str, int, int, int]]) -> Callable[[PointCloud2], None]:
    def fn(msg: PointCloud2) -> None:
        msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in spec]
    return fn


F32 = PointField.FLOAT32
SAME = finite_points  # the node sees the cloud's points (non-finite ones invalid)

CASES = [
    Case("missing z", _mutate(_fields([("x", 0, F32, 1), ("y", 4, F32, 1)])), "dropped"),
    Case("duplicate x", _mutate(_fields([("x", 0, F32, 1), ("x", 4, F32, 1),
                                         ("y", 4, F32, 1), ("z", 8, F32, 1)])), "dropped"),
    Case("datatype 0", _mutate(_fields([("x", 0, 0, 1), ("y", 4, F32, 1),
                                        ("z", 8, F32, 1)])), "dropped"),
    Case("datatype 9", _mutate(_fields([("x", 0, F32, 1), ("y", 4, 9, 1),
                                        ("z", 8, F32, 1)])), "dropped"),
    Case("count 0", _mutate(_fields([("x", 0, F32, 0), ("y", 4, F32, 1),
                                     ("z", 8, F32, 1)])), "dropped"),
    Case("xyz as one field of count 3", _mutate(_fields([("x", 0, F32, 3)])), "dropped"),
    Case("count 3 on z", _mutate(_fields([("x", 0, F32, 1), ("y", 4, F32, 1),
                                          ("z", 8, F32, 3)])), "dropped"),
    Case("offset past point_step", _mutate(_fields([("x", 0, F32, 1), ("y", 4, F32, 1),
                                                    ("z", 10, F32, 1)])), "dropped"),
    Case("point_step 0", _mutate(_set(point_step=0)), "dropped"),
    Case("row_step too small", _mutate(lambda m: setattr(m, "row_step", m.row_step - 4)),
         "dropped"),
    Case("short data", _mutate(lambda m: setattr(m, "data", bytes(m.data)[:-1])), "dropped"),
    Case("long data", _mutate(lambda m: setattr(m, "data", bytes(m.data) + bytes(100))),
         "dropped"),
    Case("FLOAT64 xyz", lambda p: raw_cloud(p, np_type="f8"), "used", SAME),
    Case("FLOAT64 big-endian, padded points and rows, z first",
         lambda p: raw_cloud(p, np_type="f8", point_step=40, row_pad=24, offsets=(16, 8, 0),
                             big_endian=True), "used", SAME),
    Case("big-endian FLOAT32", lambda p: raw_cloud(p, big_endian=True), "used", SAME),
    Case("padded points and rows",
         lambda p: raw_cloud(p, point_step=20, row_pad=12, offsets=(4, 8, 12)), "used", SAME),
    Case("Inf points with is_dense true",
         lambda p: raw_cloud(_with_inf(p), is_dense=True), "used", lambda p: SAME(_with_inf(p))),
    Case("all NaN with is_dense true",
         lambda p: raw_cloud(np.full_like(p, np.nan), is_dense=True), "either",
         lambda p: np.full_like(p, np.nan)),
    Case("all Inf with is_dense true",
         lambda p: raw_cloud(np.full_like(p, np.inf), is_dense=True), "either",
         lambda p: np.full_like(p, np.nan)),
    Case("empty 0x0", lambda p: raw_cloud(p[:0, :0]), "either",
         lambda p: np.empty((0, 0, 3), np.float32)),
    Case("empty 1x0 with fields", lambda p: raw_cloud(p[:1, :0]), "either",
         lambda p: np.empty((1, 0, 3), np.float32)),
    Case("empty frame_id", good_message, "used", SAME, frame_id=""),
    Case("unexpected frame_id", good_message, "used", SAME, frame_id="some_lidar"),
    Case("zero stamp", good_message, "dropped", zero_stamp=True),
    Case("huge 2000x2000", lambda p: good_message(wall_cloud(2000, 2000)), "either",
         lambda p: wall_cloud(2000, 2000)),
]


def _with_inf(p: np.ndarray) -> np.ndarray:
    q = p.copy()
    q[1::4, ::3, 0] = np.inf
    q[2::5, 1::2, 2] = -np.inf
    return q


# --------------------------------------------------------------------------- the driver


@dataclass
class Driver:
    """Publishes odometry and clouds to the node and mirrors what it should do."""

    probe: Probe
    node: NodeProcess
    odom_pub: Any = None
    cloud_pub: Any = None
    voxels: list[PointCloud2] = field(default_factory=list)
    ref: Preprocessor = field(default_factory=lambda: Preprocessor(CFG))
    ref_odom: OdometryBuffer = field(default_factory=lambda: OdometryBuffer(
        CFG.odom_buffer_s, CFG.max_interpolation_gap_s, CFG.max_extrapolation_s))
    t: float = T0

    def odom(self, t: float, position: Any = None, quat: Any = None, *,
             accept: bool = True) -> None:
        p, q = pose(t)
        p = p if position is None else position
        q = q if quat is None else quat
        self.odom_pub.publish(pose_to_odometry(t, p, q))
        if accept:
            self.ref_odom.add(t, p, q)

    def slot(self, t: float) -> None:
        """Odometry for a cloud at t: samples at t and t + DT/2 (the next slot starts at t+DT)."""
        self.odom(t)
        self.odom(t + DT / 2)

    def output_for(self, t: float, timeout_s: float = 8.0) -> PointCloud2 | None:
        def find() -> PointCloud2 | None:
            return next((m for m in self.voxels if abs(stamp_s(m) - t) < 1e-6), None)
        self.probe.wait_for(lambda: find() is not None, timeout_s)
        return find()

    def expect(self, points: np.ndarray, t: float, msg: PointCloud2 | None) -> VoxelFrame:
        pose_t = self.ref_odom.pose_at(t)
        assert pose_t is not None, f"reference has no pose at {t}"
        frame = self.ref.process(points, pose_t, t)
        assert msg is not None, f"no /voxels for the cloud at {t:.3f}"
        assert_same_voxels(msg, frame)
        return frame

    def send(self, msg: PointCloud2, t: float, frame_id: str = "camera_optical_frame") -> None:
        msg.header = make_header(frame_id, t)
        self.cloud_pub.publish(msg)

    def good(self, points: np.ndarray | None = None) -> PointCloud2:
        """A good cloud at the next stamp: its /voxels must match the reference exactly."""
        t = self.t
        pts = wall_cloud(24, 32) if points is None else points
        self.slot(t)
        self.probe.spin(0.01)
        self.send(good_message(pts), t)
        out = self.output_for(t)
        self.expect(finite_points(pts), t, out)
        self.t = round(t + DT, 6)
        assert out is not None
        return out

    def counts(self) -> dict[str, int]:
        return {k: int(v) for k, v in self.probe.diag_values(NODE).items() if v.isdigit()}

    def wait_counts(self, cond: Callable[[dict[str, int]], bool] | None = None,
                    timeout_s: float = 4.0) -> dict[str, int]:
        """Counters of the next /diagnostics (that satisfies ``cond``)."""
        n = len(self.probe.diagnostic_history)
        self.probe.wait_for(lambda: len(self.probe.diagnostic_history) > n
                            and (cond is None or cond(self.counts())), timeout_s)
        return self.counts()


def assert_same_voxels(msg: PointCloud2, frame: VoxelFrame) -> None:
    assert msg.header.frame_id == "odom" and msg.height == 1 and not msg.is_bigendian
    assert msg.row_step == msg.width * msg.point_step
    t = read_table(msg, FIELDS)
    assert msg.width == len(frame), (msg.width, len(frame))
    got = np.stack([t["x"], t["y"], t["z"]], axis=1)
    want = frame.centers_m.astype(np.float32)
    order_g = np.lexsort(got.T)
    order_w = np.lexsort(want.T)
    np.testing.assert_array_equal(got[order_g], want[order_w])
    np.testing.assert_array_equal(t["count"][order_g], frame.counts[order_w].astype(np.float32))
    sf = np.stack([t["linear"], t["planar"], t["spherical"]], axis=1)
    np.testing.assert_allclose(sf[order_g], frame.shape_factors[order_w], atol=1e-6)


@pytest.fixture(scope="module")
def driver() -> Iterator[Driver]:
    domain = private_domain()
    node = NodeProcess(NODE, domain, params=OVERRIDES)
    probe = Probe(domain)
    d = Driver(probe, node)
    d.odom_pub = probe.publisher(Odometry, "odom", ODOM_QOS)
    d.cloud_pub = probe.publisher(PointCloud2, "camera/points", SENSOR_QOS)
    d.voxels = probe.collect(PointCloud2, "voxels", OUTPUT_QOS)
    try:
        ok = probe.wait_connected([d.odom_pub, d.cloud_pub], ["voxels"], timeout_s=40.0)
        assert ok and node.alive(), f"{NODE} did not come up:\n{node.output}"
        probe.spin(1.0)  # discovery completes on the node's side too
        yield d
    finally:
        probe.close()
        code = node.stop()
        assert code == 0, f"{NODE} exit code {code}:\n{node.output[-4000:]}"


# --------------------------------------------------------------------------- tests
# The tests share the node and run in file order: each one leaves the reference in step.

PASS_ONE: list[PointCloud2] = []
HUGE_NOT_DELIVERED: list[float] = []


def test_first_pass_of_good_clouds(driver: Driver) -> None:
    for _ in range(4):
        PASS_ONE.append(driver.good())
    assert driver.node.alive()


def test_malformed_clouds_are_used_correctly_or_dropped_and_counted(driver: Driver) -> None:
    pts = wall_cloud(24, 32)
    before = driver.wait_counts()
    dropped = used = 0
    for case in CASES:
        t = driver.t
        driver.slot(t)
        driver.probe.spin(0.01)
        msg = case.make(pts)
        stamp = 0.0 if case.zero_stamp else t
        driver.send(msg, stamp, case.frame_id)
        if case.expect == "dropped":
            dropped += 1
        elif "huge" in case.name:
            # Best effort across processes mostly loses a 48 MB sample (a transport limit;
            # the node's handling of it is test_huge_cloud_in_process).
            out = driver.output_for(t, timeout_s=4.0)
            if out is None:
                HUGE_NOT_DELIVERED.append(t)  # never reached the node: nothing to count
            else:
                assert case.used_points is not None
                driver.expect(case.used_points(pts), t, out)
                used += 1
        else:
            # A used cloud answers with /voxels; give a dropped 'either' case time to show.
            out = driver.output_for(t, timeout_s=8.0 if case.expect == "used" else 1.5)
            if out is None:
                assert case.expect == "either", f"{case.name}: no /voxels"
                dropped += 1
            else:
                assert case.used_points is not None
                try:
                    driver.expect(case.used_points(pts), t, out)
                except AssertionError as exc:
                    raise AssertionError(f"{case.name}: wrong /voxels: {exc}") from exc
                used += 1
        driver.t = round(t + DT, 6)
        # The next good cloud is handled exactly as if the bad one never came.
        try:
            driver.good()
        except AssertionError as exc:
            raise AssertionError(f"good cloud after '{case.name}': {exc}") from exc
        assert driver.node.alive(), f"node died after '{case.name}':\n{driver.node.output}"
    stamps = [stamp_s(m) for m in driver.voxels]
    assert stamps == sorted(stamps)
    after = driver.wait_counts(lambda c: c.get("bad_cloud", 0) + c.get("zero_stamp", 0)
                               + c.get("old_stamp", 0) >= dropped + _drops(before))
    assert _drops(after) - _drops(before) == dropped, (before, after)
    assert after.get("resets", 0) == before.get("resets", 0), "a bad cloud reset the state"
    assert after.get("processed", 0) - before.get("processed", 0) == used + len(CASES)
    # Throttled: far fewer warning lines than malformed clouds.
    lines = [ln for ln in driver.node.output.splitlines() if "malformed cloud" in ln]
    assert 1 <= len(lines) < dropped / 2, lines
    assert any("malformed" in w or "cloud" in w for w in driver.probe.warnings_of(NODE))


def _drops(c: dict[str, int]) -> int:
    return c.get("bad_cloud", 0) + c.get("zero_stamp", 0) + c.get("old_stamp", 0)


def test_bad_odometry_never_gives_a_made_up_pose(driver: Driver) -> None:
    pts = wall_cloud(24, 32)
    before = driver.wait_counts()

    # Missing: no odometry covers the cloud; it waits odom_timeout_s, then is dropped.
    t = driver.t
    driver.send(good_message(pts), t)
    driver.probe.wait_for(lambda: driver.counts().get("no_odometry", 0)
                          > before.get("no_odometry", 0), 5.0)
    assert driver.output_for(t, timeout_s=0.1) is None
    driver.t = round(t + DT, 6)
    driver.good()

    # Stale: the cloud falls into a gap of the odometry longer than max_interpolation_gap_s.
    t = driver.t
    driver.odom(t + 0.5)
    driver.probe.spin(0.05)
    driver.send(good_message(pts), t)
    driver.t = round(t + 0.6, 6)
    driver.good()
    assert driver.output_for(t, timeout_s=0.1) is None

    # Out of order: the sample at the cloud's stamp comes after a newer one and is ignored;
    # the pose is interpolated between its neighbours, as the reference does.
    for bad in ("out_of_order", "zero_stamp", "nan_position", "nan_quaternion", "non_unit",
                "zero_quat"):
        t = driver.t
        p, q = pose(t)
        if bad == "out_of_order":
            driver.odom(t + DT / 2)
            driver.probe.spin(0.02)
            driver.odom(t, accept=False)
        elif bad == "zero_stamp":  # an unset stamp: dropped, not taken for a time jump
            driver.odom_pub.publish(pose_to_odometry(0.0, p, q))
            driver.odom(t + DT / 2)
        else:
            bad_p = [math.nan, p[1], p[2]] if bad == "nan_position" else p
            bad_q = {"nan_quaternion": [0.0, 0.0, math.nan, 1.0], "non_unit": [0, 0, 0.6, 1.2],
                     "zero_quat": [0.0, 0.0, 0.0, 0.0]}.get(bad, q)
            driver.odom(t, bad_p, bad_q, accept=False)
            driver.odom(t + DT / 2)
        driver.probe.spin(0.02)
        driver.send(good_message(pts), t)
        try:
            driver.expect(finite_points(pts), t, driver.output_for(t))
        except AssertionError as exc:
            raise AssertionError(f"{bad}: {exc}") from exc
        driver.t = round(t + DT, 6)
        driver.good()

    after = driver.wait_counts(lambda c: c.get("bad_odometry", 0)
                               >= before.get("bad_odometry", 0) + 4)
    assert after.get("no_odometry", 0) > before.get("no_odometry", 0)
    assert after.get("stale", 0) > before.get("stale", 0)
    assert after.get("bad_odometry", 0) - before.get("bad_odometry", 0) == 4
    assert after.get("old_stamp", 0) > before.get("old_stamp", 0)
    assert after.get("zero_stamp", 0) > before.get("zero_stamp", 0)
    assert after.get("resets", 0) == before.get("resets", 0), "bad odometry reset the state"
    assert "odometry_age_s" in driver.probe.diag_values(NODE)
    warnings = " ".join(driver.probe.warnings_of(NODE))
    assert "odometry" in warnings
    assert driver.node.alive()


def test_time_jump_back_resets_and_second_pass_equals_first(driver: Driver) -> None:
    before = driver.wait_counts()
    driver.ref.reset()
    driver.ref_odom.clear()
    driver.t = T0
    second = [driver.good() for _ in range(len(PASS_ONE))]
    for a, b in zip(PASS_ONE, second, strict=True):
        assert stamp_s(a) == stamp_s(b)
        assert bytes(a.data) == bytes(b.data)
    after = driver.wait_counts(lambda c: c.get("resets", 0) > before.get("resets", 0))
    assert after.get("resets", 0) - before.get("resets", 0) == 1
    assert any("jumped back" in w for w in driver.probe.warnings_of(NODE))


def test_burst_waiting_for_odometry_processes_only_the_newest(driver: Driver) -> None:
    """30 clouds arrive before the odometry that covers them, one sample 0.34 s after the
    one before: the newest (at that sample) is processed, the queue stays bounded
    (max_pending_clouds) and the rest are counted as drops (overrun, or stale: in the gap).

    The clouds are sent 20 ms apart: the transport is best effort with a queue of five, and
    30 sent back to back can lose most of them before the node reads one (a loaded machine),
    leaving too few to fill its queue."""
    driver.t = round(driver.t + 5.0, 6)  # a clear step forward (not a jump)
    driver.good()
    before = driver.wait_counts()
    t0 = driver.t
    pts = wall_cloud(24, 32)
    stamps = [round(t0 + 0.01 * k, 6) for k in range(30)]
    n_before = len(driver.voxels)
    for s in stamps:
        driver.send(good_message(pts), s)
        driver.probe.spin(0.02)
    driver.probe.spin(0.1)
    last = stamps[-1]
    driver.odom(last)  # the only sample since t0 - DT/2: older pending clouds are in a gap
    out = driver.output_for(last)
    driver.expect(finite_points(pts), last, out)
    driver.probe.spin(0.3)
    new = driver.voxels[n_before:]
    assert [stamp_s(m) for m in new] == [last]
    after = driver.wait_counts(lambda c: c.get("processed", 0) > before.get("processed", 0))
    dropped = sum(after.get(k, 0) - before.get(k, 0) for k in ("overrun", "stale",
                                                                  "no_odometry"))
    assert dropped >= CFG.max_pending_clouds - 1
    assert after.get("processed", 0) - before.get("processed", 0) == 1
    driver.t = round(last + DT, 6)
    driver.good()


def test_odometry_slower_than_the_camera_loses_no_cloud(driver: Driver) -> None:
    """Odometry at a third of the camera's rate: each sample covers three waiting clouds,
    and all three are processed, in order, each as the reference registers it. A cloud in a
    gap of the odometry is dropped, and its stamp is on /diagnostics at once
    (``dropped_cloud_stamp_ns``: a paced replay does not wait for its answer)."""
    from chair_perception.nodes.common import DROPPED_STAMP_KEY

    driver.t = round(driver.t + 5.0, 6)
    driver.good()
    t0 = round(driver.t - DT / 2, 6)  # the last odometry sample
    pts = wall_cloud(24, 32)
    n_before = len(driver.voxels)
    stamps = [round(t0 + 0.05 * k, 6) for k in range(1, 10)]
    for k, s in enumerate(stamps):
        driver.send(good_message(pts), s)
        driver.probe.spin(0.05)
        if k % 3 == 2:
            driver.odom(s)
    for s in stamps:
        driver.expect(finite_points(pts), s, driver.output_for(s))
    assert [stamp_s(m) for m in driver.voxels[n_before:]] == stamps
    gap = round(stamps[-1] + 0.15, 6)
    driver.send(good_message(pts), gap)
    driver.probe.spin(0.05)
    driver.odom(round(stamps[-1] + 0.3, 6))  # 0.3 s after the sample before: a gap
    want = str(round(gap * 1e9))
    assert driver.probe.wait_for(
        lambda: driver.probe.diag_values(NODE).get(DROPPED_STAMP_KEY) == want, 4.0)
    driver.t = round(stamps[-1] + 0.3 + DT, 6)
    driver.good()


def test_free_burst_keeps_up_with_the_newest(driver: Driver) -> None:
    """Odometry first, then 30 camera-sized clouds back to back: outputs stay in order, what
    still comes after the burst is bounded by the queues, and the next cloud is processed.

    A best-effort transport may lose any cloud of the burst itself (the shared-memory
    segments fill up), so "caught up" is checked on one more cloud sent after it."""
    t0 = driver.t
    stamps = [round(t0 + 0.05 * k, 6) for k in range(31)]
    for s in stamps:
        driver.odom(s)
    driver.odom(stamps[-1] + 0.05)
    driver.probe.spin(0.1)
    pts = wall_cloud(144, 176)
    before = driver.wait_counts()
    n_before = len(driver.voxels)
    for s in stamps[:-1]:
        driver.send(good_message(pts), s)
        driver.probe.executor.spin_once(timeout_sec=0.0)
    at_last_publish = len(driver.voxels)
    driver.probe.spin(0.5)
    for _ in range(3):  # the same stamp again only if it was lost (else: an old stamp)
        driver.send(good_message(pts), stamps[-1])
        if driver.output_for(stamps[-1], timeout_s=5.0) is not None:
            break
    assert driver.output_for(stamps[-1], timeout_s=30.0) is not None
    driver.probe.spin(0.3)
    new = [stamp_s(m) for m in driver.voxels[n_before:]]
    assert new == sorted(new) and len(set(new)) == len(new)
    assert new[-1] == stamps[-1]
    # After the burst's last publish only what the writer and reader queues hold can come.
    tail = len(driver.voxels[at_last_publish:]) - 1
    assert tail <= 2 * SENSOR_QOS.depth + CFG.max_pending_clouds + 1, tail
    after = driver.wait_counts(lambda c: c.get("processed", 0) - before.get("processed", 0)
                               >= len(new))
    assert after.get("processed", 0) - before.get("processed", 0) == len(new)
    assert "processing_ms_median" in driver.probe.diag_values(NODE)


def test_huge_cloud_in_process() -> None:
    """A 2000x2000 cloud through the node's own callbacks (no transport): used correctly,
    and the next good cloud as if it never came."""
    import rclpy

    from chair_perception.nodes.voxel_preprocessor import VoxelPreprocessorNode

    args = ["--ros-args"]
    for k, v in OVERRIDES.items():
        args += ["-p", f"{k}:={ros_value(v)}"]
    rclpy.init(args=args)
    try:
        node = VoxelPreprocessorNode()
        published: list[PointCloud2] = []
        node._voxel_pub.publish = published.append  # type: ignore[method-assign]
        ref = Preprocessor(CFG)
        ref_odom = OdometryBuffer(CFG.odom_buffer_s, CFG.max_interpolation_gap_s,
                                  CFG.max_extrapolation_s)
        huge, small = wall_cloud(2000, 2000), wall_cloud(24, 32)
        for k, points in enumerate((huge, small)):
            t = T0 + DT * k
            for s in (t, t + DT / 2):
                p, q = pose(s)
                ref_odom.add(s, p, q)
                node._on_odom(pose_to_odometry(s, p, q))
            msg = good_message(points)
            msg.header = make_header("camera_optical_frame", t)
            node._on_cloud(msg)
            assert len(published) == k + 1
            pose_t = ref_odom.pose_at(t)
            assert pose_t is not None
            assert_same_voxels(published[-1], ref.process(finite_points(points), pose_t, t))
        node.destroy_node()
    finally:
        rclpy.try_shutdown()

