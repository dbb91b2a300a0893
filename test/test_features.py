"""Box features against a brute-force computation over every cell of the box."""

import dataclasses

import numpy as np
import pytest

from chair_perception.core import boxes as bx
from chair_perception.core.features import (
    FeatureSpec,
    VoxelIndex,
    box_features,
    feature_names,
    frame_box_features,
    n_features,
)
from chair_perception.core.voxels import VoxelFrame

SIZE = np.array([0.015, 0.015, 0.07])


def _random_frame(rng, n=3000):
    ijk = np.unique(rng.integers(-30, 30, (n, 3)) * np.array([1, 1, 1]) // [1, 1, 3], axis=0)
    ijk[:, 2] = np.abs(ijk[:, 2])
    ijk = np.unique(ijk, axis=0).astype(np.int32)
    sf = rng.dirichlet([1, 1, 1], len(ijk)).astype(np.float32)
    return VoxelFrame(1.0, SIZE, ijk, np.full(len(ijk), 3, np.int32), sf)


def _brute(frame, box, spec):
    """Oracle: enumerate every cell of a large grid, test centres with points_in_box."""
    nb = spec.n_bins
    r = np.hypot(box[3], box[4]) / 2 + spec.shell_margin_m + 0.05
    lo = np.floor((box[:3] - np.array([r, r, box[5] / 2 + spec.shell_height_m + 0.2])) / SIZE)
    hi = np.ceil((box[:3] + np.array([r, r, box[5] / 2 + spec.shell_height_m + 0.2])) / SIZE)
    ii, jj, kk = np.meshgrid(*(np.arange(a, b + 1) for a, b in zip(lo, hi, strict=True)),
                             indexing="ij")
    cells = np.stack([ii.ravel(), jj.ravel(), kk.ravel()], axis=1).astype(int)
    centres = (cells + 0.5) * SIZE
    occupied = {tuple(v): n for n, v in enumerate(frame.ijk.tolist())}

    def occ_of(mask):
        idx = [occupied.get(tuple(c)) for c in cells[mask].tolist()]
        return [i for i in idx if i is not None], int(mask.sum())

    inside = bx.points_in_box(centres, box)
    kz = cells[:, 2]
    zc = (kz + 0.5) * SIZE[2]
    zin_box = (zc >= box[2] - box[5] / 2) & (zc < box[2] + box[5] / 2)
    if not zin_box.any():
        # Thin box: the layer of its centre.
        foot = box.copy()
        foot[5] = 1e3
        inside = bx.points_in_box(centres, foot) & (kz == np.floor(box[2] / SIZE[2]))
    ids, ncell = occ_of(inside)
    out = np.zeros(3 * nb + 18)
    if ncell:
        sf = frame.shape_factors[ids].astype(np.float64)
        b = np.clip((sf * nb).astype(int), 0, nb - 1)
        for f in range(3):
            out[f * nb:(f + 1) * nb] = np.bincount(b[:, f], minlength=nb) / ncell
        g = 3 * nb
        out[g] = len(ids) / ncell
        cols_all = {tuple(c) for c in cells[inside][:, :2].tolist()}
        cols_hit = {tuple(frame.ijk[i, :2]) for i in ids}
        out[g + 1] = len(cols_hit) / len(cols_all)
        if ids:
            loc = bx.to_box_frame(frame.centers_m[ids], box)
            h = 0.5 * box[3:6]
            maj, mnr = (0, 1) if h[0] >= h[1] else (1, 0)
            m = loc.mean(axis=0)
            sd = loc.std(axis=0)
            out[g + 2] = abs(m[maj]) / h[maj]
            out[g + 3] = abs(m[mnr]) / h[mnr]
            out[g + 4] = m[2] / h[2]
            out[g + 5] = sd[maj] / h[maj]
            out[g + 6] = sd[mnr] / h[mnr]
            out[g + 7] = sd[2] / h[2]
            out[g + 16] = np.mean((b[:, 0] + 0.5) / nb)
            out[g + 17] = np.mean((b[:, 1] + 0.5) / nb)
            if len(ids) > 1:
                ev = np.linalg.eigvalsh(np.cov(loc[:, :2].T, bias=True))
                if ev[1] > 1e-12:
                    out[g + 8] = 1 - max(ev[0], 0) / ev[1]
    g = 3 * nb
    out[g + 9] = max(box[3], box[4])
    out[g + 10] = min(box[3], box[4])
    out[g + 11] = box[5]
    out[g + 12] = box[2]
    m = spec.shell_margin_m
    grown = box.copy()
    grown[3:5] += 2 * m
    grown[5] = 1e3  # z handled by zin below
    side = bx.points_in_box(centres, grown) & ~inside
    # The side ring spans the box's z cells only.
    local = bx.to_box_frame(centres, box)
    zin = (local[:, 2] >= -0.5 * box[5]) & (local[:, 2] < 0.5 * box[5])
    if not zin.any():
        zin = kz == np.floor(box[2] / SIZE[2])
    side &= zin
    ids_s, n_s = occ_of(side)
    if n_s:
        out[g + 13] = len(ids_s) / n_s
    foot = box.copy()
    foot[5] = 1e3
    infoot = bx.points_in_box(centres, foot)
    top = box[2] + 0.5 * box[5]
    bot = box[2] - 0.5 * box[5]
    z = centres[:, 2]
    kin = np.unique(kz[inside]) if inside.any() else np.zeros(0)
    above = infoot & (z >= top) & (z < top + spec.shell_height_m) & ~np.isin(kz, kin)
    below = infoot & (z >= bot - spec.shell_height_m) & (z < bot) & ~np.isin(kz, kin)
    ids_a, n_a = occ_of(above)
    ids_b, n_b = occ_of(below)
    if n_a:
        out[g + 14] = len(ids_a) / n_a
    if n_b:
        out[g + 15] = len(ids_b) / n_b
    return out


def test_layout_names_fixed():
    names = feature_names(FeatureSpec(n_bins=5))
    assert len(names) == n_features() == 33
    assert names[:6] == ("hist_linear_0", "hist_linear_1", "hist_linear_2", "hist_linear_3",
                         "hist_linear_4", "hist_planar_0")
    assert names[15:19] == ("occupancy", "column_occupancy", "centroid_major_abs",
                            "centroid_minor_abs")
    assert names[-3:] == ("shell_below_occupancy", "mean_linear_occupied", "mean_planar_occupied")
    assert len(set(names)) == len(names)
    assert len(feature_names(FeatureSpec(n_bins=3))) == 9 + 18


#: Turns where a row's span of columns is worked out on an edge case (axes swapped, a turn
#: of a hair either way, half a turn).
SPECIAL_YAWS = (np.pi / 2, -np.pi / 2, np.pi, 1e-13, -1e-13, np.pi / 4, -3 * np.pi / 4, 0.3)


@pytest.mark.parametrize("yaw", ["none", "random", "special"])
def test_features_match_brute_force(yaw):
    rng = np.random.default_rng({"none": 3, "random": 4, "special": 5}[yaw])
    frame = _random_frame(rng)
    spec = FeatureSpec()
    n = 40
    centres = rng.uniform(-0.4, 0.4, (n, 3))
    centres[:, 2] = rng.uniform(0.2, 1.2, n)
    sizes = rng.uniform([0.02, 0.02, 0.1], [0.5, 0.5, 0.6], (n, 3))
    sizes[::4, 2] = rng.uniform(0.01, 0.06, len(sizes[::4]))  # thinner than a voxel layer
    yaws = {"none": np.zeros(n), "random": rng.uniform(-np.pi, np.pi, n),
            "special": np.resize(SPECIAL_YAWS, n)}[yaw]
    boxes = bx.make_boxes(centres, sizes, yaws)
    got = frame_box_features(frame, boxes, spec)
    assert got.shape == (n, len(feature_names(spec)))
    for k in range(n):
        np.testing.assert_allclose(got[k], _brute(frame, boxes[k], spec), atol=1e-6,
                                   err_msg=f"box {k}")


def test_empty_cells_count_in_normalisation():
    # One fully linear voxel column of 4 cells in a box of 2×2 columns × 4 cells = 16 cells.
    ijk = np.array([[0, 0, k] for k in range(4)], np.int32)
    sf = np.tile(np.array([[1.0, 0.0, 0.0]], np.float32), (4, 1))
    frame = VoxelFrame(0.0, SIZE, ijk, np.full(4, 5, np.int32), sf)
    box = np.array([[0.015, 0.015, 0.14, 0.03, 0.03, 0.28, 0.0]])
    f = frame_box_features(frame, box)[0]
    names = feature_names()
    d = dict(zip(names, f, strict=True))
    assert d["hist_linear_4"] == pytest.approx(4 / 16)
    assert d["hist_planar_0"] == pytest.approx(4 / 16)
    assert d["occupancy"] == pytest.approx(0.25)
    assert d["column_occupancy"] == pytest.approx(0.25)
    assert sum(f[:5]) == pytest.approx(d["occupancy"])


def test_empty_frame_and_outside():
    frame = VoxelFrame.empty(0.0, SIZE)
    index = VoxelIndex.from_frame(frame)
    f = box_features(index, np.array([[0, 0, 0.3, 0.05, 0.05, 0.3, 0.0]]))
    assert np.all(f[0, :15] == 0) and f[0, 15] == 0
    with pytest.raises(ValueError):
        box_features(index, np.array([[0, 0, 0.3, 0.0, 0.05, 0.3, 0.0]]))


def test_sampled_footprint_approaches_exact_features():
    # A fine sampling grid reads the same shares as the exact column walk.
    rng = np.random.default_rng(5)
    frame = _random_frame(rng, 6000)
    boxes = np.array([[0.0, 0.0, 0.9, 0.45, 0.40, 0.14, 0.3],
                      [0.1, -0.05, 0.6, 0.50, 0.30, 0.21, -1.1]])
    exact = frame_box_features(frame, boxes, FeatureSpec())
    fine = frame_box_features(frame, boxes, FeatureSpec(sample_step_m=0.005))
    coarse = frame_box_features(frame, boxes, FeatureSpec(sample_step_m=0.03))
    names = feature_names()
    for name in ("occupancy", "column_occupancy", "shell_side_occupancy", "hist_planar_2",
                 "mean_planar_occupied", "size_major_m", "center_height_m"):
        j = names.index(name)
        np.testing.assert_allclose(fine[:, j], exact[:, j], atol=0.03, err_msg=name)
        np.testing.assert_allclose(coarse[:, j], exact[:, j], atol=0.08, err_msg=name)


def _indexed_frame(seed, step):
    """(rng, frame, spec, index) of a random frame of 6000 voxels for a sampling step."""
    rng = np.random.default_rng(seed)
    frame = _random_frame(rng, 6000)
    spec = FeatureSpec(sample_step_m=step)
    return rng, frame, spec, VoxelIndex.from_frame(frame, spec)


def _random_boxes(rng, n):
    """n boxes (n, 7) over the random frames, turned any way."""
    return np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(0.1, 1.2, n),
                            rng.uniform(0.03, 0.5, (n, 3)), rng.uniform(-1.5, 1.5, n)])


@pytest.mark.parametrize("step", [0.0, 0.03])
def test_threads_give_the_serial_features(step):
    # Every row depends on its own box: chunks on numba threads change nothing, also with
    # fewer boxes than a thread's minimum and with more threads than chunks.
    rng, _, spec, index = _indexed_frame(11, step)
    n = 301
    boxes = _random_boxes(rng, n)
    serial = box_features(index, boxes, spec)
    for threads in (2, 3, 64):
        np.testing.assert_array_equal(box_features(index, boxes, spec, threads=threads),
                                      serial)
    np.testing.assert_array_equal(box_features(index, boxes[:5], spec, threads=2),
                                  serial[:5])
    assert box_features(index, boxes[:0], spec, threads=2).shape == (0, n_features(spec))


@pytest.mark.parametrize("step", [0.0, 0.03])
def test_a_walk_stopped_over_the_box_gives_the_bits_of_a_whole_walk(step):
    # Voxels in grid order: each column's walk ends above the last layer a box counts, with
    # the features of walking every voxel; in any other order the index says so and the
    # walk reads them all.
    rng, frame, spec, index = _indexed_frame(12, step)
    assert index.k_ascending
    boxes = _random_boxes(rng, 200)
    stopped = box_features(index, boxes, spec)
    whole = box_features(dataclasses.replace(index, k_ascending=False), boxes, spec)
    np.testing.assert_array_equal(stopped, whole)
    order = rng.permutation(len(frame))
    shuffled = VoxelFrame(1.0, SIZE, frame.ijk[order], frame.counts[order],
                          frame.shape_factors[order])
    shuffled_index = VoxelIndex.from_frame(shuffled, spec)
    assert not shuffled_index.k_ascending
    np.testing.assert_allclose(box_features(shuffled_index, boxes, spec), stopped, atol=1e-12)


@pytest.mark.parametrize("step", [0.0, 0.03])
def test_a_ring_counted_from_layer_words_gives_the_bits_of_its_walk(step):
    # Within 64 layers the index holds a word a column and the ring is counted from it;
    # without the words (a frame over 64 layers high) the walk gives the same features.
    rng, frame, spec, index = _indexed_frame(13, step)
    assert index.layer_masks.shape == (index.ni * index.nj,)
    boxes = _random_boxes(rng, 200)
    boxes[::3, 6] = 0.0
    words = box_features(index, boxes, spec)
    walked = box_features(dataclasses.replace(index, layer_masks=np.zeros(0, np.uint64)),
                          boxes, spec)
    np.testing.assert_array_equal(words, walked)
    tall = VoxelFrame(1.0, SIZE, np.vstack([frame.ijk, [[0, 0, 70]]]).astype(np.int32),
                      np.append(frame.counts, 3), np.vstack([frame.shape_factors,
                                                             [[0.2, 0.5, 0.3]]]))
    tall_index = VoxelIndex.from_frame(tall, spec)
    assert tall_index.layer_masks.size == 0
    np.testing.assert_array_equal(box_features(tall_index, boxes, spec), words)


def test_layer_words_hold_the_layers_of_each_column():
    ijk = np.array([[0, 0, 2], [0, 0, 5], [0, 1, 65], [1, 0, 3]], np.int32)
    sf = np.full((4, 3), 1 / 3, np.float32)
    index = VoxelIndex.from_frame(VoxelFrame(0.0, SIZE, ijk, np.ones(4, np.int32), sf))
    assert index.k_base == 2
    np.testing.assert_array_equal(index.layer_masks,
                                  np.array([0b1001, 1 << 63, 0b10, 0], np.uint64))
