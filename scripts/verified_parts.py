"""What the verified chairs are made of: every verification, true or false, by its parts.

Runs the offline pipeline (``detect``'s) over recordings with ground truth, once a seed set
(as ``compare_options.py``: S = 0 keeps the files' filter seeds, S > 0 gives S+1, S+2, S+3),
and for every chair the verifier returns (before the chair map) records its matched parts by
type, its vote score, the widest matched back (longer horizontal side), its range from the
robot, and whether it is true (seat centre within 0.3 m of a true chair's) or false (and
near which kind of object, within 0.6 m). Prints the counts by part pattern (legs, seat,
back) for true and false verifications, the backs' widths of seatless ones, and every false
verification.

    .venv/bin/python scripts/verified_parts.py data/tune/*/ data/tune2/*/ --seed-sets 0,100
    .venv/bin/python scripts/verified_parts.py REC... --params my.yaml --jsonl rows.jsonl

Set rules on recordings of TRAIN designs (``data/tune``, ``data/tune2``: commands in the
README, "Quality"), never on the held-out suite.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_options import configure, parse_seed_sets

MATCH_M = 0.3
NEAR_M = 0.6


def verifications(job: tuple[str, list[str], int]) -> list[dict[str, Any]]:
    """One row a verified chair of the recording ``job[0]`` (files ``job[1]``, seed set
    ``job[2]``)."""
    from chair_perception.core.ground_truth import load_ground_truth
    from chair_perception.tools.frames import FrameRunner

    bag, files, seed_set = job
    truth = load_ground_truth(bag)
    stamps = np.array([f.stamp_s for f in truth.frames])
    rows = []
    for res, extras in FrameRunner(bag, configure(files, seed_set)):
        k = int(np.argmin(np.abs(stamps - res.stamp_s)))
        objs = truth.objects_in_odom(truth.frames[k])
        others = [o for o in objs if o.kind != "chair"]
        chair_xy = np.array([o.position_m[0:2] for o in objs if o.kind == "chair"]).reshape(-1, 2)
        other_xy = np.array([o.position_m[0:2] for o in others]).reshape(-1, 2)
        robot = extras.T_odom_base[0:2, 3]
        for c in res.verified:
            xy = np.asarray(c.position_m[0:2])
            d = np.hypot(*(chair_xy - xy).T) if len(chair_xy) else np.array([math.inf])
            if float(d.min()) < MATCH_M:
                label = "true"
            else:
                d2 = np.hypot(*(other_xy - xy).T) if len(other_xy) else np.array([math.inf])
                j = int(np.argmin(d2))
                label = others[j].kind if float(d2[j]) < NEAR_M else "nothing"
            types = collections.Counter(p.part_type for p in c.parts)
            backs = [float(np.max(np.abs(p.size_m[0:2]))) for p in c.parts
                     if p.part_type == "back"]
            rows.append({
                "recording": Path(bag).name, "seed_set": seed_set, "frame": k,
                "label": label, "score": round(float(c.score), 3),
                "legs": types["leg"], "seats": types["seat"], "backs": types["back"],
                "parts": len(c.parts), "back_width_m": round(max(backs, default=0.0), 3),
                "range_m": round(float(np.hypot(*(xy - robot))), 2),
                "position": [round(float(v), 3) for v in c.position_m],
            })
    return rows


def report(rows: Sequence[dict[str, Any]]) -> str:
    out = []
    true = [r for r in rows if r["label"] == "true"]
    false = [r for r in rows if r["label"] != "true"]
    out.append(f"verifications: {len(rows)}, true {len(true)}, false {len(false)} "
               f"({dict(collections.Counter(r['label'] for r in false))})")
    out.append(f"{'legs':>5}{'seat':>5}{'back':>5}{'true':>7}{'false':>7}")
    pattern = collections.Counter((r["legs"], r["seats"], r["backs"], r["label"] == "true")
                                  for r in rows)
    for legs, seats, backs in sorted({k[:3] for k in pattern}):
        out.append(f"{legs:>5}{seats:>5}{backs:>5}{pattern[(legs, seats, backs, True)]:>7}"
                   f"{pattern[(legs, seats, backs, False)]:>7}")
    for name, group in (("true", true), ("false", false)):
        widths = sorted(r["back_width_m"] for r in group if r["seats"] == 0 and r["backs"])
        if widths:
            q = np.percentile(widths, [0, 5, 50])
            out.append(f"seatless {name}: {len(widths)}, back width min / p5 / median "
                       f"{q[0]:.3f} / {q[1]:.3f} / {q[2]:.3f} m")
    out.append("false verifications:")
    for r in false:
        out.append(f"  {r['recording']} seed set {r['seed_set']} frame {r['frame']}: "
                   f"{r['label']}, score {r['score']:.2f}, legs {r['legs']} seats "
                   f"{r['seats']} backs {r['backs']}, back {r['back_width_m']:.3f} m wide, "
                   f"{r['range_m']:.1f} m out")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="+", help="recordings with ground_truth.json")
    parser.add_argument("--params", action="append", default=[],
                        help="parameter files on top of config/ (repeatable)")
    parser.add_argument("--seed-sets", type=parse_seed_sets, default=[0],
                        help="comma-separated seed sets (default 0: the files' seeds)")
    parser.add_argument("--jobs", type=int, default=1, help="processes (one numba thread each)")
    parser.add_argument("--jsonl", type=Path, default=None, help="write one row a line here")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    try:
        configure(args.params, 0)
    except Exception as exc:  # a bad file fails once, here, with its message
        print(f"error: {exc}", file=sys.stderr)
        return 2
    jobs = [(b, list(args.params), s) for s in args.seed_sets for b in args.recordings]
    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            rows = [r for part in pool.map(verifications, jobs) for r in part]
    else:
        rows = [r for job in jobs for r in verifications(job)]
    if args.jsonl is not None:
        args.jsonl.write_text("".join(json.dumps(r) + "\n" for r in rows))
    print(report(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
