"""Run-time part classifier: a linear SVM or boosted trees, with Platt scaling.

The model file is plain JSON (never a pickle), written by ``chair-perception train``::

    {"format": "chair_perception.part_classifier/2",
     "part_type": "leg",
     "feature_names": [...], "feature_spec": {"n_bins": 5, ...},
     "scaler": {"mean": [...], "scale": [...]},
     "svm": {"weights": [...], "bias": b},
     "trees": {"roots": [...], "feature": [...], "threshold": [...], "left": [...],
               "right": [...], "value": [...]},          # only in boosted models
     "platt": {"A": A, "B": B},
     "box_prior": {"size_min_m": [..], "size_max_m": [..], "height_min_m": h0,
                   "height_max_m": h1, "has_yaw": bool},
     "versions": {"numpy": "...", "scikit-learn": "...", ...},
     "metrics": {...}}

Evaluation (first paper, section IV-C; Platt 1999):
``f = w · ((x − mean) / scale) + b`` (the SVM decision value) and
``p = 1 / (1 + exp(A·f + B))`` (the part probability a_i of the particle weight).

A boosted model (gradient-boosted regression trees, Friedman 2001) adds the sum of its
trees' leaf values to ``f``; its linear weights are zero and ``b`` is the ensemble's
starting value. Trees are stored as flat node tables: node ``n`` is a leaf when
``left[n] < 0`` (its value is ``value[n]``), else row ``x`` goes to ``left[n]`` when
``x[feature[n]] <= threshold[n]`` and to ``right[n]`` otherwise; ``roots`` holds each tree's
first node. The linear model separates backs and seats from clutter only as a weighted sum,
so it cannot prefer a band of box widths (a whole back over one post, see the README); the
trees can. Files of format ``/1`` (linear, no trees) still load.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.features import FeatureSpec, feature_names
from chair_perception.errors import ModelError

MODEL_FORMAT = "chair_perception.part_classifier/2"
#: Formats this code reads: /1 is /2 without the optional trees.
READABLE_FORMATS = ("chair_perception.part_classifier/1", MODEL_FORMAT)
#: Deepest tree a model may hold (trees are evaluated padded to complete trees: 2^depth leaves).
MAX_TREE_DEPTH = 12
#: Split nodes of a complete tree of depth 3, the depth :func:`_tree_sum_depth3` unrolls.
_DEPTH3_INNER = 2**3 - 1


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


def _ints(values: Any, name: str, n: int | None = None) -> NDArray[np.int64]:
    a = _floats(values, name, n)
    if np.any(a != np.round(a)):
        raise ModelError(f"model field '{name}' must hold integers")
    return a.astype(np.int64)


@numba.njit(cache=True, nogil=True)
def _tree_sum(x: NDArray[np.float64], feature: NDArray[np.int64],
              threshold: NDArray[np.float64], value: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sum over complete trees of depth D (feature, threshold (T, 2^D − 1); value (T, 2^D)):
    node n's children are 2n + 1 (x <= threshold) and 2n + 2, so a tree is D steps with no
    child table to read."""
    n_trees, n_inner = feature.shape
    depth = 0
    while (1 << depth) - 1 < n_inner:
        depth += 1
    out = np.zeros(x.shape[0])
    for i in range(x.shape[0]):
        s = 0.0
        for t in range(n_trees):
            n = 0
            for _ in range(depth):
                n = 2 * n + (1 if x[i, feature[t, n]] <= threshold[t, n] else 2)
            s += value[t, n - n_inner]
        out[i] = s
    return out


@numba.njit(cache=True, nogil=True)
def _tree_sum_depth3(x: NDArray[np.float64], feature: NDArray[np.int64],
                     threshold: NDArray[np.float64], value: NDArray[np.float64],
                     block: int = 64) -> NDArray[np.float64]:
    """:func:`_tree_sum` for D = 3 (the shipped models), unrolled and run tree by tree over
    blocks of rows (independent rows overlap in the pipeline): 1.6× faster."""
    n_trees = feature.shape[0]
    out = np.zeros(x.shape[0])
    for b0 in range(0, x.shape[0], block):
        b1 = min(b0 + block, x.shape[0])
        for t in range(n_trees):
            f0, t0 = feature[t, 0], threshold[t, 0]
            for i in range(b0, b1):
                n = 1 if x[i, f0] <= t0 else 2
                n = 2 * n + (1 if x[i, feature[t, n]] <= threshold[t, n] else 2)
                n = 2 * n + (1 if x[i, feature[t, n]] <= threshold[t, n] else 2)
                out[i] += value[t, n - _DEPTH3_INNER]
    return out


@numba.njit(cache=True, parallel=True)
def _tree_sum_parallel(x: NDArray[np.float64], feature: NDArray[np.int64],
                       threshold: NDArray[np.float64], value: NDArray[np.float64],
                       bounds: NDArray[np.int64], depth3: bool) -> NDArray[np.float64]:
    """:func:`_tree_sum` (or the D = 3 kernel) over the row chunks ``bounds[c]`` …
    ``bounds[c + 1]``, one numba thread a chunk: each row's sum is the serial one."""
    out = np.empty(x.shape[0])
    for c in numba.prange(bounds.shape[0] - 1):
        lo, hi = bounds[c], bounds[c + 1]
        if depth3:
            out[lo:hi] = _tree_sum_depth3(x[lo:hi], feature, threshold, value)
        else:
            out[lo:hi] = _tree_sum(x[lo:hi], feature, threshold, value)
    return out


#: Fewer rows than this a thread are not worth a parallel launch.
_MIN_ROWS_A_THREAD = 128


def _complete_trees(roots: NDArray[np.int64], feature: NDArray[np.int64],
                    threshold: NDArray[np.float64], left: NDArray[np.int64],
                    right: NDArray[np.int64], value: NDArray[np.float64], depth: int
                    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """The node tables as complete trees of depth D = ``depth`` (the deepest tree's): a leaf
    above depth D becomes a split whose every descendant leaf holds its value (so where it
    sends a row does not matter). Returns feature, threshold (T, 2^D − 1), value (T, 2^D)."""
    inner, leaves = (1 << depth) - 1, 1 << depth
    f = np.zeros((len(roots), max(inner, 1)), np.int64)
    th = np.zeros((len(roots), max(inner, 1)))
    v = np.zeros((len(roots), leaves))
    for t, root in enumerate(roots):
        stack = [(int(root), 0, 0)]  # table node, complete-tree node, its depth
        while stack:
            n, c, d = stack.pop()
            if left[n] < 0:
                # Every complete-tree leaf under c: indices [c·2^k + 2^k − 1, …) at depth D.
                k = depth - d
                first = (c << k) + (1 << k) - 1 - inner
                v[t, first:first + (1 << k)] = value[n]
                continue
            f[t, c], th[t, c] = feature[n], threshold[n]
            stack.append((int(left[n]), 2 * c + 1, d + 1))
            stack.append((int(right[n]), 2 * c + 2, d + 1))
    if inner == 0:  # every tree a single leaf: one split that sends all rows one way
        v = np.repeat(v, 2, axis=1)
    return f, th, v


@dataclass(frozen=True)
class TreeEnsemble:
    """Regression trees as flat node tables (see the module docstring); all arrays (nodes,)
    but ``roots`` (trees,). Checked on construction: every tree is a tree (children come
    after their parent, inside the table), split features exist, values are finite."""

    roots: NDArray[np.int64]
    feature: NDArray[np.int64]
    threshold: NDArray[np.float64]
    left: NDArray[np.int64]
    right: NDArray[np.int64]
    value: NDArray[np.float64]
    n_features: int

    def __post_init__(self) -> None:
        n = self.value.size
        for name in ("feature", "threshold", "left", "right"):
            if getattr(self, name).size != n:
                raise ModelError(f"model field 'trees.{name}' has {getattr(self, name).size} "
                                 f"values, expected {n}")
        if self.roots.size == 0 or np.any((self.roots < 0) | (self.roots >= n)):
            raise ModelError("model field 'trees.roots' must name nodes of the table")
        split = self.left >= 0
        idx = np.arange(n)
        if np.any(split & ((self.left <= idx) | (self.right <= idx) | (self.left >= n)
                           | (self.right >= n))):
            raise ModelError("model field 'trees': a split's children must be later nodes")
        if np.any(split & ((self.feature < 0) | (self.feature >= self.n_features))):
            raise ModelError(f"model field 'trees.feature' must be in [0, {self.n_features}) "
                             "(the model's features): trees of another feature layout?")
        depth = self._depth()
        if depth > MAX_TREE_DEPTH:
            raise ModelError(f"model trees deeper than {MAX_TREE_DEPTH} are not supported")
        # Evaluated as complete trees (see _tree_sum): computed once here.
        object.__setattr__(self, "_complete", _complete_trees(
            self.roots, self.feature, self.threshold, self.left, self.right, self.value,
            depth))

    def _depth(self) -> int:
        depth = np.zeros(self.value.size, np.int64)  # children come after their parent
        for n in range(self.value.size):
            if self.left[n] >= 0:
                depth[self.left[n]] = depth[self.right[n]] = depth[n] + 1
        return int(depth.max()) if depth.size else 0

    def decision(self, x: NDArray[np.float64], threads: int = 1) -> NDArray[np.float64]:
        """Sum of the trees' leaf values (B,) for feature rows (B, F); ``threads`` > 1 splits
        the rows over that many numba threads (the same sums)."""
        f, th, v = self._complete  # type: ignore[attr-defined]
        x = np.ascontiguousarray(x, dtype=np.float64)
        chunks = min(int(threads), x.shape[0] // _MIN_ROWS_A_THREAD)
        if chunks > 1:
            bounds = np.linspace(0, x.shape[0], chunks + 1).astype(np.int64)
            return np.asarray(_tree_sum_parallel(x, f, th, v, bounds,
                                                 f.shape[1] == _DEPTH3_INNER))
        if f.shape[1] == _DEPTH3_INNER:
            return np.asarray(_tree_sum_depth3(x, f, th, v))
        return np.asarray(_tree_sum(x, f, th, v))

    def to_mapping(self) -> dict[str, Any]:
        return {"roots": self.roots.tolist(), "feature": self.feature.tolist(),
                "threshold": self.threshold.tolist(), "left": self.left.tolist(),
                "right": self.right.tolist(), "value": self.value.tolist()}

    @staticmethod
    def from_mapping(data: Mapping[str, Any], n_features: int) -> TreeEnsemble:
        if not isinstance(data, Mapping):
            raise ModelError("model field 'trees' must be an object")
        value = _floats(data["value"], "trees.value")
        n = value.size
        return TreeEnsemble(
            roots=_ints(data["roots"], "trees.roots"),
            feature=_ints(data["feature"], "trees.feature", n),
            threshold=_floats(data["threshold"], "trees.threshold", n),
            left=_ints(data["left"], "trees.left", n),
            right=_ints(data["right"], "trees.right", n),
            value=value, n_features=n_features)


@dataclass(frozen=True)
class PartClassifier:
    """Linear SVM (plus optional boosted trees) + Platt scaling for one part type (see the
    module docstring).

    ``weights``, ``mean``, ``scale``: (F,) float64 in the order of ``feature_names``;
    ``trees``: None for a linear model.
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
    trees: TreeEnsemble | None = None

    def __post_init__(self) -> None:
        n = len(self.feature_names)
        if self.trees is not None and self.trees.n_features != n:
            raise ModelError(f"model trees are for {self.trees.n_features} features, the "
                             f"model has {n}")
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

    def decision_function(self, features: ArrayLike, threads: int = 1) -> NDArray[np.float64]:
        """SVM decision values (B,) of feature rows (B, F) (the trees' sums on ``threads``
        numba threads)."""
        x = np.asarray(features, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(self.feature_names):
            raise ValueError(
                f"features must have shape (B, {len(self.feature_names)}), got {x.shape}"
            )
        w: NDArray[np.float64] = self._w_eff  # type: ignore[attr-defined]
        f = np.asarray(x @ w + self._b_eff)  # type: ignore[attr-defined]
        if self.trees is not None:
            f = f + self.trees.decision(x, threads)
        return f

    def predict_proba(self, features: ArrayLike, threads: int = 1) -> NDArray[np.float64]:
        """Part probability a (B,) in [0, 1] of feature rows (B, F) (Platt sigmoid)."""
        f = self.decision_function(features, threads)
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
        out: dict[str, Any] = {
            "format": MODEL_FORMAT,
            "part_type": self.part_type,
            "feature_names": list(self.feature_names),
            "feature_spec": self.feature_spec.to_mapping(),
            "scaler": {"mean": self.mean.tolist(), "scale": self.scale.tolist()},
            "svm": {"weights": self.weights.tolist(), "bias": self.bias},
        }
        if self.trees is not None:
            out["trees"] = self.trees.to_mapping()
        out.update({
            "platt": {"A": self.platt_a, "B": self.platt_b},
            "box_prior": self.box_prior,
            "versions": self.versions,
            "metrics": self.metrics,
        })
        return out

    def save(self, path: str | Path) -> None:
        """Write the model as JSON."""
        Path(path).write_text(json.dumps(self.to_mapping(), indent=1) + "\n")

    @staticmethod
    def from_mapping(data: Mapping[str, Any]) -> PartClassifier:
        """Build from a parsed model JSON; ModelError names what is wrong."""
        if not isinstance(data, Mapping):
            raise ModelError("model file must hold a JSON object")
        if data.get("format") not in READABLE_FORMATS:
            raise ModelError(
                f"model format is {data.get('format')!r}, expected one of {READABLE_FORMATS}"
            )
        try:
            names = tuple(str(n) for n in data["feature_names"])
            spec = FeatureSpec.from_mapping(dict(data["feature_spec"]))
            scaler = data["scaler"]
            svm = data["svm"]
            platt = data["platt"]
            n = len(names)
            trees = None
            if "trees" in data:
                if data["format"] != MODEL_FORMAT:
                    raise ModelError(f"model has trees but format {data['format']!r}")
                trees = TreeEnsemble.from_mapping(data["trees"], n)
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
                trees=trees,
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


def warmup(threads: int = 1) -> None:
    """Compile (or load from the cache) the tree kernels, the parallel one only when
    ``threads`` > 1; the part filters call this at start."""
    x = np.zeros((2 * _MIN_ROWS_A_THREAD, 1))
    f = np.zeros((1, _DEPTH3_INNER), dtype=np.int64)
    th, v = np.zeros((1, _DEPTH3_INNER)), np.zeros((1, _DEPTH3_INNER + 1))
    _tree_sum_depth3(x, f, th, v)
    _tree_sum(x, f[:, :1], th[:, :1], v[:, :2])
    if threads > 1:
        bounds = np.array([0, _MIN_ROWS_A_THREAD, 2 * _MIN_ROWS_A_THREAD], dtype=np.int64)
        _tree_sum_parallel(x, f, th, v, bounds, True)
        _tree_sum_parallel(x, f[:, :1], th[:, :1], v[:, :2], bounds, False)
