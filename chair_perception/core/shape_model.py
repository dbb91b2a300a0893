"""The implicit shape model of a chair (second paper, section II.A), made symmetric about z.

For every part type the model stores where a part's centre lies relative to the reference point
of the object, the centre of the seat. The paper memorises the offsets of the training chairs'
parts, treats each part type's votes as a Gaussian and sweeps it about the vertical axis, so
that the model does not depend on the (unknown) heading of the chair: in the voting space each
part type becomes a ring ("donut") around the part. What remains of an offset ``d = p - c``
(part centre ``p``, seat centre ``c``, metres) after that sweep is

- its radial distance ``rho = |d_xy|`` ~ N(radial_mean_m, radial_std_m²), and
- its vertical offset ``dz = d_z`` ~ N(dz_mean_m, dz_std_m²),

which is what :class:`PartModel` keeps, with the typical part size (for the back-projection box
check of the verifier) and the vote weight. For the chair's heading, which the sweep throws
away, it also keeps the angular layout of the parts relative to the heading as a circular
harmonic: the back lies behind the sitter (harmonic 1, mean direction near pi), four legs repeat
every quarter turn (harmonic 4).

The model is learned from ground truth (:func:`learn_shape_model`) and stored as plain numbers
in JSON (:meth:`ShapeModel.save`, :meth:`ShapeModel.load`).
"""

from __future__ import annotations

import itertools
import json
import math
import platform
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from chair_perception.errors import ModelError

#: Tag and version of the JSON file written by :meth:`ShapeModel.save`.
FORMAT_TAG = "chair_perception/shape_model"
FORMAT_VERSION = 2

#: Harmonics tried for the angular layout of a part type about the seat centre.
_HARMONICS = (1, 2, 4)
#: Floor for learned standard deviations (metres): a model learned from identical chairs
#: must still cast votes of non-zero width.
_MIN_STD_M = 0.01


class _PartBoxLike(Protocol):
    part_type: str
    center_m: Any
    size_m: Any
    yaw_rad: float


class _ObjectLike(Protocol):
    kind: str
    position_m: Any
    yaw_rad: float
    parts: Sequence[_PartBoxLike]


@dataclass(frozen=True)
class Ring:
    """One Gaussian of a part type's offset, swept about z: radial distance ~ N(radial_mean_m,
    radial_std_m²), height above the seat centre ~ N(dz_mean_m, dz_std_m²); ``share`` is the
    fraction of the training parts it stands for."""

    radial_mean_m: float
    radial_std_m: float
    dz_mean_m: float
    dz_std_m: float
    share: float = 1.0

    def __post_init__(self) -> None:
        vals = (self.radial_mean_m, self.radial_std_m, self.dz_mean_m, self.dz_std_m, self.share)
        if not all(math.isfinite(v) for v in vals):
            raise ModelError("shape model ring has a non-finite value")
        if self.radial_mean_m < 0 or self.radial_std_m <= 0 or self.dz_std_m <= 0:
            raise ModelError("shape model ring needs radial_mean_m >= 0 and stds > 0")
        if not 0.0 <= self.share <= 1.0 + 1e-9:
            raise ModelError("shape model ring share must be in [0, 1]")


@dataclass(frozen=True)
class PartModel:
    """The ring-symmetric vote distribution of one part type around the seat centre.

    Attributes:
        part_type: name of the part type ("leg", "seat", "back", ...).
        radial_mean_m, radial_std_m: horizontal distance of the part centre from the seat
            centre, Gaussian (metres).
        dz_mean_m, dz_std_m: height of the part centre above the seat centre, Gaussian (m).
        size_m: (3,) typical full box extents (own x, y, z; x is the longer horizontal side).
        size_std_m: (3,) spread of the extents over the training parts.
        weight: peak value of one part's vote (1 = each agreeing part adds one).
        count_mean: mean number of parts of this type a chair.
        count_max: largest number of parts of this type on one training chair.
        direction_harmonic: n of the angular layout exp(i n phi) (phi = direction of the
            part from the seat centre relative to the chair heading).
        direction_mean_rad: circular mean of n * phi (radians).
        direction_resultant: mean resultant length of n * phi in [0, 1] (1 = always the same
            direction, 0 = no preferred direction; then the part type says nothing about yaw).
        samples: number of training parts behind the statistics.
        rings: the Gaussians of the offset (a part type whose training parts lie at clearly
            different distances, such as legs at the corners and a central post, gets one
            ring each); empty means one ring of the fields above. A part's vote is the largest
            of its rings' votes, so one part still counts at most ``weight``.
    """

    part_type: str
    radial_mean_m: float
    radial_std_m: float
    dz_mean_m: float
    dz_std_m: float
    size_m: tuple[float, float, float]
    size_std_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    weight: float = 1.0
    count_mean: float = 1.0
    count_max: int = 1
    direction_harmonic: int = 1
    direction_mean_rad: float = 0.0
    direction_resultant: float = 0.0
    samples: int = 0
    rings: tuple[Ring, ...] = ()

    def __post_init__(self) -> None:
        for name in ("radial_mean_m", "dz_mean_m", "direction_mean_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ModelError(f"shape model part '{self.part_type}': {name} is not finite")
        for name in ("radial_std_m", "dz_std_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ModelError(f"shape model part '{self.part_type}': {name} must be > 0")
        if self.radial_mean_m < 0.0:
            raise ModelError(f"shape model part '{self.part_type}': radial_mean_m < 0")
        if len(self.size_m) != 3 or not all(math.isfinite(s) and s > 0 for s in self.size_m):
            raise ModelError(f"shape model part '{self.part_type}': size_m must be 3 values > 0")
        if len(self.size_std_m) != 3 or not all(
            math.isfinite(s) and s >= 0 for s in self.size_std_m
        ):
            raise ModelError(f"shape model part '{self.part_type}': bad size_std_m")
        if not (math.isfinite(self.weight) and self.weight > 0.0):
            raise ModelError(f"shape model part '{self.part_type}': weight must be > 0")
        if self.direction_harmonic < 1 or self.count_max < 1:
            raise ModelError(f"shape model part '{self.part_type}': bad harmonic or count")
        if not 0.0 <= self.direction_resultant <= 1.0 + 1e-9:
            raise ModelError(f"shape model part '{self.part_type}': resultant not in [0, 1]")
        if not self.rings:
            object.__setattr__(self, "rings", (Ring(
                self.radial_mean_m, self.radial_std_m, self.dz_mean_m, self.dz_std_m, 1.0),))

    def vote(
        self,
        center_m: NDArray[np.float64],
        part_center_m: NDArray[np.float64],
        part_std_m: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """The vote of a part at ``part_center_m`` (3,) for seat centres ``center_m`` (..., 3).

        Per ring ``w * exp(-(rho - mu_r)² / (2 s_r²) - (dz - mu_z)² / (2 s_z²))`` with ``rho``
        the horizontal distance and ``dz`` the height of the part above the candidate centre,
        the ring's spreads inflated by the part's position std ``part_std_m`` (3,):
        ``s_r² = radial_std² + (std_x² + std_y²) / 2``, ``s_z² = dz_std² + std_z²``; the vote is
        the largest over the rings. The peak is ``weight``, so summed votes count agreeing
        parts. Returns (...,) float64.
        """
        d = np.asarray(part_center_m, dtype=np.float64) - np.asarray(center_m, dtype=np.float64)
        rho = np.hypot(d[..., 0], d[..., 1])
        best = np.zeros(rho.shape)
        for ring in self.rings:
            s_r2, s_z2 = self.inflated_variances(part_std_m, ring)
            e = (rho - ring.radial_mean_m) ** 2 / s_r2 + (d[..., 2] - ring.dz_mean_m) ** 2 / s_z2
            best = np.maximum(best, np.exp(-0.5 * e))
        return np.asarray(self.weight * best, dtype=np.float64)

    def inflated_variances(
        self, part_std_m: NDArray[np.float64] | None, ring: Ring | None = None
    ) -> tuple[float, float]:
        """(radial, vertical) vote variances (m²) of ``ring`` (default the first) for a part
        with position std (3,) metres."""
        r = ring if ring is not None else self.rings[0]
        s_r2 = r.radial_std_m**2
        s_z2 = r.dz_std_m**2
        if part_std_m is not None:
            std = np.nan_to_num(np.asarray(part_std_m, dtype=np.float64), nan=0.0)
            s_r2 += 0.5 * float(std[0] ** 2 + std[1] ** 2)
            s_z2 += float(std[2] ** 2)
        return s_r2, s_z2

    def to_json(self) -> dict[str, Any]:
        return {
            "part_type": self.part_type,
            "radial_mean_m": self.radial_mean_m,
            "radial_std_m": self.radial_std_m,
            "dz_mean_m": self.dz_mean_m,
            "dz_std_m": self.dz_std_m,
            "size_m": list(self.size_m),
            "size_std_m": list(self.size_std_m),
            "weight": self.weight,
            "count_mean": self.count_mean,
            "count_max": self.count_max,
            "direction_harmonic": self.direction_harmonic,
            "direction_mean_rad": self.direction_mean_rad,
            "direction_resultant": self.direction_resultant,
            "samples": self.samples,
            "rings": [
                {"radial_mean_m": r.radial_mean_m, "radial_std_m": r.radial_std_m,
                 "dz_mean_m": r.dz_mean_m, "dz_std_m": r.dz_std_m, "share": r.share}
                for r in self.rings
            ],
        }

    @staticmethod
    def from_json(data: Mapping[str, Any]) -> PartModel:
        try:
            return PartModel(
                part_type=str(data["part_type"]),
                radial_mean_m=float(data["radial_mean_m"]),
                radial_std_m=float(data["radial_std_m"]),
                dz_mean_m=float(data["dz_mean_m"]),
                dz_std_m=float(data["dz_std_m"]),
                size_m=_three(data["size_m"]),
                size_std_m=_three(data.get("size_std_m", (0.0, 0.0, 0.0))),
                weight=float(data.get("weight", 1.0)),
                count_mean=float(data.get("count_mean", 1.0)),
                count_max=int(data.get("count_max", 1)),
                direction_harmonic=int(data.get("direction_harmonic", 1)),
                direction_mean_rad=float(data.get("direction_mean_rad", 0.0)),
                direction_resultant=float(data.get("direction_resultant", 0.0)),
                samples=int(data.get("samples", 0)),
                rings=tuple(
                    Ring(float(r["radial_mean_m"]), float(r["radial_std_m"]),
                         float(r["dz_mean_m"]), float(r["dz_std_m"]),
                         float(r.get("share", 1.0)))
                    for r in data.get("rings", ())
                ),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, ModelError):
                raise
            raise ModelError(f"bad shape model part entry: {exc!r}") from exc


def _three(values: Any) -> tuple[float, float, float]:
    v = [float(x) for x in values]
    if len(v) != 3:
        raise ValueError(f"expected 3 values, got {len(v)}")
    return (v[0], v[1], v[2])


@dataclass(frozen=True)
class ShapeModel:
    """The implicit shape model: one :class:`PartModel` a part type.

    ``reference`` names the reference point ("seat_center"); ``chairs`` is the number of
    training chairs; ``designs`` the chair designs it was learned from (for the record).
    """

    parts: Mapping[str, PartModel]
    reference: str = "seat_center"
    chairs: int = 0
    designs: tuple[str, ...] = ()
    versions: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.parts:
            raise ModelError("shape model has no part types")
        for name, part in self.parts.items():
            if name != part.part_type:
                raise ModelError(f"shape model part key {name!r} != {part.part_type!r}")

    @property
    def part_types(self) -> tuple[str, ...]:
        return tuple(self.parts)

    def __getitem__(self, part_type: str) -> PartModel:
        try:
            return self.parts[part_type]
        except KeyError:
            raise ModelError(
                f"shape model has no part type {part_type!r}; it has {', '.join(self.parts)}"
            ) from None

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT_TAG,
            "format_version": FORMAT_VERSION,
            "reference": self.reference,
            "chairs": self.chairs,
            "designs": list(self.designs),
            "versions": dict(self.versions),
            "parts": [p.to_json() for p in self.parts.values()],
        }

    @staticmethod
    def from_json(data: Any) -> ShapeModel:
        if not isinstance(data, Mapping):
            raise ModelError("shape model file is not a JSON object")
        if data.get("format") != FORMAT_TAG:
            raise ModelError(
                f"not a shape model file (format {data.get('format')!r}, expected {FORMAT_TAG!r})"
            )
        if data.get("format_version") != FORMAT_VERSION:
            raise ModelError(
                f"shape model format version {data.get('format_version')!r} is not supported "
                f"(expected {FORMAT_VERSION})"
            )
        entries = data.get("parts")
        if not isinstance(entries, list) or not entries:
            raise ModelError("shape model file has no 'parts' list")
        parts: dict[str, PartModel] = {}
        for entry in entries:
            if not isinstance(entry, Mapping):
                raise ModelError("shape model part entry is not an object")
            p = PartModel.from_json(entry)
            if p.part_type in parts:
                raise ModelError(f"shape model lists part type {p.part_type!r} twice")
            parts[p.part_type] = p
        return ShapeModel(
            parts=parts,
            reference=str(data.get("reference", "seat_center")),
            chairs=int(data.get("chairs", 0)),
            designs=tuple(str(d) for d in data.get("designs", ())),
            versions={str(k): str(v) for k, v in dict(data.get("versions", {})).items()},
        )

    def save(self, path: str | Path) -> None:
        """Write the model as JSON (numbers only)."""
        Path(path).write_text(json.dumps(self.to_json(), indent=2) + "\n", encoding="utf-8")

    @staticmethod
    def load(path: str | Path) -> ShapeModel:
        """Read a model written by :meth:`save`; ``ModelError`` if missing or malformed."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ModelError(f"cannot read shape model {p}: {exc.strerror or exc}") from exc
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ModelError(f"shape model {p} is not valid JSON: {exc}") from exc
        try:
            return ShapeModel.from_json(data)
        except ModelError as exc:
            raise ModelError(f"shape model {p}: {exc}") from exc


def _circular_stats(angles: NDArray[np.float64], n: int) -> tuple[float, float]:
    """(mean of n*angle, mean resultant length) of angles (radians)."""
    z = np.exp(1j * n * angles).mean()
    return float(np.angle(z)), float(min(1.0, abs(z)))


def split_rings(
    rho: NDArray[np.float64],
    dz: NDArray[np.float64],
    *,
    min_gap_m: float = 0.08,
    min_share: float = 0.03,
    max_rings: int = 3,
    min_std_m: float = _MIN_STD_M,
) -> tuple[Ring, ...]:
    """Rings of one part type's offsets: the radial distances ``rho`` (N,) are split at gaps
    wider than ``min_gap_m`` (largest first, at most ``max_rings`` groups, each at least
    ``min_share`` of the parts); each group gives a ring of its mean and std (floored)."""
    order = np.argsort(rho)
    r, z = rho[order], dz[order]
    n = len(r)
    cuts: list[int] = []
    gaps = np.diff(r)
    for i in np.argsort(-gaps):
        if len(cuts) + 1 >= max_rings or gaps[i] < min_gap_m:
            break
        cut = int(i) + 1
        bounds = sorted([0, *cuts, cut, n])
        if min(b - a for a, b in itertools.pairwise(bounds)) < min_share * n:
            continue
        cuts.append(cut)
    bounds = sorted([0, *cuts, n])
    return tuple(
        Ring(float(r[a:b].mean()), max(min_std_m, float(r[a:b].std())),
             float(z[a:b].mean()), max(min_std_m, float(z[a:b].std())), (b - a) / n)
        for a, b in itertools.pairwise(bounds)
    )


def discriminative_weights(
    objects: Iterable[_ObjectLike],
    part_types: Sequence[str],
    *,
    kind: str = "chair",
    aliases: Mapping[str, str] | None = None,
) -> dict[str, float]:
    """Vote weight of each part type from how well its presence tells a chair from the other
    objects: ``w_t = 1 + P(t | chair) - P(t | other)``, the presence probabilities counted
    over ``objects`` (chairs are those of ``kind``; the others' parts are renamed by
    ``aliases``, e.g. a table's ``plate`` is what the seat detector finds on it).

    A type every chair and every distractor has (legs) votes 1, as in the paper; a type only
    chairs have (the back) votes up to 2. Without other objects every weight is 1.
    """
    names = dict(aliases or {})
    present: dict[bool, dict[str, int]] = {True: {}, False: {}}
    total = {True: 0, False: 0}
    for obj in objects:
        is_kind = obj.kind == kind
        total[is_kind] += 1
        types = {p.part_type if is_kind else names.get(p.part_type, p.part_type)
                 for p in obj.parts}
        for t in types:
            present[is_kind][t] = present[is_kind].get(t, 0) + 1
    out: dict[str, float] = {}
    for t in part_types:
        if total[False] == 0 or total[True] == 0:
            out[t] = 1.0
            continue
        p_kind = present[True].get(t, 0) / total[True]
        p_other = present[False].get(t, 0) / total[False]
        out[t] = float(max(1e-3, 1.0 + p_kind - p_other))
    return out


def learn_shape_model(
    objects: Iterable[_ObjectLike],
    *,
    part_types: Sequence[str] | None = None,
    kind: str = "chair",
    weights: Mapping[str, float] | None = None,
    min_std_m: float = _MIN_STD_M,
) -> ShapeModel:
    """Learn the implicit shape model from ground-truth objects (``ObjectTruth``).

    Only objects of ``kind`` are used; their ``position_m`` is the seat centre and ``yaw_rad``
    the direction the sitter faces. For each part type the offsets ``d = part - seat centre``
    give the radial distance ``|d_xy|`` and height ``d_z`` (mean and std, floored at
    ``min_std_m``); extents are sorted so that x is the longer horizontal side; the direction
    of ``d_xy`` relative to the heading is summarised by the harmonic n in (1, 2, 4) whose
    mean resultant length, less a penalty for the n-fold ambiguity it leaves, is largest
    (n = 1 for a back, 4 for four legs). Parts whose offset is shorter than 2 cm (the seat
    itself) carry no direction. Offsets at clearly different distances (legs at the corners,
    a central post) become separate rings (:func:`split_rings`).

    ``part_types`` restricts (and orders) the part types; by default every type found.
    ``weights`` sets per type vote weights (default 1, the paper's equal weights).
    Raises ``ModelError`` when no chair of ``kind`` or no part of a requested type is found.
    """
    offsets: dict[str, list[NDArray[np.float64]]] = {}
    sizes: dict[str, list[NDArray[np.float64]]] = {}
    counts: dict[str, list[int]] = {}
    designs: set[str] = set()
    n_chairs = 0
    for obj in objects:
        if obj.kind != kind:
            continue
        n_chairs += 1
        designs.add(str(getattr(obj, "design", "")))
        c = np.asarray(obj.position_m, dtype=np.float64).reshape(3)
        yaw = float(obj.yaw_rad)
        cy, sy = math.cos(yaw), math.sin(yaw)
        per_type: dict[str, int] = {}
        for part in obj.parts:
            d = np.asarray(part.center_m, dtype=np.float64).reshape(3) - c
            # Offset in the chair frame (x = heading, y = left of the sitter).
            local = np.array([cy * d[0] + sy * d[1], -sy * d[0] + cy * d[1], d[2]])
            offsets.setdefault(part.part_type, []).append(local)
            s = np.abs(np.asarray(part.size_m, dtype=np.float64).reshape(3))
            sizes.setdefault(part.part_type, []).append(
                np.array([max(s[0], s[1]), min(s[0], s[1]), s[2]])
            )
            per_type[part.part_type] = per_type.get(part.part_type, 0) + 1
        for t in set(per_type) | set(counts):
            counts.setdefault(t, []).append(per_type.get(t, 0))
    if n_chairs == 0:
        raise ModelError(f"no objects of kind {kind!r} to learn a shape model from")
    # Types first seen after some chairs have fewer count entries: pad the zeros in front.
    for t, c_list in counts.items():
        counts[t] = [0] * (n_chairs - len(c_list)) + c_list
    types = list(part_types) if part_types is not None else sorted(offsets)
    parts: dict[str, PartModel] = {}
    for t in types:
        if t not in offsets:
            raise ModelError(f"no training part of type {t!r} (found {', '.join(offsets)})")
        d = np.stack(offsets[t])
        rho = np.hypot(d[:, 0], d[:, 1])
        sz = np.stack(sizes[t])
        phi = np.arctan2(d[:, 1], d[:, 0])[rho > 0.02]
        harmonic, mean_dir, resultant = 1, 0.0, 0.0
        if phi.size:
            best = -1.0
            for n in _HARMONICS:
                m, r = _circular_stats(phi, n)
                # A harmonic n leaves n candidate headings: prefer the lowest n that explains
                # the layout nearly as well (R of n=1 for a back, n=4 for four legs).
                merit = r - 0.1 * math.log2(n)
                if merit > best:
                    best, harmonic, mean_dir, resultant = merit, n, m, r
        cnt = np.asarray(counts[t], dtype=np.float64)
        parts[t] = PartModel(
            part_type=t,
            radial_mean_m=float(rho.mean()),
            radial_std_m=max(min_std_m, float(rho.std())),
            dz_mean_m=float(d[:, 2].mean()),
            dz_std_m=max(min_std_m, float(d[:, 2].std())),
            size_m=_three(np.maximum(sz.mean(axis=0), 1e-3)),
            size_std_m=_three(sz.std(axis=0)),
            weight=float((weights or {}).get(t, 1.0)),
            count_mean=float(cnt.mean()),
            count_max=max(1, int(cnt.max())),
            direction_harmonic=harmonic,
            direction_mean_rad=mean_dir,
            direction_resultant=resultant,
            samples=int(d.shape[0]),
            rings=split_rings(rho, d[:, 2], min_std_m=min_std_m),
        )
    return ShapeModel(
        parts=parts,
        chairs=n_chairs,
        designs=tuple(sorted(x for x in designs if x)),
        versions={"numpy": np.__version__, "python": platform.python_version()},
    )
