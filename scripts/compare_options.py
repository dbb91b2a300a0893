"""Chair-level figures of parameter options against the shipped files, side by side.

Every option (a name and one or more parameter files, comma-separated, each on top of
``config/`` as ``detect --params`` takes them) and the shipped configuration run through
``detect``'s pipeline over every recording, once a seed set, and are scored as ``evaluate``
scores them (in-view recall, precision, false chairs a frame, seat-centre and yaw error,
chairs known at the end; all recordings pooled). A seed set S = 0 keeps the files' filter
seeds (leg 1, seat 2, back 3); S > 0 gives the part filters S + 1, S + 2, S + 3 in the order
of the verifier's ``part_types`` (S = 100: 101, 102, 103). One seed set is one draw of the
filters' randomness: on a few recordings a single chair found a few frames earlier or later
moves the recall by 0.01–0.05, so options are compared over several.

    .venv/bin/python scripts/compare_options.py data/tune/*/ \\
        --option back_c0=back_c0.yaml,margin.yaml --seed-sets 0,100,200 --jobs 2

Choose options on recordings of TRAIN designs; report them on the held-out suite.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

SHIPPED = "shipped"
FIGURES = (("in_view_recall", "recall", ".3f"), ("precision", "prec", ".3f"),
           ("false_chairs_per_frame", "FP/fr", ".3f"),
           ("seat_centre_error_m_median", "err m", ".3f"),
           ("seat_centre_error_xy_m_median", "xy m", ".3f"),
           ("yaw_error_deg_median", "yaw °", ".1f"), ("chairs_known_at_end", "end", ".2f"))


def parse_option(text: str) -> tuple[str, list[str]]:
    """``NAME=FILE[,FILE...]`` -> (name, files)."""
    name, sep, files = text.partition("=")
    paths = [f for f in files.split(",") if f]
    if not sep or not name or not paths:
        raise argparse.ArgumentTypeError(f"an option is NAME=FILE[,FILE...], not {text!r}")
    if name == SHIPPED:
        raise argparse.ArgumentTypeError(f"'{SHIPPED}' is the name of the shipped files")
    return name, paths


def parse_seed_sets(text: str) -> list[int]:
    try:
        sets = [int(s) for s in text.split(",") if s.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"seed sets are integers, not {text!r}") from exc
    if not sets or any(s < 0 for s in sets):
        raise argparse.ArgumentTypeError(f"seed sets are integers >= 0, not {text!r}")
    return sets


def configure(files: list[str], seed_set: int) -> Any:
    """The pipeline configuration of ``files`` with the filters' seeds of ``seed_set``."""
    from chair_perception.tools.detect import load_pipeline_config

    cfg = load_pipeline_config(files).with_threads(1)
    if seed_set > 0:
        filters = tuple(dataclasses.replace(f, seed=seed_set + i + 1)
                        for i, f in enumerate(cfg.part_filters))
        cfg = dataclasses.replace(cfg, part_filters=filters)
    return cfg


def recording_key(bag: str) -> str:
    """``<folder>+<recording>``: a recording's name in the scripts' files (recordings of two
    sets may share a name)."""
    bag_path = Path(bag).resolve()
    return f"{bag_path.parent.name}+{bag_path.name}"


def write_detections(out_dir: str, name: str, seed_set: int, bag: str,
                     lines: list[dict[str, Any]]) -> None:
    """``detect``'s lines of one run in ``DIR/<option>/<seed set>/<folder>+<recording>.jsonl``."""
    out = Path(out_dir) / name / str(seed_set) / f"{recording_key(bag)}.jsonl"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("".join(json.dumps(line) + "\n" for line in lines))


def score_recording(job: tuple[str, list[str], int, str, str | None]
                    ) -> tuple[str, int, Any]:
    """(option, seed set, the recording's SceneScore): one detect + evaluate; the detections
    are written with :func:`write_detections` when a DIR is given."""
    from chair_perception.core.ground_truth import load_ground_truth
    from chair_perception.tools.detect import frame_to_json
    from chair_perception.tools.evaluate import evaluate_scene
    from chair_perception.tools.frames import FrameRunner

    name, files, seed_set, bag, out_dir = job
    lines = [frame_to_json(res) for res, _ in FrameRunner(bag, configure(files, seed_set))]
    if out_dir is not None:
        write_detections(out_dir, name, seed_set, bag, lines)
    return name, seed_set, evaluate_scene(Path(bag).name, lines, load_ground_truth(bag))


def compare(bags: list[str], options: list[tuple[str, list[str]]], seed_sets: list[int],
            jobs: int = 1, *, shipped: bool = True, detections: str | None = None
            ) -> dict[str, dict[int, dict[str, Any]]]:
    """option -> seed set -> the pooled summary (``evaluate``'s overall figures); the shipped
    files first unless ``shipped`` is False."""
    runs = [(SHIPPED, []), *options] if shipped else list(options)
    tasks = [(n, f, s, b, detections) for n, f in runs for s in seed_sets for b in bags]
    for _, files in runs:  # bad files fail here, once, not in every worker
        configure(files, 0)
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            results = list(pool.map(score_recording, tasks))
    else:
        results = [score_recording(t) for t in tasks]
    return pool_scores(results, [n for n, _ in runs], seed_sets)


def pool_scores(results: list[tuple[str, int, Any]], names: list[str], seed_sets: list[int]
                ) -> dict[str, dict[int, dict[str, Any]]]:
    """option -> seed set -> the pooled summary of the (option, seed set, SceneScore) rows."""
    from chair_perception.tools.evaluate import SceneScore

    pooled = {n: {s: SceneScore("overall") for s in seed_sets} for n in names}
    for name, s, score in results:
        pooled[name][s].merge(score)
    return {n: {s: sc.summary() for s, sc in by_seed.items()} for n, by_seed in pooled.items()}


def _cell(v: Any, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def table(results: dict[str, dict[int, dict[str, Any]]]) -> str:
    """One row an option and seed set, and the mean over the seed sets of each option."""
    head = f"{'option':<20}{'seeds':>7}" + "".join(f"{label:>9}" for _, label, _ in FIGURES)
    rows = [head, "-" * len(head)]
    for name, by_seed in results.items():
        for s, summary in by_seed.items():
            rows.append(f"{name[:19]:<20}{s:>7}" + "".join(
                f"{_cell(summary.get(key), spec):>9}" for key, _, spec in FIGURES))
        means = []
        for key, _, spec in FIGURES:
            vals = [x[key] for x in by_seed.values() if x.get(key) is not None]
            means.append(f"{_cell(statistics.fmean(vals) if vals else None, spec):>9}")
        rows.append(f"{name[:19]:<20}{'mean':>7}" + "".join(means))
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="+", help="recordings with ground_truth.json")
    parser.add_argument("--option", action="append", type=parse_option, default=[],
                        metavar="NAME=FILE[,FILE]", help="an option to compare (repeatable)")
    parser.add_argument("--seed-sets", type=parse_seed_sets, default=[0],
                        help="comma-separated seed sets (default 0: the files' seeds)")
    parser.add_argument("--jobs", type=int, default=1, help="processes (one numba thread each)")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    parser.add_argument("--no-shipped", action="store_true",
                        help="only the options (the shipped files' figures known already)")
    parser.add_argument("--detections", type=Path, default=None, metavar="DIR",
                        help="keep each run's detect lines in DIR/<option>/<seed set>/")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    names = [n for n, _ in args.option]
    if args.no_shipped and not names:
        parser.error("--no-shipped needs at least one --option")
    if len(set(names)) != len(names):
        parser.error("option names must differ")
    from chair_perception.errors import ChairPerceptionError

    try:
        results = compare(list(args.recordings), list(args.option), args.seed_sets, args.jobs,
                          shipped=not args.no_shipped,
                          detections=None if args.detections is None else str(args.detections))
    except (ChairPerceptionError, OSError, ValueError) as exc:
        print(f"compare_options: {exc}", file=sys.stderr)
        return 2
    print(table(results))
    if args.json is not None:
        args.json.write_text(json.dumps(
            {n: {str(s): v for s, v in by.items()} for n, by in results.items()},
            indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
