"""What size of box a part classifier prefers at a true part.

For every true chair part of a type in view (every ``--every`` frames of each recording, the
frame's voxels as ``evaluate-parts`` builds them), the part is put as the filter holds it
(extents clipped to the type's bounds, the longer horizontal side along the box's x) and
scored with its width (x) and height (z) scaled by each of ``--scales``, at the part's own
centre and yaw. Prints the mean score for every (width, height) scale and the share of the
parts whose best-scored box has each width scale, within 3 m of the robot and at 3–5 m.
A classifier that locates the part peaks at scale 1; one that prefers a piece of it peaks
below.

``--by-design`` prints instead, for each chair design and range band, the mean score of the
part's own box (scale 1) and the share of the parts whose score clears the filter's bar: a
part survives the filter's likelihood where its score a is over (1 - b c) / 2
(``likelihood_b``, ``likelihood_c``; 0.65 for the shipped backs).

    .venv/bin/python scripts/classifier_size_profile.py back data/tune/*/
    .venv/bin/python scripts/classifier_size_profile.py back data/tune/*/ --model other/back.json
    .venv/bin/python scripts/classifier_size_profile.py back data/suite/*/ --by-design --every 3
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from chair_perception.core.classifier import PartClassifier
from chair_perception.core.features import VoxelIndex, box_features
from chair_perception.core.ground_truth import load_ground_truth
from chair_perception.core.pipeline import resolve_model_path
from chair_perception.tools.detect import load_pipeline_config
from chair_perception.tools.evaluate_parts import load_recording
from chair_perception.tools.train import as_filter_box

BANDS = (("0-3 m", 0.0, 3.0), ("3-5 m", 3.0, 5.0))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("part_type")
    parser.add_argument("recordings", nargs="+", type=Path)
    parser.add_argument("--model", type=Path, default=None,
                        help="model file (default: the filter's model_path)")
    parser.add_argument("--params", action="append", default=[], metavar="FILE")
    parser.add_argument("--every", type=int, default=5, help="every n-th frame")
    parser.add_argument("--scales", default="0.3,0.45,0.6,0.8,1.0,1.2")
    parser.add_argument("--by-design", action="store_true",
                        help="the part's own box's score by chair design and range band")
    args = parser.parse_args(argv)
    cfg = load_pipeline_config(args.params)
    filters = {f.part_type: f for f in cfg.part_filters}
    if args.part_type not in filters:
        parser.error(f"unknown part type {args.part_type!r}; known {sorted(filters)}")
    fc = filters[args.part_type]
    path = args.model or resolve_model_path(fc.model_path, cfg.config_dir)
    clf = PartClassifier.load(path, part_type=args.part_type)
    scales = np.array([float(s) for s in args.scales.split(",")])
    if args.by_design:
        scales = np.array([1.0])
    grids: dict[str, list[np.ndarray]] = {b: [] for b, _, _ in BANDS}
    own: dict[tuple[str, str], list[float]] = {}
    for bag in args.recordings:
        designs = {o.object_id: o.design for o in load_ground_truth(bag).objects}
        frames = load_recording(bag, cfg.preprocessor, [args.part_type])
        for k, fr in enumerate(frames):
            if k % max(1, args.every):
                continue
            parts = [p for p in fr.parts[args.part_type]
                     if p.is_chair and p.key in fr.in_view[args.part_type]]
            if not parts:
                continue
            index = VoxelIndex.from_frame(fr.voxels, clf.feature_spec)
            for p in parts:
                box = as_filter_box(p.box[None], fc)[0]
                r = math.hypot(box[0] - fr.robot_xy[0], box[1] - fr.robot_xy[1])
                band = next((b for b, lo, hi in BANDS if lo <= r < hi), None)
                if band is None:
                    continue
                boxes = np.repeat(box[None], len(scales) ** 2, axis=0)
                boxes[:, 3] = np.maximum(box[3] * np.repeat(scales, len(scales)),
                                         fc.size_min_m[0])
                boxes[:, 5] = np.maximum(box[5] * np.tile(scales, len(scales)),
                                         fc.size_min_m[2])
                a = clf.predict_proba(box_features(index, boxes, clf.feature_spec))
                grids[band].append(a.reshape(len(scales), len(scales)))
                if args.by_design:
                    own.setdefault((designs.get(p.key[0], "?"), band), []).append(float(a[0]))
    if args.by_design:
        bar = 0.5 * (1.0 - fc.likelihood_b * fc.likelihood_c)
        print(f"the {args.part_type} filter's bar: a score over {bar:.3f}")
        print(f"{'design':32s} {'band':6s} {'parts':>6s} {'mean':>6s} {'over bar':>9s}")
        for (design, band), v in sorted(own.items()):
            x = np.array(v)
            print(f"{design:32s} {band:6s} {len(x):6d} {x.mean():6.2f} {np.mean(x > bar):9.2f}")
        return 0
    for band, g in grids.items():
        if not g:
            print(f"{band}: no parts")
            continue
        v = np.array(g)
        print(f"{band}: {len(v)} parts; mean score, rows width scale, columns height scale")
        print("        " + "".join(f"{s:>7.2f}" for s in scales))
        for i, s in enumerate(scales):
            print(f"  {s:>5.2f} " + "".join(f"{x:>7.2f}" for x in v[:, i].mean(axis=0)))
        best = np.bincount(v.reshape(len(v), -1).argmax(axis=1) // len(scales),
                           minlength=len(scales)) / len(v)
        print("  best width scale: " + ", ".join(
            f"{s:.2f} {100 * b:.0f} %" for s, b in zip(scales, best, strict=True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
