"""Run-time classifier: JSON round trip against scikit-learn, layout checks, no pickle."""

import json
import sys

import numpy as np
import pytest

from chair_perception.core.classifier import MODEL_FORMAT, PartClassifier, fit_platt
from chair_perception.core.features import FeatureSpec, feature_names
from chair_perception.errors import ModelError


def _tiny_model(rng):
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import LinearSVC

    spec = FeatureSpec()
    names = feature_names(spec)
    f = len(names)
    x = rng.normal(size=(400, f)) * rng.uniform(0.1, 5, f) + rng.normal(size=f)
    y = (x[:, 0] + 0.5 * x[:, 3] - x[:, 20] + rng.normal(0, 0.5, 400) > 0).astype(int)
    pipe = make_pipeline(StandardScaler(), LinearSVC(C=1.0, random_state=0))
    pipe.fit(x[:300], y[:300])
    a, b = fit_platt(pipe.decision_function(x[300:]), y[300:])
    scaler, svm = pipe[0], pipe[1]
    model = PartClassifier(
        part_type="leg", feature_names=names, feature_spec=spec, mean=scaler.mean_,
        scale=scaler.scale_, weights=svm.coef_[0], bias=float(svm.intercept_[0]), platt_a=a,
        platt_b=b, versions={"numpy": np.__version__},
    )
    return model, pipe, x, y, a, b


def test_round_trip_matches_sklearn(tmp_path):
    rng = np.random.default_rng(0)
    model, pipe, x, _, a, b = _tiny_model(rng)
    path = tmp_path / "leg.json"
    model.save(path)
    data = json.loads(path.read_text())
    assert data["format"] == MODEL_FORMAT
    loaded = PartClassifier.load(path, FeatureSpec(), part_type="leg")
    np.testing.assert_allclose(loaded.decision_function(x), pipe.decision_function(x),
                               rtol=1e-9, atol=1e-9)
    expected = 1.0 / (1.0 + np.exp(a * pipe.decision_function(x) + b))
    np.testing.assert_allclose(loaded.predict_proba(x), expected, rtol=1e-9, atol=1e-12)
    assert a < 0  # larger decision values mean "part"


def test_platt_fit_is_calibrated():
    rng = np.random.default_rng(1)
    f = rng.normal(size=20000)
    p_true = 1 / (1 + np.exp(-2.0 * f + 0.5))
    y = rng.random(20000) < p_true
    a, b = fit_platt(f, y)
    assert a == pytest.approx(-2.0, abs=0.1)
    assert b == pytest.approx(0.5, abs=0.1)


def test_layout_mismatch_and_bad_files(tmp_path):
    rng = np.random.default_rng(2)
    model, *_ = _tiny_model(rng)
    path = tmp_path / "m.json"
    model.save(path)
    with pytest.raises(ModelError, match="feature layout"):
        PartClassifier.load(path, FeatureSpec(n_bins=4))
    with pytest.raises(ModelError, match="part type"):
        PartClassifier.load(path, FeatureSpec(), part_type="seat")
    data = json.loads(path.read_text())
    data["feature_names"][0] = "something_else"
    path.write_text(json.dumps(data))
    with pytest.raises(ModelError, match="feature layout"):
        PartClassifier.load(path, FeatureSpec())
    with pytest.raises(ModelError, match="not found"):
        PartClassifier.load(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ModelError, match="JSON"):
        PartClassifier.load(tmp_path / "bad.json")
    del data["svm"]
    (tmp_path / "nosvm.json").write_text(json.dumps(data))
    with pytest.raises(ModelError, match="svm"):
        PartClassifier.load(tmp_path / "nosvm.json")
    data = json.loads(path.read_text())
    data["svm"]["weights"] = data["svm"]["weights"][:-1]
    (tmp_path / "short.json").write_text(json.dumps(data))
    with pytest.raises(ModelError):
        PartClassifier.load(tmp_path / "short.json")


def test_runtime_needs_no_sklearn_or_pickle():
    import subprocess

    code = (
        "import sys\n"
        "import chair_perception.core.classifier, chair_perception.core.particle_filter\n"
        "bad = [m for m in sys.modules if m.startswith(('sklearn', 'pickle', '_pickle'))]\n"
        "bad = [m for m in bad if not m.startswith('pickle') or m in ('pickle',)]\n"
        "print(','.join(m for m in bad if m.startswith('sklearn')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ""
    import inspect

    import chair_perception.core.classifier as mod

    src = inspect.getsource(mod)
    assert "import pickle" not in src and "sklearn" not in src.split('"""')[-1]


def _boosted_model(rng, depth=3):
    from sklearn.ensemble import HistGradientBoostingClassifier

    from chair_perception.tools.train import tree_ensemble

    spec = FeatureSpec()
    names = feature_names(spec)
    f = len(names)
    x = rng.normal(size=(600, f))
    # A band: positive for a middling value of one feature (a linear model cannot say that).
    y = (np.abs(x[:, 4]) < 0.7).astype(int)
    boosting = HistGradientBoostingClassifier(max_iter=30, max_depth=depth, random_state=0)
    boosting.fit(x, y)
    trees, start = tree_ensemble(boosting, f)
    model = PartClassifier(
        part_type="back", feature_names=names, feature_spec=spec, mean=np.zeros(f),
        scale=np.ones(f), weights=np.zeros(f), bias=start, platt_a=-1.0, platt_b=0.0,
        trees=trees)
    return model, boosting, x


@pytest.mark.parametrize("depth", [1, 2, 3, 5])  # 3: the unrolled kernel, else the general
def test_boosted_round_trip_matches_sklearn(tmp_path, depth):
    rng = np.random.default_rng(3)
    model, boosting, x = _boosted_model(rng, depth)
    path = tmp_path / "back.json"
    model.save(path)
    data = json.loads(path.read_text())
    assert data["format"] == MODEL_FORMAT and "trees" in data
    loaded = PartClassifier.load(path, FeatureSpec(), part_type="back")
    test = rng.normal(size=(300, x.shape[1]))
    np.testing.assert_allclose(loaded.decision_function(test), boosting.decision_function(test),
                               rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(loaded.predict_proba(test),
                               1.0 / (1.0 + np.exp(-boosting.decision_function(test))),
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("depth", [3, 5])
def test_trees_on_threads_sum_as_on_one(depth):
    """The tree sums split over numba threads (row chunks) are the serial ones to the bit."""
    rng = np.random.default_rng(4)
    model, _, x = _boosted_model(rng, depth)
    rows = rng.normal(size=(1000, x.shape[1]))
    one = model.predict_proba(rows)
    np.testing.assert_array_equal(model.predict_proba(rows, threads=2), one)
    np.testing.assert_array_equal(model.predict_proba(rows, threads=3), one)
    np.testing.assert_array_equal(model.predict_proba(rows[:50], threads=2), one[:50])


def test_linear_files_of_the_first_format_still_load(tmp_path):
    rng = np.random.default_rng(4)
    model, pipe, x, *_ = _tiny_model(rng)
    data = model.to_mapping()
    data["format"] = "chair_perception.part_classifier/1"
    path = tmp_path / "old.json"
    path.write_text(json.dumps(data))
    loaded = PartClassifier.load(path)
    assert loaded.trees is None
    np.testing.assert_allclose(loaded.decision_function(x), pipe.decision_function(x),
                               rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("corrupt, match", [
    (lambda t: t["left"].__setitem__(0, 0), "children"),           # a loop
    (lambda t: t["right"].__setitem__(0, 10**6), "children"),      # outside the table
    (lambda t: t["feature"].__setitem__(0, 999), "feature"),
    (lambda t: t["left"].__setitem__(0, 1.5), "integers"),
    (lambda t: t["value"].pop(), "values"),
    (lambda t: t.__setitem__("roots", [-1]), "roots"),
    (lambda t: t.__setitem__("threshold", [float("nan")] * len(t["threshold"])), "finite"),
])
def test_corrupt_trees_are_refused(tmp_path, corrupt, match):
    rng = np.random.default_rng(5)
    model, *_ = _boosted_model(rng)
    data = model.to_mapping()
    corrupt(data["trees"])
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ModelError, match=match):
        PartClassifier.load(path)


def test_trees_in_a_first_format_file_are_refused(tmp_path):
    rng = np.random.default_rng(6)
    model, *_ = _boosted_model(rng)
    data = model.to_mapping()
    data["format"] = "chair_perception.part_classifier/1"
    path = tmp_path / "v1.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ModelError, match="trees"):
        PartClassifier.load(path)


def test_trees_deeper_than_supported_are_refused():
    from chair_perception.core.classifier import MAX_TREE_DEPTH, TreeEnsemble

    d = MAX_TREE_DEPTH + 1  # a chain: node 2k splits into leaf 2k+1 and node 2k+2
    n = 2 * d + 1
    left = np.full(n, -1)
    right = np.full(n, -1)
    left[0:2 * d:2] = np.arange(1, 2 * d, 2)
    right[0:2 * d:2] = np.arange(2, 2 * d + 1, 2)
    with pytest.raises(ModelError, match="deeper"):
        TreeEnsemble(np.array([0]), np.zeros(n, np.int64), np.zeros(n), left, right,
                     np.zeros(n), n_features=3)
