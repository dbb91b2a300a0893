"""`chair-perception detect` on a tiny recording: output format, errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from chair_perception.core.classifier import PartClassifier
from chair_perception.core.features import FeatureSpec, feature_names
from chair_perception.core.verification import Chair, ChairPart
from chair_perception.tools.detect import chair_to_json

REPO = Path(__file__).resolve().parents[1]


def fake_models(tmp: Path) -> Path:
    """Classifier models that find nothing (p = 0.2 everywhere) and a params file using them."""
    spec = FeatureSpec()
    names = feature_names(spec)
    lines = []
    for t in ("leg", "seat", "back"):
        n = len(names)
        clf = PartClassifier(t, tuple(names), spec, np.zeros(n), np.ones(n), np.zeros(n), 0.0,
                             1.0, math.log(0.25))
        path = tmp / f"{t}.json"
        path.write_text(json.dumps(clf.to_mapping()))
        lines.append(f"part_filter_{t}:\n  ros__parameters:\n    model_path: {path}\n"
                     "    num_particles: 64\n")
    lines.append("voxel_preprocessor:\n  ros__parameters:\n    window_voxels: [5, 5, 3]\n")
    # The flat classifiers still leave a few random boxes on the wall; with the learned
    # per-type weights one leg, a seat and a back in relation can pass 2.9, so this test of
    # the output format keeps the paper's equal votes (three random parts stay below 2.9).
    lines.append("structure_verifier:\n  ros__parameters:\n    vote_weighting: equal\n")
    params = tmp / "params.yaml"
    params.write_text("".join(lines))
    return params


def tiny_recording(path: Path, frames: int = 6, odom_every: int = 1) -> None:
    """A robot creeping towards a wall: organised clouds at 10 Hz, odometry at 20 Hz (every
    ``odom_every``-th sample of it)."""
    from chair_perception.io.bags import BagWriter
    from chair_perception.io.messages import make_header, pose_to_odometry
    from chair_perception.io.pointcloud import make_cloud

    h, w = 12, 16
    u, v = np.meshgrid(np.linspace(-0.4, 0.4, w), np.linspace(-0.3, 0.3, h))
    with BagWriter(path) as bag:
        for j in range(2 * frames + 4):
            t = 1.0 + 0.05 * j
            ns = round(t * 1e9)
            odom = pose_to_odometry(t, [0.1 * t, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
            if j % odom_every == 0:
                bag.write("/odom", odom, ns)
            if j % 2 == 1 and j // 2 < frames:
                ts = t - 0.05
                z = np.full((h, w), 3.0 - 0.1 * ts, dtype=np.float32)
                z[0, 0] = np.nan
                cloud = make_cloud({"x": u * z, "y": v * z, "z": z,
                                    "intensity": np.ones((h, w))},
                                   make_header("camera_optical_frame", ts),
                                   organised_shape=(h, w))
                bag.write("/camera/points", cloud, ns)


def run_detect(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "chair_perception.tools.cli", "detect", *args],
                          capture_output=True, text=True, cwd=REPO, timeout=120)


def test_detect_writes_one_line_a_cloud(tmp_path: Path) -> None:
    bag = tmp_path / "rec"
    tiny_recording(bag)
    out = tmp_path / "det.jsonl"
    res = run_detect(str(bag), "--output", str(out), "--params", str(fake_models(tmp_path)))
    assert res.returncode == 0, res.stderr
    lines = out.read_text().splitlines()
    assert len(lines) == 6
    stamps = [json.loads(x)["stamp"] for x in lines]
    np.testing.assert_allclose(stamps, 1.0 + 0.1 * np.arange(6), atol=1e-9)
    assert all(json.loads(x)["chairs"] == [] for x in lines)
    assert "6 clouds" in res.stderr
    # --max-frames stops early.
    res = run_detect(str(bag), "-o", str(out), "--params", str(fake_models(tmp_path)),
                     "--max-frames", "2", "--quiet")
    assert res.returncode == 0 and len(out.read_text().splitlines()) == 2


def test_odometry_slower_than_the_gap_limit_is_named(tmp_path: Path) -> None:
    """Odometry samples 0.3 s apart, over the 0.2 s ``max_interpolation_gap_s``: the clouds
    between them are dropped, and detect says why and what to raise; raised, every cloud
    is processed (three of them waiting for one sample together)."""
    bag = tmp_path / "rec"
    tiny_recording(bag, odom_every=6)
    out = tmp_path / "det.jsonl"
    models = str(fake_models(tmp_path))
    res = run_detect(str(bag), "--output", str(out), "--params", models)
    assert res.returncode == 0, res.stderr
    assert "gaps of the odometry up to 0.300 s long, longer than max_interpolation_gap_s " \
        "(0.2 s" in res.stderr, res.stderr
    gap = tmp_path / "gap.yaml"
    gap.write_text("/**:\n  ros__parameters:\n    max_interpolation_gap_s: 0.35\n")
    res = run_detect(str(bag), "--output", str(out), "--params", models, "--params", str(gap))
    assert res.returncode == 0, res.stderr
    assert len(out.read_text().splitlines()) == 6 and "dropped: none" in res.stderr


@pytest.mark.parametrize("kind", ["missing", "garbage"])
def test_bad_recording_one_line_nonzero(tmp_path: Path, kind: str) -> None:
    bag = tmp_path / "bad"
    if kind == "garbage":
        bag.mkdir()
        (bag / "bad_0.mcap").write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 50)
    res = run_detect(str(bag), "--output", str(tmp_path / "o.jsonl"),
                     "--params", str(fake_models(tmp_path)))
    assert res.returncode != 0
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "Traceback" not in res.stderr


def test_chair_json_format() -> None:
    part = ChairPart("leg", np.array([1.0, 2.0, 0.2]), np.array([0.03, 0.03, 0.4]), 0.0, 0.9)
    ch = Chair(np.array([1.2, 2.1, 0.45]), 0.5, 3.7, (part,), track_id=4, in_view=False)
    d = chair_to_json(ch)
    assert d == {"id": 4, "position": [1.2, 2.1, 0.45], "yaw": 0.5, "score": 3.7,
                 "in_view": False, "parts": [{"type": "leg", "center": [1.0, 2.0, 0.2],
                                              "size": [0.03, 0.03, 0.4], "yaw": 0.0,
                                              "probability": 0.9}]}
    json.dumps(d)


def test_a_recording_without_odometry_runs_with_static_base(tmp_path: Path) -> None:
    """--static-base: a camera standing still, no /odom recorded; every cloud is processed at
    the odom origin, as with odometry saying so at every cloud's stamp."""
    from chair_perception.io.bags import BagReader, BagWriter
    from chair_perception.io.messages import pose_to_odometry

    sample = Path(__file__).resolve().parents[1] / "bags" / "single_chair_short"
    bare, still = tmp_path / "bare", tmp_path / "still"
    clouds = 0
    with BagReader(sample) as reader, BagWriter(bare) as w_bare, BagWriter(still) as w_still:
        for m in reader.messages():
            if m.topic == "/odom":
                continue
            if m.topic == "/camera/points":
                clouds += 1
                stamp = reader.deserialize(m).header.stamp
                s = stamp.sec + 1e-9 * stamp.nanosec
                w_still.write("/odom", pose_to_odometry(
                    s, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], frame_id="odom",
                    child_frame_id="base_link"), m.stamp_ns)
            w_bare.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
            w_still.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
    res = run_detect(str(bare), "-o", str(tmp_path / "x.jsonl"), "--threads", "1")
    assert res.returncode == 2 and "no /odom topic" in res.stderr
    a, b = tmp_path / "static.jsonl", tmp_path / "odom.jsonl"
    assert run_detect(str(bare), "-o", str(a), "--threads", "1", "--static-base",
                      "--quiet").returncode == 0
    assert run_detect(str(still), "-o", str(b), "--threads", "1", "--quiet").returncode == 0
    lines = a.read_text().splitlines()
    assert len(lines) == clouds
    assert lines == b.read_text().splitlines()


def test_odometry_from_tf_gives_the_same_lines(tmp_path: Path) -> None:
    """A recording whose odometry is only on /tf (odom -> base_link, beside a map -> odom
    that is ignored): the odometry is read from it, said once, and gives the lines of the
    same recording with /odom."""
    from chair_perception.core.geometry import pose_to_transform
    from chair_perception.io.bags import BagReader, BagWriter
    from chair_perception.io.messages import odometry_to_pose
    from chair_perception.io.tf_static import TF_TYPE, tf_message_cdr

    sample = REPO / "bags" / "single_chair_short"
    tf_only = tmp_path / "tf_only"
    shift = pose_to_transform([5.0, -2.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    with BagReader(sample) as reader, BagWriter(tf_only) as writer:
        for m in reader.messages():
            if m.topic == "/odom":
                odom = reader.deserialize(m)
                _, position, quat = odometry_to_pose(odom)
                stamp = odom.header.stamp
                writer.write_raw("/tf", TF_TYPE, tf_message_cdr(
                    [("map", "odom", shift),
                     ("odom", "base_link", pose_to_transform(position, quat))],
                    stamp.sec * 1_000_000_000 + stamp.nanosec), m.stamp_ns)
                continue
            writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
    a, b = tmp_path / "tf.jsonl", tmp_path / "odom.jsonl"
    res = run_detect(str(tf_only), "-o", str(a), "--threads", "1")
    assert res.returncode == 0, res.stderr
    assert "odometry from /tf" in res.stderr and "dropped: none" in res.stderr, res.stderr
    assert run_detect(str(sample), "-o", str(b), "--threads", "1", "--quiet").returncode == 0
    lines = a.read_text().splitlines()
    assert lines and lines == b.read_text().splitlines()
    assert any(json.loads(x)["chairs"] for x in lines)  # the comparison has chairs in it


def test_a_looping_runs_recording_is_read_loop_by_loop(tmp_path: Path) -> None:
    """A recording of a looping run, as the recorder writes it: the stamps start again, the
    log times go on. Each loop starts the pipeline again (on the odometry's jump, which comes
    before the loop's first cloud, as on the cloud's), and no cloud is lost at the seam."""
    from recording_helpers import write_looped

    sample = REPO / "bags" / "single_chair_short"
    looped = tmp_path / "looped"
    write_looped(sample, looped)
    one, two = tmp_path / "one.jsonl", tmp_path / "two.jsonl"
    assert run_detect(str(sample), "-o", str(one), "--threads", "1", "--quiet").returncode == 0
    res = run_detect(str(looped), "-o", str(two), "--threads", "1")
    assert res.returncode == 0, res.stderr
    assert "dropped: none" in res.stderr, res.stderr
    first = one.read_text().splitlines()
    lines = two.read_text().splitlines()
    assert len(lines) == 2 * len(first)
    stamps = [json.loads(x)["stamp"] for x in lines]
    assert stamps[: len(first)] == stamps[len(first):]
    assert any(json.loads(x)["chairs"] for x in lines[len(first):])  # found again
