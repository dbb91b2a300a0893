"""Multi-part SIR filter: transition chain, births, deaths, convergence, label switching."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from chair_perception.core.boxes import pairwise_intersections
from chair_perception.core.features import FeatureSpec, VoxelIndex
from chair_perception.core.particle_filter import (
    PartFilter,
    PartFilterConfig,
    ParticleState,
    SIREngine,
    birth_proposal,
    check_stochastic,
    classifier_score_fn,
    effective_sample_size,
    estimate_parts,
    part_log_likelihood,
    part_probabilities,
    predict_parts,
    systematic_resample,
    transition_matrix,
)
from chair_perception.core.voxels import VoxelFrame
from chair_perception.errors import ConfigError

SIZE = np.array([0.015, 0.015, 0.07])
STICKS = np.array([[1.0, 0.2], [1.4, 0.2], [1.0, 0.6], [1.4, 0.6]])


def stick_frame(rng, stamp, sticks=STICKS, floor=300):
    """Voxels of vertical sticks (linear) on a noisy floor (planar)."""
    ijk, sf = [], []
    for x, y in sticks:
        for k in range(1, 7):
            ijk.append([int(x / 0.015), int(y / 0.015), k])
            sf.append([0.9, 0.05, 0.05])
    f = np.stack([rng.integers(40, 120, floor), rng.integers(-20, 60, floor),
                  np.zeros(floor, int)], axis=1)
    ijk += f.tolist()
    sf += [[0.1, 0.8, 0.1]] * floor
    ijk = np.array(ijk, np.int32)
    uniq, first = np.unique(ijk, axis=0, return_index=True)
    return VoxelFrame(stamp, SIZE, uniq, np.full(len(uniq), 4, np.int32),
                      np.array(sf, np.float32)[first])


class StickScorer:
    """Fake classifier: high probability when a stick's axis lies inside the box footprint."""

    feature_spec = FeatureSpec()

    def __init__(self, sticks):
        self.sticks = np.asarray(sticks, dtype=float).reshape(-1, 2)

    def box_probabilities(self, index, boxes):
        if len(self.sticks) == 0:
            return np.full(len(boxes), 0.05)
        dx = np.abs(boxes[:, None, 0] - self.sticks[None, :, 0]) < boxes[:, None, 3] / 2
        dy = np.abs(boxes[:, None, 1] - self.sticks[None, :, 1]) < boxes[:, None, 4] / 2
        inside = (dx & dy).any(axis=1)
        return 0.05 + 0.9 * inside * np.exp(-(((boxes[:, 2] - 0.24) / 0.15) ** 2))


def _centres_of(sticks):
    return (np.floor(sticks / 0.015) + 0.5) * 0.015


def test_transition_matrix_rows():
    t = transition_matrix(5)
    assert t.shape == (6, 6)
    np.testing.assert_allclose(t.sum(axis=1), 1.0)
    np.testing.assert_allclose(t[2], [0.05, 0.05, 0.7, 0.1, 0.05, 0.05])
    np.testing.assert_allclose(t[0], [0.7, 0.1, 0.05, 0.05, 0.05, 0.05])
    last = np.array([0.05] * 5 + [0.7])
    np.testing.assert_allclose(t[5], last / last.sum())
    check_stochastic(t)
    with pytest.raises(ConfigError):
        check_stochastic(np.ones((3, 3)))
    with pytest.raises(ConfigError):
        PartFilterConfig(transition_stay=0.0, transition_up=0.0, transition_other=0.0)
    with pytest.raises(ConfigError):
        PartFilterConfig(size_min_m=(0.1, 0.1, 0.1), size_max_m=(0.05, 0.2, 0.2))


def test_engine_functions():
    rng = np.random.default_rng(0)
    w = rng.random(1000)
    w /= w.sum()
    idx = systematic_resample(w, rng)
    counts = np.bincount(idx, minlength=1000)
    # Systematic resampling: every count is floor or ceil of N·w.
    assert np.all(np.abs(counts - 1000 * w) < 1.0 + 1e-9)
    assert effective_sample_size(np.full(10, 0.1)) == pytest.approx(10)
    eng = SIREngine(4, 0.5)
    eng.update(np.array([0.0, 0.0, 0.0, 50.0]))
    assert eng.ess() == pytest.approx(1.0, rel=1e-6)
    assert eng.resample_indices(rng) is not None
    np.testing.assert_allclose(eng.weights, 0.25)


def test_likelihood_matches_formula():
    a = np.array([[0.9, 0.2, 0.0], [0.7, 0.0, 0.0], [0.0, 0.0, 0.0]])
    counts = np.array([2, 1, 0])
    got = part_log_likelihood(a, counts, b=0.5, c=-0.3)
    exp = [-(1 / 0.5) * ((1 - 1.8) + (1 - 0.4)) - 0.6, -(1 / 0.5) * (1 - 1.4) - 0.3, 0.0]
    np.testing.assert_allclose(got, exp)


def test_births_never_overlap_and_respect_bounds():
    rng = np.random.default_rng(1)
    cfg = PartFilterConfig(num_particles=400, transition_up=0.6)
    frame = stick_frame(rng, 0.0)
    index = VoxelIndex.from_frame(frame)
    score = classifier_score_fn(StickScorer(STICKS))
    state = ParticleState.empty(cfg.num_particles, cfg.max_parts)
    t = cfg.transition()
    for _ in range(10):
        prop = birth_proposal(frame, index, score, cfg, rng)
        state = predict_parts(state, t, prop, cfg, rng)
        valid = state.valid()
        assert not pairwise_intersections(state.boxes, valid).any()
        b = state.boxes[valid]
        assert np.all(b[:, 3:6] >= np.array(cfg.size_min_m) - 1e-12)
        assert np.all(b[:, 3:6] <= np.array(cfg.size_max_m) + 1e-12)
        assert np.all((b[:, 2] >= cfg.height_min_m) & (b[:, 2] <= cfg.height_max_m))
        assert np.all(b[:, 6] == 0.0)
        assert np.all(state.boxes[~valid] == 0.0)
    assert state.counts.max() >= 3


def test_deaths_remove_uniformly_chosen_parts():
    rng = np.random.default_rng(2)
    cfg = PartFilterConfig(num_particles=3000, position_noise_std_m=(0, 0, 0),
                           size_noise_std_m=(0, 0, 0))
    n, m = cfg.num_particles, cfg.max_parts
    state = ParticleState.empty(n, m)
    parts = np.array([[0.0, 0, 0.2, 0.03, 0.03, 0.3, 0], [1.0, 0, 0.2, 0.03, 0.03, 0.3, 0],
                      [2.0, 0, 0.2, 0.03, 0.03, 0.3, 0]])
    state.boxes[:, :3] = parts
    state.counts[:] = 3
    to_one = np.zeros((m + 1, m + 1))
    to_one[:, 1] = 1.0
    out = predict_parts(state, to_one, None, cfg, rng)
    assert np.all(out.counts == 1)
    kept = out.boxes[:, 0, 0]
    assert set(np.unique(kept)) <= {0.0, 1.0, 2.0}
    share = np.array([(kept == v).mean() for v in (0.0, 1.0, 2.0)])
    np.testing.assert_allclose(share, 1 / 3, atol=0.04)
    assert np.all(out.boxes[:, 1:] == 0.0)


def _run(seed, steps, sticks=STICKS, cfg=None):
    cfg = cfg or PartFilterConfig()
    frames_rng = np.random.default_rng(100)
    pf = PartFilter(cfg, StickScorer(sticks), np.random.default_rng(seed))
    ests = [pf.step(stick_frame(frames_rng, 0.5 * k, sticks)) for k in range(steps)]
    return pf, ests


def test_seeded_determinism():
    _, a = _run(7, 6)
    _, b = _run(7, 6)
    _, c = _run(8, 6)
    for ea, eb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ea.count_probabilities, eb.count_probabilities)
        np.testing.assert_array_equal(ea.centers_m, eb.centers_m)
    assert not np.array_equal(a[-1].count_probabilities, c[-1].count_probabilities)


def test_converges_to_four_sticks():
    pf, ests = _run(3, 20)
    est = ests[-1]
    assert int(np.argmax(est.count_probabilities)) == 4
    assert est.count_probabilities[4] > 0.6
    assert len(est) == 4
    truth = _centres_of(STICKS)
    d = np.hypot(est.centers_m[:, None, 0] - truth[None, :, 0],
                 est.centers_m[:, None, 1] - truth[None, :, 1])
    assert np.all(d.min(axis=1) < 0.05)
    assert len(set(d.argmin(axis=1))) == 4
    assert np.all(est.probabilities > 0.5)
    assert np.all(est.position_std_m < 0.1)
    boxes, counts, weights = pf.particles()
    assert boxes.shape == (1000, 5, 7) and counts.shape == (1000,)
    np.testing.assert_allclose(weights.sum(), 1.0)


def test_label_switching_gives_two_good_boxes():
    rng = np.random.default_rng(4)
    cfg = PartFilterConfig(num_particles=500)
    state = ParticleState.empty(500, cfg.max_parts)
    legs = np.array([[0.0, 0.0, 0.22, 0.04, 0.04, 0.4, 0.0],
                     [0.5, 0.0, 0.22, 0.04, 0.04, 0.4, 0.0]])
    state.boxes[:, :2] = legs + np.concatenate(
        [rng.normal(0, 0.01, (500, 2, 3)), np.zeros((500, 2, 4))], axis=-1)
    swap = rng.random(500) < 0.5
    state.boxes[swap, :2] = state.boxes[swap][:, 1::-1]
    state.counts[:] = 2
    est = estimate_parts(state, np.full(500, 1 / 500), cfg, 1.0)
    assert len(est) == 2
    order = np.argsort(est.centers_m[:, 0])
    np.testing.assert_allclose(est.centers_m[order], legs[:, :3], atol=0.01)
    assert np.all(est.position_std_m[:, :2] < 0.02)
    np.testing.assert_allclose(est.probabilities, 1.0)


def test_empty_scene_keeps_zero_parts():
    # Floor only, a classifier that finds nothing: P(R = 0) must stay dominant.
    _, ests = _run(5, 20, sticks=np.zeros((0, 2)))
    p0 = np.array([e.count_probabilities[0] for e in ests[5:]])
    assert np.all(p0 > 0.5)
    assert all(len(e) == 0 for e in ests[5:])
    # And a frame without any voxel.
    pf = PartFilter(PartFilterConfig(), StickScorer(STICKS), np.random.default_rng(0))
    for k in range(5):
        est = pf.step(VoxelFrame.empty(float(k), SIZE))
    assert est.count_probabilities[0] > 0.9


def test_class_and_functions_agree():
    cfg = dataclasses.replace(PartFilterConfig(), num_particles=300)
    scorer = StickScorer(STICKS)
    frames_rng = np.random.default_rng(9)
    frames = [stick_frame(frames_rng, 0.5 * k) for k in range(4)]
    pf = PartFilter(cfg, scorer, np.random.default_rng(11))
    rng = np.random.default_rng(11)
    state = ParticleState.empty(cfg.num_particles, cfg.max_parts)
    eng = SIREngine(cfg.num_particles, cfg.resample_ess_fraction)
    score = classifier_score_fn(scorer)
    for frame in frames:
        est_class = pf.step(frame)
        index = VoxelIndex.from_frame(frame)
        prop = birth_proposal(frame, index, score, cfg, rng)
        state = predict_parts(state, cfg.transition(), prop, cfg, rng)
        a = part_probabilities(state, index, score)
        eng.update(part_log_likelihood(a, state.counts, cfg.likelihood_b, cfg.likelihood_c))
        est_fn = estimate_parts(state, eng.weights, cfg, frame.stamp_s)
        idx = eng.resample_indices(rng)
        if idx is not None:
            state = state.take(idx)
        np.testing.assert_array_equal(est_class.count_probabilities, est_fn.count_probabilities)
        np.testing.assert_array_equal(est_class.centers_m, est_fn.centers_m)


def test_voxel_size_mismatch():
    pf = PartFilter(PartFilterConfig(), StickScorer(STICKS), np.random.default_rng(0))
    with pytest.raises(ValueError, match="voxel_size_m"):
        pf.step(VoxelFrame.empty(0.0, (0.02, 0.02, 0.07)))


def _min_pair_distance(state):
    """Smallest horizontal centre distance between two parts of one particle (inf if none)."""
    best = np.inf
    for boxes, r in zip(state.boxes, state.counts, strict=True):
        c = boxes[:r, :2]
        if r > 1:
            d = np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1])
            best = min(best, d[np.triu_indices(r, 1)].min())
    return best


def test_min_separation_holds_for_births_and_moves():
    # Sticks 6 cm apart: without the rule, two parts may sit on them (or on one stick).
    sticks = np.array([[1.0, 0.2], [1.06, 0.2], [1.4, 0.6]])
    rng = np.random.default_rng(21)
    cfg = PartFilterConfig(num_particles=500, transition_up=0.6, min_separation_m=0.12,
                           min_separation_z_m=1.0, position_noise_std_m=(0.03, 0.03, 0.05))
    frame = stick_frame(rng, 0.0, sticks)
    index = VoxelIndex.from_frame(frame)
    score = classifier_score_fn(StickScorer(sticks))
    state = ParticleState.empty(cfg.num_particles, cfg.max_parts)
    t = cfg.transition()
    for step in range(12):
        # Alternate births (with a proposal) and pure moves (no proposal: no births).
        prop = birth_proposal(frame, index, score, cfg, rng) if step % 2 == 0 else None
        state = predict_parts(state, t, prop, cfg, rng)
        assert _min_pair_distance(state) >= 0.12
        assert not pairwise_intersections(state.boxes, state.valid()).any()
    assert state.counts.max() >= 2
    # Without the rule the same sampling puts parts closer than 12 cm.
    loose = dataclasses.replace(cfg, min_separation_m=0.0)
    state = ParticleState.empty(loose.num_particles, loose.max_parts)
    for _ in range(6):
        state = predict_parts(state, t, birth_proposal(frame, index, score, loose, rng),
                              loose, rng)
    assert _min_pair_distance(state) < 0.12


def test_two_sticks_close_together_count_once_each():
    # Four sticks of a chair: the filter must not hold two boxes on one stick.
    cfg = PartFilterConfig(min_separation_m=0.12)
    _, ests = _run(3, 20, cfg=cfg)
    est = ests[-1]
    assert int(np.argmax(est.count_probabilities)) == 4
    c = est.centers_m
    d = np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1])
    assert d[np.triu_indices(len(c), 1)].min() >= 0.12


def test_birth_size_parameter():
    cfg = PartFilterConfig()
    lo, hi = np.array(cfg.size_min_m), np.array(cfg.size_max_m)
    np.testing.assert_allclose(cfg.typical_size_m(), np.sqrt(lo * hi))
    seat = PartFilterConfig(size_min_m=(0.3, 0.3, 0.02), size_max_m=(0.6, 0.6, 0.12),
                            birth_size_m=(0.42, 0.0, 0.5))
    np.testing.assert_allclose(seat.typical_size_m(), [0.42, np.sqrt(0.18), 0.12])


def _board_frame(yaw: float, centre=(1.0, 0.5), width=0.40, z=(0.55, 0.95)):
    """Voxels of a thin vertical board (a chair's back) turned ``yaw`` about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    u = np.arange(-width / 2, width / 2, 0.01)
    pts = [(centre[0] + c * a, centre[1] + s * a, h) for a in u
           for h in np.arange(z[0], z[1], 0.07)]
    ijk = np.unique(np.floor(np.array(pts) / SIZE).astype(np.int32), axis=0)
    sf = np.tile(np.array([[0.1, 0.8, 0.1]], np.float32), (len(ijk), 1))
    return VoxelFrame(0.0, SIZE, ijk, np.full(len(ijk), 4, np.int32), sf)


@pytest.mark.parametrize("yaw", [0.0, 0.6, -1.2])
def test_centred_births_sit_on_the_board_and_follow_its_axis(yaw):
    frame = _board_frame(yaw)
    base = dict(part_type="back", has_yaw=True, size_min_m=(0.02, 0.02, 0.15),
                size_max_m=(0.55, 0.10, 0.70), height_min_m=0.55, height_max_m=1.2,
                birth_band_min_m=0.5, birth_band_max_m=1.3, birth_size_m=(0.38, 0.04, 0.38),
                birth_candidates=64)
    centre = np.array([1.0, 0.5])
    index = VoxelIndex.from_frame(frame)
    flat = lambda index, boxes: np.full(len(boxes), 0.5)  # noqa: E731
    plain = birth_proposal(frame, index, flat, PartFilterConfig(**base),
                           np.random.default_rng(1))
    centred = birth_proposal(
        frame, index, flat,
        PartFilterConfig(**base, birth_centering_iterations=8, birth_yaw_from_voxels=True),
        np.random.default_rng(1))
    d_plain = np.hypot(*(plain.boxes[:, :2] - centre).T)
    d_centred = np.hypot(*(centred.boxes[:, :2] - centre).T)
    assert np.median(d_plain) > 0.05  # at the drawn voxels, along the whole board
    assert np.max(d_centred) < 0.04  # moved to its middle (each step halves the offset)
    turn = (centred.boxes[:, 6] - yaw + 0.5 * np.pi) % np.pi - 0.5 * np.pi
    assert np.max(np.abs(turn)) < 0.05  # the box's long side along the board
    assert np.all((centred.boxes[:, 2] >= 0.55) & (centred.boxes[:, 2] <= 1.2))
    same_draws = birth_proposal(
        frame, index, flat, PartFilterConfig(**base, birth_centering_iterations=8),
        np.random.default_rng(1))
    np.testing.assert_array_equal(same_draws.boxes[:, 6], plain.boxes[:, 6])  # random yaw


def test_centring_reads_the_columns_near_a_box_and_gives_the_bits_of_a_full_pass():
    from chair_perception.core.particle_filter import VoxelColumns, _centre_on_voxels

    rng = np.random.default_rng(4)
    size = np.array([0.015, 0.015, 0.07])
    pts = np.concatenate([rng.normal([1.0, 0.5, 0.8], 0.08, (400, 3)),
                          rng.normal([2.2, -0.3, 0.6], 0.05, (300, 3)),
                          rng.uniform([-1, -2, 0], [4, 2, 1.5], (800, 3))])
    ijk = np.unique(np.floor(pts / size).astype(np.int32), axis=0)
    ijk = ijk[rng.permutation(len(ijk))]  # in any order: the columns group them
    columns = VoxelColumns.of(ijk)
    assert np.all(np.diff(columns.col_start) >= 0) and columns.col_start[-1] == len(ijk)
    grouped = np.ascontiguousarray(((ijk + 0.5) * size)[columns.order])
    boxes = np.zeros((200, 7))
    boxes[:, :3] = rng.uniform([-1.5, -2.5, 0.3], [4.5, 2.5, 1.2], (200, 3))  # some off it
    boxes[:50, :2] = rng.normal([1.0, 0.5], 0.1, (50, 2))
    boxes[:, 3:6] = [0.4, 0.05, 0.4]
    # One column 1 km wide holding every voxel: the kernel reads them all, in order.
    everything = VoxelColumns.of(np.zeros_like(ijk)).grid(np.array([1e3, 1e3, 1.0]))
    out = []
    for grid in (everything, columns.grid(size)):
        b, yaw, el = boxes.copy(), np.empty(200), np.empty(200)
        _centre_on_voxels(b, grouped, 0.2, 0.035, 4, yaw, el, *grid)
        out.append((b, yaw, el))
    for full, by_columns in zip(out[0], out[1], strict=True):
        np.testing.assert_array_equal(full, by_columns)
    assert np.mean(np.hypot(*(out[1][0][:50, :2] - [1.0, 0.5]).T)) < 0.05  # moved onto it
    # One step by hand for the first box.
    d = grouped - boxes[0, :3]
    near = (d[:, 0] ** 2 + d[:, 1] ** 2 <= 0.04) & (np.abs(d[:, 2]) <= 0.2)
    b = boxes[:1].copy()
    _centre_on_voxels(b, grouped, 0.2, 0.035, 1, np.empty(1), np.empty(1), *columns.grid(size))
    np.testing.assert_allclose(b[0, :3], boxes[0, :3] + d[near].mean(axis=0), atol=1e-12)


def test_voxel_columns_keep_the_grid_order_and_group_any_other():
    from chair_perception.core.particle_filter import VoxelColumns

    ijk = np.array([[0, 0, 1], [0, 2, 0], [0, 2, 3], [1, 0, 0]], dtype=np.int32)
    columns = VoxelColumns.of(ijk)
    np.testing.assert_array_equal(columns.order, [0, 1, 2, 3])
    assert (columns.i0, columns.j0, columns.ni, columns.nj) == (0, 0, 2, 3)
    np.testing.assert_array_equal(columns.col_start, [0, 1, 1, 3, 4, 4, 4])
    shuffled = VoxelColumns.of(ijk[[3, 1, 0, 2]])
    np.testing.assert_array_equal(shuffled.order, [2, 1, 3, 0])
    assert VoxelColumns.of(np.zeros((0, 3), np.int32)).col_start.tolist() == [0, 0]


def test_centring_over_voxels_spread_too_far_for_an_index_reads_them_all():
    from chair_perception.core.particle_filter import VoxelColumns, _centre_on_voxels

    rng = np.random.default_rng(5)
    size = np.array([0.015, 0.015, 0.07])
    ijk = np.unique(np.floor(rng.normal([1.0, 0.5, 0.8], 0.08, (300, 3)) / size), axis=0)
    ijk = np.vstack([ijk, [[200_000, -200_000, 5]]]).astype(np.int32)  # an outlier 3 km off
    columns = VoxelColumns.of(ijk)
    assert columns.whole and columns.col_start.tolist() == [0, len(ijk)]
    near = VoxelColumns.of(ijk[:-1])
    assert not near.whole
    points = (ijk + 0.5) * size
    boxes = np.tile([1.0, 0.5, 0.8, 0.4, 0.05, 0.4, 0.0], (5, 1))
    boxes[:, :2] += rng.normal(0.0, 0.05, (5, 2))
    out = []
    for grid, pts in ((columns.grid(size), points[columns.order]),
                      (near.grid(size), points[:-1][near.order])):
        b = boxes.copy()
        _centre_on_voxels(b, np.ascontiguousarray(pts), 0.2, 0.035, 3, np.empty(5),
                          np.empty(5), *grid)
        out.append(b)
    np.testing.assert_array_equal(out[0], out[1])


@pytest.mark.parametrize("r", [2, 3, 4])
def test_matching_takes_the_permutation_of_least_cost(r):
    """match_to_reference against every permutation tried by hand (z counting a quarter)."""
    import itertools

    from chair_perception.core.particle_filter import match_to_reference

    rng = np.random.default_rng(r)
    boxes = rng.normal(size=(40, r, 7))
    ref = rng.normal(size=(r, 7))
    out = match_to_reference(boxes, ref)
    w = np.array([1.0, 1.0, 0.25])
    for n in range(len(boxes)):
        costs = {p: sum(float(((boxes[n, p[j], :3] - ref[j, :3]) ** 2 * w).sum())
                        for j in range(r)) for p in itertools.permutations(range(r))}
        best = min(costs, key=costs.get)
        np.testing.assert_array_equal(out[n], boxes[n, list(best)])


@pytest.mark.parametrize("part_type", ["leg", "seat", "back"])
def test_an_index_of_the_types_height_band_gives_every_box_of_the_type_the_same_features(
        part_type):
    """The filters index only the voxels their boxes can count (feature_band_m): for boxes
    inside the shipped type's bounds, the features of the whole frame, to the bit."""
    from chair_perception.core.classifier import PartClassifier
    from chair_perception.core.features import box_features
    from chair_perception.core.particle_filter import feature_band_m
    from chair_perception.tools.detect import load_pipeline_config

    config = load_pipeline_config([])
    cfg = next(c for c in config.part_filters if c.part_type == part_type)
    spec = PartClassifier.load(Path(config.config_dir) / cfg.model_path, part_type=part_type
                               ).feature_spec
    rng = np.random.default_rng(12)
    size = np.array([0.015, 0.015, 0.07])
    ijk = np.unique(rng.integers([-40, -40, 0], [40, 40, 30], (20000, 3)), axis=0)
    frame = VoxelFrame(1.0, size, ijk.astype(np.int32), np.full(len(ijk), 3, np.int32),
                       rng.dirichlet([1, 1, 1], len(ijk)).astype(np.float32))
    model = cfg.part_model()
    n = 2000
    boxes = np.zeros((n, 7))
    boxes[:, :2] = rng.uniform(-0.6, 0.6, (n, 2))
    boxes[:, 2] = rng.uniform(model.height_min_m, model.height_max_m, n)
    boxes[:4, 2] = [model.height_min_m, model.height_max_m] * 2  # the band's very ends
    boxes[:, 3:6] = rng.uniform(model.size_min_m, model.size_max_m, (n, 3))
    boxes[:2, 3:6] = model.size_max_m
    boxes[2:4, 3:6] = model.size_min_m
    boxes[:, 6] = rng.uniform(-np.pi / 2, np.pi / 2, n) if model.has_yaw else 0.0
    lo, hi = feature_band_m(cfg, spec, size)
    band = VoxelIndex.from_frame(frame, spec, (lo, hi))
    full = VoxelIndex.from_frame(frame, spec)
    assert len(band.k_sorted) < 0.8 * len(full.k_sorted)  # it leaves voxels out
    np.testing.assert_array_equal(box_features(band, boxes, spec),
                                  box_features(full, boxes, spec))
    # The boxes reach the band's ends: two layers less on either side change features.
    narrow = VoxelIndex.from_frame(frame, spec, (max(lo, 0.0) + 0.14, hi - 0.14))
    assert not np.array_equal(box_features(narrow, boxes, spec), box_features(full, boxes, spec))
