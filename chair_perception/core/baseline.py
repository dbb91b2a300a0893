"""A plain chair detector to measure against: floor removal, clustering, size test.

What an engineer would try first: drop the floor, cluster what is left on a coarse grid
(connected components), and call every cluster of about a chair's size a chair. It knows
nothing of parts, so tables with chairs pushed in merge and stools of the right height pass;
it is here as the speed and quality yardstick of ``chair-perception bench``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from chair_perception.core.config import param, validate


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """Parameters of the plain detector."""

    cell_size_m: float = param(0.05, "clustering grid cell edge", low=0.01, high=0.5)
    floor_height_m: float = param(0.06, "points below this height are floor", low=0.0,
                                  high=0.5)
    max_height_m: float = param(1.6, "points above this height are ignored", low=0.2, high=5.0)
    min_points_per_cell: int = param(2, "cells with fewer points are empty", low=1, high=1000)
    footprint_min_m: float = param(0.30, "smallest chair footprint side", low=0.05, high=2.0)
    footprint_max_m: float = param(0.85, "largest chair footprint side", low=0.05, high=3.0)
    height_min_m: float = param(0.65, "lowest chair top", low=0.1, high=3.0)
    height_max_m: float = param(1.25, "highest chair top", low=0.1, high=3.0)

    def __post_init__(self) -> None:
        validate(self)


@dataclasses.dataclass(frozen=True)
class BaselineChair:
    """A chair-sized cluster: footprint centre at seat height, and its point count."""

    position_m: NDArray[np.float64]
    size_m: NDArray[np.float64]
    points: int


def detect_baseline(points_m: NDArray[np.floating], config: BaselineConfig) -> list[BaselineChair]:
    """Chair-sized clusters in registered points.

    ``points_m``: (P, 3) points in odom (floor at z = 0), finite. Returns one
    :class:`BaselineChair` a cluster whose footprint and height fit a chair.
    """
    p = np.asarray(points_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_m must be (P, 3), got {p.shape}")
    p = p[np.isfinite(p).all(axis=1)]
    p = p[(p[:, 2] > config.floor_height_m) & (p[:, 2] < config.max_height_m)]
    if len(p) == 0:
        return []
    cell = config.cell_size_m
    ijk = np.floor(p / cell).astype(np.int64)
    lo = ijk.min(axis=0)
    ijk -= lo
    shape = tuple(int(v) + 1 for v in ijk.max(axis=0))
    counts = np.zeros(shape, dtype=np.int32)
    np.add.at(counts, (ijk[:, 0], ijk[:, 1], ijk[:, 2]), 1)
    occupied = counts >= config.min_points_per_cell
    labels, n = ndimage.label(occupied, structure=np.ones((3, 3, 3), dtype=bool))
    if n == 0:
        return []
    chairs: list[BaselineChair] = []
    for index, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        extent = np.array([(s.stop - s.start) * cell for s in sl])
        top = (sl[2].stop + lo[2]) * cell
        if not (config.footprint_min_m <= extent[0] <= config.footprint_max_m
                and config.footprint_min_m <= extent[1] <= config.footprint_max_m
                and config.height_min_m <= top <= config.height_max_m):
            continue
        centre = np.array([(s.start + s.stop) * 0.5 for s in sl], dtype=np.float64)
        centre = (centre + lo) * cell
        centre[2] = 0.45  # a chair's seat height: the baseline knows no seat
        n_points = int(counts[sl][labels[sl] == index].sum())
        chairs.append(BaselineChair(position_m=centre, size_m=extent, points=n_points))
    return chairs
