"""Training: both model kinds fitted, calibrated and saved from labelled feature rows."""

import json
import math

import numpy as np
import pytest

from chair_perception.core.classifier import PartClassifier
from chair_perception.core.features import FeatureSpec, feature_names
from chair_perception.tools.train import (
    ModelChoice,
    _config_dir,
    as_filter_box,
    load_filter_config,
    train_type,
)


def _runs(rng, n_runs, n=300):
    """Labelled rows of a part that is a band of widths: positive when one feature (the
    box's major extent) lies between two values, as a back is neither a post nor a wall."""
    names = feature_names(FeatureSpec())
    j = names.index("size_major_m")
    runs = []
    for _ in range(n_runs):
        x = rng.normal(size=(n, len(names)))
        x[:, j] = rng.uniform(0.0, 0.8, n)
        y = ((x[:, j] > 0.25) & (x[:, j] < 0.5)).astype(np.int64)
        runs.append((x, y))
    return runs


@pytest.mark.parametrize("kind", ["linear", "boosted"])
def test_train_type_writes_a_loadable_calibrated_model(tmp_path, kind):
    rng = np.random.default_rng(0)
    cfg = load_filter_config("back", _config_dir())
    spec = FeatureSpec()
    model, metrics = train_type("back", cfg, spec, _runs(rng, 6), _runs(rng, 2), tmp_path,
                                seed=0, choice=ModelChoice(kind, trees=40))
    loaded = PartClassifier.load(tmp_path / "back.json", spec, part_type="back")
    assert (loaded.trees is not None) == (kind == "boosted")
    assert (tmp_path / "back_roc.png").stat().st_size > 0
    assert metrics["model"]["kind"] == kind
    x, y = _runs(rng, 1)[0]
    np.testing.assert_allclose(loaded.predict_proba(x), model.predict_proba(x))
    if kind == "boosted":
        # The trees learn the band; the linear model cannot (a weighted sum is monotonic in
        # the width).
        assert metrics["auc_heldout"] > 0.95
        p = loaded.predict_proba(x)
        assert p[y == 1].mean() > 0.8 > 0.2 > p[y == 0].mean()
    else:
        assert metrics["auc_heldout"] < 0.8
    saved = json.loads((tmp_path / "back.json").read_text())
    assert math.isfinite(saved["platt"]["A"]) and saved["platt"]["A"] < 0


def test_bad_model_choices_are_refused():
    for bad in ({"kind": "forest"}, {"svm_c": 0.0}, {"trees": 0}, {"tree_depth": 0},
                {"learning_rate": 0.0}, {"learning_rate": 1.5}):
        with pytest.raises(ValueError):
            ModelChoice(**bad)


def test_parse_trees_one_count_or_per_type():
    from chair_perception.tools.train import parse_trees

    types = ("leg", "seat", "back")
    assert parse_trees("40", types) == {"leg": 40, "seat": 40, "back": 40}
    assert parse_trees("leg=50", types) == {"leg": 50, "seat": ModelChoice.trees,
                                            "back": ModelChoice.trees}
    assert parse_trees("leg=30, back=70", types)["back"] == 70
    for bad in ("arm=5", "leg=x", "many"):
        with pytest.raises(ValueError, match="--trees"):
            parse_trees(bad, types)


def test_mounts_drawn_per_run_inside_the_range_and_repeatable():
    from chair_perception.tools.train import plan_runs, with_mounts

    runs, _ = plan_runs(True)
    assert with_mounts(runs, None) == runs
    assert all(r.mount() == {} for r in runs)
    drawn = with_mounts(runs, (0.6, 1.4, 5.0, 25.0))
    assert drawn == with_mounts(runs, (0.6, 1.4, 5.0, 25.0))
    heights = [r.mount_xyz[2] for r in drawn]
    pitches = [math.degrees(r.mount_rpy[1]) for r in drawn]
    assert all(0.6 <= h <= 1.4 for h in heights) and len(set(heights)) > 1
    assert all(4.99 <= p <= 25.01 for p in pitches)
    assert [(r.scene, r.seed) for r in drawn] == [(r.scene, r.seed) for r in runs]
    with pytest.raises(ValueError, match="--mount-range"):
        with_mounts(runs, (1.4, 0.6, 5.0, 25.0))


def test_noise_drawn_per_run_inside_the_range_and_repeatable():
    from chair_perception.core.camera import CameraModel
    from chair_perception.tools.train import plan_runs, with_noise

    runs, _ = plan_runs(True)
    assert with_noise(runs, None) == runs
    assert all(r.camera() == CameraModel() for r in runs)
    drawn = with_noise(runs, (0.0, 1.5), ideal_share=0.5)
    assert drawn == with_noise(runs, (0.0, 1.5), ideal_share=0.5)
    scales = [r.noise_scale for r in drawn]
    assert all(0.0 <= s <= 1.5 for s in scales) and len(set(scales)) > 1
    assert {r.ideal for r in drawn} == {True, False}
    cam = drawn[0].camera()
    assert cam.sigma0_m == pytest.approx(CameraModel().sigma0_m * drawn[0].noise_scale)
    assert [(r.scene, r.seed) for r in drawn] == [(r.scene, r.seed) for r in runs]
    with pytest.raises(ValueError, match="--noise-range"):
        with_noise(runs, (1.5, 0.5))


def test_train_makes_its_voxels_with_the_parameter_files_and_params(tmp_path, monkeypatch):
    """`train --params` reaches the preprocessor of every training, evaluation and mining
    run (at the run's own mount; the range-weighted support off), and the filters; a bad
    file is refused with a message."""
    import chair_perception.tools.train as train

    seen: dict[str, object] = {}

    def fake_collect(runs, cfgs, specs, windows, duration_s, seed, log, preprocessor=None,
                     far=None):
        seen.setdefault("collect", []).append(preprocessor)
        seen["cfgs"] = cfgs
        raise SystemExit(0)  # stop before fitting

    monkeypatch.setattr(train, "collect", fake_collect)
    params = tmp_path / "p.yaml"
    params.write_text("voxel_preprocessor:\n  ros__parameters:\n"
                      "    support_reference_range_m: 3.0\n    min_points_per_voxel: 4\n"
                      "part_filter_leg:\n  ros__parameters:\n    num_particles: 77\n")
    with pytest.raises(SystemExit):
        train.main(["--quick", "--out", str(tmp_path / "m"), "--params", str(params)])
    pre = seen["collect"][0]
    assert pre.min_points_per_voxel == 4
    assert pre.support_reference_range_m == 0.0  # a run-time choice: training counts points
    assert seen["cfgs"]["leg"].num_particles == 77
    run = train.RunSpec("single_chair", 1, "train", (0.0, 0.0, 0.8), (0.0, 0.4, 0.0))
    at_mount = train.run_preprocessor(run, pre)
    assert at_mount.camera_mount_xyz == (0.0, 0.0, 0.8)
    assert at_mount.min_points_per_voxel == 4
    assert train.run_preprocessor(train.RunSpec("single_chair", 1, "train"), None) == \
        train.PreprocessorConfig()
    bad = tmp_path / "bad.yaml"
    bad.write_text("voxel_preprocessor:\n  ros__parameters:\n    min_points_per_voxel: -4\n")
    assert train.main(["--quick", "--out", str(tmp_path / "m"), "--params", str(bad)]) == 2


def test_a_tilted_back_is_labelled_as_a_box_of_its_width_not_of_its_depth():
    """A back tilted so far that its true box is deeper (17 cm) than the filter's bounds
    allow (10 cm) is still the 41 cm wide box across the chair, clipped in depth: the longer
    side is chosen on the true extents, before the bounds."""
    cfg = load_filter_config("back", _config_dir())
    assert cfg.size_max_m[1] < 0.17
    yaw = 0.4
    tilted = np.array([[2.0, 1.0, 0.7, 0.17, 0.41, 0.5, yaw]])  # x: the chair's depth
    box = as_filter_box(tilted, cfg)[0]
    assert box[3] == pytest.approx(0.41)
    assert box[4] == pytest.approx(cfg.size_max_m[1])
    assert math.cos(box[6] - (yaw + 0.5 * math.pi)) ** 2 == pytest.approx(1.0)
    # An upright back (4 cm deep) the same way, and a leg keeps its axes and no yaw.
    upright = as_filter_box(np.array([[2.0, 1.0, 0.7, 0.04, 0.41, 0.5, yaw]]), cfg)[0]
    np.testing.assert_allclose(upright[3:], [0.41, 0.04, 0.5, box[6]])
    leg = as_filter_box(np.array([[1.0, 0.0, 0.2, 0.05, 0.03, 0.4, 0.3]]),
                        load_filter_config("leg", _config_dir()))[0]
    np.testing.assert_allclose(leg[3:], [0.05, 0.03, 0.4, 0.0])


def test_far_parts_give_more_positive_boxes_only_beyond_the_range():
    """`train --far-positives N`: a seen part farther than the range gives N times the
    positive boxes; nearer parts as many as before."""
    from chair_perception.core.features import FeatureSpec
    from chair_perception.tools.train import FarPositives, RunSpec, frame_samples, run_frames

    frames = run_frames(RunSpec("single_chair", 0, "train"), 1, 2.0)
    assert frames
    frame, objects, xy = frames[0]
    cfg = load_filter_config("leg", _config_dir())
    spec = FeatureSpec()

    def positives(far):
        _, y = frame_samples(frame, objects, cfg, spec, np.random.default_rng(0),
                             camera_xy=xy, far=far)
        return int(y.sum())

    alike = positives(None)
    assert alike > 0
    assert positives(FarPositives(3, range_m=100.0)) == alike  # no part that far
    assert positives(FarPositives(1, range_m=0.0)) == alike
    assert positives(FarPositives(3, range_m=0.0)) >= 2.5 * alike
