"""Why a chair was not found: every missed in-view chair-frame of a recording with ground
truth, by what stopped it.

Runs the offline pipeline (``detect``'s, as ``compare_options.py`` configures it: S = 0
keeps the files' filter seeds) over each recording with the verifier's ``trace`` on. For
every frame in which a true chair has been in view for ``--min-view-frames`` processed
clouds (``evaluate`` counts the ground truth's frames: the same when no cloud is dropped)
and the chair map holds no chair within 0.3 m of its seat centre, the chair-frame is put
down to the outcome of the hypothesis examined nearest its seat (within 0.3 m): the first
verifier check it failed (``score``, ``no back within reach``, ``support``, ...),
``verified`` (the map reports a chair after its second verification), or ``no hypothesis``
when the votes made none there. Printed: the counts by outcome for each chair and in all;
``--json`` writes a row a chair-frame, with the part estimates within 0.5 m of the seat by
type.

    .venv/bin/python scripts/missed_chairs.py data/suite/*/ --jobs 2
    .venv/bin/python scripts/missed_chairs.py REC... --params my.yaml --seed-set 100
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_options import configure

MATCH_M = 0.3
NEAR_M = 0.5


def missed(job: tuple[str, list[str], int, int]) -> list[dict[str, Any]]:
    """One row a missed chair-frame of the recording ``job[0]``."""
    from chair_perception.core.ground_truth import load_ground_truth
    from chair_perception.tools.frames import FrameRunner

    bag, files, seed_set, min_view = job
    truth = load_ground_truth(bag)
    stamps = np.array([f.stamp_s for f in truth.frames])
    runner = FrameRunner(bag, configure(files, seed_set))
    assert runner.pipeline is not None
    verifier = runner.pipeline.verifier
    verifier.trace = []
    in_view: collections.Counter[int] = collections.Counter()
    rows = []
    for res, _ in runner:
        trace, verifier.trace = verifier.trace, []
        frame = truth.frames[int(np.argmin(np.abs(stamps - res.stamp_s)))]
        known = np.array([c.position_m for c in res.chairs]).reshape(-1, 3)
        for obj in truth.objects_in_odom(frame):
            if obj.kind != "chair" or obj.object_id not in frame.in_view:
                continue
            in_view[obj.object_id] += 1
            seat = np.asarray(obj.position_m)
            if in_view[obj.object_id] < min_view or (
                    len(known) and np.linalg.norm(known - seat, axis=1).min() < MATCH_M):
                continue
            near = [(float(np.linalg.norm(c[:2] - seat[:2])), outcome) for c, outcome in trace]
            near = [n for n in near if n[0] < MATCH_M]
            parts = {t: int(np.sum(np.hypot(*(np.asarray(e.centers_m)[:, :2]
                                              - seat[None, :2]).T) < NEAR_M))
                     for t, e in res.parts.items() if len(e.centers_m)}
            rows.append({"recording": Path(bag).name, "chair": obj.object_id,
                         "design": obj.design, "outcome": min(near)[1] if near
                         else "no hypothesis", "parts": parts})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recordings", nargs="+", help="recordings with ground_truth.json")
    ap.add_argument("--params", action="append", default=[], help="parameter YAML on top")
    ap.add_argument("--seed-set", type=int, default=0,
                    help="the filters' seed set, as compare_options.py's (0: the files')")
    ap.add_argument("--min-view-frames", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", type=Path, help="write the rows here")
    args = ap.parse_args(argv)
    jobs = [(b, args.params, args.seed_set, args.min_view_frames) for b in args.recordings]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = [r for part in pool.map(missed, jobs) for r in part]
    by_chair: dict[tuple[str, int, str], collections.Counter[str]] = collections.defaultdict(
        collections.Counter)
    for r in rows:
        by_chair[(r["recording"], r["chair"], r["design"])][r["outcome"]] += 1
    for (rec, cid, design), counts in sorted(by_chair.items()):
        print(f"{rec} chair {cid} ({design}): " + ", ".join(
            f"{k} {v}" for k, v in counts.most_common()))
    total = collections.Counter(r["outcome"] for r in rows)
    print(f"missed chair-frames: {len(rows)}: " + ", ".join(
        f"{k} {v}" for k, v in total.most_common()))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
