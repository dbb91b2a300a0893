"""The PNG tools: part counts, snapshots, ROC curves (tiny runs; files written, non-empty)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from chair_perception.tools import plot

BAG = Path(__file__).resolve().parents[1] / "bags" / "single_chair_short"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG_MAGIC


def _synthetic_record(rng: np.random.Generator, frames: int = 12) -> plot.RunRecord:
    rec = plot.RunRecord(threshold=2.9)
    for k in range(frames):
        rec.stamps_s.append(1.0 + k / 15)
        for t, m in (("leg", 5), ("seat", 4)):
            p = rng.random(m + 1)
            rec.counts.setdefault(t, []).append(p / p.sum())
        rec.max_vote.append(0.3 * k)
        rec.verified.append(int(k > 9))
    return rec


def test_plot_counts_synthetic(tmp_path: Path, rng: np.random.Generator) -> None:
    rec = _synthetic_record(rng)
    assert rec.count_matrix("leg").shape == (12, 6)
    out = plot.plot_counts(rec, tmp_path / "c.png", title="t", marks={"k=5": 5})
    assert _is_png(out)


def test_plot_snapshot_and_roc_synthetic(tmp_path: Path, rng: np.random.Generator) -> None:
    from chair_perception.core.parts import PartEstimates
    from chair_perception.core.verification import Chair, ChairPart

    n, m = 40, 5
    boxes = np.zeros((n, m, 7))
    boxes[:, :, :3] = rng.normal([2.0, 0.0, 0.3], 0.1, (n, m, 3))
    boxes[:, :, 3:6] = (0.03, 0.03, 0.3)
    counts = rng.integers(0, m + 1, n)
    legs = PartEstimates("leg", 1.0, np.array([[2.0, 0.1, 0.2]]), np.array([[0.03, 0.03, 0.4]]),
                         np.zeros(1), np.ones(1), np.full((1, 3), 0.01),
                         np.array([0.1, 0.9, 0, 0, 0, 0]))
    chair = Chair(np.array([2.0, 0.0, 0.45]), 0.3, 3.5,
                  (ChairPart("seat", np.array([2.0, 0.0, 0.45]), np.array([0.4, 0.4, 0.05]),
                             0.3, 0.9),))
    snap = plot.Snapshot(
        index=3, stamp_s=1.2, cloud_m=rng.normal([2, 0, 0.5], 0.3, (500, 3)),
        voxel_centers_m=rng.normal([2, 0, 0.5], 0.2, (300, 3)),
        shape_factors=rng.dirichlet((1, 1, 1), 300).astype(np.float32),
        voxel_size_m=np.array([0.015, 0.015, 0.07]),
        particles={"leg": (boxes, counts, np.full(n, 1 / n))}, parts={"leg": legs},
        verified=[chair], chairs=[chair], camera_xyz_m=np.array([0.0, 0.0, 1.1]))
    assert _is_png(plot.plot_snapshot(snap, tmp_path / "s.png"))
    curves = {"leg": {"fpr": np.array([0, 0.1, 1.0]), "tpr": np.array([0, 0.8, 1.0]),
                      "auc": 0.85, "source": "test"}}
    assert _is_png(plot.plot_roc(curves, tmp_path / "r.png"))


def test_roc_curves_from_stored_data(tmp_path: Path) -> None:
    doc = {"leg": {"auc_heldout": 0.9, "roc": {"fpr": [0, 0.2, 1], "tpr": [0, 0.9, 1]}}}
    (tmp_path / "training_metrics.json").write_text(json.dumps(doc))
    curves = plot.roc_curves(tmp_path, ("leg",))
    assert curves["leg"]["auc"] == 0.9
    np.testing.assert_allclose(curves["leg"]["tpr"], [0, 0.9, 1])


def test_plot_commands_on_the_sample_bag(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from chair_perception.tools.cli import main

    counts = tmp_path / "counts.png"
    assert main(["plot", "counts", str(BAG), "--frames", "4", "--out", str(counts)]) == 0
    assert _is_png(counts)
    snap = tmp_path / "snap.png"
    assert main(["plot", "snapshot", str(BAG), "--frame", "2", "--out", str(snap)]) == 0
    assert _is_png(snap)
    assert snap.stat().st_size < 300 * 1024
    assert "wrote" in capsys.readouterr().out


def test_snapshot_beyond_the_recording_is_exit_2(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from chair_perception.tools.cli import main

    code = main(["plot", "snapshot", str(BAG), "--frame", "10000", "--out",
                 str(tmp_path / "x.png")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "beyond" in err[0]


def test_collect_run_keeps_counts_and_snapshot() -> None:
    from chair_perception.tools.detect import load_pipeline_config

    cfg = load_pipeline_config()
    rec = plot.collect_run(BAG, cfg, max_frames=3, snapshot_frames=(1,))
    assert len(rec.stamps_s) == 3 == len(rec.max_vote) == len(rec.lines)
    for t in cfg.part_types:
        p = rec.count_matrix(t)
        assert p.shape[0] == 3
        np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)
    s = rec.snapshots[1]
    assert s.cloud_m.shape[1] == 3 and len(s.particles) == len(cfg.part_types)
