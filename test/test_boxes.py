"""Oriented boxes: corners, containment, SAT overlap and IoU against dense point sampling."""

import numpy as np
import pytest

from chair_perception.core import boxes as bx


def _random_boxes(rng, n, yaw=True):
    c = rng.uniform(-0.5, 0.5, (n, 3))
    s = rng.uniform(0.05, 0.6, (n, 3))
    y = rng.uniform(-np.pi, np.pi, n) if yaw else np.zeros(n)
    return bx.make_boxes(c, s, y)


def _samples(box, n, rng):
    """Uniform points inside one box (oracle: local coordinates then rotate)."""
    local = rng.uniform(-0.5, 0.5, (n, 3)) * box[3:6]
    c, s = np.cos(box[6]), np.sin(box[6])
    x = box[0] + c * local[:, 0] - s * local[:, 1]
    y = box[1] + s * local[:, 0] + c * local[:, 1]
    return np.stack([x, y, box[2] + local[:, 2]], axis=1)


def test_corners_and_containment():
    rng = np.random.default_rng(0)
    for box in _random_boxes(rng, 20):
        corners = bx.box_corners(box)
        assert corners.shape == (8, 3)
        # Centre of the corners is the box centre; edge lengths are the extents.
        np.testing.assert_allclose(corners.mean(axis=0), box[:3], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(corners[0] - corners[1]), box[3], rtol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(corners[1] - corners[2]), box[4], rtol=1e-12)
        np.testing.assert_allclose(corners[4, 2] - corners[0, 2], box[5], rtol=1e-12)
        inside = _samples(box, 200, rng)
        assert bx.points_in_box(inside, box).all()
        grown = box.copy()
        grown[3:6] *= 2.2
        outside = _samples(grown, 2000, rng)
        local = bx.to_box_frame(outside, box)
        truth = np.all(np.abs(local) < 0.5 * box[3:6], axis=1)
        np.testing.assert_array_equal(bx.points_in_box(outside, box), truth)


def test_sat_matches_dense_sampling():
    rng = np.random.default_rng(1)
    a = _random_boxes(rng, 300)
    b = _random_boxes(rng, 300)
    got = bx.boxes_intersect(a, b)
    vol = bx.intersection_volume(a, b)
    for k in range(300):
        pts = _samples(a[k], 4000, rng)
        frac = bx.points_in_box(pts, b[k]).mean()
        if frac > 0.003:
            assert got[k], k
        if not got[k]:
            assert frac == 0.0
        np.testing.assert_allclose(vol[k] / bx.box_volume(a[k]), frac, atol=0.03)
    assert 30 < got.sum() < 290  # both outcomes are exercised


def test_one_against_many_and_pairwise():
    rng = np.random.default_rng(2)
    many = _random_boxes(rng, 50)
    one = many[0]
    v = bx.boxes_intersect(one[None], many)
    loop = np.array([bx.boxes_intersect(one, m) for m in many])
    np.testing.assert_array_equal(v, loop)
    sets = _random_boxes(rng, 4 * 5).reshape(4, 5, 7)
    valid = np.ones((4, 5), dtype=bool)
    valid[1, 3:] = False
    pw = bx.pairwise_intersections(sets, valid)
    assert pw.shape == (4, 5, 5)
    assert not pw[:, np.arange(5), np.arange(5)].any()
    np.testing.assert_array_equal(pw, np.swapaxes(pw, 1, 2))
    for n in range(4):
        for i in range(5):
            for j in range(5):
                exp = i != j and valid[n, i] and valid[n, j] and bx.boxes_intersect(
                    sets[n, i], sets[n, j])
                assert pw[n, i, j] == exp


def test_touching_and_rotated_cases():
    a = np.array([0, 0, 0, 1, 1, 1, 0.0])
    b = np.array([1.0, 0, 0, 1, 1, 1, 0.0])  # shares a face
    assert not bx.boxes_intersect(a, b)
    b[0] = 0.999
    assert bx.boxes_intersect(a, b)
    # A square turned by 45° reaches sqrt(2)/2 along x.
    c = np.array([1.2, 0, 0, 1, 1, 1, np.pi / 4])
    assert bx.boxes_intersect(a, c)
    c[0] = 0.5 + np.sqrt(0.5) + 1e-6
    assert not bx.boxes_intersect(a, c)
    # Same xy, z apart.
    d = np.array([0, 0, 1.01, 1, 1, 1, 0.3])
    assert not bx.boxes_intersect(a, d)


def test_iou():
    a = np.array([0, 0, 0, 1, 1, 1, 0.0])
    np.testing.assert_allclose(bx.box_iou(a, a), 1.0)
    b = np.array([0.5, 0, 0, 1, 1, 1, 0.0])
    np.testing.assert_allclose(bx.box_iou(a, b), 0.5 / 1.5)
    r = np.array([0, 0, 0, 1, 1, 1, np.pi / 2])
    np.testing.assert_allclose(bx.box_iou(a, r), 1.0)
    np.testing.assert_allclose(bx.overlap_fraction(a, b), 0.5)


def test_bad_shape():
    with pytest.raises(ValueError):
        bx.boxes_intersect(np.zeros(6), np.zeros(7))


def test_too_close_matches_brute_force_and_kernels():
    from chair_perception.core.boxes import boxes_too_close, pair_conflict

    rng = np.random.default_rng(12)
    n = 400
    a = np.concatenate([rng.uniform(-0.3, 0.3, (n, 3)), rng.uniform(0.02, 0.3, (n, 3)),
                        rng.uniform(-np.pi, np.pi, (n, 1))], axis=1)
    b = np.concatenate([rng.uniform(-0.3, 0.3, (n, 3)), rng.uniform(0.02, 0.3, (n, 3)),
                        rng.uniform(-np.pi, np.pi, (n, 1))], axis=1)
    sep, sep_z = 0.15, 0.2
    got = boxes_too_close(a, b, sep, sep_z)
    d_xy = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
    oracle = bx.boxes_intersect(a, b) | ((d_xy < sep) & (np.abs(a[:, 2] - b[:, 2]) < sep_z))
    np.testing.assert_array_equal(got, oracle)
    np.testing.assert_array_equal(boxes_too_close(a, b), bx.boxes_intersect(a, b))
    # The scalar kernel the particle filter uses agrees with the numpy form.
    scalar = [pair_conflict(a[i], b[i], sep, sep_z) for i in range(n)]
    np.testing.assert_array_equal(scalar, got)
