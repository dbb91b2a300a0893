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
    json.dumps(s)


def test_cli_on_files(tmp_path: Path) -> None:
    from chair_perception.core.ground_truth import save_ground_truth
    from chair_perception.tools.cli import main

    gt = truth()
    rec = tmp_path / "rec"
    rec.mkdir()
    save_ground_truth(rec / "ground_truth.json", scene=gt.scene, seed=0, camera={},
                      mount_xyz=gt.mount_xyz, mount_rpy=gt.mount_rpy, objects=gt.objects,
                      frames=gt.frames)
    (rec / "detections.jsonl").write_text(
        "\n".join(json.dumps(line(1.0 + 0.1 * k, [])) for k in range(20)) + "\n")
    out = tmp_path / "e.json"
    assert main(["evaluate", str(tmp_path), "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["overall"]["in_view_recall"] == 0.0
    assert main(["evaluate", str(rec / "detections.jsonl")]) == 2  # no --truth
