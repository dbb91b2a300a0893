"""Run-time part classifier: a linear SVM with Platt scaling, evaluated with numpy.

The model file is plain JSON (never a pickle), written by ``chair-perception train``::

    {"format": "chair_perception.part_classifier/1",
     "part_type": "leg",
     "feature_names": [...], "feature_spec": {"n_bins": 5, ...},
     "scaler": {"mean": [...], "scale": [...]},
     "svm": {"weights": [...], "bias": b},
     "platt": {"A": A, "B": B},
     "box_prior": {"size_min_m": [..], "size_max_m": [..], "height_min_m": h0,
                   "height_max_m": h1, "has_yaw": bool},
     "versions": {"numpy": "...", "scikit-learn": "...", ...},
     "metrics": {...}}

Evaluation (first paper, section IV-C; Platt 1999):
``f = w · ((x − mean) / scale) + b`` (the SVM decision value) and
``p = 1 / (1 + exp(A·f + B))`` (the part probability a_i of the particle weight).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.features import FeatureSpec, feature_names
from chair_perception.errors import ModelError

MODEL_FORMAT = "chair_perception.part_classifier/1"


def _floats(values: Any, name: str, n: int | None = None) -> NDArray[np.float64]:
    try:
        a = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"model field '{name}' must be a list of numbers") from exc
    if n is not None and a.size != n:
        raise ModelError(f"model field '{name}' has {a.size} values, expected {n}")
    if not np.all(np.isfinite(a)):
        raise ModelError(f"model field '{name}' has non-finite values")
    return a


def _number(values: Any, name: str) -> float:
    if isinstance(values, bool) or not isinstance(values, int | float):
        raise ModelError(f"model field '{name}' must be a number, got {values!r}")
    v = float(values)
    if not math.isfinite(v):
        raise ModelError(f"model field '{name}' must be finite, got {values!r}")
    return v


@dataclass(frozen=True)
class PartClassifier:
    """Linear SVM + Platt scaling for one part type (see the module docstring).

    ``weights``, ``mean``, ``scale``: (F,) float64 in the order of ``feature_names``.
    """

    part_type: str
    feature_names: tuple[str, ...]
    feature_spec: FeatureSpec
    mean: NDArray[np.float64]
    scale: NDArray[np.float64]
    weights: NDArray[np.float64]
    bias: float
    platt_a: float
    platt_b: float
    box_prior: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.feature_names)
        for name in ("mean", "scale", "weights"):
            a = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if a.size != n:
                raise ModelError(f"model field '{name}' has {a.size} values, expected {n}")
            object.__setattr__(self, name, a)
        if np.any(self.scale <= 0):
            raise ModelError("model field 'scaler.scale' must be positive")
        # Folded once: f = w' · x + b' with w' = w / scale, b' = b − w' · mean.
        w_eff = self.weights / self.scale
        object.__setattr__(self, "_w_eff", w_eff)
        object.__setattr__(self, "_b_eff", float(self.bias - w_eff @ self.mean))

    # ------------------------------------------------------------------ evaluation

    def decision_function(self, features: ArrayLike) -> NDArray[np.float64]:
        """SVM decision values (B,) of feature rows (B, F)."""
        x = np.asarray(features, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(self.feature_names):
            raise ValueError(
                f"features must have shape (B, {len(self.feature_names)}), got {x.shape}"
            )
        w: NDArray[np.float64] = self._w_eff  # type: ignore[attr-defined]
        return np.asarray(x @ w + self._b_eff)  # type: ignore[attr-defined]

    def predict_proba(self, features: ArrayLike) -> NDArray[np.float64]:
        """Part probability a (B,) in [0, 1] of feature rows (B, F) (Platt sigmoid)."""
        f = self.decision_function(features)
        z = np.clip(self.platt_a * f + self.platt_b, -500.0, 500.0)
        return np.asarray(1.0 / (1.0 + np.exp(z)))

    def check_layout(self, spec: FeatureSpec) -> None:
        """Raise ModelError unless this model was trained for ``spec``'s feature layout."""
        expected = feature_names(spec)
        if tuple(self.feature_names) != expected or self.feature_spec != spec:
            missing = [n for n in expected if n not in self.feature_names]
            extra = [n for n in self.feature_names if n not in expected]
            raise ModelError(
                f"model for '{self.part_type}' was trained for another feature layout "
                f"(spec {self.feature_spec} vs running {spec}; missing {missing[:5]}, "
                f"extra {extra[:5]})"
            )

    # ------------------------------------------------------------------ files

    def to_mapping(self) -> dict[str, Any]:
        return {
            "format": MODEL_FORMAT,
            "part_type": self.part_type,
            "feature_names": list(self.feature_names),
            "feature_spec": self.feature_spec.to_mapping(),
            "scaler": {"mean": self.mean.tolist(), "scale": self.scale.tolist()},
            "svm": {"weights": self.weights.tolist(), "bias": self.bias},
            "platt": {"A": self.platt_a, "B": self.platt_b},
            "box_prior": self.box_prior,
            "versions": self.versions,
            "metrics": self.metrics,
        }

    def save(self, path: str | Path) -> None:
        """Write the model as JSON."""
        Path(path).write_text(json.dumps(self.to_mapping(), indent=1) + "\n")

    @staticmethod
    def from_mapping(data: Mapping[str, Any]) -> PartClassifier:
        """Build from a parsed model JSON; ModelError names what is wrong."""
        if not isinstance(data, Mapping):
            raise ModelError("model file must hold a JSON object")
        if data.get("format") != MODEL_FORMAT:
            raise ModelError(
                f"model format is {data.get('format')!r}, expected {MODEL_FORMAT!r}"
            )
        try:
            names = tuple(str(n) for n in data["feature_names"])
            spec = FeatureSpec.from_mapping(dict(data["feature_spec"]))
            scaler = data["scaler"]
            svm = data["svm"]
            platt = data["platt"]
            n = len(names)
            return PartClassifier(
                part_type=str(data["part_type"]),
                feature_names=names,
                feature_spec=spec,
                mean=_floats(scaler["mean"], "scaler.mean", n),
                scale=_floats(scaler["scale"], "scaler.scale", n),
                weights=_floats(svm["weights"], "svm.weights", n),
                bias=_number(svm["bias"], "svm.bias"),
                platt_a=_number(platt["A"], "platt.A"),
                platt_b=_number(platt["B"], "platt.B"),
                box_prior=dict(data.get("box_prior", {})),
                versions={str(k): str(v) for k, v in dict(data.get("versions", {})).items()},
                metrics=dict(data.get("metrics", {})),
            )
        except KeyError as exc:
            raise ModelError(f"model file lacks field {exc}") from exc
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ModelError):
                raise
            raise ModelError(f"model file is malformed: {exc}") from exc

    @staticmethod
    def load(path: str | Path, spec: FeatureSpec | None = None,
             part_type: str | None = None) -> PartClassifier:
        """Load a model JSON and check that its feature names are those the running code
        computes for ``spec`` (default: the model's own feature spec).

        Raises ModelError for a missing file, malformed JSON, a layout mismatch, or (with
        ``part_type``) a model trained for another part type.
        """
        p = Path(path)
        try:
            text = p.read_text()
        except FileNotFoundError as exc:
            raise ModelError(f"model file not found: {p}") from exc
        except OSError as exc:
            raise ModelError(f"cannot read model file {p}: {exc}") from exc
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ModelError(f"model file {p} is not valid JSON: {exc}") from exc
        model = PartClassifier.from_mapping(data)
        # Without ``spec`` the model's own layout is checked against what this code computes
        # for it (the feature layout is per model: seats may be read on a coarser grid).
        model.check_layout(spec if spec is not None else model.feature_spec)
        if part_type is not None and model.part_type != part_type:
            raise ModelError(
                f"model file {p} is for part type '{model.part_type}', not '{part_type}'"
            )
        return model


def fit_platt(decision_values: ArrayLike, labels: ArrayLike) -> tuple[float, float]:
    """Platt scaling: (A, B) of p = 1 / (1 + exp(A·f + B)) fitted to labels in {0, 1}.

    Maximum likelihood with Platt's smoothed targets (N₊ + 1)/(N₊ + 2) and 1/(N₋ + 2), which
    keeps the sigmoid from saturating on separable data. Use decision values of a split the
    SVM was not trained on.
    """
    from scipy.optimize import minimize

    f = np.asarray(decision_values, dtype=np.float64).reshape(-1)
    y = np.asarray(labels).reshape(-1).astype(bool)
    if f.size != y.size or f.size == 0:
        raise ValueError("decision_values and labels must be non-empty and of equal length")
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError("Platt scaling needs both positive and negative samples")
    t = np.where(y, (n_pos + 1.0) / (n_pos + 2.0), 1.0 / (n_neg + 2.0))

    def nll(ab: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        z = ab[0] * f + ab[1]
        # -log p = log(1 + exp(z)); -log(1 - p) = log(1 + exp(-z)).
        loss = t * np.logaddexp(0.0, z) + (1.0 - t) * np.logaddexp(0.0, -z)
        p = 1.0 / (1.0 + np.exp(np.clip(z, -500, 500)))
        g = t - p  # d loss / dz ... = t·σ(z) − (1−t)·σ(−z) = t − p
        return float(loss.sum()), np.array([float((g * f).sum()), float(g.sum())])

    prior = math.log((n_neg + 1.0) / (n_pos + 1.0))
    res = minimize(nll, np.array([-1.0, prior]), jac=True, method="BFGS")
    a, b = (float(v) for v in res.x)
    return a, b
