"""`chair-perception evaluate`: figures on a hand-made ground truth."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from chair_perception.core.ground_truth import FrameTruth, GroundTruth, ObjectTruth, PartBox
from chair_perception.tools.evaluate import evaluate_scene


def truth(frames: int = 20) -> GroundTruth:
    chair = ObjectTruth(1, "chair", "chair/x", [2.0, 0.0, 0.45], 0.5, (
        PartBox("leg", [2.2, 0.2, 0.22], [0.03, 0.03, 0.44]),
        PartBox("seat", [2.0, 0.0, 0.45], [0.4, 0.4, 0.03], 0.5),
    ))
    table = ObjectTruth(2, "table", "table/x", [4.0, 1.0, 0.72], 0.0, ())
    # odom = world shifted by (0.1, 0) (drift)
    t = np.eye(4)
    t[0, 3] = 0.1
    fr = tuple(FrameTruth(1.0 + 0.1 * k, t, (0, 0, 0), (0.1, 0, 0), (1, 2)) for k in range(frames))
    return GroundTruth("s", 0, {}, (0, 0, 1.1), (0, 0.26, 0), (chair, table), fr)


def _saved_truth(folder: Path) -> Path:
    """``truth()`` written as a recording's ground_truth.json; the folder."""
    from chair_perception.core.ground_truth import save_ground_truth

    gt = truth()
    folder.mkdir()
    save_ground_truth(folder / "ground_truth.json", scene=gt.scene, seed=0, camera={},
                      mount_xyz=gt.mount_xyz, mount_rpy=gt.mount_rpy, objects=gt.objects,
                      frames=gt.frames)
    return folder


def line(stamp: float, chairs: list[dict]) -> dict:
    return {"stamp": stamp, "chairs": chairs}


def test_scores() -> None:
    gt = truth()
    lines = []
    for k in range(20):
        chairs = []
        if k >= 10:  # found from frame 10 on, 2 cm off, yaw 10 degrees off, in odom
            chairs.append({"position": [2.12, 0.0, 0.45], "yaw": 0.5 + math.radians(10),
                           "score": 5, "parts": [{"type": "leg", "center": [2.33, 0.2, 0.3],
                                                  "size": [0.03, 0.03, 0.3], "yaw": 0.0,
                                                  "probability": 0.9}]})
        if k == 15:  # a false chair at the table
            chairs.append({"position": [4.1, 1.0, 0.7], "yaw": 0.0, "score": 3, "parts": []})
        lines.append(line(1.0 + 0.1 * k, chairs))
    s = evaluate_scene("s", lines, gt).summary()
    # expected from frame 7 (8th in-view frame) on: 13 frames, recalled 10.
    assert s["counts"]["expected"] == 13
    assert s["in_view_recall"] == pytest.approx(10 / 13)
    assert s["precision"] == pytest.approx(10 / 11)
    assert s["false_chairs_per_frame"] == pytest.approx(1 / 20)
    assert s["false_chairs_near"] == {"table": 1}
    assert s["seat_centre_error_m_median"] == pytest.approx(0.02, abs=1e-9)
    assert s["yaw_error_deg_median"] == pytest.approx(10.0)
    assert s["frames_to_first_detection_median"] == 10
    assert s["chairs_known_at_end"] == 1.0
    assert s["parts"]["leg"]["precision"] == 1.0 and s["parts"]["leg"]["recall"] == 1.0
    assert s["parts"]["seat"]["recall"] == 0.0


def test_the_seat_centre_error_is_told_apart_horizontally_and_in_height() -> None:
    gt = truth()  # the chair's seat centre in odom: (2.1, 0.0, 0.45)
    lines = [line(1.0 + 0.1 * k, [{"position": [2.13, 0.04, 0.40], "yaw": 0.5, "score": 5,
                                   "parts": []}]) for k in range(20)]
    s = evaluate_scene("s", lines, gt).summary()
    assert s["seat_centre_error_m_median"] == pytest.approx(math.sqrt(0.05**2 + 0.05**2))
    assert s["seat_centre_error_xy_m_median"] == pytest.approx(0.05)
    assert s["seat_centre_error_z_m_median"] == pytest.approx(-0.05)
    json.dumps(s)


def test_missed_frames_are_told_apart_before_and_after_the_first_detection() -> None:
    """Where the recall goes: a chair not yet found, or found and then lost or misplaced."""
    gt = truth()
    at = {"position": [2.12, 0.0, 0.45], "yaw": 0.5, "score": 5, "parts": []}
    off = {**at, "position": [2.62, 0.0, 0.45]}  # 0.5 m off its place
    lines = [line(1.0 + 0.1 * k, [at] if 10 <= k < 15 else [off] if k in (17, 18) else [])
             for k in range(20)]
    s = evaluate_scene("s", lines, gt).summary()
    # in view and counted from frame 7: 7-9 not yet found, 15-19 lost (17, 18 misplaced).
    assert s["counts"]["expected"] == 13 and s["counts"]["recalled"] == 5
    assert s["missed_chair_frames"] == {"before_first_detection": 3,
                                        "after_first_detection": 5}
    both = evaluate_scene("s", lines, gt)
    both.merge(evaluate_scene("s", lines, gt))
    assert both.summary()["missed_chair_frames"]["after_first_detection"] == 10


def test_cli_on_files(tmp_path: Path) -> None:
    from chair_perception.tools.cli import main

    rec = _saved_truth(tmp_path / "rec")
    (rec / "detections.jsonl").write_text(
        "\n".join(json.dumps(line(1.0 + 0.1 * k, [])) for k in range(20)) + "\n")
    out = tmp_path / "e.json"
    assert main(["evaluate", str(tmp_path), "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["overall"]["in_view_recall"] == 0.0
    assert data["overall"]["missed_chair_frames"] == {"before_first_detection": 13,
                                                      "after_first_detection": 0}
    assert main(["evaluate", str(rec / "detections.jsonl")]) == 2  # no --truth


def test_a_recording_of_chairs_scores_as_its_lines(tmp_path: Path) -> None:
    """/chairs of a graph recording (PoseArray, odom) gives the figures its JSON lines give,
    without the parts (a PoseArray has none); a recording without /chairs is a clear error."""
    from chair_perception.io.bags import BagWriter
    from chair_perception.io.messages import pose_array
    from chair_perception.tools.cli import main
    from chair_perception.tools.evaluate import read_detections

    rec = _saved_truth(tmp_path / "truth")
    lines = []
    for k in range(20):
        chairs = [{"position": [2.12, 0.01, 0.45], "yaw": 0.5 + math.radians(10 + k)}]
        if k == 15:
            chairs.append({"position": [4.1, 1.0, 0.7], "yaw": -2.0})
        lines.append(line(1.0 + 0.1 * k, chairs if k >= 10 else []))
    graph = tmp_path / "graph"
    with BagWriter(graph) as w:
        w.add_topic("/chairs", "geometry_msgs/msg/PoseArray")
        for d in lines:
            msg = pose_array([c["position"] for c in d["chairs"]],
                             [c["yaw"] for c in d["chairs"]], "odom", d["stamp"])
            w.write("/chairs", msg, int(d["stamp"] * 1e9))
    back = read_detections(graph)
    assert [d["stamp"] for d in back] == pytest.approx([d["stamp"] for d in lines])
    for got, want in zip(back, lines, strict=True):
        assert len(got["chairs"]) == len(want["chairs"])
        for g, c in zip(got["chairs"], want["chairs"], strict=True):
            np.testing.assert_allclose(g["position"], c["position"])
            assert math.remainder(g["yaw"] - c["yaw"], 2 * math.pi) == pytest.approx(0, abs=1e-9)
    jsonl = tmp_path / "lines.jsonl"
    jsonl.write_text("".join(json.dumps(d) + "\n" for d in lines))
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["evaluate", str(graph), "--truth", str(rec), "--json", str(a)]) == 0
    assert main(["evaluate", str(jsonl), "--truth", str(rec), "--json", str(b)]) == 0
    fa, fb = json.loads(a.read_text())["overall"], json.loads(b.read_text())["overall"]
    assert fa["in_view_recall"] == fb["in_view_recall"] == pytest.approx(10 / 13)
    assert fa["false_chairs_per_frame"] == fb["false_chairs_per_frame"] == pytest.approx(1 / 20)
    assert fa["yaw_error_deg_median"] == pytest.approx(fb["yaw_error_deg_median"])
    assert fa["parts"] == fb["parts"] == {}  # not measured, rather than a recall of 0
    empty = tmp_path / "empty"
    with BagWriter(empty) as w:
        w.add_topic("/odom", "nav_msgs/msg/Odometry")
    assert main(["evaluate", str(empty), "--truth", str(rec)]) == 2


def test_parts_of_a_chair_without_part_boxes_are_not_scored() -> None:
    """A furniture model's truth has no part boxes: its reported parts are neither right nor
    wrong, and the chair itself is scored as any other."""
    gt = truth()
    bare = ObjectTruth(1, "chair", "mesh/x", [2.0, 0.0, 0.45], 0.5, ())
    gt = GroundTruth(gt.scene, gt.seed, gt.camera, gt.mount_xyz, gt.mount_rpy,
                     (bare, gt.objects[1]), gt.frames)
    leg = {"type": "leg", "center": [2.33, 0.2, 0.3], "size": [0.03, 0.03, 0.3], "yaw": 0.0,
           "probability": 0.9}
    lines = [line(1.0 + 0.1 * k, [{"position": [2.12, 0.0, 0.45], "yaw": 0.5, "score": 5,
                                   "parts": [leg]}]) for k in range(20)]
    s = evaluate_scene("s", lines, gt).summary()
    assert s["in_view_recall"] == 1.0 and s["precision"] == 1.0
    assert s["parts"] == {}


def test_a_looping_run_is_scored_pass_by_pass(tmp_path: Path) -> None:
    """A recording of a looping run: two passes over the same 20 frames, written one after
    the other with the same log times (sim time). The first finds the chair at frame 10, the
    second at frame 12 and stops after frame 15 (the run's time limit). Each pass is scored
    from its own start and up to its own last line: frames to the first find 10 and 12, the
    chair known at the end of both; sorted by log time the two passes would interleave."""
    from chair_perception.io.bags import BagReader, BagWriter
    from chair_perception.io.messages import pose_array
    from chair_perception.tools.cli import main
    from chair_perception.tools.evaluate import passes, read_detections

    rec = _saved_truth(tmp_path / "truth")
    first = [line(1.0 + 0.1 * k, [{"position": [2.12, 0.0, 0.45], "yaw": 0.5}] if k >= 10
                  else []) for k in range(20)]
    second = [line(1.0 + 0.1 * k, [{"position": [2.12, 0.0, 0.45], "yaw": 0.5}] if k >= 12
                   else []) for k in range(16)]
    graph = tmp_path / "graph"
    with BagWriter(graph) as w:
        w.add_topic("/chairs", "geometry_msgs/msg/PoseArray")
        for d in first + second:
            msg = pose_array([c["position"] for c in d["chairs"]],
                             [c["yaw"] for c in d["chairs"]], "odom", d["stamp"])
            w.write("/chairs", msg, int(d["stamp"] * 1e9))
    with BagReader(graph, topics=["/chairs"]) as reader:
        logged = [m.stamp_ns for m in reader.messages()]
        written = [m.stamp_ns for m in reader.messages_as_written()]
    assert logged == sorted(logged) and written != logged
    back = read_detections(graph)
    assert [len(p) for p in passes(back)] == [20, 16]
    out = tmp_path / "a.json"
    assert main(["evaluate", str(graph), "--truth", str(rec), "--json", str(out)]) == 0
    s = json.loads(out.read_text())["overall"]
    assert s["counts"]["expected"] == 13 + 9
    assert s["in_view_recall"] == pytest.approx((10 + 4) / (13 + 9))
    assert s["chairs_known_at_end"] == 1.0
    assert s["missed_chair_frames"]["after_first_detection"] == 0
    assert s["frames_to_first_detection_median"] == pytest.approx(11.0)
