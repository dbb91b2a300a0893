"""Chair map: persistence out of view, decay in view, forgetting, association."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from chair_perception.core.chair_map import ChairMap, ChairMapConfig, in_field_of_view
from chair_perception.core.geometry import camera_mount_transform, make_transform, rpy_to_matrix
from chair_perception.core.verification import Chair, ChairPart
from chair_perception.errors import ConfigError

FOV = (math.radians(47.0), math.radians(40.0), 7.5)


def camera_at(x: float, y: float, yaw: float) -> np.ndarray:
    """Optical-frame pose in odom of the papers' mount on a robot at (x, y, yaw)."""
    t_odom_base = make_transform(rpy_to_matrix(0.0, 0.0, yaw), [x, y, 0.0])
    return t_odom_base @ camera_mount_transform((0.0, 0.0, 1.1), (0.0, 0.2618, 0.0))


def chair(x: float, y: float, yaw: float = 0.0, score: float = 4.0) -> Chair:
    return Chair(np.array([x, y, 0.45]), yaw, score, ())


LOOK = camera_at(0.0, 0.0, 0.0)        # looks along +x: (3, 0) is in view
AWAY = camera_at(0.0, 0.0, math.pi)    # looks along -x: (3, 0) is behind


def test_in_field_of_view_oracle() -> None:
    pts = np.array([[3.0, 0.0, 0.45], [-3.0, 0.0, 0.45], [3.0, 2.5, 0.45], [9.0, 0.0, 0.45],
                    [0.2, 0.0, 0.45]])
    got = in_field_of_view(pts, LOOK, FOV)
    assert got.tolist() == [True, False, False, False, False]


def test_persists_out_of_view_and_reports_after_min_hits() -> None:
    m = ChairMap(ChairMapConfig(min_hits=2))
    assert m.update([chair(3.0, 0.0)], 0.0, LOOK, FOV) == []  # one hit: not reported yet
    out = m.update([chair(3.02, 0.01)], 0.1, LOOK, FOV)
    assert len(out) == 1 and out[0].in_view and out[0].track_id == 1
    for k in range(100):  # the robot turned away: no evidence against the chair
        out = m.update([], 0.2 + 0.1 * k, AWAY, FOV)
    assert len(out) == 1 and not out[0].in_view
    np.testing.assert_allclose(out[0].position_m, [3.006, 0.003, 0.45], atol=1e-9)


def test_decays_in_view_and_is_forgotten() -> None:
    cfg = ChairMapConfig(min_hits=1, hit_gain=1.0, initial_score=1.0, miss_rate_per_s=1.0)
    m = ChairMap(cfg)
    for k in range(4):
        m.update([chair(3.0, 0.0)], 0.1 * k, LOOK, FOV)
    s0 = m.chairs()[0].score
    assert s0 == pytest.approx(4.0)
    m.update([], 0.4, LOOK, FOV)
    s1 = m.chairs()[0].score
    assert s1 == pytest.approx(s0 - 0.1)  # in view, not verified: loses 1/s × 0.1 s
    t = 0.4
    while m.chairs():
        t += 0.1
        m.update([], t, LOOK, FOV)
        assert t < 10
    assert t == pytest.approx(0.4 + 4.0 - 0.1 + 0.1, abs=0.11)  # forgotten near score 0
    # Without a camera pose nothing is in view, nothing decays.
    m2 = ChairMap(cfg)
    m2.update([chair(3.0, 0.0)], 0.0)
    for k in range(50):
        m2.update([], 0.1 * (k + 1))
    assert len(m2.chairs()) == 1 and not m2.chairs()[0].in_view


def test_association_and_yaw_smoothing() -> None:
    m = ChairMap(ChairMapConfig(min_hits=1, yaw_smoothing=0.5))
    m.update([chair(3.0, 0.0, yaw=math.pi - 0.1), chair(3.0, 1.0)], 0.0, LOOK, FOV)
    out = m.update([chair(3.1, 1.05), chair(2.9, -0.05, yaw=-math.pi + 0.1)], 0.1, LOOK, FOV)
    assert [c.track_id for c in out] == [1, 2]
    # Circular mean across ±pi: stays at pi, not 0.
    assert abs(math.remainder(out[0].yaw_rad - math.pi, 2 * math.pi)) < 1e-6
    # A chair far from every track starts a new one.
    out = m.update([chair(5.0, -1.0)], 0.2, LOOK, FOV)
    assert sorted(c.track_id for c in out) == [1, 2, 3]
    m.reset()
    assert m.chairs() == []
    out = m.update([chair(1.0, 1.0)], 0.0)
    assert out[0].track_id == 1


def test_close_tracks_merge() -> None:
    m = ChairMap(ChairMapConfig(min_hits=1, association_distance_m=0.1, merge_distance_m=0.25))
    m.update([chair(3.0, 0.0)], 0.0)
    m.update([chair(3.15, 0.0)], 0.1)  # outside the gate, but the same chair
    assert len(m.chairs()) == 1


def test_a_misplaced_first_verification_does_not_hold_the_chair_off_its_place() -> None:
    """One verification 0.37 m off (beyond the association gate, within the merge distance),
    then the chair verified at its place every frame: the merged track moves to the place
    (the stronger track alone would stay put and fold every later verification into it)."""
    m = ChairMap(ChairMapConfig(min_hits=2, association_distance_m=0.35,
                                merge_distance_m=0.4))
    m.update([chair(3.0, 0.0, yaw=0.0)], 0.0, LOOK, FOV)
    m.update([chair(3.0, 0.37, yaw=0.0)], 0.1, LOOK, FOV)
    first = m.chairs()
    assert len(first) == 1 and 0.1 < first[0].position_m[1] < 0.27  # the two, weighted
    for k in range(2, 12):
        out = m.update([chair(3.0, 0.0, yaw=0.0)], 0.1 * k, LOOK, FOV)
    assert len(out) == 1 and out[0].track_id == first[0].track_id
    assert abs(out[0].position_m[1]) < 0.03
    # The merged heading is the hits-weighted circular mean.
    m = ChairMap(ChairMapConfig(min_hits=1, association_distance_m=0.1, merge_distance_m=0.4))
    m.update([chair(3.0, 0.0, yaw=0.0)], 0.0)
    m.update([chair(3.0, 0.0, yaw=0.0)], 0.1)
    m.update([chair(3.0, 0.2, yaw=math.pi / 2)], 0.2)
    (merged,) = m.chairs()
    assert merged.position_m[1] == pytest.approx(0.2 / 3)
    assert merged.yaw_rad == pytest.approx(math.atan2(1 / 3, 2 / 3))


def test_config_checks() -> None:
    with pytest.raises(ConfigError):
        ChairMapConfig(forget_below=2.0, initial_score=1.0)
    with pytest.raises(ConfigError):
        ChairMapConfig(association_distance_m=-1.0)


def test_occluded_chair_keeps_its_evidence() -> None:
    """A chair in the field of view hidden behind a table top: its place has no voxels and
    the ray from the camera passes through the table, so it does not decay; once the place
    is seen empty (no occluder), it does."""
    from chair_perception.core.chair_map import hidden_from_camera

    cfg = ChairMapConfig(min_hits=1, miss_rate_per_s=1.0)
    m = ChairMap(cfg)
    m.update([chair(3.0, 0.0)], 0.0, LOOK, FOV)
    m.update([chair(3.0, 0.0)], 0.1, LOOK, FOV)
    s0 = m.chairs()[0].score
    # A table top 0.74 m high between camera and chair (voxel centres every 2 cm).
    gx, gy = np.meshgrid(np.arange(1.6, 2.4, 0.02), np.arange(-0.4, 0.4, 0.02))
    table = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 0.74)], axis=1)
    cam = LOOK[:3, 3]
    assert hidden_from_camera(np.array([[3.0, 0.0, 0.45]]), cam, table).tolist() == [True]
    # The same table with the chair's own voxels visible: not hidden.
    seen = np.concatenate([table, [[3.0, 0.1, 0.45], [3.1, 0.0, 0.5], [2.9, 0.0, 0.45]]])
    assert hidden_from_camera(np.array([[3.0, 0.0, 0.45]]), cam, seen).tolist() == [False]
    for k in range(10):
        m.update([], 0.2 + 0.1 * k, LOOK, FOV, table)
    assert m.chairs()[0].score == pytest.approx(s0)
    assert m.chairs()[0].in_view
    # Nothing in front and nothing at its place: the chair is gone, evidence decays.
    m.update([], 1.2, LOOK, FOV, np.zeros((0, 3)))
    assert m.chairs()[0].score == pytest.approx(s0 - 0.1)
    m.update([], 1.3, LOOK, FOV, table[:0])
    assert m.chairs()[0].score == pytest.approx(s0 - 0.2)


def test_strong_verification_is_reported_at_once() -> None:
    m = ChairMap(ChairMapConfig(min_hits=2, confirm_vote_score=5.0))
    assert m.update([chair(3.0, 0.0, score=4.0)], 0.0, LOOK, FOV) == []
    out = m.update([chair(5.0, 1.0, score=6.0)], 0.1, LOOK, FOV)
    assert [c.track_id for c in out] == [2]
    m2 = ChairMap(ChairMapConfig(min_hits=2, confirm_vote_score=0.0))
    assert m2.update([chair(5.0, 1.0, score=60.0)], 0.0, LOOK, FOV) == []


def test_far_verifications_count_less_towards_min_hits() -> None:
    """With confirm_range_m 4, a verification 6 m away counts (4/6)^2 = 0.44 of a hit: a
    chair seen twice there is not reported yet, a fifth verification reports it; within
    4 m two verifications report it, as without the option."""
    cfg = ChairMapConfig(min_hits=2, confirm_vote_score=0.0, confirm_range_m=4.0)
    far = ChairMap(cfg)
    for k in range(4):
        assert far.update([chair(6.0, 0.0)], 0.1 * k, LOOK, FOV) == []
    assert [c.track_id for c in far.update([chair(6.0, 0.0)], 0.4, LOOK, FOV)] == [1]
    near = ChairMap(cfg)
    assert near.update([chair(3.0, 0.0)], 0.0, LOOK, FOV) == []
    assert len(near.update([chair(3.0, 0.0)], 0.1, LOOK, FOV)) == 1
    # Without a camera pose the range is unknown: every verification counts one.
    blind = ChairMap(cfg)
    blind.update([chair(6.0, 0.0)], 0.0)
    assert len(blind.update([chair(6.0, 0.0)], 0.1)) == 1
    off = ChairMap(replace(cfg, confirm_range_m=0.0))
    off.update([chair(6.0, 0.0)], 0.0, LOOK, FOV)
    assert len(off.update([chair(6.0, 0.0)], 0.1, LOOK, FOV)) == 1


def test_a_wall_of_tall_voxels_has_no_gaps_for_the_occlusion_ray() -> None:
    """Voxels 7 cm tall binned by their centres on 5 cm cells leave every third row of cells
    empty; a ray through such a row passes the wall unless each voxel fills its height."""
    from chair_perception.core.chair_map import hidden_from_camera

    gy, gz = np.meshgrid(np.arange(-0.5, 0.5, 0.015), 0.035 + 0.07 * np.arange(14))
    wall = np.stack([np.full(gy.size, 2.0), gy.ravel(), gz.ravel()], axis=1)
    cam, seat = np.array([0.0, 0.0, 0.275]), np.array([[3.0, 0.0, 0.275]])
    assert hidden_from_camera(seat, cam, wall, min_cells=1).tolist() == [False]
    assert hidden_from_camera(seat, cam, wall, min_cells=1, voxel_height_m=0.07).tolist() == [
        True]
    with pytest.raises(ConfigError):
        ChairMapConfig(occlusion_voxel_height_m=-0.1)


def _with_back(x: float, y: float, back_x: float, yaw: float) -> Chair:
    back = ChairPart("back", np.array([back_x, 0.0, 0.65]), np.array([0.4, 0.03, 0.4]),
                     math.pi / 2, 0.9)
    leg = ChairPart("leg", np.array([x, y + 0.2, 0.2]), np.array([0.03, 0.03, 0.4]), 0.0, 0.9)
    return Chair(np.array([x, y, 0.45]), yaw, 4.0, (back, leg))


def test_one_back_is_one_chair_the_one_verified_more_often() -> None:
    """rival_part_types: a chair facing +x, its back at x = 3.2, verified every frame; the
    same back taken for a chair facing -x (seat at 3.45, beyond the merge distance) now and
    then. Only the first is reported; with the option off, both. The rival verified more
    often later is reported in its place; two chairs with backs apart are both reported."""
    def run(cfg: ChairMapConfig, frames: int, rival_every: int) -> list[list[Chair]]:
        m, out = ChairMap(cfg), []
        for k in range(frames):
            seen = [_with_back(3.0, 0.0, 3.2, 0.0)] if k < 6 else []
            if k % rival_every == 0:
                seen.append(_with_back(3.45, 0.0, 3.22, math.pi))
            out.append(m.update(seen, 0.1 * k))
        return out

    on = ChairMapConfig(merge_distance_m=0.4, rival_part_types=("back",))
    off = ChairMapConfig(merge_distance_m=0.4)
    assert on.rival_part_types == ("back",) and off.rival_part_types == ()
    last = run(on, 6, 2)[-1]
    assert [round(float(c.position_m[0]), 2) for c in last] == [3.0]
    assert len(run(off, 6, 2)[-1]) == 2
    # The chair is verified in frames 0-5 only, its rival in every frame: from frame 6 the
    # rival has more hits (7 against 6) and is the one reported.
    late = run(on, 14, 1)
    assert [round(float(c.position_m[0]), 2) for c in late[5]] == [3.0]
    assert [round(float(c.position_m[0]), 2) for c in late[-1]] == [3.45]
    # Side by side (backs 0.5 m apart): two chairs.
    m = ChairMap(on)
    pair = [_with_back(3.0, 0.0, 3.2, 0.0), _shifted(_with_back(3.0, 0.0, 3.2, 0.0), 0.5)]
    for k in range(3):
        out = m.update(pair, 0.1 * k)
    assert len(out) == 2


def _shifted(c: Chair, dy: float) -> Chair:
    """``c`` moved by ``dy`` along y, parts and all."""
    move = np.array([0.0, dy, 0.0])
    parts = tuple(ChairPart(p.part_type, p.center_m + move, p.size_m, p.yaw_rad, p.probability)
                  for p in c.parts)
    return Chair(c.position_m + move, c.yaw_rad, c.score, parts)


def test_rivals_verified_in_turn_do_not_swap_every_frame() -> None:
    """One back taken for a chair facing +x in one frame and -x in the next: their hits lead
    by one in turn and tie. The chair reported first stays the one reported (a rival must be
    verified more often to take its place), frame after frame."""
    m = ChairMap(ChairMapConfig(merge_distance_m=0.4, rival_part_types=("back",)))
    shown = []
    for k in range(20):
        seen = [_with_back(3.0, 0.0, 3.2, 0.0) if k % 2 == 0
                else _with_back(3.45, 0.0, 3.22, math.pi)]
        shown.append([c.track_id for c in m.update(seen, 0.1 * k, LOOK, FOV)])
    assert all(ids == [1] for ids in shown[2:]), shown


def test_one_chair_in_front_of_another_is_one_chair_seen_twice() -> None:
    """rival_front_distance_m: a chair facing +y at (3, 0), verified every frame, and a
    "chair" 0.43 m in front of it (its front legs and arm seen again), verified every
    second frame: only the first is reported; with the option off, both. Two chairs side by
    side 0.43 m apart (along x, both facing +y) are both reported with it on."""
    def run(cfg: ChairMapConfig, second: Chair) -> list[Chair]:
        m, out = ChairMap(cfg), []
        for k in range(8):
            seen = [chair(3.0, 0.0, math.pi / 2)] + ([second] if k % 2 == 0 else [])
            out = m.update(seen, 0.1 * k)
        return out

    on = ChairMapConfig(merge_distance_m=0.4, rival_front_distance_m=0.48)
    off = ChairMapConfig(merge_distance_m=0.4)
    ahead = chair(3.02, 0.43, math.pi / 2 - 0.5)  # in front, turned 30 degrees
    beside = chair(3.43, 0.0, math.pi / 2)
    assert [(round(float(c.position_m[0]), 2), round(float(c.position_m[1]), 2))
            for c in run(on, ahead)] == [(3.0, 0.0)]
    assert len(run(off, ahead)) == 2
    assert len(run(on, beside)) == 2
    # Beyond the distance, one in front of the other: two chairs.
    assert len(run(on, chair(3.0, 0.5, math.pi / 2))) == 2


def test_an_outranked_chair_stays_hidden_until_verified_again() -> None:
    """rival_hidden_until_verified: a double 0.45 m in front of a chair, verified twice while
    the chair is verified every frame, is outranked. Then the chair's place drifts 8 cm away
    (its seat centre 0.53 m from the double, no longer rivals): without the option the
    double comes back although it was not seen again; with it, it stays hidden until it is
    verified again."""
    def run(cfg: ChairMapConfig, again: bool) -> list[list[Chair]]:
        m, outs = ChairMap(cfg), []
        for k in range(12):
            x = 3.0 if k < 6 else 2.92
            seen = [chair(x, 0.0, 0.0)]
            if k in (2, 3) or (again and k == 10):
                seen.append(chair(3.45, 0.0, math.pi))
            outs.append(m.update(seen, 0.1 * k))
        return outs

    base = dict(merge_distance_m=0.4, rival_front_distance_m=0.48, position_smoothing=1.0)
    plain = ChairMapConfig(**base)
    held = ChairMapConfig(**base, rival_hidden_until_verified=True)
    for cfg in (plain, held):
        assert all(len(out) == 1 for out in run(cfg, again=False)[1:6])  # outranked
    assert len(run(plain, again=False)[-1]) == 2  # back, never seen again
    assert len(run(held, again=False)[-1]) == 1
    outs = run(held, again=True)
    assert len(outs[9]) == 1 and len(outs[10]) == 2  # verified again: reported


def test_a_verification_facing_the_other_way_does_not_drag_a_track() -> None:
    """association_max_turn_rad: a chair facing +x verified ten times, then three
    verifications 0.3 m off facing -x (its seat and legs with a table's edge taken for a
    back on the other side). Associated, they drag the track 0.2 m and turn it round; with
    the limit they are another hypothesis, folded in by merging with the weight of their few
    verifications: the track moves a third as far (7 cm), still facing +x."""
    def run(cfg: ChairMapConfig) -> Chair:
        m = ChairMap(cfg)
        for k in range(10):
            m.update([chair(3.0, 0.0, 0.0)], 0.1 * k)
        for k in range(10, 13):
            out = m.update([chair(3.0, 0.3, math.pi)], 0.1 * k)
        (c,) = out
        return c

    plain = run(ChairMapConfig(merge_distance_m=0.4))
    held = run(ChairMapConfig(merge_distance_m=0.4, association_max_turn_rad=math.pi / 2))
    assert float(plain.position_m[1]) > 0.15
    assert float(held.position_m[1]) < 0.08
    assert abs(math.remainder(held.yaw_rad, 2 * math.pi)) < 0.1
