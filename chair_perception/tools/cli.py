"""``chair-perception <verb>``: the one command-line entry point.

Each verb lives in its own module of ``chair_perception.tools`` with ``add_arguments(parser)``
and ``run(args) -> int``; only the module of the verb being run is imported, so ``--help`` is
quick and a verb's heavy imports (rclpy, numba, matplotlib) cost nothing to the others.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from chair_perception import __version__
from chair_perception.errors import ChairPerceptionError

#: verb -> (module in chair_perception.tools, one-line help)
VERBS: dict[str, tuple[str, str]] = {
    "launch": ("launch", "start the node graph (simulator or bag) as separate processes"),
    "simulate": ("simulate", "write a simulated recording with its ground truth"),
    "make-bags": ("make_bags", "regenerate the sample recordings in bags/ from fixed seeds"),
    "play": ("play", "replay a recording on its topics with /clock (like ros2 bag play)"),
    "record": ("record", "record what the graph publishes to MCAP"),
    "detect": ("detect", "run the detector over a recording without a ROS graph (JSON lines)"),
    "train": ("train", "train the part classifiers on simulated recordings"),
    "learn-shape": ("learn_shape", "learn the implicit shape model from training chairs"),
    "evaluate": ("evaluate", "score detections against the simulator's ground truth"),
    "bench-voxels": ("bench_voxels", "benchmark registration, voxels and shape factors"),
    "evaluate-parts": ("evaluate_parts", "score the part filters against the ground truth"),
    "bench-filter": ("bench_filter", "benchmark one part-filter step on simulated frames"),
    "bench": ("bench", "benchmark the whole offline pipeline against a plain baseline"),
    "plot": ("plot", "draw P(R=r) over time, snapshots and ROC curves as PNG"),
    "make-suite": ("suite", "write the benchmark suite of simulated recordings"),
    "experiments": ("experiments", "re-run the papers' experiments in simulation, with plots"),
}


def _top_parser() -> argparse.ArgumentParser:
    epilog = "verbs:\n" + "\n".join(f"  {v:<14}{h}" for v, (_, h) in VERBS.items())
    parser = argparse.ArgumentParser(
        prog="chair-perception",
        description="Find chairs with a noisy time-of-flight camera on a moving robot.",
        epilog=epilog + "\n\n`chair-perception VERB --help` tells the options of a verb.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("verb", nargs="?", choices=sorted(VERBS), metavar="VERB")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one verb; returns its exit code (2 for bad input, with a one-line message)."""
    args = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    if not args or args[0].startswith("-"):
        top.parse_args(args)  # --help / --version exit here
        top.print_help()
        return 2
    verb = args[0]
    if verb not in VERBS:
        top.error(f"unknown verb {verb!r}; known: {', '.join(VERBS)}")
    module_name, help_text = VERBS[verb]
    module = importlib.import_module(f"chair_perception.tools.{module_name}")
    parser = argparse.ArgumentParser(
        prog=f"chair-perception {verb}",
        description=(module.__doc__ or help_text).strip().splitlines()[0],
    )
    module.add_arguments(parser)
    ns = parser.parse_args(args[1:])
    try:
        return int(module.run(ns) or 0)
    except ChairPerceptionError as exc:
        print(f"chair-perception {verb}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
