"""Depth images as clouds (io.depth_image), and detect on a recording of depth images."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from chair_perception.errors import CloudFormatError
from chair_perception.io.depth_image import (
    DepthClouds,
    Intrinsics,
    camera_info_topic,
    depth_to_points,
    read_depth,
)

REPO = Path(__file__).resolve().parents[1]
K = Intrinsics(fx=100.0, fy=120.0, cx=1.5, cy=1.0, width=4, height=3)


def image(depth: np.ndarray, encoding: str, *, big: bool = False, pad: int = 0
          ) -> SimpleNamespace:
    dtype = {"16UC1": "u2", "mono16": "u2", "32FC1": "f4", "64FC1": "f8"}[encoding]
    arr = np.asarray(depth).astype(np.dtype(dtype).newbyteorder(">" if big else "<"))
    h, w = arr.shape
    rows = [arr[i].tobytes() + b"\0" * pad for i in range(h)]
    return SimpleNamespace(height=h, width=w, encoding=encoding, is_bigendian=int(big),
                           step=w * arr.itemsize + pad, data=b"".join(rows))


def test_a_pixel_unprojects_through_the_pinhole() -> None:
    z = np.array([[1.0, 2.0, 0.0, np.nan], [1.0, 1.0, 1.0, 1.0], [3.0, np.inf, 1.0, 2.0]])
    p = depth_to_points(z, K)
    assert p.shape == (3, 4, 3) and p.dtype == np.float32
    np.testing.assert_allclose(p[0, 1], [(1 - 1.5) / 100 * 2, (0 - 1.0) / 120 * 2, 2.0],
                               rtol=1e-6)
    np.testing.assert_allclose(p[2, 0], [(0 - 1.5) / 100 * 3, (2 - 1.0) / 120 * 3, 3.0],
                               rtol=1e-6)
    assert np.isnan(p[0, 2]).all() and np.isnan(p[0, 3]).all() and np.isnan(p[2, 1]).all()


@pytest.mark.parametrize(("encoding", "scale"), [("16UC1", 1e3), ("mono16", 1e3),
                                                 ("32FC1", 1.0), ("64FC1", 1.0)])
@pytest.mark.parametrize("big", [False, True])
def test_depth_encodings_rows_with_padding_and_byte_order(encoding, scale, big) -> None:
    z = np.array([[1.234, 0.0, 2.5], [0.5, 3.0, 7.25]])
    got = read_depth(image(z * scale, encoding, big=big, pad=6))
    np.testing.assert_allclose(got, z, atol=1e-6)


def test_bad_images_and_camera_infos_are_refused_in_words() -> None:
    with pytest.raises(CloudFormatError, match="'rgb8' is not a depth"):
        read_depth(SimpleNamespace(encoding="rgb8", height=1, width=1, step=3,
                                   is_bigendian=0, data=b"abc"))
    short = image(np.ones((3, 4)), "16UC1")
    short.data = short.data[:-1]
    with pytest.raises(CloudFormatError, match="needs"):
        read_depth(short)
    clouds = DepthClouds()
    with pytest.raises(CloudFormatError, match="before any camera_info"):
        clouds.points(image(np.ones((3, 4)), "32FC1"))
    with pytest.raises(CloudFormatError, match="focal lengths"):
        clouds.add_info(SimpleNamespace(k=[0.0] * 9, width=4, height=3))
    with pytest.raises(CloudFormatError, match="k has 4"):
        clouds.add_info(SimpleNamespace(k=[1.0] * 4, width=4, height=3))
    assert clouds.intrinsics is None  # nothing usable came
    clouds.add_info(SimpleNamespace(k=[100.0, 0, 1.5, 0, 120.0, 1.0, 0, 0, 1], width=4,
                                    height=3))
    assert clouds.points(image(np.ones((3, 4)), "32FC1")).shape == (3, 4, 3)


def test_a_decimated_image_scales_its_camera_info() -> None:
    full = Intrinsics(fx=100.0, fy=120.0, cx=3.5, cy=2.5, width=8, height=6)
    half = full.for_size(4, 3)  # pixel (0, 0) of the half image covers pixels 0-1 of the full
    assert half.fx == pytest.approx(50.0) and half.fy == pytest.approx(60.0)
    assert half.cx == pytest.approx(1.5) and half.cy == pytest.approx(1.0)
    assert K.for_size(4, 3) is K


def test_the_camera_info_beside_an_image_topic() -> None:
    info, img = "sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/Image"
    topics = {"/cam/depth/image_rect_raw": img, "/cam/depth/camera_info": info,
              "/cam/color/image_raw": img, "/cam/color/camera_info": info}
    assert camera_info_topic(topics, "/cam/depth/image_rect_raw") == "/cam/depth/camera_info"
    assert camera_info_topic({"/d/image": img, "/other/info": info}, "/d/image") == \
        "/other/info"
    assert camera_info_topic({"/d/image": img}, "/d/image") is None


def run_detect(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "chair_perception.tools.cli", "detect", *args],
                          capture_output=True, text=True, cwd=REPO, timeout=300)


def test_detect_on_depth_images_finds_the_clouds_chairs(tmp_path: Path) -> None:
    """A recording of 16UC1 depth images and camera_info (scripts/as_depth_images.py, with a
    colour image beside them): detect takes the depth, says so, and reports the chairs of
    the recording with clouds, within the millimetre rounding's few centimetres."""
    sys.path.insert(0, str(REPO / "scripts"))
    import as_depth_images

    from chair_perception.io.bags import BagReader, BagWriter

    sample = REPO / "bags" / "single_chair_short"
    depth = tmp_path / "depth"
    assert as_depth_images.main([str(sample), str(depth)]) == 0
    with_colour = tmp_path / "with_colour"
    from sensor_msgs.msg import CameraInfo, Image

    with BagReader(depth) as reader, BagWriter(with_colour) as writer:
        for m in reader.messages():
            writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
            if m.topic == "/camera/depth/image_rect_raw":
                writer.write("/camera/color/image_raw", Image(
                    height=2, width=2, encoding="rgb8", step=6, data=bytes(12)), m.stamp_ns)
                writer.write("/camera/color/camera_info", CameraInfo(), m.stamp_ns)
    a, b = tmp_path / "depth.jsonl", tmp_path / "clouds.jsonl"
    res = run_detect(str(with_colour), "-o", str(a), "--threads", "1")
    assert res.returncode == 0, res.stderr
    assert "clouds from the depth images on /camera/depth/image_rect_raw" in res.stderr
    assert "dropped: none" in res.stderr
    assert run_detect(str(sample), "-o", str(b), "--threads", "1", "--quiet").returncode == 0
    got = [json.loads(x) for x in a.read_text().splitlines()]
    want = [json.loads(x) for x in b.read_text().splitlines()]
    assert len(got) == len(want)
    both = [(g, w) for g, w in zip(got, want, strict=True) if g["chairs"] and w["chairs"]]
    assert len(both) >= len(want) // 2
    for g, w in both:
        d = np.subtract(g["chairs"][0]["position"], w["chairs"][0]["position"])
        assert float(np.hypot(d[0], d[1])) < 0.05


def test_camera_infos_of_binned_cropped_or_other_cameras() -> None:
    """binning and roi make the intrinsics of the image they give; a camera_info whose size
    scales x and y differently (another camera's) is refused; k all zero is said to be an
    uncalibrated camera."""
    roi = SimpleNamespace(x_offset=10, y_offset=20, width=40, height=30)
    k = [100.0, 0, 50.0, 0, 100.0, 40.0, 0, 0, 1]
    info = SimpleNamespace(k=k, width=100, height=80, binning_x=2, binning_y=2, roi=roi)
    got = Intrinsics.from_camera_info(info)
    assert (got.width, got.height) == (20, 15)
    assert got.fx == pytest.approx(50.0) and got.cx == pytest.approx((40.0 + 0.5) / 2 - 0.5)
    assert got.cy == pytest.approx((20.0 + 0.5) / 2 - 0.5)
    colour = Intrinsics(fx=900, fy=900, cx=639.5, cy=359.5, width=1280, height=720)
    with pytest.raises(CloudFormatError, match="not the same camera"):
        colour.for_size(848, 480)
    with pytest.raises(CloudFormatError, match="uncalibrated"):
        Intrinsics.from_camera_info(SimpleNamespace(k=[0.0] * 9, width=4, height=3))


def test_infrared_is_not_taken_for_depth_unless_named(tmp_path: Path) -> None:
    """A mono16 stream (a RealSense's infrared) is not found as the depth topic; a 16UC1 one
    beside it is."""
    from sensor_msgs.msg import CameraInfo, Image

    from chair_perception.io.bags import BagReader, BagWriter
    from chair_perception.io.depth_image import depth_image_topics

    path = tmp_path / "ir"
    with BagWriter(path) as w:
        for enc, ns in (("mono16", "/cam/infra1"), ("16UC1", "/cam/depth")):
            w.write(f"{ns}/image_rect_raw", Image(height=1, width=1, encoding=enc, step=2,
                                                  data=bytes(2)), 1)
            w.write(f"{ns}/camera_info", CameraInfo(), 1)
    with BagReader(path) as r:
        topics = dict(r.topics)
    assert depth_image_topics(path, topics) == ["/cam/depth/image_rect_raw"]


def test_an_image_before_its_camera_info_is_counted_as_such(tmp_path: Path) -> None:
    """detect on depth images whose first camera_info comes after the first image: that
    image is dropped as no_camera_info, not as a bad cloud."""
    sys.path.insert(0, str(REPO / "scripts"))
    import as_depth_images

    from chair_perception.io.bags import BagReader, BagWriter

    sample = REPO / "bags" / "single_chair_short"
    depth = tmp_path / "depth"
    assert as_depth_images.main([str(sample), str(depth)]) == 0
    late = tmp_path / "late"
    first_info = True
    with BagReader(depth) as reader, BagWriter(late) as writer:
        for m in reader.messages():
            if m.topic == "/camera/depth/camera_info" and first_info:
                first_info = False
                continue
            writer.write_raw(m.topic, m.type_name, m.data, m.stamp_ns)
    res = run_detect(str(late), "-o", str(tmp_path / "x.jsonl"), "--threads", "1")
    assert res.returncode == 0, res.stderr
    assert "no_camera_info 1" in res.stderr and "bad_cloud" not in res.stderr
