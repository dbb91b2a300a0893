"""The benchmark tools: suite list, offline bench, graph-timing analysis, rising camera."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from chair_perception.core.simulation import SimConfig, Simulator
from chair_perception.tools import bench, suite
from chair_perception.tools.bench_graph import START_NS, analyse

BAG = Path(__file__).resolve().parents[1] / "bags" / "single_chair_short"


def test_suite_list_is_fixed_heldout_and_disjoint_from_training() -> None:
    from chair_perception.tools.train import plan_runs

    a, b = suite.suite_entries(), suite.suite_entries()
    assert a == b
    assert {e.scene for e in a} >= set(suite.BUILTIN_SCENES) | {"random"}
    assert all(e.designs == "heldout" for e in a)
    used = {r.seed for q in (False, True) for runs in plan_runs(q) for r in runs}
    assert not used & {e.seed for e in a}
    suite.check_disjoint(a)
    assert all(e.frames == 7 for e in suite.suite_entries(7))


def test_check_disjoint_refuses_a_training_seed() -> None:
    with pytest.raises(ValueError, match="used by train"):
        suite.check_disjoint([suite.SuiteEntry("x", "cafeteria", 1, 10)])


def test_paper_parameters() -> None:
    from chair_perception.tools.detect import load_pipeline_config

    cfg = bench.paper_parameters(load_pipeline_config())
    assert all(f.num_particles == 1000 and f.max_parts == 5 for f in cfg.part_filters)
    assert tuple(cfg.preprocessor.window_voxels) == (21, 21, 15)
    assert len(cfg.part_filters) == 3


def test_the_paper_parameter_file_is_what_bench_times() -> None:
    """``--params config/paper.yaml`` (for ``launch``, ``bench --graph``, ``detect``) sets the
    same parameters as the offline ``bench``'s paper configuration, and nothing else."""
    from chair_perception.tools.detect import load_pipeline_config

    paper_file = Path(__file__).resolve().parents[1] / "config" / "paper.yaml"
    assert load_pipeline_config([paper_file]) == bench.paper_parameters(load_pipeline_config())
    assert load_pipeline_config([paper_file]) != load_pipeline_config()


def test_bench_on_a_few_frames(tmp_path: Path) -> None:
    from chair_perception.tools.detect import load_pipeline_config

    cfg = load_pipeline_config()
    fig = bench.run_bench([("short", BAG)], cfg, max_frames=4, progress=False)
    assert fig["frames"] == 4
    for stage in ("registration", "voxels", "shape_factors", "part_filter_leg",
                  "part_filter_seat", "part_filter_back", "verification", "total"):
        assert stage in fig["stages"]
        assert fig["stages"][stage]["p95_ms"] >= fig["stages"][stage]["median_ms"] >= 0
    assert set(fig["baseline_stages"]) == {"registration", "clustering", "total"}
    assert fig["pipeline_fps"] > 0 and fig["baseline_fps"] > 0
    assert fig["ratio"] == pytest.approx(fig["pipeline_fps"] / fig["baseline_fps"])
    assert fig["peak_rss_mb"] > 0
    assert fig["quality"]["overall"]["frames"] == 4
    text = bench.report(fig, cfg, None)
    assert "targets (issue 7)" in text and "part_filter_leg" in text


def test_bench_command_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from chair_perception.tools.cli import main

    out = tmp_path / "bench.json"
    code = main(["bench", str(BAG), "--frames", "3", "--json", str(out), "--quiet",
                 "--no-baseline-memory", "--as-configured"])
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["frames"] == 3
    assert "frames per second" in capsys.readouterr().out


def test_bench_bad_target_is_one_line_exit_2(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    from chair_perception.tools.cli import main

    (tmp_path / "empty").mkdir()
    code = main(["bench", str(tmp_path / "empty" / "nothing.mcap"), "--quiet",
                 "--no-baseline-memory"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bench:")


def _fake_listener(rate_hz: float, n: int, latency_s: float, lose: set[int]) -> SimpleNamespace:
    """Arrivals of a graph at ``rate_hz``: clock at odometry rate (2×), chairs ``latency_s``
    after the clock tick of their stamp, frames in ``lose`` never reach /parts/seat."""
    import threading

    period = 1e9 / rate_hz
    clock, cam, vox, leg, seat, back, chairs = {}, {}, {}, {}, {}, {}, {}
    for j in range(2 * n):
        ns = START_NS + round(j * period / 2)
        wall = 100.0 + j / (2 * rate_hz)
        clock[ns] = wall
        if j % 2 == 0:
            k = j // 2
            cam[ns] = wall + 0.003
            vox[ns] = wall + 0.02
            leg[ns] = back[ns] = wall + 0.04
            if k not in lose:
                seat[ns] = wall + 0.04
                chairs[ns] = wall + latency_s
    arr = {"camera": cam, "voxels": vox, "parts/leg": leg, "parts/seat": seat,
           "parts/back": back, "chairs": chairs}
    return SimpleNamespace(lock=threading.Lock(), clock_arrival=clock, arrivals=arr,
                           clock_at_chairs={ns: ns + round(1e9 * 0.05) for ns in chairs},
                           diagnostics={"voxel_preprocessor": {"overrun": "0"}},
                           part_types=("leg", "seat", "back"))


def test_graph_analysis_latency_and_lost_frames() -> None:
    fake = _fake_listener(15.0, 60, 0.07, lose={10, 11})
    fig = analyse(fake, 100.0, 104.0, 15.0)  # type: ignore[arg-type]
    assert fig["frames_sent"] == 60
    assert fig["latency_ms"]["median"] == pytest.approx(70.0, abs=1e-6)
    assert fig["latency_ms"]["p95"] == pytest.approx(70.0, abs=1e-6)
    lost = fig["lost_by_stage"]
    assert lost["part_filter_seat (/voxels -> /parts/seat)"] == 2
    assert lost["voxel_preprocessor (sent -> /voxels)"] == 0
    assert lost["structure_verifier (all parts -> /chairs)"] == 0
    assert fig["latency_vs_clock_at_arrival_ms"]["median"] == pytest.approx(50.0)
    assert fig["latency_from_cloud_sent_ms"]["median"] == pytest.approx(67.0, abs=1e-6)
    # A replayed bag: the cloud's arrival is the sending time.
    bag = analyse(fake, 100.0, 104.0, 15.0, "bag")  # type: ignore[arg-type]
    assert bag["frames_sent"] == 60
    assert bag["latency_ms"]["median"] == pytest.approx(67.0, abs=1e-6)
    assert bag["lost_by_stage"]["part_filter_seat (/voxels -> /parts/seat)"] == 2


def test_graph_runs_are_summarised_by_median_min_and_max() -> None:
    from chair_perception.tools.bench_graph import run_summary, summary_report

    runs = []
    for lose, latency_s in (({3}, 0.07), (set(), 0.05), ({1, 2, 5, 8}, 0.2)):
        fig = analyse(_fake_listener(15.0, 60, latency_s, lose), 100.0, 104.0, 15.0)  # type: ignore[arg-type]
        fig["node_cpu_cores"] = {"a": 0.5, "b": 1.0}
        fig["machine_cpu_cores"] = {"busy": 1.7, "graph_nodes": 1.5, "bench": 0.1,
                                    "other": 0.1, "steal": 0.02}
        runs.append(fig)
    summary = run_summary(runs)
    assert summary["frames_lost"] == {"median": 1.0, "min": 0.0, "max": 4.0}
    assert summary["chairs_reached"]["median"] == 59.0
    assert summary["latency_p95_ms"]["median"] == pytest.approx(70.0, abs=1e-6)
    assert summary["latency_p95_ms"]["max"] == pytest.approx(200.0, abs=1e-6)
    assert summary["graph_nodes_cores"]["min"] == pytest.approx(1.5)
    assert summary["other_cores"]["max"] == pytest.approx(0.1)
    text = summary_report(runs, 15.0)
    assert "0-4 frames lost -> met in 1 of 3 runs" in text
    assert "met in 2 of 3 runs" in text  # p95 under 150 ms in the first two
    assert len([ln for ln in text.splitlines() if ln.split()[:1] in (["1"], ["2"], ["3"])]) == 3


def test_the_machine_share_splits_busy_time_into_the_graph_this_process_and_the_rest() -> None:
    from chair_perception.tools.bench_graph import machine_cpu_s, machine_share

    share = machine_share((10.0, (100.0, 1.0), 5.0), (20.0, (118.0, 1.5), 6.0),
                          {"a": 0.8, "b": 0.6})
    assert share == pytest.approx({"busy": 1.8, "graph_nodes": 1.4, "bench": 0.1,
                                   "other": 0.3, "steal": 0.05})
    assert machine_share((10.0, None, 5.0), (20.0, (1.0, 0.0), 6.0), {}) is None
    if Path("/proc/stat").exists():
        import time

        a = machine_cpu_s()
        t = time.process_time()
        while time.process_time() - t < 0.2:
            pass
        b = machine_cpu_s()
        assert a is not None and b is not None
        assert b[0] - a[0] >= 0.1 and b[1] >= a[1]


def test_the_listener_reads_a_serialized_messages_stamp_without_deserializing_it() -> None:
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import PointCloud2

    from chair_perception.tools.bench_graph import header_stamp_ns

    cloud = PointCloud2()
    cloud.header.stamp.sec, cloud.header.stamp.nanosec = 1234, 567_890_123
    cloud.header.frame_id = "odom"
    cloud.data = bytes(4000)
    assert header_stamp_ns(serialize_message(cloud)) == 1_234_567_890_123
    poses = PoseArray()
    poses.header.stamp.sec, poses.header.stamp.nanosec = 7, 5
    assert header_stamp_ns(serialize_message(poses)) == 7_000_000_005
    # Big-endian CDR names its byte order in the encapsulation header.
    big = b"\x00\x00\x00\x00" + (1234).to_bytes(4, "big") + (5).to_bytes(4, "big")
    assert header_stamp_ns(big) == 1_234_000_000_005
    with pytest.raises(ValueError, match="no header stamp"):
        header_stamp_ns(b"\x00\x01\x00\x00\x01")


@pytest.mark.parametrize("extra", [["--repeat", "0"], ["--repeat", "2", "--domain-id", "150"]])
def test_graph_bench_refuses_a_bad_repeat(extra: list[str],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    from chair_perception.tools.cli import main

    assert main(["bench", "--graph", "--duration", "1", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bench: --")


def test_rising_camera_trajectory() -> None:
    cfg = SimConfig(duration_s=2.0, frame_rate_hz=5.0, trajectory="rise", rise_start_z_m=-0.5,
                    rise_end_z_m=0.3)
    sim = Simulator.from_seed("paper1_rising", 3, designs="train", config=cfg)
    assert sim.frame_count == 10
    chair = [o for o in sim.objects if o.kind == "chair"]
    assert len(chair) == 1
    z = [sim.true_T_world_base(sim.frame_stamp(k))[2, 3] for k in range(sim.frame_count)]
    assert z[0] == pytest.approx(-0.5)
    assert np.all(np.diff(z) > 0)
    f = sim.frame(5)
    assert f.true_T_world_base[2, 3] == pytest.approx(cfg.base_height_m(1.0))
    # The robot stands: odometry is exact and carries the height.
    assert f.true_pose == pytest.approx(sim.scene.start_pose)
    odo = sim.odometry_sample(10)
    assert odo.position_m[2] == pytest.approx(cfg.base_height_m(1.0))
    assert odo.T_odom_base[2, 3] == pytest.approx(odo.position_m[2])
    np.testing.assert_allclose(f.odom_T_odom_base[:3, 3], [0.0, 0.0, f.true_T_world_base[2, 3]],
                               atol=1e-12)
    assert np.isfinite(f.points_optical).all(axis=-1).sum() > 1000
    # Driving runs keep base_link on the floor.
    assert SimConfig().base_height_m(3.0) == 0.0


def test_bench_voxels_times_the_voxels_message(capsys: pytest.CaptureFixture[str]) -> None:
    from chair_perception.tools.cli import main

    assert main(["bench-voxels", "--frames", "2", "--scene", "room"]) == 0
    out = capsys.readouterr().out
    for step in ("build + serialize (preprocessor)", "deserialize (each subscriber)",
                 "to a VoxelFrame (part filter)", "to voxel centres (verifier)"):
        line = next(x for x in out.splitlines() if x.startswith(step))
        assert float(line.split()[-2]) > 0.0  # median ms


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_graph_bench_reads_the_cpu_of_the_node_processes_it_started() -> None:
    import subprocess
    import sys
    import time

    from chair_perception.tools.bench_graph import node_cpu_s

    spin = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.6: pass\n" \
           "time.sleep(30)"
    child = subprocess.Popen([sys.executable, "-c", spin, "--ros-args", "-r", "__node:=spinner"])
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        deadline = time.monotonic() + 20.0
        while node_cpu_s().get("spinner", 0.0) < 0.6 and time.monotonic() < deadline:
            time.sleep(0.1)
        cpu = node_cpu_s()
        assert 0.6 <= cpu["spinner"] < 5.0, cpu
        assert "" not in cpu and None not in cpu  # a child without a node name is none
        assert node_cpu_s(parent=child.pid) == {}
    finally:
        child.kill()
        other.kill()
        child.wait()
        other.wait()
