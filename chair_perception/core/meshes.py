"""Furniture from mesh files: Wavefront OBJ models as triangles for the range-camera simulator.

The built-in furniture (``scenes.py``) is made of boxes, cylinders and spheres. A chair modelled
by a designer is a mesh: curved shells, rounded legs, cushions, bevelled edges. This module
reads such a model and turns it into an :class:`~chair_perception.core.scenes.Assembly` in
the simulator's furniture frame (origin on the floor, x the direction a sitter faces, z up),
with the ground truth the evaluation needs: the seat centre and the yaw of a chair, the top
centre of a table. Part boxes (legs, seat, back) are not known for a mesh and are left out.

Only what a depth camera sees is read: vertices and faces (polygons are split into
triangles by ear clipping; texture and normal indices are ignored), and, from the material
library, which materials are transparent (``d`` or ``Tr``): a time-of-flight camera sees
through glass, so faces of a material with opacity under one half are marked not opaque.
They still count in the model's size (a furniture library sizes the whole model) but are not
turned into solids.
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
    """Vertices (V, 3) float64, triangles (F, 3) int64 indexing them, and which triangles are
    opaque (F,) (all by default; a transparent one still counts in the model's size)."""

    vertices: NDArray[np.float64]
    triangles: NDArray[np.int64]
    opaque: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        if not np.all(np.isfinite(v)):
            raise ValueError("mesh vertices must be finite")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"triangle indices must be in [0, {len(v)}), got "
                             f"[{f.min()}, {f.max()}]")
        o = np.ones(len(f), dtype=bool) if self.opaque is None else \
            np.asarray(self.opaque, dtype=bool).reshape(-1)
        if len(o) != len(f):
            raise ValueError(f"opaque has {len(o)} entries for {len(f)} triangles")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", f)
        object.__setattr__(self, "opaque", o)

    @property
    def corners(self) -> NDArray[np.float64]:
        """(F, 3, 3): each triangle's three corners."""
        return self.vertices[self.triangles]

    @property
    def opaque_corners(self) -> NDArray[np.float64]:
        """(K, 3, 3): the corners of the opaque triangles (what a depth camera sees)."""
        assert self.opaque is not None
        return self.vertices[self.triangles[self.opaque]]

    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(lo (3,), hi (3,)) of the vertices that triangles use, transparent ones too."""
        used = self.vertices[np.unique(self.triangles)] if len(self.triangles) else \
            np.zeros((1, 3))
        return used.min(0), used.max(0)

    def transformed(self, matrix: ArrayLike, offset: ArrayLike = (0.0, 0.0, 0.0)
                    ) -> TriangleMesh:
        """The mesh with every vertex ``v`` mapped to ``matrix @ v + offset`` (``matrix``
        (3, 3), any linear map: a rotation, an axis swap, a scale)."""
        m = np.asarray(matrix, dtype=np.float64).reshape(3, 3)
        return TriangleMesh(self.vertices @ m.T + np.asarray(offset, float), self.triangles,
                            self.opaque)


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


def _beside(folder: Path, name: str) -> Path | None:
    """The file ``name`` in ``folder``, or one whose name differs only in case."""
    exact = folder / name
    if exact.is_file():
        return exact
    lower = name.lower()
    return next((p for p in folder.glob("*") if p.name.lower() == lower and p.is_file()), None)


def _polygon_triangles(points: NDArray[np.float64]) -> list[tuple[int, int, int]]:
    """Triangles (local indices) of a planar polygon (n, 3) in order, by ear clipping in
    the plane of its Newell normal (a concave polygon is not filled in); a fan when the
    polygon is degenerate."""
    n = len(points)
    if n == 3:
        return [(0, 1, 2)]
    normal = np.cross(points, np.roll(points, -1, axis=0)).sum(0)
    size = float(np.linalg.norm(normal))
    if size < 1e-15:
        return [(0, k, k + 1) for k in range(1, n - 1)]
    normal /= size
    u = points[1] - points[0] if np.linalg.norm(points[1] - points[0]) > 0 else \
        np.array([1.0, 0.0, 0.0])
    u = u - normal * float(u @ normal)
    if np.linalg.norm(u) < 1e-15:
        return [(0, k, k + 1) for k in range(1, n - 1)]
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    xy = np.column_stack([points @ u, points @ w])

    def cross(o: int, a: int, b: int) -> float:
        return float((xy[a, 0] - xy[o, 0]) * (xy[b, 1] - xy[o, 1])
                     - (xy[a, 1] - xy[o, 1]) * (xy[b, 0] - xy[o, 0]))

    left = list(range(n))
    out: list[tuple[int, int, int]] = []
    while len(left) > 3:
        for k in range(len(left)):
            a, b, c = left[k - 1], left[k], left[(k + 1) % len(left)]
            if cross(a, b, c) <= 1e-18:
                continue  # reflex (or flat) corner: not an ear
            inside = False
            for q in left:
                if q in (a, b, c):
                    continue
                if cross(a, b, q) >= 0 and cross(b, c, q) >= 0 and cross(c, a, q) >= 0:
                    inside = True
                    break
            if not inside:
                out.append((a, b, c))
                del left[k]
                break
        else:  # no ear (self-intersecting or numerically flat): fan the rest
            out.extend((left[0], left[k], left[k + 1]) for k in range(1, len(left) - 1))
            return out
    out.append((left[0], left[1], left[2]))
    return out


def read_obj(path: str | Path) -> TriangleMesh:
    """The faces of a Wavefront OBJ file as triangles (its units, its axes), those of
    transparent materials (opacity under :data:`MIN_OPACITY`) marked not opaque. Polygons
    are split by ear clipping.

    Raises ``ValueError`` naming the line for a malformed vertex or face, for a face that
    points at no vertex, and when the file has no opaque face at all.
    """
    path = Path(path)
    vertices: list[tuple[float, float, float]] = []
    faces: list[tuple[list[int], str]] = []
    opacity: dict[str, float] = {}
    material = ""
    for number, raw in enumerate(path.read_text(encoding="latin-1").splitlines(), 1):
        parts = raw.split()
        if not parts:
            continue
        key = parts[0]
        try:
            if key == "v":
                vertices.append((float(parts[1]), float(parts[2]), float(parts[3])))
            elif key == "f":
                idx = []
                for token in parts[1:]:
                    i = int(token.split("/")[0])
                    idx.append(i - 1 if i > 0 else len(vertices) + i)
                faces.append((idx, material))
            elif key == "mtllib":
                for name in parts[1:]:
                    library = _beside(path.parent, name)
                    if library is not None:
                        opacity.update(_materials(library))
            elif key == "usemtl":
                material = " ".join(parts[1:])
        except (IndexError, ValueError) as exc:
            raise ValueError(f"{path}:{number}: cannot read {raw.strip()!r} ({exc})") from exc
    v = np.array(vertices, dtype=np.float64).reshape(-1, 3)
    triangles: list[tuple[int, int, int]] = []
    opaque: list[bool] = []
    for idx, mat in faces:
        bad = [i for i in idx if not 0 <= i < len(v)]
        if bad:
            raise ValueError(f"{path}: a face refers to vertex {bad[0] + 1} of {len(v)}")
        if len(idx) < 3:
            continue  # a face of one or two corners (an edge) has no area
        see = opacity.get(mat, 1.0) >= MIN_OPACITY
        for a, b, c in _polygon_triangles(v[idx]):
            triangles.append((idx[a], idx[b], idx[c]))
            opaque.append(see)
    if not any(opaque):
        raise ValueError(f"{path}: no opaque face")
    return TriangleMesh(v, np.array(triangles), np.array(opaque))


def mesh_solids(mesh: TriangleMesh, reflectance: float = 0.5) -> list[Solid]:
    """The mesh's opaque triangles as solids (degenerate ones, of no area, left out)."""
    c = mesh.opaque_corners
    area2 = np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    return [make_triangle(t[0], t[1], t[2], reflectance) for t in c[area2 > 1e-12]]


def _top_layer(z: NDArray[np.float64], area: NDArray[np.float64], lo: float, hi: float,
               step_m: float = 0.01) -> float | None:
    """The height of the highest 1 cm layer in [lo, hi) whose horizontal area is at least
    a third of the largest layer's there (a seat's top, not its underside), or None."""
    bins = np.arange(lo, hi + step_m, step_m)
    hist, _ = np.histogram(z, bins=bins, weights=area)
    if not np.any(hist > 0):
        return None
    top = int(np.nonzero(hist >= hist.max() / 3.0)[0].max())
    return float(0.5 * (bins[top] + bins[top + 1]))


def seat_centre(mesh: TriangleMesh, seat_height_m: float | None = None,
                band_m: float = 0.04) -> NDArray[np.float64]:
    """The centre of a seat's top (furniture frame, metres): the area-weighted centroid of
    the horizontal opaque faces of the seat's top layer, 2 cm under it (a seat's middle, as
    the built-in chairs' seat boxes have it). The top layer is the highest horizontal layer
    from ``band_m`` under the seat height (``seat_height_m``) to 2 cm over it; without a
    seat height, the highest layer of the model's largest horizontal area between 0.3 and
    0.9 m (either way a seat's top, not its underside, whichever way its faces wind)."""
    c = mesh.opaque_corners
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    area = 0.5 * np.linalg.norm(n, axis=1)
    flat = np.abs(n[:, 2]) > 0.8 * np.maximum(2.0 * area, 1e-15)
    z = c[:, :, 2].mean(1)
    if seat_height_m is None:
        bins = np.arange(0.3, 0.9 + 1e-9, 0.02)
        hist, _ = np.histogram(z[flat], bins=bins, weights=area[flat])
        if not np.any(hist > 0):
            raise ValueError("no horizontal face between 0.3 and 0.9 m: not a seat")
        k = int(np.argmax(hist))
        seat_height_m = float(bins[k + 1])
    top = _top_layer(z[flat], area[flat], seat_height_m - band_m, seat_height_m + 0.02)
    if top is None:
        lo, hi = mesh.bounds()
        return np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), seat_height_m - 0.02])
    near = flat & (np.abs(z - top) <= 0.01)
    w = area[near]
    xy = (c[near, :, :2].mean(1) * w[:, None]).sum(0) / w.sum()
    return np.array([xy[0], xy[1], float(np.average(z[near], weights=w)) - 0.02])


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
    return Assembly(kind, design, mesh_solids(mesh, reflectance), [], ref,
                    Footprint.of_bounds(lo, hi))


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
