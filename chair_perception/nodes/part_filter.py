"""Node ``part_filter``: /voxels in; /parts/<type>, /parts/<type>/count, markers out.

One executable for every part type: the ``part_type`` parameter (from ``config/part_leg.yaml``,
``part_seat.yaml``, ``part_back.yaml``) picks the topics and the classifier model. The filter
itself is :class:`chair_perception.core.particle_filter.PartFilter`; this file is plumbing:
message -> VoxelFrame -> one filter step -> messages with the input stamp. A backward time
jump (a looping bag) resets the filter and its random stream (same input, same output).

Model path: absolute as given; relative against the package's config directory (the source
tree's ``config/`` or the installed ``share/chair_perception/config``). A missing model or one
made for another feature layout stops the node at start with a message naming ``model_path``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32MultiArray
from visualization_msgs.msg import MarkerArray

from chair_perception.core.classifier import PartClassifier
from chair_perception.core.particle_filter import PartFilterConfig, warmup
from chair_perception.core.parts import PartEstimates
from chair_perception.core.tiled_filter import make_part_filter
from chair_perception.core.voxels import VoxelFrame
from chair_perception.errors import CloudFormatError, ConfigError, ModelError
from chair_perception.io.messages import (
    box_marker,
    delete_all_marker,
    float32_multiarray,
    make_header,
    serialize_with_points,
    sphere_list_marker,
)
from chair_perception.io.pointcloud import make_cloud, read_finite_table
from chair_perception.nodes.common import (
    OUTPUT_QOS,
    Diagnostics,
    StampGuard,
    declare_config,
    run_node,
    stamp_to_seconds,
    watch_config,
)

#: Columns of ``/parts/<type>`` (one row a part).
PART_FIELDS = ("x", "y", "z", "size_x", "size_y", "size_z", "yaw", "probability", "std_x",
               "std_y", "std_z")
VOXEL_FIELDS = ("x", "y", "z", "count", "linear", "planar", "spherical")
#: Reliable like the preprocessor's publisher (a best-effort publisher would also match);
#: keep the last 2: the filter runs on the newest frames and never builds a backlog.
VOXELS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: Part colours (legs red, seat green, back blue) and particle colours by part count
#: (first paper, figure 5: none black, 1 red, 2 green, 3 blue, 4 magenta, 5 yellow, 6+ cyan).
TYPE_COLOURS = {"leg": (0.9, 0.1, 0.1, 0.6), "seat": (0.1, 0.8, 0.1, 0.6),
                "back": (0.1, 0.3, 0.9, 0.6)}
COUNT_COLOURS = np.array([(0, 0, 0, 1), (1, 0, 0, 1), (0, 1, 0, 1), (0, 0, 1, 1), (1, 0, 1, 1),
                          (1, 1, 0, 1), (0, 1, 1, 1)], dtype=np.float32)


def package_config_dir() -> Path:
    """The package's config directory: the source tree's, else the installed share one."""
    source = Path(__file__).resolve().parents[2] / "config"
    if source.is_dir():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("chair_perception")) / "config"
    except Exception:
        return Path(sys.prefix) / "share" / "chair_perception" / "config"


def resolve_model_path(model_path: str, config_dir: Path | None = None) -> Path:
    p = Path(model_path).expanduser()
    if p.is_absolute():
        return p
    return (config_dir or package_config_dir()) / p


def load_classifier(cfg: PartFilterConfig, config_dir: Path | None = None) -> PartClassifier:
    """The model of ``cfg``; ConfigError naming ``model_path`` when it cannot be used."""
    path = resolve_model_path(cfg.model_path, config_dir)
    try:
        return PartClassifier.load(path, part_type=cfg.part_type)
    except ModelError as exc:
        raise ConfigError(f"parameter 'model_path' ({cfg.model_path!r} -> {path}): {exc}") \
            from exc


def estimates_to_cloud(est: PartEstimates, frame_id: str, stamp: TimeMsg) -> PointCloud2:
    """``/parts/<type>`` table: one row a part (float32 columns of PART_FIELDS)."""
    c, s, sd = est.centers_m, est.sizes_m, est.position_std_m
    return make_cloud({
        "x": c[:, 0], "y": c[:, 1], "z": c[:, 2],
        "size_x": s[:, 0], "size_y": s[:, 1], "size_z": s[:, 2],
        "yaw": est.yaws_rad, "probability": est.probabilities,
        "std_x": sd[:, 0], "std_y": sd[:, 1], "std_z": sd[:, 2],
    }, make_header(frame_id, stamp))


def cloud_to_frame(msg: PointCloud2, voxel_size_m: Sequence[float]) -> VoxelFrame:
    """The VoxelFrame a ``/voxels`` message carries (centres -> ijk, see from_centers)."""
    t = read_finite_table(msg, VOXEL_FIELDS)  # a voxel with a non-finite value is dropped
    centres = np.stack([t["x"], t["y"], t["z"]], axis=1)
    sf = np.stack([t["linear"], t["planar"], t["spherical"]], axis=1)
    return VoxelFrame.from_centers(stamp_to_seconds(msg.header.stamp), voxel_size_m,
                                   centres, t["count"], sf)


class PartFilterNode(Node):
    """Thin wrapper around :class:`PartFilter` (see the module docstring)."""

    def __init__(self, node_name: str = "part_filter") -> None:
        super().__init__(node_name)
        self._config = declare_config(self, PartFilterConfig)
        cfg = self._config
        self._classifier = load_classifier(cfg)
        warmup(cfg.feature_threads)
        self._filter = make_part_filter(cfg, self._classifier, np.random.default_rng(cfg.seed))
        self._guard = StampGuard()
        self._diag = Diagnostics(self)
        t = cfg.part_type
        self._parts_pub = self.create_publisher(PointCloud2, f"parts/{t}", OUTPUT_QOS)
        self._count_pub = self.create_publisher(Float32MultiArray, f"parts/{t}/count",
                                                OUTPUT_QOS)
        self._marker_pub = self.create_publisher(MarkerArray, f"parts/{t}/markers", OUTPUT_QOS)
        self.create_subscription(PointCloud2, "voxels", self._on_voxels, VOXELS_QOS)
        self._diag.watch_inputs()
        watch_config(self, lambda: self._config, self._set_config)
        self.get_logger().info(
            f"part_filter '{t}' ready: N={cfg.num_particles}, M={cfg.max_parts}, model "
            f"{resolve_model_path(cfg.model_path)}"
        )

    def _set_config(self, cfg: PartFilterConfig) -> None:
        self._config = cfg
        self._filter = make_part_filter(cfg, self._classifier, np.random.default_rng(cfg.seed))
        self.get_logger().info("parameters changed; filter reset")

    def _on_voxels(self, msg: PointCloud2) -> None:
        self._diag.tick("voxels")
        stamp_s = stamp_to_seconds(msg.header.stamp)
        # Read first: a malformed message must not move the stamp guard (or reset the filter).
        try:
            frame = cloud_to_frame(msg, self._config.voxel_size_m)
        except (CloudFormatError, ValueError) as exc:
            self._diag.count("bad_voxels")
            self._diag.warn(f"voxels dropped: {exc}", key="bad_voxels")
            return
        check = self._guard.check(stamp_s)
        if check == "old":
            self._diag.count("old_stamp")
            return
        if check == "jump":
            self._filter.reset(np.random.default_rng(self._config.seed))
            self._diag.count("resets")
            self._diag.warn("time jumped back: filter reset", key="reset")
        try:
            t0 = time.perf_counter()
            est = self._filter.step(frame)
            self._diag.timing(1e3 * (time.perf_counter() - t0))
        except (CloudFormatError, ValueError) as exc:
            self._diag.count("bad_voxels")
            self._diag.warn(f"voxels dropped: {exc}", key="bad_voxels")
            return
        self._publish(est, msg.header.stamp)
        self._diag.count("processed")
        self._diag.set("parts", len(est))
        self._diag.set("map_count", int(np.argmax(est.count_probabilities)))

    def _publish(self, est: PartEstimates, stamp: TimeMsg) -> None:
        cfg = self._config
        self._parts_pub.publish(estimates_to_cloud(est, cfg.frame_id, stamp))
        self._count_pub.publish(float32_multiarray(est.count_probabilities,
                                                   f"P(R={cfg.part_type} count)"))
        if self._marker_pub.get_subscription_count() == 0:
            return
        colour = TYPE_COLOURS.get(cfg.part_type, (0.8, 0.8, 0.2, 0.6))
        markers = [box_marker(f"{cfg.part_type}_parts", i, est.centers_m[i], est.sizes_m[i],
                              float(est.yaws_rad[i]), colour, cfg.frame_id, stamp)
                   for i in range(len(est))]
        msg = MarkerArray()
        msg.markers = [delete_all_marker(cfg.frame_id, stamp), *markers]
        pts, colours = self._particle_points()
        if not len(pts):
            self._marker_pub.publish(msg)
            return
        # Written from numpy: thousands of Point objects are slow to build.
        msg.markers.append(sphere_list_marker(
            f"{cfg.part_type}_particles", 0, np.zeros((0, 3)), 0.015, np.zeros((0, 4)),
            cfg.frame_id, stamp))
        self._marker_pub.publish(serialize_with_points(msg, pts, colours))

    def _particle_points(self) -> tuple[np.ndarray, np.ndarray]:
        """One point a part of up to ``max_marker_particles`` particles (P, 3), coloured by
        the particle's part count (P, 4) (first paper, figure 5)."""
        boxes, counts, _ = self._filter.particles()
        n = min(len(counts), self._config.max_marker_particles)
        if n == 0:
            return np.zeros((0, 3)), np.zeros((0, 4))
        idx = np.linspace(0, len(counts) - 1, n).astype(int)
        b, r = boxes[idx], counts[idx]
        valid = np.arange(b.shape[1])[None, :] < r[:, None]
        rr = np.broadcast_to(r[:, None], valid.shape)[valid]
        return b[valid][:, 0:3], COUNT_COLOURS[np.minimum(rr, len(COUNT_COLOURS) - 1)]


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``part_filter``; returns the exit code."""
    return run_node(PartFilterNode, args)


if __name__ == "__main__":
    sys.exit(main())
