"""Simulated recordings of rooms furnished with furniture models from a Sweet Home 3D library.

The built-in scenes are made of boxes, cylinders and spheres of our own chair designs. This
script furnishes the simulator's rooms with models a designer made (meshes: curved shells,
cushions, turned legs), as another simulator would render them, to measure the package on
chairs it was never built around. It reads Sweet Home 3D furniture libraries (``.sh3f``: a zip
of OBJ models and a catalogue of their sizes; Debian ships free ones in the package
``sweethome3d-furniture``, under ``/usr/share/sweethome3d/furniture``):

    .venv/bin/python scripts/furniture_scenes.py LIB.sh3f [LIB.sh3f ...] --out data/mesh \\
        [--scenes 12] [--seed 0] [--frames 150] [--noise-scale S] [--ideal] [--list]
    .venv/bin/chair-perception detect data/mesh/mesh_00 -o mesh_00.jsonl
    .venv/bin/chair-perception evaluate data/mesh

What is taken from a library, by the catalogue's names and sizes:
- chairs: a name with "chair" (not armchairs, deck, beach, relax, ryokan, wheel, baby,
  high or children's chairs, not an ottoman), a seat 0.38–0.56 m high (the catalogue's
  ``dropOnTopElevation``), 0.70–1.25 m tall, at most 0.70 m wide and 0.80 m deep;
  ``--armchairs`` adds armchairs of those sizes;
- tables: a name with "table" (not table tennis, football, pool, bedside, changing or
  dressing tables, not a fan or a tablet), 0.40–0.80 m high, at least 0.5 m across;
- stools: a name with "stool", 0.40–1.20 m high, at most 0.70 m across.

A model that cannot be read (no opaque face, no size, no seat) is left out with a warning.

Each scene draws its furniture with its own seed: one scene in three has chairs alone (one
to three), the others a table (two chairs in three, the coffee tables aside) with two to
four chairs around it; every scene has up to two stools or tables more. The recordings are
those of ``chair-perception simulate`` (15 Hz, 176 × 144, the camera 1.1 m high and 15°
down), with a ``ground_truth.json`` whose chairs' positions are their seat centres (the
upward faces at the seat height, 2 cm under them) and which has no part boxes.
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys
import tempfile
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chair_perception.core.camera import CameraModel
from chair_perception.core.meshes import TriangleMesh, mesh_assembly, normalised, read_obj
from chair_perception.core.robot import RobotConfig
from chair_perception.core.scenes import Assembly, scene_of_furniture
from chair_perception.core.simulation import SimConfig, Simulator
from chair_perception.tools.simulate import write_simulator

CATALOGUE = "PluginFurnitureCatalog.properties"
NOT_CHAIRS = re.compile(r"arm|deck|beach|relax|ryokan|wheel|baby|high|child|ottoman", re.I)
NOT_TABLES = re.compile(r"tennis|football|pool|bedside|changing|dressing|fan|tablet", re.I)


@dataclass(frozen=True)
class Model:
    """One catalogue entry: its name, kind, OBJ file and sizes (metres)."""

    key: str
    name: str
    kind: str
    obj: Path
    size_m: tuple[float, float, float]  # width, depth, height
    seat_m: float | None
    rotation: tuple[float, ...] | None

    def mesh(self) -> TriangleMesh:
        """The model in the furniture frame (read once)."""
        return _mesh(self.obj, self.size_m, self.rotation)

    def assembly(self, reflectance: float) -> Assembly:
        return mesh_assembly(self.mesh(), self.kind, f"mesh/{self.key}",
                             seat_height_m=self.seat_m, reflectance=reflectance)


@functools.cache
def _mesh(obj: Path, size_m: tuple[float, float, float],
          rotation: tuple[float, ...] | None) -> TriangleMesh:
    rot = None if rotation is None else np.array(rotation).reshape(3, 3)
    return normalised(read_obj(obj), size_m, rot)


def _entries(text: str) -> dict[int, dict[str, str]]:
    out: dict[int, dict[str, str]] = {}
    for line in text.splitlines():
        m = re.match(r"\s*(\w+)#(\d+)\s*=\s*(.*)", line)
        if m:
            value = m[3].encode("latin-1").decode("unicode_escape")
            out.setdefault(int(m[2]), {})[m[1]] = value.strip()
    return out


def _sizes(e: dict[str, str]) -> tuple[tuple[float, float, float], float | None] | None:
    """A catalogue entry's width, depth and height, and its seat height (metres); None
    without them."""
    try:
        w, d, h = (float(e[k]) / 100.0 for k in ("width", "depth", "height"))
        seat = float(e["dropOnTopElevation"]) / 100.0 if "dropOnTopElevation" in e else None
    except (KeyError, ValueError):
        return None
    return (w, d, h), seat


def _kind(name: str, size_m: tuple[float, float, float], seat: float | None,
          armchairs: bool) -> str | None:
    w, d, h = size_m
    if re.search(r"chairs?\b", name, re.I):
        is_arm = re.search(r"arm", name, re.I) is not None
        if NOT_CHAIRS.search(name) and not (armchairs and is_arm
                                            and not re.search(r"ottoman", name, re.I)):
            return None
        if seat is None or not 0.38 <= seat <= 0.56 or not 0.70 <= h <= 1.25:
            return None
        return "chair" if w <= 0.70 and d <= 0.80 else None
    if re.search(r"\bstools?\b", name, re.I):
        return "stool" if 0.40 <= h <= 1.20 and max(w, d) <= 0.70 else None
    if re.search(r"\btables?\b", name, re.I) and not NOT_TABLES.search(name):
        return "table" if 0.40 <= h <= 0.80 and max(w, d) >= 0.5 else None
    return None


def read_library(path: Path, into: Path, armchairs: bool) -> list[Model]:
    """The chairs, tables and stools of one ``.sh3f`` library (unpacked into the new folder
    ``into``), each read once to check it."""
    with zipfile.ZipFile(path) as z:
        z.extractall(into)
    models = []
    for number, e in sorted(_entries((into / CATALOGUE).read_text("latin-1")).items()):
        sizes = _sizes(e)
        kind = None if sizes is None else _kind(e.get("name", ""), *sizes, armchairs)
        if sizes is None or kind is None or "model" not in e:
            continue
        obj = into / e["model"].lstrip("/")
        if not obj.is_file() or obj.suffix.lower() != ".obj":
            continue
        key = f"{path.stem}#{number}"
        try:
            rot = tuple(float(v) for v in e["modelRotation"].split()) \
                if "modelRotation" in e else None
            if rot is not None and len(rot) != 9:
                raise ValueError(f"modelRotation has {len(rot)} numbers, not 9")
            model = Model(key, e["name"], kind, obj, *sizes, rot)
            model.assembly(0.5)
        except ValueError as exc:
            print(f"furniture_scenes: {key} ({e['name']}) left out: {exc}", file=sys.stderr)
            continue
        models.append(model)
    return models


def _picker(rng: np.random.Generator) -> Callable[[list[Model]], Assembly]:
    """Draws a model of a pool and builds it with a reflectance of 0.25–0.8."""
    def pick(pool: list[Model]) -> Assembly:
        return pool[int(rng.integers(len(pool)))].assembly(float(rng.uniform(0.25, 0.8)))
    return pick


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("libraries", nargs="+", type=Path, help="Sweet Home 3D .sh3f files")
    parser.add_argument("--out", type=Path, default=Path("data") / "mesh")
    parser.add_argument("--scenes", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--armchairs", action="store_true", help="armchairs count as chairs")
    parser.add_argument("--noise-scale", type=float, default=1.0,
                        help="range noise times this (0: exact ranges), as simulate's")
    parser.add_argument("--ideal", action="store_true",
                        help="a game engine's depth camera: no mixed pixels, outliers, "
                        "dropouts, wiggle or vignetting (as simulate's)")
    parser.add_argument("--list", action="store_true", help="list the models taken and stop")
    args = parser.parse_args(argv)
    camera = CameraModel().with_noise(args.noise_scale, ideal=args.ideal)
    with tempfile.TemporaryDirectory() as tmp:
        models = [m for i, lib in enumerate(args.libraries)
                  for m in read_library(lib, Path(tmp) / f"{i}_{lib.stem}", args.armchairs)]
        chairs = [m for m in models if m.kind == "chair"]
        tables = [m for m in models if m.kind == "table"]
        stools = [m for m in models if m.kind == "stool"]
        if args.list:
            for m in models:
                print(f"{m.kind:6s} {m.key:28s} {m.name} "
                      f"{'x'.join(f'{v:.2f}' for v in m.size_m)} m")
            return 0
        if not chairs:
            print("furniture_scenes: no chair in these libraries", file=sys.stderr)
            return 1
        dining = [t for t in tables if t.size_m[2] >= 0.65]
        args.out.mkdir(parents=True, exist_ok=True)
        entries = []
        for i in range(args.scenes):
            seed = args.seed * 1000 + i
            rng = np.random.default_rng(seed)
            pick = _picker(rng)

            if i % 3 == 0 or not tables:
                table, n_chairs = None, int(rng.integers(1, 4))
            else:
                table = pick(dining if dining and rng.random() < 2 / 3 else tables)
                n_chairs = int(rng.integers(2, 5))
            seats = [pick(chairs) for _ in range(n_chairs)]
            others = [pick(stools if not tables or (stools and rng.random() < 0.5)
                           else tables)
                      for _ in range(int(rng.integers(0, 3)) if stools or tables else 0)]
            name = f"mesh_{i:02d}"
            scene = scene_of_furniture(name, rng, seats, table, others)
            frames = args.frames
            sim = Simulator(scene, camera, RobotConfig(), np.random.default_rng(seed + 1),
                            SimConfig(duration_s=max(frames / 15.0 + 1e-6, 0.1)), seed=seed)
            folder = args.out / name
            designs = sorted({o.design for o in scene.objects})
            write_simulator(sim, folder, frames=frames, overwrite=True,
                            extra={"designs": designs, "noise_scale": args.noise_scale,
                                   "ideal": args.ideal}, progress=False)
            kinds = [o.kind for o in scene.objects]
            print(f"{folder}: {kinds.count('chair')} chairs, {len(kinds) - kinds.count('chair')}"
                  f" others: {', '.join(designs)}", file=sys.stderr)
            entries.append({"name": name, "seed": seed, "designs": designs})
        (args.out / "furniture_scenes.json").write_text(
            json.dumps({"libraries": [p.name for p in args.libraries], "entries": entries},
                       indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
