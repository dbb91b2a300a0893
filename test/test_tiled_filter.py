"""The tiled part filter: many parts over a room, one paper filter per odom tile."""

import numpy as np
import pytest
from test_particle_filter import SIZE, StickScorer, _centres_of, stick_frame

from chair_perception.core.particle_filter import PartFilter, PartFilterConfig
from chair_perception.core.parts import PartEstimates
from chair_perception.core.tiled_filter import (
    TiledPartFilter,
    _TileBand,
    convolve_counts,
    deduplicate,
    make_part_filter,
)
from chair_perception.core.voxels import VoxelFrame

#: Four chairs' worth of legs (16 sticks) over a 3 m × 1.5 m area: three times M = 5.
ROOM = np.array([[x0 + dx, y0 + dy] for x0, y0 in ((0.3, 0.3), (1.3, 0.3), (2.3, 0.3),
                                                     (0.3, 1.2))
                 for dx in (0.0, 0.4) for dy in (0.0, 0.4)])
#: As the shipped legs: two parts of a kind never closer than 12 cm, never stacked.
TILED = PartFilterConfig(tile_size_m=1.0, num_particles=300, tile_min_voxels=3,
                         min_separation_m=0.12, min_separation_z_m=1.0)


def _room_frame(rng, stamp, sticks=ROOM):
    return stick_frame(rng, stamp, sticks, floor=0)


def _run(cfg, sticks, steps, seed=3):
    frames_rng = np.random.default_rng(100)
    pf = make_part_filter(cfg, StickScorer(sticks), np.random.default_rng(seed))
    ests = [pf.step(_room_frame(frames_rng, 0.5 * k, sticks)) for k in range(steps)]
    return pf, ests


def _recall(est, sticks, gate=0.05):
    truth = _centres_of(sticks)
    d = np.hypot(est.centers_m[:, None, 0] - truth[None, :, 0],
                 est.centers_m[:, None, 1] - truth[None, :, 1])
    return float((d.min(axis=0) < gate).mean()) if len(est) else 0.0


def test_factory_picks_the_filter():
    scorer = StickScorer(ROOM)
    assert isinstance(make_part_filter(PartFilterConfig(), scorer, np.random.default_rng(0)),
                      PartFilter)
    assert isinstance(make_part_filter(TILED, scorer, np.random.default_rng(0)),
                      TiledPartFilter)
    with pytest.raises(ValueError, match="tile_size_m"):
        TiledPartFilter(PartFilterConfig(), scorer, np.random.default_rng(0))


def test_tiles_find_more_parts_than_one_filter_can_hold():
    _, plain = _run(PartFilterConfig(), ROOM, 25)
    assert len(plain[-1]) <= 5  # M = 5: the paper's filter cannot hold sixteen legs
    pf, tiled = _run(TILED, ROOM, 25)
    est = tiled[-1]
    assert _recall(est, ROOM) >= 0.9
    truth = _centres_of(ROOM)
    d = np.hypot(est.centers_m[:, None, 0] - truth[None, :, 0],
                 est.centers_m[:, None, 1] - truth[None, :, 1])
    assert np.all(d.min(axis=1) < 0.05)  # no false part
    assert len(set(d.argmin(axis=1))) == len(est)  # and none counted twice
    # Four tiles run (the sticks' tiles), the count distribution is the sum's.
    assert pf.tiles == ((0, 0), (0, 1), (1, 0), (2, 0))
    assert est.count_probabilities.shape == (TILED.max_parts_total + 1,)
    assert est.count_probabilities.sum() == pytest.approx(1.0)
    assert int(np.argmax(est.count_probabilities)) in range(14, 17)
    boxes, counts, weights = pf.particles()
    assert boxes.shape == (4 * 300, 5, 7) and counts.shape == (1200,)
    assert weights.sum() == pytest.approx(1.0)


def test_tile_parts_stay_near_their_tile():
    pf, _ = _run(TILED, ROOM, 10)
    for (ix, iy), f in zip(pf.tiles, [pf._tiles[k] for k in pf.tiles], strict=True):
        boxes, counts, _ = f.particles()
        valid = np.arange(boxes.shape[1])[None, :] < counts[:, None]
        c = boxes[valid][:, 0:2]
        m = TILED.tile_margin_m + 1e-9
        assert np.all((c[:, 0] >= ix - m) & (c[:, 0] <= ix + 1 + m))
        assert np.all((c[:, 1] >= iy - m) & (c[:, 1] <= iy + 1 + m))


def test_seeded_and_reset():
    _, a = _run(TILED, ROOM, 6, seed=7)
    _, b = _run(TILED, ROOM, 6, seed=7)
    _, c = _run(TILED, ROOM, 6, seed=8)
    for ea, eb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ea.centers_m, eb.centers_m)
        np.testing.assert_array_equal(ea.count_probabilities, eb.count_probabilities)
    assert not np.array_equal(a[-1].count_probabilities, c[-1].count_probabilities)
    pf = make_part_filter(TILED, StickScorer(ROOM), np.random.default_rng(0))
    pf.step(_room_frame(np.random.default_rng(1), 0.0))
    assert pf.tiles
    pf.reset()
    assert pf.tiles == () and pf.last_estimate is None


def test_empty_frames_and_max_tiles():
    pf = make_part_filter(TILED, StickScorer(ROOM), np.random.default_rng(0))
    est = pf.step(VoxelFrame.empty(0.0, SIZE))
    assert len(est) == 0 and est.count_probabilities[0] == pytest.approx(1.0)
    two = PartFilterConfig(tile_size_m=1.0, num_particles=100, tile_min_voxels=3, max_tiles=2)
    pf = make_part_filter(two, StickScorer(ROOM), np.random.default_rng(0))
    pf.step(_room_frame(np.random.default_rng(1), 0.0))
    assert len(pf.tiles) == 2
    with pytest.raises(ValueError, match="voxel_size_m"):
        pf.step(VoxelFrame.empty(1.0, (0.02, 0.02, 0.07)))


def test_tile_band_groups_voxels_by_tile_on_both_sides_of_the_origin():
    """Voxels of tiles with negative and positive indices: the tiles sorted as (ix, iy)
    pairs, each voxel in its own tile, the counts those of a direct grouping."""
    rng = np.random.default_rng(5)
    xy = rng.uniform(-3.5, 3.5, (400, 2))
    ijk = np.column_stack([np.floor(xy / SIZE[:2]), np.full(400, 3)]).astype(np.int32)
    ijk = np.unique(ijk, axis=0)
    frame = VoxelFrame(0.0, SIZE, ijk, np.full(len(ijk), 3), np.full((len(ijk), 3), 1 / 3))
    band = _TileBand.of(frame, TILED)
    keys = np.floor(frame.centers_m[band.voxels, 0:2] / TILED.tile_size_m).astype(int)
    want = sorted({(int(i), int(j)) for i, j in keys})
    assert band.tiles == want and any(i < 0 for i, _ in want) and any(j > 0 for _, j in want)
    for v, t in zip(band.voxels, band.tile_of_voxel, strict=True):
        assert tuple(np.floor(frame.centers_m[v, 0:2] / TILED.tile_size_m).astype(int)) \
            == band.tiles[t]
    np.testing.assert_array_equal(band.counts, [sum(1 for k in keys if tuple(k) == t)
                                                for t in want])


def test_convolve_counts():
    a, b = np.array([0.5, 0.5]), np.array([0.2, 0.3, 0.5])
    np.testing.assert_allclose(convolve_counts([a, b], 5), [0.1, 0.25, 0.4, 0.25, 0.0])
    np.testing.assert_allclose(convolve_counts([a, b], 3), [0.1, 0.25, 0.65])
    np.testing.assert_allclose(convolve_counts([], 3), [1.0, 0.0, 0.0])


def test_deduplicate_keeps_the_more_probable():
    c = np.array([[0.0, 0.0, 0.2], [0.05, 0.0, 0.2], [0.5, 0.0, 0.2], [0.05, 0.0, 0.9]])
    est = PartEstimates("leg", 0.0, c, np.full((4, 3), 0.03), np.zeros(4),
                        np.array([0.6, 0.9, 0.7, 0.8]), np.zeros((4, 3)), np.ones(1))
    np.testing.assert_array_equal(deduplicate(est, 0.12, 0.3), [1, 2, 3])


class _TileByTile(TiledPartFilter):
    """The bank as it stepped before batching: each tile's whole step, one after another,
    each scoring its own boxes."""

    def step(self, frame):
        band = _TileBand.of(frame, self.config)
        active = self._select_tiles(frame, band)
        self._tiles = {k: self._tiles.get(k) or self._new_tile(k) for k in active}
        estimates = []
        if self._tiles:
            from chair_perception.core.features import VoxelIndex

            index = VoxelIndex.from_frame(frame, next(iter(self._tiles.values())).feature_spec)
            estimates = [self._tiles[k].step_indexed(frame, index, band.voxels_of(k))
                         for k in sorted(self._tiles)]
        self._last = self._join(estimates, frame.stamp_s)
        return self._last


def test_the_tiles_boxes_scored_in_one_call_give_the_tile_by_tile_numbers():
    calls = []

    class Counting(StickScorer):
        def box_probabilities(self, index, boxes):
            calls.append(len(boxes))
            return super().box_probabilities(index, boxes)

    frames_rng = np.random.default_rng(100)
    frames = [_room_frame(frames_rng, 0.5 * k) for k in range(8)]
    batched = TiledPartFilter(TILED, Counting(ROOM), np.random.default_rng(3))
    single = _TileByTile(TILED, StickScorer(ROOM), np.random.default_rng(3))
    for frame in frames:
        a, b = batched.step(frame), single.step(frame)
        np.testing.assert_array_equal(a.centers_m, b.centers_m)
        np.testing.assert_array_equal(a.probabilities, b.probabilities)
        np.testing.assert_array_equal(a.count_probabilities, b.count_probabilities)
    for x, y in zip(batched.particles(), single.particles(), strict=True):
        np.testing.assert_array_equal(x, y)
    assert len(batched.tiles) == 4
    assert len(calls) == 2 * len(frames)  # births, then particles: one call each a frame
