"""PointCloud2 <-> numpy on hand-built messages (no rclpy.init): every malformed kind."""

from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from chair_perception.errors import CloudFormatError
from chair_perception.io.pointcloud import make_cloud, read_fields, read_table, read_xyz

F32 = PointField.FLOAT32


def cloud(
    points: np.ndarray,
    *,
    dtype: str = "<f4",
    datatype: int = F32,
    names: tuple[str, ...] = ("x", "y", "z"),
    point_pad: int = 0,
    row_pad: int = 0,
    bigendian: bool = False,
    is_dense: bool = False,
    offsets: list[int] | None = None,
    counts: list[int] | None = None,
    extra_bytes: int = 0,
    point_step: int | None = None,
) -> PointCloud2:
    """A cloud of (H, W, C) values with the given layout, packed by hand."""
    points = np.asarray(points)
    h, w, c = points.shape
    item = np.dtype(dtype).itemsize
    step = c * item + point_pad if point_step is None else point_step
    row_step = w * step + row_pad
    buf = bytearray(h * row_step + extra_bytes)
    for i in range(h):
        for j in range(w):
            start = i * row_step + j * (c * item + point_pad)
            buf[start:start + c * item] = points[i, j].astype(dtype).tobytes()
    offs = offsets if offsets is not None else [k * item for k in range(c)]
    cnts = counts if counts is not None else [1] * c
    fields = [
        PointField(name=n, offset=o, datatype=datatype, count=k)
        for n, o, k in zip(names, offs, cnts, strict=True)
    ]
    return PointCloud2(
        header=Header(frame_id="camera_optical_frame"),
        height=h, width=w, fields=fields, is_bigendian=bigendian,
        point_step=step, row_step=row_step, data=bytes(buf), is_dense=is_dense,
    )


@pytest.fixture
def pts(rng: np.random.Generator) -> np.ndarray:
    return rng.normal(size=(3, 4, 3)).astype(np.float32)


def test_plain_organised(pts: np.ndarray) -> None:
    out = read_xyz(cloud(pts))
    assert out.shape == (3, 4, 3) and out.dtype == np.float32
    np.testing.assert_array_equal(out, pts)


def test_unorganised_is_one_row(pts: np.ndarray) -> None:
    flat = pts.reshape(1, -1, 3)
    np.testing.assert_array_equal(read_xyz(cloud(flat)), flat)


def test_padded_points_and_rows(pts: np.ndarray) -> None:
    msg = cloud(pts, point_pad=4, row_pad=12)
    assert msg.row_step > msg.width * msg.point_step
    np.testing.assert_array_equal(read_xyz(msg), pts)


def test_last_row_without_padding_is_accepted(pts: np.ndarray) -> None:
    msg = cloud(pts, row_pad=8)
    msg.data = msg.data[:-8]
    np.testing.assert_array_equal(read_xyz(msg), pts)


def test_field_order_and_extra_fields(pts: np.ndarray) -> None:
    vals = np.concatenate([np.ones((3, 4, 1), np.float32), pts[..., ::-1]], axis=2)
    msg = cloud(vals, names=("intensity", "z", "y", "x"))
    np.testing.assert_array_equal(read_xyz(msg), pts)
    np.testing.assert_array_equal(read_fields(msg, ["intensity"])["intensity"], 1.0)


@pytest.mark.parametrize(
    ("dtype", "code"),
    [("<f8", PointField.FLOAT64), ("<i2", PointField.INT16), ("<u1", PointField.UINT8),
     ("<i1", PointField.INT8), ("<u2", PointField.UINT16), ("<i4", PointField.INT32),
     ("<u4", PointField.UINT32)],
)
def test_any_numeric_datatype(dtype: str, code: int) -> None:
    vals = np.arange(36, dtype=np.float64).reshape(3, 4, 3)
    out = read_xyz(cloud(vals, dtype=dtype, datatype=code))
    np.testing.assert_array_equal(out, vals.astype(np.float32))


def test_float64_values_keep_precision_to_float32(pts: np.ndarray) -> None:
    vals = pts.astype(np.float64) * 1000.0 + 0.123456789
    out = read_xyz(cloud(vals, dtype="<f8", datatype=PointField.FLOAT64))
    np.testing.assert_array_equal(out, vals.astype(np.float32))


def test_float64_overflowing_float32_is_nan() -> None:
    vals = np.ones((1, 2, 3))
    vals[0, 1, 2] = 1e300
    out = read_xyz(cloud(vals, dtype="<f8", datatype=PointField.FLOAT64))
    assert np.isnan(out[0, 1]).all() and np.isfinite(out[0, 0]).all()


@pytest.mark.parametrize("dtype", [">f4", ">f8"])
def test_big_endian_honoured_without_changing_message(pts: np.ndarray, dtype: str) -> None:
    code = F32 if dtype == ">f4" else PointField.FLOAT64
    msg = cloud(pts, dtype=dtype, datatype=code, bigendian=True)
    before = bytes(msg.data)
    np.testing.assert_array_equal(read_xyz(msg), pts)
    assert bytes(msg.data) == before and msg.is_bigendian


def test_nan_and_inf_become_nan_whatever_is_dense(pts: np.ndarray) -> None:
    bad = pts.copy()
    bad[0, 0, 0] = np.nan
    bad[1, 2, 1] = np.inf
    bad[2, 3, 2] = -np.inf
    out = read_xyz(cloud(bad, is_dense=True))
    for i, j in [(0, 0), (1, 2), (2, 3)]:
        assert np.isnan(out[i, j]).all()
    good = np.isfinite(bad).all(axis=2)
    np.testing.assert_array_equal(out[good], pts[good])
    fields = read_fields(cloud(bad, is_dense=True), ["y"])["y"]
    assert np.isnan(fields[1, 2]) and not np.isinf(fields).any()


def test_all_nan_and_all_inf(pts: np.ndarray) -> None:
    for value in (np.nan, np.inf):
        out = read_xyz(cloud(np.full_like(pts, value), is_dense=True))
        assert np.isnan(out).all()


def test_reading_does_not_write_into_the_message(pts: np.ndarray) -> None:
    bad = pts.copy()
    bad[0, 0, 0] = np.inf
    msg = cloud(bad)
    before = bytes(msg.data)
    out = read_xyz(msg)
    out[:] = 0.0
    assert bytes(msg.data) == before


@pytest.mark.parametrize(("h", "w"), [(0, 0), (1, 0), (0, 5)])
def test_empty_clouds(h: int, w: int) -> None:
    msg = PointCloud2(height=h, width=w)
    assert read_xyz(msg).shape == (h, w, 3)
    assert read_fields(msg, ["x"])["x"].shape == (h, w)
    assert read_table(msg, ["x"])["x"].shape == (0,)


def test_empty_frame_and_zero_stamp_are_fine(pts: np.ndarray) -> None:
    msg = cloud(pts)
    msg.header = Header()
    np.testing.assert_array_equal(read_xyz(msg), pts)


def _expect(msg: PointCloud2, words: str) -> None:
    with pytest.raises(CloudFormatError, match=words):
        read_xyz(msg)


def test_missing_field(pts: np.ndarray) -> None:
    _expect(cloud(pts[..., :2], names=("x", "y")), "field 'z' missing")


def test_duplicate_field(pts: np.ndarray) -> None:
    _expect(cloud(pts, names=("x", "x", "z")), "field 'x' appears 2 times")


def test_unknown_datatype(pts: np.ndarray) -> None:
    _expect(cloud(pts, datatype=9), "unknown datatype code 9")
    _expect(cloud(pts, datatype=0), "unknown datatype code 0")


@pytest.mark.parametrize("count", [0, 3])
def test_bad_count(pts: np.ndarray, count: int) -> None:
    _expect(cloud(pts, counts=[count, 1, 1]), f"count {count}")


def test_offset_past_point_step(pts: np.ndarray) -> None:
    _expect(cloud(pts, offsets=[0, 4, 10]), "ends past point_step 12")


def test_wrong_datatype_for_layout(pts: np.ndarray) -> None:
    # FLOAT64 claimed for 4-byte slots: z would end past the point.
    _expect(cloud(pts, datatype=PointField.FLOAT64), "ends past point_step")


def test_point_step_zero(pts: np.ndarray) -> None:
    msg = cloud(pts)
    msg.point_step = 0
    _expect(msg, "point_step is 0")


def test_row_step_too_small(pts: np.ndarray) -> None:
    msg = cloud(pts)
    msg.row_step = msg.point_step * msg.width - 1
    _expect(msg, "row_step")


def test_short_data(pts: np.ndarray) -> None:
    msg = cloud(pts)
    msg.data = msg.data[:-1]
    _expect(msg, "need at least")


def test_long_data(pts: np.ndarray) -> None:
    _expect(cloud(pts, extra_bytes=4), "more than row_step")


def test_read_fields_and_table(pts: np.ndarray) -> None:
    vals = np.concatenate([pts, np.full((3, 4, 1), 7.0, np.float32)], axis=2)
    msg = cloud(vals, names=("x", "y", "z", "count"))
    f = read_fields(msg, ["count", "x"])
    assert f["count"].shape == (3, 4) and f["count"].dtype == np.float32
    np.testing.assert_array_equal(f["x"], pts[..., 0])
    t = read_table(msg, ["count", "z"])
    assert t["count"].dtype == np.float64 and t["count"].shape == (12,)
    np.testing.assert_array_equal(t["z"], pts[..., 2].ravel())
    with pytest.raises(CloudFormatError, match="twice"):
        read_fields(msg, ["x", "x"])
    with pytest.raises(CloudFormatError, match="missing"):
        read_table(msg, ["nope"])


def test_make_cloud_round_trip(rng: np.random.Generator) -> None:
    p = rng.normal(size=(6, 5, 3)).astype(np.float32)
    inten = rng.random((6, 5)).astype(np.float32)
    msg = make_cloud(
        {"x": p[..., 0], "y": p[..., 1], "z": p[..., 2], "intensity": inten},
        Header(frame_id="camera_optical_frame"),
        organised_shape=(6, 5),
    )
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (6, 5, 16, 80)
    assert not msg.is_bigendian and msg.is_dense and len(msg.data) == 6 * 80
    assert [f.datatype for f in msg.fields] == [F32] * 4
    np.testing.assert_array_equal(read_xyz(msg), p)
    np.testing.assert_array_equal(read_fields(msg, ["intensity"])["intensity"], inten)


def test_make_cloud_unorganised_table_and_is_dense() -> None:
    msg = make_cloud({"x": [1.0, np.nan], "y": [0.0, 0.0], "z": [0.0, 0.0], "count": [3, 4]})
    assert (msg.height, msg.width) == (1, 2) and not msg.is_dense
    assert msg.row_step == msg.point_step * 2
    np.testing.assert_array_equal(read_table(msg, ["count"])["count"], [3.0, 4.0])
    table = make_cloud({"probability": [0.5, 0.7]})
    assert table.is_dense and table.header.frame_id == ""
    empty = make_cloud({"x": [], "y": [], "z": []})
    assert (empty.height, empty.width) == (1, 0) and read_xyz(empty).shape == (1, 0, 3)


def test_make_cloud_rejects_bad_columns() -> None:
    with pytest.raises(CloudFormatError, match="differ in length"):
        make_cloud({"x": [1.0], "y": [1.0, 2.0]})
    with pytest.raises(CloudFormatError, match="organised_shape"):
        make_cloud({"x": [1.0, 2.0]}, organised_shape=(3, 1))
    with pytest.raises(CloudFormatError):
        make_cloud({})


def test_sr3000_cloud_reads_correctly(rng: np.random.Generator) -> None:
    """A 176×144 organised cloud with 20 % invalid pixels (speed is measured in a benchmark)."""
    p = rng.normal(size=(144, 176, 3)).astype(np.float32)
    p[rng.random((144, 176)) < 0.2] = np.nan
    msg = make_cloud({"x": p[..., 0], "y": p[..., 1], "z": p[..., 2]}, organised_shape=(144, 176))
    np.testing.assert_array_equal(read_xyz(msg), p)


def test_a_finite_table_drops_a_row_with_any_non_finite_value() -> None:
    from chair_perception.core.geometry import finite_rows
    from chair_perception.io.pointcloud import read_finite_table

    cols = {"x": np.array([0.0, np.nan, 1.0, 2.0]), "y": np.array([0.0, 1.0, np.inf, 2.0]),
            "count": np.array([1.0, 2.0, 3.0, -np.inf])}
    np.testing.assert_array_equal(finite_rows(list(cols.values())), [True, False, False, False])
    assert finite_rows([]).shape == (0,)
    table = read_finite_table(make_cloud(cols), tuple(cols))
    assert {k: v.tolist() for k, v in table.items()} == {"x": [0.0], "y": [0.0], "count": [1.0]}
