"""Scenes of solids for the range-camera simulator: primitives, furniture designs, layouts.

Frames and units: the ``world`` frame has its floor at z = 0, metres, radians. Every piece of
furniture is built in its own local frame (origin on the floor under its reference point,
x forward — for a chair the direction the sitter faces —, z up) and placed with (x, y, yaw).

Primitive solids (what the ray caster in ``camera.py`` intersects):

- ``PLANE``: infinite plane through ``center_m`` with normal ``rotation[:, 2]`` (the floor);
- ``BOX``: oriented box, centre ``center_m``, full 3D rotation ``rotation`` (local → world),
  half extents ``half_extents_m``;
- ``CYLINDER``: capped cylinder, centre ``center_m``, axis ``rotation[:, 2]`` (any direction),
  ``half_extents_m = (radius, radius, half_length)``;
- ``SPHERE``: ``half_extents_m = (radius, radius, radius)``. Capsules are a cylinder and two
  spheres;
- ``TRIANGLE``: one face of a mesh: ``center_m`` its centroid, the columns of ``rotation`` its
  three corners less the centroid (so that a rigid transform moves it as any other solid),
  ``half_extents_m`` zero. Furniture models from files (``meshes.py``) are triangles.

Chairs come from named design families (:data:`CHAIR_DESIGNS`), split into
:data:`TRAIN_DESIGNS` and :data:`HELDOUT_DESIGNS` so that a detector can be judged on designs it
was never trained on. Every generator takes an injected ``numpy.random.Generator`` and samples
its dimensions from ranges that cover real furniture (seat 0.40–0.50 m high, 0.38–0.50 m wide,
legs 2–5 cm, ...). Built-in scenes: :data:`SCENE_NAMES`, built by :func:`build_scene`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from chair_perception.core.ground_truth import ObjectTruth, PartBox

PLANE = 0
BOX = 1
CYLINDER = 2
SPHERE = 3
TRIANGLE = 4
#: Packed rows of the ray caster's own (never solids): a bounding sphere over the rows that
#: follow it, whose number is in column 19 (see :func:`pack_solids`). A ``BOUND`` holds one
#: object's run of triangles and its ``LEAF_BOUND`` rows, each of which holds some of them.
BOUND = 5
LEAF_BOUND = 6
#: Triangles of one object under one packed bounding sphere.
TRIANGLES_PER_BOUND = 32

#: Columns of a packed primitive row (see :meth:`Scene.packed`).
PACKED_COLUMNS = 20
_I3 = np.eye(3)


# =========================================================================== primitives


@dataclass(frozen=True, eq=False)
class Solid:
    """One primitive solid in some frame (see the module docstring for the four kinds).

    ``reflectance`` in (0, 1] is the diffuse (Lambertian) reflectance at the camera's infrared
    wavelength; ``object_id`` the id of the object it belongs to, -1 for the room.
    """

    kind: int
    center_m: NDArray[np.float64]
    rotation: NDArray[np.float64]
    half_extents_m: NDArray[np.float64]
    reflectance: float = 0.5
    object_id: int = -1

    def __post_init__(self) -> None:
        if self.kind not in (PLANE, BOX, CYLINDER, SPHERE, TRIANGLE):
            raise ValueError(f"unknown solid kind {self.kind}")
        c = np.asarray(self.center_m, dtype=np.float64).reshape(3)
        r = np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
        h = np.asarray(self.half_extents_m, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r)) and np.all(np.isfinite(h))):
            raise ValueError("solid parameters must be finite")
        if np.any(h < 0):
            raise ValueError(f"half extents must be >= 0, got {h.tolist()}")
        if not 0.0 < self.reflectance <= 1.0:
            raise ValueError(f"reflectance must be in (0, 1], got {self.reflectance}")
        object.__setattr__(self, "center_m", c)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "half_extents_m", h)

    @property
    def axis(self) -> NDArray[np.float64]:
        """The solid's local z axis in its frame (plane normal, cylinder axis)."""
        return self.rotation[:, 2]

    def bounding_radius(self) -> float:
        """Radius of a sphere about ``center_m`` that holds the solid (inf for planes)."""
        h = self.half_extents_m
        if self.kind == PLANE:
            return math.inf
        if self.kind == BOX:
            return float(np.linalg.norm(h))
        if self.kind == CYLINDER:
            return float(math.hypot(h[0], h[2]))
        if self.kind == TRIANGLE:
            return float(np.linalg.norm(self.rotation, axis=0).max())
        return float(h[0])

    def aabb(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Axis-aligned bounds (lo (3,), hi (3,)) of the solid in its frame."""
        h = self.half_extents_m
        if self.kind == PLANE:
            return np.full(3, -np.inf), np.full(3, np.inf)
        if self.kind == BOX:
            ext = np.abs(self.rotation) @ h
        elif self.kind == CYLINDER:
            a = self.axis
            ext = np.abs(a) * h[2] + h[0] * np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0))
        elif self.kind == TRIANGLE:
            return (self.center_m + self.rotation.min(axis=1),
                    self.center_m + self.rotation.max(axis=1))
        else:
            ext = np.full(3, h[0])
        return self.center_m - ext, self.center_m + ext

    def surface_samples(self, n: int = 32) -> NDArray[np.float64]:
        """Points (K, 3) on the solid's hull whose bounding box is the solid's, for part boxes.

        Boxes give their 8 corners; cylinders points on both rim circles (``n`` each);
        spheres the 6 axis extremes plus ``n`` points on the equator and two meridians;
        triangles their corners.
        """
        h = self.half_extents_m
        if self.kind == TRIANGLE:
            return self.rotation.T + self.center_m
        if self.kind == BOX:
            signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
            return (signs * h) @ self.rotation.T + self.center_m
        if self.kind == CYLINDER:
            ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
            rim = np.stack([h[0] * np.cos(ang), h[0] * np.sin(ang), np.zeros(n)], 1)
            lift = np.array([0.0, 0.0, h[2]])
            pts = np.concatenate([rim - lift, rim + lift])
            return pts @ self.rotation.T + self.center_m
        if self.kind == SPHERE:
            ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
            c, s, z = np.cos(ang), np.sin(ang), np.zeros(n)
            pts = np.concatenate([np.stack(v, 1) for v in ((c, s, z), (c, z, s), (z, c, s))])
            return h[0] * pts + self.center_m
        raise ValueError("a plane has no finite surface samples")

    def contains(self, points: ArrayLike, tolerance_m: float = 1e-6) -> NDArray[np.bool_]:
        """Which points (N, 3) lie inside the solid (planes: on or below the plane; a
        triangle holds none)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64)) - self.center_m
        if self.kind == TRIANGLE:
            return np.zeros(len(p), dtype=bool)
        local = p @ self.rotation
        h = self.half_extents_m
        if self.kind == PLANE:
            return local[:, 2] <= tolerance_m
        if self.kind == BOX:
            return np.all(np.abs(local) <= h + tolerance_m, axis=1)
        if self.kind == CYLINDER:
            radial = np.hypot(local[:, 0], local[:, 1])
            return (radial <= h[0] + tolerance_m) & (np.abs(local[:, 2]) <= h[2] + tolerance_m)
        return np.linalg.norm(local, axis=1) <= h[0] + tolerance_m

    def transformed(self, transform: ArrayLike) -> Solid:
        """The solid moved by a rigid transform (4, 4)."""
        t = np.asarray(transform, dtype=np.float64)
        return Solid(
            self.kind,
            t[:3, :3] @ self.center_m + t[:3, 3],
            t[:3, :3] @ self.rotation,
            self.half_extents_m.copy(),
            self.reflectance,
            self.object_id,
        )

    def with_object(self, object_id: int) -> Solid:
        return Solid(self.kind, self.center_m, self.rotation, self.half_extents_m,
                     self.reflectance, object_id)


def _rotation_to(axis: ArrayLike) -> NDArray[np.float64]:
    """A rotation (3, 3) whose z column is the unit vector along ``axis`` (x column near +x)."""
    a = np.asarray(axis, dtype=np.float64)
    norm = float(np.linalg.norm(a))
    if norm < 1e-12:
        raise ValueError("axis must be non-zero")
    z = a / norm
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - z * float(ref @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], 1)


def rotation_y(angle_rad: float) -> NDArray[np.float64]:
    """Rotation (3, 3) about +y (tilts a chair back backwards for a positive angle when the
    back is on the chair's -x side and the rotation is applied about the back's bottom edge)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_z(angle_rad: float) -> NDArray[np.float64]:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_box(
    center: ArrayLike, size: ArrayLike, rotation: ArrayLike | None = None,
    reflectance: float = 0.5,
) -> Solid:
    """Box of full extents ``size`` (3,) metres about ``center`` (3,), turned by ``rotation``."""
    r = _I3 if rotation is None else rotation
    return Solid(BOX, np.asarray(center, float), np.asarray(r, float),
                 0.5 * np.asarray(size, float), reflectance)


def make_box_between(
    p0: ArrayLike, p1: ArrayLike, thickness: ArrayLike, reflectance: float = 0.5,
    twist_rad: float = 0.0,
) -> Solid:
    """Square (or rectangular, ``thickness`` (2,)) bar from ``p0`` to ``p1`` (a splayed leg)."""
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    t = np.broadcast_to(np.asarray(thickness, float), (2,))
    rot = _rotation_to(b - a) @ rotation_z(twist_rad)
    return Solid(BOX, 0.5 * (a + b), rot,
                 np.array([0.5 * t[0], 0.5 * t[1], 0.5 * float(np.linalg.norm(b - a))]),
                 reflectance)


def make_cylinder(p0: ArrayLike, p1: ArrayLike, radius: float, reflectance: float = 0.5) -> Solid:
    """Capped cylinder of ``radius`` whose axis runs from ``p0`` to ``p1`` (any direction)."""
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    length = float(np.linalg.norm(b - a))
    return Solid(CYLINDER, 0.5 * (a + b), _rotation_to(b - a),
                 np.array([radius, radius, 0.5 * length]), reflectance)


def make_sphere(center: ArrayLike, radius: float, reflectance: float = 0.5) -> Solid:
    return Solid(SPHERE, np.asarray(center, float), _I3, np.full(3, float(radius)), reflectance)


def make_capsule(p0: ArrayLike, p1: ArrayLike, radius: float,
                 reflectance: float = 0.5) -> list[Solid]:
    """A capsule (cylinder with hemispherical ends) as three solids."""
    return [make_cylinder(p0, p1, radius, reflectance), make_sphere(p0, radius, reflectance),
            make_sphere(p1, radius, reflectance)]


def make_plane(point: ArrayLike, normal: ArrayLike, reflectance: float = 0.5) -> Solid:
    return Solid(PLANE, np.asarray(point, float), _rotation_to(normal), np.zeros(3), reflectance)


def make_triangle(a: ArrayLike, b: ArrayLike, c: ArrayLike, reflectance: float = 0.5) -> Solid:
    """The triangle of corners ``a``, ``b``, ``c`` (3,) (either side faces the camera)."""
    corners = np.stack([np.asarray(v, float).reshape(3) for v in (a, b, c)], 1)
    centre = corners.mean(axis=1)
    return Solid(TRIANGLE, centre, corners - centre[:, None], np.zeros(3), reflectance)


def _bar(p0: ArrayLike, p1: ArrayLike, thickness: float, round_: bool, refl: float) -> Solid:
    if round_:
        return make_cylinder(p0, p1, 0.5 * thickness, refl)
    return make_box_between(p0, p1, thickness, refl)


# =========================================================================== footprints


@dataclass(frozen=True)
class Footprint:
    """An oriented rectangle on the floor: centre (x, y), half extents (hx, hy), yaw."""

    center_xy: tuple[float, float]
    half_xy: tuple[float, float]
    yaw_rad: float

    @staticmethod
    def of_bounds(lo: ArrayLike, hi: ArrayLike) -> Footprint:
        """The axis-aligned rectangle under the box ``lo``–``hi`` (3,) (or (2,))."""
        a, b = np.asarray(lo, float), np.asarray(hi, float)
        return Footprint((float(0.5 * (a[0] + b[0])), float(0.5 * (a[1] + b[1]))),
                         (float(0.5 * (b[0] - a[0])), float(0.5 * (b[1] - a[1]))), 0.0)

    def corners(self) -> NDArray[np.float64]:
        """The 4 corners (4, 2)."""
        hx, hy = self.half_xy
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center_xy)

    def overlaps(self, other: Footprint, margin_m: float = 0.0) -> bool:
        """Separating-axis test of the two rectangles, each grown by ``margin_m / 2``."""
        a, b = self.grown(0.5 * margin_m), other.grown(0.5 * margin_m)
        ca, cb = a.corners(), b.corners()
        for fp in (a, b):
            c, s = math.cos(fp.yaw_rad), math.sin(fp.yaw_rad)
            for axis in (np.array([c, s]), np.array([-s, c])):
                pa, pb = ca @ axis, cb @ axis
                if pa.max() < pb.min() or pb.max() < pa.min():
                    return False
        return True

    def grown(self, margin_m: float) -> Footprint:
        return Footprint(self.center_xy, (self.half_xy[0] + margin_m, self.half_xy[1] + margin_m),
                         self.yaw_rad)

    def distance_to(self, points_xy: ArrayLike) -> NDArray[np.float64]:
        """Distance (N,) from points (N, 2) to the rectangle (0 inside)."""
        p = np.atleast_2d(np.asarray(points_xy, float)) - np.asarray(self.center_xy)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        local = np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1]], 1)
        d = np.maximum(np.abs(local) - np.asarray(self.half_xy), 0.0)
        return np.hypot(d[:, 0], d[:, 1])


# =========================================================================== assemblies


@dataclass
class Assembly:
    """A piece of furniture in its local frame, before placement.

    ``parts``: (part type, the solids the part box must bound, oriented) — oriented parts get a
    box turned with the object's yaw (seats, backs, plates); the others an axis-aligned box
    (legs). ``reference_m`` (3,) is the object's reference point (seat centre, top centre);
    ``footprint`` its floor rectangle (local frame).
    """

    kind: str
    design: str
    solids: list[Solid]
    parts: list[tuple[str, list[Solid], bool]]
    reference_m: NDArray[np.float64]
    footprint: Footprint


@dataclass(frozen=True, eq=False)
class Furniture:
    """A placed object: its solids (world frame, ``object_id`` set), truth and footprint."""

    truth: ObjectTruth
    solids: tuple[Solid, ...]
    footprint: Footprint


def _part_box(part_type: str, solids: Sequence[Solid], yaw: float) -> PartBox:
    """The box turned by ``yaw`` about z that bounds ``solids`` (world frame)."""
    pts = np.concatenate([s.surface_samples() for s in solids])
    rot = rotation_z(yaw)
    local = pts @ rot  # world → yaw frame
    lo, hi = local.min(0), local.max(0)
    return PartBox(part_type, rot @ (0.5 * (lo + hi)), hi - lo, yaw)


def placed_footprint(assembly: Assembly, x: float, y: float, yaw: float) -> Footprint:
    """The floor rectangle of ``assembly`` placed at (x, y) turned by ``yaw``."""
    fp = assembly.footprint
    c = rotation_z(yaw)[:2, :2] @ np.asarray(fp.center_xy) + (x, y)
    return Footprint((float(c[0]), float(c[1])), fp.half_xy, fp.yaw_rad + yaw)


def place(assembly: Assembly, x: float, y: float, yaw: float, object_id: int) -> Furniture:
    """Place ``assembly`` at (x, y) on the floor turned by ``yaw``; compute its ground truth."""
    t = np.eye(4)
    t[:3, :3] = rotation_z(yaw)
    t[:3, 3] = (x, y, 0.0)
    solids = tuple(s.transformed(t).with_object(object_id) for s in assembly.solids)
    parts = []
    for part_type, group, oriented in assembly.parts:
        placed = [s.transformed(t) for s in group]
        parts.append(_part_box(part_type, placed, yaw if oriented else 0.0))
    ref = t[:3, :3] @ assembly.reference_m + t[:3, 3]
    footprint = placed_footprint(assembly, x, y, yaw)
    yaw_w = math.atan2(math.sin(yaw), math.cos(yaw))
    truth = ObjectTruth(object_id, assembly.kind, assembly.design, ref, yaw_w, tuple(parts))
    return Furniture(truth, solids, footprint)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


# --------------------------------------------------------------------------- materials


def _wood(rng: np.random.Generator) -> float:
    return _u(rng, 0.25, 0.6)


def _frame_material(rng: np.random.Generator) -> float:
    """Wood, painted or metal frames; occasionally black (low return, dropouts)."""
    choice = rng.integers(4)
    if choice == 0:
        return _u(rng, 0.06, 0.15)
    if choice == 1:
        return _u(rng, 0.5, 0.85)
    return _wood(rng)


def _upholstery(rng: np.random.Generator) -> float:
    return _u(rng, 0.06, 0.15) if rng.random() < 0.35 else _u(rng, 0.2, 0.8)


# =========================================================================== chairs


@dataclass
class _ChairDims:
    seat_h: float  # top of the seat above the floor
    seat_w: float  # along y
    seat_d: float  # along x
    seat_t: float
    leg_t: float
    leg_round: bool
    inset: float
    back_h: float  # top of the back above the seat
    back_tilt: float
    back_t: float
    frame_refl: float
    seat_refl: float

    @staticmethod
    def sample(rng: np.random.Generator, **override: float | bool) -> _ChairDims:
        d = _ChairDims(
            seat_h=_u(rng, 0.40, 0.50),
            seat_w=_u(rng, 0.38, 0.50),
            seat_d=_u(rng, 0.38, 0.50),
            seat_t=_u(rng, 0.02, 0.06),
            leg_t=_u(rng, 0.02, 0.05),
            leg_round=bool(rng.random() < 0.5),
            inset=_u(rng, 0.0, 0.05),
            back_h=_u(rng, 0.35, 0.52),
            back_tilt=_u(rng, 0.0, 0.26),
            back_t=_u(rng, 0.015, 0.04),
            frame_refl=_frame_material(rng),
            seat_refl=_upholstery(rng),
        )
        for k, v in override.items():
            setattr(d, k, v)
        return d

    def leg_xy(self) -> list[tuple[float, float]]:
        """Top centres (x, y) of four legs: front-left, front-right, rear-left, rear-right."""
        ax = 0.5 * self.seat_d - self.inset - 0.5 * self.leg_t
        ay = 0.5 * self.seat_w - self.inset - 0.5 * self.leg_t
        return [(ax, ay), (ax, -ay), (-ax, ay), (-ax, -ay)]


class _ChairBuilder:
    """Collects the solids and part groups of one chair in its local frame."""

    def __init__(self, design: str, dims: _ChairDims) -> None:
        self.design = design
        self.d = dims
        self.solids: list[Solid] = []
        self.groups: dict[str, list[list[Solid]]] = {}

    def add(self, part: str | None, solids: Solid | list[Solid], separate: bool = False) -> None:
        items = solids if isinstance(solids, list) else [solids]
        self.solids.extend(items)
        if part is None:
            return
        groups = self.groups.setdefault(part, [])
        if separate or not groups:
            groups.append(list(items))
        else:
            groups[0].extend(items)

    # ---------------------------------------------------------------- seat
    def seat(self, rng: np.random.Generator, round_seat: bool = False,
             apron: bool | None = None) -> None:
        d = self.d
        top, t = d.seat_h, d.seat_t
        if round_seat:
            r = 0.5 * max(d.seat_w, d.seat_d)
            self.add("seat", make_cylinder((0, 0, top - t), (0, 0, top), r, d.seat_refl))
        else:
            overhang = _u(rng, 0.0, 0.02)
            self.add("seat", make_box((0, 0, top - 0.5 * t),
                                      (d.seat_d + overhang, d.seat_w + overhang, t),
                                      reflectance=d.seat_refl))
        if apron is None:
            apron = bool(rng.random() < 0.4) and not round_seat
        if apron:
            h = _u(rng, 0.04, 0.08)
            z = top - t - 0.5 * h
            ax = 0.5 * d.seat_d - d.inset - 0.5 * d.leg_t
            ay = 0.5 * d.seat_w - d.inset - 0.5 * d.leg_t
            th = 0.018
            self.add("seat", [
                make_box((ax, 0, z), (th, 2 * ay, h), reflectance=d.frame_refl),
                make_box((-ax, 0, z), (th, 2 * ay, h), reflectance=d.frame_refl),
                make_box((0, ay, z), (2 * ax, th, h), reflectance=d.frame_refl),
                make_box((0, -ay, z), (2 * ax, th, h), reflectance=d.frame_refl),
            ])

    # ---------------------------------------------------------------- legs
    def four_legs(self, splay_m: float = 0.0) -> list[tuple[NDArray[np.float64], ...]]:
        """Four legs from the floor to the seat underside; returns (bottom, top) per leg."""
        d = self.d
        z_top = d.seat_h - d.seat_t
        ends: list[tuple[NDArray[np.float64], ...]] = []
        for x, y in d.leg_xy():
            top = np.array([x, y, z_top])
            out = np.array([np.sign(x), np.sign(y)]) * splay_m / math.sqrt(2.0)
            bottom = np.array([x + out[0], y + out[1], 0.0])
            self.add("leg", _bar(bottom, top, d.leg_t, d.leg_round, d.frame_refl), separate=True)
            ends.append((bottom, top))
        return ends

    def stretchers(self, rng: np.random.Generator,
                   ends: list[tuple[NDArray[np.float64], ...]]) -> None:
        """Bars between the legs at 10–25 cm: side, H or box pattern (not part boxes)."""
        d = self.d
        style = rng.integers(3)
        z_top = d.seat_h - d.seat_t
        t = min(d.leg_t, _u(rng, 0.012, 0.025))

        def at(i: int, z: float) -> NDArray[np.float64]:
            b, tp = ends[i]
            return b + (tp - b) * (z / z_top)

        z1 = _u(rng, 0.10, 0.25)
        bars = [(0, 2, z1), (1, 3, z1)]  # sides: front to rear on each side
        if style == 1:
            bars.append((-1, -1, z1))  # H: cross bar between the side bars
        elif style == 2:
            z2 = min(z1 + _u(rng, 0.03, 0.08), z_top - 0.05)
            bars += [(0, 1, z2), (2, 3, z2)]
        for i, j, z in bars:
            if i < 0:
                p0 = 0.5 * (at(0, z) + at(2, z))
                p1 = 0.5 * (at(1, z) + at(3, z))
            else:
                p0, p1 = at(i, z), at(j, z)
            self.add(None, _bar(p0, p1, t, d.leg_round, d.frame_refl))

    # ---------------------------------------------------------------- backs
    def _back_frame(self) -> tuple[float, float, float, NDArray[np.float64]]:
        """Back geometry: rear x, half width, height, and the tilt rotation (about y)."""
        d = self.d
        x_rear = -(0.5 * d.seat_d - d.inset - 0.5 * d.leg_t)
        half_w = 0.5 * d.seat_w - d.inset - 0.5 * d.leg_t
        return x_rear, half_w, d.back_h, rotation_y(-d.back_tilt)

    def _tilted(self, local: NDArray[np.float64], x_rear: float,
                rot: NDArray[np.float64]) -> NDArray[np.float64]:
        """A point given in the back's frame (origin at the seat's rear edge, top surface)."""
        return rot @ local + np.array([x_rear, 0.0, self.d.seat_h])

    def back(self, rng: np.random.Generator, style: str, posts: bool = True) -> None:
        """A back of ``style`` solid / slatted / ladder / framed / single_post / high."""
        d = self.d
        x_rear, half_w, height, rot = self._back_frame()
        post_t = d.leg_t
        pieces: list[Solid] = []
        refl = d.frame_refl
        if posts and style != "single_post":
            for y in (half_w, -half_w):
                p0 = self._tilted(np.array([0.0, y, 0.0]), x_rear, rot)
                p1 = self._tilted(np.array([0.0, y, height]), x_rear, rot)
                pieces.append(_bar(p0, p1, post_t, d.leg_round, refl))
        inner_w = 2 * half_w - (post_t if posts else -post_t)
        if style in ("solid", "high"):
            z0 = _u(rng, 0.05, 0.20) if style == "solid" else _u(rng, 0.02, 0.08)
            panel_h = height - z0
            c = self._tilted(np.array([0.0, 0.0, z0 + 0.5 * panel_h]), x_rear, rot)
            pieces.append(make_box(c, (d.back_t, inner_w, panel_h), rot,
                                   reflectance=d.seat_refl))
        elif style == "slatted":
            n = int(rng.integers(3, 7))
            slat_w = min(_u(rng, 0.02, 0.05), inner_w / (n + 1))
            rail_h = _u(rng, 0.04, 0.10)
            z0 = _u(rng, 0.05, 0.15)
            c = self._tilted(np.array([0.0, 0.0, height - 0.5 * rail_h]), x_rear, rot)
            pieces.append(make_box(c, (d.back_t, inner_w, rail_h), rot, reflectance=refl))
            slat_h = height - rail_h - z0
            for y in np.linspace(-0.5 * inner_w, 0.5 * inner_w, n + 2)[1:-1]:
                c = self._tilted(np.array([0.0, y, z0 + 0.5 * slat_h]), x_rear, rot)
                pieces.append(make_box(c, (0.7 * d.back_t, slat_w, slat_h), rot,
                                       reflectance=refl))
            c = self._tilted(np.array([0.0, 0.0, z0 - 0.015]), x_rear, rot)
            pieces.append(make_box(c, (d.back_t, inner_w, 0.03), rot, reflectance=refl))
        elif style == "ladder":
            n = int(rng.integers(2, 5))
            rail_h = _u(rng, 0.03, 0.07)
            for z in np.linspace(0.15, height - 0.5 * rail_h, n):
                c = self._tilted(np.array([0.0, 0.0, z]), x_rear, rot)
                pieces.append(make_box(c, (d.back_t, inner_w, rail_h), rot, reflectance=refl))
        elif style == "framed":
            top_h = _u(rng, 0.04, 0.12)
            c = self._tilted(np.array([0.0, 0.0, height - 0.5 * top_h]), x_rear, rot)
            pieces.append(make_box(c, (d.back_t, inner_w, top_h), rot, reflectance=refl))
            if rng.random() < 0.6:
                z = _u(rng, 0.08, 0.2)
                c = self._tilted(np.array([0.0, 0.0, z]), x_rear, rot)
                pieces.append(make_box(c, (d.back_t, inner_w, 0.03), rot, reflectance=refl))
        elif style == "single_post":
            pad_h = _u(rng, 0.18, 0.32)
            pad_w = _u(rng, 0.30, max(0.31, 2 * half_w + 0.04))
            x_post = x_rear - 0.03
            z_low = d.seat_h - d.seat_t - 0.02
            p1 = self._tilted(np.array([0.0, 0.0, height - pad_h]), x_post, rot)
            pieces.append(_bar((x_post, 0.0, z_low), p1, _u(rng, 0.03, 0.05), False, refl))
            c = self._tilted(np.array([0.0, 0.0, height - 0.5 * pad_h]), x_post, rot)
            pieces.append(make_box(c, (_u(rng, 0.03, 0.07), pad_w, pad_h), rot,
                                   reflectance=d.seat_refl))
        else:
            raise ValueError(f"unknown back style {style!r}")
        self.add("back", pieces)

    def arms(self, rng: np.random.Generator) -> None:
        """Arm rests on both sides: a front support post and a horizontal rest ("arm" parts)."""
        d = self.d
        height = _u(rng, 0.18, 0.26)
        y = 0.5 * d.seat_w + _u(rng, -0.01, 0.03)
        x_front = 0.5 * d.seat_d - _u(rng, 0.02, 0.08)
        x_back = -(0.5 * d.seat_d - d.inset)
        t = _u(rng, 0.025, 0.05)
        for s in (1.0, -1.0):
            post = _bar((x_front, s * y, d.seat_h - d.seat_t), (x_front, s * y, d.seat_h + height),
                        d.leg_t, d.leg_round, d.frame_refl)
            rest = make_box((0.5 * (x_front + x_back), s * y, d.seat_h + height),
                            (x_front - x_back + 0.04, _u(rng, 0.04, 0.08), t),
                            reflectance=d.frame_refl)
            self.add("arm", [post, rest], separate=True)

    def build(self, kind: str = "chair") -> Assembly:
        parts: list[tuple[str, list[Solid], bool]] = []
        for part, groups in self.groups.items():
            for g in groups:
                parts.append((part, g, part != "leg"))
        seat_solids = [s for p, g, _ in parts if p == "seat" for s in g]
        if seat_solids:
            box = _part_box("seat", seat_solids, 0.0)
            ref = box.center_m
        else:
            ref = np.array([0.0, 0.0, self.d.seat_h])
        fp = Footprint.of_bounds(np.min([s.aabb()[0] for s in self.solids], axis=0),
                                 np.max([s.aabb()[1] for s in self.solids], axis=0))
        return Assembly(kind, f"{kind}/{self.design}", self.solids, parts, ref, fp)


def _four_leg_chair(rng: np.random.Generator, design: str, back_style: str, *,
                    stretchers: float = 0.3, splay: tuple[float, float] = (0.0, 0.0),
                    round_seat: float = 0.0, arms: bool = False, high: bool = False,
                    tilt: tuple[float, float] | None = None) -> Assembly:
    over: dict[str, float | bool] = {}
    if high:
        over["back_h"] = _u(rng, 0.60, 0.85)
    if tilt is not None:
        over["back_tilt"] = _u(rng, *tilt)
    d = _ChairDims.sample(rng, **over)
    b = _ChairBuilder(design, d)
    is_round = bool(rng.random() < round_seat)
    b.seat(rng, round_seat=is_round)
    ends = b.four_legs(splay_m=_u(rng, *splay) if splay[1] > 0 else 0.0)
    if rng.random() < stretchers:
        b.stretchers(rng, ends)
    b.back(rng, back_style, posts=back_style != "single_post")
    if arms:
        b.arms(rng)
    return b.build()


def chair_four_leg_solid(rng: np.random.Generator) -> Assembly:
    """Kitchen / classroom chair: four legs, a solid back panel between rear posts."""
    return _four_leg_chair(rng, "four_leg_solid", "solid", stretchers=0.3)


def chair_four_leg_slatted(rng: np.random.Generator) -> Assembly:
    """Wooden chair with vertical back slats under a top rail."""
    return _four_leg_chair(rng, "four_leg_slatted", "slatted", stretchers=0.5)


def chair_four_leg_framed(rng: np.random.Generator) -> Assembly:
    """Open frame back: two posts, a top rail, sometimes a low rail."""
    return _four_leg_chair(rng, "four_leg_framed", "framed", stretchers=0.3)


def chair_ladder_back(rng: np.random.Generator) -> Assembly:
    """Ladder back: horizontal rails, usually with stretchers between the legs."""
    return _four_leg_chair(rng, "ladder_back", "ladder", stretchers=0.9)


def chair_armchair(rng: np.random.Generator) -> Assembly:
    """Chair with arm rests and a solid or framed back."""
    style = "solid" if rng.random() < 0.5 else "framed"
    return _four_leg_chair(rng, "armchair", style, stretchers=0.3, arms=True)


def chair_high_back(rng: np.random.Generator) -> Assembly:
    """Dining chair with a high (0.6–0.85 m above the seat) upholstered back."""
    return _four_leg_chair(rng, "high_back", "high", stretchers=0.2, high=True,
                           tilt=(0.05, 0.22))


def chair_round_seat_post(rng: np.random.Generator) -> Assembly:
    """Round (or square) seat on four legs, back pad on one central post."""
    return _four_leg_chair(rng, "round_seat_post", "single_post", stretchers=0.4,
                           round_seat=0.7)


def chair_splayed_tilted(rng: np.random.Generator) -> Assembly:
    """Mid-century chair: splayed legs, strongly tilted solid back (held-out design)."""
    return _four_leg_chair(rng, "splayed_tilted", "solid", stretchers=0.1,
                           splay=(0.04, 0.09), tilt=(0.15, 0.30), round_seat=0.3)


def chair_windsor(rng: np.random.Generator) -> Assembly:
    """Splayed round legs with stretchers, round seat, slatted back (held-out design)."""
    over: dict[str, float | bool] = {"leg_round": True, "leg_t": _u(rng, 0.025, 0.04)}
    d = _ChairDims.sample(rng, **over)
    b = _ChairBuilder("windsor", d)
    b.seat(rng, round_seat=bool(rng.random() < 0.5), apron=False)
    ends = b.four_legs(splay_m=_u(rng, 0.03, 0.07))
    b.stretchers(rng, ends)
    b.back(rng, "slatted")
    return b.build()


def _office_chair(rng: np.random.Generator, design: str, n_star: int) -> Assembly:
    """Swivel chair: star base with casters, gas column ("leg"), cushion, back on a post."""
    d = _ChairDims.sample(rng, seat_t=_u(rng, 0.06, 0.10), seat_w=_u(rng, 0.44, 0.52),
                          seat_d=_u(rng, 0.42, 0.50), seat_refl=_upholstery(rng),
                          back_h=_u(rng, 0.40, 0.70), inset=0.0, leg_t=0.04)
    b = _ChairBuilder(design, d)
    metal = _u(rng, 0.1, 0.7)
    base_r = _u(rng, 0.28, 0.34)
    caster_r = _u(rng, 0.022, 0.03)
    arm_z = 2 * caster_r + 0.03
    phase = _u(rng, 0.0, 2 * math.pi)
    for i in range(n_star):
        a = phase + 2 * math.pi * i / n_star
        tip = np.array([base_r * math.cos(a), base_r * math.sin(a), arm_z])
        b.add(None, make_box_between((0, 0, arm_z + 0.01), tip, (0.04, 0.035), metal))
        b.add(None, make_sphere(tip - (0, 0, arm_z - caster_r), caster_r, 0.1))
    column_r = _u(rng, 0.025, 0.035)
    mech_h = _u(rng, 0.03, 0.06)
    z_col = d.seat_h - d.seat_t - mech_h
    b.add("leg", make_cylinder((0, 0, arm_z), (0, 0, z_col), column_r, metal), separate=True)
    b.add(None, make_box((0, 0, z_col + 0.5 * mech_h), (0.2, 0.2, mech_h), reflectance=0.1))
    b.seat(rng, apron=False)
    style = "single_post" if rng.random() < 0.6 else "solid"
    b.back(rng, style, posts=False)
    if rng.random() < 0.5:
        b.arms(rng)
    return b.build()


def chair_office_five_star(rng: np.random.Generator) -> Assembly:
    return _office_chair(rng, "office_five_star", 5)


def chair_office_four_star(rng: np.random.Generator) -> Assembly:
    """Older four-star swivel chair (held-out design)."""
    return _office_chair(rng, "office_four_star", 4)


def chair_cantilever(rng: np.random.Generator) -> Assembly:
    """Tubular cantilever chair: floor runners, front uprights ("legs"), no rear legs."""
    d = _ChairDims.sample(rng, leg_round=True, leg_t=_u(rng, 0.02, 0.028), inset=0.0)
    b = _ChairBuilder("cantilever", d)
    r = 0.5 * d.leg_t
    metal = _u(rng, 0.4, 0.85)
    y = 0.5 * d.seat_w - r
    x_front = 0.5 * d.seat_d + _u(rng, 0.0, 0.05)
    x_back = -0.5 * d.seat_d * _u(rng, 0.2, 0.8)
    z_top = d.seat_h - d.seat_t - r
    for s in (1.0, -1.0):
        b.add(None, make_cylinder((x_back, s * y, r), (x_front, s * y, r), r, metal))
        b.add("leg", make_cylinder((x_front, s * y, r), (x_front, s * y, z_top), r, metal),
              separate=True)
        b.add(None, make_cylinder((x_front, s * y, z_top), (-0.5 * d.seat_d, s * y, z_top),
                                  r, metal))
    b.add(None, make_cylinder((x_back, y, r), (x_back, -y, r), r, metal))
    b.seat(rng, apron=False)
    b.back(rng, "solid" if rng.random() < 0.6 else "framed")
    return b.build()


def chair_sled(rng: np.random.Generator) -> Assembly:
    """Sled base: a floor runner on each side with slanted uprights to the seat (held-out)."""
    d = _ChairDims.sample(rng, leg_round=True, leg_t=_u(rng, 0.018, 0.026), inset=0.01)
    b = _ChairBuilder("sled", d)
    r = 0.5 * d.leg_t
    metal = _u(rng, 0.4, 0.85)
    z_top = d.seat_h - d.seat_t
    out = _u(rng, 0.02, 0.06)
    for x, y in d.leg_xy():
        bottom = (x + math.copysign(out, x), y, r)
        b.add("leg", make_cylinder(bottom, (x, y, z_top), r, metal), separate=True)
    for y in (d.leg_xy()[0][1], d.leg_xy()[1][1]):
        x0 = d.leg_xy()[0][0] + out
        b.add(None, make_cylinder((x0, y, r), (-x0, y, r), r, metal))
    b.seat(rng, apron=False)
    b.back(rng, "solid" if rng.random() < 0.5 else "slatted")
    return b.build()


#: Chair design families: name → generator(rng) -> Assembly (local frame).
CHAIR_GENERATORS: dict[str, Callable[[np.random.Generator], Assembly]] = {
    "chair/four_leg_solid": chair_four_leg_solid,
    "chair/four_leg_slatted": chair_four_leg_slatted,
    "chair/four_leg_framed": chair_four_leg_framed,
    "chair/ladder_back": chair_ladder_back,
    "chair/armchair": chair_armchair,
    "chair/high_back": chair_high_back,
    "chair/round_seat_post": chair_round_seat_post,
    "chair/office_five_star": chair_office_five_star,
    "chair/splayed_tilted": chair_splayed_tilted,
    "chair/windsor": chair_windsor,
    "chair/office_four_star": chair_office_four_star,
    "chair/cantilever": chair_cantilever,
    "chair/sled": chair_sled,
}
CHAIR_DESIGNS: tuple[str, ...] = tuple(CHAIR_GENERATORS)
#: Designs for training; :data:`HELDOUT_DESIGNS` are kept for judging generalisation.
HELDOUT_DESIGNS: tuple[str, ...] = (
    "chair/splayed_tilted",
    "chair/windsor",
    "chair/office_four_star",
    "chair/cantilever",
    "chair/sled",
)
TRAIN_DESIGNS: tuple[str, ...] = tuple(d for d in CHAIR_DESIGNS if d not in HELDOUT_DESIGNS)
DESIGN_SETS: dict[str, tuple[str, ...]] = {
    "all": CHAIR_DESIGNS, "train": TRAIN_DESIGNS, "heldout": HELDOUT_DESIGNS,
}


def resolve_designs(designs: str | Sequence[str] | None) -> tuple[str, ...]:
    """Chair design names from ``None`` (all), a set name (``"train"``, ``"heldout"``,
    ``"all"``) or a list of names (``"chair/"`` prefix optional); ``ValueError`` if unknown."""
    if designs is None:
        return CHAIR_DESIGNS
    if isinstance(designs, str):
        if designs in DESIGN_SETS:
            return DESIGN_SETS[designs]
        designs = [designs]
    out = []
    for name in designs:
        full = name if name.startswith("chair/") else f"chair/{name}"
        if full not in CHAIR_GENERATORS:
            raise ValueError(f"unknown chair design {name!r}; known: {', '.join(CHAIR_DESIGNS)}"
                             f" or one of {', '.join(DESIGN_SETS)}")
        out.append(full)
    if not out:
        raise ValueError("designs must not be empty")
    return tuple(out)


def make_chair(design: str, rng: np.random.Generator) -> Assembly:
    """One chair of family ``design`` (e.g. ``"chair/windsor"``) in its local frame."""
    return CHAIR_GENERATORS[resolve_designs([design])[0]](rng)


# =========================================================================== distractors


def _simple(kind: str, design: str, solids: list[Solid],
            parts: list[tuple[str, list[Solid], bool]], ref: ArrayLike) -> Assembly:
    fp = Footprint.of_bounds(np.min([s.aabb()[0] for s in solids], axis=0),
                             np.max([s.aabb()[1] for s in solids], axis=0))
    return Assembly(kind, design, solids, parts, np.asarray(ref, float), fp)


def _body(kind: str, design: str, solids: list[Solid]) -> Assembly:
    box = _part_box("body", solids, 0.0)
    return _simple(kind, design, solids, [("body", solids, True)], box.center_m)


def _legs_and_top(rng: np.random.Generator, kind: str, design: str, height: float,
                  length: float, width: float, *, round_top: bool, top_t: float,
                  leg_t: float, leg_round: bool, inset: float, n_legs: int, refl: float,
                  top_part: str, splay: float = 0.0, apron: bool = False) -> Assembly:
    solids: list[Solid] = []
    parts: list[tuple[str, list[Solid], bool]] = []
    if round_top:
        top = make_cylinder((0, 0, height - top_t), (0, 0, height), 0.5 * length, refl)
    else:
        top = make_box((0, 0, height - 0.5 * top_t), (length, width, top_t), reflectance=refl)
    solids.append(top)
    plate = [top]
    z_top = height - top_t
    if round_top:
        rad = 0.5 * length - inset - 0.5 * leg_t
        offset = math.pi / 4 if n_legs == 4 else 0.0
        angles = [offset + 2 * math.pi * k / n_legs for k in range(n_legs)]
        xy = [(rad * math.cos(a), rad * math.sin(a)) for a in angles]
    else:
        ax = 0.5 * length - inset - 0.5 * leg_t
        ay = 0.5 * width - inset - 0.5 * leg_t
        xy = [(ax, ay), (ax, -ay), (-ax, ay), (-ax, -ay)]
    for x, y in xy:
        n = math.hypot(x, y) or 1.0
        bottom = (x + splay * x / n, y + splay * y / n, 0.0)
        leg = _bar(bottom, (x, y, z_top), leg_t, leg_round, refl)
        solids.append(leg)
        parts.append(("leg", [leg], False))
    if apron and not round_top:
        h = _u(rng, 0.06, 0.10)
        ax = 0.5 * length - inset - 0.5 * leg_t
        ay = 0.5 * width - inset - 0.5 * leg_t
        z = z_top - 0.5 * h
        for box in (make_box((ax, 0, z), (0.02, 2 * ay, h), reflectance=refl),
                    make_box((-ax, 0, z), (0.02, 2 * ay, h), reflectance=refl),
                    make_box((0, ay, z), (2 * ax, 0.02, h), reflectance=refl),
                    make_box((0, -ay, z), (2 * ax, 0.02, h), reflectance=refl)):
            solids.append(box)
            plate.append(box)
    parts.insert(0, (top_part, plate, True))
    ref = _part_box(top_part, [top], 0.0).center_m
    return _simple(kind, design, solids, parts, ref)


def table_four_leg(rng: np.random.Generator, length: float | None = None,
                   width: float | None = None) -> Assembly:
    """Rectangular dining table or desk, top 0.72–0.76 m, four legs, often an apron."""
    length = _u(rng, 0.8, 1.8) if length is None else length
    width = _u(rng, 0.7, 1.0) if width is None else width
    return _legs_and_top(rng, "table", "table/four_leg", _u(rng, 0.72, 0.76), length, width,
                         round_top=False, top_t=_u(rng, 0.02, 0.05), leg_t=_u(rng, 0.04, 0.08),
                         leg_round=bool(rng.random() < 0.3), inset=_u(rng, 0.02, 0.10),
                         n_legs=4, refl=_wood(rng), top_part="plate",
                         apron=bool(rng.random() < 0.6))


def table_round_four_leg(rng: np.random.Generator) -> Assembly:
    """Round dining table on three or four legs."""
    d = _u(rng, 0.8, 1.2)
    return _legs_and_top(rng, "table", "table/round_four_leg", _u(rng, 0.72, 0.76), d, d,
                         round_top=True, top_t=_u(rng, 0.02, 0.05), leg_t=_u(rng, 0.04, 0.07),
                         leg_round=bool(rng.random() < 0.5), inset=_u(rng, 0.10, 0.2),
                         n_legs=int(rng.choice([3, 4])), refl=_wood(rng), top_part="plate")


def table_pedestal(rng: np.random.Generator, round_top: bool | None = None) -> Assembly:
    """Pedestal (café) table: a column on a disc or cross base, round or square top."""
    round_top = bool(rng.random() < 0.7) if round_top is None else round_top
    h = _u(rng, 0.72, 0.76)
    size = _u(rng, 0.7, 1.1)
    top_t = _u(rng, 0.02, 0.05)
    refl = _wood(rng)
    metal = _u(rng, 0.1, 0.7)
    if round_top:
        top = make_cylinder((0, 0, h - top_t), (0, 0, h), 0.5 * size, refl)
    else:
        top = make_box((0, 0, h - 0.5 * top_t), (size, size, top_t), reflectance=refl)
    col = make_cylinder((0, 0, 0.03), (0, 0, h - top_t), _u(rng, 0.03, 0.07), metal)
    solids = [top, col]
    if rng.random() < 0.5:
        solids.append(make_cylinder((0, 0, 0), (0, 0, 0.03), _u(rng, 0.22, 0.32), metal))
    else:
        r = _u(rng, 0.25, 0.35)
        for a in (0.0, math.pi / 2):
            solids.append(make_box((0, 0, 0.02), (2 * r * abs(math.cos(a)) + 0.06,
                                                  2 * r * abs(math.sin(a)) + 0.06, 0.04),
                                   reflectance=metal))
    parts: list[tuple[str, list[Solid], bool]] = [("plate", [top], True), ("leg", [col], False)]
    return _simple("table", "table/pedestal", solids, parts, _part_box("p", [top], 0).center_m)


def coffee_table(rng: np.random.Generator) -> Assembly:
    """Low table (0.35–0.45 m), rectangular or round, legs or a lower shelf."""
    round_top = bool(rng.random() < 0.3)
    length = _u(rng, 0.6, 1.2)
    width = length if round_top else _u(rng, 0.45, 0.7)
    a = _legs_and_top(rng, "coffee_table", "coffee_table/legs", _u(rng, 0.35, 0.45), length,
                      width, round_top=round_top, top_t=_u(rng, 0.02, 0.06),
                      leg_t=_u(rng, 0.03, 0.06), leg_round=bool(rng.random() < 0.5),
                      inset=_u(rng, 0.02, 0.08), n_legs=4, refl=_wood(rng), top_part="plate")
    if not round_top and rng.random() < 0.4:
        shelf = make_box((0, 0, _u(rng, 0.08, 0.15)), (length - 0.1, width - 0.1, 0.02),
                         reflectance=a.solids[0].reflectance)
        a.solids.append(shelf)
    return a


def stool(rng: np.random.Generator) -> Assembly:
    """Stool or bar stool: three or four (often splayed) legs and a seat, no back."""
    bar = bool(rng.random() < 0.4)
    h = _u(rng, 0.62, 0.78) if bar else _u(rng, 0.42, 0.50)
    round_top = bool(rng.random() < 0.6)
    size = _u(rng, 0.30, 0.42)
    leg_t = _u(rng, 0.02, 0.045)
    a = _legs_and_top(rng, "stool", "stool/bar" if bar else "stool/low", h, size, size,
                      round_top=round_top, top_t=_u(rng, 0.02, 0.05), leg_t=leg_t,
                      leg_round=bool(rng.random() < 0.6), inset=_u(rng, 0.0, 0.03),
                      n_legs=int(rng.choice([3, 4])) if round_top else 4,
                      refl=_frame_material(rng), top_part="seat",
                      splay=_u(rng, 0.0, 0.08))
    if bar or rng.random() < 0.3:  # foot rest ring between the legs
        legs = [g[0] for p, g, _ in a.parts if p == "leg"]
        z = _u(rng, 0.2, 0.35) if bar else _u(rng, 0.12, 0.2)
        z_top = h - 0.03
        pts = []
        for leg in legs:
            lo, hi = leg.center_m - leg.axis * leg.half_extents_m[2], \
                leg.center_m + leg.axis * leg.half_extents_m[2]
            if lo[2] > hi[2]:
                lo, hi = hi, lo
            pts.append(lo + (hi - lo) * (z / z_top))
        for i in range(len(pts)):
            a.solids.append(_bar(pts[i], pts[(i + 1) % len(pts)], 0.018, True, 0.5))
    return a


def shelf(rng: np.random.Generator) -> Assembly:
    """Open book shelf: two sides, boards, a back panel."""
    w, dep, h = _u(rng, 0.6, 1.2), _u(rng, 0.28, 0.4), _u(rng, 0.8, 2.0)
    t = 0.02
    refl = _wood(rng)
    solids = [
        make_box((0, 0.5 * w - 0.5 * t, 0.5 * h), (dep, t, h), reflectance=refl),
        make_box((0, -0.5 * w + 0.5 * t, 0.5 * h), (dep, t, h), reflectance=refl),
        make_box((-0.5 * dep + 0.005, 0, 0.5 * h), (0.01, w, h), reflectance=refl),
    ]
    n = max(2, int(h / _u(rng, 0.3, 0.4)))
    for z in np.linspace(0.05, h - 0.5 * t, n):
        solids.append(make_box((0, 0, z), (dep, w - 2 * t, t), reflectance=refl))
    return _body("shelf", "shelf/open", solids)


def cabinet(rng: np.random.Generator) -> Assembly:
    w, dep, h = _u(rng, 0.4, 1.0), _u(rng, 0.4, 0.6), _u(rng, 0.5, 1.2)
    return _body("cabinet", "cabinet/box",
                 [make_box((0, 0, 0.5 * h), (dep, w, h), reflectance=_u(rng, 0.2, 0.8))])


def waste_bin(rng: np.random.Generator) -> Assembly:
    r, h = _u(rng, 0.12, 0.2), _u(rng, 0.3, 0.6)
    return _body("bin", "bin/round", [make_cylinder((0, 0, 0), (0, 0, h), r,
                                                    _u(rng, 0.1, 0.7))])


def person(rng: np.random.Generator) -> Assembly:
    """A standing person: two legs, torso, arms and head from capsules and a sphere."""
    height = _u(rng, 1.55, 1.95)
    hip = 0.52 * height
    shoulder = 0.82 * height
    leg_r = _u(rng, 0.055, 0.075)
    refl = _u(rng, 0.1, 0.6)
    solids: list[Solid] = []
    for s in (1.0, -1.0):
        y = s * _u(rng, 0.08, 0.12)
        solids += make_capsule((0, y, leg_r), (0, y, hip), leg_r, refl)
        solids += make_capsule((0, s * 0.22, shoulder), (0.03, s * 0.25, hip + 0.05), 0.045,
                               refl)
    solids += make_capsule((0, 0, hip + 0.1), (0, 0, shoulder - 0.05), _u(rng, 0.14, 0.18),
                           refl)
    solids.append(make_sphere((0, 0, height - 0.11), 0.1, _u(rng, 0.3, 0.6)))
    return _body("person", "person/standing", solids)


DISTRACTOR_GENERATORS: dict[str, Callable[[np.random.Generator], Assembly]] = {
    "table/four_leg": table_four_leg,
    "table/round_four_leg": table_round_four_leg,
    "table/pedestal": table_pedestal,
    "coffee_table": coffee_table,
    "stool": stool,
    "shelf": shelf,
    "cabinet": cabinet,
    "bin": waste_bin,
    "person": person,
}


# =========================================================================== scenes


@dataclass(frozen=True, eq=False)
class Scene:
    """A room with furniture: solids (world frame) and the ground truth of every object.

    ``start_pose``: (x, y, yaw) where the robot starts; ``focus_xy``: where the furniture is
    (the robot drives towards it); ``room_half_m`` / ``room_center_xy``: the walls.
    ``overlap_exempt``: pairs of object ids allowed to overlap on the floor (a chair pushed in
    under its table).
    """

    name: str
    room_solids: tuple[Solid, ...]
    furniture: tuple[Furniture, ...]
    start_pose: tuple[float, float, float]
    focus_xy: tuple[float, float]
    room_center_xy: tuple[float, float] = (0.0, 0.0)
    room_half_m: tuple[float, float] = (5.0, 5.0)
    overlap_exempt: frozenset[tuple[int, int]] = field(default_factory=frozenset)

    @property
    def solids(self) -> tuple[Solid, ...]:
        return self.room_solids + tuple(s for f in self.furniture for s in f.solids)

    @property
    def objects(self) -> tuple[ObjectTruth, ...]:
        return tuple(f.truth for f in self.furniture)

    @property
    def footprints(self) -> tuple[Footprint, ...]:
        return tuple(f.footprint for f in self.furniture)

    def packed(self) -> NDArray[np.float64]:
        """Primitive table (M, 20) float64 for the ray caster, one row a solid:
        kind, centre (3), rotation row-major (9), half extents (3), bounding radius,
        reflectance, object id, 0 (a bound row: the number of rows it holds after it)."""
        return pack_solids(self.solids)


def pack_solids(solids: Sequence[Solid]) -> NDArray[np.float64]:
    """Primitive table (M, 20) float64 of ``solids`` for the ray caster (see
    :meth:`Scene.packed` for the columns).

    Each run of triangles of one object is packed after a ``BOUND`` row of their bounding
    sphere, in groups of up to :data:`TRIANGLES_PER_BOUND` neighbours, each after a
    ``LEAF_BOUND`` row of its own: a ray that misses a sphere skips what it holds.
    """
    rows: list[NDArray[np.float64]] = []
    i = 0
    while i < len(solids):
        s = solids[i]
        if s.kind != TRIANGLE:
            rows.append(_packed_row(s))
            i += 1
            continue
        j = i
        while j < len(solids) and solids[j].kind == TRIANGLE \
                and solids[j].object_id == s.object_id:
            j += 1
        rows.extend(_packed_triangles(solids[i:j]))
        i = j
    return np.array(rows).reshape(-1, PACKED_COLUMNS)


def _packed_row(s: Solid) -> NDArray[np.float64]:
    row = np.zeros(PACKED_COLUMNS)
    row[0] = s.kind
    row[1:4] = s.center_m
    row[4:13] = s.rotation.reshape(-1)
    row[13:16] = s.half_extents_m
    row[16] = s.bounding_radius()
    row[17] = s.reflectance
    row[18] = s.object_id
    return row


def _bound_row(kind: int, points: NDArray[np.float64], object_id: int, count: int
               ) -> NDArray[np.float64]:
    """A bound row: the sphere about the centre of ``points``' box that holds them all."""
    centre = 0.5 * (points.min(0) + points.max(0))
    row = np.zeros(PACKED_COLUMNS)
    row[0] = kind
    row[1:4] = centre
    row[16] = float(np.linalg.norm(points - centre, axis=1).max())
    row[18] = object_id
    row[19] = count
    return row


def _packed_triangles(triangles: Sequence[Solid]) -> list[NDArray[np.float64]]:
    """A ``BOUND`` row, then ``LEAF_BOUND`` rows each followed by the triangles it bounds:
    neighbours in space, grouped along a recursive split of the centroids at their widest
    axis."""
    rows = np.array([_packed_row(t) for t in triangles])
    centres = rows[:, 1:4]
    corners = centres[:, None, :] + rows[:, 4:13].reshape(-1, 3, 3).transpose(0, 2, 1)
    oid = triangles[0].object_id
    out: list[NDArray[np.float64]] = []
    stack = [np.arange(len(triangles))]
    while stack:
        idx = stack.pop()
        if len(idx) > TRIANGLES_PER_BOUND:
            c = centres[idx]
            axis = int(np.argmax(c.max(0) - c.min(0)))
            order = idx[np.argsort(c[:, axis], kind="stable")]
            half = len(order) // 2
            stack.extend((order[half:], order[:half]))
            continue
        out.append(_bound_row(LEAF_BOUND, corners[idx].reshape(-1, 3), oid, len(idx)))
        out.extend(rows[idx])
    return [_bound_row(BOUND, corners.reshape(-1, 3), oid, len(out)), *out]


def _room(rng: np.random.Generator, center: tuple[float, float],
          half: tuple[float, float]) -> tuple[Solid, ...]:
    """Floor plane and four 10 cm walls 2.6 m high."""
    cx, cy = center
    hx, hy = half
    wall = _u(rng, 0.5, 0.9)
    t, h = 0.1, 2.6
    return (
        make_plane((0, 0, 0), (0, 0, 1), reflectance=_u(rng, 0.2, 0.6)),
        make_box((cx + hx + t / 2, cy, h / 2), (t, 2 * hy + 2 * t, h), reflectance=wall),
        make_box((cx - hx - t / 2, cy, h / 2), (t, 2 * hy + 2 * t, h), reflectance=wall),
        make_box((cx, cy + hy + t / 2, h / 2), (2 * hx, t, h), reflectance=wall),
        make_box((cx, cy - hy - t / 2, h / 2), (2 * hx, t, h), reflectance=wall),
    )


class _Layout:
    """Places furniture with footprint rejection: nothing overlaps, all inside the room."""

    def __init__(self, rng: np.random.Generator, center: tuple[float, float],
                 half: tuple[float, float], clearance_m: float = 0.15) -> None:
        self.rng = rng
        self.center = center
        self.half = half
        self.clearance = clearance_m
        self.items: list[Furniture] = []
        self.exempt: set[tuple[int, int]] = set()

    def _inside(self, fp: Footprint) -> bool:
        c = fp.corners()
        lo = np.asarray(self.center) - np.asarray(self.half) + 0.05
        hi = np.asarray(self.center) + np.asarray(self.half) - 0.05
        return bool(np.all(c >= lo) and np.all(c <= hi))

    def fits(self, fp: Footprint, exempt_ids: Sequence[int] = ()) -> bool:
        if not self._inside(fp):
            return False
        return not any(fp.overlaps(f.footprint, self.clearance) for f in self.items
                       if f.truth.object_id not in exempt_ids)

    def add(self, assembly: Assembly, sample: Callable[[], tuple[float, float, float]],
            tries: int = 200, exempt_ids: Sequence[int] = (),
            required: bool = False) -> Furniture:
        """Place at poses from ``sample()`` until one fits.

        Returns the placed furniture; when nothing fits, raises ``RuntimeError`` if
        ``required`` and otherwise returns the unplaced attempt (not added to the scene)."""
        oid = len(self.items)
        for _ in range(tries):
            x, y, yaw = sample()
            # The footprint first: placing the solids (a mesh's thousands) only once it fits.
            if self.fits(placed_footprint(assembly, x, y, yaw), exempt_ids):
                f = place(assembly, x, y, yaw, oid)
                self.items.append(f)
                for e in exempt_ids:
                    self.exempt.add((min(e, oid), max(e, oid)))
                return f
        if required:
            raise RuntimeError(f"{assembly.design} does not fit the room")
        return place(assembly, x, y, yaw, oid)


def _chair_from(rng: np.random.Generator, designs: Sequence[str]) -> Assembly:
    name = designs[int(rng.integers(len(designs)))]
    return CHAIR_GENERATORS[name](rng)


def _jitter(rng: np.random.Generator, x: float, y: float, yaw: float, dxy: float,
            dyaw: float) -> Callable[[], tuple[float, float, float]]:
    return lambda: (x + _u(rng, -dxy, dxy), y + _u(rng, -dxy, dxy), yaw + _u(rng, -dyaw, dyaw))


def _facing(x: float, y: float, tx: float, ty: float) -> float:
    return math.atan2(ty - y, tx - x)


def _finish(name: str, rng: np.random.Generator, layout: _Layout,
            start: tuple[float, float, float]) -> Scene:
    room = _room(rng, layout.center, layout.half)
    xy = np.array([f.truth.position_m[:2] for f in layout.items]) if layout.items else \
        np.zeros((1, 2))
    focus = xy.mean(0)
    return Scene(name, room, tuple(layout.items), start, (float(focus[0]), float(focus[1])),
                 layout.center, layout.half, frozenset(layout.exempt))


def scene_single_chair(rng: np.random.Generator, designs: Sequence[str]) -> Scene:
    """One chair about 3 m ahead of the robot, any orientation."""
    lay = _Layout(rng, (2.5, 0.0), (4.0, 3.0))
    lay.add(_chair_from(rng, designs), lambda: (_u(rng, 2.8, 3.6), _u(rng, -0.4, 0.4),
                                                 _u(rng, -math.pi, math.pi)), required=True)
    return _finish("single_chair", rng, lay, (0.0, _u(rng, -0.2, 0.2), _u(rng, -0.1, 0.1)))


def scene_cafeteria(rng: np.random.Generator, designs: Sequence[str]) -> Scene:
    """The second paper's cafeteria: a round dining table, two chairs, a coffee table."""
    lay = _Layout(rng, (2.5, 0.0), (4.5, 3.5))
    tx, ty = _u(rng, 3.6, 4.2), _u(rng, -0.3, 0.3)
    table = table_pedestal(rng, round_top=True) if rng.random() < 0.5 else \
        table_round_four_leg(rng)
    t = lay.add(table, _jitter(rng, tx, ty, 0.0, 0.05, math.pi), required=True)
    tx, ty = float(t.truth.position_m[0]), float(t.truth.position_m[1])
    base = _u(rng, -math.pi, math.pi)
    for k in range(2):
        chair = _chair_from(rng, designs)
        front = chair.footprint.center_xy[0] + chair.footprint.half_xy[0]
        # Seat front from 5 cm under the table top (tucked in) to 30 cm out (pulled back).
        radius = table.footprint.half_xy[0] + front + _u(rng, -0.05, 0.3)

        def sample(k: int = k, radius: float = radius) -> tuple[float, float, float]:
            a = base + k * _u(rng, 1.6, 3.0) + _u(rng, -0.2, 0.2)
            x, y = tx + radius * math.cos(a), ty + radius * math.sin(a)
            return x, y, _facing(x, y, tx, ty) + _u(rng, -0.4, 0.4)

        lay.add(chair, sample, exempt_ids=(t.truth.object_id,), required=True)
    lay.add(coffee_table(rng), lambda: (_u(rng, 2.0, 3.0), _u(rng, 1.2, 2.2) *
                                         (1 if rng.random() < 0.5 else -1),
                                         _u(rng, -math.pi, math.pi)))
    return _finish("cafeteria", rng, lay, (0.0, _u(rng, -0.3, 0.3), _u(rng, -0.1, 0.1)))


def scene_dining_set(rng: np.random.Generator, designs: Sequence[str]) -> Scene:
    """A rectangular table with chairs pushed in on its long sides (and sometimes an end)."""
    lay = _Layout(rng, (2.8, 0.0), (4.5, 3.5))
    length = _u(rng, 1.4, 1.8)
    table = table_four_leg(rng, length=length, width=_u(rng, 0.8, 0.95))
    tx, ty, tyaw = _u(rng, 3.8, 4.2), _u(rng, -0.2, 0.2), _u(rng, -0.3, 0.3) + math.pi / 2
    t = lay.add(table, _jitter(rng, tx, ty, tyaw, 0.02, 0.02), required=True)
    tid = t.truth.object_id
    half_w = table.footprint.half_xy[1]
    rot = rotation_z(t.truth.yaw_rad)[:2, :2]
    slots = [(sx * length / 4, sy) for sx in (-1, 1) for sy in (-1, 1)]
    if rng.random() < 0.5:
        slots.append((0.5 * length + 0.25, 0))
    for sx, sy in slots:
        chair = _chair_from(rng, designs)
        has_arms = any(p == "arm" for p, _, _ in chair.parts)
        push = 0.0 if has_arms else _u(rng, 0.05, 0.18)  # seat front under the table top
        front = chair.footprint.center_xy[0] + chair.footprint.half_xy[0]
        if sy == 0:
            local = np.array([sx + front - push, 0.0])
            yaw_local = math.pi
        else:
            local = np.array([sx, sy * (half_w + front - push)])
            yaw_local = -sy * math.pi / 2
        xy = rot @ local + (t.truth.position_m[:2])
        yaw = t.truth.yaw_rad + yaw_local
        lay.add(chair, _jitter(rng, float(xy[0]), float(xy[1]), yaw, 0.02, 0.1),
                exempt_ids=(tid,))
    return _finish("dining_set", rng, lay, (0.0, _u(rng, -0.3, 0.3), _u(rng, -0.1, 0.1)))


def scene_office(rng: np.random.Generator, designs: Sequence[str]) -> Scene:
    """A desk against the far wall with a chair at it, a visitor chair, shelf, cabinet, bin,
    sometimes a person."""
    lay = _Layout(rng, (2.5, 0.0), (3.5, 3.0))
    far = 2.5 + 3.5
    desk = table_four_leg(rng, length=_u(rng, 1.2, 1.6), width=_u(rng, 0.6, 0.8))
    dy = _u(rng, -1.0, 1.0)
    d = lay.add(desk, lambda: (far - desk.footprint.half_xy[1] - 0.1, dy, math.pi / 2),
                required=True)
    office = [n for n in designs if "office" in n] or list(designs)
    chair = _chair_from(rng, office)
    x0 = d.truth.position_m[0] - desk.footprint.half_xy[1] - 0.35
    lay.add(chair, _jitter(rng, x0, dy, 0.0, 0.1, 0.6), exempt_ids=(d.truth.object_id,),
            required=True)
    lay.add(_chair_from(rng, designs), lambda: (_u(rng, 2.5, 4.0), _u(rng, -2.5, 2.5),
                                                 _u(rng, -math.pi, math.pi)))
    sh = shelf(rng)
    lay.add(sh, lambda: (_u(rng, 2.0, 5.0), 3.0 - sh.footprint.half_xy[0] - 0.06, -math.pi / 2))
    lay.add(cabinet(rng), lambda: (_u(rng, 2.0, 5.5), _u(rng, -2.7, -1.5),
                                   _u(rng, -math.pi, math.pi)))
    lay.add(waste_bin(rng), lambda: (_u(rng, 2.0, 5.5), _u(rng, -2.5, 2.5), 0.0))
    if rng.random() < 0.5:
        lay.add(person(rng), lambda: (_u(rng, 2.5, 5.0), _u(rng, -2.5, 2.5),
                                      _u(rng, -math.pi, math.pi)))
    return _finish("office", rng, lay, (0.0, _u(rng, -0.3, 0.3), _u(rng, -0.1, 0.1)))


def scene_no_chair(rng: np.random.Generator, designs: Sequence[str]) -> Scene:
    """Chair look-alikes only: a table, a pedestal table, two stools, a coffee table, a shelf."""
    del designs
    lay = _Layout(rng, (2.5, 0.0), (4.5, 3.5))

    def anywhere() -> tuple[float, float, float]:
        return _u(rng, 2.2, 5.5), _u(rng, -2.5, 2.5), _u(rng, -math.pi, math.pi)

    for gen in (table_four_leg, table_pedestal, stool, stool, coffee_table, shelf):
        lay.add(gen(rng), anywhere)
    return _finish("no_chair", rng, lay, (0.0, _u(rng, -0.3, 0.3), _u(rng, -0.1, 0.1)))


def scene_random(rng: np.random.Generator, designs: Sequence[str]) -> Scene:
    """A random room (6–10 m) with 1–4 chairs and 1–5 distractors in random poses."""
    half = (_u(rng, 3.0, 5.0), _u(rng, 2.5, 4.0))
    center = (half[0] - 1.0, 0.0)
    lay = _Layout(rng, center, half)
    x_lo, x_hi = 1.8, center[0] + half[0] - 0.3
    y_lo, y_hi = -half[1] + 0.3, half[1] - 0.3

    def anywhere() -> tuple[float, float, float]:
        return _u(rng, x_lo, x_hi), _u(rng, y_lo, y_hi), _u(rng, -math.pi, math.pi)

    names = list(DISTRACTOR_GENERATORS)
    items: list[Assembly] = [_chair_from(rng, designs) for _ in range(int(rng.integers(1, 5)))]
    items += [DISTRACTOR_GENERATORS[names[int(rng.integers(len(names)))]](rng)
              for _ in range(int(rng.integers(1, 6)))]
    for item in items:
        lay.add(item, anywhere)
    start = (_u(rng, -0.5, 0.3), _u(rng, -0.5 * half[1], 0.5 * half[1]), 0.0)
    scene = _finish("random", rng, lay, start)
    yaw = _facing(start[0], start[1], *scene.focus_xy) + _u(rng, -0.3, 0.3)
    return Scene(scene.name, scene.room_solids, scene.furniture, (start[0], start[1], yaw),
                 scene.focus_xy, scene.room_center_xy, scene.room_half_m, scene.overlap_exempt)


def scene_of_furniture(name: str, rng: np.random.Generator, chairs: Sequence[Assembly],
                       table: Assembly | None = None,
                       others: Sequence[Assembly] = ()) -> Scene:
    """A room with given furniture (models read from files, see ``meshes.py``): the table,
    when there is one, 3.4–4.2 m ahead with the chairs around it facing it (seat fronts from
    5 cm under its top to 40 cm out); without a table the chairs stand 2.4–4.5 m ahead, any
    way round. The others go anywhere that is free. Furniture that does not fit is left out
    (the first chair always fits or this raises ``RuntimeError``)."""
    lay = _Layout(rng, (2.8, 0.0), (4.5, 3.5))

    def anywhere() -> tuple[float, float, float]:
        return _u(rng, 1.8, 6.8), _u(rng, -3.0, 3.0), _u(rng, -math.pi, math.pi)

    if table is None:
        for k, chair in enumerate(chairs):
            lay.add(chair, lambda: (_u(rng, 2.4, 4.5), _u(rng, -1.2, 1.2),
                                    _u(rng, -math.pi, math.pi)), required=k == 0)
    else:
        t = lay.add(table, _jitter(rng, _u(rng, 3.4, 4.2), _u(rng, -0.3, 0.3), 0.0, 0.05,
                                   math.pi), required=True)
        tx, ty = float(t.truth.position_m[0]), float(t.truth.position_m[1])
        to_table = rotation_z(-t.truth.yaw_rad)[:2, :2]
        half = np.asarray(table.footprint.half_xy)
        base = _u(rng, -math.pi, math.pi)
        for k, chair in enumerate(chairs):
            front = chair.footprint.center_xy[0] + chair.footprint.half_xy[0]
            out = _u(rng, -0.05, 0.4)

            def sample(k: int = k, front: float = front, out: float = out
                       ) -> tuple[float, float, float]:
                a = base + 2.0 * math.pi * k / len(chairs) + _u(rng, -0.3, 0.3)
                d = to_table @ np.array([math.cos(a), math.sin(a)])  # in the table's axes
                edge = float(min(half[0] / max(abs(d[0]), 1e-9),
                                 half[1] / max(abs(d[1]), 1e-9)))
                r = edge + front + out
                x, y = tx + r * math.cos(a), ty + r * math.sin(a)
                return x, y, _facing(x, y, tx, ty) + _u(rng, -0.3, 0.3)

            lay.add(chair, sample, exempt_ids=(t.truth.object_id,), required=k == 0)
    for item in others:
        lay.add(item, anywhere)
    return _finish(name, rng, lay, (0.0, _u(rng, -0.3, 0.3), _u(rng, -0.1, 0.1)))


SCENE_BUILDERS: dict[str, Callable[[np.random.Generator, Sequence[str]], Scene]] = {
    "single_chair": scene_single_chair,
    "cafeteria": scene_cafeteria,
    "dining_set": scene_dining_set,
    "office": scene_office,
    "no_chair": scene_no_chair,
    "random": scene_random,
}
SCENE_NAMES: tuple[str, ...] = tuple(SCENE_BUILDERS)


def scene_paper1_rising(rng: np.random.Generator, designs: Sequence[str]) -> Scene:
    """The first paper's experiment: one chair 1.4–1.7 m in front of a camera that is not
    driven but lifted (``SimConfig(trajectory="rise")``), turned 20–40° from facing the
    camera so that its four legs do not hide each other."""
    lay = _Layout(rng, (3.0, 0.0), (4.5, 3.5))  # far wall at 7.5 m: the camera's range
    side = 1.0 if rng.random() < 0.5 else -1.0
    lay.add(_chair_from(rng, designs),
            lambda: (_u(rng, 1.4, 1.7), _u(rng, -0.1, 0.1),
                     math.pi + side * math.radians(_u(rng, 20.0, 40.0))), required=True)
    return _finish("paper1_rising", rng, lay, (0.0, 0.0, 0.0))


#: Scenes of the papers' experiments (``chair-perception experiments``); kept apart from
#: :data:`SCENE_NAMES`, which training and the benchmark suite iterate over.
EXPERIMENT_SCENE_BUILDERS: dict[str, Callable[[np.random.Generator, Sequence[str]], Scene]] = {
    "paper1_rising": scene_paper1_rising,
}


def build_scene(name: str, rng: np.random.Generator,
                designs: str | Sequence[str] | None = None) -> Scene:
    """Build built-in scene ``name`` (:data:`SCENE_NAMES`, or an experiment scene of
    :data:`EXPERIMENT_SCENE_BUILDERS`) with chairs drawn from ``designs`` (None = all,
    ``"train"``, ``"heldout"`` or a list of family names).

    Deterministic for the state of ``rng``; raises ``ValueError`` for an unknown name.
    """
    builder = SCENE_BUILDERS.get(name) or EXPERIMENT_SCENE_BUILDERS.get(name)
    if builder is None:
        raise ValueError(f"unknown scene {name!r}; known: {', '.join(SCENE_NAMES)}")
    return builder(rng, resolve_designs(designs))
