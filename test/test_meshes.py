"""Furniture from mesh files: OBJ reading, the triangles' ray cast against the box it spans,
the packed bounds, the furniture frame and the seat centre, a mesh scene end to end."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chair_perception.core import meshes
from chair_perception.core.camera import CameraModel, _cast_kernel, _cull
from chair_perception.core.scenes import (
    BOUND,
    LEAF_BOUND,
    TRIANGLE,
    TRIANGLES_PER_BOUND,
    make_box,
    make_plane,
    make_sphere,
    make_triangle,
    pack_solids,
    rotation_y,
    rotation_z,
    scene_of_furniture,
)
from chair_perception.core.simulation import SimConfig, Simulator

IDENTITY = np.eye(4)
#: Box corners by bits (x, y, z) as Solid.surface_samples gives them; the six faces.
QUADS = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))


def box_obj(lo, hi, first: int = 1) -> tuple[list[str], list[str]]:
    """OBJ lines (vertices, quad faces) of an axis-aligned box."""
    corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    v = [f"v {x} {y} {z}" for x, y, z in corners]
    f = ["f " + " ".join(f"{first + i}/1/1" for i in q) for q in QUADS]
    return v, f


def chair_obj(path, glass: bool = False) -> None:
    """A simple chair as a Sweet Home 3D model: y up, its front towards +z, centimetres;
    40 cm wide (x), 36 deep (z), four 4 cm legs, a 45 cm high seat, a back on the -z side,
    one arm, on the sitter's right (-x, facing +z), and with ``glass`` a pane in front."""
    vs, fs = [], []
    parts = [((sx, 0, sz), (sx + 4, 45, sz + 4)) for sx in (-20, 16) for sz in (-18, 14)]
    parts += [((-20, 45, -18), (20, 49, 18)), ((-20, 49, -18), (20, 90, -15)),
              ((-20, 60, -15), (-17, 64, 14))]
    for lo, hi in parts:
        v, f = box_obj(lo, hi, len(vs) + 1)
        vs += v
        fs += f
    lines = ["mtllib chair.mtl", "usemtl wood", *vs, *fs]
    mtl = ["newmtl wood", "Kd 0.5 0.4 0.3", "d 1.0", "newmtl glass", "d 0.2"]
    if glass:
        v, f = box_obj((-20, 0, 30), (20, 60, 31), len(vs) + 1)
        lines += [*v, "usemtl glass", *f]
    path.write_text("\n".join(lines) + "\n")
    (path.parent / "chair.mtl").write_text("\n".join(mtl) + "\n")


def test_triangles_of_a_box_cast_as_the_box() -> None:
    cam = CameraModel(width=60, height=45)
    box = make_box((0.2, -0.1, 3.0), (0.8, 0.6, 0.5), rotation_z(0.4) @ rotation_y(0.3),
                   reflectance=0.7)
    c = box.surface_samples()
    tris = [make_triangle(c[q[0]], c[q[k]], c[q[k + 1]], 0.7) for q in QUADS for k in (1, 2)]
    want = cam.cast(pack_solids([box]), IDENTITY)
    got = cam.cast(pack_solids([t.with_object(4) for t in tris]), IDENTITY)
    assert want.hit.sum() > 200
    np.testing.assert_array_equal(got.hit, want.hit)
    np.testing.assert_allclose(got.range_m[got.hit], want.range_m[want.hit], atol=1e-9)
    np.testing.assert_allclose(got.cos_incidence[got.hit], want.cos_incidence[want.hit],
                               atol=1e-9)
    assert set(np.unique(got.object_id[got.hit])) == {4}
    assert np.all(got.reflectance[got.hit] == 0.7)


def _mixed_solids(seed: int) -> list:
    """A plane, and runs of small triangles of two objects (one in front of a camera at the
    origin looking along +z, one behind it) with a sphere and a box between the runs."""
    rng = np.random.default_rng(seed)
    solids = [make_plane((0, 0, 6), (0, 0, -1))]
    for run, n in enumerate((1, 120, 37, 70)):
        sign = 1 if run % 2 == 0 else -1
        for _ in range(n):
            p = rng.uniform([-1, -1, 2], [1, 1, 4]) * sign
            solids.append(make_triangle(p, p + rng.normal(0, 0.15, 3),
                                        p + rng.normal(0, 0.15, 3)).with_object(run % 2))
        solids += [make_sphere(rng.uniform([-1, -1, 2], [1, 1, 4]), 0.1),
                   make_box(rng.uniform([-1, -1, 2], [1, 1, 4]), (0.2, 0.3, 0.1))]
    return solids


def _held(packed: np.ndarray, i: int) -> np.ndarray:
    return packed[i + 1:i + 1 + int(packed[i, 19])]


def _corners(rows: np.ndarray) -> np.ndarray:
    return np.stack([rows[:, 1:4] + rows[:, 4 + a:13:3] for a in range(3)], 1).reshape(-1, 3)


def test_triangles_pack_under_bounds_that_hold_them_and_cull_as_one() -> None:
    packed = pack_solids(_mixed_solids(3))
    kinds = packed[:, 0]
    assert (kinds == TRIANGLE).sum() == 228
    outer = np.nonzero(kinds == BOUND)[0]
    assert len(outer) == 4  # one a run of one object's triangles
    for h in outer:
        rows = _held(packed, h)
        assert np.all(np.isin(rows[:, 0], (LEAF_BOUND, TRIANGLE)))
        assert np.all(rows[:, 18] == packed[h, 18])
        tri = rows[rows[:, 0] == TRIANGLE]
        assert np.linalg.norm(_corners(tri) - packed[h, 1:4], axis=1).max() \
            <= packed[h, 16] + 1e-12
        i = 0
        while i < len(rows):  # leaf after leaf, each with its own triangles
            assert rows[i, 0] == LEAF_BOUND
            leaf = _held(rows, i)
            assert 1 <= len(leaf) <= TRIANGLES_PER_BOUND and np.all(leaf[:, 0] == TRIANGLE)
            assert np.linalg.norm(_corners(leaf) - rows[i, 1:4], axis=1).max() \
                <= rows[i, 16] + 1e-12
            i += 1 + len(leaf)
    # The frustum cull keeps each bound with all it holds, and drops what is behind.
    kept = _cull(packed, IDENTITY, CameraModel())
    i = 0
    while i < len(kept):
        assert kept[i, 0] not in (TRIANGLE, LEAF_BOUND)
        i += 1 + (len(_held(kept, i)) if kept[i, 0] == BOUND else 0)
    assert set(kept[kept[:, 0] == TRIANGLE, 18].tolist()) == {0}
    assert (kept[:, 0] == TRIANGLE).sum() == 1 + 37


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bounds_change_no_pixel_against_every_triangle_tested(seed: int) -> None:
    """The kernel with the bound rows (skipping what a missed sphere holds) against the same
    rows without them (every triangle tested), from poses that see all, part or none."""
    cam = CameraModel(width=64, height=48)
    packed = pack_solids(_mixed_solids(seed))
    flat = packed[~np.isin(packed[:, 0], (BOUND, LEAF_BOUND))]
    dirs = cam.ray_directions().reshape(-1, 3)
    seen = 0
    for yaw in (0.0, 0.4, 1.2, math.pi):
        rot = rotation_y(yaw)
        d = np.ascontiguousarray(dirs @ rot.T)
        origin = np.array([0.3 * yaw, -0.2, 0.1 * yaw])
        t1, i1, c1 = _cast_kernel(origin, d, packed, 20.0)
        t2, i2, c2 = _cast_kernel(origin, d, flat, 20.0)
        hit = np.isfinite(t1)
        np.testing.assert_array_equal(hit, np.isfinite(t2))
        np.testing.assert_array_equal(packed[i1[hit], 18], flat[i2[hit], 18])
        np.testing.assert_array_equal(t1[hit], t2[hit])
        np.testing.assert_array_equal(c1[hit], c2[hit])
        seen += int(np.any(packed[i1[hit], 0] == TRIANGLE))
    assert seen >= 2  # the triangles in front, and those behind when turned round


def test_a_ray_through_a_bound_finds_the_nearest_triangle_behind_another_object() -> None:
    cam = CameraModel(width=21, height=21)
    near = make_triangle((-1, -1, 2.0), (1, -1, 2.0), (0, 1.5, 2.0)).with_object(1)
    far = make_triangle((-1, -1, 3.0), (1, -1, 3.0), (0, 1.5, 3.0)).with_object(2)
    for order in ([far, near], [near, far]):
        hits = cam.cast(pack_solids(order), IDENTITY)
        assert hits.object_id[10, 10] == 1
        assert hits.range_m[10, 10] == pytest.approx(2.0)


def test_read_obj_splits_polygons_and_marks_glass(tmp_path) -> None:
    path = tmp_path / "chair.obj"
    chair_obj(path, glass=True)
    mesh = meshes.read_obj(path)
    assert len(mesh.triangles) == 8 * 6 * 2  # eight boxes of six quads, the pane's two
    assert mesh.opaque.sum() == 7 * 6 * 2  # the pane is glass: not seen ...
    assert len(meshes.mesh_solids(mesh)) == 7 * 6 * 2
    lo, hi = mesh.bounds()  # ... but part of the model's size
    np.testing.assert_allclose(lo, (-20, 0, -18))
    np.testing.assert_allclose(hi, (20, 90, 31))
    sized = meshes.normalised(mesh, (0.40, 0.49, 0.90))
    lo, hi = sized.bounds()
    np.testing.assert_allclose(hi - lo, (0.49, 0.40, 0.90), atol=1e-12)


def test_a_concave_polygon_is_not_filled_in(tmp_path) -> None:
    """An L-shaped face listed from a corner whose fan would cover the L's missing square."""
    path = tmp_path / "l.obj"
    corners = [(2, 1), (1, 1), (1, 2), (0, 2), (0, 0), (2, 0)]
    path.write_text("".join(f"v {x} {y} 0\n" for x, y in corners) + "f 1 2 3 4 5 6\n")
    mesh = meshes.read_obj(path)
    c = mesh.corners
    area = 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    assert len(mesh.triangles) == 4 and area.sum() == pytest.approx(3.0)
    assert np.all(area > 0)
    # No triangle covers the missing square's centre (1.5, 1.5).
    cam = CameraModel(width=5, height=5, hfov_deg=1.0, vfov_deg=1.0)
    T = np.eye(4)
    T[:3, 3] = (1.5, 1.5, -3.0)
    assert not cam.cast(pack_solids(meshes.mesh_solids(mesh)), T).hit.any()
    T[:3, 3] = (0.5, 1.5, -3.0)
    assert cam.cast(pack_solids(meshes.mesh_solids(mesh)), T).hit.all()


@pytest.mark.parametrize("text, error", [
    ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", "refers to vertex 3 of 2"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no opaque face"),
    ("v 0 0\n", "bad.obj:1: cannot read"),
    ("v 0 0 0\nf 1 x 1\n", "bad.obj:2: cannot read"),
    ("mtllib m.mtl\nusemtl glass\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "no opaque face"),
])
def test_read_obj_refuses_broken_files(tmp_path, text: str, error: str) -> None:
    path = tmp_path / "bad.obj"
    path.write_text(text)
    (tmp_path / "M.MTL").write_text("newmtl glass\nd 0.1\n")  # found whatever its case
    with pytest.raises(ValueError, match=error):
        meshes.read_obj(path)


def test_normalised_model_is_sized_on_the_floor_facing_x_with_its_seat_centre(tmp_path):
    path = tmp_path / "chair.obj"
    chair_obj(path)
    mesh = meshes.normalised(meshes.read_obj(path), (0.40, 0.36, 0.90))
    lo, hi = mesh.bounds()  # width across (y), depth front to back (x)
    np.testing.assert_allclose(lo, (-0.18, -0.2, 0.0), atol=1e-12)
    np.testing.assert_allclose(hi, (0.18, 0.2, 0.9), atol=1e-12)
    # The back (model -z) is behind the seat: at -x in the furniture frame.
    back = mesh.vertices[mesh.vertices[:, 2] > 0.66]
    assert np.all(back[:, 0] < -0.14)
    assert meshes.chair_faces_front(mesh, 0.49)
    # Not mirrored: the arm on the sitter's right (model -x) is on the right of a sitter
    # facing +x (y < 0).
    arm = mesh.vertices[(mesh.vertices[:, 2] > 0.59) & (mesh.vertices[:, 2] < 0.65)]
    assert np.all(arm[:, 1] < -0.16)
    # The seat's top is at 49 cm; its centre 2 cm under it, at the middle of the seat.
    centre = meshes.seat_centre(mesh, 0.49)  # (the back's foot at 49 cm pulls it 1 cm back)
    np.testing.assert_allclose(centre, (0.0, 0.0, 0.47), atol=0.015)
    assert centre[2] == pytest.approx(0.47)
    # The seat's underside at 45 cm, as large as its top, is not taken for it.
    assert meshes.seat_centre(mesh, 0.47)[2] == pytest.approx(0.47)
    np.testing.assert_allclose(meshes.seat_centre(mesh), centre, atol=1e-9)
    # A catalogue rotation is applied before the sizing: a model lying on its back.
    lying = meshes.read_obj(path).transformed(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]))
    upright = meshes.normalised(lying, (0.40, 0.36, 0.90),
                                np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]))
    np.testing.assert_allclose(upright.vertices, mesh.vertices, atol=1e-12)
    with pytest.raises(ValueError, match="cannot be sized"):
        meshes.normalised(meshes.read_obj(path), (0.4, 0.0, 0.9))
    with pytest.raises(ValueError, match="must differ"):
        meshes.normalised(meshes.read_obj(path), (0.4, 0.4, 0.9), up_axis="z", front_axis="z")


def test_a_mesh_chair_is_seen_and_in_view_in_a_simulated_room(tmp_path) -> None:
    path = tmp_path / "chair.obj"
    chair_obj(path)
    mesh = meshes.normalised(meshes.read_obj(path), (0.40, 0.40, 0.90))
    chair = meshes.mesh_assembly(mesh, "chair", "mesh/test", seat_height_m=0.49)
    table = meshes.mesh_assembly(meshes.normalised(meshes.read_obj(path), (1.0, 0.8, 0.75)),
                                 "table", "mesh/table")
    scene = scene_of_furniture("mesh", np.random.default_rng(1), [chair, chair], table)
    kinds = [o.kind for o in scene.objects]
    assert kinds.count("table") == 1 and kinds.count("chair") >= 1
    chair_truth = next(o for o in scene.objects if o.kind == "chair")
    assert chair_truth.position_m[2] == pytest.approx(0.47)
    assert chair_truth.parts == ()
    # Each chair faces the table (its yaw points at it, within the layout's jitter).
    t = next(o for o in scene.objects if o.kind == "table")
    for o in scene.objects:
        if o.kind == "chair":
            dx, dy = t.position_m[:2] - o.position_m[:2]
            to_table = math.atan2(dy, dx)
            assert abs(math.remainder(o.yaw_rad - to_table, 2 * math.pi)) < 0.35
    exact = CameraModel().with_noise(0.0, ideal=True)
    sim = Simulator(scene, exact, rng=np.random.default_rng(0), config=SimConfig(duration_s=2.0))
    frame = sim.frame(0)
    assert t.object_id in frame.in_view
    # The pixels of each piece lie on it (an exact camera): inside its placed footprint,
    # from the floor to its top.
    T = frame.true_T_world_base @ sim.T_base_optical
    pts = frame.points_optical.reshape(-1, 3).astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    ids = frame.object_ids.reshape(-1)
    for f in scene.furniture:
        mine = pts[(ids == f.truth.object_id) & np.isfinite(pts).all(1)]
        if f.truth.object_id not in frame.in_view:
            continue
        assert len(mine) > 20
        assert f.footprint.distance_to(mine[:, :2]).max() < 1e-4
        assert -1e-4 < mine[:, 2].min() and mine[:, 2].max() < 0.9001


def test_furniture_scenes_script_makes_recordings_from_a_library(tmp_path, capsys,
                                                                  monkeypatch) -> None:
    """scripts/furniture_scenes.py on a two-model Sweet Home 3D library: the chair and the
    table are taken, the armchair and the table tennis table are not; the recordings hold
    the mesh chairs in their ground truth, and detect reads them."""
    import importlib.util
    import json
    import sys
    import zipfile
    from pathlib import Path

    from chair_perception.core.ground_truth import load_ground_truth

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("furniture_scenes",
                                                  root / "scripts" / "furniture_scenes.py")
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    monkeypatch.setitem(sys.modules, "furniture_scenes", mod)  # its dataclass needs it
    spec.loader.exec_module(mod)
    chair_obj(tmp_path / "chair.obj")
    catalogue = "\n".join([
        "name#1=Chair", "model#1=/lib/chair/chair.obj", "width#1=42", "depth#1=44",
        "height#1=90", "dropOnTopElevation#1=49",
        "name#2=Table", "model#2=/lib/chair/chair.obj", "width#2=120", "depth#2=80",
        "height#2=75",
        "name#3=Armchair", "model#3=/lib/chair/chair.obj", "width#3=60", "depth#3=60",
        "height#3=90", "dropOnTopElevation#3=45",
        "name#4=Table tennis", "model#4=/lib/chair/chair.obj", "width#4=270",
        "depth#4=150", "height#4=76",
    ]) + "\n"
    lib = tmp_path / "Test.sh3f"
    with zipfile.ZipFile(lib, "w") as z:
        z.writestr("PluginFurnitureCatalog.properties", catalogue)
        z.write(tmp_path / "chair.obj", "lib/chair/chair.obj")
        z.write(tmp_path / "chair.mtl", "lib/chair/chair.mtl")
    assert mod.main([str(lib), "--list"]) == 0
    listed = capsys.readouterr().out.split("\n")
    assert [line.split()[0] for line in listed if line] == ["chair", "table"]
    # A broken model is left out with a warning; chairs alone (no table, no stool) do.
    broken = tmp_path / "Broken.sh3f"
    with zipfile.ZipFile(broken, "w") as z:
        z.writestr("PluginFurnitureCatalog.properties", catalogue.replace(
            "name#2=Table", "name#2=Bench").replace("#4=", "#9=") + "\n".join([
                "name#5=Chair", "model#5=/lib/bad.obj", "width#5=42", "depth#5=44",
                "height#5=90", "dropOnTopElevation#5=49"]) + "\n")
        z.write(tmp_path / "chair.obj", "lib/chair/chair.obj")
        z.writestr("lib/bad.obj", "v 0 0 0\n")
    assert mod.main([str(broken), "--out", str(tmp_path / "alone"), "--scenes", "2",
                     "--frames", "1"]) == 0
    assert "Broken#5 (Chair) left out" in capsys.readouterr().err
    out = tmp_path / "out"
    assert mod.main([str(lib), "--out", str(out), "--scenes", "2", "--frames", "3"]) == 0
    index = json.loads((out / "furniture_scenes.json").read_text())
    assert [e["name"] for e in index["entries"]] == ["mesh_00", "mesh_01"]
    gt = load_ground_truth(out / "mesh_01" / "ground_truth.json")
    kinds = sorted(o.kind for o in gt.objects)
    assert "table" in kinds and "chair" in kinds and len(gt.frames) == 3
    assert {o.design for o in gt.objects if o.kind == "chair"} == {"mesh/Test#1"}
    from chair_perception.tools.cli import main as cli

    assert cli(["detect", str(out / "mesh_01"), "-o", str(tmp_path / "d.jsonl")]) == 0
    assert len((tmp_path / "d.jsonl").read_text().splitlines()) == 3
    # No part boxes to score the part filters against: said, not scored as all false.
    capsys.readouterr()
    assert cli(["evaluate-parts", str(out / "mesh_01")]) == 2
    assert "without part boxes" in capsys.readouterr().err
