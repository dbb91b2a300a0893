"""Ground truth of a simulated recording: objects, their part boxes, and per-frame records.

Everything here is plain data with a JSON form, written beside a recording as
``ground_truth.json`` (never inside the camera's own topics)::

    {"scene": name, "seed": k, "camera": {...CameraModel fields...},
     "mount": {"xyz": [x, y, z], "rpy": [r, p, y]},
     "objects": [{"id": i, "kind": "chair", "design": "chair/four_leg_solid",
                  "position": [x, y, z], "yaw": rad,
                  "parts": [{"type": "leg", "center": [..], "size": [..], "yaw": rad}, ...]}],
     "frames": [{"stamp": s, "T_odom_world": 4×4, "true_pose": [x, y, yaw],
                 "odom_pose": [x, y, yaw], "in_view": [ids]}]}

Objects and their parts are in the ``world`` frame (floor z = 0). To compare with what the
pipeline reports in ``odom`` at a frame, use ``T_odom_world @ p_world``
(:meth:`ObjectTruth.transformed`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Format version of ``ground_truth.json`` (an extra key; readers ignore unknown keys).
GROUND_TRUTH_VERSION = 1


def _vec(values: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be {n} finite numbers, got {np.asarray(values).tolist()}")
    return arr


def _triple(values: Iterable[Any]) -> tuple[float, float, float]:
    a, b, c = (float(v) for v in values)
    return (a, b, c)


def _yaw_of(rotation: NDArray[np.float64]) -> float:
    return math.atan2(float(rotation[1, 0]), float(rotation[0, 0]))


@dataclass(frozen=True, eq=False)
class PartBox:
    """One part of an object as a box turned about z.

    ``center_m`` (3,) and ``size_m`` (3,) (full extents along the box's own x, y, z) in metres,
    ``yaw_rad`` the box's rotation about +z. World frame unless said otherwise. Legs are
    world-aligned boxes (yaw 0) that bound the leg solid; seats and backs carry the object's yaw.
    """

    part_type: str
    center_m: NDArray[np.float64]
    size_m: NDArray[np.float64]
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_m", _vec(self.center_m, 3, "center_m"))
        object.__setattr__(self, "size_m", _vec(self.size_m, 3, "size_m"))
        if np.any(self.size_m < 0):
            raise ValueError(f"size_m must be >= 0, got {self.size_m.tolist()}")
        if not math.isfinite(self.yaw_rad):
            raise ValueError(f"yaw_rad must be finite, got {self.yaw_rad}")
        object.__setattr__(self, "yaw_rad", float(self.yaw_rad))

    def transformed(self, transform: ArrayLike) -> PartBox:
        """The box in another frame: ``transform`` (4, 4) maps this frame to the new one.

        Only the rotation about z of ``transform`` is applied to the yaw (the floor stays
        horizontal under odometry transforms).
        """
        t = np.asarray(transform, dtype=np.float64)
        center = t[:3, :3] @ self.center_m + t[:3, 3]
        return PartBox(self.part_type, center, self.size_m.copy(), self.yaw_rad + _yaw_of(t))

    def corners(self) -> NDArray[np.float64]:
        """The 8 corners (8, 3) of the box."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        local = 0.5 * signs * self.size_m
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return local @ rot.T + self.center_m

    def contains(self, points: ArrayLike, tolerance_m: float = 1e-6) -> NDArray[np.bool_]:
        """Which points (N, 3) lie inside the box (within ``tolerance_m``)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64)) - self.center_m
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        local = np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2]], 1)
        return np.all(np.abs(local) <= 0.5 * self.size_m + tolerance_m, axis=1)

    def to_json(self) -> dict[str, Any]:
        return {
            "type": self.part_type,
            "center": [float(v) for v in self.center_m],
            "size": [float(v) for v in self.size_m],
            "yaw": float(self.yaw_rad),
        }

    @staticmethod
    def from_json(data: Mapping[str, Any]) -> PartBox:
        return PartBox(str(data["type"]), data["center"], data["size"], float(data["yaw"]))


@dataclass(frozen=True, eq=False)
class ObjectTruth:
    """One piece of furniture (or a person) of a scene.

    ``position_m`` (3,): chairs and stools, the seat centre; tables, the centre of the top;
    others, the centre of their bounding box. ``yaw_rad``: chairs, the direction the sitter
    faces (seat towards its front edge); others, the object's own x axis.
    ``parts``: chairs legs / seat / back (and "arm"), tables legs + "plate", stools legs +
    seat, other objects one "body" box.
    """

    object_id: int
    kind: str
    design: str
    position_m: NDArray[np.float64]
    yaw_rad: float
    parts: tuple[PartBox, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_m", _vec(self.position_m, 3, "position_m"))
        object.__setattr__(self, "yaw_rad", float(self.yaw_rad))
        object.__setattr__(self, "parts", tuple(self.parts))

    def parts_of(self, part_type: str) -> tuple[PartBox, ...]:
        """The parts of one type (``"leg"``, ``"seat"``, ...)."""
        return tuple(p for p in self.parts if p.part_type == part_type)

    def transformed(self, transform: ArrayLike) -> ObjectTruth:
        """The object in another frame (e.g. ``T_odom_world`` of a frame)."""
        t = np.asarray(transform, dtype=np.float64)
        return ObjectTruth(
            self.object_id,
            self.kind,
            self.design,
            t[:3, :3] @ self.position_m + t[:3, 3],
            self.yaw_rad + _yaw_of(t),
            tuple(p.transformed(t) for p in self.parts),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "id": int(self.object_id),
            "kind": self.kind,
            "design": self.design,
            "position": [float(v) for v in self.position_m],
            "yaw": float(self.yaw_rad),
            "parts": [p.to_json() for p in self.parts],
        }

    @staticmethod
    def from_json(data: Mapping[str, Any]) -> ObjectTruth:
        return ObjectTruth(
            int(data["id"]),
            str(data["kind"]),
            str(data.get("design", data["kind"])),
            data["position"],
            float(data["yaw"]),
            tuple(PartBox.from_json(p) for p in data.get("parts", ())),
        )


@dataclass(frozen=True, eq=False)
class FrameTruth:
    """Ground truth of one camera frame.

    ``T_odom_world`` (4, 4) maps world points into the (drifting) odom frame at this stamp;
    ``true_pose`` / ``odom_pose`` are (x, y, yaw) of base_link in world / odom;
    ``in_view`` the ids of objects whose reference point is inside the field of view, within
    range, and which are not fully occluded.
    """

    stamp_s: float
    T_odom_world: NDArray[np.float64]
    true_pose: tuple[float, float, float]
    odom_pose: tuple[float, float, float]
    in_view: tuple[int, ...]

    def __post_init__(self) -> None:
        t = np.asarray(self.T_odom_world, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise ValueError("T_odom_world must be a finite 4×4 matrix")
        object.__setattr__(self, "T_odom_world", t)
        object.__setattr__(self, "stamp_s", float(self.stamp_s))
        object.__setattr__(self, "true_pose", tuple(float(v) for v in self.true_pose))
        object.__setattr__(self, "odom_pose", tuple(float(v) for v in self.odom_pose))
        object.__setattr__(self, "in_view", tuple(int(v) for v in self.in_view))

    def to_json(self) -> dict[str, Any]:
        return {
            "stamp": float(self.stamp_s),
            "T_odom_world": [[float(v) for v in row] for row in self.T_odom_world],
            "true_pose": list(self.true_pose),
            "odom_pose": list(self.odom_pose),
            "in_view": list(self.in_view),
        }

    @staticmethod
    def from_json(data: Mapping[str, Any]) -> FrameTruth:
        return FrameTruth(
            float(data["stamp"]),
            np.asarray(data["T_odom_world"], dtype=np.float64),
            _triple(data["true_pose"]),
            _triple(data["odom_pose"]),
            tuple(data.get("in_view", ())),
        )


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Contents of a ``ground_truth.json`` (see the module docstring)."""

    scene: str
    seed: int
    camera: dict[str, Any]
    mount_xyz: tuple[float, float, float]
    mount_rpy: tuple[float, float, float]
    objects: tuple[ObjectTruth, ...]
    frames: tuple[FrameTruth, ...]
    extra: dict[str, Any] = field(default_factory=dict)

    def object(self, object_id: int) -> ObjectTruth:
        """The object with id ``object_id``; ``KeyError`` when there is none."""
        for obj in self.objects:
            if obj.object_id == object_id:
                return obj
        raise KeyError(f"no object with id {object_id}")

    def chairs(self) -> tuple[ObjectTruth, ...]:
        return tuple(o for o in self.objects if o.kind == "chair")

    def frame_at(self, stamp_s: float) -> FrameTruth:
        """The frame record with the stamp nearest ``stamp_s``; ``ValueError`` if none."""
        if not self.frames:
            raise ValueError("ground truth has no frames")
        stamps = np.array([f.stamp_s for f in self.frames])
        return self.frames[int(np.argmin(np.abs(stamps - stamp_s)))]

    def objects_in_odom(self, frame: FrameTruth) -> tuple[ObjectTruth, ...]:
        """All objects transformed into the odom frame of ``frame``."""
        return tuple(o.transformed(frame.T_odom_world) for o in self.objects)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "version": GROUND_TRUTH_VERSION,
            "scene": self.scene,
            "seed": int(self.seed),
            "camera": dict(self.camera),
            "mount": {"xyz": list(self.mount_xyz), "rpy": list(self.mount_rpy)},
            "objects": [o.to_json() for o in self.objects],
            "frames": [f.to_json() for f in self.frames],
        }
        for key, value in self.extra.items():
            out.setdefault(key, value)
        return out

    @staticmethod
    def from_json(data: Mapping[str, Any]) -> GroundTruth:
        known = {"version", "scene", "seed", "camera", "mount", "objects", "frames"}
        try:
            mount = data.get("mount", {"xyz": [0.0, 0.0, 1.1], "rpy": [0.0, 0.2618, 0.0]})
            return GroundTruth(
                scene=str(data["scene"]),
                seed=int(data["seed"]),
                camera=dict(data.get("camera", {})),
                mount_xyz=_triple(mount["xyz"]),
                mount_rpy=_triple(mount["rpy"]),
                objects=tuple(ObjectTruth.from_json(o) for o in data["objects"]),
                frames=tuple(FrameTruth.from_json(f) for f in data.get("frames", ())),
                extra={k: v for k, v in data.items() if k not in known},
            )
        except (KeyError, TypeError, IndexError) as exc:
            raise ValueError(f"malformed ground truth: {exc!r}") from exc


def save_ground_truth(
    path: str | Path,
    *,
    scene: str,
    seed: int,
    camera: Mapping[str, Any],
    mount_xyz: Sequence[float],
    mount_rpy: Sequence[float],
    objects: Iterable[ObjectTruth],
    frames: Iterable[FrameTruth],
    extra: Mapping[str, Any] | None = None,
) -> GroundTruth:
    """Write ``ground_truth.json`` at ``path`` (a file path); returns what was written.

    The output is deterministic: same inputs, same bytes (sorted keys are not used so that the
    file reads in the documented order; floats are written by ``repr``).
    """
    gt = GroundTruth(
        scene=scene,
        seed=int(seed),
        camera=dict(camera),
        mount_xyz=_triple(mount_xyz),
        mount_rpy=_triple(mount_rpy),
        objects=tuple(objects),
        frames=tuple(frames),
        extra=dict(extra or {}),
    )
    text = json.dumps(gt.to_json(), indent=1)
    Path(path).write_text(text + "\n", encoding="utf-8")
    return gt


def load_ground_truth(path: str | Path) -> GroundTruth:
    """Read a ``ground_truth.json`` file, or the one inside a recording folder ``path``.

    Raises ``FileNotFoundError`` when it is missing and ``ValueError`` when malformed.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "ground_truth.json"
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{p}: ground truth must be a JSON object")
    return GroundTruth.from_json(data)
