"""The structure verifier's voxel checks, measured on every verified hypothesis.

Runs the offline pipeline over recordings with the voxel checks switched off and, for every
chair the verifier returns (before the chair map), computes what the checks look at — the seat
support (also with the cells the camera cannot see counted by ``seat_hidden_weight``), the
clearance above the seat, the occupancy under the back and over it, how far the back rises
over the seat — and whether the chair is
true (seat centre within 0.3 m of a true chair's) or false (and near which kind of object).
Prints the distributions of each measure for true and false verifications, and for given
thresholds the share of each that passes all checks.

    .venv/bin/python scripts/voxel_check_measures.py data/tune/*/
    .venv/bin/python scripts/voxel_check_measures.py --support 0.2 --below 0.35 --clear 0.55 \
        --margin -0.1 REC...

Set the thresholds on recordings of TRAIN designs, never on the held-out suite. The shipped
ones were set on nine such recordings (120 frames each, 15 Hz):

    for s in single_chair:30000 cafeteria:30001 dining_set:30002 office:30003 random:30004 \
             random:30005 no_chair:30006 dining_set:30007 cafeteria:30008; do
        .venv/bin/chair-perception simulate --scene ${s%:*} --seed ${s#*:} --frames 120 \
            --rate 15 --designs train --output data/tune/${s%:*}_${s#*:} --quiet
    done
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import sys
from pathlib import Path

import numpy as np

from chair_perception.core.ground_truth import load_ground_truth
from chair_perception.core.verification import (
    LineOfSight,
    above_back_share,
    back_rise,
    below_back_share,
    room_to_sit_share,
    seat_support_share,
)
from chair_perception.tools.detect import load_pipeline_config
from chair_perception.tools.frames import FrameRunner

OFF = {"seat_support_min_share": 0.0, "seat_clearance_max_share": 1.0,
       "seat_over_clearance_min": -1.0, "seatless_over_clearance_min": -1.0,
       "open_below_back_max_occupancy": 1.0,
       "open_above_back_max_occupancy": 1.0, "back_min_rise_m": 0.0}


def measure(bags: list[Path], params: list[str]
            ) -> tuple[list[dict[str, float]], list[str]]:
    """The measures of every verification, and the kind of object nearest to each."""

    cfg = load_pipeline_config(params).with_threads(os.cpu_count() or 1)
    cfg = dataclasses.replace(cfg, verifier=dataclasses.replace(cfg.verifier, **OFF))
    vcfg = cfg.verifier
    kinds: list[str] = []
    rows: list[dict[str, float]] = []
    for bag in bags:
        gt = load_ground_truth(bag)
        for res, extras in FrameRunner(bag, cfg):
            objs = gt.objects_in_odom(gt.frame_at(res.stamp_s))
            occ = res.voxels.centers_m
            camera = (extras.T_odom_base @ cfg.chair_map.T_base_optical)[0:3, 3]
            view = LineOfSight(camera, occ, vcfg.seat_hidden_cell_m,
                               vcfg.seat_hidden_voxel_height_m)
            for ch in res.verified:
                p = ch.position_m
                d_chair = min([float(np.hypot(*(o.position_m[:2] - p[:2])))
                               for o in objs if o.kind == "chair"] or [np.inf])
                near = min(objs, key=lambda o: float(np.hypot(*(o.position_m[:2] - p[:2]))))
                backs = [q for q in ch.parts if q.part_type == "back"]
                below = min((below_back_share(b.center_m, b.size_m, b.yaw_rad, p, occ, vcfg)
                             for b in backs), default=0.0)
                above = min((above_back_share(b.center_m, b.size_m, b.yaw_rad, occ, vcfg)
                             for b in backs), default=0.0)
                # How far the best back rises over the seat (-1 without a back's voxels).
                rise = max((back_rise(b.center_m, b.size_m, b.yaw_rad, p, occ, vcfg)
                            for b in backs), default=-1.0)
                legs = np.array([q.center_m for q in ch.parts if q.part_type == "leg"])
                kinds.append("chair" if d_chair <= 0.3 else near.kind)
                seated = any(q.part_type == vcfg.seat_part_type for q in ch.parts)
                sight = camera - p
                rows.append({"true": float(d_chair <= 0.3), "seated": float(seated),
                             "range": float(np.hypot(sight[0], sight[1])),
                             "elevation_deg": float(np.degrees(np.arctan2(
                                 sight[2], np.hypot(sight[0], sight[1])))),
                             "support": seat_support_share(p, occ, vcfg),
                             # With the cells the camera cannot see (seat_hidden_weight).
                             "support_unseen": seat_support_share(p, occ, vcfg, view),
                             "clear": room_to_sit_share(p, legs.reshape(-1, 3), occ, vcfg),
                             "below": below, "above": above,
                             "rise": max(rise, -1.0)})
    return rows, kinds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="+", type=Path)
    parser.add_argument("--params", action="append", default=[], metavar="FILE")
    parser.add_argument("--support", type=float, default=0.2)
    parser.add_argument("--clear", type=float, default=0.6)
    parser.add_argument("--below", type=float, default=0.35)
    parser.add_argument("--above", type=float, default=1.0,
                        help="open_above_back_max_occupancy (1 = no check)")
    parser.add_argument("--rise", type=float, default=0.0,
                        help="back_min_rise_m: the best back's voxels reach this far over "
                        "the seat (0 = no check)")
    parser.add_argument("--margin", type=float, default=-1.0,
                        help="seat_over_clearance_min: support - clearance at least this")
    parser.add_argument("--seatless-margin", type=float, default=-1.0,
                        help="seatless_over_clearance_min: the margin for a verification "
                        "without a seat estimate (the stricter of the two applies)")
    parser.add_argument("--json", type=Path, default=None,
                        help="write every verification's measures and kind here")
    args = parser.parse_args(argv)
    rows, kinds = measure(args.recordings, args.params)
    if args.json is not None:
        args.json.write_text(json.dumps([{**r, "kind": k} for r, k in
                                         zip(rows, kinds, strict=True)]) + "\n")
    good = [r for r in rows if r["true"]]
    bad = [r for r in rows if not r["true"]]
    near = collections.Counter(k for k, r in zip(kinds, rows, strict=True) if not r["true"])
    print(f"{len(good)} true and {len(bad)} false verifications; false ones near: "
          f"{dict(near)}")
    for key in ("support", "support_unseen", "clear", "below", "above", "rise"):
        text = []
        for rs in (good, bad):
            v = np.percentile([float(r[key]) for r in rs], [10, 25, 50, 75, 90]) if rs else []
            text.append(" ".join(f"{x:.2f}" for x in v) or "-")
        print(f"{key:14s} true p10-p90: {text[0]:28s} false: {text[1]}")

    def margin(r: dict[str, float]) -> float:
        return args.margin if r["seated"] else max(args.margin, args.seatless_margin)

    def passes(r: dict[str, float]) -> bool:
        # The verifier's support: with the unseen cells when seat_hidden_weight is on.
        support = r["support_unseen"]
        return (support >= args.support and r["clear"] <= args.clear
                and r["below"] <= args.below and r["above"] <= args.above
                and r["rise"] >= args.rise and support - r["clear"] >= margin(r))

    rises = [r["rise"] for r in good]
    if rises:
        low = collections.Counter(k for k, r in zip(kinds, rows, strict=True)
                                  if not r["true"] and r["rise"] < args.rise)
        print(f"back rise: true verifications least {min(rises):.3f} m, 1st percentile "
              f"{np.percentile(rises, 1):.3f} m; false ones under {args.rise} m: {dict(low)}")
    kept_good = sum(passes(r) for r in good) / max(len(good), 1)
    kept_bad = sum(passes(r) for r in bad) / max(len(bad), 1)
    print(f"support >= {args.support}, clearance <= {args.clear}, below back <= {args.below}, "
          f"above back <= {args.above}, back rises >= {args.rise} m, "
          f"support - clearance >= {args.margin} ({args.seatless_margin} without a seat): "
          f"{100 * kept_good:.1f} % of the true and {100 * kept_bad:.1f} % of the false pass")
    for seated, name in ((1.0, "with a seat estimate"), (0.0, "without")):
        g = [r for r in good if r["seated"] == seated]
        b = [(r, k) for r, k in zip(rows, kinds, strict=True)
             if not r["true"] and r["seated"] == seated]
        print(f"  {name}: {sum(passes(r) for r in g)} of {len(g)} true pass, "
              f"{sum(passes(r) for r, _ in b)} of {len(b)} false "
              f"({dict(collections.Counter(k for r, k in b if passes(r)))} of "
              f"{dict(collections.Counter(k for _, k in b))})")
    for r, k in zip(rows, kinds, strict=True):
        if not r["true"] and passes(r):
            print(f"  false, passes: near a {k}: support {r['support_unseen']:.2f}, clearance "
                  f"{r['clear']:.2f}, below back {r['below']:.2f}, above {r['above']:.2f}, "
                  f"rise {r['rise']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
