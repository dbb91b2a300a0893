"""Offline pipeline: configuration from the nodes' YAML files, the topics' float32 round trips,
the preprocessor node's odometry rules."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from chair_perception.core.geometry import make_transform, rpy_to_matrix, yaw_to_quat
from chair_perception.core.pipeline import (
    CloudRegistrar,
    Pipeline,
    PipelineConfig,
    node_parameters,
)
from chair_perception.core.preprocess import Preprocessor, PreprocessorConfig
from chair_perception.core.shape_model import PartModel, ShapeModel
from chair_perception.core.verification import StructureVerifier
from chair_perception.errors import ConfigError
from chair_perception.tools.detect import load_pipeline_config

REPO_CONFIG = Path(__file__).resolve().parents[1] / "config"


class FlatScorer:
    """A classifier that finds every box mildly likely: deterministic, fast."""

    def __init__(self, level: float) -> None:
        self.level = level

    def box_probabilities(self, index, boxes):
        b = np.asarray(boxes)
        return np.full(b.shape[0], self.level) + 0.01 * np.tanh(b[:, 2])


def model() -> ShapeModel:
    return ShapeModel(parts={
        "leg": PartModel("leg", 0.25, 0.05, -0.21, 0.02, (0.04, 0.04, 0.4), count_max=4),
        "seat": PartModel("seat", 0.0, 0.01, 0.0, 0.01, (0.47, 0.44, 0.06)),
        "back": PartModel("back", 0.22, 0.04, 0.25, 0.05, (0.39, 0.1, 0.46),
                          direction_mean_rad=math.pi, direction_resultant=1.0),
    })


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_node_parameters_merge_order() -> None:
    doc = {"/**": {"ros__parameters": {"a": 1, "b": 1}},
           "structure_verifier": {"ros__parameters": {"b": 2}},
           "/**/structure_verifier": {"ros__parameters": {"c": 3}},
           "other": {"ros__parameters": {"a": 9}}}
    assert node_parameters(doc, "structure_verifier") == {"a": 1, "b": 2, "c": 3}
    assert node_parameters(None, "x") == {}
    with pytest.raises(ConfigError):
        node_parameters({"/**": {"ros__parameters": 5}}, "x")
    with pytest.raises(ConfigError):
        node_parameters([1, 2], "x")


def test_config_from_yaml_files_and_override(tmp_path: Path) -> None:
    cdir = tmp_path / "config"
    cdir.mkdir()
    write(cdir / "voxel_preprocessor.yaml",
          "/**:\n  ros__parameters:\n    accumulate_clouds: 4\n    window_voxels: [11, 11, 3]\n")
    write(cdir / "structure_verifier.yaml",
          "/**:\n  ros__parameters:\n    part_types: [leg, seat]\n"
          "    required_part_types: ['']\n    vote_threshold: 2.5\n    min_hits: 3\n"
          "    sync_timeout_s: 0.5\n")
    write(cdir / "part_leg.yaml", "/**:\n  ros__parameters:\n    part_type: leg\n    seed: 7\n")
    # part_seat.yaml missing: defaults (with the part type from the verifier).
    override = write(tmp_path / "over.yaml",
                     "part_filter_leg:\n  ros__parameters:\n    num_particles: 50\n"
                     "structure_verifier:\n  ros__parameters:\n    vote_threshold: 3.5\n"
                     "/**:\n  ros__parameters:\n    use_sim_time: true\n")
    cfg = load_pipeline_config([override], cdir)
    assert cfg.preprocessor.accumulate_clouds == 4
    assert cfg.preprocessor.window_voxels == (11, 11, 3)
    assert cfg.part_types == ("leg", "seat")
    leg, seat = cfg.part_filters
    assert (leg.seed, leg.num_particles) == (7, 50)
    assert seat.part_type == "seat" and seat.num_particles == 1000
    assert cfg.verifier.vote_threshold == 3.5
    assert cfg.verifier.required_part_types == ()
    assert cfg.chair_map.min_hits == 3
    assert cfg.config_dir == str(cdir)

    bad = write(tmp_path / "bad.yaml",
                "structure_verifier:\n  ros__parameters:\n    vote_threshold: -3.0\n")
    with pytest.raises(ConfigError, match="vote_threshold"):
        load_pipeline_config([bad], cdir)
    with pytest.raises(ConfigError):
        load_pipeline_config([tmp_path / "missing.yaml"], cdir)
    broken = write(tmp_path / "broken.yaml", "a: [1, 2\n")
    with pytest.raises(ConfigError):
        load_pipeline_config([broken], cdir)


def test_package_config_loads() -> None:
    cfg = load_pipeline_config([], REPO_CONFIG)
    assert cfg.part_types == ("leg", "seat", "back")
    assert len({f.seed for f in cfg.part_filters}) == 3  # each filter its own stream
    assert cfg.verifier.required_part_types == ("back",)
    assert cfg.verifier.seat_support_min_share > 0 and \
        cfg.verifier.open_below_back_max_occupancy < 1  # the voxel checks are on
    assert all(f.tile_size_m > 0 for f in cfg.part_filters)


def cloud(shift: float = 0.0) -> np.ndarray:
    """A wall 3 m in front of the camera and a post, optical frame (P, 3) float32."""
    u, v = np.meshgrid(np.linspace(-1.0, 1.0, 40), np.linspace(-0.6, 0.9, 30))
    wall = np.stack([u, v, np.full_like(u, 3.0 + shift)], -1).reshape(-1, 3)
    post = np.stack([np.full(40, 0.3), np.linspace(-0.2, 0.9, 40), np.full(40, 2.0)], -1)
    return np.concatenate([wall, post]).astype(np.float32)


def small_config() -> PipelineConfig:
    base = load_pipeline_config([], REPO_CONFIG)
    filters = tuple(dataclasses.replace(f, num_particles=64) for f in base.part_filters)
    pre = dataclasses.replace(base.preprocessor, window_voxels=(5, 5, 3))
    return dataclasses.replace(base, part_filters=filters, preprocessor=pre)


def test_pipeline_applies_the_topics_round_trips() -> None:
    cfg = small_config()
    scorers = {t: FlatScorer(0.55) for t in cfg.part_types}
    pipe = Pipeline(cfg, classifiers=scorers, shape_model=model())
    # The graph, stage by stage, as the nodes see it.
    from chair_perception.core.particle_filter import PartFilter

    pre = Preprocessor(cfg.preprocessor)
    filters = {f.part_type: PartFilter(f, scorers[f.part_type], np.random.default_rng(f.seed))
               for f in cfg.part_filters}
    verifier = StructureVerifier(cfg.verifier, model())
    for k in range(3):
        pose = make_transform(rpy_to_matrix(0, 0, 0.05 * k), [0.1 * k, 0.0, 0.0])
        res = pipe.process(cloud(0.01 * k), pose, 10.0 + 0.1 * k)
        frame = pre.process(cloud(0.01 * k), pose, 10.0 + 0.1 * k)
        np.testing.assert_array_equal(res.voxels.ijk, frame.ijk)
        received = frame.to_float32_roundtrip()
        for t, f in filters.items():
            want = f.step(received).to_float32_roundtrip()
            got = res.parts[t]
            np.testing.assert_array_equal(got.centers_m, want.centers_m)
            np.testing.assert_array_equal(got.probabilities, want.probabilities)
            # What crossed a float32 topic is exactly representable in float32.
            np.testing.assert_array_equal(got.centers_m,
                                          got.centers_m.astype(np.float32).astype(np.float64))
        assert len(res.verified) == len(verifier.verify(res.parts))
        assert {"registration", "verification", "chair_map", "total"} <= set(res.timings_ms)
        assert all(f"part_filter_{t}" in res.timings_ms for t in cfg.part_types)


def test_pipeline_is_deterministic_and_seedable() -> None:
    cfg = small_config()
    scorers = {t: FlatScorer(0.9) for t in cfg.part_types}

    def run(seed: int | None) -> list[np.ndarray]:
        pipe = Pipeline(cfg, seed, classifiers=scorers, shape_model=model())
        out = []
        for k in range(4):
            res = pipe.process(cloud(), np.eye(4), 1.0 + 0.1 * k)
            out += [res.parts[t].centers_m for t in cfg.part_types]
        assert sum(len(x) for x in out) > 0
        return out

    a, b, c = run(None), run(None), run(123)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert any(x.shape != z.shape or not np.array_equal(x, z) for x, z in zip(a, c, strict=True))


def test_threads_do_not_change_the_result() -> None:
    # The shipped models (real features, both kernels) on 2 numba threads and on 1.
    cfg = small_config()
    assert cfg.with_threads(2).part_filters[0].feature_threads == 2
    assert cfg.with_threads(2).preprocessor.shape_factor_threads == 2

    def run(threads: int) -> list[np.ndarray]:
        pipe = Pipeline(cfg.with_threads(threads))
        out = []
        for k in range(3):
            pose = make_transform(rpy_to_matrix(0, 0, 0.05 * k), [0.1 * k, 0.0, 0.0])
            res = pipe.process(cloud(0.01 * k), pose, 1.0 + 0.1 * k)
            out.append(res.voxels.shape_factors)
            for t in cfg.part_types:
                out += [res.parts[t].centers_m, res.parts[t].count_probabilities]
        return out

    for x, y in zip(run(1), run(2), strict=True):
        np.testing.assert_array_equal(x, y)


def test_registrar_releases_every_cloud_slower_odometry_covers() -> None:
    """Odometry at a third of the camera's rate: each sample covers the clouds waiting since
    the one before, and every one of them is released, in stamp order, each with its own
    interpolated pose (none dropped as overrun); a cloud in a gap longer than the limit is
    dropped and the gap is kept for the message."""
    cfg = PreprocessorConfig(odom_timeout_s=0.5, max_interpolation_gap_s=0.2)
    reg = CloudRegistrar(cfg)
    q = yaw_to_quat(0.0)
    pts = cloud()
    released = []
    reg.add_odometry(0.0, [0.0, 0, 0], q)
    for k in range(1, 13):  # clouds at 30 Hz, odometry at 10 Hz
        t = k / 30
        released += reg.add_cloud(t, pts, receive_s=t)
        if k % 3 == 0:
            released += reg.add_odometry(t, [t, 0, 0], q, receive_s=t + 0.001)
    assert [round(r.stamp_s * 30) for r in released] == list(range(1, 13))
    for r in released:
        np.testing.assert_allclose(r.T_odom_base[0, 3], r.stamp_s, atol=1e-12)
    assert reg.dropped == {} and reg.widest_gap_s == 0.0
    reg.add_cloud(0.5, pts, receive_s=0.5)
    reg.add_odometry(0.7, [0.7, 0, 0], q, receive_s=0.71)  # 0.3 s after the last sample
    assert reg.dropped == {"stale": 1} and reg.widest_gap_s == pytest.approx(0.3)


def test_registrar_waits_for_odometry_and_interpolates() -> None:
    cfg = PreprocessorConfig(odom_timeout_s=0.5)
    reg = CloudRegistrar(cfg)
    q = yaw_to_quat(0.0)
    assert reg.add_odometry(0.00, [0.0, 0, 0], q) == []
    pts = cloud()
    assert reg.add_cloud(0.07, pts, receive_s=0.08) == []  # after the newest odometry: waits
    ready = reg.add_odometry(0.10, [1.0, 0, 0], q, receive_s=0.10)
    assert len(ready) == 1 and ready[0].stamp_s == 0.07
    np.testing.assert_allclose(ready[0].T_odom_base[:3, 3], [0.7, 0, 0], atol=1e-12)
    assert ready[0].points_optical is pts
    # A cloud that waits longer than odom_timeout_s is dropped.
    assert reg.add_cloud(0.30, pts, receive_s=0.30) == []
    assert reg.add_odometry(0.11, [1.0, 0, 0], q, receive_s=0.9) == []
    assert reg.dropped.get("no_odometry") == 1
    # A cloud in a gap of the odometry is stale.
    reg.add_odometry(0.80, [2.0, 0, 0], q, receive_s=0.95)
    assert reg.add_cloud(0.5, pts, receive_s=1.0) == []
    assert reg.dropped.get("stale") == 1
    # Old stamps are dropped, as by the node's stamp guard.
    assert reg.add_cloud(0.2, pts, receive_s=1.0) == []
    assert reg.dropped.get("old_stamp") == 1
