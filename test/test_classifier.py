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
