"""Multi-part SIR particle filter: track-before-detect of a changing number of boxes.

First paper, section IV-D, with the second paper's weight (eq. 5). Model apart from engine:

- the **engine** (:func:`normalize_log_weights`, :func:`effective_sample_size`,
  :func:`systematic_resample`, :class:`SIREngine`) is generic: log weights, ESS, systematic
  resampling when ESS < ``resample_ess_fraction``·N;
- the **part model** (:func:`transition_matrix`, :func:`predict_parts`,
  :func:`part_log_likelihood`, :func:`estimate_parts`) belongs to a part type, configured by
  :class:`PartFilterConfig`;
- :class:`PartFilter` composes them: one :meth:`PartFilter.step` a voxel frame.

Particle state ``y = [R; box_1 … box_R]``: ``boxes`` (N, M, 7) float64 rows
``[cx, cy, cz, sx, sy, sz, yaw]`` in odom (metres, radians; slots ≥ R are unused and kept 0)
and ``counts`` (N,) int64 R ∈ {0 … M}.

Prediction: R follows the Markov chain T (``transition_matrix``); surviving boxes take a random
walk (C_u = diag(σ²), paper 100, 100, 2500 mm²; small size and yaw noise), extents clipped to
the type's bounds, centre height to its band; deaths drop parts chosen uniformly; births add
boxes at occupied voxels of the frame, rejected when they conflict with a box of the same
particle and retried ``birth_attempts`` times (a birth that still fails is not made, so that
particle keeps fewer parts). Conflict (:func:`~chair_perception.core.boxes.boxes_too_close`):
the boxes overlap (separating-axis test), or their centres are closer than
``min_separation_m`` horizontally while closer than ``min_separation_z_m`` vertically. This is
the paper's minimum distance constraint between parts ("it is not possible that two parts of
the same kind can be observed at the same position"): without it two thin boxes a few
centimetres apart sit on one chair leg, or two thin plates stacked on one seat, and the
structure is counted twice. The separations are physical: two legs are never closer than
~12 cm centre to centre (legs of one chair are 25–50 cm apart; 12 cm still allows legs of two
pieces of furniture pushed together), two seats or two backs never closer than ~35 cm (the
width of a seat), and parts of a kind never stack (``min_separation_z_m`` larger than the
height band). The constraint holds for the random walk too: a move that breaks it is
rejected for that particle (it keeps its previous boxes), otherwise boxes drift onto the same
well-scored structure and count it twice. The whole prediction is one compiled kernel that
takes a particle at a time (its randomness from the filter's injected Generator).

Births decide what can be found (DESIGN §5). The birth density is a data-driven proposal:
``birth_candidates`` occupied voxels inside the type's voxel band are drawn with probability
∝ ``birth_uniform_weight`` + (shape factors · ``birth_shape_preference``), a box of the
type's typical size (``birth_size_m``: a seat is born about as large as a seat, a back as wide
as a back, so that a birth does not settle on one slat or one post) is put at each, the
classifier scores it, and births pick candidates with
probability ∝ ``birth_score_floor`` + a. A plate or a back is large: a box put at one of its
voxels is mostly off it and scores low, so with ``birth_centering_iterations`` > 0 each
candidate is first moved by mean shift to the centroid of the in-band voxels under its typical
footprint (and, with ``birth_yaw_from_voxels``, turned to their main horizontal axis when they
are elongated: a back's long side), before it is scored. No importance correction is applied:
in this track-before-detect filter the birth density is the paper's *initialisation density*
p̃(y | z_{k−1}), which is itself conditioned on the last observation (the paper's uniform
choice over occupied voxels is just as data-dependent and uncorrected); it is part of the
transition model, not a proposal for a fixed prior. Dividing by q would undo the focusing
(a leg voxel among thousands of floor and wall voxels would again be proposed rarely). False
parts are kept out by the likelihood applied to every part at every step: a part adds
(2a − 1)/b + c to the log weight, i.e. it survives only where a > (1 − b·c)/2. The floor terms
keep every in-band voxel reachable.

Update: log π = −(1/b) Σ_i (1 − 2 a_i) + R·c (second paper eq. 5; 0 for R = 0), a_i the
classifier probability of box i.

Estimate: P(R_k = r) is the weighted share of particles with R = r, taken after the update and
before resampling (the same in expectation as the share after resampling, with less noise).
r̂ is the MAP count; the parts of every particle with r̂ parts are matched to those of the
heaviest such particle by optimal assignment (all permutations at once for r̂ ≤ 6, scipy's
``linear_sum_assignment`` above), then averaged with the weights (label switching, DESIGN §5).
Each estimate's existence probability is the weighted share of all particles that have a part
within the gate (``existence_gate_xy_m``, ``existence_gate_z_m``) of it; parts above
``existence_threshold`` are published.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.boxes import pair_conflict
from chair_perception.core.config import param, validate
from chair_perception.core.features import FeatureSpec, VoxelIndex, box_features
from chair_perception.core.parts import DEFAULT_PART_MODELS, PartEstimates, PartTypeModel
from chair_perception.core.voxels import VoxelFrame
from chair_perception.errors import ConfigError

_LEG = DEFAULT_PART_MODELS["leg"]


@dataclass(frozen=True)
class PartFilterConfig:
    """Parameters of one part filter (one part type); node ``part_filter``."""

    part_type: str = param("leg", "part type this filter detects (topics /parts/<type>)",
                           read_only=True)
    model_path: str = param(
        "models/leg.json",
        "classifier model JSON; relative paths resolve against the package's config directory",
        read_only=True,
    )
    num_particles: int = param(1000, "number of particles N", low=1, high=200000)
    max_parts: int = param(5, "maximum number of parts M", low=1, high=16, read_only=True)
    transition_stay: float = param(0.7, "Markov chain: P(R stays r) before row normalisation",
                                   low=0.0, high=1.0)
    transition_up: float = param(0.1, "Markov chain: P(r -> r+1) before row normalisation",
                                 low=0.0, high=1.0)
    transition_other: float = param(0.05, "Markov chain: every other P(r -> r') before row "
                                    "normalisation", low=0.0, high=1.0)
    position_noise_std_m: tuple[float, ...] = param(
        (0.01, 0.01, 0.05), "random walk std of the box centre x, y, z (C_u), metres",
        low=0.0, high=1.0, length=3)
    size_noise_std_m: tuple[float, ...] = param(
        (0.003, 0.003, 0.02), "random walk std of the box extents, metres", low=0.0, high=1.0,
        length=3)
    yaw_noise_std_rad: float = param(0.05, "random walk std of the yaw, radians", low=0.0,
                                     high=3.2)
    size_min_m: tuple[float, ...] = param(_LEG.size_min_m, "smallest box extents x, y, z, m",
                                          low=0.001, high=10.0, length=3)
    size_max_m: tuple[float, ...] = param(_LEG.size_max_m, "largest box extents x, y, z, m",
                                          low=0.001, high=10.0, length=3)
    height_min_m: float = param(_LEG.height_min_m, "lowest box centre above the floor, m",
                                low=-5.0, high=5.0)
    height_max_m: float = param(_LEG.height_max_m, "highest box centre above the floor, m",
                                low=-5.0, high=5.0)
    has_yaw: bool = param(False, "boxes turn about z (seat, back) or stay axis aligned (leg)")
    likelihood_b: float = param(0.5, "observation sensitivity b of exp(-(1/b) sum(1 - 2a))",
                                low=1e-3, high=100.0)
    likelihood_c: float = param(-0.3, "per-part prior term c of exp(... + r c)", low=-100.0,
                                high=100.0)
    resample_ess_fraction: float = param(0.5, "resample when ESS < this fraction of N",
                                         low=0.0, high=1.0)
    existence_threshold: float = param(0.5, "publish parts whose existence probability exceeds "
                                       "this", low=0.0, high=1.0)
    existence_gate_xy_m: float = param(0.06, "a particle supports an estimated part if it has a "
                                       "part this close horizontally, m", low=0.0, high=5.0)
    existence_gate_z_m: float = param(0.2, "... and this close vertically, m", low=0.0,
                                      high=5.0)
    birth_candidates: int = param(256, "voxels scored per frame as birth candidates", low=1,
                                  high=100000)
    birth_band_min_m: float = param(0.08, "births only at voxels with centre z above this, m",
                                    low=-5.0, high=5.0)
    birth_band_max_m: float = param(0.60, "births only at voxels with centre z below this, m",
                                    low=-5.0, high=5.0)
    birth_shape_preference: tuple[float, ...] = param(
        _LEG.shape_preference, "weights of linear, planar, spherical shape factors in the birth "
        "proposal", low=0.0, high=100.0, length=3)
    birth_uniform_weight: float = param(0.05, "uniform share of the voxel proposal", low=0.0,
                                        high=100.0)
    birth_score_floor: float = param(0.02, "added to the classifier score of a candidate when "
                                     "picking births", low=0.0, high=100.0)
    birth_size_log_std: float = param(0.2, "log-normal spread of a born box's extents around "
                                      "the typical size", low=0.0, high=3.0)
    birth_size_m: tuple[float, ...] = param(
        (0.0, 0.0, 0.0), "typical extents x, y, z of a newly born box, m (0: the geometric "
        "mean of size_min_m and size_max_m)", low=0.0, high=10.0, length=3)
    birth_centering_iterations: int = param(
        0, "mean-shift steps that move a birth candidate to the centroid of the in-band voxels "
        "under its typical footprint (0: at the drawn voxel, as the paper; plates and backs: a "
        "box born at a plate's edge scores low and dies)", low=0, high=20)
    birth_yaw_from_voxels: bool = param(
        False, "turn a centred birth candidate to the main horizontal axis of those voxels "
        "when they are elongated (otherwise a random yaw); only with has_yaw")
    birth_attempts: int = param(3, "tries per birth against overlapping boxes", low=1, high=50)
    min_separation_m: float = param(
        0.0, "two parts of one particle must have centres at least this far apart "
        "horizontally (unless min_separation_z_m apart vertically), metres; on top of the "
        "no-overlap check", low=0.0, high=5.0)
    min_separation_z_m: float = param(
        10.0, "min_separation_m applies to parts whose centres are closer than this "
        "vertically, metres (large: parts of the type never stack)", low=0.0, high=100.0)
    seed: int = param(0, "random seed of the filter", low=0, high=2**31 - 1)
    voxel_size_m: tuple[float, ...] = param((0.015, 0.015, 0.07), "voxel size of the incoming "
                                            "frames (must match the preprocessor), metres",
                                            low=1e-4, high=10.0, length=3)
    frame_id: str = param("odom", "frame of the voxels and of the published parts")
    max_marker_particles: int = param(1000, "particles drawn in the markers", low=0,
                                      high=200000)
    feature_threads: int = param(
        1, "numba threads for the box features (1 = serial; more only when the process has "
        "cores to itself: the same result, faster)", low=1, high=64)
    tile_size_m: float = param(
        0.0, "side of the square odom tiles that each run their own filter of num_particles "
        "particles and max_parts parts (0: one filter for the whole view, as the paper)",
        low=0.0, high=100.0, read_only=True)
    tile_margin_m: float = param(0.1, "a tile's part centres may lie this far outside it, m",
                                 low=0.0, high=10.0)
    tile_min_voxels: int = param(6, "a tile runs while the frame has this many in-band voxels "
                                 "in it", low=1, high=1000000)
    max_tiles: int = param(16, "tiles run at most in one frame (those holding parts first, "
                           "then by their birth-proposal mass)", low=1, high=1024)
    max_parts_total: int = param(20, "length - 1 of the published count distribution of a "
                                 "tiled filter (higher counts are lumped into the last bin)",
                                 low=1, high=1000)

    def __post_init__(self) -> None:
        validate(self)
        lo, hi = np.asarray(self.size_min_m), np.asarray(self.size_max_m)
        if np.any(hi < lo):
            raise ConfigError(
                f"parameter 'size_max_m' {self.size_max_m} must be >= 'size_min_m' "
                f"{self.size_min_m} element-wise"
            )
        if self.height_max_m < self.height_min_m:
            raise ConfigError("parameter 'height_max_m' must be >= 'height_min_m'")
        if self.birth_band_max_m < self.birth_band_min_m:
            raise ConfigError("parameter 'birth_band_max_m' must be >= 'birth_band_min_m'")
        if not self.part_type or not self.part_type.replace("_", "").isalnum():
            raise ConfigError(
                f"parameter 'part_type' must be a non-empty name of letters, digits and _, got "
                f"{self.part_type!r}"
            )
        transition_matrix(self.max_parts, self.transition_stay, self.transition_up,
                          self.transition_other)

    def part_model(self) -> PartTypeModel:
        """The box prior of this filter's part type."""
        return _part_model(self)

    def _make_part_model(self) -> PartTypeModel:
        return PartTypeModel(
            name=self.part_type,
            size_min_m=tuple(self.size_min_m),  # type: ignore[arg-type]
            size_max_m=tuple(self.size_max_m),  # type: ignore[arg-type]
            height_min_m=self.height_min_m,
            height_max_m=self.height_max_m,
            has_yaw=self.has_yaw,
            shape_preference=tuple(self.birth_shape_preference),  # type: ignore[arg-type]
        )

    def typical_size_m(self) -> NDArray[np.float64]:
        """(3,) extents of a newly born box: ``birth_size_m`` where given (> 0), else the
        geometric mean of the bounds; clipped to the bounds."""
        geo = self.part_model().typical_size_m()
        given = np.asarray(self.birth_size_m, dtype=np.float64)
        size = np.where(given > 0, given, geo)
        return np.asarray(np.clip(size, self.size_min_m, self.size_max_m))

    def transition(self) -> NDArray[np.float64]:
        return transition_matrix(self.max_parts, self.transition_stay, self.transition_up,
                                 self.transition_other)


@functools.lru_cache(maxsize=64)
def _part_model(config: PartFilterConfig) -> PartTypeModel:
    """The (cached) box prior of a configuration: it is asked for every step."""
    return config._make_part_model()


# --------------------------------------------------------------------------- engine


def normalize_log_weights(log_w: ArrayLike) -> NDArray[np.float64]:
    """Log weights (N,) shifted so that the weights sum to one (log-sum-exp)."""
    lw = np.asarray(log_w, dtype=np.float64)
    m = np.max(lw)
    if not np.isfinite(m):
        return np.full(lw.shape, -math.log(lw.size))
    return np.asarray(lw - (m + math.log(np.exp(lw - m).sum())))


def effective_sample_size(weights: ArrayLike) -> float:
    """ESS = 1 / Σ w² of normalised weights (N,)."""
    w = np.asarray(weights, dtype=np.float64)
    return float(1.0 / np.sum(w * w))


def systematic_resample(weights: ArrayLike, rng: np.random.Generator) -> NDArray[np.int64]:
    """Indices (N,) of systematic resampling of normalised weights (N,): one uniform draw."""
    w = np.asarray(weights, dtype=np.float64)
    n = w.size
    positions = (rng.random() + np.arange(n)) / n
    cum = np.cumsum(w)
    cum[-1] = 1.0
    return np.asarray(np.searchsorted(cum, positions, side="right"), dtype=np.int64).clip(0, n - 1)


class SIREngine:
    """Generic sampling-importance-resampling bookkeeping over N particles (log weights)."""

    def __init__(self, num_particles: int, ess_fraction: float) -> None:
        if num_particles < 1:
            raise ValueError("num_particles must be >= 1")
        self.num_particles = num_particles
        self.ess_fraction = ess_fraction
        self.log_weights = np.full(num_particles, -math.log(num_particles))

    def reset(self) -> None:
        self.log_weights = np.full(self.num_particles, -math.log(self.num_particles))

    @property
    def weights(self) -> NDArray[np.float64]:
        return np.asarray(np.exp(self.log_weights))

    def update(self, log_likelihood: ArrayLike) -> None:
        """Multiply the weights by exp(log_likelihood) (N,) and normalise."""
        self.log_weights = normalize_log_weights(self.log_weights + np.asarray(log_likelihood))

    def ess(self) -> float:
        return effective_sample_size(self.weights)

    def resample_indices(self, rng: np.random.Generator) -> NDArray[np.int64] | None:
        """Systematic resampling indices when ESS < fraction·N (weights reset), else None."""
        if self.ess() >= self.ess_fraction * self.num_particles:
            return None
        idx = systematic_resample(self.weights, rng)
        self.reset()
        return idx


# --------------------------------------------------------------------------- part model


def transition_matrix(max_parts: int, stay: float = 0.7, up: float = 0.1,
                      other: float = 0.05) -> NDArray[np.float64]:
    """(M+1, M+1) Markov chain of the part count: T[r, r'] = P(R_k = r' | R_{k−1} = r).

    Diagonal ``stay``, r → r+1 ``up``, every other entry ``other``; rows normalised
    (first paper, section V: 0.7, 0.1, 0.05). Raises ConfigError if a row sums to zero.
    """
    m = int(max_parts)
    if m < 1:
        raise ConfigError(f"parameter 'max_parts' must be >= 1, got {max_parts}")
    t = np.full((m + 1, m + 1), float(other))
    t[np.arange(m + 1), np.arange(m + 1)] = stay
    t[np.arange(m), np.arange(1, m + 1)] = up
    rows = t.sum(axis=1, keepdims=True)
    if np.any(rows <= 0) or np.any(t < 0):
        raise ConfigError(
            "parameters 'transition_stay', 'transition_up', 'transition_other' give a row with "
            "no probability; allowed: non-negative values with a positive sum"
        )
    return np.asarray(t / rows)


def check_stochastic(t: ArrayLike) -> NDArray[np.float64]:
    """Validate a square row-stochastic matrix (non-negative rows summing to one)."""
    a = np.asarray(t, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ConfigError(f"transition matrix must be square, got shape {a.shape}")
    if np.any(a < 0) or not np.allclose(a.sum(axis=1), 1.0, atol=1e-9):
        raise ConfigError("transition matrix rows must be non-negative and sum to one")
    return a


class BoxScorer(Protocol):
    """Anything that gives the part probability a (B,) of boxes (B, 7) on an indexed frame."""

    feature_spec: FeatureSpec

    def predict_proba(self, features: ArrayLike) -> NDArray[np.float64]: ...


ScoreFn = Callable[[VoxelIndex, NDArray[np.float64]], NDArray[np.float64]]


def classifier_score_fn(classifier: Any, threads: int = 1) -> ScoreFn:
    """Score function of a classifier: either it has ``box_probabilities(index, boxes)``
    (a custom scorer) or ``feature_spec`` + ``predict_proba(features)`` (PartClassifier,
    whose features and trees are computed on ``threads`` numba threads)."""
    direct = getattr(classifier, "box_probabilities", None)
    if callable(direct):
        return direct
    spec = classifier.feature_spec

    def score(index: VoxelIndex, boxes: NDArray[np.float64]) -> NDArray[np.float64]:
        if boxes.shape[0] == 0:
            return np.zeros(0)
        feats = box_features(index, boxes, spec, threads=threads)
        if threads > 1:
            return np.asarray(classifier.predict_proba(feats, threads))
        return np.asarray(classifier.predict_proba(feats))

    return score


@dataclass
class ParticleState:
    """Particles: ``boxes`` (N, M, 7) float64, ``counts`` (N,) int64 (slots ≥ count unused)."""

    boxes: NDArray[np.float64]
    counts: NDArray[np.int64]

    @staticmethod
    def empty(num_particles: int, max_parts: int) -> ParticleState:
        return ParticleState(np.zeros((num_particles, max_parts, 7)),
                             np.zeros(num_particles, dtype=np.int64))

    def valid(self) -> NDArray[np.bool_]:
        """(N, M) True for the slots that hold a part."""
        m = self.boxes.shape[1]
        return np.asarray(np.arange(m)[None, :] < self.counts[:, None])

    def copy(self) -> ParticleState:
        return ParticleState(self.boxes.copy(), self.counts.copy())

    def take(self, idx: NDArray[np.int64]) -> ParticleState:
        return ParticleState(self.boxes[idx], self.counts[idx])


@functools.lru_cache(maxsize=64)
def _bounds(model: PartTypeModel) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return np.asarray(model.size_min_m, dtype=np.float64), np.asarray(model.size_max_m,
                                                                      dtype=np.float64)


@dataclass(frozen=True)
class BirthProposal:
    """Scored birth candidates of one frame: boxes (C, 7) and pick probabilities (C,)."""

    boxes: NDArray[np.float64]
    probabilities: NDArray[np.float64]


def feature_band_m(config: PartFilterConfig, spec: FeatureSpec,
                   voxel_size_m: ArrayLike) -> tuple[float, float]:
    """The heights (lo, hi) of the voxel centres any box of this part type can count: its
    centre within the height band, half its largest height and the shell slab beyond, and a
    voxel layer more (a box thinner than a layer counts the layer of its centre). Every box
    the filter scores is clipped to those bounds first (:func:`_clip_box`, births too), so an
    index of the voxels in this band gives the same features (:meth:`VoxelIndex.from_frame`)."""
    model = config.part_model()
    reach = 0.5 * float(model.size_max_m[2]) + spec.shell_height_m + float(
        np.asarray(voxel_size_m, dtype=np.float64).reshape(3)[2])
    return model.height_min_m - reach, model.height_max_m + reach


def birth_voxels(frame: VoxelFrame, config: PartFilterConfig,
                 region: tuple[float, float, float, float] | None = None
                 ) -> NDArray[np.int64]:
    """Indices (ascending) of the frame's voxels births may start from: centre z in the
    birth band and, with ``region`` (x_min, x_max, y_min, y_max), the centre inside it."""
    centers = frame.centers_m
    z = centers[:, 2]
    inside = (z >= config.birth_band_min_m) & (z <= config.birth_band_max_m)
    if region is not None:
        x, y = centers[:, 0], centers[:, 1]
        inside &= (x >= region[0]) & (x < region[1]) & (y >= region[2]) & (y < region[3])
    return np.flatnonzero(inside)


def birth_proposal(frame: VoxelFrame, index: VoxelIndex, score: ScoreFn,
                   config: PartFilterConfig, rng: np.random.Generator,
                   region: tuple[float, float, float, float] | None = None,
                   voxels: NDArray[np.int64] | None = None) -> BirthProposal | None:
    """Draw and score birth candidates at occupied in-band voxels (None if there are none);
    with ``region`` (x_min, x_max, y_min, y_max) only at voxels inside it; ``voxels``, when
    given, are those voxels already (:func:`birth_voxels`; tiles share one pass a frame).
    :func:`birth_candidates` then :func:`scored_proposal`."""
    boxes = birth_candidates(frame, config, rng, region, voxels)
    if boxes is None:
        return None
    return scored_proposal(boxes, score(index, boxes), config)


def scored_proposal(boxes: NDArray[np.float64], scores: ArrayLike,
                    config: PartFilterConfig) -> BirthProposal:
    """Birth candidates (C, 7) with their classifier scores (C,) as a proposal: each picked
    with probability ∝ ``birth_score_floor`` + score."""
    a = np.asarray(scores, dtype=np.float64)
    p = config.birth_score_floor + np.clip(a, 0.0, 1.0)
    if not np.any(p > 0):
        p = np.ones(len(boxes))
    return BirthProposal(boxes, p / p.sum())


def birth_candidates(frame: VoxelFrame, config: PartFilterConfig, rng: np.random.Generator,
                     region: tuple[float, float, float, float] | None = None,
                     voxels: NDArray[np.int64] | None = None) -> NDArray[np.float64] | None:
    """The unscored birth candidates (C, 7) of :func:`birth_proposal` (None if no voxel)."""
    centers = frame.centers_m
    band = birth_voxels(frame, config, region) if voxels is None else voxels
    if band.size == 0:
        return None
    pref = np.asarray(config.birth_shape_preference, dtype=np.float64)
    q = config.birth_uniform_weight + frame.shape_factors[band].astype(np.float64) @ pref
    if not np.any(q > 0):
        q = np.ones(band.size)
    q = q / q.sum()
    pick = band[rng.choice(band.size, size=config.birth_candidates, p=q)]
    model = config.part_model()
    c = config.birth_candidates
    boxes = np.empty((c, 7))
    vs = frame.voxel_size_m
    boxes[:, 0:2] = centers[pick, 0:2] + (rng.random((c, 2)) - 0.5) * vs[:2]
    size = config.typical_size_m()[None, :] * np.exp(
        config.birth_size_log_std * rng.standard_normal((c, 3)))
    boxes[:, 3:6] = np.clip(size, model.size_min_m, model.size_max_m)
    vz = centers[pick, 2]
    lo = np.maximum(model.height_min_m, vz - 0.5 * boxes[:, 5])
    hi = np.minimum(model.height_max_m, vz + 0.5 * boxes[:, 5])
    u = rng.random(c)
    boxes[:, 2] = np.where(hi > lo, lo + u * (hi - lo),
                           np.clip(vz, model.height_min_m, model.height_max_m))
    boxes[:, 6] = (rng.random(c) - 0.5) * math.pi if model.has_yaw else 0.0
    if config.birth_centering_iterations > 0:
        typical = config.typical_size_m()
        columns = VoxelColumns.of(frame.ijk[band])
        pts = np.ascontiguousarray(centers[band[columns.order]], dtype=np.float64)
        yaw = np.empty(c)
        elongation = np.empty(c)
        _centre_on_voxels(boxes, pts, 0.5 * float(max(typical[0], typical[1])),
                          0.5 * float(vs[2]), int(config.birth_centering_iterations), yaw,
                          elongation, *columns.grid(vs))
        if model.has_yaw and config.birth_yaw_from_voxels:
            turn = elongation > _ELONGATED
            boxes[turn, 6] = (yaw[turn] + 0.5 * math.pi) % math.pi - 0.5 * math.pi
        boxes[:, 2] = np.clip(boxes[:, 2], model.height_min_m, model.height_max_m)
    return boxes


#: (λ1 − λ2)/(λ1 + λ2) of the horizontal covariance above which voxels have a main axis.
_ELONGATED = 0.3


@dataclass(frozen=True)
class VoxelColumns:
    """Voxels grouped by their (i, j) column for :func:`_centre_on_voxels`: ``order`` (V,)
    puts them column by column (stable: voxels in grid order (i, j, k) keep it), and the
    voxels of column (i, j) are then ``col_start[c]`` … ``col_start[c + 1]`` for
    c = (i − i0)·nj + (j − j0). Voxels spread over more than ``MAX_COLUMNS`` columns (far
    outliers) make one column of them all, read whole (``whole``)."""

    order: NDArray[np.int64]
    col_start: NDArray[np.int64]
    i0: int
    j0: int
    ni: int
    nj: int
    whole: bool = False

    #: The most columns an index holds (8 bytes each).
    MAX_COLUMNS = 4_000_000

    @staticmethod
    def of(ijk: NDArray[np.int32]) -> VoxelColumns:
        n = len(ijk)
        if n == 0:
            return VoxelColumns(np.zeros(0, np.int64), np.zeros(2, np.int64), 0, 0, 1, 1)
        i, j = ijk[:, 0].astype(np.int64), ijk[:, 1].astype(np.int64)
        i0, j0 = int(i.min()), int(j.min())
        ni, nj = int(i.max()) - i0 + 1, int(j.max()) - j0 + 1
        if ni * nj > VoxelColumns.MAX_COLUMNS:
            return VoxelColumns(np.arange(n, dtype=np.int64), np.array([0, n], np.int64), 0, 0,
                                1, 1, whole=True)
        key = (i - i0) * nj + (j - j0)
        col_start = np.zeros(ni * nj + 1, dtype=np.int64)
        np.cumsum(np.bincount(key, minlength=ni * nj), out=col_start[1:])
        return VoxelColumns(np.argsort(key, kind="stable"), col_start, i0, j0, ni, nj)

    def grid(self, voxel_size_m: NDArray[np.float64]
             ) -> tuple[NDArray[np.int64], int, int, int, int, float, float]:
        """The kernel's arguments after the points (one infinitely wide column when
        ``whole``)."""
        if self.whole:
            return (self.col_start, 0, 0, 1, 1, math.inf, math.inf)
        return (self.col_start, self.i0, self.j0, self.ni, self.nj, float(voxel_size_m[0]),
                float(voxel_size_m[1]))


@numba.njit(cache=True)
def _centre_on_voxels(boxes: NDArray[np.float64], points: NDArray[np.float64], radius: float,
                      min_half_height: float, iterations: int, yaw: NDArray[np.float64],
                      elongation: NDArray[np.float64], col_start: NDArray[np.int64], i0: int,
                      j0: int, ni: int, nj: int, dx: float, dy: float) -> None:
    """Mean shift of each box centre (in place) to the centroid of ``points`` (V, 3) within
    ``radius`` horizontally and the box's half height (at least ``min_half_height``)
    vertically, ``iterations`` times (a box with no point near stays); ``yaw`` /
    ``elongation`` get the main horizontal axis of the last neighbourhood and
    (λ1 − λ2)/(λ1 + λ2) of its covariance (0 with fewer than 3 points).

    ``points`` are voxel centres of a ``dx`` × ``dy`` grid column by column, as
    :class:`VoxelColumns` gives them (``col_start`` … ``dy``: its :meth:`~VoxelColumns.grid`):
    only the columns of the square about the centre are read, each row of it one run of
    points, in the order of a pass over all of them (the same sums to the bit)."""
    r2 = radius * radius
    reach = radius * (1.0 + 1e-9) + 1e-12
    for b in range(boxes.shape[0]):
        x, y, z = boxes[b, 0], boxes[b, 1], boxes[b, 2]
        half_height = max(0.5 * boxes[b, 5], min_half_height)
        sxx = syy = sxy = 0.0
        n = 0
        for _ in range(iterations):
            sx = sy = sz = 0.0
            sxx = syy = sxy = 0.0
            n = 0
            # Every column whose centre can lie within the radius (a column wider each way:
            # the exact test decides).
            ia = max(int(math.floor((x - reach) / dx - 0.5)), i0)  # noqa: RUF046
            ib = min(int(math.ceil((x + reach) / dx - 0.5)), i0 + ni - 1)  # noqa: RUF046
            ja = max(int(math.floor((y - reach) / dy - 0.5)), j0)  # noqa: RUF046
            jb = min(int(math.ceil((y + reach) / dy - 0.5)), j0 + nj - 1)  # noqa: RUF046
            if ja > jb:
                ib = ia - 1  # no column of the grid in reach: no row to read
            for i in range(ia, ib + 1):
                row = (i - i0) * nj - j0
                for v in range(col_start[row + ja], col_start[row + jb + 1]):
                    dx_v, dy_v = points[v, 0] - x, points[v, 1] - y
                    dz_v = points[v, 2] - z
                    # Without a branch (a point out of reach adds zeros: the same sums).
                    near = (dx_v * dx_v + dy_v * dy_v <= r2) & (abs(dz_v) <= half_height)
                    m = 1.0 if near else 0.0
                    mx_v, my_v = m * dx_v, m * dy_v
                    sx += mx_v
                    sy += my_v
                    sz += m * dz_v
                    sxx += mx_v * dx_v
                    syy += my_v * dy_v
                    sxy += mx_v * dy_v
                    n += int(m)
            if n == 0:
                break
            mx, my = sx / n, sy / n
            x, y, z = x + mx, y + my, z + sz / n
            # Moments about the new centre (of the points found around the old one).
            sxx, syy, sxy = sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my
        boxes[b, 0], boxes[b, 1], boxes[b, 2] = x, y, z
        yaw[b] = 0.5 * math.atan2(2.0 * sxy, sxx - syy) if n >= 3 else 0.0
        tr = sxx + syy
        elongation[b] = (math.sqrt((sxx - syy) ** 2 + 4.0 * sxy * sxy) / tr
                         if n >= 3 and tr > 1e-12 else 0.0)


@numba.njit(cache=True, inline="always")
def _clip_box(box: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64],
              z_lo: float, z_hi: float, has_yaw: bool) -> None:
    """In place on one box row (7,): extents to the type's bounds, centre z to its band,
    yaw to [−π/2, π/2) (0 without yaw)."""
    for d in range(3):
        box[3 + d] = min(max(box[3 + d], lo[d]), hi[d])
    box[2] = min(max(box[2], z_lo), z_hi)
    if has_yaw:
        box[6] = (box[6] + 0.5 * math.pi) % math.pi - 0.5 * math.pi
    else:
        box[6] = 0.0


@numba.njit(cache=True, inline="always")
def _conflicts_with_first(cand: NDArray[np.float64], boxes: NDArray[np.float64], p: int,
                          slots: int, sep_xy: float, sep_z: float) -> bool:
    for i in range(slots):
        if pair_conflict(cand, boxes[p, i], sep_xy, sep_z):
            return True
    return False


@numba.njit(cache=True)
def _predict_kernel(boxes: NDArray[np.float64], counts: NDArray[np.int64],
                    cum: NDArray[np.float64], proposal: NDArray[np.float64],
                    proposal_cdf: NDArray[np.float64], pos_std: NDArray[np.float64],
                    size_std: NDArray[np.float64], yaw_std: float, lo: NDArray[np.float64],
                    hi: NDArray[np.float64], z_lo: float, z_hi: float, has_yaw: bool,
                    sep_xy: float, sep_z: float, attempts: int,
                    rng: np.random.Generator) -> None:
    """:func:`predict_parts` in place on ``boxes`` (N, M, 7) and ``counts`` (N,), one
    particle at a time; no births when ``proposal`` is empty."""
    n, m = boxes.shape[0], boxes.shape[1]
    saved = np.empty((m, 7))
    order = np.empty(m, dtype=np.int64)
    for p in range(n):
        old = counts[p]
        # The count chain: the first r' with u <= P(r' or fewer | old).
        u = rng.random()
        new = 0
        while new < m and u > cum[old, new]:
            new += 1
        if proposal.shape[0] == 0:
            new = min(new, old)
        keep = min(old, new)
        # Deaths: a uniformly chosen subset of the old parts stays (partial shuffle).
        if new < old:
            for i in range(old):
                order[i] = i
            for i in range(keep):
                j = i + int(rng.random() * (old - i))
                order[i], order[j] = order[j], order[i]
            for i in range(keep):
                saved[i] = boxes[p, order[i]]
            for i in range(keep):
                boxes[p, i] = saved[i]
        # Random walk on the survivors; a move that makes two of them clash is undone.
        for i in range(keep):
            saved[i] = boxes[p, i]
        for i in range(keep):
            b = boxes[p, i]
            for d in range(3):
                b[d] += rng.standard_normal() * pos_std[d]
            for d in range(3):
                b[3 + d] += rng.standard_normal() * size_std[d]
            if has_yaw:
                b[6] += rng.standard_normal() * yaw_std
            _clip_box(b, lo, hi, z_lo, z_hi, has_yaw)
        if keep > 1:
            clash = False
            for i in range(keep):
                for j in range(i + 1, keep):
                    if pair_conflict(boxes[p, i], boxes[p, j], sep_xy, sep_z):
                        clash = True
                        break
                if clash:
                    break
            if clash:
                for i in range(keep):
                    boxes[p, i] = saved[i]
        for i in range(keep, m):
            boxes[p, i] = 0.0
        counts[p] = keep
        # Births, a slot at a time, each tried against the particle's boxes; a failed birth
        # leaves the particle at the parts it has.
        for slot in range(keep, new):
            born = False
            for _ in range(attempts):
                c = np.searchsorted(proposal_cdf, rng.random() * proposal_cdf[-1],
                                    side="right")
                c = min(c, proposal.shape[0] - 1)
                cand = proposal[c].copy()
                for d in range(3):
                    cand[d] += rng.standard_normal() * pos_std[d]
                _clip_box(cand, lo, hi, z_lo, z_hi, has_yaw)
                if slot > 0 and _conflicts_with_first(cand, boxes, p, slot, sep_xy, sep_z):
                    continue
                boxes[p, slot] = cand
                counts[p] = slot + 1
                born = True
                break
            if not born:
                break


def predict_parts(state: ParticleState, transition: NDArray[np.float64],
                  proposal: BirthProposal | None, config: PartFilterConfig,
                  rng: np.random.Generator) -> ParticleState:
    """Transition p(y_k | y_{k−1}): count chain, deaths, random walk, births (new state).

    Per particle: the count moves along the Markov chain (no births without a proposal);
    on a decrease a uniformly chosen subset of the parts survives; the survivors walk
    (``position_noise_std_m``, ``size_noise_std_m``, ``yaw_noise_std_rad``), clipped to the
    type's bounds, and a move that brings two of them closer than the separation rule
    allows is undone; births draw proposal boxes (by their probabilities) with position
    noise, ``birth_attempts`` tries each against the particle's boxes.
    """
    model = config.part_model()
    lo, hi = _bounds(model)
    cum = np.cumsum(transition, axis=1)
    cum[:, -1] = 1.0
    boxes = np.ascontiguousarray(state.boxes, dtype=np.float64).copy()
    counts = np.ascontiguousarray(state.counts, dtype=np.int64).copy()
    if proposal is None:
        prop, cdf = np.zeros((0, 7)), np.zeros(1)
    else:
        prop = np.ascontiguousarray(proposal.boxes, dtype=np.float64)
        cdf = np.cumsum(proposal.probabilities)
    _predict_kernel(boxes, counts, cum, prop, cdf,
                    np.asarray(config.position_noise_std_m, dtype=np.float64),
                    np.asarray(config.size_noise_std_m, dtype=np.float64),
                    float(config.yaw_noise_std_rad), lo, hi, float(model.height_min_m),
                    float(model.height_max_m), bool(model.has_yaw),
                    float(config.min_separation_m), float(config.min_separation_z_m),
                    int(config.birth_attempts), rng)
    return ParticleState(boxes, counts)


def part_probabilities(state: ParticleState, index: VoxelIndex,
                       score: ScoreFn) -> NDArray[np.float64]:
    """Classifier probability a (N, M) of every part (0 in unused slots)."""
    valid = state.valid()
    a = np.zeros(valid.shape)
    if valid.any():
        a[valid] = score(index, state.boxes[valid])
    return a


def part_log_likelihood(probabilities: NDArray[np.float64], counts: NDArray[np.int64],
                        b: float, c: float) -> NDArray[np.float64]:
    """log π (N,) = −(1/b) Σ_{i<R} (1 − 2 a_i) + R·c; 0 for R = 0 (second paper, eq. 5)."""
    m = probabilities.shape[1]
    valid = np.arange(m)[None, :] < counts[:, None]
    s = np.where(valid, 1.0 - 2.0 * probabilities, 0.0).sum(axis=1)
    return np.asarray(-s / b + counts * c)


_PERMS: dict[int, NDArray[np.int64]] = {}


def _permutations(r: int) -> NDArray[np.int64]:
    if r not in _PERMS:
        _PERMS[r] = np.array(list(itertools.permutations(range(r))), dtype=np.int64)
    return _PERMS[r]


@numba.njit(cache=True)
def _match_by_permutation(boxes: NDArray[np.float64], reference: NDArray[np.float64],
                          w_z: float, perms: NDArray[np.int64]) -> NDArray[np.float64]:
    """Each particle's parts (S, r, 7) reordered by the permutation (row of ``perms``
    (P, r): the particle part that goes to reference part j) of least total squared centre
    distance to ``reference`` (r, 7), z weighted by ``w_z``; first minimum on ties."""
    s, r = boxes.shape[0], boxes.shape[1]
    cost = np.empty((r, r))
    out = np.empty_like(boxes)
    for n in range(s):
        for i in range(r):
            for j in range(r):
                dx = boxes[n, i, 0] - reference[j, 0]
                dy = boxes[n, i, 1] - reference[j, 1]
                dz = boxes[n, i, 2] - reference[j, 2]
                cost[i, j] = dx * dx * 1.0 + dy * dy * 1.0 + dz * dz * w_z
        best_p = 0
        best_c = np.inf
        for p in range(perms.shape[0]):
            c = 0.0
            for j in range(r):
                c += cost[perms[p, j], j]
            if c < best_c:
                best_c = c
                best_p = p
        for j in range(r):
            out[n, j] = boxes[n, perms[best_p, j]]
    return out


def match_to_reference(boxes: NDArray[np.float64], reference: NDArray[np.float64],
                       z_scale: float = 0.5) -> NDArray[np.float64]:
    """Reorder the r parts of each particle (S, r, 7) to best match ``reference`` (r, 7).

    Optimal assignment on squared centre distance (z scaled by ``z_scale``, the vertical
    uncertainty being larger): every permutation for r ≤ 6 (a numba kernel), scipy's
    Hungarian method per particle above. Returns (S, r, 7) with part j matched to reference
    part j.
    """
    s, r, _ = boxes.shape
    if r <= 1 or s == 0:
        return boxes.copy()
    if r <= 6:
        return np.asarray(_match_by_permutation(
            np.ascontiguousarray(boxes, dtype=np.float64),
            np.ascontiguousarray(reference, dtype=np.float64), z_scale * z_scale,
            _permutations(r)))
    from scipy.optimize import linear_sum_assignment

    w = np.array([1.0, 1.0, z_scale * z_scale])
    d = boxes[:, :, None, 0:3] - reference[None, None, :, 0:3]
    cost = (d * d * w).sum(axis=-1)  # (S, r_particle, r_ref)
    best = np.empty((s, r), dtype=np.int64)
    for n in range(s):
        rows, cols = linear_sum_assignment(cost[n])
        best[n, cols] = rows
    return np.asarray(np.take_along_axis(boxes, best[:, :, None], axis=1))


@numba.njit(cache=True)
def _near_any(boxes: NDArray[np.float64], counts: NDArray[np.int64],
              centers: NDArray[np.float64], gate_xy: float, gate_z: float
              ) -> NDArray[np.bool_]:
    """(N, K): particle n holds a part within the gate (horizontal distance ≤ ``gate_xy``,
    vertical ≤ ``gate_z``) of estimate centre k (K, 3)."""
    n, k = boxes.shape[0], centers.shape[0]
    out = np.zeros((n, k), dtype=np.bool_)
    for p in range(n):
        for j in range(k):
            for i in range(counts[p]):
                dx = boxes[p, i, 0] - centers[j, 0]
                dy = boxes[p, i, 1] - centers[j, 1]
                dz = boxes[p, i, 2] - centers[j, 2]
                if np.hypot(dx, dy) <= gate_xy and abs(dz) <= gate_z:
                    out[p, j] = True
                    break
    return out


def estimate_parts(state: ParticleState, weights: NDArray[np.float64],
                   config: PartFilterConfig, stamp_s: float) -> PartEstimates:
    """MAP count, matched mean boxes, existence probabilities (see the module docstring)."""
    m = state.boxes.shape[1]
    w = np.asarray(weights, dtype=np.float64)
    count_p = np.bincount(state.counts, weights=w, minlength=m + 1)[: m + 1]
    count_p = count_p / max(count_p.sum(), 1e-300)
    r_hat = int(np.argmax(count_p))
    if r_hat == 0:
        est = PartEstimates.empty(config.part_type, stamp_s, m)
        return PartEstimates(est.part_type, est.stamp_s, est.centers_m, est.sizes_m,
                             est.yaws_rad, est.probabilities, est.position_std_m, count_p)
    sel = np.flatnonzero(state.counts == r_hat)
    ws = w[sel] / w[sel].sum()
    ref = state.boxes[sel[np.argmax(w[sel])], :r_hat]
    matched = match_to_reference(state.boxes[sel, :r_hat], ref)
    centers = np.einsum("s,sjd->jd", ws, matched[:, :, 0:3])
    sizes = np.einsum("s,sjd->jd", ws, matched[:, :, 3:6])
    var = np.einsum("s,sjd->jd", ws, (matched[:, :, 0:3] - centers[None]) ** 2)
    if config.has_yaw:
        # Boxes are symmetric under a half turn: average 2·yaw on the circle.
        two = 2.0 * matched[:, :, 6]
        yaws = 0.5 * np.arctan2(ws @ np.sin(two), ws @ np.cos(two))
    else:
        yaws = np.zeros(r_hat)
    # Existence: weighted share of all particles with a part inside the gate.
    near = _near_any(np.ascontiguousarray(state.boxes), np.ascontiguousarray(state.counts),
                     np.ascontiguousarray(centers), float(config.existence_gate_xy_m),
                     float(config.existence_gate_z_m))
    exist = w @ near
    keep = exist > config.existence_threshold
    return PartEstimates(
        part_type=config.part_type,
        stamp_s=float(stamp_s),
        centers_m=centers[keep],
        sizes_m=sizes[keep],
        yaws_rad=np.asarray(yaws)[keep],
        probabilities=np.asarray(exist)[keep],
        position_std_m=np.sqrt(var)[keep],
        count_probabilities=count_p,
    )


# --------------------------------------------------------------------------- the filter


def check_voxel_size(frame: VoxelFrame, config: PartFilterConfig) -> None:
    """ValueError when the frame's voxels are not the size the filter was configured for."""
    if not np.allclose(frame.voxel_size_m, config.voxel_size_m, rtol=1e-6, atol=1e-9):
        raise ValueError(
            f"frame voxel size {frame.voxel_size_m.tolist()} differs from parameter "
            f"'voxel_size_m' {list(config.voxel_size_m)}"
        )


def _clip_to_region(state: ParticleState, region: tuple[float, float, float, float],
                    margin: float) -> None:
    """In place: part centres into ``region`` grown by ``margin`` (unused slots stay 0)."""
    valid = state.valid()
    for axis, lo, hi in ((0, region[0] - margin, region[1] + margin),
                         (1, region[2] - margin, region[3] + margin)):
        v = state.boxes[..., axis]
        v[valid] = np.clip(v[valid], lo, hi)


class PartFilter:
    """SIR filter over particles [R; box_1 … box_R] for one part type.

    ``classifier``: a :class:`~chair_perception.core.classifier.PartClassifier` (features +
    Platt probability) or any object with ``box_probabilities(index, boxes) -> (B,)``.
    ``rng``: the only source of randomness; the same frames and seed give the same output.
    """

    def __init__(self, config: PartFilterConfig, classifier: Any,
                 rng: np.random.Generator,
                 region: tuple[float, float, float, float] | None = None) -> None:
        self.config = config
        #: (x_min, x_max, y_min, y_max) in odom: births only from voxels inside, part
        #: centres kept within ``tile_margin_m`` of it (None: anywhere).
        self.region = region
        self._classifier = classifier
        self._score = classifier_score_fn(classifier, config.feature_threads)
        spec = getattr(classifier, "feature_spec", None)
        self._spec: FeatureSpec = spec if isinstance(spec, FeatureSpec) else FeatureSpec()
        self._rng = rng
        self._transition = config.transition()
        self._engine = SIREngine(config.num_particles, config.resample_ess_fraction)
        self._state = ParticleState.empty(config.num_particles, config.max_parts)
        self._last: PartEstimates | None = None
        self._shown = (self._state, self._engine.weights)
        self._candidates: NDArray[np.float64] | None = None

    @property
    def transition(self) -> NDArray[np.float64]:
        return self._transition.copy()

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Forget everything: all particles R = 0, uniform weights (optionally a new rng)."""
        if rng is not None:
            self._rng = rng
        self._engine.reset()
        self._state = ParticleState.empty(self.config.num_particles, self.config.max_parts)
        self._last = None
        self._shown = (self._state, self._engine.weights)
        self._candidates = None

    def particles(self) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
        """Copies of boxes (N, M, 7), counts (N,), normalised weights (N,) after the last
        update (before resampling), for visualisation (first paper, figure 5)."""
        state, weights = self._shown
        return state.boxes.copy(), state.counts.copy(), weights.copy()

    @property
    def last_estimate(self) -> PartEstimates | None:
        return self._last

    def step(self, frame: VoxelFrame) -> PartEstimates:
        """One predict–update–estimate–resample cycle on a voxel frame."""
        check_voxel_size(frame, self.config)
        band = feature_band_m(self.config, self._spec, frame.voxel_size_m)
        return self.step_indexed(frame, VoxelIndex.from_frame(frame, self._spec, band))

    @property
    def feature_spec(self) -> FeatureSpec:
        return self._spec

    def step_indexed(self, frame: VoxelFrame, index: VoxelIndex,
                     birth_from: NDArray[np.int64] | None = None) -> PartEstimates:
        """:meth:`step` with the frame's :class:`VoxelIndex` already built (tiles share it)
        and, optionally, the voxels births start from (:func:`birth_voxels` of the region).

        The step's three phases, each of which a bank of filters may run for all its filters
        before the next, scoring the boxes of all of them in one call (the same numbers: a
        box's score depends on the box alone): :meth:`begin_step` (birth candidates),
        :meth:`predict_step` (the particles' boxes), :meth:`finish_step`."""
        candidates = self.begin_step(frame, birth_from)
        boxes = self.predict_step(None if candidates is None
                                  else self._score(index, candidates))
        return self.finish_step(frame, self._score(index, boxes) if len(boxes)
                                else np.zeros(0))

    def begin_step(self, frame: VoxelFrame,
                   birth_from: NDArray[np.int64] | None = None) -> NDArray[np.float64] | None:
        """Phase 1 of :meth:`step_indexed`: the frame's birth candidates (C, 7), to be scored
        (None when the frame has no voxel to start one from)."""
        self._candidates = (birth_candidates(frame, self.config, self._rng, self.region,
                                             birth_from) if len(frame) else None)
        return self._candidates

    def predict_step(self, candidate_scores: ArrayLike | None) -> NDArray[np.float64]:
        """Phase 2: the transition with the scored candidates as birth proposal; returns the
        boxes (B, 7) of the predicted particles' parts, in slot order, to be scored."""
        candidates, self._candidates = self._candidates, None
        if candidates is None or candidate_scores is None:
            proposal = None
        else:
            proposal = scored_proposal(candidates, candidate_scores, self.config)
        self._state = predict_parts(self._state, self._transition, proposal, self.config,
                                    self._rng)
        if self.region is not None:
            _clip_to_region(self._state, self.region, self.config.tile_margin_m)
        return np.asarray(self._state.boxes[self._state.valid()])

    def finish_step(self, frame: VoxelFrame, part_scores: ArrayLike) -> PartEstimates:
        """Phase 3: weights from the scores of :meth:`predict_step`'s boxes, the estimate,
        resampling."""
        valid = self._state.valid()
        a = np.zeros(valid.shape)
        a[valid] = np.asarray(part_scores, dtype=np.float64)
        self._engine.update(part_log_likelihood(a, self._state.counts, self.config.likelihood_b,
                                                self.config.likelihood_c))
        weights = self._engine.weights
        self._shown = (self._state, weights)
        est = estimate_parts(self._state, weights, self.config, frame.stamp_s)
        idx = self._engine.resample_indices(self._rng)
        if idx is not None:
            self._state = self._state.take(idx)
        self._last = est
        return est


def warmup(threads: int = 1) -> None:
    """Compile the numba kernels the filter uses (the parallel ones when ``threads`` > 1)."""
    from chair_perception.core import boxes, classifier, features

    boxes.warmup()
    features.warmup(threads)
    classifier.warmup(threads)
    for r in (2, 3):
        _match_by_permutation(np.zeros((1, r, 7)), np.zeros((r, 7)), 0.25, _permutations(r))
    _near_any(np.zeros((1, 1, 7)), np.ones(1, dtype=np.int64), np.zeros((1, 3)), 0.1, 0.1)
    cfg = PartFilterConfig(num_particles=4, max_parts=2)
    proposal = BirthProposal(np.tile(np.r_[0.0, 0.0, 0.3, cfg.typical_size_m(), 0.0], (2, 1)),
                             np.array([0.5, 0.5]))
    state = predict_parts(ParticleState.empty(4, 2), cfg.transition(), proposal, cfg,
                          np.random.default_rng(0))
    predict_parts(state, cfg.transition(), None, cfg, np.random.default_rng(0))
    columns = VoxelColumns.of(np.array([[0, 0, 0], [0, 1, 2], [3, 0, 1]], dtype=np.int32))
    _centre_on_voxels(np.zeros((1, 7)), np.zeros((3, 3)), 0.2, 0.035, 2, np.zeros(1),
                      np.zeros(1), *columns.grid(np.array([0.015, 0.015, 0.07])))
