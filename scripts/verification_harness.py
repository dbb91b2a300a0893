"""Ground-truth-driven benchmark of the structure verifier (no images, no part filters).

Chairs of a design set and distractors (tables, round and pedestal tables, coffee tables,
stools, shelves) are built with ``core.scenes``; their ground-truth part boxes are turned into
the kind of part estimates a particle filter delivers — position noise of 2–4 cm, size noise,
parts missing (p ≈ 0.3), spurious parts nearby, a back that is only one of its side posts,
two legs merged into one box, a seat box shifted, the box's x/y axes swapped (an equivalent
box), the whole object at a random yaw — and fed to ``StructureVerifier.verify``.

Reported: recall (a verified chair within 0.3 m of a true seat centre), precision, false chairs
per distractor trial (by kind), seat-centre error and yaw error (median, degrees), per design.

    .venv/bin/python scripts/verification_harness.py --designs train --trials 300
    .venv/bin/python scripts/verification_harness.py --designs heldout --trials 300
    .venv/bin/python scripts/verification_harness.py --params my_verifier.yaml

Tune on ``train``, report on ``heldout``. The noise model is deliberately generic (it knows
nothing of the designs); the rules it is used to tune must not rely on it either.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chair_perception.core import scenes
from chair_perception.core.config import from_mapping
from chair_perception.core.ground_truth import ObjectTruth
from chair_perception.core.parts import DEFAULT_PART_MODELS, PartEstimates
from chair_perception.core.pipeline import node_parameters
from chair_perception.core.shape_model import ShapeModel
from chair_perception.core.verification import (
    Chair,
    StructureVerifier,
    VerifierConfig,
    resolve_shape_model_path,
)

PART_TYPES = ("leg", "seat", "back")
DISTRACTORS: dict[str, Callable[[np.random.Generator], scenes.Assembly]] = {
    "table": scenes.table_four_leg,
    "round_table": scenes.table_round_four_leg,
    "pedestal_table": scenes.table_pedestal,
    "coffee_table": scenes.coffee_table,
    "stool": scenes.stool,
    "shelf": scenes.shelf,
}


@dataclass
class NoiseModel:
    """How ground-truth part boxes become part-filter-like estimates."""

    p_missing: float = 0.3
    position_std_m: tuple[float, float] = (0.02, 0.04)
    size_log_std: float = 0.15
    box_yaw_std_rad: float = math.radians(8.0)
    p_axes_swapped: float = 0.3
    p_back_side_post: float = 0.25
    p_legs_merged: float = 0.15
    p_seat_offset: float = 0.4
    seat_offset_m: float = 0.07
    spurious_rate: float = 0.8
    spurious_radius_m: float = 0.8


@dataclass
class Box:
    part_type: str
    center: np.ndarray
    size: np.ndarray
    yaw: float


def _clip_to_type(b: Box, rng: np.random.Generator) -> Box:
    """Boxes as the filter of the type can hold them: extents and centre height inside the
    part type's prior (what the particle filter's bounds impose)."""
    m = DEFAULT_PART_MODELS[b.part_type]
    size, yaw = b.size.copy(), b.yaw
    if m.has_yaw and (size[0] < size[1]) != (m.size_max_m[0] < m.size_max_m[1]):
        # The filter's box of this type keeps its long horizontal side on the axis whose
        # bound is larger (a back: x along the plate, y its thickness).
        size, yaw = size[[1, 0, 2]], yaw + math.pi / 2
    size = np.clip(size, m.size_min_m, m.size_max_m)
    c = b.center.copy()
    c[2] = float(np.clip(c[2], m.height_min_m, m.height_max_m))
    return Box(b.part_type, c, size, float(math.remainder(yaw, 2 * math.pi)))


def _truth_boxes(obj: ObjectTruth, rng: np.random.Generator) -> list[Box]:
    """What the three part filters could find on ``obj`` (before noise)."""
    out: list[Box] = []
    if obj.kind == "chair":
        for p in obj.parts:
            if p.part_type in PART_TYPES:
                out.append(Box(p.part_type, p.center_m.copy(), p.size_m.copy(), p.yaw_rad))
        return out
    if obj.kind == "shelf":
        body = obj.parts[0]
        dep, w, h = body.size_m
        c, s = math.cos(body.yaw_rad), math.sin(body.yaw_rad)
        side = np.array([-s, c, 0.0])
        # Boards in the seat band, side panels as back-like plates, corners as leg-like posts.
        for z in np.arange(0.05, h, rng.uniform(0.3, 0.4)):
            if 0.25 < z < 0.7:
                out.append(Box("seat", np.array([*body.center_m[:2], z]),
                               np.array([dep, w, 0.03]), body.yaw_rad))
        for sgn in (-1.0, 1.0):
            pc = body.center_m + sgn * 0.5 * w * side
            out.append(Box("back", np.array([pc[0], pc[1], 0.5 * h]),
                           np.array([0.03, dep, h]), body.yaw_rad + math.pi / 2))
            fwd = np.array([c, s, 0.0])
            for f in (-1.0, 1.0):
                lc = pc + f * 0.5 * dep * fwd
                out.append(Box("leg", np.array([lc[0], lc[1], 0.25]),
                               np.array([0.03, 0.03, 0.45]), 0.0))
        return out
    for p in obj.parts:
        t = "seat" if p.part_type in ("plate", "seat") else p.part_type
        if t in PART_TYPES:
            out.append(Box(t, p.center_m.copy(), p.size_m.copy(), p.yaw_rad))
    return out


def _degrade(boxes: list[Box], obj: ObjectTruth, noise: NoiseModel,
             rng: np.random.Generator) -> list[Box]:
    out: list[Box] = []
    sigma = rng.uniform(*noise.position_std_m)
    legs = [b for b in boxes if b.part_type == "leg"]
    if len(legs) >= 2 and rng.random() < noise.p_legs_merged:
        a = legs[int(rng.integers(len(legs)))]
        others = [b for b in legs if b is not a]
        bnear = min(others, key=lambda b: float(np.linalg.norm(b.center - a.center)))
        d = np.abs(bnear.center - a.center)
        merged = Box("leg", 0.5 * (a.center + bnear.center),
                     np.array([d[0] + a.size[0], d[1] + a.size[1], a.size[2]]), 0.0)
        boxes = [b for b in boxes if b is not a and b is not bnear] + [merged]
    for b in boxes:
        if rng.random() < noise.p_missing:
            continue
        b = Box(b.part_type, b.center.copy(), b.size.copy(), b.yaw)
        if b.part_type == "back" and obj.kind == "chair" and rng.random() < noise.p_back_side_post:
            # Only one side post of the back was found: a stick at the back's side edge.
            axis = np.array([-math.sin(b.yaw), math.cos(b.yaw), 0.0])
            half = max(0.0, 0.5 * b.size[1] - 0.02)
            b = Box("back", b.center + rng.choice([-1.0, 1.0]) * half * axis,
                    np.array([0.04, 0.04, b.size[2]]), 0.0)
        if b.part_type == "seat" and rng.random() < noise.p_seat_offset:
            a = rng.uniform(-math.pi, math.pi)
            r = rng.uniform(0.0, noise.seat_offset_m)
            b.center[:2] += r * np.array([math.cos(a), math.sin(a)])
        b.center = b.center + rng.normal(0.0, sigma, 3)
        b.size = b.size * np.exp(rng.normal(0.0, noise.size_log_std, 3))
        if b.part_type != "leg":
            b.yaw += float(rng.normal(0.0, noise.box_yaw_std_rad))
            if rng.random() < noise.p_axes_swapped:
                b.yaw += math.pi / 2
                b.size = b.size[[1, 0, 2]]
        out.append(_clip_to_type(b, rng))
    n_spurious = int(rng.poisson(noise.spurious_rate))
    ref = obj.position_m
    for _ in range(n_spurious):
        t = PART_TYPES[int(rng.integers(3))]
        m = DEFAULT_PART_MODELS[t]
        a = rng.uniform(-math.pi, math.pi)
        r = rng.uniform(0.1, noise.spurious_radius_m)
        z = rng.uniform(m.height_min_m, m.height_max_m)
        size = np.exp(rng.uniform(np.log(m.size_min_m), np.log(m.size_max_m)))
        c = np.array([ref[0] + r * math.cos(a), ref[1] + r * math.sin(a), z])
        out.append(Box(t, c, size, float(rng.uniform(-math.pi, math.pi)) if m.has_yaw else 0.0))
    return out


def _estimates(boxes: Sequence[Box], rng: np.random.Generator) -> dict[str, PartEstimates]:
    out = {}
    for t in PART_TYPES:
        bs = [b for b in boxes if b.part_type == t]
        k = len(bs)
        out[t] = PartEstimates(
            part_type=t,
            stamp_s=0.0,
            centers_m=np.array([b.center for b in bs]).reshape(k, 3),
            sizes_m=np.array([b.size for b in bs]).reshape(k, 3),
            yaws_rad=np.array([b.yaw for b in bs]).reshape(k),
            probabilities=rng.uniform(0.55, 0.99, k),
            position_std_m=rng.uniform(0.015, 0.05, (k, 3)),
            count_probabilities=np.eye(9)[min(k, 8)],
        ).to_float32_roundtrip()
    return out


@dataclass
class Tally:
    trials: int = 0
    found: int = 0
    false: int = 0
    centre_err_m: list[float] = field(default_factory=list)
    yaw_err_deg: list[float] = field(default_factory=list)

    def row(self) -> dict[str, Any]:
        return {
            "trials": self.trials,
            "recall": self.found / self.trials if self.trials else None,
            "false_per_trial": self.false / self.trials if self.trials else None,
            "centre_err_cm_median": 100 * float(np.median(self.centre_err_m))
            if self.centre_err_m else None,
            "yaw_err_deg_median": float(np.median(self.yaw_err_deg))
            if self.yaw_err_deg else None,
            "yaw_err_deg_p75": float(np.percentile(self.yaw_err_deg, 75))
            if self.yaw_err_deg else None,
        }


def _score_chair(tally: Tally, chairs: list[Chair], truth: ObjectTruth,
                 gate_m: float = 0.3) -> None:
    tally.trials += 1
    d = [float(np.linalg.norm(c.position_m - truth.position_m)) for c in chairs]
    hit = [i for i, v in enumerate(d) if v <= gate_m]
    if hit:
        i = min(hit, key=lambda j: d[j])
        tally.found += 1
        tally.centre_err_m.append(d[i])
        tally.yaw_err_deg.append(
            abs(math.degrees(math.remainder(chairs[i].yaw_rad - truth.yaw_rad, 2 * math.pi))))
    tally.false += len(chairs) - (1 if hit else 0)


def run(verifier: StructureVerifier, designs: Sequence[str], trials: int, seed: int,
        noise: NoiseModel) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    per: dict[str, Tally] = {}
    for design in designs:
        tally = per.setdefault(design, Tally())
        for k in range(trials):
            a = scenes.make_chair(design, rng)
            x, y = rng.uniform(-4.0, 4.0, 2)
            obj = scenes.place(a, float(x), float(y), float(rng.uniform(-math.pi, math.pi)),
                               k + 1).truth
            boxes = _degrade(_truth_boxes(obj, rng), obj, noise, rng)
            _score_chair(tally, verifier.verify(_estimates(boxes, rng)), obj)
    for kind, gen in DISTRACTORS.items():
        tally = per.setdefault(kind, Tally())
        for k in range(trials):
            a = gen(rng)
            x, y = rng.uniform(-4.0, 4.0, 2)
            obj = scenes.place(a, float(x), float(y), float(rng.uniform(-math.pi, math.pi)),
                               k + 1).truth
            boxes = _degrade(_truth_boxes(obj, rng), obj, noise, rng)
            tally.trials += 1
            tally.false += len(verifier.verify(_estimates(boxes, rng)))
    chairs_all, dist_all = Tally(), Tally()
    for name, t in per.items():
        agg = chairs_all if name.startswith("chair/") else dist_all
        agg.trials += t.trials
        agg.found += t.found
        agg.false += t.false
        agg.centre_err_m += t.centre_err_m
        agg.yaw_err_deg += t.yaw_err_deg
    reported = chairs_all.found + chairs_all.false + dist_all.false
    return {
        "per": {k: v.row() for k, v in per.items()},
        "chairs": chairs_all.row(),
        "distractors": dist_all.row(),
        "precision": chairs_all.found / reported if reported else None,
    }


def _fmt(v: Any, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def print_table(result: dict[str, Any], out: Any = sys.stdout) -> None:
    print(f"{'':<26}{'trials':>7}{'recall':>8}{'false/tr':>9}{'err cm':>8}{'yaw° med':>9}"
          f"{'yaw° p75':>9}", file=out)
    rows = [*result["per"].items(), ("ALL chairs", result["chairs"]),
            ("ALL distractors", result["distractors"])]
    for name, r in rows:
        print(f"{name[:25]:<26}{r['trials']:>7}{_fmt(r['recall'], '.3f'):>8}"
              f"{_fmt(r['false_per_trial'], '.3f'):>9}{_fmt(r['centre_err_cm_median'], '.1f'):>8}"
              f"{_fmt(r['yaw_err_deg_median'], '.1f'):>9}{_fmt(r['yaw_err_deg_p75'], '.1f'):>9}",
              file=out)
    print(f"precision {_fmt(result['precision'], '.3f')}", file=out)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--designs", default="heldout", help="train, heldout, all or names")
    ap.add_argument("--trials", type=int, default=200, help="objects per design / kind")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--params", type=Path, action="append", default=[],
                    help="structure_verifier parameter YAML on top of config/")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override one verifier parameter (YAML value)")
    ap.add_argument("--model", type=Path, default=None, help="shape model JSON")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    args = ap.parse_args(argv)

    import yaml

    root = Path(__file__).resolve().parents[1]
    values: dict[str, Any] = node_parameters(
        yaml.safe_load((root / "config" / "structure_verifier.yaml").read_text()),
        "structure_verifier")
    for p in args.params:
        values.update(node_parameters(yaml.safe_load(p.read_text()), "structure_verifier"))
    for kv in args.set:
        k, _, v = kv.partition("=")
        values[k] = yaml.safe_load(v)
    cfg = from_mapping(VerifierConfig, values, strict=False)
    model = ShapeModel.load(args.model or resolve_shape_model_path(cfg.shape_model_path))
    verifier = StructureVerifier(cfg, model)
    result = run(verifier, scenes.resolve_designs(args.designs), args.trials, args.seed,
                 NoiseModel())
    print_table(result)
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
