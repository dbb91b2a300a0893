"""Implicit shape model: learning from ground truth, JSON round trip, ring symmetry."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest

from chair_perception.core.shape_model import (
    FORMAT_TAG,
    PartModel,
    ShapeModel,
    learn_shape_model,
)
from chair_perception.errors import ModelError


@dataclass(frozen=True)
class Box:
    part_type: str
    center_m: np.ndarray
    size_m: np.ndarray
    yaw_rad: float


@dataclass(frozen=True)
class Truth:
    object_id: int
    kind: str
    design: str
    position_m: np.ndarray
    yaw_rad: float
    parts: tuple[Box, ...]


def make_chair(rng: np.random.Generator, i: int, *, half: float, seat_h: float,
               back_dist: float, back_dz: float) -> Truth:
    """A chair in the world: four legs at (±half, ±half), a seat, a back behind the sitter."""
    yaw = float(rng.uniform(-math.pi, math.pi))
    c = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), seat_h])
    r = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])

    def world(local_xy: tuple[float, float], z: float) -> np.ndarray:
        xy = c[:2] + r @ np.asarray(local_xy)
        return np.array([xy[0], xy[1], z])

    legs = tuple(
        Box("leg", world((sx * half, sy * half), seat_h / 2), np.array([0.03, 0.03, seat_h]), 0.0)
        for sx in (-1, 1) for sy in (-1, 1)
    )
    seat = Box("seat", world((0.0, 0.0), seat_h), np.array([0.42, 0.42, 0.03]), yaw)
    back = Box("back", world((-back_dist, 0.0), seat_h + back_dz),
               np.array([0.03, 0.40, 0.40]), yaw)
    return Truth(i, "chair", "chair/test", c, yaw, (*legs, seat, back))


def chairs(n: int, seed: int = 0) -> list[Truth]:
    rng = np.random.default_rng(seed)
    return [make_chair(rng, i, half=float(rng.uniform(0.17, 0.21)),
                       seat_h=float(rng.uniform(0.43, 0.47)), back_dist=0.2, back_dz=0.3)
            for i in range(n)]


def test_learning_recovers_offsets() -> None:
    objs = chairs(60)
    table = Truth(99, "table", "table/x", np.array([0.0, 0.0, 0.72]), 0.0,
                  (Box("plate", np.array([0.0, 0.0, 0.72]), np.array([1, 1, 0.03]), 0.0),))
    model = learn_shape_model([*objs, table])
    assert model.chairs == 60
    assert set(model.part_types) == {"leg", "seat", "back"}
    leg, seat, back = model["leg"], model["seat"], model["back"]
    # Oracle: the offsets computed directly.
    halves = []
    dzs = []
    for o in objs:
        for p in o.parts:
            if p.part_type == "leg":
                d = p.center_m - o.position_m
                halves.append(math.hypot(d[0], d[1]))
                dzs.append(d[2])
    assert leg.radial_mean_m == pytest.approx(np.mean(halves), abs=1e-9)
    assert leg.radial_std_m == pytest.approx(max(0.01, np.std(halves)), abs=1e-9)
    assert leg.dz_mean_m == pytest.approx(np.mean(dzs), abs=1e-9)
    assert leg.count_max == 4 and leg.count_mean == pytest.approx(4.0)
    assert seat.radial_mean_m == pytest.approx(0.0, abs=1e-9)
    assert seat.dz_mean_m == pytest.approx(0.0, abs=1e-9)
    assert back.radial_mean_m == pytest.approx(0.2, abs=1e-9)
    assert back.dz_mean_m == pytest.approx(0.3, abs=1e-9)
    # Directions relative to the heading: back behind the sitter, legs in a square.
    assert back.direction_harmonic == 1
    assert abs(math.remainder(back.direction_mean_rad - math.pi, 2 * math.pi)) < 1e-6
    assert back.direction_resultant == pytest.approx(1.0, abs=1e-6)
    assert leg.direction_harmonic == 4
    assert leg.direction_resultant > 0.95
    # Sizes sorted: x is the longer horizontal side.
    assert back.size_m[0] == pytest.approx(0.40) and back.size_m[1] == pytest.approx(0.03)


def test_json_round_trip(tmp_path) -> None:
    model = learn_shape_model(chairs(10))
    path = tmp_path / "shape.json"
    model.save(path)
    data = json.loads(path.read_text())
    assert data["format"] == FORMAT_TAG
    assert "numpy" in data["versions"]
    back = ShapeModel.load(path)
    assert back.part_types == model.part_types
    for t in model.part_types:
        assert back[t] == model[t]


@pytest.mark.parametrize(
    "text",
    ["not json", "[]", '{"format": "other"}',
     '{"format": "chair_perception/shape_model", "format_version": 99, "parts": []}',
     '{"format": "chair_perception/shape_model", "format_version": 1, "parts": []}',
     '{"format": "chair_perception/shape_model", "format_version": 1, "parts": '
     '[{"part_type": "leg"}]}',
     '{"format": "chair_perception/shape_model", "format_version": 1, "parts": '
     '[{"part_type": "leg", "radial_mean_m": 0.2, "radial_std_m": -1, "dz_mean_m": 0, '
     '"dz_std_m": 0.1, "size_m": [1, 1, 1]}]}'],
)
def test_bad_files_raise_model_error(tmp_path, text: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ModelError):
        ShapeModel.load(path)


def test_missing_file_and_no_chairs(tmp_path) -> None:
    with pytest.raises(ModelError):
        ShapeModel.load(tmp_path / "nope.json")
    with pytest.raises(ModelError):
        learn_shape_model([])
    with pytest.raises(ModelError):
        learn_shape_model(chairs(3), part_types=("leg", "armrest"))


def test_votes_are_ring_symmetric() -> None:
    """Rotating the chair (parts and candidate centres) about z leaves every vote unchanged."""
    model = learn_shape_model(chairs(30))
    rng = np.random.default_rng(3)
    obj = chairs(1, seed=11)[0]
    centres = obj.position_m + rng.normal(0, 0.1, (50, 3))
    std = np.array([0.02, 0.03, 0.05])
    for angle in (0.3, 1.7, -2.5):
        c, s = math.cos(angle), math.sin(angle)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        pivot = np.array([1.0, -2.0, 0.0])
        for p in obj.parts:
            m = model[p.part_type]
            v0 = m.vote(centres, p.center_m, std)
            v1 = m.vote((centres - pivot) @ rot.T + pivot, rot @ (p.center_m - pivot) + pivot,
                        std)
            np.testing.assert_allclose(v0, v1, rtol=1e-9, atol=1e-12)


def test_vote_peak_and_inflation() -> None:
    m = PartModel("leg", radial_mean_m=0.2, radial_std_m=0.02, dz_mean_m=-0.2, dz_std_m=0.03,
                  size_m=(0.03, 0.03, 0.4))
    part = np.array([1.0, 1.0, 0.25])
    on_ring = np.array([[1.2, 1.0, 0.45], [1.0, 0.8, 0.45]])
    np.testing.assert_allclose(m.vote(on_ring, part), 1.0)
    off = np.array([1.25, 1.0, 0.45])
    assert m.vote(off, part, np.array([0.05, 0.05, 0.0])) > m.vote(off, part)
    # Analytic value: one sigma off radially -> exp(-1/2).
    assert m.vote(np.array([1.22, 1.0, 0.45]), part) == pytest.approx(math.exp(-0.5))


def test_central_posts_and_corner_legs_become_two_rings() -> None:
    objs = chairs(40)
    rng = np.random.default_rng(2)
    posts = []
    for i in range(10):  # office-like chairs: one central post, seat, back
        c = make_chair(rng, 100 + i, half=0.2, seat_h=0.45, back_dist=0.22, back_dz=0.28)
        post = Box("leg", c.position_m - np.array([0, 0, 0.22]), np.array([0.06, 0.06, 0.3]),
                   0.0)
        posts.append(Truth(c.object_id, "chair", "chair/office", c.position_m, c.yaw_rad,
                           (post, *[p for p in c.parts if p.part_type != "leg"])))
    leg = learn_shape_model([*objs, *posts])["leg"]
    assert len(leg.rings) == 2
    assert leg.rings[0].radial_mean_m == pytest.approx(0.0, abs=1e-9)
    assert leg.rings[0].share == pytest.approx(10 / 170)
    assert leg.rings[1].radial_mean_m > 0.2
    # A post votes fully for the centre above it, a corner leg for its ring.
    centre = posts[0].position_m
    assert leg.vote(centre, posts[0].parts[0].center_m) == pytest.approx(1.0, abs=0.05)
    back = ShapeModel.from_json(json.loads(json.dumps(learn_shape_model(posts + objs).to_json())))
    assert back["leg"].rings == leg.rings
