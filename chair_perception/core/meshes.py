"""Furniture from mesh files: Wavefront OBJ models as triangles for the range-camera simulator.

The built-in furniture (``scenes.py``) is made of boxes, cylinders and spheres. A chair modelled
by a designer is a mesh: curved shells, rounded legs, cushions, bevelled edges. This module
reads such a model and turns it into an :class:`~chair_perception.core.scenes.Assembly` in
the simulator's furniture frame (origin on the floor, x the direction a sitter faces, z up),
with the ground truth the evaluation needs: the seat centre and the yaw of a chair, the top
centre of a table. Part boxes (legs, seat, back) are not known for a mesh and are left out.

Only what a depth camera sees is read: vertices and faces (polygons are split into fans of
triangles; texture and normal indices are ignored), and, from the material library, which
materials are transparent (``d`` or ``Tr``): a time-of-flight camera sees through glass, so
faces of a material with opacity under one half are dropped.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.scenes import Assembly, Footprint, Solid, make_triangle

#: Opacity below which a material's faces are dropped (glass).
MIN_OPACITY = 0.5


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 indexing them."""

    vertices: NDArray[np.float64]
    triangles: NDArray[np.int64]

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        if not np.all(np.isfinite(v)):
            raise ValueError("mesh vertices must be finite")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"triangle indices must be in [0, {len(v)}), got "
                             f"[{f.min()}, {f.max()}]")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", f)

    @property
    def corners(self) -> NDArray[np.float64]:
        """(F, 3, 3): each triangle's three corners."""
        return self.vertices[self.triangles]

    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(lo (3,), hi (3,)) of the vertices that triangles use."""
        used = self.vertices[np.unique(self.triangles)] if len(self.triangles) else \
            np.zeros((1, 3))
        return used.min(0), used.max(0)

    def transformed(self, matrix: ArrayLike, offset: ArrayLike = (0.0, 0.0, 0.0)
                    ) -> TriangleMesh:
        """The mesh with every vertex ``v`` mapped to ``matrix @ v + offset`` (``matrix``
        (3, 3), any linear map: a rotation, an axis swap, a scale)."""
        m = np.asarray(matrix, dtype=np.float64).reshape(3, 3)
        return TriangleMesh(self.vertices @ m.T + np.asarray(offset, float), self.triangles)


def _materials(path: Path) -> dict[str, float]:
    """Opacity by material name of an MTL file (1 where it says nothing)."""
    opacity: dict[str, float] = {}
    name = None
    for raw in path.read_text(encoding="latin-1").splitlines():
        parts = raw.split()
        if not parts:
            continue
        key = parts[0]
        if key == "newmtl" and len(parts) > 1:
            name = " ".join(parts[1:])
            opacity[name] = 1.0
        elif name is not None and key in ("d", "Tr") and len(parts) > 1:
            try:
                value = float(parts[-1])
            except ValueError:
                continue
            opacity[name] = value if key == "d" else 1.0 - value
    return opacity


def read_obj(path: str | Path) -> TriangleMesh:
    """The opaque faces of a Wavefront OBJ file as triangles (its units, its axes).

    Raises ``ValueError`` naming the line for a face that points at no vertex and when the
    file has no face at all.
    """
    path = Path(path)
    vertices: list[tuple[float, float, float]] = []
    triangles: list[tuple[int, int, int]] = []
    opacity: dict[str, float] = {}
    visible = True
    for number, raw in enumerate(path.read_text(encoding="latin-1").splitlines(), 1):
        parts = raw.split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            vertices.append((float(parts[1]), float(parts[2]), float(parts[3])))
        elif key == "f" and visible:
            idx = []
            for token in parts[1:]:
                i = int(token.split("/")[0])
                i = i - 1 if i > 0 else len(vertices) + i
                if not 0 <= i < len(vertices):
                    raise ValueError(f"{path}:{number}: face vertex {token} does not exist")
                idx.append(i)
            triangles.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
        elif key == "mtllib":
            library = path.parent / " ".join(parts[1:])
            if library.is_file():
                opacity.update(_materials(library))
        elif key == "usemtl":
            visible = opacity.get(" ".join(parts[1:]), 1.0) >= MIN_OPACITY
    if not triangles:
        raise ValueError(f"{path}: no opaque face")
    return TriangleMesh(np.array(vertices), np.array(triangles))


def mesh_solids(mesh: TriangleMesh, reflectance: float = 0.5) -> list[Solid]:
    """The mesh's triangles as solids (degenerate ones, of no area, left out)."""
    c = mesh.corners
    area2 = np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    return [make_triangle(t[0], t[1], t[2], reflectance) for t in c[area2 > 1e-12]]


def seat_centre(mesh: TriangleMesh, seat_height_m: float | None = None,
                band_m: float = 0.03) -> NDArray[np.float64]:
    """The centre of a seat's top (furniture frame, metres): the area-weighted centroid of the
    horizontal faces from ``band_m`` below the seat height to 2 cm above it (the seat height
    ``seat_height_m``, or the top of the largest horizontal area between 0.3 and 0.9 m), 2 cm
    under their surface (a seat's middle, as the built-in chairs' seat boxes have it)."""
    c = mesh.corners
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    area = 0.5 * np.linalg.norm(n, axis=1)
    up = np.abs(n[:, 2]) > 0.8 * np.maximum(2.0 * area, 1e-15)
    z = c[:, :, 2].mean(1)
    if seat_height_m is None:
        bins = np.arange(0.3, 0.9 + 1e-9, 0.02)
        hist, _ = np.histogram(z[up], bins=bins, weights=area[up])
        if not np.any(hist > 0):
            raise ValueError("no upward-facing face between 0.3 and 0.9 m: not a seat")
        seat_height_m = float(bins[int(np.argmax(hist)) + 1])
    near = up & (z > seat_height_m - band_m) & (z < seat_height_m + 0.02)
    if not np.any(near):
        lo, hi = mesh.bounds()
        return np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), seat_height_m - 0.02])
    w = area[near]
    xy = (c[near, :, :2].mean(1) * w[:, None]).sum(0) / w.sum()
    top = float(np.average(z[near], weights=w))
    return np.array([xy[0], xy[1], top - 0.02])


def mesh_assembly(mesh: TriangleMesh, kind: str, design: str, *,
                  seat_height_m: float | None = None, reflectance: float = 0.5) -> Assembly:
    """A piece of furniture of a mesh already in the furniture frame (metres, on the floor,
    x the front). Chairs and stools: the reference is the seat centre (:func:`seat_centre`);
    others the centre of their top. No part boxes."""
    lo, hi = mesh.bounds()
    if kind in ("chair", "stool"):
        ref = seat_centre(mesh, seat_height_m)
    else:
        ref = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), hi[2]])
    footprint = Footprint((float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[1] + hi[1]))),
                          (float(0.5 * (hi[0] - lo[0])), float(0.5 * (hi[1] - lo[1]))), 0.0)
    return Assembly(kind, design, mesh_solids(mesh, reflectance), [], ref, footprint)


def normalised(mesh: TriangleMesh, size_m: Iterable[float], rotation: ArrayLike | None = None,
               up_axis: str = "y", front_axis: str = "z") -> TriangleMesh:
    """A model's mesh in the furniture frame: turned by ``rotation`` (3, 3) first when given,
    then axes swapped so that ``up_axis`` is z and ``front_axis`` x, scaled to ``size_m``
    (width across, depth front to back, height, metres) and set on the floor, centred over
    the origin (the convention of furniture libraries such as Sweet Home 3D's: y up, the
    front towards +z)."""
    m = mesh if rotation is None else mesh.transformed(rotation)
    axis = {"x": 0, "y": 1, "z": 2}
    up, front = axis[up_axis.lstrip("-")], axis[front_axis.lstrip("-")]
    if up == front:
        raise ValueError("up and front axes must differ")
    swap = np.zeros((3, 3))
    swap[0, front] = -1.0 if front_axis.startswith("-") else 1.0
    swap[2, up] = -1.0 if up_axis.startswith("-") else 1.0
    swap[1] = np.cross(swap[2], swap[0])  # y = z × x, a right-handed frame
    m = m.transformed(swap)
    lo, hi = m.bounds()
    width, depth, height = (float(v) for v in size_m)
    ext = hi - lo
    if np.any(ext <= 0.0) or min(width, depth, height) <= 0.0:
        raise ValueError(f"a model of extent {ext.tolist()} cannot be sized to "
                         f"{[width, depth, height]}")
    scale = np.array([depth, width, height]) / ext
    centre = 0.5 * (lo + hi)
    offset = -scale * np.array([centre[0], centre[1], lo[2]])
    return m.transformed(np.diag(scale), offset)


def chair_faces_front(mesh: TriangleMesh, seat_height_m: float) -> bool:
    """Whether a chair mesh in the furniture frame has its back behind the seat (-x): the
    mean x of what rises 20 cm above the seat is behind the seat's centre."""
    v = mesh.vertices[np.unique(mesh.triangles)]
    high = v[v[:, 2] > seat_height_m + 0.2]
    if len(high) == 0:
        return True
    return bool(high[:, 0].mean() < seat_centre(mesh, seat_height_m)[0])
