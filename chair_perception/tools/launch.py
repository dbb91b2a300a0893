"""Start the node graph described in a YAML file, each node its own process.

ROS ``launch`` is not available as a wheel, so this is the package's own small launcher. A
graph file lists the nodes; each entry names the console script (``executable``), the node
name, parameter files (relative to the graph file) and remappings::

    nodes:
      - name: camera_sim
        executable: camera_sim
        params: [camera_sim.yaml]
        source: true          # the data source; --bag replaces it by bag_player
      - name: part_filter_leg
        executable: part_filter
        params: [part_leg.yaml]
        remappings: {}        # from: to

Every node is started as ``python -m chair_perception.nodes.<executable> --ros-args -r
__node:=<name> --params-file ...`` (its own files, then any ``--params`` files: a ``/**``
block reaches every node, a block named after a node that node alone) with its output
prefixed by its name. The run ends on
Ctrl-C, at ``--duration``, when the source ends (end of the bag or of the simulated frames),
or when a node dies; then every node gets SIGINT and a grace period. A node that dies ends the
run with a message naming it and a non-zero exit code.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, TextIO

import yaml

from chair_perception.errors import ChairPerceptionError, ConfigError
from chair_perception.io.tf_names import TF_TOPIC, TF_TYPE

PACKAGE_CONFIG = Path(__file__).resolve().parents[2] / "config"
#: How long the nodes have to stop on SIGINT before SIGTERM: longer than a node's own stop
#: deadline (``nodes.common.STOP_DEADLINE_S``), after which it ends itself.
_STOP_GRACE_S = 15.0
#: With --bag: the longest the player waits for the nodes to subscribe before it plays.
BAG_WAIT_S = 120.0
_DRAIN_S = 3.0


def config_dir() -> Path:
    """The package's ``config/`` folder: the source tree's, else the installed share one."""
    if PACKAGE_CONFIG.is_dir():
        return PACKAGE_CONFIG
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("chair_perception")) / "config"
    except Exception as exc:  # any failure means "not installed"
        raise ConfigError("cannot find the chair_perception config directory") from exc


@dataclasses.dataclass
class NodeSpec:
    """One process of the graph."""

    name: str
    executable: str
    params: list[Path]
    remappings: dict[str, str]
    source: bool = False
    extra: list[str] = dataclasses.field(default_factory=list)

    def command(self) -> list[str]:
        cmd = [sys.executable, "-u", "-m", f"chair_perception.nodes.{self.executable}",
               "--ros-args", "-r", f"__node:={self.name}"]
        for p in self.params:
            cmd += ["--params-file", str(p)]
        for src, dst in self.remappings.items():
            cmd += ["-r", f"{src}:={dst}"]
        return cmd + self.extra


def load_graph(path: Path) -> list[NodeSpec]:
    """Read a graph YAML file; raises ConfigError with what is wrong."""
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read graph file {path}: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"graph file {path} is not valid YAML: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("nodes"), list):
        raise ConfigError(f"graph file {path} must have a 'nodes' list")
    specs: list[NodeSpec] = []
    names: set[str] = set()
    for i, entry in enumerate(data["nodes"]):
        if not isinstance(entry, dict) or "executable" not in entry:
            raise ConfigError(f"graph file {path}: node {i} needs an 'executable'")
        name = str(entry.get("name", entry["executable"]))
        if name in names:
            raise ConfigError(f"graph file {path}: node name {name!r} appears twice")
        names.add(name)
        params = [path.parent / str(p) for p in entry.get("params", [])]
        for p in params:
            if not p.is_file():
                raise ConfigError(f"graph file {path}: parameter file {p} of {name} not found")
        remaps = entry.get("remappings") or {}
        if not isinstance(remaps, dict):
            raise ConfigError(f"graph file {path}: remappings of {name} must be a mapping")
        specs.append(
            NodeSpec(
                name=name,
                executable=str(entry["executable"]),
                params=params,
                remappings={str(k): str(v) for k, v in remaps.items()},
                source=bool(entry.get("source", False)),
            )
        )
    if not specs:
        raise ConfigError(f"graph file {path} lists no nodes")
    return specs


def plan(args: argparse.Namespace) -> list[NodeSpec]:
    """The processes to start for these command-line arguments."""
    graph = Path(args.graph) if args.graph else config_dir() / "graph.yaml"
    specs = load_graph(graph)
    sim_time = ["-p", "use_sim_time:=true"]
    inputs = (CLOUD_TOPIC, ODOM_TOPIC)  # the recording's cloud and odometry topics
    if args.bag:
        if getattr(args, "depth_topic", None):
            raise ConfigError("--depth-topic is for a robot (--live); a recording's depth "
                              "images are found without it, or named with --cloud-topic")
        bag = Path(args.bag)
        if not bag.exists():
            raise ConfigError(f"bag {bag} does not exist")
        specs = [s for s in specs if not s.source]
        player_params = [p for p in [graph.parent / "bag_player.yaml"] if p.is_file()]
        # The nodes load their compiled kernels before they subscribe; the player starts
        # once every node of the graph subscribes to something and the graph's inputs have
        # a subscriber (at most BAG_WAIT_S), not into the warm-up.
        extra = ["-p", f"bag:={bag.resolve()}", "-p", f"rate:={float(args.rate)}",
                 "-p", f"wait_for_subscribers_s:={BAG_WAIT_S}"]
        if args.loop:
            extra += ["-p", "loop:=true"]
        inputs = _bag_inputs(bag, args)
        extra += _player_inputs(bag, *inputs)
        nodes = [s.name for s in specs]  # the player waits for these, and the recorder
        # ... and for a subscriber on the graph's inputs, not on every recorded topic (a
        # recording of another robot has topics no node takes, and on a full ROS install
        # the player replays /tf and /tf_static, which no node of the graph takes either).
        topics = [CLOUD_TOPIC, ODOM_TOPIC]
        verified = any(s.executable == "structure_verifier" for s in specs)
        if args.record:
            nodes.append("recorder")
            # ... until it records the chairs: it subscribes to a topic once it has seen
            # the topic's publisher, a poll or two after the verifier is up.
            if verified:
                topics.append("/chairs")
        # ... and until every node of the graph has its inputs matched by their
        # publishers: a first part table published before the verifier's subscription
        # matched was lost to it, and the first cloud's answer with it.
        graph_nodes = [s.name for s in specs if s.executable in MATCHED_NODES]
        extra += ["-p", f"wait_for_nodes:=[{','.join(nodes)}]",
                  "-p", f"wait_for_topics:=[{','.join(topics)}]",
                  "-p", f"wait_for_inputs_of:=[{','.join(graph_nodes)}]",
                  "-p", "wait_for_every_topic:=false"]
        if verified and not getattr(args, "realtime", False):
            # Each cloud waits for the graph's /chairs of the one before: a replay loses
            # no cloud on a machine slower than the recording (--realtime: as ros2 bag play).
            extra += ["-p", "pace_topic:=/chairs"]
            pre = next((s for s in specs if s.executable == "voxel_preprocessor"), None)
            reach = None if pre is None else _parameter(pre, "max_extrapolation_s", None)
            if isinstance(reach, int | float) and 0.0 <= reach <= 10.0:
                # ... but not for a cloud past the preprocessor's reach of the odometry.
                extra += ["-p", f"pace_extrapolation_s:={float(reach)}"]
        specs.insert(0, NodeSpec("bag_player", "bag_player", player_params, {}, True, extra))
    elif getattr(args, "live", False):
        for flag, given in (("--loop", args.loop), ("--rate", args.rate != 1.0),
                            ("--seed", args.seed is not None),
                            ("--camera-mount", getattr(args, "camera_mount", "recording")
                             != "recording")):
            if given:
                raise ConfigError(f"{flag} is for a recording or the simulator; a live graph "
                                  "runs at the robot's pace with the parameter files' mount")
        if _topic(args, "odom_topic", ODOM_TOPIC) == TF_TOPIC:
            raise ConfigError(f"--odom-topic {TF_TOPIC}: a live graph takes nav_msgs/Odometry "
                              f"(this install has no tf2_msgs to read {TF_TOPIC} with); "
                              f"odometry from {TF_TOPIC} is for recordings (--bag)")
        specs = [s for s in specs if not s.source]  # the mount: the parameter files'
        for s in specs:
            s.extra += _live_remaps(args)
            if s.executable == "voxel_preprocessor":
                s.extra += _live_depth(args)
    else:
        for name in ("cloud_topic", "odom_topic", "depth_topic"):
            if getattr(args, name, None):
                raise ConfigError(f"--{name.replace('_', '-')} is for a recording (--bag) "
                                  "or a robot (--live); the simulator publishes the graph's "
                                  "own topics")
        for s in specs:
            if s.source:
                if args.scene:
                    s.extra += ["-p", f"scene:={args.scene}"]
                if args.seed is not None:
                    s.extra += ["-p", f"seed:={int(args.seed)}"]
                if args.rate != 1.0:
                    s.extra += ["-p", f"real_time_factor:={float(args.rate)}"]
    live = bool(getattr(args, "live", False))
    if live and not getattr(args, "use_sim_time", False):
        sim_time = []  # a robot's own clock
    elif getattr(args, "use_sim_time", False) and not live:
        raise ConfigError("--use-sim-time is for a robot (--live); the simulator and the bag "
                          "player run the graph on /clock already")
    for s in specs:
        if not s.source:
            s.extra += sim_time
        if getattr(args, "static_base", False) and s.executable in STATIC_BASE_NODES:
            s.extra += ["-p", "static_base:=true"]
    if args.record:
        out = Path(args.record)
        specs.append(
            NodeSpec("recorder", "recorder", [], {}, False,
                     ["-p", f"output:={out.resolve()}", *sim_time,
                      *(_live_recorder_topics(args) if live else [])])
        )
    overrides = [Path(p) for p in getattr(args, "params", None) or []]
    for path in overrides:
        if not path.is_file():
            raise ConfigError(f"parameter file {path} does not exist")
    if overrides:
        _check_override_names(overrides, specs)
    for s in specs:
        s.params += overrides  # after the node's own files: later files win
    mount_mode = getattr(args, "camera_mount", "recording")
    if args.bag and mount_mode != "parameters":
        _use_recorded_mount(Path(args.bag), specs, *inputs, mode=mount_mode)
    return specs


#: The graph's inputs (DESIGN.md's topic contract), as the bag player publishes them.
CLOUD_TOPIC = "/camera/points"
ODOM_TOPIC = "/odom"
#: What the graph's nodes publish (besides ``/parts/<type>...``): a recording of an earlier
#: run (``make demo``, ``launch --record``) holds them, and the graph publishes them anew.
GRAPH_OUTPUTS = frozenset({"/voxels", "/voxels/markers", "/chairs", "/chairs/markers",
                           "/diagnostics"})


def graph_output(topic: str) -> bool:
    """A topic the graph's nodes publish (``GRAPH_OUTPUTS``, every ``/parts/...`` topic)."""
    return topic in GRAPH_OUTPUTS or topic.startswith("/parts/")


def _topic(args: argparse.Namespace, name: str, default: str) -> str:
    value = getattr(args, name, None) or default
    return "/" + value.lstrip("/")


def _live_remaps(args: argparse.Namespace) -> list[str]:
    """``-r`` rules that give a live graph's nodes the robot's topics for the inputs."""
    out = []
    for name, topic in (("cloud_topic", CLOUD_TOPIC), ("odom_topic", ODOM_TOPIC)):
        if getattr(args, name, None):
            given = _topic(args, name, topic)
            if given != topic:
                out += ["-r", f"{topic}:={given}"]
    return out


def _depth_topics(args: argparse.Namespace) -> tuple[str, str] | None:
    """``--depth-topic``: the robot's depth image topic and its camera_info beside it."""
    if not getattr(args, "depth_topic", None):
        return None
    if getattr(args, "cloud_topic", None):
        raise ConfigError("--depth-topic and --cloud-topic: the clouds come from one of them")
    from chair_perception.io.depth_image import camera_info_beside

    image = _topic(args, "depth_topic", "")
    return image, camera_info_beside(image)


def _live_depth(args: argparse.Namespace) -> list[str]:
    """The preprocessor's parameter and remaps for the robot's depth images (none without
    ``--depth-topic``)."""
    depth = _depth_topics(args)
    if depth is None:
        return []
    return ["-p", "depth_images:=true", "-r", f"/camera/depth/image:={depth[0]}",
            "-r", f"/camera/depth/camera_info:={depth[1]}"]


def _live_recorder_topics(args: argparse.Namespace) -> list[str]:
    """The recorder's ``topics`` (and ``odom_topic``) with the robot's input topics in place
    of the graph's: it records what it finds on the graph under the names it has there."""
    from chair_perception.nodes.recorder import DEFAULT_TOPICS

    names = {CLOUD_TOPIC: _topic(args, "cloud_topic", CLOUD_TOPIC),
             ODOM_TOPIC: _topic(args, "odom_topic", ODOM_TOPIC)}
    depth = _depth_topics(args)
    if all(k == v for k, v in names.items()) and depth is None:
        return []
    topics = [names.get(t, t) for t in DEFAULT_TOPICS]
    if depth is not None:  # the robot's images in place of the clouds it does not publish
        topics = [t for t in topics if t != CLOUD_TOPIC] + list(depth)
    return ["-p", f"topics:=[{','.join(topics)}]", "-p", f"odom_topic:={names[ODOM_TOPIC]}"]


def _bag_inputs(bag: Path, args: argparse.Namespace) -> tuple[str, str]:
    """The recording's cloud and odometry topics: ``--cloud-topic`` / ``--odom-topic``, else
    the contract's names, else the recording's only topic of each type (printed);
    ``ConfigError`` when it cannot be told."""
    from chair_perception.io.bags import input_topics

    given = [None if not getattr(args, n, None) else _topic(args, n, "")
             for n in ("cloud_topic", "odom_topic")]
    try:
        cloud_topic, odom_topic, notes = input_topics(bag, given[0], given[1])
    except ChairPerceptionError as exc:
        raise ConfigError(" ".join(str(exc).split())) from exc
    for note in notes:
        print(f"launch: {note}", file=sys.stderr)
    return cloud_topic, odom_topic


def _player_inputs(bag: Path, cloud_topic: str, odom_topic: str) -> list[str]:
    """The player's parameters that play a recording's clouds and odometry on the graph's
    input topics. ``remap``: ``cloud_topic:=/camera/points`` and ``odom_topic:=/odom``
    where they differ, and a recorded topic of the graph's input name that is not the input
    moves aside to ``/recorded/<name>`` (two streams never share a topic). The graph's own
    outputs in a recording of an earlier run (``graph_output``) are not played (``topics``:
    the rest): the nodes publish them again, and a recorder would take both. An input the
    player makes instead: depth images as clouds (``cloud_from_depth``, with the camera_info
    beside them), ``/tf`` as odometry (``odom_from_tf``). Raises ``ConfigError`` when the
    recording lacks either topic or holds it with another type."""
    from chair_perception.io.bags import BagReader
    from chair_perception.io.depth_image import CAMERA_INFO_TYPE, IMAGE_TYPE, camera_info_topic
    from chair_perception.io.tf_odometry import first_tf_pose

    wanted = ((cloud_topic, CLOUD_TOPIC, "sensor_msgs/msg/PointCloud2", IMAGE_TYPE),
              (odom_topic, ODOM_TOPIC, "nav_msgs/msg/Odometry", TF_TYPE))
    try:
        with BagReader(bag, typestore_types=True) as reader:
            recorded = dict(reader.topics)
    except ChairPerceptionError as exc:
        if all(src == dst for src, dst, _, _ in wanted):
            return []  # the graph's own names: the player says what is wrong with it
        raise ConfigError(f"cannot read the topics of {bag}: {exc}") from exc
    remap, made = [], []
    for src, dst, type_name, made_from in wanted:
        if src not in recorded:
            raise ConfigError(f"{bag}: no {src} topic (has {', '.join(sorted(recorded))})")
        if recorded[src] == made_from and (made_from != TF_TYPE or src == TF_TOPIC):
            # the player makes the input from it (odometry from /tf alone, not /tf_static)
            if made_from == IMAGE_TYPE:
                if camera_info_topic(recorded, src) is None:
                    raise ConfigError(f"{bag}: {src} holds images but the recording has no "
                                      f"{CAMERA_INFO_TYPE} topic beside it (or a single "
                                      "one) for their intrinsics")
                made += ["-p", f"cloud_from_depth:={src}",
                         "-p", f"cloud_from_depth_topic:={dst}"]
            else:
                if first_tf_pose(bag) is None:
                    raise ConfigError(f"{bag}: {TF_TOPIC} has no odom -> robot frame "
                                      "transform in its first 5000 messages to take the "
                                      "odometry from")
                made += ["-p", f"odom_from_tf:={dst}"]
            if dst in recorded:
                remap.append(f"{dst}:=/recorded{dst}")
            continue
        if recorded[src] != type_name:
            raise ConfigError(f"{bag}: {src} holds {recorded[src]}, not {type_name}")
        if src != dst:
            remap.append(f"{src}:={dst}")
            if dst in recorded:
                remap.append(f"{dst}:=/recorded{dst}")
    if remap:
        made += ["-p", f"remap:=[{','.join(repr(r) for r in remap)}]"]
    outputs = sorted(t for t in recorded if graph_output(t) and t not in (cloud_topic, odom_topic))
    if outputs:
        played = sorted(t for t in recorded if t not in outputs)
        made += ["-p", f"topics:=[{','.join(repr(t) for t in played)}]"]
        print(f"launch: not playing the recording's {', '.join(outputs)}: the graph publishes "
              "them again", file=sys.stderr)
    return made


def _check_override_names(overrides: list[Path], specs: list[NodeSpec]) -> None:
    """Refuse a ``--params`` file that names a parameter its node (or, in ``/**``, every node)
    lacks, as ``detect`` does; the nodes would ignore it."""
    from chair_perception.nodes.parameter_names import graph_parameter_names
    from chair_perception.tools.detect import check_parameter_names

    types = [s.name.removeprefix("part_filter_") for s in specs
             if s.executable == "part_filter" and s.name.startswith("part_filter_")]
    known = graph_parameter_names(types)
    for path in overrides:
        try:
            document = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"parameter file {path} cannot be read: {exc}") from exc
        check_parameter_names(document, path, known)


#: Nodes that use the camera mount (they must agree; the recorder writes it as /tf_static).
MOUNT_NODES = ("voxel_preprocessor", "structure_verifier", "recorder")
#: The nodes that say on /diagnostics which inputs no publisher has matched yet.
MATCHED_NODES = ("voxel_preprocessor", "part_filter", "structure_verifier")
#: The nodes that take odometry, and stand the robot still with ``--static-base``.
STATIC_BASE_NODES = ("voxel_preprocessor", "structure_verifier")


def _frame_parameter(spec: NodeSpec, name: str, default: str) -> str:
    """A frame name from a node's parameter files (the last one that sets it); a file that
    cannot be read is left to the node to report."""
    value = _parameter(spec, name, default)
    return value if isinstance(value, str) else default


def _parameter(spec: NodeSpec, name: str, default: Any) -> Any:
    """A parameter from a node's parameter files (the last one that sets it), else
    ``default``; a file that cannot be read is left to the node to report."""
    from chair_perception.core.pipeline import node_parameters

    value = default
    for path in spec.params:
        try:
            params = node_parameters(yaml.safe_load(path.read_text()), spec.name)
        except (OSError, yaml.YAMLError, ConfigError):
            continue
        if name in params:
            value = params[name]
    return value


def _mount_parameter(spec: NodeSpec, name: str, default: tuple[float, ...]
                     ) -> tuple[float, ...]:
    value = _parameter(spec, name, default)
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        return default  # the node refuses it, with its own message
    return out if len(out) == 3 else default


def _use_recorded_mount(bag: Path, specs: list[NodeSpec], cloud_topic: str = CLOUD_TOPIC,
                        odom_topic: str = ODOM_TOPIC, mode: str = "recording") -> None:
    """Give the mount nodes the recording's camera mount (its ``/tf_static``, to the frame
    of the clouds on ``cloud_topic``, or the floor's: ``choose_mount`` with ``mode``), if it
    has one; the parameter files' mount otherwise. Prints which."""
    from chair_perception.io.tf_static import choose_mount

    pre = next((s for s in specs if s.executable == "voxel_preprocessor"), None)
    if pre is None:
        return
    mount, notes = choose_mount(
        bag, _frame_parameter(pre, "base_frame", "base_link"),
        _frame_parameter(pre, "camera_frame", "camera_optical_frame"),
        _mount_parameter(pre, "camera_mount_xyz", (0.0, 0.0, 1.1)),
        _mount_parameter(pre, "camera_mount_rpy", (0.0, 0.2618, 0.0)), mode,
        cloud_topic=cloud_topic, odom_topic=odom_topic,
        axes=_frame_parameter(pre, "cloud_axes", "auto"))
    for note in notes:
        print(f"launch: {note}", file=sys.stderr)
    if mount is None:
        return

    def overrides(parameters: dict[str, list[float]]) -> list[str]:
        out = []
        for name, values in parameters.items():
            out += ["-p", f"{name}:=[{', '.join(f'{v:.9f}' for v in values)}]"]
        return out

    for s in specs:
        if s.executable in MOUNT_NODES and s.executable != "recorder":
            s.extra += overrides(mount.parameters())
        if s.executable == "voxel_preprocessor":  # the frame the mount is for
            s.extra += ["-p", f"camera_frame:={mount.camera_frame}"]
        if s.executable == "recorder":
            # Its /tf_static names the frames the mount joins, with the pose of the clouds'
            # own frame (axes and all), so that Foxglove places the recorded clouds.
            s.extra += ["-p", f"base_frame:={mount.base_frame}",
                        "-p", f"camera_frame:={mount.camera_frame}",
                        *overrides(mount.frame_parameters())]


class _Process:
    def __init__(self, spec: NodeSpec, env: dict[str, str], out: TextIO) -> None:
        self.spec = spec
        self.proc = subprocess.Popen(
            spec.command(),
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            bufsize=1,
            start_new_session=True,  # our Ctrl-C is forwarded by us, once, in order
        )
        self._thread = threading.Thread(target=self._pump, args=(out,), daemon=True)
        self._thread.start()

    def _pump(self, out: TextIO) -> None:
        if self.proc.stdout is None:  # Popen(stdout=PIPE) always gives one
            return
        for line in self.proc.stdout:
            out.write(f"[{self.spec.name}] {line}" if line.endswith("\n") else
                      f"[{self.spec.name}] {line}\n")
            out.flush()

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def join_output(self) -> None:
        self._thread.join(timeout=2.0)


def run_graph(
    specs: list[NodeSpec],
    *,
    duration_s: float | None,
    domain_id: int | None,
    out: TextIO = sys.stdout,
) -> int:
    """Start every node, wait for the end of the run, stop them all; returns the exit code."""
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    stop = threading.Event()
    reason = {"text": ""}

    def on_signal(signum: int, _frame: Any) -> None:
        reason["text"] = reason["text"] or f"signal {signal.Signals(signum).name}"
        stop.set()

    old_int = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
    procs: list[_Process] = []
    failed: list[str] = []
    try:
        for spec in specs:
            procs.append(_Process(spec, env, out))
        out.write(f"[launch] started {len(procs)} nodes: "
                  f"{', '.join(p.spec.name for p in procs)}\n")
        out.flush()
        t_end = None if duration_s is None else time.monotonic() + duration_s
        while not stop.is_set():
            if t_end is not None and time.monotonic() >= t_end:
                reason["text"] = f"time limit of {duration_s:g} s"
                break
            ended = [p for p in procs if p.proc.poll() is not None]
            done = False
            for p in ended:
                code = p.proc.returncode
                if p.spec.source and code == 0:
                    reason["text"] = f"{p.spec.name} finished"
                    time.sleep(_DRAIN_S)  # let the last frames through the pipeline
                    done = True
                else:
                    failed.append(f"{p.spec.name} exited with code {code}")
                    reason["text"] = failed[-1]
                    done = True
            if done:
                break
            stop.wait(0.2)
    finally:
        out.write(f"[launch] stopping ({reason['text'] or 'done'})\n")
        out.flush()
        for p in procs:
            p.signal(signal.SIGINT)
        deadline = time.monotonic() + _STOP_GRACE_S
        for p in procs:
            try:
                p.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.signal(signal.SIGTERM)
                try:
                    p.proc.wait(timeout=3.0)
                except subprocess.TimeoutExpired:
                    p.signal(signal.SIGKILL)
                    p.proc.wait()
                failed.append(f"{p.spec.name} did not stop on SIGINT")
        for p in procs:
            p.join_output()
            code = p.proc.returncode
            if code not in (0, -signal.SIGINT) and not any(
                f.startswith(p.spec.name + " ") for f in failed
            ):
                failed.append(f"{p.spec.name} exited with code {code} while stopping")
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
    if failed:
        for f in failed:
            out.write(f"[launch] error: {f}\n")
        out.flush()
        return 1
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("graph", nargs="?", help="graph YAML (default: config/graph.yaml)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--bag", help="replay this recording instead of running the simulator")
    src.add_argument("--scene", help="simulator scene (single_chair, cafeteria, ...)")
    src.add_argument("--live", action="store_true",
                     help="neither simulator nor recording: the graph on a running robot's "
                          "camera and odometry (--cloud-topic / --odom-topic name them if "
                          "not /camera/points and /odom; the camera mount from the "
                          "parameter files; until Ctrl-C or --duration)")
    parser.add_argument("--use-sim-time", action="store_true",
                        help="with --live: every node on /clock (a robot in a simulator)")
    parser.add_argument("--static-base", action="store_true",
                        help="no odometry: the camera stands still at the odom origin (on a "
                             "desk, a tripod); for --live or a recording without /odom")
    parser.add_argument("--seed", type=int, help="simulator seed")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="playback rate of the bag, or real-time factor of the simulator")
    parser.add_argument("--loop", action="store_true", help="loop the bag")
    parser.add_argument("--realtime", action="store_true",
                        help="with --bag: play on the recording's clock whatever the graph "
                        "does, as ros2 bag play (the graph drops the clouds it cannot keep "
                        "up with); without it each cloud waits until the graph has published "
                        "/chairs for the one before")
    parser.add_argument("--duration", type=float, help="stop after this many seconds")
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for every node (0-232)")
    parser.add_argument("--record", metavar="OUT", help="record what the graph publishes to MCAP")
    parser.add_argument("--params", action="append", default=[], metavar="FILE",
                        help="parameter YAML given to every node after its own files, as "
                             "detect --params takes it (repeatable)")
    parser.add_argument("--camera-mount", choices=("recording", "floor", "parameters"),
                        default="recording",
                        help="with --bag: the recording's /tf_static mount (default, when it "
                             "has base_link -> the clouds' frame; else the parameter files', "
                             "or the floor's height and tilt where the floor disagrees with "
                             "them), the floor's, or the parameter files'")
    parser.add_argument("--cloud-topic", metavar="TOPIC", default=None,
                        help="with --bag: the recording's PointCloud2 topic (or depth "
                             f"Image topic), played as {CLOUD_TOPIC} (default {CLOUD_TOPIC}, "
                             "or the recording's only PointCloud2 topic, or without one its "
                             "only depth image topic); with --live: the robot's, remapped")
    parser.add_argument("--depth-topic", metavar="TOPIC", default=None,
                        help="with --live: the robot's depth image topic (sensor_msgs/Image "
                             "16UC1 or 32FC1, its camera_info beside it), taken in place of "
                             "a PointCloud2 topic")
    parser.add_argument("--odom-topic", metavar="TOPIC", default=None,
                        help=f"with --bag: the recording's Odometry topic (or /tf), played "
                             f"as {ODOM_TOPIC} (default {ODOM_TOPIC}, or the recording's only "
                             "Odometry topic, or without one /tf's odom -> robot transforms); "
                             "with --live: the robot's, remapped")


def run(args: argparse.Namespace) -> int:
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise ConfigError(f"--domain-id is {args.domain_id}; allowed: 0 to 232")
    if args.duration is not None and args.duration <= 0:
        raise ConfigError(f"--duration is {args.duration}; allowed: > 0")
    if args.rate <= 0:
        raise ConfigError(f"--rate is {args.rate}; allowed: > 0")
    specs = plan(args)
    return run_graph(specs, duration_s=args.duration, domain_id=args.domain_id)
