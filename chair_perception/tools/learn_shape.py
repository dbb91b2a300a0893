"""Learn the implicit shape model from the training chair designs' ground truth.

``chair-perception learn-shape [--out config/models/shape_model.json]`` builds many chairs of
the training designs (random dimensions from seeded generators; no images are needed, only
the part boxes of the ground truth), learns the per-part-type ring Gaussians of
:func:`chair_perception.core.shape_model.learn_shape_model` and writes the model as JSON.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from chair_perception.core.ground_truth import ObjectTruth
from chair_perception.core.shape_model import (
    ShapeModel,
    discriminative_weights,
    learn_shape_model,
)

DEFAULT_OUT = Path("config") / "models" / "shape_model.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"model file to write (default {DEFAULT_OUT})")
    parser.add_argument("--designs", default="train",
                        help="chair designs: a set (train, heldout, all) or comma-separated "
                        "names (default train)")
    parser.add_argument("--chairs-per-design", type=int, default=200,
                        help="random chairs a design (default 200)")
    parser.add_argument("--part-types", default="leg,seat,back",
                        help="part types of the model, comma-separated (default leg,seat,back)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--weights", choices=("discriminative", "equal"),
                        default="discriminative",
                        help="per part type vote weights: 1 + P(type | chair) - P(type | "
                        "distractor) from tables, stools, coffee tables and shelves "
                        "(default), or all 1 (the paper)")


def training_chairs(designs: tuple[str, ...], per_design: int, seed: int) -> list[ObjectTruth]:
    """Ground truth of ``per_design`` random chairs of every design, each placed at a random
    pose (the model must not depend on where a chair stands)."""
    from chair_perception.core import scenes

    rng = np.random.default_rng(seed)
    out: list[ObjectTruth] = []
    for design in designs:
        for _ in range(per_design):
            assembly = scenes.make_chair(design, rng)
            x, y = rng.uniform(-5.0, 5.0, 2)
            yaw = float(rng.uniform(-math.pi, math.pi))
            out.append(scenes.place(assembly, float(x), float(y), yaw, len(out) + 1).truth)
    return out


#: Distractors whose parts resemble a chair's (legs and a plate), and what a part filter
#: takes their parts for.
DISTRACTOR_KINDS = ("table/four_leg", "table/round_four_leg", "table/pedestal", "coffee_table",
                    "stool", "shelf")
DISTRACTOR_ALIASES = {"plate": "seat"}


def training_distractors(per_kind: int, seed: int) -> list[ObjectTruth]:
    """Ground truth of ``per_kind`` random objects of every :data:`DISTRACTOR_KINDS`."""
    from chair_perception.core import scenes

    rng = np.random.default_rng([seed, 1])
    out: list[ObjectTruth] = []
    for kind in DISTRACTOR_KINDS:
        for _ in range(per_kind):
            a = scenes.DISTRACTOR_GENERATORS[kind](rng)
            out.append(scenes.place(a, 0.0, 0.0, 0.0, len(out) + 1).truth)
    return out


def learn(designs: str, per_design: int, part_types: tuple[str, ...], seed: int,
          weighting: str = "discriminative") -> ShapeModel:
    from chair_perception.core import scenes

    names = scenes.resolve_designs(designs if "," not in designs else designs.split(","))
    objects = training_chairs(names, per_design, seed)
    weights = None
    if weighting == "discriminative":
        others = training_distractors(per_design, seed)
        weights = discriminative_weights([*objects, *others], part_types,
                                         aliases=DISTRACTOR_ALIASES)
    return learn_shape_model(objects, part_types=part_types, weights=weights)


def run(args: argparse.Namespace) -> int:
    if args.chairs_per_design < 1:
        print("learn-shape: --chairs-per-design must be >= 1", file=sys.stderr)
        return 2
    part_types = tuple(t.strip() for t in args.part_types.split(",") if t.strip())
    try:
        model = learn(args.designs, args.chairs_per_design, part_types, args.seed,
                      args.weights)
    except ValueError as exc:
        print(f"learn-shape: {exc}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    model.save(args.out)
    print(f"shape model from {model.chairs} chairs of {len(model.designs)} designs -> {args.out}",
          file=sys.stderr)
    for t, p in model.parts.items():
        print(
            f"  {t:<6} radial {p.radial_mean_m:.3f} ± {p.radial_std_m:.3f} m, "
            f"dz {p.dz_mean_m:+.3f} ± {p.dz_std_m:.3f} m, size "
            f"{p.size_m[0]:.2f}×{p.size_m[1]:.2f}×{p.size_m[2]:.2f} m, "
            f"≤{p.count_max} a chair, weight {p.weight:.2f}, harmonic {p.direction_harmonic} "
            f"({math.degrees(p.direction_mean_rad):+.0f}°, R={p.direction_resultant:.2f}); "
            + ", ".join(f"ring {r.radial_mean_m:.2f}±{r.radial_std_m:.2f} m "
                        f"dz {r.dz_mean_m:+.2f} ({100 * r.share:.0f}%)" for r in p.rings),
            file=sys.stderr,
        )
    return 0
