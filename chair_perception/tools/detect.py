"""Run the detector over a recording without a ROS graph; one JSON line a processed cloud.

``chair-perception detect BAG --output FILE.jsonl [--params FILE] [--max-frames N]`` reads
``/camera/points`` and ``/odom`` of a rosbag2 recording (folder or bare ``.mcap``), applies the
voxel preprocessor's odometry rules (a cloud waits for odometry covering its stamp), runs
:class:`chair_perception.core.pipeline.Pipeline` on every registered cloud with the nodes'
parameter files (``config/*.yaml``, then every ``--params`` file on top), and writes::

    {"stamp": s, "chairs": [{"id": n, "position": [x, y, z], "yaw": rad, "score": s,
      "in_view": bool, "parts": [{"type": "leg", "center": [..], "size": [..], "yaw": rad,
      "probability": p}]}]}

per processed cloud, in the ``odom`` frame: the chair map after that cloud (what ``/chairs``
carries). A recording that cannot be read gives one line on stderr and exit code 2; one that
was damaged but partly read gives what could be read and exit code 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from chair_perception.core.config import from_mapping
from chair_perception.core.pipeline import (
    PREPROCESSOR_FILE,
    PREPROCESSOR_NODE,
    VERIFIER_FILE,
    VERIFIER_NODE,
    FrameResult,
    PipelineConfig,
    node_parameters,
    part_filter_file,
    part_filter_node,
)
from chair_perception.core.verification import Chair, VerifierConfig
from chair_perception.errors import (
    BagError,
    ChairPerceptionError,
    ConfigError,
)
from chair_perception.nodes.parameter_names import (
    graph_parameter_names,
    is_ros_parameter,
    nearest_hint,
)

# --------------------------------------------------------------------------- configuration


def package_config_dir() -> Path:
    """The package's ``config/`` (source tree, else the installed share directory)."""
    from chair_perception.tools.launch import config_dir

    return config_dir()


def _read_yaml(path: Path) -> Any:
    import yaml

    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read parameter file {path}: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"parameter file {path} is not valid YAML: {exc}") from exc


def _flat_keys(values: Any, prefix: str = "") -> list[str]:
    """The parameter names of a ``ros__parameters`` mapping (nested mappings joined by
    dots, as ROS 2 reads them)."""
    if not isinstance(values, dict):
        return []
    out: list[str] = []
    for key, value in values.items():
        name = f"{prefix}{key}"
        out.extend(_flat_keys(value, name + ".") if isinstance(value, dict) else [name])
    return out


def check_parameter_names(document: Any, path: str | Path,
                          known: dict[str, frozenset[str]]) -> None:
    """Raise ``ConfigError`` naming the first parameter of the parameter file ``document``
    that its node does not declare (a ``/**`` parameter: that no node of the graph
    declares), with the nearest declared name. Blocks of nodes outside the graph are left
    alone, as ROS 2 leaves them to their own nodes."""
    if not isinstance(document, dict):
        return
    every = frozenset().union(*known.values())
    for block, body in document.items():
        node = str(block).removeprefix("/**/").lstrip("/")
        if str(block) == "/**":
            node, declared = "/**", every
        elif node in known:
            declared = known[node]
        else:
            continue
        values = body.get("ros__parameters") if isinstance(body, dict) else None
        for name in _flat_keys(values):
            if name in declared or is_ros_parameter(name):
                continue
            where = "no node of the graph has" if node == "/**" else f"node {node!r} has no"
            raise ConfigError(f"parameter file {path}: {where} parameter {name!r}"
                              f"{nearest_hint(name, declared)}")


def load_pipeline_config(
    params_files: Sequence[str | Path] = (), config_dir: str | Path | None = None
) -> PipelineConfig:
    """The graph's configuration: the nodes' parameter files in ``config_dir`` (default the
    package's ``config/``; a missing file means defaults), each overridden by the blocks for
    that node in ``params_files`` (``<node>: {ros__parameters: ...}`` or ``/**``), in order.
    Raises ``ConfigError`` for unreadable files, bad values and, in ``params_files``, a
    parameter the node does not have (a typo would otherwise change nothing, silently)."""
    cdir = Path(config_dir) if config_dir is not None else package_config_dir()
    overrides = [_read_yaml(Path(p)) for p in params_files]

    def block(node: str, file_name: str) -> dict[str, Any]:
        path = cdir / file_name
        values = node_parameters(_read_yaml(path), node) if path.is_file() else {}
        for doc in overrides:
            values.update(node_parameters(doc, node))
        return values

    blocks: dict[str, dict[str, Any]] = {
        PREPROCESSOR_NODE: block(PREPROCESSOR_NODE, PREPROCESSOR_FILE),
        VERIFIER_NODE: block(VERIFIER_NODE, VERIFIER_FILE),
    }
    part_types = from_mapping(VerifierConfig, blocks[VERIFIER_NODE], strict=False).part_types
    if overrides:
        known = graph_parameter_names(part_types)
        for path, doc in zip(params_files, overrides, strict=True):
            check_parameter_names(doc, path, known)
    for t in part_types:
        blocks[part_filter_node(t)] = block(part_filter_node(t), part_filter_file(t))
    return PipelineConfig.from_node_parameters(blocks, cdir)


# --------------------------------------------------------------------------- output


def _floats(values: Any) -> list[float]:
    return [round(float(v), 6) for v in values]


def chair_to_json(chair: Chair) -> dict[str, Any]:
    """One chair in the DESIGN.md section 3 form (+ ``id``, ``in_view``)."""
    return {
        "id": int(chair.track_id),
        "position": _floats(chair.position_m),
        "yaw": round(float(chair.yaw_rad), 6),
        "score": round(float(chair.score), 6),
        "in_view": bool(chair.in_view),
        "parts": [
            {
                "type": p.part_type,
                "center": _floats(p.center_m),
                "size": _floats(p.size_m),
                "yaw": round(float(p.yaw_rad), 6),
                "probability": round(float(p.probability), 6),
            }
            for p in chair.parts
        ],
    }


def frame_to_json(result: FrameResult) -> dict[str, Any]:
    """One output line: the cloud's stamp and the chair map after it."""
    return {"stamp": float(result.stamp_s), "chairs": [chair_to_json(c) for c in result.chairs]}


# --------------------------------------------------------------------------- the run


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, help="recording: rosbag2 folder or .mcap file")
    parser.add_argument("--output", "-o", type=Path, required=True,
                        help="JSON lines file to write (one line a processed cloud)")
    parser.add_argument("--params", action="append", default=[], metavar="FILE",
                        help="parameter YAML overriding the nodes' files (repeatable)")
    parser.add_argument("--max-frames", type=int, default=0, metavar="N",
                        help="stop after N processed clouds (0 = all)")
    parser.add_argument("--config-dir", type=Path, default=None,
                        help="folder of the nodes' parameter files (default: the package's)")
    parser.add_argument("--cloud-topic", default=None, metavar="TOPIC",
                        help="the recording's PointCloud2 topic, or depth Image topic "
                             "(default /camera/points, or the recording's only PointCloud2 "
                             "topic, or without one its only depth image topic)")
    parser.add_argument("--odom-topic", default=None, metavar="TOPIC",
                        help="the recording's Odometry topic, or /tf (default /odom, or the "
                             "recording's only Odometry topic, or without one /tf's odom -> "
                             "robot transforms)")
    add_camera_mount_argument(parser)
    parser.add_argument("--static-base", action="store_true",
                        help="a recording without odometry of a camera standing still (on a "
                             "desk, a tripod): every cloud at the odom origin")
    add_threads_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def add_camera_mount_argument(parser: argparse.ArgumentParser) -> None:
    """``--camera-mount {recording,floor,parameters}``: where the camera mount comes from."""
    parser.add_argument("--camera-mount", choices=("recording", "floor", "parameters"),
                        default="recording",
                        help="recording (default): the recording's /tf_static from the robot "
                             "frame to the clouds' frame when it has one, else the "
                             "parameters, or the floor's height and tilt when the floor of "
                             "the first clouds disagrees with them by over 5 cm or 3 deg; "
                             "floor: the floor's whenever it is seen; parameters: "
                             "camera_mount_xyz/rpy of the parameter files")


def recorded_mount(bag: Path, config: PipelineConfig, tool: str, *, quiet: bool = False,
                   cloud_topic: str = "/camera/points", odom_topic: str = "/odom",
                   mode: str = "recording") -> PipelineConfig:
    """``config`` with the camera mount :func:`~chair_perception.io.tf_static.choose_mount`
    chooses for the recording (its ``/tf_static``, or the floor's); notes on stderr (the
    mount found only without ``quiet``; warnings always)."""
    from chair_perception.io.tf_static import choose_mount

    pre = config.preprocessor
    mount, notes = choose_mount(bag, pre.base_frame, pre.camera_frame, pre.camera_mount_xyz,
                                pre.camera_mount_rpy, mode, cloud_topic=cloud_topic,
                                odom_topic=odom_topic, axes=pre.cloud_axes)
    for note in notes:
        if not quiet or not note.startswith("camera mount from"):
            print(f"{tool}: {note}", file=sys.stderr)
    if mount is None:
        return config
    return config.with_camera_mount(mount.xyz, mount.rpy)


def add_threads_argument(parser: argparse.ArgumentParser) -> None:
    """``--threads N``: numba threads of the shape factors and box features (the chairs found
    do not depend on it)."""
    parser.add_argument("--threads", type=_at_least_one, default=os.cpu_count() or 1,
                        metavar="N",
                        help="numba threads for shape factors and box features (default: "
                        "the machine's CPUs; the results do not depend on it)")


def _at_least_one(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def detect(
    bag: Path,
    out: TextIO,
    config: PipelineConfig,
    *,
    max_frames: int = 0,
    progress: TextIO | None = None,
    cloud_topic: str = "/camera/points",
    odom_topic: str = "/odom",
) -> tuple[int, list[str], dict[str, int], float]:
    """Run the pipeline over ``bag``, writing JSON lines to ``out``.

    Returns (clouds processed, problems reading the bag, drops by reason, the longest
    odometry gap a dropped cloud fell into in seconds). Raises ``BagError`` when the
    recording cannot be opened or lacks the needed topics.
    """
    from chair_perception.tools.frames import FrameRunner

    runner = FrameRunner(bag, config, max_frames=max_frames, cloud_topic=cloud_topic,
                         odom_topic=odom_topic)
    processed = 0
    t_start = time.perf_counter()
    for result, _ in runner:
        out.write(json.dumps(frame_to_json(result)) + "\n")
        processed += 1
        if progress is not None and processed % 50 == 0:
            rate = processed / max(1e-9, time.perf_counter() - t_start)
            progress.write(f"detect: {processed} clouds, {len(result.chairs)} chairs "
                           f"known ({rate:.1f} clouds/s)\n")
            progress.flush()
    return processed, runner.problems, runner.drops, runner.widest_gap_s


def run(args: argparse.Namespace) -> int:
    if args.max_frames < 0:
        print("detect: --max-frames must be >= 0", file=sys.stderr)
        return 2
    try:
        config = load_pipeline_config(args.params, args.config_dir)
    except ChairPerceptionError as exc:
        print(f"detect: {exc}", file=sys.stderr)
        return 2
    config = config.with_threads(args.threads)
    if args.static_base:
        config = dataclasses.replace(config, preprocessor=dataclasses.replace(
            config.preprocessor, static_base=True))
    from chair_perception.io.bags import input_topics

    try:
        cloud_topic, odom_topic, notes = input_topics(args.bag, args.cloud_topic,
                                                      args.odom_topic)
    except BagError as exc:
        print(f"detect: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    for note in notes:
        print(f"detect: {note}", file=sys.stderr)
    if args.camera_mount != "parameters":
        config = recorded_mount(args.bag, config, "detect", quiet=args.quiet,
                                cloud_topic=cloud_topic, odom_topic=odom_topic,
                                mode=args.camera_mount)
    progress = None if args.quiet else sys.stderr
    t0 = time.perf_counter()
    try:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        with args.output.open("w", encoding="utf-8") as out:
            processed, problems, drops, widest_gap_s = detect(
                args.bag, out, config, max_frames=args.max_frames, progress=progress,
                cloud_topic=cloud_topic, odom_topic=odom_topic,
            )
    except BagError as exc:
        print(f"detect: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except ChairPerceptionError as exc:  # a model file, a parameter
        print(f"detect: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"detect: cannot write {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - t0
    dropped = ", ".join(f"{k} {v}" for k, v in sorted(drops.items())) or "none"
    if not args.quiet:
        print(f"detect: {processed} clouds in {elapsed:.1f} s "
              f"({processed / max(elapsed, 1e-9):.1f} clouds/s); dropped: {dropped}; "
              f"-> {args.output}", file=sys.stderr)
    gap_limit = config.preprocessor.max_interpolation_gap_s
    if drops.get("stale", 0) and widest_gap_s > gap_limit:
        print(f"detect: {drops['stale']} clouds fell into gaps of the odometry up to "
              f"{widest_gap_s:.3f} s long, longer than max_interpolation_gap_s "
              f"({gap_limit:g} s; slower odometry needs it raised with --params)",
              file=sys.stderr)
    if problems:
        print(f"detect: {args.bag} is damaged: {'; '.join(problems)}; "
              f"{processed} clouds could be read", file=sys.stderr)
        return 1
    return 0
