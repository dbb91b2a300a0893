"""The fixed benchmark list, written as simulated recordings (``chair-perception make-suite``).

``chair-perception make-suite [--out data/suite] [--frames N] [--overwrite]`` writes one
recording a suite entry (``<out>/<name>/``: rosbag2 folder + ``ground_truth.json``) and
``<out>/suite.json`` (the list). The entries: every built-in scene (single_chair, cafeteria,
dining_set, office, no_chair) and four random rooms, all with chair designs held out of
training (``designs="heldout"``) and seeds from :data:`SUITE_SEED_BASE` on.

Seeds: ``chair-perception train`` simulates its training runs with seeds 100·i + j < 10000
(train designs) and measures its ROC on seeds 10000 + 100·i + j (held-out designs); the suite
starts at 20000, and :func:`check_disjoint` refuses a suite that shares a (scene, seed) with
either list. Frame counts: 150 frames (10 s at 15 Hz) a built-in scene, 120 a random room —
enough for the robot to come within a metre of the furniture, and about 1200 frames in all,
which ``bench`` runs through (pipeline and baseline) in a few minutes on two cores.
Deterministic: the same arguments write the same messages (see ``simulate``); an existing
recording whose entry is unchanged is kept.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

#: First seed of the suite; training uses seeds below 10000, its ROC 10000..19999.
SUITE_SEED_BASE = 20000
BUILTIN_SCENES = ("single_chair", "cafeteria", "dining_set", "office", "no_chair")
RANDOM_ROOMS = 4
BUILTIN_FRAMES = 150
RANDOM_FRAMES = 120
RATE_HZ = 15.0
DEFAULT_OUT = Path("data") / "suite"
MANIFEST = "suite.json"


@dataclass(frozen=True)
class SuiteEntry:
    """One recording of the suite."""

    name: str
    scene: str
    seed: int
    frames: int
    rate_hz: float = RATE_HZ
    designs: str = "heldout"


def suite_entries(frames: int | None = None) -> list[SuiteEntry]:
    """The fixed list; ``frames`` replaces every entry's frame count (smoke runs)."""
    out = []
    for i, scene in enumerate(BUILTIN_SCENES):
        out.append(SuiteEntry(scene, scene, SUITE_SEED_BASE + i, frames or BUILTIN_FRAMES))
    for i in range(RANDOM_ROOMS):
        seed = SUITE_SEED_BASE + len(BUILTIN_SCENES) + i
        out.append(SuiteEntry(f"random_{i}", "random", seed, frames or RANDOM_FRAMES))
    return out


def check_disjoint(entries: list[SuiteEntry]) -> None:
    """``ValueError`` if an entry's seed is one that ``train`` simulates (either list)."""
    from chair_perception.tools.train import plan_runs

    used: set[int] = set()
    for quick in (False, True):
        train, evaluation = plan_runs(quick)
        used |= {r.seed for r in train} | {r.seed for r in evaluation}
    clash = [e.name for e in entries if e.seed in used]
    if clash:
        raise ValueError(f"suite seeds of {', '.join(clash)} are used by train")


def read_manifest(suite_dir: str | Path) -> list[tuple[SuiteEntry, Path]]:
    """The entries of a written suite and their recording folders (``ValueError`` when
    ``suite_dir`` holds no ``suite.json``)."""
    root = Path(suite_dir)
    path = root / MANIFEST
    if not path.is_file():
        raise ValueError(f"{root}: no {MANIFEST} (make it with `chair-perception make-suite`)")
    doc = json.loads(path.read_text(encoding="utf-8"))
    return [(SuiteEntry(**e), root / e["name"]) for e in doc["entries"]]


def _entry_file(folder: Path) -> Path:
    return folder / "suite_entry.json"


def make_suite(out: str | Path = DEFAULT_OUT, *, frames: int | None = None,
               overwrite: bool = False, log: bool = True) -> list[tuple[SuiteEntry, Path]]:
    """Write every recording of the suite under ``out`` (kept when already there with the
    same entry, unless ``overwrite``) and the manifest; returns (entry, folder) pairs."""
    from chair_perception.tools.simulate import write_recording

    root = Path(out)
    entries = suite_entries(frames)
    check_disjoint(entries)
    root.mkdir(parents=True, exist_ok=True)
    done = []
    for e in entries:
        folder = root / e.name
        stamp = json.dumps(asdict(e), sort_keys=True)
        if (not overwrite and _entry_file(folder).is_file()
                and _entry_file(folder).read_text(encoding="utf-8") == stamp
                and (folder / "ground_truth.json").is_file()):
            if log:
                print(f"make-suite: {folder} is up to date", file=sys.stderr)
            done.append((e, folder))
            continue
        t0 = time.perf_counter()
        if folder.exists():
            for p in sorted(folder.glob("*")):
                if p.is_file():
                    p.unlink()
        write_recording(folder, scene=e.scene, seed=e.seed, frames=e.frames, rate_hz=e.rate_hz,
                        designs=e.designs, overwrite=True)
        # The bag writer refuses a folder with other files: the entry stamp goes in last.
        _entry_file(folder).write_text(stamp, encoding="utf-8")
        if log:
            print(f"make-suite: {folder}: {e.scene}, seed {e.seed}, {e.frames} frames "
                  f"at {e.rate_hz:g} Hz, {e.designs} designs ({time.perf_counter() - t0:.1f} s)",
                  file=sys.stderr)
        done.append((e, folder))
    manifest = {"entries": [asdict(e) for e, _ in done], "seed_base": SUITE_SEED_BASE,
                "note": "chair designs held out of training; seeds disjoint from train's"}
    (root / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return done


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"suite folder (default {DEFAULT_OUT})")
    parser.add_argument("--frames", type=int, default=None, metavar="N",
                        help="frames of every recording (default: 150 a built-in scene, "
                        "120 a random room)")
    parser.add_argument("--overwrite", action="store_true",
                        help="write every recording again")
    parser.add_argument("--quiet", action="store_true", help="no progress output")


def run(args: argparse.Namespace) -> int:
    if args.frames is not None and args.frames < 1:
        print(f"make-suite: --frames is {args.frames}; allowed: >= 1", file=sys.stderr)
        return 2
    try:
        done = make_suite(args.out, frames=args.frames, overwrite=args.overwrite,
                          log=not args.quiet)
    except (ValueError, OSError) as exc:
        print(f"make-suite: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    total = sum(e.frames for e, _ in done)
    print(f"make-suite: {len(done)} recordings, {total} frames -> {args.out}/{MANIFEST}")
    return 0
