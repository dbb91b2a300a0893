"""``chair-perception evaluate-parts``: quality of the part filters against ground truth.

``chair-perception evaluate-parts BAG... [--json OUT] [--params FILE] [--models DIR]`` runs
the part stage of the pipeline (the voxel preprocessor's odometry rules and voxels, the
``/voxels`` float32 round trip, one part filter a type with its ``config/part_<type>.yaml``
and model, seeded as the nodes are) over recordings that have a ``BAG/ground_truth.json``,
and scores the published parts (existence > 0.5) per part type, in ``odom`` (ground truth is
brought there with each frame's ``T_odom_world``).

Rules (documented because the numbers depend on them):

- **In view.** A true part is in view in a frame when its object is in the frame's
  ``in_view`` list (reference point in the field of view, in range, not fully occluded) and
  the part's own centre projects into the image within the camera's range (camera model and
  mount of the ground truth, the true robot pose). It is *established* once it has been in
  view for ``--settle`` (8) consecutive frames, this one included.
- **Match.** An estimate matches a true part of its type when their centres are within the
  gate: legs 8 cm horizontally (issue 5; height is not judged, leg boxes are cut by the field
  of view); seats 12 cm horizontally and 10 cm vertically and yaw within 30° modulo a quarter
  turn (a seat plate is close to square: its yaw is defined modulo 90° and poorly observed;
  the chair's heading comes from its back and legs); backs 12 cm
  horizontally, 15 cm vertically and the direction of the back's longer horizontal side
  within 20° modulo a half turn. Matching is one to one (closest pairs first): a second box on
  the same leg is a false positive.
- **Recall**: share of (frame, established CHAIR part) pairs matched by an estimate.
  A filter holds at most M parts (a tiled one ``max_parts_total``), so in a frame with more
  established parts than that recall cannot reach one; ``recall_within_m`` divides by
  min(n, M) a frame instead.
  ``recall_observed`` counts only parts with at least 3 voxels of the frame inside their true
  box (in view by projection but hidden behind another part, or seen by too few pixels, a
  part leaves no data to find it by).
- **Recall by range**: the same share in bins of the horizontal distance from the robot (its
  true pose) to the true part, the bins of ``evaluate`` (0–3 m, 3–5 m, over 5 m).
- **Precision**: share of the estimates, in frames after the first ``--settle``, that match
  a true part of the type on ANY furniture (a table leg is a leg, a stool seat a seat: the
  structure verifier, not the part filter, rejects tables). ``precision_chair_only`` counts
  only parts of chairs as correct.
- **Count**: n = established parts of the type on any furniture (capped at M); the share of
  frames with n ≥ 1 where P(R = n) > 0.5 (first paper, figure 7), and where the MAP count
  equals n.

The per-frame work is split so that a parameter sweep can reuse it: :func:`load_recording`
(voxel frames and per-frame truth, once a recording) and :func:`evaluate_filters` (filters
over the loaded frames).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from chair_perception.tools.evaluate import RANGE_BINS_M

#: Gates: (xy m, z m or None, yaw rad or None, yaw period rad).
GATES: dict[str, tuple[float, float | None, float | None, float]] = {
    "leg": (0.08, None, None, math.pi),
    "seat": (0.12, 0.10, math.radians(30.0), 0.5 * math.pi),
    "back": (0.12, 0.15, math.radians(20.0), math.pi),
}


@dataclass(frozen=True)
class TruePart:
    """A true part in the odom frame of one frame: box (7,), long-side yaw, object id, kind."""

    key: tuple[int, int]
    box: NDArray[np.float64]
    long_yaw: float
    is_chair: bool


@dataclass(frozen=True)
class LoadedFrame:
    """A voxel frame (as ``/voxels`` carries it) and the truth of its stamp."""

    voxels: Any  # VoxelFrame
    parts: dict[str, list[TruePart]]  # part type -> all true parts, odom
    in_view: dict[str, set[tuple[int, int]]]  # part type -> keys in view this frame
    robot_xy: tuple[float, float] = (0.0, 0.0)  # base_link in odom (the true pose), metres


def _long_yaw(size: NDArray[np.float64], yaw: float) -> float:
    return float(yaw + (0.5 * math.pi if size[1] > size[0] else 0.0))


def _truth_of(gt: Any, fr: Any, camera: Any, T_base_optical: NDArray[np.float64],
              types: Sequence[str]) -> tuple[dict[str, list[TruePart]],
                                             dict[str, set[tuple[int, int]]]]:
    from chair_perception.core.geometry import invert_transform, make_transform, rpy_to_matrix

    x, y, yaw = fr.true_pose
    T_world_optical = make_transform(rpy_to_matrix(0.0, 0.0, yaw), [x, y, 0.0]) @ T_base_optical
    T_optical_world = invert_transform(T_world_optical)
    ids = set(fr.in_view)
    parts: dict[str, list[TruePart]] = {t: [] for t in types}
    seen: dict[str, set[tuple[int, int]]] = {t: set() for t in types}
    for obj in gt.objects:
        for n, p in enumerate(obj.parts):
            if p.part_type not in parts:
                continue
            c_odom = fr.T_odom_world[:3, :3] @ p.center_m + fr.T_odom_world[:3, 3]
            yaw_odom = p.yaw_rad + math.atan2(fr.T_odom_world[1, 0], fr.T_odom_world[0, 0])
            box = np.concatenate([c_odom, p.size_m, [yaw_odom]])
            key = (obj.object_id, n)
            parts[p.part_type].append(TruePart(key, box, _long_yaw(p.size_m, yaw_odom),
                                               obj.kind == "chair"))
            if obj.object_id in ids:
                q = T_optical_world[:3, :3] @ p.center_m + T_optical_world[:3, 3]
                _, inside = camera.project(q[None])
                if bool(inside[0]) and float(np.linalg.norm(q)) <= camera.max_range_m:
                    seen[p.part_type].add(key)
    return parts, seen


def _robot_xy_odom(fr: Any) -> tuple[float, float]:
    """The true robot position of a frame's truth in its odom frame."""
    p = fr.T_odom_world @ np.array([fr.true_pose[0], fr.true_pose[1], 0.0, 1.0])
    return float(p[0]), float(p[1])


def load_recording(bag: str | Path, preprocessor_config: Any,
                   types: Sequence[str]) -> list[LoadedFrame]:
    """Voxel frames of a recording (detect's odometry rules) with the truth of each stamp."""
    from chair_perception.core.camera import CameraModel
    from chair_perception.core.config import from_mapping
    from chair_perception.core.geometry import camera_mount_transform
    from chair_perception.core.ground_truth import load_ground_truth
    from chair_perception.core.pipeline import CloudRegistrar
    from chair_perception.core.preprocess import Preprocessor
    from chair_perception.io.bags import BagReader
    from chair_perception.io.messages import odometry_to_pose
    from chair_perception.io.pointcloud import read_xyz

    gt = load_ground_truth(bag)
    if any(o.kind == "chair" and not o.parts for o in gt.objects):
        # A furniture model's truth (scripts/furniture_scenes.py): every estimate would count
        # as false.
        raise ValueError(f"{bag}: its ground truth has chairs without part boxes (furniture "
                         f"models), so the part estimates cannot be scored; evaluate scores "
                         f"its chairs")
    camera = from_mapping(CameraModel, gt.camera, strict=False)
    T_bo = camera_mount_transform(gt.mount_xyz, gt.mount_rpy)
    pre = Preprocessor(preprocessor_config)
    # Time going back (a looping recording) starts the voxels again, as in detect.
    reg = CloudRegistrar(preprocessor_config, on_jump=pre.reset)
    out: list[LoadedFrame] = []
    with BagReader(bag, topics=["/camera/points", "/odom"]) as reader:
        for m in reader.messages():
            msg: Any = reader.deserialize(m)
            if m.topic == "/odom":
                s, p, q = odometry_to_pose(msg)
                ready = reg.add_odometry(s, p, q, m.stamp_ns * 1e-9)
            else:
                st = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                ready = reg.add_cloud(st, read_xyz(msg), m.stamp_ns * 1e-9)
            for c in ready:
                vf = pre.process(c.points_optical, c.T_odom_base, c.stamp_s)
                fr = gt.frame_at(c.stamp_s)
                parts, seen = _truth_of(gt, fr, camera, T_bo, types)
                out.append(LoadedFrame(vf.to_float32_roundtrip(), parts, seen,
                                       _robot_xy_odom(fr)))
    return out


def _match(est: Any, truth: list[TruePart], part_type: str
           ) -> dict[int, tuple[int, ...]]:
    """One-to-one matches estimate index -> truth index (closest pairs first)."""
    gxy, gz, gyaw, period = GATES.get(part_type, GATES["leg"])
    k = len(est)
    if k == 0 or not truth:
        return {}
    tb = np.array([t.box for t in truth])
    d = np.hypot(est.centers_m[:, None, 0] - tb[None, :, 0],
                 est.centers_m[:, None, 1] - tb[None, :, 1])
    ok = d <= gxy
    if gz is not None:
        ok &= np.abs(est.centers_m[:, None, 2] - tb[None, :, 2]) <= gz
    if gyaw is not None:
        ey = np.array([_long_yaw(s, y) for s, y in zip(est.sizes_m, est.yaws_rad, strict=True)])
        ty = np.array([t.long_yaw for t in truth])
        dy = (ey[:, None] - ty[None, :] + 0.5 * period) % period - 0.5 * period
        ok &= np.abs(dy) <= gyaw
    pairs = sorted(zip(*np.nonzero(ok), strict=True), key=lambda ij: d[ij[0], ij[1]])
    used_e: set[int] = set()
    used_t: set[int] = set()
    out: dict[int, tuple[int, ...]] = {}
    for i, j in pairs:
        if i in used_e or j in used_t:
            continue
        used_e.add(int(i))
        used_t.add(int(j))
        out[int(i)] = (int(j),)
    return out


def _observed(voxels: Any, box: NDArray[np.float64], min_voxels: int = 3) -> bool:
    """True when at least ``min_voxels`` voxels of the frame lie in the true part's box."""
    from chair_perception.core.boxes import points_in_box

    c = voxels.centers_m
    near = np.abs(c[:, 0] - box[0]) + np.abs(c[:, 1] - box[1]) < box[3] + box[4]
    return int(points_in_box(c[near], box).sum()) >= min_voxels


def evaluate_filters(recordings: Sequence[list[LoadedFrame]], filter_configs: Mapping[str, Any],
                     classifiers: Mapping[str, Any], settle: int = 8) -> dict[str, Any]:
    """Run one filter a part type over every loaded recording; the metrics per type."""
    from chair_perception.core.tiled_filter import make_part_filter

    out: dict[str, Any] = {}
    for t, cfg in filter_configs.items():
        tp_rec = n_rec = tp_prec = n_prec = tp_chair = 0
        tp_cap = n_cap = 0
        tp_obs = n_obs = 0
        range_n = {label: 0 for label, _, _ in RANGE_BINS_M}
        range_tp = dict(range_n)
        count_ok = count_map = count_frames = 0
        for frames in recordings:
            pf = make_part_filter(cfg, classifiers[t], np.random.default_rng(cfg.seed))
            streak: dict[tuple[int, int], int] = {}
            for k, fr in enumerate(frames):
                est = pf.step(fr.voxels)
                seen = fr.in_view[t]
                streak = {key: streak.get(key, 0) + 1 for key in seen}
                truth = fr.parts[t]
                established = [j for j, p in enumerate(truth) if streak.get(p.key, 0) >= settle]
                matches = _match(est, truth, t)
                matched_truth = {j for js in matches.values() for j in js}
                n_f = tp_f = 0
                for j in established:
                    if truth[j].is_chair:
                        n_f += 1
                        tp_f += j in matched_truth
                        dist = math.hypot(truth[j].box[0] - fr.robot_xy[0],
                                          truth[j].box[1] - fr.robot_xy[1])
                        label = next(lb for lb, lo, hi in RANGE_BINS_M if lo <= dist < hi)
                        range_n[label] += 1
                        range_tp[label] += j in matched_truth
                        if _observed(fr.voxels, truth[j].box):
                            n_obs += 1
                            tp_obs += j in matched_truth
                n_rec += n_f
                tp_rec += tp_f
                capacity = len(est.count_probabilities) - 1  # M, or the tiles' total
                n_cap += min(n_f, capacity)
                tp_cap += min(tp_f, capacity)
                if k >= settle:
                    n_prec += len(est)
                    tp_prec += len(matches)
                    tp_chair += sum(1 for js in matches.values() if truth[js[0]].is_chair)
                n = min(len(established), capacity)
                if n >= 1:
                    count_frames += 1
                    count_ok += bool(est.count_probabilities[n] > 0.5)
                    count_map += int(np.argmax(est.count_probabilities)) == n
        out[t] = {
            "recall": tp_rec / n_rec if n_rec else float("nan"),
            "recall_within_m": tp_cap / n_cap if n_cap else float("nan"),
            "recall_observed": tp_obs / n_obs if n_obs else float("nan"),
            "recall_by_range": {
                label: {"recall": range_tp[label] / range_n[label] if range_n[label]
                        else float("nan"), "parts": range_n[label]}
                for label in range_n},
            "precision": tp_prec / n_prec if n_prec else float("nan"),
            "precision_chair_only": tp_chair / n_prec if n_prec else float("nan"),
            "p_count_over_half": count_ok / count_frames if count_frames else float("nan"),
            "map_count_right": count_map / count_frames if count_frames else float("nan"),
            "established_chair_parts": n_rec, "estimates": n_prec,
            "frames_with_parts": count_frames,
        }
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bags", nargs="+", type=Path,
                        help="recordings (rosbag2 folders with ground_truth.json)")
    parser.add_argument("--json", type=Path, default=None, help="write the metrics here")
    parser.add_argument("--params", action="append", default=[],
                        help="parameter YAML on top of config/ (repeatable)")
    parser.add_argument("--models", type=Path, default=None,
                        help="directory of <type>.json models (default: the filters' "
                             "model_path)")
    parser.add_argument("--types", default=None, help="comma-separated part types")
    parser.add_argument("--settle", type=int, default=8,
                        help="frames a part must have been in view to be judged")


def _format(rows: Mapping[str, Any]) -> str:
    lines = [f"{'type':6s} {'recall':>7s} {'rec<=M':>7s} {'rec_obs':>7s} {'prec':>7s} "
             f"{'prec_ch':>7s} "
             f"{'P(R=n)':>7s} {'MAP=n':>7s} {'parts':>6s} {'est':>6s}"]
    for t, m in rows.items():
        lines.append(f"{t:6s} {m['recall']:7.3f} {m['recall_within_m']:7.3f} "
                     f"{m['recall_observed']:7.3f} "
                     f"{m['precision']:7.3f} "
                     f"{m['precision_chair_only']:7.3f} {m['p_count_over_half']:7.3f} "
                     f"{m['map_count_right']:7.3f} {m['established_chair_parts']:6d} "
                     f"{m['estimates']:6d}")
    for t, m in rows.items():
        lines.append(f"{t:6s} recall by range (robot to part): " + ", ".join(
            f"{label} {v['recall']:.3f} ({v['parts']})"
            for label, v in m["recall_by_range"].items()))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from chair_perception.core.classifier import PartClassifier
    from chair_perception.core.pipeline import resolve_model_path
    from chair_perception.errors import ChairPerceptionError
    from chair_perception.tools.detect import load_pipeline_config

    try:
        cfg = load_pipeline_config(args.params)
        fcfgs = {f.part_type: f for f in cfg.part_filters}
        if args.types:
            want = [t.strip() for t in str(args.types).split(",") if t.strip()]
            unknown = [t for t in want if t not in fcfgs]
            if unknown:
                raise ValueError(f"unknown part type(s) {unknown}; known {sorted(fcfgs)}")
            fcfgs = {t: fcfgs[t] for t in want}
        clfs = {}
        for t, f in fcfgs.items():
            path = (args.models / f"{t}.json") if args.models else resolve_model_path(
                f.model_path, cfg.config_dir)
            clfs[t] = PartClassifier.load(path, part_type=t)
        per_bag: dict[str, Any] = {}
        loaded = []
        for bag in args.bags:
            frames = load_recording(bag, cfg.preprocessor, list(fcfgs))
            loaded.append(frames)
            per_bag[str(bag)] = evaluate_filters([frames], fcfgs, clfs, args.settle)
            print(f"{bag} ({len(frames)} frames)\n{_format(per_bag[str(bag)])}")
    except (ChairPerceptionError, ValueError, OSError) as exc:
        print(f"evaluate-parts: {exc}", file=sys.stderr)
        return 2
    total = evaluate_filters(loaded, fcfgs, clfs, args.settle)
    print(f"all {len(loaded)} recordings\n{_format(total)}")
    if args.json is not None:
        args.json.write_text(json.dumps({"recordings": per_bag, "all": total}, indent=1) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="chair-perception evaluate-parts", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
