"""Options of the structure verifier and the chair map, compared on the part filters' output.

``compare_options.py`` runs the whole pipeline once an option; an option that changes only
``structure_verifier`` parameters (the verifier's checks, the chair map) leaves the
preprocessor's voxels and the part filters' estimates as they were. This script runs the
pipeline once a recording and seed set, keeps what the verifier was given in each frame
(the part tables as ``/parts/<type>`` carries them, the frame's occupied voxels, the robot
pose, where time went back) in ``CACHE/<seed set>/<folder>+<recording>.npz``, and replays only the
verifier and the chair map for the shipped files and every option: the same figures as
``compare_options.py``, in seconds an option instead of minutes.

    .venv/bin/python scripts/verifier_options.py data/tune/*/ --cache data/cache \\
        --option looser=looser.yaml --seed-sets 0 --jobs 2

An option that changes any other node's parameters is refused (use ``compare_options.py``).
The cache is made again when a recording is newer than its file, and when the
preprocessor's or the part filters' parameters or models are not those it was made with
(their fingerprint is kept in the file).

``--oracle TYPE[,TYPE...]`` is a diagnostic, not an option: every option then runs with the
named part types' estimates replaced, frame by frame, by the ground truth's boxes of that
type (on any furniture: a table's legs too) that the frame's occupied voxels show (at least
``--oracle-min-voxels`` inside the box grown by 2 cm), each with probability 1 and a 3 cm
position spread. What a perfect part filter of those types would give the verifier: the
recall it leaves to the other filters and the checks. It needs part boxes in the ground
truth (the simulator's own scenes; not the furniture models' rooms).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_options import (
    SHIPPED,
    configure,
    parse_option,
    parse_seed_sets,
    pool_scores,
    recording_key,
    table,
    write_detections,
)

PART_FIELDS = ("centers_m", "sizes_m", "yaws_rad", "probabilities", "position_std_m",
               "count_probabilities")


def cache_path(cache: Path, seed_set: int, bag: str) -> Path:
    """``CACHE/<seed set>/<folder>+<recording>.npz`` (:func:`recording_key`)."""
    return cache / str(seed_set) / f"{recording_key(bag)}.npz"


def upstream_fingerprint(seed_set: int) -> str:
    """SHA-256 of what the cached frames depend on besides the recording: the preprocessor's
    and the part filters' configuration (seeds of ``seed_set`` included) and the models'
    bytes."""
    from chair_perception.core.pipeline import resolve_model_path

    cfg = configure([], seed_set)
    h = hashlib.sha256(repr((cfg.preprocessor, cfg.part_filters)).encode())
    for f in cfg.part_filters:
        h.update(resolve_model_path(f.model_path, cfg.config_dir).read_bytes())
    return h.hexdigest()


def is_current(cached: Path, fingerprint: str) -> bool:
    """Whether a cache file holds every array this version replays and was made with the
    upstream ``fingerprint``."""
    try:
        with np.load(cached) as npz:
            wanted = {"stamps", "resets", "poses", "occupied", "occupied_n", "upstream"}
            return wanted <= set(npz.files) and str(npz["upstream"]) == fingerprint
    except (OSError, ValueError):
        return False


def record(job: tuple[str, int, str, str]) -> str:
    """Run the pipeline over the recording ``job[0]`` with the seed set ``job[1]`` and save
    what its verifier was given, frame by frame, in ``job[2]``, with the seed set's
    :func:`upstream_fingerprint` ``job[3]``."""
    from chair_perception.tools.frames import FrameRunner

    bag, seed_set, out, fingerprint = job
    runner = FrameRunner(bag, configure([], seed_set))
    pipeline = runner.pipeline
    assert pipeline is not None
    frames: list[dict[str, Any]] = []
    pending: dict[str, Any] = {"reset": False}
    verify, update = pipeline.verifier.verify, pipeline.chair_map.update_from_base
    reset = pipeline.reset

    def seen_reset() -> None:
        pending["reset"] = True  # time went back (a looped recording): the map is cleared
        reset()

    def seen_verify(parts: Any, occupied: Any = None, camera_xyz: Any = None) -> Any:
        pending.update(parts=parts, occupied=np.asarray(occupied, dtype=np.float32))
        return verify(parts, occupied, camera_xyz)

    def seen_update(chairs: Any, stamp_s: float, T_odom_base: Any, occupied_m: Any = None
                    ) -> Any:
        # A frame is kept once it reached the map (a frame the pipeline dropped is not).
        frames.append({**pending, "stamp": float(stamp_s),
                       "T": np.full((4, 4), np.nan) if T_odom_base is None
                       else np.asarray(T_odom_base, dtype=np.float64)})
        pending["reset"] = False
        return update(chairs, stamp_s, T_odom_base, occupied_m)

    pipeline.reset = seen_reset  # type: ignore[method-assign]
    pipeline.verifier.verify = seen_verify  # type: ignore[method-assign]
    pipeline.chair_map.update_from_base = seen_update  # type: ignore[method-assign]
    for _ in runner:
        pass
    types = pipeline.config.part_types
    arrays: dict[str, Any] = {
        "types": np.array(types),
        "stamps": np.array([f["stamp"] for f in frames], dtype=np.float64),
        "resets": np.array([f["reset"] for f in frames], dtype=bool),
        "poses": np.array([f["T"] for f in frames], dtype=np.float64).reshape(-1, 4, 4),
        "occupied": np.concatenate([f["occupied"] for f in frames]
                                   or [np.zeros((0, 3), dtype=np.float32)]),
        "occupied_n": np.array([len(f["occupied"]) for f in frames], dtype=np.int64),
        "upstream": np.array(fingerprint),
    }
    for t in types:
        ests = [f["parts"][t] for f in frames]
        arrays[f"{t}/n"] = np.array([len(e) for e in ests], dtype=np.int64)
        arrays[f"{t}/stamp_s"] = np.array([e.stamp_s for e in ests], dtype=np.float64)
        for name in PART_FIELDS:
            if name == "count_probabilities":
                arrays[f"{t}/{name}"] = np.array([e.count_probabilities for e in ests],
                                                 dtype=np.float64)
            else:
                empty = np.zeros((0,) if name in ("yaws_rad", "probabilities") else (0, 3))
                arrays[f"{t}/{name}"] = np.concatenate([getattr(e, name) for e in ests]
                                                       or [empty])
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    part = Path(out).with_suffix(".part.npz")
    np.savez_compressed(part, **arrays)
    part.replace(out)  # a run stopped half-way leaves no truncated cache
    return out


def oracle_parts(truth: Any, stamp_s: float, part_type: str, occupied: Any,
                 max_parts: int, min_voxels: int) -> Any:
    """The ground truth's boxes of ``part_type`` at the frame nearest ``stamp_s``, in odom,
    that hold at least ``min_voxels`` of ``occupied`` (V, 3) (the box grown by 2 cm a side),
    as the ``PartEstimates`` a perfect filter would publish (see the module's text)."""
    from chair_perception.core.boxes import points_in_box
    from chair_perception.core.parts import PartEstimates

    rows = []
    for obj in truth.objects_in_odom(truth.frame_at(stamp_s)):
        for p in obj.parts_of(part_type):
            grown = np.concatenate([p.center_m, p.size_m + 0.04, [p.yaw_rad]])
            if int(np.count_nonzero(points_in_box(occupied, grown))) >= min_voxels:
                rows.append((p.center_m, p.size_m, p.yaw_rad))
    n = len(rows)
    counts = np.zeros(max_parts + 1)
    counts[min(n, max_parts)] = 1.0
    return PartEstimates(
        part_type, float(stamp_s),
        np.array([r[0] for r in rows]).reshape(n, 3),
        np.array([r[1] for r in rows]).reshape(n, 3),
        np.array([r[2] for r in rows], dtype=np.float64),
        np.ones(n), np.full((n, 3), 0.03), counts)


def replay(job: tuple[str, list[str], int, str, str, str | None, tuple[str, ...], int]
           ) -> tuple[str, int, Any]:
    """(option, seed set, the recording's SceneScore): the verifier and the chair map of the
    option's files over the cached frames of one recording; its detect lines are written to
    ``DIR/<option>/<seed set>/<folder>+<recording>.jsonl`` when a DIR is given. The part
    types of ``job[6]`` come from the ground truth (:func:`oracle_parts`, ``job[7]`` the
    voxels a box needs)."""
    from chair_perception.core.chair_map import ChairMap, verify_stamp
    from chair_perception.core.ground_truth import load_ground_truth
    from chair_perception.core.parts import PartEstimates
    from chair_perception.core.pipeline import FrameResult
    from chair_perception.core.verification import StructureVerifier, load_shape_model
    from chair_perception.tools.detect import frame_to_json
    from chair_perception.tools.evaluate import evaluate_scene

    name, files, seed_set, bag, cached, out_dir, oracle, oracle_min_voxels = job
    cfg = configure(files, seed_set)
    truth = load_ground_truth(bag)
    verifier = StructureVerifier(cfg.verifier, load_shape_model(cfg.verifier))
    chair_map = ChairMap(cfg.chair_map)
    with np.load(cached) as npz:
        z = {k: npz[k] for k in npz.files}  # each array read once, not at every index
    types = [str(t) for t in z["types"]]
    occ_end = np.cumsum(z["occupied_n"])
    ends = {t: np.cumsum(z[f"{t}/n"]) for t in types}
    lines = []
    for k, stamp in enumerate(z["stamps"]):
        parts = {}
        for t in types:
            a, b = (ends[t][k - 1] if k else 0), ends[t][k]
            parts[t] = PartEstimates(t, float(z[f"{t}/stamp_s"][k]),
                                     *(z[f"{t}/{f}"][a:b] for f in PART_FIELDS[:-1]),
                                     z[f"{t}/count_probabilities"][k])
        a, b = (occ_end[k - 1] if k else 0), occ_end[k]
        occupied = z["occupied"][a:b].astype(np.float64)
        for t in oracle:
            m = len(z[f"{t}/count_probabilities"][k]) - 1
            parts[t] = oracle_parts(truth, float(stamp), t, occupied, m, oracle_min_voxels)
        pose = None if np.isnan(z["poses"][k]).any() else z["poses"][k]
        if z["resets"][k]:
            chair_map.reset()
        # As the graph's verifier does it: the camera of the option's mount, the map after.
        verified, chairs = verify_stamp(verifier, chair_map, parts, float(stamp), pose,
                                        occupied, voxels_expected=True)
        lines.append(frame_to_json(FrameResult(float(stamp), None, parts, verified, chairs,
                                               {})))
    if out_dir is not None:
        write_detections(out_dir, name, seed_set, bag, lines)
    return name, seed_set, evaluate_scene(Path(bag).name, lines, truth)


def check_verifier_only(files: list[str]) -> None:
    """Refuse an option whose files change anything but the verifier and the chair map."""
    base, cfg = configure([], 0), configure(files, 0)
    if dataclasses.replace(cfg, verifier=base.verifier, chair_map=base.chair_map) != base:
        raise ValueError(f"{','.join(files)} changes more than the structure_verifier "
                         "parameters; compare it with compare_options.py")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="+", help="recordings with ground_truth.json")
    ap.add_argument("--cache", type=Path, required=True, help="folder of the cached frames")
    ap.add_argument("--option", action="append", type=parse_option, default=[],
                    metavar="NAME=FILE[,FILE]", help="an option to compare (repeatable)")
    ap.add_argument("--seed-sets", type=parse_seed_sets, default=[0])
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--detections", type=Path, default=None, metavar="DIR",
                    help="keep each run's detect lines in DIR/<option>/<seed set>/")
    ap.add_argument("--oracle", default="", metavar="TYPE[,TYPE]",
                    help="diagnostic: these part types' estimates from the ground truth")
    ap.add_argument("--oracle-min-voxels", type=int, default=3,
                    help="occupied voxels a true box needs to be given (default 3)")
    args = ap.parse_args(argv)
    oracle = tuple(t.strip() for t in args.oracle.split(",") if t.strip())
    known = configure([], 0).part_types
    if any(t not in known for t in oracle) or args.oracle_min_voxels < 1:
        print(f"verifier_options: --oracle takes part types of {', '.join(known)} and "
              f"--oracle-min-voxels >= 1; got {args.oracle!r} and {args.oracle_min_voxels}",
              file=sys.stderr)
        return 2
    try:
        for _, files in args.option:
            check_verifier_only(files)
    except (OSError, ValueError) as exc:
        print(f"verifier_options: {exc}", file=sys.stderr)
        return 2
    bags = [str(b) for b in args.recordings]
    todo = []
    for s in args.seed_sets:
        fingerprint = upstream_fingerprint(s)
        for b in bags:
            out = cache_path(args.cache, s, b)
            rec = Path(b)
            newest = max((p.stat().st_mtime for p in rec.iterdir()), default=0.0) if (
                rec.is_dir()) else rec.stat().st_mtime
            if (not out.exists() or out.stat().st_mtime < newest
                    or not is_current(out, fingerprint)):
                todo.append((b, s, str(out), fingerprint))
    runs = [(SHIPPED, []), *args.option]
    out_dir = None if args.detections is None else str(args.detections)
    tasks = [(n, f, s, b, str(cache_path(args.cache, s, b)), out_dir, oracle,
              args.oracle_min_voxels) for n, f in runs for s in args.seed_sets for b in bags]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        list(pool.map(record, todo))
        results = list(pool.map(replay, tasks))
    print(table(pool_scores(results, [n for n, _ in runs], args.seed_sets)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
