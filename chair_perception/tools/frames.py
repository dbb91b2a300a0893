"""The offline frame loop shared by ``bench``, ``plot`` and ``experiments``.

:class:`FrameRunner` reads ``/camera/points`` and ``/odom`` of a recording in log-time order,
applies the preprocessor node's odometry rules (:class:`CloudRegistrar`: a cloud waits for
odometry covering its stamp), runs :class:`Pipeline` on every registered cloud and yields
``(FrameResult, FrameExtras)``: what ``detect`` writes a JSON line for, plus what the tools
need besides (the cloud in the optical frame, the robot pose at its stamp, the time spent
reading and decoding the recording). ``detect`` writes its JSON lines from it, so a figure
drawn from it describes the lines ``detect`` writes.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from chair_perception.core.pipeline import CloudRegistrar, FrameResult, Pipeline, PipelineConfig
from chair_perception.errors import BagError, CloudFormatError, OdometryError

CLOUD_TOPIC = "/camera/points"
ODOM_TOPIC = "/odom"


@dataclass(frozen=True)
class FrameExtras:
    """What a tool needs beside the :class:`FrameResult` of one processed cloud.

    ``index``: 0-based count of processed clouds; ``points_optical`` (H, W, 3) float32 in
    ``camera_optical_frame`` (NaN invalid); ``T_odom_base`` (4, 4) the robot pose at the
    cloud's stamp; ``receive_s``: the cloud's log time in the recording (s);
    ``read_ms``: wall time spent reading and decoding messages since the previous frame.
    """

    index: int
    points_optical: NDArray[Any]
    T_odom_base: NDArray[np.float64]
    receive_s: float
    read_ms: float


class FrameRunner:
    """Iterate the pipeline over one recording (see the module docstring).

    ``pipeline``: an existing :class:`Pipeline` (its state carries over), else a new one of
    ``config``; ``cloud_topic`` / ``odom_topic``: where the recording has the clouds and the
    odometry; ``run_pipeline=False`` yields ``(None, extras)`` for every registered cloud
    without running it (what a different detector needs). After iteration ``drops``
    (reason -> count, as ``detect`` reports them) and ``problems`` (what the bag reader could
    not read) are set. Raises ``BagError`` when the
    recording cannot be opened or lacks the topics.
    """

    def __init__(
        self,
        bag: str | Path,
        config: PipelineConfig,
        *,
        pipeline: Pipeline | None = None,
        max_frames: int = 0,
        run_pipeline: bool = True,
        cloud_topic: str = CLOUD_TOPIC,
        odom_topic: str = ODOM_TOPIC,
    ) -> None:
        self.bag = Path(bag)
        self.cloud_topic = cloud_topic
        self.odom_topic = odom_topic
        self.config = config
        self.run_pipeline = bool(run_pipeline)
        self.pipeline: Pipeline | None = None
        if self.run_pipeline:
            self.pipeline = pipeline if pipeline is not None else Pipeline(config)
        self.max_frames = int(max_frames)
        self.drops: dict[str, int] = {}
        #: The longest odometry gap a dropped (``stale``) cloud fell into, seconds.
        self.widest_gap_s = 0.0
        self.problems: list[str] = []

    def _drop(self, reason: str) -> None:
        self.drops[reason] = self.drops.get(reason, 0) + 1

    def __iter__(self) -> Iterator[tuple[Any, FrameExtras]]:
        from chair_perception.io.bags import ODOM_TYPE, BagReader
        from chair_perception.io.depth_image import depth_source
        from chair_perception.io.messages import odometry_to_pose
        from chair_perception.io.pointcloud import read_xyz
        from chair_perception.io.tf_names import TF_TYPE
        from chair_perception.io.tf_odometry import TfOdometry

        pipeline = self.pipeline
        # A jump back in time (a looping run's next loop) starts the pipeline again.
        registrar = CloudRegistrar(self.config.preprocessor,
                                   on_jump=None if pipeline is None else pipeline.reset)
        processed = 0
        read_s = 0.0
        t_read = time.perf_counter()
        cloud_topic, odom_topic = self.cloud_topic, self.odom_topic
        static = self.config.preprocessor.static_base
        wanted = [cloud_topic] if static else [cloud_topic, odom_topic]
        # Depth images as the clouds: their camera_info is read too.
        source = depth_source(self.bag, cloud_topic)
        depth, info_topic = source if source is not None else (None, None)
        with BagReader(self.bag, topics=wanted + ([info_topic] if info_topic else []),
                       typestore_types=True) as reader:
            topics = reader.topics
            for needed in wanted:
                if needed not in topics:
                    raise BagError(
                        f"{self.bag}: no {needed} topic (has {', '.join(sorted(topics))})"
                    )
            # /tf as the odometry: its odom -> robot transforms (tf2_msgs: rosbags decodes).
            tf = TfOdometry() if not static and topics[odom_topic] == TF_TYPE else None
            if not static and tf is None and topics[odom_topic] != ODOM_TYPE:
                raise BagError(f"{self.bag}: {odom_topic} holds {topics[odom_topic]}, not "
                               f"{ODOM_TYPE} (or {TF_TYPE} to take the odometry from)")
            for m in reader.messages():
                receive_s = m.stamp_ns * 1e-9
                try:
                    msg: Any = (reader.deserialize_typestore(m) if tf is not None
                                and m.topic == odom_topic else reader.deserialize(m))
                except BagError:
                    self._drop("undecodable")
                    continue
                if depth is not None and m.topic == info_topic:
                    try:
                        depth.add_info(msg)
                    except (CloudFormatError, AttributeError):
                        self._drop("bad_camera_info")
                    continue
                if m.topic == odom_topic:
                    try:
                        if tf is None:
                            poses = [odometry_to_pose(msg)]
                        else:
                            poses, refused = tf.poses(msg)
                            for _ in refused:
                                self._drop("bad_odometry")
                        ready = []
                        for stamp_s, position, quat in poses:
                            ready += registrar.add_odometry(stamp_s, position, quat, receive_s)
                    except OdometryError:
                        self._drop("bad_odometry")
                        continue
                else:
                    stamp = msg.header.stamp
                    stamp_s = float(stamp.sec) + 1e-9 * float(stamp.nanosec)
                    if depth is not None and depth.intrinsics is None:
                        self._drop("no_camera_info")  # (none yet, or none usable)
                        continue
                    try:
                        points = read_xyz(msg) if depth is None else depth.points(msg)
                    except CloudFormatError:
                        self._drop("bad_cloud")
                        continue
                    ready = registrar.add_cloud(stamp_s, points, receive_s)
                for cloud in ready:
                    read_s += time.perf_counter() - t_read
                    try:
                        result = None if pipeline is None else pipeline.process(
                            cloud.points_optical, cloud.T_odom_base, cloud.stamp_s)
                    except (CloudFormatError, ValueError):
                        self._drop("bad_cloud")
                        t_read = time.perf_counter()
                        continue
                    extras = FrameExtras(processed, cloud.points_optical, cloud.T_odom_base,
                                         receive_s, 1e3 * read_s)
                    read_s = 0.0
                    yield result, extras
                    processed += 1
                    t_read = time.perf_counter()
                    if self.max_frames and processed >= self.max_frames:
                        break
                if self.max_frames and processed >= self.max_frames:
                    break
            registrar.finish()
            self.problems = list(reader.problems)
            if tf is not None and tf.robot_frame is None:
                raise BagError(f"{self.bag}: {odom_topic} has no {tf.odom_frame} -> robot "
                               "frame transform to take the odometry from")
        for k, v in registrar.dropped.items():
            self.drops[k] = self.drops.get(k, 0) + v
        self.widest_gap_s = registrar.widest_gap_s


def max_vote(pipeline: Pipeline, result: FrameResult) -> float:
    """The largest value of the verifier's voting space for the frame's parts (the papers'
    "maximum detection likelihood", last row of figures 4a and 5c); 0 without votes.

    Computed on the full voting grid (:meth:`StructureVerifier.vote_grid`), which the verifier
    itself does not keep; the strongest verified chair's score is a lower bound of it."""
    grid, _, _ = pipeline.verifier.vote_grid(result.parts)
    best = float(grid.max()) if grid.size else 0.0
    if result.verified:
        best = max(best, max(float(c.score) for c in result.verified))
    return best


def warmup(threads: int = 1) -> None:
    """Load or compile the numba kernels (the parallel ones when ``threads`` > 1) before
    anything is timed."""
    from chair_perception.core.particle_filter import warmup as pf_warmup
    from chair_perception.core.preprocess import warmup as pre_warmup
    from chair_perception.core.verification import warmup as verifier_warmup

    pre_warmup(threads)
    pf_warmup(threads)
    verifier_warmup()
