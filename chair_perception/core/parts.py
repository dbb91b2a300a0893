"""Estimated parts and the box model of each part type.

A part is an oriented box about z in ``odom``: centre (3,), full extents along the box's own
x, y, z (3,), yaw about +z. Legs are axis aligned (vertical sticks, yaw 0); seats and backs
carry a yaw. The default bounds below are what the part YAML files start from; the filter takes
its bounds from its configuration, so a new part type is a YAML file and a model, not code.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: Default part types (any name works through configuration).
PART_TYPES: tuple[str, ...] = ("leg", "seat", "back")


@dataclass(frozen=True)
class PartEstimates:
    """Estimated parts of one type at one stamp, odom frame.

    ``K`` parts; ``M`` is the filter's maximum part count.
    """

    part_type: str
    stamp_s: float
    centers_m: NDArray[np.float64]  # (K, 3) box centres
    sizes_m: NDArray[np.float64]  # (K, 3) full extents along the box's own x, y, z
    yaws_rad: NDArray[np.float64]  # (K,) rotation about z (0 for legs)
    probabilities: NDArray[np.float64]  # (K,) existence probability
    position_std_m: NDArray[np.float64]  # (K, 3)
    count_probabilities: NDArray[np.float64]  # (M+1,) P(R_k = r), r = 0..M

    def __len__(self) -> int:
        return int(self.centers_m.shape[0])

    @staticmethod
    def empty(part_type: str, stamp_s: float, max_parts: int) -> PartEstimates:
        """No parts; P(R = 0) = 1."""
        counts = np.zeros(max_parts + 1)
        counts[0] = 1.0
        return PartEstimates(
            part_type=part_type,
            stamp_s=float(stamp_s),
            centers_m=np.zeros((0, 3)),
            sizes_m=np.zeros((0, 3)),
            yaws_rad=np.zeros(0),
            probabilities=np.zeros(0),
            position_std_m=np.zeros((0, 3)),
            count_probabilities=counts,
        )

    def to_float32_roundtrip(self) -> PartEstimates:
        """What a subscriber of ``/parts/<type>`` reconstructs (float32 table, float64 out)."""

        def f32(a: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.asarray(a, dtype=np.float32).astype(np.float64)

        return dataclasses.replace(
            self,
            centers_m=f32(self.centers_m),
            sizes_m=f32(self.sizes_m),
            yaws_rad=f32(self.yaws_rad),
            probabilities=f32(self.probabilities),
            position_std_m=f32(self.position_std_m),
            count_probabilities=f32(self.count_probabilities),
        )


@dataclass(frozen=True)
class PartTypeModel:
    """Box prior of one part type: extents, height band of the box centre, yaw or not.

    ``size_min_m``/``size_max_m``: (3,) full extents along the box's own x, y, z (metres).
    ``height_min_m``/``height_max_m``: band of the box centre's z above the floor (metres).
    ``shape_preference``: (3,) weights of the linear, planar, spherical shape factors a voxel
    of this part type tends to have (the birth proposal favours such voxels).
    """

    name: str
    size_min_m: tuple[float, float, float]
    size_max_m: tuple[float, float, float]
    height_min_m: float
    height_max_m: float
    has_yaw: bool
    shape_preference: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo = np.asarray(self.size_min_m, dtype=float)
        hi = np.asarray(self.size_max_m, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo <= 0) or np.any(hi < lo):
            raise ValueError(
                f"part type '{self.name}': need 0 < size_min_m <= size_max_m (3 values each), "
                f"got {self.size_min_m} and {self.size_max_m}"
            )
        if not self.height_min_m <= self.height_max_m:
            raise ValueError(
                f"part type '{self.name}': height_min_m {self.height_min_m} > height_max_m "
                f"{self.height_max_m}"
            )

    def typical_size_m(self) -> NDArray[np.float64]:
        """(3,) geometric mean of the bounds: the extents of a newly born box."""
        return np.sqrt(np.asarray(self.size_min_m) * np.asarray(self.size_max_m))


#: Default box models, also written into ``config/part_<type>.yaml``.
DEFAULT_PART_MODELS: dict[str, PartTypeModel] = {
    "leg": PartTypeModel(
        name="leg",
        size_min_m=(0.015, 0.015, 0.15),
        size_max_m=(0.08, 0.08, 0.55),
        height_min_m=0.08,
        height_max_m=0.40,
        has_yaw=False,
        shape_preference=(1.0, 0.2, 0.1),
    ),
    "seat": PartTypeModel(
        name="seat",
        size_min_m=(0.30, 0.30, 0.02),
        size_max_m=(0.60, 0.60, 0.12),
        height_min_m=0.30,
        height_max_m=0.65,
        has_yaw=True,
        shape_preference=(0.2, 1.0, 0.3),
    ),
    "back": PartTypeModel(
        name="back",
        size_min_m=(0.02, 0.02, 0.15),
        size_max_m=(0.55, 0.10, 0.70),
        height_min_m=0.55,
        height_max_m=1.20,
        has_yaw=True,
        shape_preference=(0.6, 1.0, 0.3),
    ),
}
