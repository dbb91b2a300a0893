"""A bank of part filters, one per square tile of the odom plane.

The paper's filter holds at most M parts in every particle (M = 5 for legs). That is enough for
one chair; a room seen by a moving robot holds several chairs and tables, twenty legs in view
at once, and a single joint state of twenty boxes is beyond any particle count: the filter
keeps the five best-scored legs and never represents the rest. Parts of different pieces of
furniture are independent, so the joint state factorises over space: the odom plane is cut
into square tiles of ``tile_size_m`` (about one chair's footprint or two), and each tile that
holds in-band voxels runs its own :class:`~chair_perception.core.particle_filter.PartFilter`
with the paper's state, transition, births and weight, its births drawn only from voxels in
the tile and its part centres kept within ``tile_margin_m`` of it. Every tile's particles are
the paper's particles; only their support is local.

- Tiles are fixed in odom, so a tile's particles stay with the furniture as the robot moves.
- A tile runs while the frame has at least ``tile_min_voxels`` in-band voxels in it; a tile
  without them is dropped with its particles (nothing can be born there, and its parts would
  only die). At most ``max_tiles`` run in a frame: tiles that hold parts first, then those
  with the largest birth-proposal mass (shape factors · ``birth_shape_preference``).
- Each tile draws its randomness from its own generator, seeded from the bank's generator
  and the tile's index, so the output depends on the frames and the seed only.
- The estimate joins the tiles' estimates; a part that two neighbouring tiles both hold near
  their common border is kept once (the more probable; closer than ``min_separation_m``
  horizontally and ``min_separation_z_m`` vertically means the same part, the rule the filter
  itself applies inside a particle). P(R_k = r) is the distribution of the sum of the tiles'
  independent counts (their convolution), ``max_parts_total`` + 1 long, higher counts lumped
  into the last bin.

``tile_size_m`` = 0 gives the plain filter (:func:`make_part_filter`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from chair_perception.core.features import VoxelIndex
from chair_perception.core.particle_filter import (
    PartFilter,
    PartFilterConfig,
    birth_voxels,
    check_voxel_size,
    classifier_score_fn,
    feature_band_m,
)
from chair_perception.core.parts import PartEstimates
from chair_perception.core.voxels import VoxelFrame

Tile = tuple[int, int]

#: Tile indices are packed as ix · span + (iy + span / 2): exact for |ix|, |iy| < 2^31
#: (a 1 m tile: two million kilometres).
_TILE_KEY_SPAN = 2**32


def make_part_filter(config: PartFilterConfig, classifier: Any,
                     rng: np.random.Generator) -> PartFilter | TiledPartFilter:
    """The filter ``config`` asks for: tiled when ``tile_size_m`` > 0, else the paper's."""
    if config.tile_size_m > 0:
        return TiledPartFilter(config, classifier, rng)
    return PartFilter(config, classifier, rng)


def convolve_counts(distributions: list[NDArray[np.float64]], length: int
                    ) -> NDArray[np.float64]:
    """Distribution (length,) of the sum of independent counts; the tail lumped at the end."""
    out = np.zeros(length)
    out[0] = 1.0
    for d in distributions:
        full = np.convolve(out, np.asarray(d, dtype=np.float64))
        out = full[:length].copy()
        out[-1] += full[length:].sum()
    total = out.sum()
    return out / total if total > 0 else out


def deduplicate(est: PartEstimates, separation_xy_m: float, separation_z_m: float
                ) -> NDArray[np.int64]:
    """Indices of the estimates to keep: greedily by probability, none closer than the
    separation to one kept before (horizontally, while also within ``separation_z_m``)."""
    c = est.centers_m
    d = c[:, None, :] - c[None, :, :]
    clash = (np.hypot(d[..., 0], d[..., 1]) < separation_xy_m) & \
        (np.abs(d[..., 2]) < separation_z_m)
    suppressed = np.zeros(len(c), dtype=bool)
    kept: list[int] = []
    for i in np.argsort(-est.probabilities, kind="stable"):
        if not suppressed[i]:
            kept.append(int(i))
            suppressed |= clash[i]
    return np.asarray(sorted(kept), dtype=np.int64)


@dataclass(frozen=True)
class _TileBand:
    """A frame's birth-band voxels grouped by tile, in one pass: ``voxels`` (ascending
    indices into the frame), ``tiles`` the distinct tiles (sorted), ``tile_of_voxel`` the
    position in ``tiles`` of each voxel's tile, ``counts`` the voxels a tile."""

    voxels: NDArray[np.int64]
    tiles: list[Tile]
    tile_of_voxel: NDArray[np.int64]
    counts: NDArray[np.int64]

    @staticmethod
    def of(frame: VoxelFrame, config: PartFilterConfig) -> _TileBand:
        voxels = birth_voxels(frame, config)
        keys = np.floor(frame.centers_m[voxels, 0:2] / config.tile_size_m).astype(np.int64)
        # One int64 a tile, ordered as (ix, iy) are: np.unique on it is a plain sort, many
        # times faster than np.unique(axis=0) on the pairs (which sorts them as raw bytes).
        packed = keys[:, 0] * _TILE_KEY_SPAN + (keys[:, 1] + _TILE_KEY_SPAN // 2)
        uniq, inverse, counts = np.unique(packed, return_inverse=True, return_counts=True)
        ix = uniq // _TILE_KEY_SPAN
        iy = uniq - ix * _TILE_KEY_SPAN - _TILE_KEY_SPAN // 2
        return _TileBand(voxels, [(int(i), int(j)) for i, j in zip(ix, iy, strict=True)],
                         inverse.reshape(-1), counts)

    def voxels_of(self, tile: Tile) -> NDArray[np.int64]:
        """The band voxels (ascending) in ``tile``; none for a tile without them."""
        try:
            k = self.tiles.index(tile)
        except ValueError:
            return np.zeros(0, dtype=np.int64)
        return self.voxels[self.tile_of_voxel == k]


class TiledPartFilter:
    """Part filters on odom tiles (see the module docstring); the interface of PartFilter."""

    def __init__(self, config: PartFilterConfig, classifier: Any,
                 rng: np.random.Generator) -> None:
        if config.tile_size_m <= 0:
            raise ValueError("TiledPartFilter needs tile_size_m > 0")
        self.config = config
        self._classifier = classifier
        self._score = classifier_score_fn(classifier, config.feature_threads)
        self._tiles: dict[Tile, PartFilter] = {}
        self._last: PartEstimates | None = None
        self.reset(rng)

    # -- PartFilter's interface
    @property
    def transition(self) -> NDArray[np.float64]:
        return self.config.transition()

    @property
    def last_estimate(self) -> PartEstimates | None:
        return self._last

    @property
    def tiles(self) -> tuple[Tile, ...]:
        """The tiles (ix, iy) that ran in the last frame."""
        return tuple(sorted(self._tiles))

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Forget every tile (optionally with a new generator for the tiles' seeds)."""
        if rng is not None:
            self._seed = int(rng.integers(0, 2**62))
        self._tiles = {}
        self._last = None

    def particles(self) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
        """Every running tile's particles, stacked; each tile's weights sum to 1/#tiles."""
        m = self.config.max_parts
        if not self._tiles:
            return np.zeros((0, m, 7)), np.zeros(0, dtype=np.int64), np.zeros(0)
        parts = [self._tiles[k].particles() for k in sorted(self._tiles)]
        n = len(parts)
        return (np.concatenate([p[0] for p in parts]),
                np.concatenate([p[1] for p in parts]),
                np.concatenate([p[2] / n for p in parts]))

    def step(self, frame: VoxelFrame) -> PartEstimates:
        check_voxel_size(frame, self.config)
        band = _TileBand.of(frame, self.config)
        active = self._select_tiles(frame, band)
        self._tiles = {k: self._tiles.get(k) or self._new_tile(k) for k in active}
        estimates: list[PartEstimates] = []
        if self._tiles:
            keys = sorted(self._tiles)
            tiles = [self._tiles[k] for k in keys]
            spec = tiles[0].feature_spec
            index = VoxelIndex.from_frame(
                frame, spec, feature_band_m(self.config, spec, frame.voxel_size_m))
            # Each tile's step in its three phases, the boxes of every tile scored in one
            # call a phase (the same numbers as tile by tile, in far fewer, larger calls).
            candidates = [f.begin_step(frame, band.voxels_of(k))
                          for f, k in zip(tiles, keys, strict=True)]
            scores = self._score_all(index, candidates)
            boxes = [f.predict_step(a) for f, a in zip(tiles, scores, strict=True)]
            scores = self._score_all(index, boxes)
            estimates = [f.finish_step(frame, np.zeros(0) if a is None else a)
                         for f, a in zip(tiles, scores, strict=True)]
        est = self._join(estimates, frame.stamp_s)
        self._last = est
        return est

    # -- tiles
    def _score_all(self, index: VoxelIndex, groups: Sequence[NDArray[np.float64] | None]
                   ) -> list[NDArray[np.float64] | None]:
        """Scores of each group of boxes (None stays None), all boxes in one call."""
        given = [g for g in groups if g is not None and len(g)]
        if not given:
            return [None if g is None else np.zeros(0) for g in groups]
        scores = np.asarray(self._score(index, np.concatenate(given)), dtype=np.float64)
        out: list[NDArray[np.float64] | None] = []
        start = 0
        for g in groups:
            if g is None:
                out.append(None)
            else:
                out.append(scores[start:start + len(g)])
                start += len(g)
        return out

    def _new_tile(self, key: Tile) -> PartFilter:
        s = self.config.tile_size_m
        region = (key[0] * s, (key[0] + 1) * s, key[1] * s, (key[1] + 1) * s)
        rng = np.random.default_rng([self._seed, key[0] + 2**31, key[1] + 2**31])
        return PartFilter(self.config, self._classifier, rng, region=region)

    def _select_tiles(self, frame: VoxelFrame, band: _TileBand) -> list[Tile]:
        cfg = self.config
        if band.voxels.size == 0:
            return []
        mass = cfg.birth_uniform_weight + frame.shape_factors[band.voxels].astype(np.float64) \
            @ np.asarray(cfg.birth_shape_preference, dtype=np.float64)
        tile_mass = np.bincount(band.tile_of_voxel, weights=mass, minlength=len(band.tiles))
        ok = band.counts >= cfg.tile_min_voxels
        candidates: list[tuple[Tile, float]] = [
            (band.tiles[i], float(tile_mass[i])) for i in np.flatnonzero(ok)]
        if len(candidates) <= cfg.max_tiles:
            return [k for k, _ in candidates]

        def holds_parts(key: Tile) -> bool:
            f = self._tiles.get(key)
            return f is not None and f.last_estimate is not None and len(f.last_estimate) > 0

        candidates.sort(key=lambda km: (not holds_parts(km[0]), -km[1], km[0]))
        return [k for k, _ in candidates[: cfg.max_tiles]]

    def _join(self, estimates: list[PartEstimates], stamp_s: float) -> PartEstimates:
        cfg = self.config
        counts = convolve_counts([e.count_probabilities for e in estimates],
                                 cfg.max_parts_total + 1)
        if not estimates:
            return dataclasses.replace(
                PartEstimates.empty(cfg.part_type, stamp_s, cfg.max_parts),
                count_probabilities=counts)

        def cat(name: str) -> NDArray[np.float64]:
            return np.concatenate([getattr(e, name) for e in estimates])

        joined = PartEstimates(cfg.part_type, float(stamp_s), cat("centers_m"), cat("sizes_m"),
                               cat("yaws_rad"), cat("probabilities"), cat("position_std_m"),
                               counts)
        keep = deduplicate(joined, cfg.min_separation_m, cfg.min_separation_z_m)
        return dataclasses.replace(
            joined, centers_m=joined.centers_m[keep], sizes_m=joined.sizes_m[keep],
            yaws_rad=joined.yaws_rad[keep], probabilities=joined.probabilities[keep],
            position_std_m=joined.position_std_m[keep])
