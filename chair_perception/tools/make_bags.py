"""Regenerate the sample recordings in ``bags/`` from fixed seeds, identically.

Each sample is a short approach at 3 Hz with the SR-2 resolution of the first paper
(160 × 124 px), small enough to keep in the repository (all together well under 25 MB).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from chair_perception.core.camera import CameraModel
from chair_perception.tools.simulate import write_recording


@dataclass(frozen=True)
class SampleBag:
    name: str
    scene: str
    seed: int
    frames: int
    rate_hz: float = 3.0
    designs: str = "all"


#: The sample recordings: bags/<name>.
SAMPLES: tuple[SampleBag, ...] = (
    SampleBag("single_chair_short", "single_chair", 1, 34),
    SampleBag("cafeteria_short", "cafeteria", 2, 34),
)
SAMPLE_CAMERA = CameraModel(width=160, height=124)
MAX_TOTAL_BYTES = 25 * 1024 * 1024


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--output-dir", default="bags", help="folder of the sample recordings")
    parser.add_argument("--only", nargs="*", default=None,
                        help=f"names to make (default all: "
                             f"{', '.join(s.name for s in SAMPLES)})")


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def run(args: argparse.Namespace) -> int:
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    chosen = [s for s in SAMPLES if args.only is None or s.name in args.only]
    unknown = set(args.only or ()) - {s.name for s in SAMPLES}
    if unknown:
        print(f"make-bags: unknown sample(s) {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    for s in chosen:
        write_recording(out / s.name, scene=s.scene, seed=s.seed, frames=s.frames,
                        rate_hz=s.rate_hz, designs=s.designs, camera=SAMPLE_CAMERA,
                        overwrite=True)
        print(f"{out / s.name}: {s.scene}, seed {s.seed}, {s.frames} frames, "
              f"{_size(out / s.name) / 1e6:.1f} MB")
    total = sum(_size(out / s.name) for s in SAMPLES if (out / s.name).exists())
    print(f"total {total / 1e6:.1f} MB")
    if total > MAX_TOTAL_BYTES:
        print(f"make-bags: samples take {total / 1e6:.1f} MB, more than 25 MB", file=sys.stderr)
        return 1
    return 0
