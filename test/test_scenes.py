"""Scenes and furniture designs: build, no overlaps, part boxes on their solids, splits."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from chair_perception.core.ground_truth import PartBox
from chair_perception.core.scenes import (
    CHAIR_DESIGNS,
    CHAIR_GENERATORS,
    DISTRACTOR_GENERATORS,
    HELDOUT_DESIGNS,
    SCENE_NAMES,
    TRAIN_DESIGNS,
    Footprint,
    build_scene,
    place,
    resolve_designs,
)

SEEDS = range(4)


def test_scene_names() -> None:
    assert set(SCENE_NAMES) == {"single_chair", "cafeteria", "dining_set", "office",
                                "no_chair", "random"}
    with pytest.raises(ValueError, match="unknown scene"):
        build_scene("garden", np.random.default_rng(0))


@pytest.mark.parametrize("name", SCENE_NAMES)
def test_every_scene_builds_without_overlaps(name: str) -> None:
    for seed in SEEDS:
        scene = build_scene(name, np.random.default_rng(seed))
        kinds = [o.kind for o in scene.objects]
        assert [o.object_id for o in scene.objects] == list(range(len(kinds)))
        if name == "no_chair":
            assert "chair" not in kinds and "stool" in kinds and "coffee_table" in kinds
        elif name == "cafeteria":
            assert sorted(kinds) == ["chair", "chair", "coffee_table", "table"]
        elif name == "single_chair":
            assert kinds == ["chair"]
        elif name == "dining_set":
            assert kinds.count("table") == 1 and kinds.count("chair") >= 4
        else:
            assert "chair" in kinds
        for a, b in itertools.combinations(scene.furniture, 2):
            pair = (a.truth.object_id, b.truth.object_id)
            if pair in scene.overlap_exempt:
                continue
            assert not a.footprint.overlaps(b.footprint), (name, seed, pair)
        half = np.asarray(scene.room_half_m)
        for f in scene.furniture:
            assert np.all(np.abs(f.footprint.corners() - scene.room_center_xy) <= half)
            assert all(s.object_id == f.truth.object_id for s in f.solids)
        # The robot starts clear of the furniture.
        start = np.array(scene.start_pose[:2])
        assert min(fp.distance_to(start)[0] for fp in scene.footprints) > 0.8


def test_pushed_in_chairs_are_under_the_table() -> None:
    scene = build_scene("dining_set", np.random.default_rng(1))
    assert scene.overlap_exempt  # at least one chair reaches under the top
    table = scene.objects[0]
    for a, b in scene.overlap_exempt:
        assert table.object_id in (a, b)


def test_footprint_overlap_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.linspace(-2, 2, 161), np.linspace(-2, 2, 161)), -1)
    grid = grid.reshape(-1, 2)
    for _ in range(30):
        a = Footprint(tuple(rng.uniform(-0.5, 0.5, 2)), tuple(rng.uniform(0.1, 0.6, 2)),
                      rng.uniform(-3, 3))
        b = Footprint(tuple(rng.uniform(-0.5, 0.5, 2)), tuple(rng.uniform(0.1, 0.6, 2)),
                      rng.uniform(-3, 3))
        both = (a.distance_to(grid) == 0) & (b.distance_to(grid) == 0)
        if both.any():
            assert a.overlaps(b)
        elif min(a.distance_to(b.corners()).min(), b.distance_to(a.corners()).min()) > 0.05:
            assert not a.overlaps(b)


def _inside_some(points: np.ndarray, solids) -> np.ndarray:
    inside = np.zeros(len(points), bool)
    for s in solids:
        inside |= s.contains(points, 1e-6)
    return inside


@pytest.mark.parametrize("design", CHAIR_DESIGNS)
def test_chair_design_ground_truth(design: str) -> None:
    for seed in range(3):
        rng = np.random.default_rng(seed)
        yaw = rng.uniform(-math.pi, math.pi)
        chair = place(CHAIR_GENERATORS[design](rng), 1.0, -2.0, yaw, 7)
        truth = chair.truth
        assert truth.kind == "chair" and truth.design == design
        legs, seats, backs = (truth.parts_of(p) for p in ("leg", "seat", "back"))
        assert len(seats) == 1 and len(backs) == 1
        assert len(legs) in (1, 2, 4)
        seat = seats[0]
        np.testing.assert_allclose(truth.position_m, seat.center_m)
        assert 0.33 <= seat.center_m[2] <= 0.50
        assert 0.36 <= seat.size_m[1] <= 0.60 and 0.36 <= seat.size_m[0] <= 0.62
        assert seat.yaw_rad == pytest.approx(truth.yaw_rad)
        # The back is above the seat and behind it (the sitter faces +x of the chair).
        back = backs[0]
        rel = back.center_m - seat.center_m
        forward = np.array([math.cos(truth.yaw_rad), math.sin(truth.yaw_rad)])
        assert rel[2] > 0.15 and rel[:2] @ forward < -0.1
        for leg in legs:
            assert leg.yaw_rad == 0.0
            # A leg box reaches (nearly) the floor and its centre lies in the leg solid.
            assert leg.center_m[2] - 0.5 * leg.size_m[2] < 0.1
            assert _inside_some(leg.center_m[None], chair.solids)[0]
        # Part boxes hold points of the solids: sample inside each box, some are solid.
        for part in truth.parts:
            pts = part.center_m + (np.random.default_rng(1).uniform(-0.5, 0.5, (400, 3))
                                   * part.size_m) @ _rot(part).T
            assert part.contains(pts).all()
            assert _inside_some(pts, chair.solids).mean() > 0.02, (design, part.part_type)


def _rot(part: PartBox) -> np.ndarray:
    c, s = math.cos(part.yaw_rad), math.sin(part.yaw_rad)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


@pytest.mark.parametrize("kind", list(DISTRACTOR_GENERATORS))
def test_distractors_have_parts(kind: str) -> None:
    a = place(DISTRACTOR_GENERATORS[kind](np.random.default_rng(2)), 0.0, 0.0, 0.3, 0)
    assert a.truth.kind != "chair" and a.truth.parts
    if a.truth.kind == "table":
        plate = a.truth.parts_of("plate")[0]
        assert 0.72 <= plate.center_m[2] + 0.5 * plate.size_m[2] <= 0.76 + 1e-9
        assert a.truth.parts_of("leg")
    if a.truth.kind == "coffee_table":
        assert 0.3 <= a.truth.position_m[2] <= 0.45
    if a.truth.kind == "stool":
        assert not a.truth.parts_of("back") and len(a.truth.parts_of("leg")) >= 3


def test_design_split_is_disjoint_and_complete() -> None:
    assert set(TRAIN_DESIGNS).isdisjoint(HELDOUT_DESIGNS)
    assert set(TRAIN_DESIGNS) | set(HELDOUT_DESIGNS) == set(CHAIR_DESIGNS)
    assert len(HELDOUT_DESIGNS) >= 3 and len(TRAIN_DESIGNS) >= 5
    assert resolve_designs("train") == TRAIN_DESIGNS
    assert resolve_designs(["windsor"]) == ("chair/windsor",)
    with pytest.raises(ValueError, match="unknown chair design"):
        resolve_designs(["throne"])
    for seed in range(6):
        scene = build_scene("random", np.random.default_rng(seed), designs="heldout")
        assert all(o.design in HELDOUT_DESIGNS for o in scene.objects if o.kind == "chair")


def test_random_scene_is_deterministic() -> None:
    a = build_scene("random", np.random.default_rng(42))
    b = build_scene("random", np.random.default_rng(42))
    c = build_scene("random", np.random.default_rng(43))
    np.testing.assert_array_equal(a.packed(), b.packed())
    assert a.packed().shape != c.packed().shape or not np.array_equal(a.packed(), c.packed())
    assert [o.to_json() for o in a.objects] == [o.to_json() for o in b.objects]
