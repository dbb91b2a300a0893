"""``sensor_msgs/PointCloud2`` <-> numpy arrays, robust to what real drivers send.

Reading never loops over points in Python: the message's bytes are viewed as a numpy structured
array with the message's own strides (``row_step`` between rows, ``point_step`` between points),
so padded points, padded rows, any field order, big-endian data and any numeric datatype are read
without copying the buffer; only the requested fields are converted.

What is checked before anything is read (a violation raises
:class:`~chair_perception.errors.CloudFormatError` with a message that says which rule broke):

- ``point_step > 0``, ``row_step >= width * point_step``, and the data length: at least the
  bytes the last point of the last row ends at, at most ``row_step * height``;
- every requested field exists exactly once, has a known datatype code (INT8 .. FLOAT64),
  ``count == 1``, and lies inside ``point_step``.

Non-finite values (NaN and Inf alike) become NaN whatever ``is_dense`` says; a point with any
non-finite coordinate is NaN in all three. Empty clouds (``height * width == 0``) give empty
arrays. The message is never modified.

Writing (:func:`make_cloud`) produces what the package publishes: float32 fields, little-endian,
``height = 1`` unless organised, exact ``row_step``, ``is_dense`` computed from the data.
"""

from __future__ import annotations

import array
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from chair_perception.core.geometry import finite_rows
from chair_perception.errors import CloudFormatError

#: PointField datatype code -> numpy scalar type (sensor_msgs/PointField constants).
DATATYPES: dict[int, type[np.generic]] = {
    PointField.INT8: np.int8,
    PointField.UINT8: np.uint8,
    PointField.INT16: np.int16,
    PointField.UINT16: np.uint16,
    PointField.INT32: np.int32,
    PointField.UINT32: np.uint32,
    PointField.FLOAT32: np.float32,
    PointField.FLOAT64: np.float64,
}

_DATATYPE_NAMES = {
    PointField.INT8: "INT8",
    PointField.UINT8: "UINT8",
    PointField.INT16: "INT16",
    PointField.UINT16: "UINT16",
    PointField.INT32: "INT32",
    PointField.UINT32: "UINT32",
    PointField.FLOAT32: "FLOAT32",
    PointField.FLOAT64: "FLOAT64",
}

XYZ = ("x", "y", "z")

#: Indexed by a finite flag (0 or 1): the value to add to make a point NaN or keep it.
_NAN_OR_ZERO = np.array([np.nan, 0.0], dtype=np.float32)

__all__ = [
    "DATATYPES",
    "XYZ",
    "cloud_shape",
    "make_cloud",
    "read_fields",
    "read_table",
    "read_xyz",
]


def cloud_shape(msg: PointCloud2) -> tuple[int, int]:
    """``(height, width)`` of a cloud as stated by its header fields."""
    return int(msg.height), int(msg.width)


def _structured_view(msg: PointCloud2, names: Sequence[str]) -> NDArray[np.void] | None:
    """A zero-copy (H, W) structured view of the requested fields, or None for an empty cloud.

    Validates the layout (see the module docstring) and raises ``CloudFormatError``.
    """
    height, width = cloud_shape(msg)
    if height * width == 0:
        return None
    if len(set(names)) != len(names):
        raise CloudFormatError(f"fields requested twice: {list(names)}")
    point_step = int(msg.point_step)
    row_step = int(msg.row_step)
    if point_step <= 0:
        raise CloudFormatError(f"point_step is {point_step}; must be > 0")
    if row_step < width * point_step:
        raise CloudFormatError(
            f"row_step {row_step} < width {width} * point_step {point_step}"
        )
    n_bytes = len(msg.data)
    needed = (height - 1) * row_step + width * point_step
    if n_bytes < needed:
        raise CloudFormatError(
            f"data has {n_bytes} bytes; {height}x{width} points with row_step {row_step} and "
            f"point_step {point_step} need at least {needed}"
        )
    if n_bytes > height * row_step:
        raise CloudFormatError(
            f"data has {n_bytes} bytes, more than row_step {row_step} * height {height} = "
            f"{height * row_step}: the layout does not describe the data"
        )

    by_name: dict[str, list[Any]] = {}
    for f in msg.fields:
        by_name.setdefault(f.name, []).append(f)
    order: Literal[">", "<"] = ">" if msg.is_bigendian else "<"
    formats: list[np.dtype[Any]] = []
    offsets: list[int] = []
    for name in names:
        found = by_name.get(name, [])
        if not found:
            present = [f.name for f in msg.fields]
            raise CloudFormatError(f"field '{name}' missing (fields: {present})")
        if len(found) > 1:
            raise CloudFormatError(f"field '{name}' appears {len(found)} times")
        field = found[0]
        code = int(field.datatype)
        if code not in DATATYPES:
            raise CloudFormatError(
                f"field '{name}' has unknown datatype code {code} (known: 1..8, INT8..FLOAT64)"
            )
        count = int(field.count)
        if count != 1:
            raise CloudFormatError(f"field '{name}' has count {count}; expected 1")
        dtype = np.dtype(DATATYPES[code]).newbyteorder(order)
        offset = int(field.offset)
        if offset < 0 or offset + dtype.itemsize > point_step:
            raise CloudFormatError(
                f"field '{name}' ({_DATATYPE_NAMES[code]} at offset {offset}) ends past "
                f"point_step {point_step}"
            )
        formats.append(dtype)
        offsets.append(offset)

    point_dtype = np.dtype(
        {"names": list(names), "formats": formats, "offsets": offsets, "itemsize": point_step}
    )
    buffer = np.frombuffer(msg.data, dtype=np.uint8)
    buffer.flags.writeable = False  # views into the message must never write to it
    return np.ndarray(
        shape=(height, width),
        dtype=point_dtype,
        buffer=buffer,
        offset=0,
        strides=(row_step, point_step),
    )


def _finite_as_float32(values: NDArray[Any]) -> NDArray[np.bool_]:
    """Whether each value is finite once converted to float32 (FLOAT64 may overflow to Inf)."""
    if values.dtype.kind == "f" and values.dtype.itemsize > 4:
        return np.abs(values) <= np.finfo(np.float32).max  # False for NaN and Inf
    return np.isfinite(values)


def read_xyz(msg: PointCloud2) -> NDArray[np.float32]:
    """Points of a cloud as float32 ``(height, width, 3)``, in the message's frame and units.

    Unorganised clouds come out as ``(1, N, 3)``. A point with any non-finite coordinate (NaN or
    Inf) is NaN in all three. Raises ``CloudFormatError`` for a malformed message.
    """
    height, width = cloud_shape(msg)
    view = _structured_view(msg, XYZ)
    if view is None:
        return np.empty((height, width, 3), dtype=np.float32)
    # Invalid points are made NaN by adding 0 or NaN (NaN + anything is NaN, and Inf + NaN too):
    # branch-free, several times faster than boolean-mask assignment on noisy ToF images.
    finite = _finite_as_float32(view["x"])
    finite &= _finite_as_float32(view["y"])
    finite &= _finite_as_float32(view["z"])
    out = np.empty((height, width, 3), dtype=np.float32)
    if finite.all():
        for i, name in enumerate(XYZ):
            out[..., i] = view[name]
        return out
    penalty = _NAN_OR_ZERO.take(finite.view(np.uint8))
    for i, name in enumerate(XYZ):
        np.add(view[name], penalty, out=out[..., i], casting="unsafe")
    return out


def read_fields(msg: PointCloud2, names: Sequence[str]) -> dict[str, NDArray[np.float32]]:
    """Named fields of a cloud, each float32 ``(height, width)``; non-finite values are NaN.

    Raises ``CloudFormatError`` for a malformed message or a missing/duplicate field.
    """
    names = tuple(names)
    height, width = cloud_shape(msg)
    view = _structured_view(msg, names)
    if view is None:
        return {n: np.empty((height, width), dtype=np.float32) for n in names}
    out: dict[str, NDArray[np.float32]] = {}
    for name in names:
        values = view[name].astype(np.float32)
        bad = ~np.isfinite(values)
        if bad.any():
            values[bad] = np.nan
        out[name] = values
    return out


def read_table(msg: PointCloud2, names: Sequence[str]) -> dict[str, NDArray[np.float64]]:
    """A cloud used as a table (one point a row): each named field as float64 ``(N,)``.

    ``N = height * width`` in row-major order. Values are converted exactly (float64 holds every
    PointField datatype) and kept as they are, non-finite ones included. Raises
    ``CloudFormatError`` for a malformed message or a missing/duplicate field.
    """
    names = tuple(names)
    view = _structured_view(msg, names)
    if view is None:
        return {n: np.empty(0, dtype=np.float64) for n in names}
    return {n: view[n].astype(np.float64).ravel() for n in names}


def read_finite_table(msg: PointCloud2, names: Sequence[str]) -> dict[str, NDArray[np.float64]]:
    """:func:`read_table` without the rows that hold a non-finite value (NaN or Inf) in any
    of the named fields."""
    table = read_table(msg, names)
    ok = finite_rows(list(table.values()))
    if ok.all():
        return table
    return {name: values[ok] for name, values in table.items()}


def make_cloud(
    fields: Mapping[str, ArrayLike],
    header: Header | None = None,
    *,
    organised_shape: tuple[int, int] | None = None,
) -> PointCloud2:
    """Build a float32, little-endian PointCloud2 from named columns.

    ``fields`` maps a field name to an array of N values (any shape with N elements; ``(H, W)``
    arrays are read row-major); fields are laid out in the mapping's order, 4 bytes each, with no
    padding: ``point_step = 4 * len(fields)``, ``row_step = point_step * width``. The cloud is
    ``height = 1, width = N`` unless ``organised_shape = (H, W)`` with ``H * W == N``.
    ``is_dense`` is true when no x/y/z value (or, without x/y/z, no value at all) is non-finite.
    ``header`` is used as given (a new ``std_msgs/Header`` when None).
    Raises ``CloudFormatError`` when the columns disagree in length or no field is given.
    """
    if not fields:
        raise CloudFormatError("make_cloud needs at least one field")
    columns = {str(k): np.asarray(v, dtype=np.float32).ravel() for k, v in fields.items()}
    sizes = {k: c.size for k, c in columns.items()}
    n = next(iter(sizes.values()))
    if any(s != n for s in sizes.values()):
        raise CloudFormatError(f"fields differ in length: {sizes}")
    if organised_shape is not None:
        height, width = (int(organised_shape[0]), int(organised_shape[1]))
        if height < 0 or width < 0 or height * width != n:
            raise CloudFormatError(
                f"organised_shape {organised_shape} does not hold {n} points"
            )
    else:
        height, width = 1, n
    names = list(columns)
    table = np.empty((n, len(names)), dtype="<f4")
    for i, name in enumerate(names):
        table[:, i] = columns[name]
    dense_cols = [columns[k] for k in XYZ if k in columns] or list(columns.values())
    is_dense = bool(all(np.isfinite(c).all() for c in dense_cols))

    msg = PointCloud2()
    msg.header = header if header is not None else Header()
    msg.height = height
    msg.width = width
    msg.fields = [
        PointField(name=name, offset=4 * i, datatype=PointField.FLOAT32, count=1)
        for i, name in enumerate(names)
    ]
    msg.is_bigendian = False
    msg.point_step = 4 * len(names)
    msg.row_step = msg.point_step * width
    msg.data = array.array("B", table.tobytes())
    msg.is_dense = is_dense
    return msg
