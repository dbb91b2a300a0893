"""Organised clouds from depth images, for recordings that carry no PointCloud2.

A RealSense driver publishes no cloud by default (its pointcloud filter is off), only depth
images (``sensor_msgs/Image``, ``16UC1`` millimetres or ``32FC1`` metres) and their
``sensor_msgs/CameraInfo``. :class:`DepthClouds` turns each image into the organised cloud a
cloud driver would have published, in the image's (optical) frame: a pixel (u, v) of depth z
is the point ((u - cx) / fx · z, (v - cy) / fy · z, z). The images are taken as rectified
(``image_rect_raw``; a distortion model's coefficients are not applied), the intrinsics from
the newest CameraInfo (scaled when it is of another size than the image: a decimated
stream). A depth of 0, NaN or Inf is no return (NaN in the cloud).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from chair_perception.errors import CloudFormatError

IMAGE_TYPE = "sensor_msgs/msg/Image"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"

#: Depth encodings read, with the factor from their unit to metres.
DEPTH_ENCODINGS: dict[str, tuple[str, float]] = {
    "16UC1": ("u2", 1e-3), "mono16": ("u2", 1e-3), "32FC1": ("f4", 1.0), "64FC1": ("f8", 1.0),
}
#: The encodings a depth topic is found by (``mono16`` is also a RealSense's infrared: read
#: as depth only on a topic named for it).
FOUND_DEPTH_ENCODINGS = frozenset({"16UC1", "32FC1", "64FC1"})
#: A camera_info of another size is taken for a scaled image only when its scale is the same
#: along x and y to this fraction (a decimation by 3 of 1280 x 720 is 427 x 240: 0.08 %;
#: a colour camera's 1280 x 720 for an 848 x 480 depth image: 0.6 %, another camera).
SCALE_TOLERANCE = 0.003


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a camera of ``width`` × ``height`` pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        values = (self.fx, self.fy, self.cx, self.cy)
        if not all(math.isfinite(v) for v in values) or self.fx <= 0.0 or self.fy <= 0.0:
            what = " (an uncalibrated camera: k all zero)" if not any(values) else ""
            raise CloudFormatError(f"camera_info: focal lengths must be finite and > 0 (fx "
                                   f"{self.fx}, fy {self.fy}, cx {self.cx}, cy {self.cy})"
                                   f"{what}")

    @staticmethod
    def from_camera_info(msg: Any) -> Intrinsics:
        """From a ``sensor_msgs/CameraInfo``: its ``k`` (row-major 3 × 3), for the image its
        ``binning_x/y`` and ``roi`` (when set) make of the full ``width`` × ``height``."""
        k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
        if k.size != 9:
            raise CloudFormatError(f"camera_info: k has {k.size} values; allowed: 9")
        fx, fy, cx, cy = float(k[0]), float(k[4]), float(k[2]), float(k[5])
        width, height = int(msg.width), int(msg.height)
        roi = getattr(msg, "roi", None)
        if roi is not None and int(roi.width) > 0 and int(roi.height) > 0:
            cx, cy = cx - int(roi.x_offset), cy - int(roi.y_offset)
            width, height = int(roi.width), int(roi.height)
        bx, by = max(1, int(getattr(msg, "binning_x", 0))), max(1, int(getattr(msg, "binning_y",
                                                                                0)))
        if bx > 1 or by > 1:
            fx, cx, width = fx / bx, (cx + 0.5) / bx - 0.5, width // bx
            fy, cy, height = fy / by, (cy + 0.5) / by - 0.5, height // by
        return Intrinsics(fx, fy, cx, cy, width, height)

    def for_size(self, width: int, height: int) -> Intrinsics:
        """The same camera at ``width`` × ``height`` pixels (a decimated image); itself when
        the size is its own or unknown (0). ``CloudFormatError`` when the scales along x and
        y differ (another camera's intrinsics, not a decimation)."""
        if (width, height) == (self.width, self.height) or not self.width or not self.height:
            return self
        sx, sy = width / self.width, height / self.height
        if abs(sx - sy) > SCALE_TOLERANCE * max(sx, sy):
            raise CloudFormatError(f"camera_info of a {self.width} x {self.height} camera for "
                                   f"a {width} x {height} depth image: not the same camera")
        return Intrinsics(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                          (self.cy + 0.5) * sy - 0.5, width, height)


def depth_to_points(depth_m: NDArray[Any], k: Intrinsics) -> NDArray[np.float32]:
    """Optical-frame points (H, W, 3) float32 of a depth image (H, W) in metres; NaN where
    the depth is 0 or not finite."""
    z = np.asarray(depth_m, dtype=np.float64)
    if z.ndim != 2:
        raise CloudFormatError(f"depth image must be 2-D, got shape {z.shape}")
    h, w = z.shape
    with np.errstate(invalid="ignore"):
        z = np.where(z > 0.0, z, np.nan)  # 0, NaN, negative: no return
    z[np.isinf(z)] = np.nan
    u = (np.arange(w, dtype=np.float64) - k.cx) / k.fx
    v = (np.arange(h, dtype=np.float64) - k.cy) / k.fy
    out = np.empty((h, w, 3), dtype=np.float32)
    out[..., 0] = u[None, :] * z
    out[..., 1] = v[:, None] * z
    out[..., 2] = z
    return out


def read_depth(msg: Any) -> NDArray[np.float64]:
    """The depth (H, W) in metres of a ``sensor_msgs/Image``; ``CloudFormatError`` for an
    encoding that is not a depth (see :data:`DEPTH_ENCODINGS`) or a malformed message."""
    encoding = str(msg.encoding)
    if encoding not in DEPTH_ENCODINGS:
        raise CloudFormatError(f"image encoding {encoding!r} is not a depth; allowed: "
                               f"{', '.join(DEPTH_ENCODINGS)}")
    code, scale = DEPTH_ENCODINGS[encoding]
    dtype = np.dtype(code).newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(msg.data, dtype=np.uint8)  # any buffer (rclpy: an array.array)
    if h <= 0 or w <= 0:
        raise CloudFormatError(f"depth image is {w} x {h} pixels")
    if step < w * dtype.itemsize or data.size < step * h:
        raise CloudFormatError(f"depth image data is {data.size} bytes, step {step}; a "
                               f"{w} x {h} {encoding} image needs {w * dtype.itemsize * h}")
    depth = np.ndarray((h, w), dtype=dtype, buffer=data, strides=(step, dtype.itemsize))
    out = depth.astype(np.float64)
    if scale != 1.0:
        out *= scale
    return out


class DepthClouds:
    """Depth images to organised clouds, with the newest camera_info's intrinsics."""

    def __init__(self) -> None:
        self.intrinsics: Intrinsics | None = None

    def add_info(self, msg: Any) -> None:
        """A ``CameraInfo``; ``CloudFormatError`` (the old intrinsics kept) if unusable."""
        self.intrinsics = Intrinsics.from_camera_info(msg)

    def points(self, msg: Any) -> NDArray[np.float32]:
        """The cloud (H, W, 3) of one depth image; ``CloudFormatError`` before any
        camera_info or for a malformed image."""
        if self.intrinsics is None:
            raise CloudFormatError("a depth image before any camera_info")
        depth = read_depth(msg)
        return depth_to_points(depth, self.intrinsics.for_size(depth.shape[1],
                                                               depth.shape[0]))


def camera_info_beside(image_topic: str) -> str:
    """The CameraInfo topic a camera driver publishes beside ``image_topic``:
    ``<namespace>/camera_info``."""
    return image_topic.rsplit("/", 1)[0] + "/camera_info"


def camera_info_topic(topics: dict[str, str], image_topic: str) -> str | None:
    """The CameraInfo topic of ``image_topic`` among a recording's ``topics`` (name ->
    type): :func:`camera_info_beside` it, else the recording's only CameraInfo topic; None
    when neither is there."""
    beside = camera_info_beside(image_topic)
    if topics.get(beside) == CAMERA_INFO_TYPE:
        return beside
    infos = [t for t, ty in topics.items() if ty == CAMERA_INFO_TYPE]
    return infos[0] if len(infos) == 1 else None


def depth_image_topics(bag: Any, topics: dict[str, str]) -> list[str]:
    """The recording's Image topics that hold depth (their first readable message of a
    depth encoding of :data:`FOUND_DEPTH_ENCODINGS`) and have a CameraInfo topic
    (:func:`camera_info_topic`), sorted."""
    from chair_perception.errors import BagError
    from chair_perception.io.bags import BagReader

    out = []
    for topic in sorted(t for t, ty in topics.items() if ty == IMAGE_TYPE):
        if camera_info_topic(topics, topic) is None:
            continue
        try:
            with BagReader(bag, topics=[topic]) as reader:
                for m in reader.messages():
                    try:
                        msg: Any = reader.deserialize(m)
                    except BagError:
                        continue
                    if str(msg.encoding) in FOUND_DEPTH_ENCODINGS:
                        out.append(topic)
                    break
        except BagError:
            continue
    return out


def depth_source(bag: Any, topic: str) -> tuple[DepthClouds, str] | None:
    """For a recording whose cloud topic ``topic`` is an Image topic: a fresh
    :class:`DepthClouds` and the CameraInfo topic to feed it; None for any other topic.
    ``BagError`` when the images have no CameraInfo topic."""
    from chair_perception.errors import BagError
    from chair_perception.io.bags import BagReader

    try:
        with BagReader(bag) as reader:
            topics = dict(reader.topics)
    except BagError:
        return None  # (what reads it next says why)
    if topics.get(topic) != IMAGE_TYPE:
        return None
    info = camera_info_topic(topics, topic)
    if info is None:
        raise BagError(f"{bag}: {topic} holds images but the recording has no "
                       f"{CAMERA_INFO_TYPE} topic beside it (or a single one) for their "
                       "intrinsics")
    return DepthClouds(), info
