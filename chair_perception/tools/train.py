"""``chair-perception train``: labelled boxes from simulated runs, one classifier a part type.

Data (all from the simulator, in process; labels from its ground truth):

- training runs: every scene, seeds 0…S−1, chairs of the TRAIN designs; evaluation runs:
  every scene, seeds from 10000 on (never used in training), chairs of the HELD-OUT designs.
- each run is cut into short windows of K consecutive frames (K = the preprocessor's
  ``accumulate_clouds``); each window goes through :class:`Preprocessor` with the TRUE robot
  pose (so voxels and labels share the world frame) and gives one voxel frame.
- boxes per frame and part type: positives = the visible true parts of chairs, jittered in
  position, size and yaw; negatives = the same parts shifted beside themselves (near misses),
  boxes drawn exactly as the filter's births draw them (``birth_proposal``), boxes at random
  occupied voxels at any height, and boxes in empty space. Every box is labelled by the same
  rule: positive within the type's gate of a true part, negative when far from every part of
  the type, ignored in between. Parts of the same type on other furniture (table legs for the
  leg classifier) are ignored, not negatives: they are the same primitive, and the structure
  verifier, not the part classifier, tells a table from a chair (DESIGN §5); everything else
  on tables, stools and shelves is a negative.
- balanced as the paper did (negatives subsampled to the number of positives); the training
  runs are split by run into a fit part and a calibration part (Platt sigmoid on the decision
  values). The fit part trains, per ``--model``: ``linear`` the paper's linear SVM
  (StandardScaler + LinearSVC), ``boosted`` gradient-boosted regression trees
  (``--trees`` trees of depth ``--tree-depth``, scikit-learn's histogram boosting), exported
  as node tables (:class:`~chair_perception.core.classifier.TreeEnsemble`).

Hard-negative mining (``--mine-rounds``, default 1): the filters, with the models just
trained, run over consecutive frames of further TRAIN-design runs (seeds apart from the
training runs); every part they publish that matches no true part of the type (not even one
of other furniture) is a hard negative, added with two slightly moved copies to the fit and
the calibration data (run by run), and the models are trained again. The random negatives
above are mostly easy; these are the boxes the filter actually holds on to.

Feature layouts are per part type (:data:`FEATURE_SPECS`); each model file stores its own.

Outputs in ``--out``: ``<type>.json`` (the model as numbers), ``<type>_roc.png`` (ROC on the
held-out designs) and ``training_metrics.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from chair_perception.core.boxes import make_boxes, points_in_box
from chair_perception.core.camera import CameraModel
from chair_perception.core.classifier import PartClassifier, TreeEnsemble, fit_platt
from chair_perception.core.config import from_mapping
from chair_perception.core.features import FeatureSpec, VoxelIndex, box_features, feature_names
from chair_perception.core.particle_filter import PartFilterConfig, birth_proposal
from chair_perception.core.preprocess import PreprocessorConfig
from chair_perception.core.voxels import VoxelFrame

PART_TYPES = ("leg", "seat", "back")

#: Feature layout of each part type. Seats are large boxes (up to 60 × 60 cm, ~1600 voxel
#: columns): they are read on a 3 cm grid in their own frame (``sample_step_m``, four times
#: fewer columns; a plate's shares change little at that spacing). Legs and backs are thin
#: and read exactly.
FEATURE_SPECS: dict[str, FeatureSpec] = {
    "leg": FeatureSpec(),
    "seat": FeatureSpec(shell_margin_m=0.12, sample_step_m=0.03),
    "back": FeatureSpec(),
}


def feature_spec_for(part_type: str) -> FeatureSpec:
    """The feature layout a new model of ``part_type`` is trained with."""
    return FEATURE_SPECS.get(part_type, FeatureSpec())


@dataclass(frozen=True)
class LabelRule:
    """Gates of one part type (metres / radians): positive inside, negative outside."""

    pos_xy_m: float
    pos_z_m: float
    neg_xy_m: float
    neg_z_m: float
    jitter_m: tuple[float, float, float]
    size_log_std: float
    yaw_std_rad: float
    yaw_gate_rad: float | None  # positives must be this close in yaw; None: any
    yaw_period_rad: float = math.pi  # yaw compared modulo this (π/2: near-square plates)
    yaw_neg_rad: float | None = None  # a box turned this far off a part is a negative
    near_misses: int = 4  # boxes per part moved just past the negative gate


#: Seats and backs must be localised to ~10 cm and ~20° (what the structure verifier and
#: ``evaluate-parts`` ask of them): boxes 12 cm (seat) / 10 cm (back) off a part, or turned
#: 0.5 rad off it, are negatives, not ignored, so the classifier learns where the part is and
#: how it is turned, not only that a plate is near. A seat's yaw is compared modulo a quarter
#: turn (seat plates are close to square), a back's by the direction of its longer side.
#: A part is often seen in part (the front half of a seat, one side of a back), so the voxels
#: of a true box lie off its centre; with few boxes moved just past the gate as negatives a
#: linear model learns "off-centre voxels mean a part" and pulls the filter's boxes off the
#: part. Seats and backs therefore get many near misses (``near_misses`` a part and frame).
RULES: dict[str, LabelRule] = {
    "leg": LabelRule(0.02, 0.10, 0.05, 0.30, (0.008, 0.008, 0.04), 0.15, 0.0, None),
    "seat": LabelRule(0.05, 0.05, 0.12, 0.10, (0.02, 0.02, 0.015), 0.1, 0.12, 0.3,
                      0.5 * math.pi, 0.5, near_misses=16),
    "back": LabelRule(0.05, 0.10, 0.10, 0.25, (0.02, 0.015, 0.04), 0.12, 0.1, 0.3,
                      math.pi, 0.5),
}


def _config_dir() -> Path:
    return Path(__file__).resolve().parents[2] / "config"


def load_filter_config(part_type: str, config_dir: Path) -> PartFilterConfig:
    """The part filter's configuration from ``config/part_<type>.yaml`` (defaults if absent)."""
    import yaml

    path = config_dir / f"part_{part_type}.yaml"
    if not path.exists():
        return PartFilterConfig(part_type=part_type)
    doc = yaml.safe_load(path.read_text()) or {}
    block: dict[str, Any] = {}
    for value in doc.values():
        if isinstance(value, dict) and "ros__parameters" in value:
            block = dict(value["ros__parameters"])
    return from_mapping(PartFilterConfig, block, strict=False)


# --------------------------------------------------------------------------- labelling


def _yaw_diff(a: NDArray[np.float64], b: NDArray[np.float64],
              period: float = math.pi) -> NDArray[np.float64]:
    """|a − b| modulo ``period`` (boxes are symmetric under a half turn), in [0, period/2]."""
    d = np.abs((a - b + 0.5 * period) % period - 0.5 * period)
    return np.asarray(d)


def _long_side_yaw(boxes: NDArray[np.float64]) -> NDArray[np.float64]:
    """(B,) direction of each box's longer horizontal side (a box (sx, sy, θ) is the box
    (sy, sx, θ + π/2))."""
    return np.asarray(boxes[:, 6] + np.where(boxes[:, 4] > boxes[:, 3], 0.5 * math.pi, 0.0))


def label_boxes(boxes: NDArray[np.float64], positives: NDArray[np.float64],
                ignored: NDArray[np.float64], rule: LabelRule) -> NDArray[np.int64]:
    """1 (positive), 0 (negative) or −1 (ignored) for boxes (B, 7) against true parts."""
    out = np.zeros(len(boxes), dtype=np.int64)
    if len(boxes) == 0:
        return out
    for parts, can_be_positive in ((positives, True), (ignored, False)):
        if len(parts) == 0:
            continue
        dxy = np.hypot(boxes[:, None, 0] - parts[None, :, 0],
                       boxes[:, None, 1] - parts[None, :, 1])
        dz = np.abs(boxes[:, None, 2] - parts[None, :, 2])
        near = ~((dxy >= rule.neg_xy_m) | (dz >= rule.neg_z_m))
        dyaw = None
        if rule.yaw_gate_rad is not None or rule.yaw_neg_rad is not None:
            dyaw = _yaw_diff(_long_side_yaw(boxes)[:, None], _long_side_yaw(parts)[None, :],
                             rule.yaw_period_rad)
        if can_be_positive and rule.yaw_neg_rad is not None and dyaw is not None:
            near &= dyaw < rule.yaw_neg_rad  # turned well off the part: a negative
        out[near.any(axis=1)] = -1
        if can_be_positive:
            pos = (dxy <= rule.pos_xy_m) & (dz <= rule.pos_z_m)
            if rule.yaw_gate_rad is not None and dyaw is not None:
                pos &= dyaw <= rule.yaw_gate_rad
            out[pos.any(axis=1)] = 1
    return out


def true_part_boxes(objects: Any, part_type: str) -> tuple[NDArray[np.float64],
                                                           NDArray[np.float64]]:
    """(chair parts of the type (P, 7), same-type parts of other furniture (Q, 7)), world."""
    chair: list[NDArray[np.float64]] = []
    other: list[NDArray[np.float64]] = []
    for obj in objects:
        for p in obj.parts:
            if p.part_type != part_type:
                continue
            row = np.concatenate([p.center_m, p.size_m, [p.yaw_rad]])
            (chair if obj.kind == "chair" else other).append(row)
    return (np.asarray(chair, dtype=np.float64).reshape(-1, 7),
            np.asarray(other, dtype=np.float64).reshape(-1, 7))


def as_filter_box(parts: NDArray[np.float64], cfg: PartFilterConfig) -> NDArray[np.float64]:
    """True parts expressed as the filter can hold them (extents, height band, yaw rule)."""
    b = parts.copy()
    if cfg.has_yaw:
        # The longer horizontal side along the box's own x (backs: width x, depth y), chosen
        # on the true extents: a tilted back 17 cm deep and 41 cm wide is a 41 cm box
        # clipped to the bounds' depth, not a 17 cm one across it.
        swap = parts[:, 4] > parts[:, 3]
        b[swap, 3], b[swap, 4] = parts[swap, 4], parts[swap, 3]
        b[swap, 6] += 0.5 * math.pi
        b[:, 6] = (b[:, 6] + 0.5 * math.pi) % math.pi - 0.5 * math.pi
    else:
        b[:, 6] = 0.0
    b[:, 3:6] = np.clip(b[:, 3:6], cfg.size_min_m, cfg.size_max_m)
    b[:, 2] = np.clip(b[:, 2], cfg.height_min_m, cfg.height_max_m)
    return b


def _jitter(parts: NDArray[np.float64], n: int, rule: LabelRule, cfg: PartFilterConfig,
            rng: np.random.Generator, shift_xy: tuple[float, float] | None = None
            ) -> NDArray[np.float64]:
    if len(parts) == 0:
        return np.zeros((0, 7))
    b = np.repeat(parts, n, axis=0)
    k = len(b)
    b[:, 0:3] += rng.standard_normal((k, 3)) * np.asarray(rule.jitter_m)
    b[:, 3:6] *= np.exp(rule.size_log_std * rng.standard_normal((k, 3)))
    if cfg.has_yaw:
        b[:, 6] += rule.yaw_std_rad * rng.standard_normal(k)
    if shift_xy is not None:
        r = rng.uniform(shift_xy[0], shift_xy[1], k)
        a = rng.uniform(-math.pi, math.pi, k)
        b[:, 0] += r * np.cos(a)
        b[:, 1] += r * np.sin(a)
    b[:, 3:6] = np.clip(b[:, 3:6], cfg.size_min_m, cfg.size_max_m)
    b[:, 2] = np.clip(b[:, 2], cfg.height_min_m, cfg.height_max_m)
    if not cfg.has_yaw:
        b[:, 6] = 0.0
    return b


class _ConstantScore:
    """Scorer for drawing birth candidates without a model: every box equally likely."""

    def __call__(self, index: VoxelIndex, boxes: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.full(len(boxes), 0.5)


def frame_samples(frame: VoxelFrame, objects: Any, cfg: PartFilterConfig, spec: FeatureSpec,
                  rng: np.random.Generator, *, n_jitter: int = 8, n_near: int | None = None,
                  n_proposal: int = 48, n_random: int = 24, n_empty: int = 6,
                  min_part_voxels: int = 3, camera_xy: NDArray[np.float64] | None = None,
                  far: FarPositives | None = None,
                  ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Features (B, F) and labels (B,) in {0, 1} of labelled boxes of one frame. With
    ``camera_xy`` (the camera's horizontal position, the frame's coordinates) and ``far``, a
    seen part farther than ``far.range_m`` gives ``far.factor`` times ``n_jitter`` positive
    boxes."""
    rule = RULES.get(cfg.part_type, RULES["leg"])
    if n_near is None:
        n_near = rule.near_misses
    chair, other = true_part_boxes(objects, cfg.part_type)
    centers = frame.centers_m
    visible = np.array([points_in_box(centers, p).sum() >= min_part_voxels for p in chair],
                       dtype=bool) if len(chair) else np.zeros(0, dtype=bool)
    pos_parts = as_filter_box(chair, cfg)
    ign_parts = as_filter_box(other, cfg) if len(other) else other
    seen = pos_parts[visible]
    positives = _jitter(seen, n_jitter, rule, cfg, rng)
    if far is not None and far.factor > 1 and camera_xy is not None and len(seen):
        distant = seen[np.hypot(*(seen[:, 0:2] - np.asarray(camera_xy)[None, 0:2]).T)
                       > far.range_m]
        positives = np.concatenate(
            [positives, _jitter(distant, (far.factor - 1) * n_jitter, rule, cfg, rng)])
    boxes = [positives,
             _jitter(seen, n_near, rule, cfg, rng,
                     shift_xy=(rule.neg_xy_m, 2.5 * rule.neg_xy_m))]
    if cfg.has_yaw and rule.yaw_neg_rad is not None and len(seen):
        turned = _jitter(seen, n_near, rule, cfg, rng)
        turned[:, 6] += rng.uniform(rule.yaw_neg_rad, rule.yaw_period_rad - rule.yaw_neg_rad,
                                    len(turned))
        boxes.append(turned)
    index = VoxelIndex.from_frame(frame, spec)
    if len(frame):
        pcfg = dataclasses.replace(cfg, birth_candidates=n_proposal)
        prop = birth_proposal(frame, index, _ConstantScore(), pcfg, rng)
        if prop is not None:
            boxes.append(prop.boxes)
        pick = rng.integers(0, len(frame), n_random)
        typical = cfg.typical_size_m()
        size = np.clip(typical * np.exp(0.2 * rng.standard_normal((n_random, 3))),
                       cfg.size_min_m, cfg.size_max_m)
        c = centers[pick].copy()
        c[:, 2] = np.clip(c[:, 2], cfg.height_min_m, cfg.height_max_m)
        yaw = rng.uniform(-0.5 * math.pi, 0.5 * math.pi, n_random) if cfg.has_yaw else \
            np.zeros(n_random)
        boxes.append(make_boxes(c, size, yaw))
        lo, hi = centers.min(axis=0), centers.max(axis=0)
        e = rng.uniform(lo, hi, (n_empty, 3))
        e[:, 2] = rng.uniform(cfg.height_min_m, cfg.height_max_m, n_empty)
        boxes.append(make_boxes(e, np.tile(typical, (n_empty, 1)), np.zeros(n_empty)))
    all_boxes = np.concatenate(boxes) if boxes else np.zeros((0, 7))
    # Parts that are not seen carry no evidence: boxes at them are ignored, not labelled.
    hidden = pos_parts[~visible]
    ignored = np.concatenate([ign_parts, hidden]) if len(hidden) else ign_parts
    labels = label_boxes(all_boxes, seen, ignored, rule)
    keep = labels >= 0
    feats = box_features(index, all_boxes[keep], spec)
    return feats, labels[keep]


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class FarPositives:
    """More positive boxes at far parts (``train --far-positives``): a seen part farther than
    ``range_m`` from the camera gives ``factor`` times the positives of a near one."""

    factor: int = 1
    range_m: float = 3.0


@dataclass(frozen=True)
class RunSpec:
    scene: str
    seed: int
    designs: str
    #: Camera mount of the run (simulator and preprocessor); None: the papers' default.
    mount_xyz: tuple[float, ...] | None = None
    mount_rpy: tuple[float, ...] | None = None
    #: The camera's range noise as a multiple of the ToF model's, and whether the run's
    #: camera is ideal (no ToF artefacts, see ``CameraModel.with_noise``).
    noise_scale: float = 1.0
    ideal: bool = False

    def camera(self) -> CameraModel:
        """The simulator's camera of the run."""
        return CameraModel().with_noise(self.noise_scale, self.ideal)

    def mount(self) -> dict[str, tuple[float, ...]]:
        """The mount as SimConfig / PreprocessorConfig keyword arguments."""
        out: dict[str, tuple[float, ...]] = {}
        if self.mount_xyz is not None:
            out["camera_mount_xyz"] = self.mount_xyz
        if self.mount_rpy is not None:
            out["camera_mount_rpy"] = self.mount_rpy
        return out


def with_mounts(runs: list[RunSpec], mount_range: Sequence[float] | None) -> list[RunSpec]:
    """``runs`` with camera mounts drawn per run (from its seed) out of ``mount_range`` =
    (height low, height high in m, pitch low, pitch high in degrees down); None: unchanged."""
    if mount_range is None:
        return runs
    h_lo, h_hi, p_lo, p_hi = (float(v) for v in mount_range)
    if not (0.1 <= h_lo <= h_hi <= 3.0 and -30.0 <= p_lo <= p_hi <= 80.0):
        raise ValueError(f"--mount-range {list(mount_range)}: heights 0.1-3 m and pitches "
                         "-30-80 deg, low <= high")
    out = []
    for run in runs:
        rng = np.random.default_rng([run.seed, 11])
        h = round(float(rng.uniform(h_lo, h_hi)), 3)
        pitch = round(math.radians(float(rng.uniform(p_lo, p_hi))), 4)
        out.append(dataclasses.replace(run, mount_xyz=(0.0, 0.0, h), mount_rpy=(0.0, pitch, 0.0)))
    return out


def with_noise(runs: list[RunSpec], noise_range: Sequence[float] | None,
               ideal_share: float = 0.0) -> list[RunSpec]:
    """``runs`` with the camera's range noise drawn per run (from its seed) uniformly out of
    ``noise_range`` = (low, high multiple of the ToF model's), and an ideal camera for a
    share ``ideal_share`` of them; None: unchanged."""
    if noise_range is None:
        return runs
    lo, hi = (float(v) for v in noise_range)
    if not (0.0 <= lo <= hi <= 10.0) or not 0.0 <= ideal_share <= 1.0:
        raise ValueError(f"--noise-range {list(noise_range)}: 0-10, low <= high; "
                         f"--ideal-share {ideal_share}: 0-1")
    out = []
    for run in runs:
        rng = np.random.default_rng([run.seed, 13])
        scale = round(float(rng.uniform(lo, hi)), 3)
        ideal = bool(rng.random() < ideal_share)
        out.append(dataclasses.replace(run, noise_scale=scale, ideal=ideal))
    return out


def plan_runs(quick: bool) -> tuple[list[RunSpec], list[RunSpec]]:
    """Training runs (TRAIN designs) and evaluation runs (HELD-OUT designs, unseen seeds)."""
    from chair_perception.core.scenes import SCENE_NAMES

    n_train = 2 if quick else 6
    n_eval = 1 if quick else 2
    train = [RunSpec(s, 100 * i + j, "train") for i in range(n_train)
             for j, s in enumerate(SCENE_NAMES)]
    evaluation = [RunSpec(s, 10000 + 100 * i + j, "heldout") for i in range(n_eval)
                  for j, s in enumerate(SCENE_NAMES)]
    return train, evaluation


def run_preprocessor(run: RunSpec, preprocessor: PreprocessorConfig | None
                     ) -> PreprocessorConfig:
    """The preprocessor of a run: ``preprocessor`` (default: the defaults) at the run's
    camera mount."""
    base = preprocessor if preprocessor is not None else PreprocessorConfig()
    return dataclasses.replace(base, **run.mount())


def run_frames(run: RunSpec, windows: int, duration_s: float,
               preprocessor: PreprocessorConfig | None = None
               ) -> list[tuple[VoxelFrame, Any, NDArray[np.float64]]]:
    """Voxel frames (world frame, true poses) of ``windows`` windows spread over one run,
    each with the run's objects and the robot's horizontal position at its last cloud."""
    from chair_perception.core.preprocess import Preprocessor
    from chair_perception.core.simulation import SimConfig, Simulator

    sim = Simulator.from_seed(run.scene, run.seed, designs=run.designs, camera=run.camera(),
                              config=SimConfig(duration_s=duration_s, **run.mount()))
    pcfg = run_preprocessor(run, preprocessor)
    k = pcfg.accumulate_clouds
    n = sim.frame_count
    starts = np.linspace(0, max(n - k, 0), windows).astype(int)
    pre = Preprocessor(pcfg)
    out = []
    for s in starts:
        pre.reset()
        frame = None
        for j in range(s, min(s + k, n)):
            f = sim.frame(int(j))
            frame = pre.process(f.points_optical, f.true_T_world_base, f.stamp_s)
        if frame is not None and len(frame):
            xy = np.asarray(f.true_T_world_base, dtype=np.float64)[0:2, 3].copy()
            out.append((frame, sim.objects, xy))
    return out


def collect(runs: list[RunSpec], cfgs: dict[str, PartFilterConfig],
            specs: dict[str, FeatureSpec], windows: int, duration_s: float, seed: int, log: Any,
            preprocessor: PreprocessorConfig | None = None, far: FarPositives | None = None,
            ) -> dict[str, list[tuple[NDArray[np.float64], NDArray[np.int64]]]]:
    """Per part type, per run: (features, labels); voxels made by ``preprocessor`` (default:
    the defaults) at each run's mount; ``far``: more positives at far parts
    (:func:`frame_samples`)."""
    data: dict[str, list[tuple[NDArray[np.float64], NDArray[np.int64]]]] = {t: [] for t in cfgs}
    for r, run in enumerate(runs):
        t0 = time.perf_counter()
        frames = run_frames(run, windows, duration_s, preprocessor)
        rng = np.random.default_rng([seed, run.seed])
        for t, cfg in cfgs.items():
            xs, ys = [], []
            for frame, objects, xy in frames:
                x, y = frame_samples(frame, objects, cfg, specs[t], rng, camera_xy=xy, far=far)
                xs.append(x)
                ys.append(y)
            nf = len(feature_names(specs[t]))
            data[t].append((np.concatenate(xs) if xs else np.zeros((0, nf)),
                            np.concatenate(ys) if ys else np.zeros(0, np.int64)))
        log(f"  run {r + 1}/{len(runs)} {run.scene} seed {run.seed} ({run.designs}): "
            f"{len(frames)} frames, {time.perf_counter() - t0:.1f} s")
    return data


def mining_runs(quick: bool) -> list[RunSpec]:
    """Runs for hard-negative mining: TRAIN designs, seeds apart from the training runs."""
    from chair_perception.core.scenes import SCENE_NAMES

    n = 1 if quick else 2
    return [RunSpec(s, 700 + 100 * i + j, "train") for i in range(n)
            for j, s in enumerate(SCENE_NAMES)]


def mine_hard_negatives(runs: list[RunSpec], cfgs: dict[str, PartFilterConfig],
                        models: dict[str, PartClassifier], frames: int, seed: int, log: Any,
                        n_jitter: int = 2, preprocessor: PreprocessorConfig | None = None,
                        ) -> dict[str, list[NDArray[np.float64]]]:
    """Features of the boxes the filters hold that match no true part (hard negatives).

    Each run is simulated frame by frame (consecutive clouds through the preprocessor at the
    true pose, so voxels and ground truth share the world frame); each part type's filter,
    with the current model, steps over the frames; every published estimate (existence
    > 0.5) that the labelling rule calls negative (off every part of the type by more than
    the negative gates, in place or in yaw; same-type parts of other furniture are never
    negatives) gives its features and those of ``n_jitter`` slightly moved
    copies. Returns, per part type, one (B, F) array a run.
    """
    from chair_perception.core.preprocess import Preprocessor
    from chair_perception.core.simulation import SimConfig, Simulator
    from chair_perception.core.tiled_filter import make_part_filter

    out: dict[str, list[NDArray[np.float64]]] = {t: [] for t in cfgs}
    for r, run in enumerate(runs):
        t0 = time.perf_counter()
        sim = Simulator.from_seed(run.scene, run.seed, designs=run.designs,
                                  camera=run.camera(),
                                  config=SimConfig(duration_s=frames / 15.0 + 1.0,
                                                   **run.mount()))
        pre = Preprocessor(run_preprocessor(run, preprocessor))
        rng = np.random.default_rng([seed, run.seed, 3])
        filters = {t: make_part_filter(cfg, models[t], np.random.default_rng([seed, run.seed, i]))
                   for i, (t, cfg) in enumerate(cfgs.items())}
        feats: dict[str, list[NDArray[np.float64]]] = {t: [] for t in cfgs}
        for k in range(min(frames, sim.frame_count)):
            f = sim.frame(k)
            frame = pre.process(f.points_optical, f.true_T_world_base, f.stamp_s)
            if k < pre.config.accumulate_clouds - 1 or not len(frame):
                continue
            received = frame.to_float32_roundtrip()
            for t, pf in filters.items():
                est = pf.step(received)
                if len(est) == 0 or k % 2:
                    continue
                cfg = cfgs[t]
                rule = RULES.get(t, RULES["leg"])
                chair, other = true_part_boxes(sim.objects, t)
                chair_b = as_filter_box(chair, cfg)
                other_b = as_filter_box(other, cfg) if len(other) else other
                boxes = make_boxes(est.centers_m, est.sizes_m, est.yaws_rad)
                wrong = boxes[label_boxes(boxes, chair_b, other_b, rule) == 0]
                if len(wrong) == 0:
                    continue
                moved = _jitter(wrong, n_jitter, rule, cfg, rng)
                cand = np.concatenate([wrong, moved])
                cand = cand[label_boxes(cand, chair_b, other_b, rule) == 0]
                spec = models[t].feature_spec
                feats[t].append(box_features(VoxelIndex.from_frame(received, spec), cand,
                                             spec))
        for t in cfgs:
            nf = len(models[t].feature_names)
            out[t].append(np.concatenate(feats[t]) if feats[t] else np.zeros((0, nf)))
        log(f"  mining run {r + 1}/{len(runs)} {run.scene} seed {run.seed}: " + ", ".join(
            f"{t} {len(out[t][-1])}" for t in cfgs) + f" hard negatives, "
            f"{time.perf_counter() - t0:.1f} s")
    return out


def balance(x: NDArray[np.float64], y: NDArray[np.int64], rng: np.random.Generator
            ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Equal numbers of positives and negatives (the larger class subsampled)."""
    pos, neg = np.flatnonzero(y == 1), np.flatnonzero(y == 0)
    n = min(len(pos), len(neg))
    idx = np.concatenate([rng.choice(pos, n, replace=False), rng.choice(neg, n, replace=False)])
    idx.sort()
    return x[idx], y[idx]


# --------------------------------------------------------------------------- training


def _versions() -> dict[str, str]:
    import numba
    import scipy
    import sklearn

    return {"python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "scikit-learn": sklearn.__version__,
            "numba": numba.__version__}


def training_filter_config(cfg: PartFilterConfig) -> PartFilterConfig:
    """The filter configuration that draws the training boxes and runs the mining: births
    at the drawn voxel, as the paper's (birth centering is a run-time choice of the filter;
    classifiers trained on centred births held more false backs: chair precision 0.88
    against 0.995 on the training-design recordings, centring on at run time in both)."""
    return dataclasses.replace(cfg, birth_centering_iterations=0, birth_yaw_from_voxels=False)


def training_preprocessor_config(cfg: PreprocessorConfig) -> PreprocessorConfig:
    """The preprocessor that makes the training and mining voxels: every point counts 1, as
    the paper's (the range-weighted support is a run-time choice: models trained on voxels
    weighted from 3.2 m grew stricter at range, chair recall 0.37 against 0.59 on the
    training-design recordings, two seed sets, weighting on at run time in both)."""
    return dataclasses.replace(cfg, support_reference_range_m=0.0)


@dataclass(frozen=True)
class ModelChoice:
    """What ``train_type`` fits: ``kind`` "boosted" (``trees`` regression trees of depth
    ``tree_depth``, shrinkage ``learning_rate``) or "linear" (LinearSVC of C ``svm_c``)."""

    kind: str = "boosted"
    svm_c: float = 0.1
    trees: int = 100
    tree_depth: int = 3
    learning_rate: float = 0.2

    def __post_init__(self) -> None:
        if self.kind not in ("linear", "boosted"):
            raise ValueError(f"model kind must be 'linear' or 'boosted', got {self.kind!r}")
        if self.svm_c <= 0 or self.trees < 1 or self.tree_depth < 1 \
                or not 0 < self.learning_rate <= 1:
            raise ValueError(f"bad model settings {self}")


#: ``--trees`` by default: the model choice's.
DEFAULT_TREES = str(ModelChoice.trees)


def tree_ensemble(boosting: Any, n_features: int) -> tuple[TreeEnsemble, float]:
    """The trees of a fitted binary ``HistGradientBoostingClassifier`` as node tables, and
    its starting value (decision = start + sum of the trees' leaves, as scikit-learn's
    ``decision_function``). It reads the fitted trees through scikit-learn's private
    ``_predictors`` and ``_baseline_prediction`` (the version is pinned; the classifier tests
    compare the export with ``decision_function``)."""
    roots, feature, threshold, left, right, value = [], [], [], [], [], []
    offset = 0
    for (predictor,) in boosting._predictors:
        nodes = predictor.nodes
        leaf = nodes["is_leaf"].astype(bool)
        roots.append(offset)
        feature.append(np.where(leaf, 0, nodes["feature_idx"]))
        threshold.append(np.where(leaf, 0.0, nodes["num_threshold"]))
        left.append(np.where(leaf, -1, nodes["left"].astype(np.int64) + offset))
        right.append(np.where(leaf, -1, nodes["right"].astype(np.int64) + offset))
        value.append(nodes["value"].astype(np.float64))
        offset += len(nodes)
    cat = np.concatenate
    ensemble = TreeEnsemble(
        roots=np.asarray(roots, np.int64), feature=cat(feature).astype(np.int64),
        threshold=cat(threshold).astype(np.float64), left=cat(left), right=cat(right),
        value=cat(value), n_features=n_features)
    start = float(np.asarray(boosting._baseline_prediction).reshape(-1)[0])
    return ensemble, start


def _fit_decision(choice: ModelChoice, x: NDArray[np.float64], y: NDArray[np.int64],
                  seed: int) -> dict[str, Any]:
    """Fit the choice's model; the PartClassifier fields of its decision function."""
    nf = x.shape[1]
    if choice.kind == "boosted":
        from sklearn.ensemble import HistGradientBoostingClassifier

        boosting = HistGradientBoostingClassifier(
            max_iter=choice.trees, max_depth=choice.tree_depth,
            learning_rate=choice.learning_rate, l2_regularization=1.0, early_stopping=False,
            random_state=seed)
        boosting.fit(x, y)
        trees, start = tree_ensemble(boosting, nf)
        return {"mean": np.zeros(nf), "scale": np.ones(nf), "weights": np.zeros(nf),
                "bias": start, "trees": trees}
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import LinearSVC

    pipe = Pipeline([("scaler", StandardScaler()),
                     ("svm", LinearSVC(C=choice.svm_c, max_iter=20000, random_state=seed))])
    pipe.fit(x, y)
    scaler, svm = pipe.named_steps["scaler"], pipe.named_steps["svm"]
    return {"mean": scaler.mean_, "scale": np.where(scaler.scale_ > 0, scaler.scale_, 1.0),
            "weights": svm.coef_[0], "bias": float(svm.intercept_[0])}


def train_type(part_type: str, cfg: PartFilterConfig, spec: FeatureSpec,
               train: list[tuple[NDArray[np.float64], NDArray[np.int64]]],
               evaluation: list[tuple[NDArray[np.float64], NDArray[np.int64]]],
               out_dir: Path, seed: int, choice: ModelChoice,
               hard_negatives: list[NDArray[np.float64]] | None = None,
               save: bool = True) -> tuple[PartClassifier, dict[str, Any]]:
    from sklearn.metrics import roc_auc_score, roc_curve

    rng = np.random.default_rng([seed, 7])
    # Split the training runs: two in three fit the model, the rest calibrate it.
    fit_runs = [d for i, d in enumerate(train) if i % 3 != 2]
    cal_runs = [d for i, d in enumerate(train) if i % 3 == 2]
    nf = len(feature_names(spec))

    def cat(runs: list[tuple[NDArray[np.float64], NDArray[np.int64]]]
            ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        if not runs:
            return np.zeros((0, nf)), np.zeros(0, np.int64)
        return np.concatenate([r[0] for r in runs]), np.concatenate([r[1] for r in runs])

    x_fit, y_fit = balance(*cat(fit_runs), rng)
    x_cal, y_cal = balance(*cat(cal_runs), rng)
    n_hard = 0
    if hard_negatives:
        # Hard negatives (false parts the filter held) join the fit and the calibration
        # split, run by run, on top of the balanced sets: the sigmoid is then fitted on the
        # negatives the filter really meets (DESIGN §5), not only on random boxes.
        hard_fit = [h for i, h in enumerate(hard_negatives) if i % 3 != 2 and len(h)]
        hard_cal = [h for i, h in enumerate(hard_negatives) if i % 3 == 2 and len(h)]
        for hard, which in ((hard_fit, "fit"), (hard_cal, "cal")):
            if not hard:
                continue
            xh = np.concatenate(hard)
            n_hard += len(xh)
            if which == "fit":
                x_fit = np.concatenate([x_fit, xh])
                y_fit = np.concatenate([y_fit, np.zeros(len(xh), np.int64)])
            else:
                x_cal = np.concatenate([x_cal, xh])
                y_cal = np.concatenate([y_cal, np.zeros(len(xh), np.int64)])
    x_ev, y_ev = balance(*cat(evaluation), rng)
    if min(y_fit.sum(), (1 - y_fit).sum(), y_cal.sum(), y_ev.sum()) < 5:
        raise RuntimeError(f"too few labelled boxes for '{part_type}'")
    decision = _fit_decision(choice, x_fit, y_fit, seed)
    model = PartClassifier(
        part_type=part_type, feature_names=feature_names(spec), feature_spec=spec,
        platt_a=-1.0, platt_b=0.0, **decision)
    a, b = fit_platt(model.decision_function(x_cal), y_cal)
    model = dataclasses.replace(
        model, platt_a=a, platt_b=b,
        box_prior={"size_min_m": list(cfg.size_min_m), "size_max_m": list(cfg.size_max_m),
                   "height_min_m": cfg.height_min_m, "height_max_m": cfg.height_max_m,
                   "has_yaw": cfg.has_yaw},
        versions=_versions(),
    )
    p_ev = model.predict_proba(x_ev)
    auc = float(roc_auc_score(y_ev, p_ev))
    p_fit = model.predict_proba(x_fit)
    auc_fit = float(roc_auc_score(y_fit, p_fit))
    fpr, tpr, _ = roc_curve(y_ev, p_ev)
    pred = p_ev > 0.5
    metrics = {
        "auc_heldout": auc,
        "auc_train": auc_fit,
        "n_fit": len(y_fit), "n_calibration": len(y_cal), "n_heldout": len(y_ev),
        "accuracy_heldout": float((pred == (y_ev == 1)).mean()),
        "tpr_at_0.5": float(pred[y_ev == 1].mean()),
        "fpr_at_0.5": float(pred[y_ev == 0].mean()),
        "mean_p_negative_heldout": float(p_ev[y_ev == 0].mean()),
        "mean_p_positive_heldout": float(p_ev[y_ev == 1].mean()),
        "model": dataclasses.asdict(choice),
        "n_hard_negatives": n_hard,
    }
    model = dataclasses.replace(model, metrics=metrics)
    if save:
        out_dir.mkdir(parents=True, exist_ok=True)
        model.save(out_dir / f"{part_type}.json")
        _plot_roc(fpr, tpr, auc, part_type, out_dir / f"{part_type}_roc.png")
    return model, metrics


def _plot_roc(fpr: NDArray[np.float64], tpr: NDArray[np.float64], auc: float, part_type: str,
              path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.5), dpi=100)
    ax.plot(fpr, tpr, lw=2, label=f"{part_type}: AUC {auc:.3f}")
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.set_title(f"ROC, held-out chair designs ({part_type})")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# --------------------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=None,
                        help="output directory of the models (default: config/models)")
    parser.add_argument("--data", default=None,
                        help="directory to cache the labelled boxes (features.npz) in")
    parser.add_argument("--quick", action="store_true", help="few runs (a smoke test)")
    parser.add_argument("--types", default=",".join(PART_TYPES),
                        help="comma-separated part types (default: leg,seat,back)")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--model", choices=("linear", "boosted"), default="boosted",
                        help="classifier: the paper's linear SVM or boosted trees "
                             "(default boosted)")
    parser.add_argument("--svm-c", type=float, default=0.1, help="LinearSVC C")
    parser.add_argument("--trees", default=DEFAULT_TREES,
                        help="boosted trees a model: one number for every type, or "
                             f"TYPE=N,... (default {DEFAULT_TREES})")
    parser.add_argument("--tree-depth", type=int, default=3, help="depth of each tree")
    parser.add_argument("--learning-rate", type=float, default=0.2,
                        help="shrinkage of each tree")
    parser.add_argument("--windows", type=int, default=None,
                        help="voxel frames a run (default 12, quick 5)")
    parser.add_argument("--far-positives", type=int, default=1, metavar="N",
                        help="a seen part farther than --far-range from the camera gives N "
                             "times the positive boxes of a near one (default 1: alike)")
    parser.add_argument("--far-range", type=float, default=3.0, metavar="M",
                        help="the range of --far-positives, metres (default 3)")
    parser.add_argument("--mine-rounds", type=int, default=1,
                        help="rounds of hard-negative mining (run the filters on training "
                             "runs, add the false parts they hold as negatives, retrain)")
    parser.add_argument("--mine-frames", type=int, default=60,
                        help="consecutive frames a mining run")
    parser.add_argument("--params", action="append", default=[], metavar="FILE",
                        help="parameter YAML overriding the nodes' files (repeatable, as "
                             "detect takes them): the voxel preprocessor's and the part "
                             "filters' parameters the models are trained with")
    parser.add_argument("--mount-range", type=float, nargs=4, default=None,
                        metavar=("H_LO", "H_HI", "PITCH_LO", "PITCH_HI"),
                        help="training and mining runs with camera mounts drawn per run: "
                             "height H_LO-H_HI m, pitch PITCH_LO-PITCH_HI degrees down "
                             "(default: the papers' 1.1 m, 15 deg; evaluation runs keep it)")
    parser.add_argument("--noise-range", type=float, nargs=2, default=None,
                        metavar=("LO", "HI"),
                        help="training and mining runs with the camera's range noise drawn "
                             "per run, LO-HI times the ToF model's (0: exact ranges; "
                             "default: the model's; evaluation runs keep it)")
    parser.add_argument("--ideal-share", type=float, default=0.0,
                        help="with --noise-range: the share of those runs whose camera has no "
                             "ToF artefacts (mixed pixels, outliers, dropouts, wiggle)")


def parse_trees(text: str, types: tuple[str, ...]) -> dict[str, int]:
    """``--trees``: "N" (every type) or "leg=50,seat=100,..." (types not named keep the
    default of :class:`ModelChoice`)."""
    text = str(text).strip()
    try:
        if "=" not in text:
            return {t: int(text) for t in types}
        out = {t: ModelChoice.trees for t in types}
        for item in text.split(","):
            name, _, value = item.partition("=")
            name = name.strip()
            if name not in types:
                raise ValueError(f"unknown part type {name!r} (types: {', '.join(types)})")
            out[name] = int(value)
        return out
    except ValueError as exc:
        raise ValueError(f"--trees {text!r}: {exc}") from exc


def run(args: argparse.Namespace) -> int:
    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    types = tuple(t.strip() for t in str(args.types).split(",") if t.strip())
    from chair_perception.tools.detect import load_pipeline_config

    config_dir = _config_dir()
    out = Path(args.out) if args.out else config_dir / "models"
    try:
        pipeline = load_pipeline_config(args.params or [], config_dir)
        filters = {f.part_type: f for f in pipeline.part_filters}
        cfgs = {t: training_filter_config(filters[t] if t in filters
                                          else load_filter_config(t, config_dir))
                for t in types}
    except (ValueError, OSError) as exc:  # ConfigError is a ValueError
        print(f"train: {exc}", file=sys.stderr)
        return 2
    preprocessor = training_preprocessor_config(pipeline.preprocessor)
    specs = {t: feature_spec_for(t) for t in types}
    try:
        trees = parse_trees(args.trees, types)
        choices = {t: ModelChoice(args.model, args.svm_c, trees[t], args.tree_depth,
                                  args.learning_rate) for t in types}
    except ValueError as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2
    if args.far_positives < 1 or not (math.isfinite(args.far_range) and args.far_range > 0):
        print(f"train: --far-positives must be >= 1 and --far-range > 0, got "
              f"{args.far_positives} and {args.far_range}", file=sys.stderr)
        return 2
    windows = args.windows or (5 if args.quick else 12)
    duration = 12.0 if args.quick else 20.0
    train_runs, eval_runs = plan_runs(args.quick)
    try:
        train_runs = with_noise(with_mounts(train_runs, args.mount_range), args.noise_range,
                                args.ideal_share)
    except ValueError as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    cache = Path(args.data) / "features.npz" if args.data else None
    if cache is not None and cache.exists():
        log(f"train: labelled boxes from {cache}")
        z = np.load(cache)
        train_data = {t: [(z[f"{t}_train_x_{i}"], z[f"{t}_train_y_{i}"])
                          for i in range(int(z[f"{t}_n_train"]))] for t in types}
        eval_data = {t: [(z[f"{t}_eval_x_{i}"], z[f"{t}_eval_y_{i}"])
                         for i in range(int(z[f"{t}_n_eval"]))] for t in types}
    else:
        log(f"train: {len(train_runs)} training runs (train designs), {len(eval_runs)} "
            "evaluation runs (held-out designs)")
        train_data = collect(train_runs, cfgs, specs, windows, duration, args.seed, log,
                             preprocessor, far=FarPositives(args.far_positives, args.far_range))
        eval_data = collect(eval_runs, cfgs, specs, windows, duration, args.seed + 1, log,
                            preprocessor)
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            arrays: dict[str, Any] = {}
            for t in types:
                arrays[f"{t}_n_train"] = len(train_data[t])
                arrays[f"{t}_n_eval"] = len(eval_data[t])
                for i, (x, y) in enumerate(train_data[t]):
                    arrays[f"{t}_train_x_{i}"], arrays[f"{t}_train_y_{i}"] = x, y
                for i, (x, y) in enumerate(eval_data[t]):
                    arrays[f"{t}_eval_x_{i}"], arrays[f"{t}_eval_y_{i}"] = x, y
            np.savez_compressed(cache, **arrays)
    all_metrics: dict[str, Any] = {
        "train_runs": [r.__dict__ for r in train_runs],
        "eval_runs": [r.__dict__ for r in eval_runs],
        "feature_specs": {t: specs[t].to_mapping() for t in types}, "seed": args.seed,
        "far_positives": args.far_positives, "far_range_m": args.far_range,
        "quick": bool(args.quick),
    }
    models: dict[str, PartClassifier] = {}
    for t in types:
        models[t], m = train_type(t, cfgs[t], specs[t], train_data[t], eval_data[t], out,
                                  args.seed, choices[t], save=args.mine_rounds <= 0)
        log(f"train: {t}: AUC held-out {m['auc_heldout']:.4f} before mining")
        all_metrics[t] = m
    before_mining = {t: all_metrics[t]["auc_heldout"] for t in types}
    mine = with_noise(with_mounts(mining_runs(args.quick), args.mount_range),
                      args.noise_range, args.ideal_share)
    hard: dict[str, list[NDArray[np.float64]]] = {t: [] for t in types}
    for rnd in range(max(0, args.mine_rounds)):
        log(f"train: hard-negative mining round {rnd + 1} on {len(mine)} runs")
        found = mine_hard_negatives(mine, cfgs, models, args.mine_frames,
                                    args.seed + 10 * rnd, log, preprocessor=preprocessor)
        last = rnd == args.mine_rounds - 1
        for t in types:
            if hard[t]:
                hard[t] = [np.concatenate([a, b]) for a, b in zip(hard[t], found[t],
                                                                   strict=True)]
            else:
                hard[t] = found[t]
            models[t], m = train_type(t, cfgs[t], specs[t], train_data[t], eval_data[t], out,
                                      args.seed, choices[t], hard_negatives=hard[t],
                                      save=last)
            m["mining_rounds"] = rnd + 1
            # Mining trades held-out AUC (the boxes of the labelling rules) for what the
            # filters hold; both are kept.
            m["auc_heldout_before_mining"] = before_mining[t]
            all_metrics[t] = m
    all_metrics["mining_runs"] = [r.__dict__ for r in mine] if args.mine_rounds > 0 else []
    for t in types:
        m = all_metrics[t]
        log(f"train: {t}: AUC held-out {m['auc_heldout']:.4f} (train {m['auc_train']:.4f}), "
            f"{m['n_fit']} fit / {m['n_calibration']} calibration / {m['n_heldout']} held-out "
            "boxes")
    all_metrics["elapsed_s"] = time.perf_counter() - t0
    (out / "training_metrics.json").write_text(json.dumps(all_metrics, indent=1) + "\n")
    log(f"train: wrote {out} in {all_metrics['elapsed_s']:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="chair-perception train", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
