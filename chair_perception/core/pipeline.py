"""The whole detector in one process: what the node graph computes, frame by frame.

``voxel_preprocessor → part_filter (one a part type) → structure_verifier (+ chair map)``,
with the same configuration (the nodes' parameter blocks) and, between the stages, the same
float32 round trips the topics impose (``/voxels`` and ``/parts/<type>`` are float32 point
clouds), so that the offline result equals the graph's on the same recording:

- the part filters see ``VoxelFrame.to_float32_roundtrip()`` (what ``/voxels`` carries);
- each part filter draws from ``numpy.random.default_rng(seed)`` with the ``seed`` parameter of
  its own block, as its node does;
- the verifier sees ``PartEstimates.to_float32_roundtrip()`` (what ``/parts/<type>`` carries),
  and the chair map's occlusion test the float32 voxel centres (the x, y, z of ``/voxels``).

:class:`CloudRegistrar` applies the preprocessor node's odometry rules to a recording: a cloud
waits for odometry covering its stamp (at most ``odom_timeout_s`` of recording time, at most
``max_pending_clouds`` clouds), and is dropped when the odometry around its stamp has a gap.

This module reads no files but the models; parameter files are parsed by the tools (YAML), and
handed in as mappings of node name to ``ros__parameters``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from chair_perception.core.chair_map import ChairMap, ChairMapConfig
from chair_perception.core.config import from_mapping
from chair_perception.core.odometry import OdometryBuffer
from chair_perception.core.parts import PartEstimates
from chair_perception.core.preprocess import Preprocessor, PreprocessorConfig
from chair_perception.core.shape_model import ShapeModel
from chair_perception.core.stamps import StampGuard
from chair_perception.core.verification import (
    Chair,
    StructureVerifier,
    VerifierConfig,
    load_shape_model,
)
from chair_perception.core.voxels import VoxelFrame
from chair_perception.errors import ConfigError, ModelError

#: Node names of the graph (config/graph.yaml) and the parameter file of each.
PREPROCESSOR_NODE = "voxel_preprocessor"
VERIFIER_NODE = "structure_verifier"
PREPROCESSOR_FILE = "voxel_preprocessor.yaml"
VERIFIER_FILE = "structure_verifier.yaml"


def part_filter_node(part_type: str) -> str:
    """Node name of the filter of ``part_type`` (``part_filter_leg``)."""
    return f"part_filter_{part_type}"


def part_filter_file(part_type: str) -> str:
    """Parameter file of the filter of ``part_type`` (``part_leg.yaml``)."""
    return f"part_{part_type}.yaml"


def node_parameters(document: Any, node_name: str) -> dict[str, Any]:
    """The ``ros__parameters`` that a ROS 2 parameter file ``document`` (parsed YAML) gives to
    node ``node_name``: the ``/**`` block first, then the node's own block (``name``,
    ``/name`` or ``/**/name``), later keys winning. Raises ``ConfigError`` when the document
    is not a mapping of mappings with ``ros__parameters``."""
    if document is None:
        return {}
    if not isinstance(document, Mapping):
        raise ConfigError("a parameter file must map node names to {ros__parameters: {...}}")
    out: dict[str, Any] = {}
    for key in ("/**", node_name, f"/{node_name}", f"/**/{node_name}"):
        block = document.get(key)
        if block is None:
            continue
        if not isinstance(block, Mapping) or not isinstance(
            block.get("ros__parameters", {}), Mapping
        ):
            raise ConfigError(f"parameter file block {key!r} must hold 'ros__parameters: {{}}'")
        out.update(block.get("ros__parameters") or {})
    return out


@dataclass(frozen=True)
class PipelineConfig:
    """The configuration of every stage, as the graph's nodes hold it.

    ``part_filters`` are in the order of ``verifier.part_types``; ``config_dir`` is where
    relative model paths resolve (the package's ``config/``).
    """

    preprocessor: PreprocessorConfig
    part_filters: tuple[Any, ...]  # PartFilterConfig, one a part type
    verifier: VerifierConfig
    chair_map: ChairMapConfig
    config_dir: str = ""

    @property
    def part_types(self) -> tuple[str, ...]:
        return tuple(c.part_type for c in self.part_filters)

    def with_threads(self, threads: int) -> PipelineConfig:
        """The same configuration computing shape factors and box features on ``threads``
        numba threads (one process with the machine to itself; the results do not change)."""
        n = max(1, int(threads))
        pre = dataclasses.replace(self.preprocessor, shape_factor_threads=n)
        filters = tuple(dataclasses.replace(f, feature_threads=n) for f in self.part_filters)
        return dataclasses.replace(self, preprocessor=pre, part_filters=filters)

    def with_camera_mount(self, xyz: Sequence[float], rpy: Sequence[float]) -> PipelineConfig:
        """The same configuration with another camera mount (the preprocessor's and the
        chair map's, which must agree)."""
        m_xyz = tuple(float(v) for v in xyz)
        m_rpy = tuple(float(v) for v in rpy)
        return dataclasses.replace(
            self,
            preprocessor=dataclasses.replace(self.preprocessor, camera_mount_xyz=m_xyz,
                                             camera_mount_rpy=m_rpy),
            chair_map=dataclasses.replace(self.chair_map, camera_mount_xyz=m_xyz,
                                          camera_mount_rpy=m_rpy))

    @staticmethod
    def from_node_parameters(
        blocks: Mapping[str, Mapping[str, Any]], config_dir: str | Path = ""
    ) -> PipelineConfig:
        """Build from node name -> parameters (see :func:`node_parameters`).

        The verifier's ``part_types`` name the part filter nodes (``part_filter_<type>``).
        Keys a stage does not know are ignored (a ``/**`` block reaches every node).
        """
        from chair_perception.core.particle_filter import PartFilterConfig

        pre = from_mapping(PreprocessorConfig, blocks.get(PREPROCESSOR_NODE, {}), strict=False)
        vblock = blocks.get(VERIFIER_NODE, {})
        ver = from_mapping(VerifierConfig, vblock, strict=False)
        cmap = from_mapping(ChairMapConfig, vblock, strict=False)
        filters = []
        for t in ver.part_types:
            values = dict(blocks.get(part_filter_node(t), {}))
            values.setdefault("part_type", t)
            cfg = from_mapping(PartFilterConfig, values, strict=False)
            if cfg.part_type != t:
                raise ConfigError(
                    f"node {part_filter_node(t)} has part_type {cfg.part_type!r}, expected {t!r}"
                )
            if not np.allclose(cfg.voxel_size_m, pre.voxel_size_m):
                raise ConfigError(
                    f"parameter 'voxel_size_m' of {part_filter_node(t)} {list(cfg.voxel_size_m)} "
                    f"differs from the preprocessor's {list(pre.voxel_size_m)}"
                )
            filters.append(cfg)
        return PipelineConfig(pre, tuple(filters), ver, cmap, str(config_dir))


@dataclass(frozen=True)
class FrameResult:
    """What the graph publishes for one cloud.

    ``voxels``: the preprocessor's frame (float64, before the ``/voxels`` round trip);
    ``parts``: part type -> estimates as the verifier receives them (after the round trip);
    ``verified``: chairs verified in this frame; ``chairs``: the chair map after this frame
    (what ``/chairs`` carries); ``timings_ms``: stage -> milliseconds.
    """

    stamp_s: float
    voxels: VoxelFrame
    parts: dict[str, PartEstimates]
    verified: list[Chair]
    chairs: list[Chair]
    timings_ms: dict[str, float] = field(default_factory=dict)


def resolve_model_path(model_path: str, config_dir: str | Path) -> Path:
    """A classifier model path as the part filter node resolves it: absolute as given,
    relative against the package's ``config/`` directory (``models/leg.json``)."""
    p = Path(model_path).expanduser()
    if p.is_absolute() or not str(config_dir):
        return p
    return Path(config_dir) / p


class Pipeline:
    """Preprocessor, part filters, verifier and chair map, one :meth:`process` a cloud.

    ``rng_seed``: None gives every part filter ``default_rng(seed)`` of its own configuration
    (what the nodes do, so results equal the graph's); an integer replaces those seeds by
    ``default_rng([rng_seed, i])`` for the i-th part type. ``classifiers`` (part type ->
    classifier) and ``shape_model`` replace the model files (tests, benchmarks).
    """

    def __init__(
        self,
        config: PipelineConfig,
        rng_seed: int | None = None,
        *,
        classifiers: Mapping[str, Any] | None = None,
        shape_model: ShapeModel | None = None,
    ) -> None:
        from chair_perception.core.classifier import PartClassifier
        from chair_perception.core.tiled_filter import make_part_filter

        self.config = config
        self.preprocessor = Preprocessor(config.preprocessor)
        self.filters: dict[str, Any] = {}
        for i, fcfg in enumerate(config.part_filters):
            t = fcfg.part_type
            if classifiers is not None and t in classifiers:
                clf = classifiers[t]
            else:
                clf = PartClassifier.load(
                    resolve_model_path(fcfg.model_path, config.config_dir), part_type=t
                )
            seed: Any = fcfg.seed if rng_seed is None else [int(rng_seed), i]
            self.filters[t] = make_part_filter(fcfg, clf, np.random.default_rng(seed))
        model = shape_model if shape_model is not None else load_shape_model(config.verifier)
        self.verifier = StructureVerifier(config.verifier, model)
        self.chair_map = ChairMap(config.chair_map)
        self.frames = 0

    def reset(self) -> None:
        """Forget all state (a new recording, time going backwards). Filters keep their rng
        streams, as a node does after a reset."""
        self.preprocessor.reset()
        for f in self.filters.values():
            f.reset()
        self.chair_map.reset()

    def process(
        self,
        points_optical: NDArray[Any],
        T_odom_base: NDArray[np.float64],
        stamp_s: float,
    ) -> FrameResult:
        """One cloud through the graph.

        ``points_optical`` (H, W, 3) or (P, 3) float32 in the camera optical frame (NaN
        invalid); ``T_odom_base`` (4, 4) the robot pose at ``stamp_s`` (interpolated odometry,
        see :class:`CloudRegistrar`); ``stamp_s`` the cloud's stamp, seconds.
        """
        timings: dict[str, float] = {}
        voxels = self.preprocessor.process(points_optical, T_odom_base, stamp_s)
        for k, v in self.preprocessor.last_timings_ms.items():
            if k != "total":
                timings[k] = v
        received = voxels.to_float32_roundtrip()
        parts: dict[str, PartEstimates] = {}
        for t, f in self.filters.items():
            t0 = time.perf_counter()
            est = f.step(received)
            timings[f"part_filter_{t}"] = 1e3 * (time.perf_counter() - t0)
            parts[t] = est.to_float32_roundtrip()
        t0 = time.perf_counter()
        # The verifier node reads the x, y, z (float32) of /voxels for the open-below-back
        # check and the occlusion test.
        occupied = voxels.centers_m.astype(np.float32).astype(np.float64)
        verified = self.verifier.verify(parts, occupied,
                                        self.chair_map.camera_position(T_odom_base))
        t1 = time.perf_counter()
        chairs = self.chair_map.update_from_base(verified, stamp_s, T_odom_base, occupied)
        t2 = time.perf_counter()
        timings["verification"] = 1e3 * (t1 - t0)
        timings["chair_map"] = 1e3 * (t2 - t1)
        timings["total"] = sum(timings.values())
        self.frames += 1
        return FrameResult(stamp_s, voxels, parts, verified, chairs, timings)


@dataclass(frozen=True)
class ReadyCloud:
    """A cloud with the robot pose at its stamp."""

    stamp_s: float
    points_optical: NDArray[Any]
    T_odom_base: NDArray[np.float64]


class CloudRegistrar:
    """The preprocessor node's odometry rules over a recording, in receive order.

    Feed odometry samples and clouds as they were received (log time). After every message,
    as the node does: clouds that waited longer than ``odom_timeout_s`` are dropped
    (``no_odometry``); clouds whose stamp the odometry can never cover (a gap, before the
    buffer) are dropped (``stale``); every cloud whose stamp is covered is released with its
    pose, in stamp order (odometry slower than the camera covers several at once), and the
    oldest are dropped (``overrun``) when more than ``max_pending_clouds`` wait. Old stamps
    (older than the previous message on the same input) are dropped (``old_stamp``). A jump
    back of either input's stamps (:class:`~chair_perception.core.stamps.StampGuard`: a
    looping run's next loop, whose odometry may come before its first cloud) starts again,
    as the node does: the odometry and the waiting clouds (``no_odometry``) are cleared, the
    other input's guard too, and ``on_jump`` is called (the caller resets what it built from
    the clouds).
    """

    def __init__(self, config: PreprocessorConfig,
                 on_jump: Callable[[], None] | None = None) -> None:
        self.config = config
        self.odometry = OdometryBuffer(
            config.odom_buffer_s, config.max_interpolation_gap_s, config.max_extrapolation_s
        )
        self._pending: list[tuple[float, float, NDArray[Any]]] = []
        self._cloud_stamps = StampGuard()
        self._odom_stamps = StampGuard()
        self._on_jump = on_jump
        self.dropped: dict[str, int] = {}
        #: The longest odometry gap a cloud fell into (``stale``), seconds; 0 if none.
        self.widest_gap_s = 0.0

    def _drop(self, reason: str, n: int = 1) -> None:
        if n:
            self.dropped[reason] = self.dropped.get(reason, 0) + n

    def _take(self, guard: StampGuard, other: StampGuard, stamp_s: float) -> bool:
        """Whether a message of ``stamp_s`` is taken (not an old stamp); a jump back starts
        again first."""
        check = guard.check(stamp_s)
        if check == "old":
            self._drop("old_stamp")
            return False
        if check == "jump":
            other.reset()
            self.finish()
            self.odometry.clear()
            if self._on_jump is not None:
                self._on_jump()
        return True

    def add_odometry(self, stamp_s: float, position: Any, quat: Any,
                     receive_s: float | None = None) -> list[ReadyCloud]:
        """One odometry sample (``OdometryError`` if unusable); returns released clouds."""
        now = stamp_s if receive_s is None else receive_s
        out = self._expire(now)
        if not self._take(self._odom_stamps, self._cloud_stamps, stamp_s):
            return out
        self.odometry.add(stamp_s, position, quat)
        return out + self._drain()

    def add_cloud(self, stamp_s: float, points_optical: NDArray[Any],
                  receive_s: float | None = None) -> list[ReadyCloud]:
        """One cloud; returns released clouds (this one if odometry already covers it)."""
        now = stamp_s if receive_s is None else receive_s
        out = self._expire(now)
        if not self._take(self._cloud_stamps, self._odom_stamps, stamp_s):
            return out
        if self.config.static_base:  # the robot stands still: the identity at every stamp
            self.odometry.add(stamp_s, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
        self._pending.append((float(stamp_s), now, points_optical))
        while len(self._pending) > self.config.max_pending_clouds:
            self._pending.pop(0)
            self._drop("overrun")
        return out + self._drain()

    def finish(self) -> None:
        """End of the recording (or of a loop): clouds still waiting are dropped."""
        self._drop("no_odometry", len(self._pending))
        self._pending.clear()

    def _expire(self, now_s: float) -> list[ReadyCloud]:
        keep = []
        for p in self._pending:
            if now_s - p[1] > self.config.odom_timeout_s or now_s < p[1]:
                self._drop("no_odometry")
            else:
                keep.append(p)
        self._pending = keep
        return []

    def _drain(self) -> list[ReadyCloud]:
        ready: list[ReadyCloud] = []
        waiting = []
        for p in self._pending:  # in stamp order: older stamps are refused
            status = self.odometry.status(p[0])
            if status == "stale":
                self._drop("stale")
                self.widest_gap_s = max(self.widest_gap_s, self.odometry.gap_s(p[0]) or 0.0)
            elif status == "ok":
                pose = self.odometry.pose_at(p[0])
                if pose is None:
                    self._drop("no_odometry")
                else:
                    ready.append(ReadyCloud(p[0], p[2], pose))
            else:
                waiting.append(p)
        self._pending = waiting
        return ready


def check_models_exist(config: PipelineConfig) -> None:
    """``ModelError`` naming the first model file that is missing."""
    for f in config.part_filters:
        p = resolve_model_path(f.model_path, config.config_dir)
        if not p.is_file():
            raise ModelError(f"classifier model for '{f.part_type}' not found: {p}")


def summarize_timings(results: Sequence[FrameResult]) -> dict[str, dict[str, float]]:
    """Per stage: median and p95 milliseconds over ``results``."""
    stages: dict[str, list[float]] = {}
    for r in results:
        for k, v in r.timings_ms.items():
            stages.setdefault(k, []).append(v)
    return {
        k: {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95))}
        for k, v in stages.items()
    }
