"""Structure verification on synthetic part estimates: chairs found, tables and stools not."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from chair_perception.core.parts import PartEstimates
from chair_perception.core.shape_model import PartModel, ShapeModel
from chair_perception.core.verification import (
    Chair,
    LineOfSight,
    StructureVerifier,
    VerifierConfig,
    above_back_share,
    back_normal,
    back_rise,
    back_seen_layers,
    find_voxel_back,
    load_shape_model,
    mirrored_support,
    seat_clearance_share,
    seat_support_share,
)
from chair_perception.errors import ConfigError, ModelError
from chair_perception.tools.detect import load_pipeline_config

SEAT_H = 0.45


def model() -> ShapeModel:
    """A shape model like the one learned from four-legged chairs with a back."""
    return ShapeModel(parts={
        "leg": PartModel("leg", 0.27, 0.03, -0.23, 0.03, (0.03, 0.03, 0.44),
                         count_max=4, direction_harmonic=4, direction_mean_rad=math.pi,
                         direction_resultant=0.95),
        "seat": PartModel("seat", 0.0, 0.01, 0.0, 0.01, (0.44, 0.42, 0.04)),
        "back": PartModel("back", 0.21, 0.03, 0.33, 0.04, (0.40, 0.03, 0.40),
                          direction_harmonic=1, direction_mean_rad=math.pi,
                          direction_resultant=0.99),
    })


def estimates(part_type: str, centers, sizes, yaws=None, std=0.02, prob=0.9) -> PartEstimates:
    c = np.asarray(centers, dtype=float).reshape(-1, 3)
    k = len(c)
    return PartEstimates(
        part_type=part_type,
        stamp_s=1.0,
        centers_m=c,
        sizes_m=np.broadcast_to(np.asarray(sizes, float), (k, 3)).copy(),
        yaws_rad=np.zeros(k) if yaws is None else np.asarray(yaws, float).reshape(k),
        probabilities=np.full(k, prob),
        position_std_m=np.full((k, 3), std),
        count_probabilities=np.eye(6)[min(k, 5)],
    )


def chair_parts(x: float, y: float, yaw: float, *, back: bool = True, half: float = 0.19,
                seat_h: float = SEAT_H, back_depth: float = 0.21,
                rng: np.random.Generator | None = None,
                noise: float = 0.0) -> dict[str, list[np.ndarray]]:
    """Centres of a chair's parts in odom (sitter faces ``yaw``; the back ``back_depth``
    behind the seat centre)."""
    r = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    c = np.array([x, y])

    def at(lx: float, ly: float, z: float) -> np.ndarray:
        p = np.array([*(c + r @ np.array([lx, ly])), z])
        if rng is not None:
            p = p + rng.normal(0.0, noise, 3)
        return p

    out = {
        "leg": [at(sx * half, sy * half, seat_h / 2) for sx in (-1, 1) for sy in (-1, 1)],
        "seat": [at(0, 0, seat_h)],
        "back": [at(-back_depth, 0, seat_h + 0.33)] if back else [],
        "heading": [np.float64(yaw)],
    }
    return out


def as_estimates(groups: list[dict[str, list[np.ndarray]]], yaw: float | None = None):
    """Part estimates of ``groups``; box yaws follow each chair's heading (``yaw`` overrides):
    seats square to it, the back's own x (the plate's long side) across it."""
    merged: dict[str, list[np.ndarray]] = {"leg": [], "seat": [], "back": []}
    yaws: dict[str, list[float]] = {"leg": [], "seat": [], "back": []}
    turn = {"leg": 0.0, "seat": 0.0, "back": 0.5 * math.pi}
    for g in groups:
        heading = float(g.get("heading", [0.0])[0]) if yaw is None else yaw
        for k, v in g.items():
            if k in merged:
                merged[k].extend(v)
                yaws[k].extend([heading + turn[k]] * len(v))
    sizes = {"leg": (0.03, 0.03, 0.42), "seat": (0.42, 0.42, 0.04), "back": (0.40, 0.03, 0.40)}
    return {
        t: estimates(t, np.array(v).reshape(-1, 3), sizes[t], np.array(yaws[t]))
        for t, v in merged.items()
    }


def verifier(**kw) -> StructureVerifier:
    return StructureVerifier(VerifierConfig(**kw), model())


@pytest.mark.parametrize("yaw", [0.0, 0.7, 2.0, -2.6, math.pi])
def test_one_chair_at_any_yaw(yaw: float) -> None:
    rng = np.random.default_rng(int(yaw * 100) % 7)
    parts = as_estimates([chair_parts(1.3, -0.7, yaw, rng=rng, noise=0.01)], yaw)
    chairs = verifier().verify(parts)
    assert len(chairs) == 1
    ch = chairs[0]
    np.testing.assert_allclose(ch.position_m, [1.3, -0.7, SEAT_H], atol=0.03)
    assert abs(math.remainder(ch.yaw_rad - yaw, 2 * math.pi)) < math.radians(8)
    assert ch.score >= 2.9
    assert sorted(p.part_type for p in ch.parts) == ["back", "leg", "leg", "leg", "leg", "seat"]


def test_table_and_stool_are_no_chairs() -> None:
    # Table: four legs at a wide ring, a plate 0.74 m high (seen as a seat-like part).
    table = {
        "leg": [np.array([sx * 0.55, sy * 0.35, 0.36]) for sx in (-1, 1) for sy in (-1, 1)],
        "seat": [np.array([0.0, 0.0, 0.74])],
        "back": [],
    }
    stool = chair_parts(3.0, 1.0, 0.4, back=False, half=0.16, seat_h=0.6)
    low_table = {"leg": [np.array([5 + sx * 0.2, sy * 0.2, 0.2]) for sx in (-1, 1)
                         for sy in (-1, 1)], "seat": [np.array([5.0, 0.0, 0.42])], "back": []}
    parts = as_estimates([table, stool, low_table])
    assert verifier().verify(parts) == []


def test_stool_next_to_shelf_post_too_high_is_no_chair() -> None:
    stool = chair_parts(0.0, 0.0, 0.0, back=False)
    stool["back"] = [np.array([0.0, 0.22, 1.4])]  # a back-like stick, far too high
    assert verifier().verify(as_estimates([stool])) == []


def test_without_required_back_a_stool_would_pass() -> None:
    """The back requirement, not the threshold, is what rejects a stool."""
    stool = chair_parts(0.0, 0.0, 0.0, back=False)
    chairs = verifier(required_part_types=()).verify(as_estimates([stool]))
    assert len(chairs) == 1


def test_required_part_must_vote_where_the_model_puts_it() -> None:
    """A back-like box over a stool's seat (10 cm from its centre, 20 cm up) passes the
    lenient box check; ``required_min_vote_fraction`` asks the back to be where the model
    puts it (21 cm behind, 33 cm up), so the stool is rejected and a real chair is not."""
    stool = chair_parts(0.0, 0.0, 0.0, back=False)
    stool["back"] = [np.array([-0.10, 0.0, SEAT_H + 0.20])]
    assert len(verifier().verify(as_estimates([stool]))) == 1
    assert verifier(required_min_vote_fraction=0.2).verify(as_estimates([stool])) == []
    chair = as_estimates([chair_parts(2.0, 1.0, 0.5)])
    assert len(verifier(required_min_vote_fraction=0.2).verify(chair)) == 1


def test_two_chairs_and_part_assignment() -> None:
    a = chair_parts(0.0, 0.0, 0.3)
    b = chair_parts(1.2, 0.4, -1.9)
    table = {"leg": [np.array([0.6 + sx * 0.45, 1.5 + sy * 0.45, 0.36]) for sx in (-1, 1)
                     for sy in (-1, 1)], "seat": [np.array([0.6, 1.5, 0.74])], "back": []}
    chairs = verifier().verify(as_estimates([a, b, table]))
    assert len(chairs) == 2
    assert chairs[0].score >= chairs[1].score
    for truth in (a, b):
        ch = min(chairs, key=lambda c: np.linalg.norm(c.position_m - truth["seat"][0]))
        assert np.linalg.norm(ch.position_m - truth["seat"][0]) < 0.03
        got = sorted(tuple(np.round(p.center_m, 6)) for p in ch.parts)
        want = sorted(tuple(np.round(p, 6)) for k, v in truth.items() if k != "heading"
                      for p in v)
        assert got == want
    # No part belongs to two chairs.
    ids = [id(p) for c in chairs for p in c.parts]
    centres = [tuple(p.center_m) for c in chairs for p in c.parts]
    assert len(set(centres)) == len(ids)


def test_close_chairs_share_no_parts() -> None:
    a = chair_parts(0.0, 0.0, 0.0)
    b = chair_parts(0.0, 0.55, 0.0)  # side by side, 55 cm apart
    chairs = verifier().verify(as_estimates([a, b]))
    assert len(chairs) == 2
    assert all(len(c.parts) == 6 for c in chairs)


def test_missing_parts_and_low_probability() -> None:
    full = chair_parts(0.0, 0.0, 1.0)
    full["leg"] = full["leg"][:1]  # one leg + seat + back = 3 parts
    assert len(verifier().verify(as_estimates([full]))) == 1
    full["leg"] = []  # seat + back only: 2 < 2.9
    assert verifier().verify(as_estimates([full])) == []
    parts = as_estimates([chair_parts(0.0, 0.0, 1.0)])
    weak = {t: estimates(t, e.centers_m, e.sizes_m[0], prob=0.3) for t, e in parts.items()}
    assert verifier().verify(weak) == []
    assert verifier().verify({}) == []


def test_yaw_from_legs_without_back_type() -> None:
    """With only legs and seat configured, yaw comes from the leg layout (mod a quarter)."""
    parts = as_estimates([chair_parts(0.0, 0.0, 0.3)])
    cfg = VerifierConfig(part_types=("leg", "seat"), required_part_types=())
    chairs = StructureVerifier(cfg, model()).verify(parts)
    assert len(chairs) == 1
    err = math.remainder(chairs[0].yaw_rad - 0.3, math.pi / 2)
    assert abs(err) < math.radians(5)


def test_vote_grid_peak_counts_parts() -> None:
    parts = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    v = verifier()
    peak = v.votes_at(parts, np.array([[0.0, 0.0, SEAT_H]]))[0]
    # Six parts, each slightly off its ring (legs at 0.269 vs 0.27): close to 6.
    assert 5.5 < peak <= 6.0
    grid, origin, res = v.vote_grid(parts)
    # The grid samples cell centres (here up to half a cell off the chair's centre).
    assert 0.7 * peak <= grid.max() <= peak + 1e-9
    idx = np.unravel_index(np.argmax(grid), grid.shape)
    np.testing.assert_allclose(origin + np.array(idx) * res, [0, 0, SEAT_H], atol=res)


def test_config_and_model_checks() -> None:
    with pytest.raises(ConfigError):
        VerifierConfig(required_part_types=("arm",))
    with pytest.raises(ConfigError):
        VerifierConfig(vote_threshold=-1.0)
    with pytest.raises(ModelError):
        StructureVerifier(VerifierConfig(part_types=("leg", "arm"), required_part_types=()),
                          model())


def test_float32_round_trip_gives_the_same_chair() -> None:
    parts = as_estimates([chair_parts(12.3, -7.7, 0.9)])
    a = verifier().verify(parts)
    b = verifier().verify({k: v.to_float32_roundtrip() for k, v in parts.items()})
    assert len(a) == len(b) == 1
    assert isinstance(a[0], Chair)
    np.testing.assert_allclose(a[0].position_m, b[0].position_m, atol=1e-4)


def test_yaw_from_legs_when_the_back_is_a_side_post() -> None:
    """Only one side post of the back was found (16 cm off the back's centre): the legs fix
    the heading up to a quarter turn, the post's side picks the quarter."""
    for yaw in (0.4, -2.2, 2.9):
        parts = chair_parts(0.5, 0.5, yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        parts["back"] = [parts["back"][0] + 0.16 * np.array([-s, c, 0.0])]
        est = as_estimates([parts])
        post = est["back"]
        est["back"] = estimates("back", post.centers_m, (0.04, 0.04, 0.40))
        chairs = verifier().verify(est)
        assert len(chairs) == 1
        assert abs(math.remainder(chairs[0].yaw_rad - yaw, 2 * math.pi)) < math.radians(6)


def test_yaw_from_back_plate_axis_without_legs() -> None:
    """An office chair: a central post, a seat and a back plate; the back's long axis is
    across the heading, its side says which way."""
    office = ShapeModel(parts={**model().parts,
                               "leg": PartModel("leg", 0.0, 0.02, -0.23, 0.03,
                                                (0.05, 0.05, 0.3))})
    yaw = 1.1
    c, s = math.cos(yaw), math.sin(yaw)
    centre = np.array([2.0, 1.0, SEAT_H])
    back = centre + np.array([-0.21 * c + 0.08 * -s, -0.21 * s + 0.08 * c, 0.33])
    parts = {
        "leg": estimates("leg", centre - [0, 0, 0.23], (0.05, 0.05, 0.3)),
        "seat": estimates("seat", centre, (0.44, 0.44, 0.05), [yaw + 0.05]),
        "back": estimates("back", back, (0.42, 0.04, 0.40), [yaw + 0.5 * math.pi]),
    }
    chairs = StructureVerifier(VerifierConfig(), office).verify(parts)
    assert len(chairs) == 1
    assert abs(math.remainder(chairs[0].yaw_rad - yaw, 2 * math.pi)) < math.radians(6)


def three_part_model() -> ShapeModel:
    """The model of chairs with legs at the corners or one central post, and the learned
    discriminative weights (a back counts twice: no distractor has one)."""
    base = model().parts
    from chair_perception.core.shape_model import Ring

    leg = PartModel("leg", 0.25, 0.05, -0.23, 0.03, (0.03, 0.03, 0.44), weight=1.17,
                    count_max=4, direction_harmonic=4, direction_mean_rad=math.pi,
                    direction_resultant=0.95,
                    rings=(Ring(0.0, 0.01, -0.23, 0.03, 0.05), Ring(0.27, 0.03, -0.23, 0.03)))
    seat = PartModel("seat", 0.0, 0.01, 0.0, 0.01, (0.44, 0.42, 0.04), weight=1.17)
    back = PartModel("back", 0.21, 0.03, 0.33, 0.04, (0.40, 0.03, 0.40), weight=2.0,
                     direction_harmonic=1, direction_mean_rad=math.pi, direction_resultant=0.99)
    assert set(base) == {"leg", "seat", "back"}
    return ShapeModel(parts={"leg": leg, "seat": seat, "back": back})


def test_three_part_office_chair_verified_at_the_paper_threshold() -> None:
    rng = np.random.default_rng(3)
    yaw = -0.8
    c, s = math.cos(yaw), math.sin(yaw)
    centre = np.array([1.0, -2.0, SEAT_H])
    noisy = lambda p: p + rng.normal(0.0, 0.02, 3)  # noqa: E731
    parts = {
        "leg": estimates("leg", noisy(centre - [0, 0, 0.23]), (0.05, 0.05, 0.30), std=0.03),
        "seat": estimates("seat", noisy(centre), (0.46, 0.44, 0.07), [yaw], std=0.03),
        "back": estimates("back", noisy(centre + np.array([-0.21 * c, -0.21 * s, 0.36])),
                          (0.42, 0.05, 0.48), [yaw + 0.5 * math.pi], std=0.03),
    }
    weighted = StructureVerifier(VerifierConfig(), three_part_model())
    chairs = weighted.verify(parts)
    assert len(chairs) == 1 and chairs[0].score >= 2.9
    assert sorted(p.part_type for p in chairs[0].parts) == ["back", "leg", "seat"]
    # The paper's equal votes: three noisy parts stay below 2.9.
    equal = StructureVerifier(VerifierConfig(vote_weighting="equal"), three_part_model())
    assert equal.verify(parts) == []


def test_stool_table_and_shelf_still_rejected_with_weights() -> None:
    v = StructureVerifier(VerifierConfig(), three_part_model())
    stool = chair_parts(0.0, 0.0, 0.4, back=False, half=0.16)
    table = {"leg": [np.array([3 + sx * 0.55, sy * 0.35, 0.36]) for sx in (-1, 1)
                     for sy in (-1, 1)], "seat": [np.array([3.0, 0.0, 0.65])], "back": []}
    assert v.verify(as_estimates([stool, table])) == []
    # Legs and a back-like panel without a seat: not a chair (the seat is required).
    legs_and_panel = chair_parts(6.0, 0.0, 0.0)
    legs_and_panel["seat"] = []
    assert v.verify(as_estimates([legs_and_panel])) == []
    # A narrow shelf: a board (seat-like) between two side panels (back-like, along the
    # depth): the panels lie on opposite sides, so no chair.
    board = np.array([0.0, 5.0, SEAT_H])
    shelf = {
        "leg": estimates("leg", np.zeros((0, 3)), (0.03, 0.03, 0.4)),
        "seat": estimates("seat", board, (0.35, 0.42, 0.03)),
        "back": estimates("back", [board + np.array([0, 0.24, 0.3]),
                                   board + np.array([0, -0.24, 0.3])],
                          (0.40, 0.03, 0.45), [0.5 * math.pi, 0.5 * math.pi]),
    }
    assert v.verify(shelf) == []
    # One side panel whose long axis runs along the direction to the board: no back.
    shelf["back"] = estimates("back", board + np.array([0, 0.24, 0.3]), (0.40, 0.03, 0.45),
                              [0.5 * math.pi])
    assert v.verify(shelf) == []


def _grid(x: tuple[float, float], y: tuple[float, float], z: tuple[float, float],
          step: float = 0.015) -> np.ndarray:
    """Voxel centres filling a box (a solid surface seen by the camera)."""
    g = np.mgrid[x[0]:x[1]:step, y[0]:y[1]:step, z[0]:z[1]:0.07]
    return g.reshape(3, -1).T


def _chair_voxels() -> np.ndarray:
    """A chair at the origin facing +x: four leg columns and a seat plate (nothing else)."""
    legs = [_grid((sx * 0.19 - 0.01, sx * 0.19 + 0.01), (sy * 0.19 - 0.01, sy * 0.19 + 0.01),
                  (0.0, 0.44)) for sx in (-1, 1) for sy in (-1, 1)]
    seat = _grid((-0.2, 0.2), (-0.2, 0.2), (0.44, 0.46))
    back = _grid((-0.22, -0.20), (-0.2, 0.2), (0.55, 0.95))
    return np.concatenate([*legs, seat, back])


CHECKS = {"open_below_back_max_occupancy": 0.35, "seat_support_min_share": 0.2,
          "seat_clearance_max_share": 0.5}


def test_voxel_checks_seat_support_and_open_below_the_back() -> None:
    parts = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    chair = _chair_voxels()
    assert len(verifier(**CHECKS).verify(parts, chair)) == 1
    assert len(verifier(**CHECKS).verify(parts)) == 1  # no voxels: no check
    # A cabinet front: the "back" continues down to the floor as a solid face.
    wall = np.concatenate([chair, _grid((-0.23, -0.19), (-0.25, 0.25), (0.0, 0.5))])
    assert verifier(**CHECKS).verify(parts, wall) == []
    assert len(verifier().verify(parts, wall)) == 1  # checks off (the defaults)
    # Legs and a back around empty space: nothing to sit on.
    no_seat = chair[np.abs(chair[:, 2] - SEAT_H) > 0.1]
    assert verifier(**CHECKS).verify(parts, no_seat) == []
    assert len(verifier(open_below_back_max_occupancy=0.35).verify(parts, no_seat)) == 1
    # A table's top 28 cm over the "seat": its legs and an edge are no chair.
    under_top = np.concatenate([chair, _grid((-0.4, 0.4), (-0.4, 0.4), (0.72, 0.75), 0.02)])
    assert verifier(**CHECKS).verify(parts, under_top) == []
    # Non-finite rows are ignored.
    bad = np.concatenate([chair, [[np.nan, 0.0, 0.0]]])
    assert len(verifier(**CHECKS).verify(parts, bad)) == 1


def test_a_back_that_goes_on_above_is_a_wall() -> None:
    """The shadow a chair casts on a wall behind it leaves wall strips that look like legs
    and a back; the wall goes on above that "back", a chair's back ends."""
    parts = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    chair = _chair_voxels()
    on = {**CHECKS, "open_above_back_max_occupancy": 0.5}
    assert len(verifier(**on).verify(parts, chair)) == 1
    wall = np.concatenate([chair, _grid((-0.23, -0.19), (-0.6, 0.6), (0.9, 1.6))])
    assert verifier(**on).verify(parts, wall) == []
    assert len(verifier(**CHECKS).verify(parts, wall)) == 1  # the check off (the default)
    # The wall a hand's width behind the back is outside the back's plane: still a chair.
    behind = np.concatenate([chair, _grid((-0.45, -0.41), (-0.6, 0.6), (0.0, 1.6))])
    assert len(verifier(**on).verify(parts, behind)) == 1
    [back] = parts["back"].centers_m
    size, yaw = parts["back"].sizes_m[0], float(parts["back"].yaws_rad[0])
    cfg = VerifierConfig(**on)
    assert above_back_share(back, size, yaw, chair, cfg) == 0.0
    assert above_back_share(back, size, yaw, wall, cfg) > 0.9


def test_a_back_the_camera_does_not_see_now_makes_no_chair() -> None:
    """A back estimate its filter keeps from earlier clouds, with none of the frame's voxels
    in its box, or a table's edge one layer thick where a back would be: no chair verified
    in this frame."""
    parts = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    chair = _chair_voxels()
    on = {**CHECKS, "back_seen_min_layers": 2}
    assert len(verifier(**on).verify(parts, chair)) == 1
    unseen = chair[~((chair[:, 0] < -0.19) & (chair[:, 2] > 0.5))]
    v = verifier(**on)
    v.trace = []
    assert v.verify(parts, unseen) == []
    assert "back unseen" in [o for _, o in v.trace]
    assert len(verifier(**CHECKS).verify(parts, unseen)) == 1  # the check off (the default)
    # The check alone is a voxel check: the verifier asks for the voxels for it.
    assert VerifierConfig(back_seen_min_layers=2).uses_voxels
    assert verifier(back_seen_min_layers=2).verify(parts, unseen) == []
    edge = np.concatenate([unseen, _grid((-0.22, -0.20), (-0.2, 0.2), (0.72, 0.74))])
    v.trace = []
    assert v.verify(parts, edge) == []
    assert "back unseen" in [o for _, o in v.trace]
    assert len(verifier(**CHECKS).verify(parts, edge)) == 1
    [back] = parts["back"].centers_m
    size, yaw = parts["back"].sizes_m[0], float(parts["back"].yaws_rad[0])
    cfg = VerifierConfig(**on)
    assert back_seen_layers(back, size, yaw, chair, cfg) >= 4
    assert back_seen_layers(back, size, yaw, edge, cfg) == 1
    assert back_seen_layers(back, size, yaw, unseen, cfg) == 0
    # The back's voxels a hand's width behind its plane are not the back's.
    behind = np.concatenate([unseen, _grid((-0.45, -0.41), (-0.2, 0.2), (0.55, 0.95))])
    assert back_seen_layers(back, size, yaw, behind, cfg) == 0


def test_a_back_that_ends_near_the_seat_is_a_stools_frame() -> None:
    """A bar stool's upper legs between its foot ring and its plate pass for a back over a
    "seat" at the ring, and end at the plate, some 0.2 m over it; a chair's back rises
    higher over its seat."""
    parts = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    chair = _chair_voxels()
    on = {**CHECKS, "back_min_rise_m": 0.26}
    assert VerifierConfig(back_min_rise_m=0.26).uses_voxels
    assert len(verifier(**on).verify(parts, chair)) == 1
    low = chair[~((chair[:, 0] < -0.19) & (chair[:, 2] > SEAT_H + 0.2))]
    v = verifier(**on)
    v.trace = []
    assert v.verify(parts, low) == []
    assert "back too low" in [o for _, o in v.trace]
    assert len(verifier(**CHECKS).verify(parts, low)) == 1  # the check off (the default)
    [back] = parts["back"].centers_m
    size, yaw = parts["back"].sizes_m[0], float(parts["back"].yaws_rad[0])
    seat = np.array([0.0, 0.0, SEAT_H])
    cfg = VerifierConfig(**on)
    assert back_rise(back, size, yaw, seat, chair, cfg) == pytest.approx(0.95 - 0.07 / 2 - SEAT_H,
                                                                          abs=0.04)
    assert back_rise(back, size, yaw, seat, low, cfg) < 0.2
    assert back_rise(back, size, yaw, seat, chair[chair[:, 0] > 0.0], cfg) == -math.inf


def test_room_to_sit_is_also_checked_over_the_legs() -> None:
    """A bar stool's foot ring and upper legs look like a seat and a back beside it; its real
    seat plate is over its legs, not over the hypothesis' seat centre."""
    parts = chair_parts(0.0, 0.0, 0.0)
    parts["leg"] = [p + np.array([0.0, 0.09, 0.0]) for p in parts["leg"]]  # legs 9 cm aside
    est = as_estimates([parts])
    chair = _chair_voxels()
    assert len(verifier(**CHECKS).verify(est, chair)) == 1
    plate = np.concatenate([chair, _grid((-0.2, 0.2), (0.1, 0.5), (0.74, 0.76), 0.02)])
    [free] = verifier(**{**CHECKS, "seat_clearance_max_share": 1.0}).verify(est, plate)
    cfg = VerifierConfig(**CHECKS)
    assert seat_clearance_share(free.position_m, plate, cfg) <= 0.5  # room at the seat centre
    legs = np.array([*np.mean(parts["leg"], axis=0)[:2], free.position_m[2]])
    assert seat_clearance_share(legs, plate, cfg) > 0.5  # none over the legs
    assert verifier(**CHECKS).verify(est, plate) == []


def test_little_to_sit_on_and_much_above_is_no_chair() -> None:
    """Each share alone passes; together (a bar across the seat, a plate over half of it) they
    are a bar stool's foot ring under its seat, not a chair."""
    legs = [_grid((sx * 0.19 - 0.01, sx * 0.19 + 0.01), (sy * 0.19 - 0.01, sy * 0.19 + 0.01),
                  (0.0, 0.44)) for sx in (-1, 1) for sy in (-1, 1)]
    back = _grid((-0.22, -0.20), (-0.2, 0.2), (0.55, 0.95))
    bar = _grid((-0.2, 0.2), (-0.15, -0.09), (0.44, 0.46))
    top = _grid((-0.2, 0.2), (0.035, 0.2), (0.74, 0.76), 0.02)
    occupied = np.concatenate([*legs, back, bar, top])
    cfg = VerifierConfig(**CHECKS)
    centre = np.array([0.0, 0.0, SEAT_H])
    assert seat_support_share(centre, occupied, cfg) == pytest.approx(0.2)
    assert seat_clearance_share(centre, occupied, cfg) == pytest.approx(0.4)
    parts = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    assert len(verifier(**CHECKS).verify(parts, occupied)) == 1
    assert verifier(**CHECKS, seat_over_clearance_min=-0.1).verify(parts, occupied) == []
    assert len(verifier(**CHECKS, seat_over_clearance_min=-0.1).verify(
        parts, _chair_voxels())) == 1


def test_without_a_seat_estimate_the_margin_rule_is_stricter() -> None:
    """The same voxels (little to sit on, a plate over half of it): with a seat estimate
    among the matched parts only seat_over_clearance_min applies; without one,
    seatless_over_clearance_min too (a table's leg and apron, a stool's frame)."""
    legs = [_grid((sx * 0.19 - 0.01, sx * 0.19 + 0.01), (sy * 0.19 - 0.01, sy * 0.19 + 0.01),
                  (0.0, 0.44)) for sx in (-1, 1) for sy in (-1, 1)]
    back = _grid((-0.22, -0.20), (-0.2, 0.2), (0.55, 0.95))
    bar = _grid((-0.2, 0.2), (-0.15, -0.09), (0.44, 0.46))
    top = _grid((-0.2, 0.2), (0.035, 0.2), (0.74, 0.76), 0.02)
    occupied = np.concatenate([*legs, back, bar, top])  # support 0.2, clearance 0.4
    seated = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    bare = chair_parts(0.0, 0.0, 0.0)
    bare["seat"] = []
    seatless = as_estimates([bare])
    back_only = {**CHECKS, "required_part_types": ("back",)}  # as config/ has it
    strict = {**back_only, "seatless_over_clearance_min": -0.1}
    assert len(verifier(**back_only).verify(seatless, occupied)) == 1
    assert verifier(**strict).verify(seatless, occupied) == []
    assert len(verifier(**strict).verify(seated, occupied)) == 1
    assert len(verifier(**strict).verify(seatless, _chair_voxels())) == 1
    # The stricter of the two margins applies to a seatless hypothesis.
    loose = {**strict, "seat_over_clearance_min": -0.1, "seatless_over_clearance_min": -0.5}
    assert verifier(**loose).verify(seatless, occupied) == []
    # Another seat part type name: the hypothesis' "seat" no longer counts as one.
    renamed = {**strict, "seat_part_type": "plate"}
    assert verifier(**renamed).verify(seated, occupied) == []
    assert VerifierConfig(seatless_over_clearance_min=-0.1).uses_voxels


def test_one_leg_and_a_post_are_no_chair() -> None:
    """seatless_required_min_width_m: a hypothesis of a leg and a back, no seat, must show a
    broad back; a narrow "back" (a post, a strip of wall noise) beside one leg is no chair.
    With the seat among the parts, or more legs, a narrow back stays (a back seen edge-on
    or in part)."""
    def with_back_width(group: dict[str, list[np.ndarray]], width: float):
        parts = as_estimates([group])
        b = parts["back"]
        parts["back"] = estimates("back", b.centers_m, (width, 0.03, 0.40), b.yaws_rad)
        return parts

    bare = chair_parts(0.0, 0.0, 0.0)
    bare["seat"] = []
    legs = bare["leg"]
    bare["leg"] = legs[:1]
    seated = chair_parts(0.0, 0.0, 0.0)
    seated["leg"] = []  # a seat and a back: two parts, the seat among them
    loose = {"required_part_types": ("back",), "vote_threshold": 1.5,  # the test's model
             "min_matched_types": 2, "min_matched_parts": 2}  # as config/ has them
    rule = {**loose, "seatless_required_min_width_m": 0.15}
    off = loose
    assert len(verifier(**off).verify(with_back_width(bare, 0.08))) == 1
    assert verifier(**rule).verify(with_back_width(bare, 0.08)) == []
    assert len(verifier(**rule).verify(with_back_width(bare, 0.30))) == 1
    assert len(verifier(**rule).verify(with_back_width(seated, 0.08))) == 1
    # The width is the longer horizontal side, whichever axis of the box holds it.
    turned = as_estimates([bare])
    b = turned["back"]
    turned["back"] = estimates("back", b.centers_m, (0.03, 0.30, 0.40),
                               b.yaws_rad - 0.5 * math.pi)
    assert len(verifier(**rule).verify(turned)) == 1
    # Two legs besides: the leg layout is structure enough, the narrow back stays.
    two = chair_parts(0.0, 0.0, 0.0)
    two["seat"] = []
    two["leg"] = legs[:2]
    assert len(verifier(**rule).verify(with_back_width(two, 0.08))) == 1
    # min_matched_parts 3 makes a three-part hypothesis the weakest: then it must be broad.
    three_parts = {**rule, "min_matched_parts": 3}
    assert verifier(**three_parts).verify(with_back_width(two, 0.08)) == []
    assert len(verifier(**three_parts).verify(with_back_width(two, 0.30))) == 1
    # Another seat part type name: the seat no longer counts, and its narrow back fails.
    assert verifier(**rule, seat_part_type="plate").verify(with_back_width(seated, 0.08)) == []


def test_a_back_needs_more_than_one_other_part() -> None:
    one_leg = chair_parts(0.0, 0.0, 0.0)
    one_leg["leg"] = one_leg["leg"][:1]
    one_leg["seat"] = []
    parts = as_estimates([one_leg])
    loose = {"required_part_types": ("back",), "vote_threshold": 1.5}
    assert len(verifier(**loose).verify(parts)) == 1
    assert verifier(**loose, min_matched_parts=3).verify(parts) == []
    two = chair_parts(0.0, 0.0, 0.0)
    two["leg"], two["seat"] = two["leg"][:2], []
    assert len(verifier(**loose, min_matched_parts=3).verify(as_estimates([two]))) == 1


def _ring_residuals(c: np.ndarray, parts: np.ndarray, mu_r: np.ndarray, mu_z: np.ndarray,
                    s_r: np.ndarray, s_z: np.ndarray, a_z: np.ndarray) -> np.ndarray:
    d = parts - c
    rho = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + 1e-8)
    ez = d[:, 2] - mu_z
    ez = np.sign(ez) * np.maximum(0.0, np.abs(ez) - a_z)
    return np.concatenate([(rho - mu_r) / s_r, ez / s_z])


def test_seat_centre_fit_matches_scipy_soft_l1() -> None:
    from scipy import optimize

    from chair_perception.core.verification import fit_seat_centre

    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(2, 9))
        true = rng.uniform(-1, 1, 3)
        mu_r = rng.uniform(0.0, 0.3, n)
        ang = rng.uniform(-np.pi, np.pi, n)
        mu_z = rng.uniform(-0.4, 0.4, n)
        parts = np.column_stack([true[0] + mu_r * np.cos(ang), true[1] + mu_r * np.sin(ang),
                                 true[2] + mu_z]) + rng.normal(0, 0.03, (n, 3))
        parts[0] += rng.normal(0, 0.3, 3)  # an outlier
        args = (parts, mu_r, mu_z, rng.uniform(0.02, 0.08, n), rng.uniform(0.03, 0.1, n),
                rng.uniform(0.0, 0.05, n))
        start = true + rng.normal(0, 0.05, 3)

        def cost(c: np.ndarray, args: tuple = args) -> float:
            r = _ring_residuals(c, *args)
            return float(np.sum(2 * (np.sqrt(1 + r * r) - 1)))

        ours = fit_seat_centre(*args, start)
        ref = optimize.least_squares(_ring_residuals, start, args=args, loss="soft_l1",
                                     f_scale=1.0, x_scale=0.04, max_nfev=400).x
        assert cost(ours) <= cost(start) + 1e-12
        # The same optimum as scipy's (both descend from the same start).
        assert cost(ours) <= cost(ref) * (1 + 1e-4) + 1e-8, (cost(ours), cost(ref))
    # No parts: the start.
    np.testing.assert_array_equal(fit_seat_centre(np.zeros((0, 3)), [], [], [], [], [],
                                                  [1.0, 2.0, 3.0]), [1.0, 2.0, 3.0])


def test_a_strong_maximum_beside_a_failed_one_gets_its_own_check() -> None:
    """An office chair whose seat estimate slid 22 cm sideways: the strongest maximum (the
    seat and the column's ring) fails, the one at the column and the back (3.17) lies within
    the suppression radius of it. Plain suppression loses the chair; with retry_min_vote the
    maximum is examined in its own right and the chair is found at its column."""
    yaw = 0.4
    c, s = math.cos(yaw), math.sin(yaw)
    centre = np.array([1.0, -2.0, SEAT_H])
    side = np.array([-s, c, 0.0])
    parts = {
        "leg": estimates("leg", centre - [0, 0, 0.23], (0.05, 0.05, 0.30), std=0.03),
        "seat": estimates("seat", centre + 0.22 * side, (0.46, 0.44, 0.07), [yaw], std=0.03),
        "back": estimates("back", centre + np.array([-0.21 * c, -0.21 * s, 0.33]),
                          (0.42, 0.05, 0.48), [yaw + 0.5 * math.pi], std=0.03),
    }

    def run(**kw):
        return StructureVerifier(VerifierConfig(required_part_types=("back",), **kw),
                                 three_part_model()).verify(parts)

    assert run() == []
    (chair,) = run(retry_min_vote=2.9)
    np.testing.assert_allclose(chair.position_m, centre, atol=0.03)
    assert sorted(p.part_type for p in chair.parts) == ["back", "leg"]
    # A weaker maximum there stays suppressed (nothing else passes near the failed one).
    assert run(retry_min_vote=3.5) == []


def test_the_shipped_files_reach_a_back_deeper_than_the_training_chairs() -> None:
    """The learned model puts backs 0.22 ± 0.04 m behind the seat centre; a deep seat or a
    reclined back stands further back. With the shipped verifier file and shape model a
    four-legged chair whose back stands 0.36 or 0.40 m behind its seat is verified at its
    seat; with the spread floor of earlier releases (min_vote_std_m 0.05) it is not."""
    shipped = load_pipeline_config([]).verifier
    shape = load_shape_model(shipped)
    narrow = StructureVerifier(dataclasses.replace(shipped, min_vote_std_m=0.05), shape)
    seat = np.array([2.0, 1.0])
    for depth in (0.36, 0.40):
        parts = as_estimates([chair_parts(*seat, 0.4, back_depth=depth)])
        (chair,) = StructureVerifier(shipped, shape).verify(parts)
        assert np.hypot(*(chair.position_m[:2] - seat)) < 0.05
        assert sorted({p.part_type for p in chair.parts}) == ["back", "leg", "seat"]
        assert narrow.verify(parts) == []


def test_the_shipped_files_take_no_post_beside_a_leg_for_a_chair() -> None:
    """With the shipped verifier file and shape model, one leg and a back where a chair's
    would stand make a chair when the back is broad, and none when it is a 8 cm post (a far
    wall's noise made one in the second paper's cafeteria)."""
    shipped = load_pipeline_config([]).verifier
    shape = load_shape_model(shipped)
    group = chair_parts(2.0, 1.0, 0.4)
    group["seat"], group["leg"] = [], group["leg"][:1]
    parts = as_estimates([group])
    b = parts["back"]
    (chair,) = StructureVerifier(shipped, shape).verify(parts)
    assert sorted(p.part_type for p in chair.parts) == ["back", "leg"]
    parts["back"] = estimates("back", b.centers_m, (0.08, 0.03, 0.40), b.yaws_rad)
    assert StructureVerifier(shipped, shape).verify(parts) == []


def _turned(points: np.ndarray, yaw: float, x: float, y: float) -> np.ndarray:
    """``points`` (N, 3) turned by ``yaw`` about z and moved to (x, y)."""
    c, s = math.cos(yaw), math.sin(yaw)
    out = points @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return out + np.array([x, y, 0.0])


VOXEL_BACK = {**CHECKS, "open_above_back_max_occupancy": 0.5, "voxel_back_min_share": 0.3}


@pytest.mark.parametrize("yaw", [0.0, 0.9, -2.4])
def test_a_back_the_filter_missed_is_found_in_the_voxels(yaw: float) -> None:
    """voxel_back_min_share: legs and a seat estimated, no back estimate; the back's plate
    is in the voxels behind the seat. Found there, it makes the chair, facing away from it;
    a stool (nothing behind the seat), a wall behind a stool (the plate goes on above) and a
    seat with too few legs get none."""
    x, y = 1.2, -0.4
    group = chair_parts(x, y, yaw, back=False)
    parts = as_estimates([group])
    voxels = _turned(_chair_voxels(), yaw, x, y)
    assert verifier(**CHECKS).verify(parts, voxels) == []  # the back is required
    (chair,) = verifier(**VOXEL_BACK).verify(parts, voxels)
    assert abs(math.remainder(chair.yaw_rad - yaw, 2 * math.pi)) < math.radians(12)
    np.testing.assert_allclose(chair.position_m[:2], [x, y], atol=0.04)
    (back,) = [p for p in chair.parts if p.part_type == "back"]
    true_back = np.array([x - 0.21 * math.cos(yaw), y - 0.21 * math.sin(yaw)])
    assert np.hypot(*(back.center_m[:2] - true_back)) < 0.05
    assert 0.3 <= back.probability <= 1.0  # the plate's occupied share
    assert abs(math.cos(back.yaw_rad - yaw)) < 0.2  # the plate runs across the heading
    assert len(verifier(**VOXEL_BACK).verify(parts)) == 0  # no voxels: nothing to look in
    stool = _turned(_chair_voxels()[_chair_voxels()[:, 2] < 0.5], yaw, x, y)
    assert verifier(**VOXEL_BACK).verify(parts, stool) == []
    wall = np.concatenate([voxels, _turned(_grid((-0.23, -0.19), (-0.6, 0.6), (0.9, 1.6)),
                                           yaw, x, y)])
    assert verifier(**VOXEL_BACK).verify(parts, wall) == []
    one_leg = dict(group, leg=group["leg"][:1])
    assert verifier(**VOXEL_BACK).verify(as_estimates([one_leg]), voxels) == []
    assert len(verifier(**VOXEL_BACK, voxel_back_min_legs=1).verify(
        as_estimates([one_leg]), voxels)) == 1


def test_a_back_estimate_is_not_looked_for_again_in_the_voxels() -> None:
    """With a back estimate where the model puts it, the chair keeps the filter's back (its
    probability), and no second back is made from the voxels."""
    parts = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    (chair,) = verifier(**VOXEL_BACK).verify(parts, _chair_voxels())
    (back,) = [p for p in chair.parts if p.part_type == "back"]
    assert back.probability == pytest.approx(0.9)
    np.testing.assert_allclose(back.center_m, parts["back"].centers_m[0])


def test_find_voxel_back_scores_the_plate_and_its_distance() -> None:
    """The plate is looked for from half a spread inside the model's distance to two spreads
    beyond it (a deep seat, a reclined back); its share counts the occupied cells."""
    cfg = VerifierConfig(voxel_back_min_share=0.3, min_vote_std_m=0.085)
    back = model()["back"]
    seat = np.array([0.0, 0.0, SEAT_H])
    for depth in (0.21, 0.33):
        plate = _grid((-depth - 0.01, -depth + 0.01), (-0.2, 0.2), (0.52, 1.0), 0.01)
        found = find_voxel_back(seat, plate, back, cfg)
        assert found is not None
        centre, size, _, share = found
        assert np.hypot(centre[0] + depth, centre[1]) < 0.05
        assert share > 0.9
        np.testing.assert_allclose(size, [back.size_m[0], cfg.voxel_back_depth_m,
                                          back.dz_mean_m + 0.5 * back.size_m[2]
                                          - cfg.voxel_back_gap_m])
    # Half the plate's width: half its cells.
    half = _grid((-0.22, -0.20), (0.0, 0.2), (0.52, 1.0), 0.01)
    assert find_voxel_back(seat, half, back, cfg) is not None
    assert find_voxel_back(seat, half, back, dataclasses.replace(
        cfg, voxel_back_min_share=0.6)) is None
    # Too far behind the seat, or too low (the seat itself): nothing.
    far = _grid((-0.71, -0.69), (-0.2, 0.2), (0.55, 0.98))
    low = _grid((-0.22, -0.20), (-0.2, 0.2), (0.3, 0.5))
    assert find_voxel_back(seat, far, back, cfg) is None
    assert find_voxel_back(seat, low, back, cfg) is None
    assert find_voxel_back(seat, np.zeros((0, 3)), back, cfg) is None


def test_the_voxel_back_needs_a_seat_and_a_back_type() -> None:
    with pytest.raises(ConfigError, match="voxel_back_min_share"):
        VerifierConfig(voxel_back_min_share=0.3, part_types=("leg", "back"))
    assert VerifierConfig(voxel_back_min_share=0.3).uses_voxels
    assert not VerifierConfig().uses_voxels


def test_a_seen_seat_needs_less_support_from_the_voxels() -> None:
    """A far seat, seen at a grazing angle, fills few of the support square's cells: with
    seat_support_min_share_with_seat a hypothesis with a seat estimate passes on them; one
    without a seat estimate still needs seat_support_min_share."""
    chair = _chair_voxels()
    on_seat = np.abs(chair[:, 2] - SEAT_H) < 0.1
    strip = chair[~on_seat | ((np.abs(chair[:, 0]) < 0.03) & (np.abs(chair[:, 1]) < 0.03))]
    checks = {**CHECKS, "required_part_types": ("back",)}  # as config/ has it
    cfg = VerifierConfig(**checks)
    assert 0.0 < seat_support_share(np.array([0.0, 0.0, SEAT_H]), strip, cfg) < 0.2
    seated = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    bare = chair_parts(0.0, 0.0, 0.0)
    bare["seat"] = []
    seatless = as_estimates([bare])
    assert verifier(**checks).verify(seated, strip) == []
    relaxed = {**checks, "seat_support_min_share_with_seat": 0.0}
    assert len(verifier(**relaxed).verify(seated, strip)) == 1
    assert verifier(**relaxed).verify(seatless, strip) == []
    assert len(verifier(**relaxed).verify(seatless, chair)) == 1


def test_a_voxel_back_needs_the_sitters_space_empty() -> None:
    """voxel_back_max_clearance_share: a bar stool's foot ring is a "seat" over legs, and its
    upper legs and seat plate a "plate" beside it; the plate over the ring fills the space a
    sitter would take. A back found in the voxels then needs that space emptier than
    seat_clearance_max_share allows; a filter's back estimate does not."""
    voxels = _chair_voxels()
    over = np.concatenate([voxels, _grid((0.035, 0.15), (-0.15, 0.15), (0.74, 0.76), 0.02)])
    cfg = VerifierConfig(**VOXEL_BACK)
    share = seat_clearance_share(np.array([0.0, 0.0, SEAT_H]), over, cfg)
    assert 0.2 < share <= cfg.seat_clearance_max_share
    no_back = as_estimates([chair_parts(0.0, 0.0, 0.0, back=False)])
    strict = {**VOXEL_BACK, "voxel_back_max_clearance_share": 0.2}
    assert len(verifier(**VOXEL_BACK).verify(no_back, over)) == 1
    assert verifier(**strict).verify(no_back, over) == []
    assert len(verifier(**strict).verify(no_back, voxels)) == 1
    with_back = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    assert len(verifier(**strict).verify(with_back, over)) == 1



def test_a_hypothesis_pulled_off_by_its_seat_is_fitted_again_without_it() -> None:
    """refit_without_seat: a seat estimate 15 cm beside its place (a far seat, slid towards an
    arm) pulls the strongest maximum off the chair, where the back no longer fits; fitted to
    the legs and the back alone the centre comes back, and the chair is verified there. A
    stool's legs and a slid seat stay no chair."""
    g = chair_parts(0.0, 0.0, 0.0)
    g["leg"] = g["leg"][:2]  # the two legs under the back
    g["seat"] = [g["seat"][0] + np.array([0.0, 0.15, 0.0])]
    parts = as_estimates([g])
    assert verifier().verify(parts) == []
    chairs = verifier(refit_without_seat=True).verify(parts)
    assert len(chairs) == 1
    assert np.linalg.norm(chairs[0].position_m[0:2]) < 0.03
    assert sorted(p.part_type for p in chairs[0].parts) == ["back", "leg", "leg", "seat"]
    stool = chair_parts(0.0, 0.0, 0.0, back=False)
    stool["seat"] = [stool["seat"][0] + np.array([0.0, 0.15, 0.0])]
    assert verifier(refit_without_seat=True).verify(as_estimates([stool])) == []


def test_a_seat_hidden_behind_a_table_counts_as_unseen_not_empty() -> None:
    """seat_hidden_weight: a chair standing behind a table, seen over it: its legs under the
    top and its back over it are in the voxels, its seat is not, as the table's top is on the
    line of sight. Cells the camera cannot see count as part of a cell; something that hides
    them close by (what stands at the seat, a board just in front of it) does not count."""
    chair = _chair_voxels()
    hidden_seat = chair[np.abs(chair[:, 2] - SEAT_H) > 0.1]
    top = _grid((0.6, 1.4), (-0.5, 0.5), (0.70, 0.76), 0.02)  # the table between
    behind_table = np.concatenate([hidden_seat, top])
    camera = np.array([2.5, 0.0, 1.1])
    bare = chair_parts(0.0, 0.0, 0.0)
    bare["seat"] = []  # the seat filter has not seen it either
    parts = as_estimates([bare])
    checks = {**CHECKS, "required_part_types": ("back",), "seatless_over_clearance_min": -0.1}
    on = {**checks, "seat_hidden_weight": 0.25}
    assert verifier(**checks).verify(parts, behind_table, camera) == []
    assert len(verifier(**on).verify(parts, behind_table, camera)) == 1
    assert verifier(**on).verify(parts, behind_table) == []  # no camera: nothing hidden
    assert verifier(**on).verify(parts, behind_table, [np.nan, 0.0, 1.1]) == []  # nor a NaN
    assert verifier(**on).verify(parts, hidden_seat, camera) == []  # in plain view: empty
    # A board just in front of the seat, within seat_hidden_min_distance_m: not counted.
    boarded = np.concatenate([hidden_seat, _grid((0.2, 0.32), (-0.3, 0.3), (0.49, 0.56), 0.02)])
    assert verifier(**on).verify(parts, boarded, camera) == []
    near = {**on, "seat_hidden_min_distance_m": 0.0}
    assert len(verifier(**near).verify(parts, boarded, camera)) == 1  # it does hide the seat
    cfg = VerifierConfig(**on)
    centre = np.array([0.0, 0.0, SEAT_H])
    sight = LineOfSight(camera, behind_table, cfg.seat_hidden_cell_m,
                        cfg.seat_hidden_voxel_height_m)
    assert seat_support_share(centre, behind_table, cfg) == 0.0
    assert seat_support_share(centre, behind_table, cfg, sight) == pytest.approx(0.25)
    # A seen seat's cells are counted as they are; only the empty ones can be hidden.
    assert seat_support_share(centre, np.concatenate([chair, top]), cfg, sight) == 1.0
    with pytest.raises(ValueError, match="not finite"):
        LineOfSight([np.nan, 0.0, 1.0], behind_table, 0.05, 0.07)


def test_a_sparse_table_top_hides_with_one_cell_required() -> None:
    """seat_hidden_min_cells: a table's top seen at a grazing angle by an exact camera leaves
    a sparse sheet of voxels; a line of sight through it meets one occupied cell, not two."""
    chair = _chair_voxels()
    hidden_seat = chair[np.abs(chair[:, 2] - SEAT_H) > 0.1]
    # Rows of voxels 35 cm apart across the line of sight, as the rows of pixels fall.
    xs, ys = np.meshgrid(np.arange(0.62, 1.4, 0.35), np.arange(-0.5, 0.5, 0.015))
    sparse_top = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.735)])
    scene = np.concatenate([hidden_seat, sparse_top])
    camera = np.array([2.5, 0.0, 1.1])
    bare = chair_parts(0.0, 0.0, 0.0)
    bare["seat"] = []
    parts = as_estimates([bare])
    on = {**CHECKS, "required_part_types": ("back",), "seatless_over_clearance_min": -0.1,
          "seat_hidden_weight": 0.25}
    assert verifier(**on).verify(parts, scene, camera) == []
    assert len(verifier(**on, seat_hidden_min_cells=1).verify(parts, scene, camera)) == 1
    centre = np.array([0.0, 0.0, SEAT_H])
    cfg = VerifierConfig(**on)
    one = LineOfSight(camera, scene, cfg.seat_hidden_cell_m, cfg.seat_hidden_voxel_height_m, 1)
    two = LineOfSight(camera, scene, cfg.seat_hidden_cell_m, cfg.seat_hidden_voxel_height_m)
    assert seat_support_share(centre, scene, cfg, one) > seat_support_share(centre, scene, cfg,
                                                                            two)


def test_hidden_cells_count_only_when_most_of_the_square_is_hidden() -> None:
    """seat_hidden_min_share: a seat hidden whole still counts its hidden cells; a few cells
    behind a narrow blocker (a stray strip of voxels) do not count once a share is asked."""
    chair = _chair_voxels()
    hidden_seat = chair[np.abs(chair[:, 2] - SEAT_H) > 0.1]
    camera = np.array([2.5, 0.0, 1.1])
    centre = np.array([0.0, 0.0, SEAT_H])
    whole = np.concatenate([hidden_seat, _grid((0.6, 1.4), (-0.5, 0.5), (0.70, 0.76), 0.02)])
    strip = np.concatenate([hidden_seat, _grid((0.6, 1.4), (-0.01, 0.01), (0.70, 0.76), 0.02)])
    base = VerifierConfig(seat_hidden_weight=0.25)
    strict = VerifierConfig(seat_hidden_weight=0.25, seat_hidden_min_share=0.5)

    def share(cfg: VerifierConfig, occ: np.ndarray) -> float:
        sight = LineOfSight(camera, occ, cfg.seat_hidden_cell_m, cfg.seat_hidden_voxel_height_m)
        return seat_support_share(centre, occ, cfg, sight)

    assert share(base, whole) == share(strict, whole) == pytest.approx(0.25)
    assert 0.0 < share(base, strip) < 0.1     # a strip of cells behind the strip
    assert share(strict, strip) == 0.0        # not most of the square: nothing hidden


def test_a_leg_and_a_back_alone_do_not_take_a_hidden_square_for_a_seat() -> None:
    """seat_hidden_min_parts: a chair behind a table (its seat hidden by the top) shows its
    back and its legs; a hypothesis of one leg and a back, no seat seen, is too little to
    take the hidden square for a seat (an open shelf's upright and a "back" on it that hid
    the square in a live run)."""
    chair = _chair_voxels()
    top = _grid((0.6, 1.4), (-0.5, 0.5), (0.70, 0.76), 0.02)
    behind_table = np.concatenate([chair[np.abs(chair[:, 2] - SEAT_H) > 0.1], top])
    camera = np.array([2.5, 0.0, 1.1])
    bare = chair_parts(0.0, 0.0, 0.0)
    bare["seat"] = []
    two = {**bare, "leg": bare["leg"][:1]}
    # A threshold two parts reach (the shipped one is reached with the learned weights).
    on = {**CHECKS, "required_part_types": ("back",), "seatless_over_clearance_min": -0.1,
          "seat_hidden_weight": 0.25, "vote_threshold": 1.5}
    assert len(verifier(**on).verify(as_estimates([two]), behind_table, camera)) == 1
    strict = {**on, "seat_hidden_min_parts": 3}
    assert verifier(**strict).verify(as_estimates([two]), behind_table, camera) == []
    assert len(verifier(**strict).verify(as_estimates([bare]), behind_table, camera)) == 1


def test_a_chair_mirrored_through_its_back_is_refused_when_its_seat_is_seen() -> None:
    """seat_hidden_mirror_check: a chair seen over a table, its seat in view; the square
    behind its back is hidden by the table's top. A hypothesis of the same back and two legs,
    facing the other way, would have its seat there, "hidden": refused, since the camera sees
    a seat on the back's other side. The chair seen from behind (its seat hidden, nothing on
    the camera's side of its back) is still verified."""
    top = _grid((0.6, 1.4), (-0.5, 0.5), (0.70, 0.76), 0.02)
    scene = np.concatenate([_chair_voxels(), top])
    camera = np.array([2.5, 0.0, 1.1])
    mirrored = chair_parts(-0.42, 0.0, math.pi)  # its back is the chair's back, x = -0.21
    mirrored["leg"] = [p for p in mirrored["leg"] if p[0] > -0.3]  # the chair's rear legs
    mirrored["seat"] = []
    parts = as_estimates([mirrored])
    checks = {**CHECKS, "required_part_types": ("back",), "seatless_over_clearance_min": -0.1,
              "seat_hidden_weight": 0.25}
    found = verifier(**checks).verify(parts, scene, camera)
    assert len(found) == 1 and found[0].position_m[0] < -0.3  # without the check: passes
    on = {**checks, "seat_hidden_mirror_check": True}
    assert verifier(**on).verify(parts, scene, camera) == []
    # The chair itself, seen over the table from behind its back (camera at -x): its seat
    # hidden by the top, nothing on the camera's side of the back: still a chair.
    chair = _chair_voxels()
    behind = np.concatenate([chair[np.abs(chair[:, 2] - SEAT_H) > 0.1],
                             _grid((-1.4, -0.6), (-0.5, 0.5), (0.70, 0.76), 0.02)])
    own = chair_parts(0.0, 0.0, 0.0)
    own["seat"] = []
    assert len(verifier(**on).verify(as_estimates([own]), behind, np.array([-2.5, 0.0, 1.1]))) == 1


def test_the_trace_names_what_stopped_each_hypothesis() -> None:
    """With ``trace`` a list, every examined hypothesis notes its outcome: a chair
    "verified"; the same parts without a back "no back within reach"; over voxels with
    nothing to sit on, the voxel check that failed. Off (None) by default: nothing noted."""
    v = verifier(**CHECKS)
    assert v.trace is None
    parts = as_estimates([chair_parts(0.0, 0.0, 0.0)])
    v.trace = []
    (chair,) = v.verify(parts, _chair_voxels())
    outcomes = [o for _, o in v.trace]
    assert "verified" in outcomes
    centre = next(c for c, o in v.trace if o == "verified")
    np.testing.assert_allclose(centre, chair.position_m)
    v.trace = []
    assert v.verify(as_estimates([chair_parts(0.0, 0.0, 0.0, back=False)]),
                    _chair_voxels()) == []
    assert "no back within reach" in [o for _, o in v.trace]
    assert "verified" not in [o for _, o in v.trace]
    no_seat = _chair_voxels()[np.abs(_chair_voxels()[:, 2] - SEAT_H) > 0.1]
    v.trace = []
    assert v.verify(parts, no_seat) == []
    assert "support" in [o for _, o in v.trace]


def test_the_seat_check_looks_a_step_above_and_below_the_hypothesis_height() -> None:
    """seat_support_height_search_m: a high seat (its plate at 0.52 m) under a hypothesis
    whose height came from legs and back (0.42 m) holds no voxel within seat_support_dz_m of
    it; one step of the search finds the plate. A plate two steps up is still not found."""
    plate = _grid((-0.2, 0.2), (-0.2, 0.2), (0.52, 0.53))
    centre = np.array([0.0, 0.0, 0.42])
    assert seat_support_share(centre, plate, VerifierConfig(**CHECKS)) == 0.0
    search = VerifierConfig(**CHECKS, seat_support_height_search_m=0.08)
    assert seat_support_share(centre, plate, search) == 1.0
    high = plate + np.array([0.0, 0.0, 0.17])
    assert seat_support_share(centre, high, search) == 0.0


def test_the_mirror_check_looks_farther_out_behind_the_back() -> None:
    """mirror_search_m: a hypothesis 0.1 m in front of a back at x = 0 mirrors to x = -0.1,
    at the back's foot; the seat standing behind the back (x from -0.55 to -0.15) fills two
    of the square's five columns. Searching 0.15 m farther out along the same line (steps of
    a cell, 6 cm) finds four."""
    seat = _grid((-0.55, -0.15), (-0.2, 0.2), (0.44, 0.46))
    centre, back = np.array([0.1, 0.0, SEAT_H]), np.array([0.0, 0.0, 0.65])
    near = mirrored_support(centre, back, seat, VerifierConfig(**CHECKS))
    far = mirrored_support(centre, back, seat, VerifierConfig(**CHECKS, mirror_search_m=0.15))
    assert near == pytest.approx(0.4) and far == pytest.approx(0.8)


def test_the_mirror_check_on_the_back_axis_finds_a_seat_beside_the_point_mirror() -> None:
    """mirror_on_back_axis: a back at the origin, its plane along y (0.4 m wide, 4 cm deep);
    a hypothesis 0.22 m in front of it and 0.3 m to the side (one leg pulled it there). The
    seat behind the back stands on the back's axis (x from -0.42 to -0.02, y within 0.2 m).
    Reflected through the back's centre, the hypothesis lands 0.3 m to the other side and
    one of its square's five columns holds seat; on the back's axis, all of them. A back as deep as
    it is wide has no plane: the point reflection again."""
    seat = _grid((-0.42, -0.02), (-0.2, 0.2), (0.44, 0.46))
    centre, back = np.array([0.22, 0.3, SEAT_H]), np.array([0.0, 0.0, 0.65])
    cfg = VerifierConfig(**CHECKS)
    normal = back_normal(np.array([0.04, 0.4, 0.4]), 0.0, cfg.tangential_min_elongation)
    np.testing.assert_allclose(np.abs(normal), [1.0, 0.0], atol=1e-12)
    # The same back described the other way round (its box turned a quarter): the same plane.
    turned = back_normal(np.array([0.4, 0.04, 0.4]), 0.5 * np.pi, cfg.tangential_min_elongation)
    np.testing.assert_allclose(np.abs(turned), [1.0, 0.0], atol=1e-12)
    point = mirrored_support(centre, back, seat, cfg)
    axis = mirrored_support(centre, back, seat, cfg, normal)
    assert point == pytest.approx(0.2) and axis == pytest.approx(1.0)
    assert back_normal(np.array([0.3, 0.3, 0.4]), 0.0, cfg.tangential_min_elongation) is None



def test_a_hypothesis_beyond_max_verify_range_is_not_examined() -> None:
    """max_verify_range_m: a chair 7 m from the camera (horizontally) is not examined at 6.5
    (the trace says why); 6 m away, or with the limit off, or without a camera position, it
    is verified."""
    parts = as_estimates([chair_parts(7.0, 0.0, 0.0)])
    far = verifier(max_verify_range_m=6.5)
    far.trace = []
    assert far.verify(parts, None, np.array([0.0, 0.0, 1.1])) == []
    assert "beyond range" in [o for _, o in far.trace]
    assert "verified" not in [o for _, o in far.trace]
    assert len(far.verify(parts, None, np.array([1.0, 0.0, 1.1]))) == 1
    assert len(far.verify(parts)) == 1
    assert len(verifier().verify(parts, None, np.array([0.0, 0.0, 1.1]))) == 1
