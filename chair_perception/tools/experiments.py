"""The papers' two experiments, re-run in simulation (``chair-perception experiments``).

``chair-perception experiments [--out docs/figures] [--data data/experiments]`` makes the
recordings, runs the offline pipeline over them (as ``detect`` does), writes the plots and
prints what matches the papers and what does not.

1. First paper, section V: about 300 range images of one chair taken while the camera is
   moved from the bottom to the top. Simulated as scene ``paper1_rising`` (a chair 1.4–1.7 m
   in front of the camera, turned 20–40°) with ``SimConfig(trajectory="rise")``: the camera,
   15° down as on the robot, rises from 0.25 m to 1.5 m over 300 frames at 15 Hz; the rig's
   height is known (odometry carries it). The paper: four legs estimated by k = 20, only the
   four-leg particles survive, no false positive. Figures: ``paper1_counts.png`` (P(R_k = r)
   of every part type and the maximum vote; figure 7a), ``paper1_k20.png`` (frame 20 from
   above and in perspective: voxels, particles, part boxes; figures 2b, 5, 7b).
2. Second paper, section III: the robot slowly approaches a round dining table with two
   chairs and a coffee table (scene ``cafeteria``) over about 450 frames. The paper: both
   chairs verified above the threshold 2.9, despite missing parts and extra primitive parts;
   the tables are not chairs. Figures: ``paper2_counts.png`` (figure 5c),
   ``paper2_snapshot.png`` (the frame with the most verified chairs; figures 5a, 5b).

Chair designs: the papers' chairs were among those their classifiers were trained on, so
these runs draw four-legged chairs of the TRAIN designs — but with seeds (30001, 30002) that
training never used. The benchmark suite (``make-suite``) is where held-out designs are
measured. The robot drives at 0.15 m/s in the cafeteria (the papers' robot approached
"slowly", at 2 Hz over 450 frames; ours runs at 15 Hz).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

PAPER1_SEED = 30001
PAPER2_SEED = 30002
PAPER1_FRAMES = 300
PAPER2_FRAMES = 450
RATE_HZ = 15.0
#: Four-legged training designs (the papers' chairs had four legs).
FOUR_LEG_TRAIN = ("chair/four_leg_solid", "chair/four_leg_slatted", "chair/four_leg_framed")
#: Camera heights of the rising run: base_link from -0.85 m to +0.40 m under a 1.1 m mount.
RISE_BASE_Z = (-0.85, 0.40)
PAPER2_SPEED_MPS = 0.15
LEG_MATCH_M = 0.08      # a published leg within 8 cm (horizontally) of a true leg is right
CHAIR_MATCH_M = 0.3     # a verified chair within 30 cm of a true seat centre is right
TABLE_NEAR_M = 0.4      # a verified chair this close to a table's centre is the table
MAX_PNG_BYTES = 300 * 1024
STEADY_FRAMES = 5       # "four legs estimated": the MAP count holds 5 frames in a row


def write_simulator(sim: Any, out: Path, extra: dict[str, Any] | None = None) -> None:
    """Write ``sim``'s frames as a recording (what ``simulate`` writes) with ground truth."""
    from chair_perception.tools.simulate import write_simulator as write

    write(sim, out, overwrite=True, extra=extra)


def make_paper1(out: Path, frames: int = PAPER1_FRAMES) -> Path:
    from chair_perception.core.simulation import SimConfig, Simulator

    cfg = SimConfig(frame_rate_hz=RATE_HZ, duration_s=frames / RATE_HZ + 1e-6,
                    trajectory="rise", rise_start_z_m=RISE_BASE_Z[0],
                    rise_end_z_m=RISE_BASE_Z[1])
    sim = Simulator.from_seed("paper1_rising", PAPER1_SEED, designs=list(FOUR_LEG_TRAIN),
                              config=cfg)
    write_simulator(sim, out, extra={"designs": list(FOUR_LEG_TRAIN), "trajectory": "rise"})
    return out


def make_paper2(out: Path, frames: int = PAPER2_FRAMES) -> Path:
    from dataclasses import replace

    from chair_perception.core.robot import RobotConfig
    from chair_perception.tools.simulate import write_recording

    write_recording(out, scene="cafeteria", seed=PAPER2_SEED, frames=frames, rate_hz=RATE_HZ,
                    designs="train", robot=replace(RobotConfig(), speed_mps=PAPER2_SPEED_MPS),
                    overwrite=True)
    return out


def _truth_frames(truth: Any, stamps: list[float]) -> list[Any]:
    ts = np.array([f.stamp_s for f in truth.frames])
    return [truth.frames[int(np.argmin(np.abs(ts - s)))] for s in stamps]


def _odom(frame: Any, p_world: Any) -> Any:
    t = frame.T_odom_world
    return t[:3, :3] @ np.asarray(p_world) + t[:3, 3]


def analyse_paper1(rec: Any, truth: Any) -> dict[str, Any]:
    """Leg count over time, the frame the four legs are first estimated, false legs."""
    chair = next(o for o in truth.objects if o.kind == "chair")
    true_legs = [p for p in chair.parts if p.part_type == "leg"]
    frames = _truth_frames(truth, rec.stamps_s)
    p = rec.count_matrix("leg")
    map_count = p.argmax(axis=1) if len(p) else np.zeros(0, int)
    n_true = len(true_legs)
    # The first frame from which the MAP count is the true one for STEADY_FRAMES frames.
    steady = [k for k in range(len(map_count))
              if len(map_count[k:k + STEADY_FRAMES]) == STEADY_FRAMES
              and np.all(map_count[k:k + STEADY_FRAMES] == n_true)]
    first = steady[0] if steady else None
    false_legs, right_legs = [], []
    for f, legs in zip(frames, rec.legs, strict=True):
        tl = np.array([_odom(f, q.center_m)[:2] for q in true_legs]).reshape(-1, 2)
        d = np.linalg.norm(legs[:, None, :2] - tl[None], axis=2) if len(legs) and len(tl) \
            else np.full((len(legs), 1), np.inf)
        ok = d.min(axis=1) <= LEG_MATCH_M if len(legs) else np.zeros(0, bool)
        right_legs.append(int(ok.sum()))
        false_legs.append(int((~ok).sum()))
    k20 = min(20, len(map_count) - 1)
    chair_pos = [_odom(f, chair.position_m) for f in frames]
    false_chairs = sum(
        int(np.sum(np.linalg.norm(v - c, axis=1) > CHAIR_MATCH_M)) if len(v) else 0
        for v, c in zip(rec.verified_positions, chair_pos, strict=True))
    verified_frames = sum(
        1 for v, c in zip(rec.verified_positions, chair_pos, strict=True)
        if len(v) and np.min(np.linalg.norm(v - c, axis=1)) <= CHAIR_MATCH_M)
    tail = map_count[k20:] if len(map_count) else map_count
    return {
        "frames": len(map_count), "true_legs": n_true, "design": chair.design,
        "map_leg_count_at_k20": int(map_count[k20]) if len(map_count) else None,
        "p_four_legs_at_k20": float(p[k20, n_true]) if len(p) and p.shape[1] > n_true
        else None,
        "first_frame_with_all_legs": first,
        "share_frames_from_k20_with_all_legs": float(np.mean(tail == n_true)) if len(tail)
        else None,
        "right_legs_at_k20": right_legs[k20] if right_legs else None,
        "false_legs_total": int(sum(false_legs)),
        "frames_with_false_legs": int(sum(1 for v in false_legs if v)),
        "false_chairs_total": int(false_chairs),
        "frames_chair_verified": int(verified_frames),
        "max_vote_max": float(max(rec.max_vote, default=0.0)),
    }


def analyse_paper2(rec: Any, truth: Any) -> dict[str, Any]:
    """Best verified score at each true chair; verified chairs at the tables."""
    frames = _truth_frames(truth, rec.stamps_s)
    chairs = [o for o in truth.objects if o.kind == "chair"]
    tables = [o for o in truth.objects if o.kind != "chair"]
    best = {c.object_id: 0.0 for c in chairs}
    first = {c.object_id: None for c in chairs}
    at_table = {o.object_id: 0 for o in tables}
    other_false = 0
    for k, (f, pos, scores) in enumerate(zip(frames, rec.verified_positions,
                                             rec.verified_scores, strict=True)):
        cpos = {c.object_id: _odom(f, c.position_m) for c in chairs}
        tpos = {o.object_id: _odom(f, o.position_m) for o in tables}
        for v, s in zip(pos, scores, strict=True):
            cid = min(cpos, key=lambda i: np.linalg.norm(cpos[i] - v)) if cpos else None
            if cid is not None and np.linalg.norm(cpos[cid] - v) <= CHAIR_MATCH_M:
                best[cid] = max(best[cid], s)
                if first[cid] is None:
                    first[cid] = k
                continue
            near = [i for i in tpos if np.linalg.norm(tpos[i][:2] - v[:2]) <= TABLE_NEAR_M]
            if near:
                at_table[near[0]] += 1
            else:
                other_false += 1
    return {
        "frames": len(frames),
        "chairs": [{"id": c.object_id, "design": c.design, "best_score": best[c.object_id],
                    "first_verified_frame": first[c.object_id]} for c in chairs],
        "tables": [{"id": o.object_id, "kind": o.kind, "design": o.design,
                    "verified_as_chair_frames": at_table[o.object_id]} for o in tables],
        "other_false_chairs": other_false,
        "threshold": rec.threshold,
        "max_vote_max": float(max(rec.max_vote, default=0.0)),
    }


def _text1(a: dict[str, Any]) -> list[str]:
    n = a["true_legs"]
    rows = [f"Experiment 1 (first paper, camera rising past one chair, {a['frames']} frames, "
            f"{a['design']}, {n} true legs):"]
    k20 = a["map_leg_count_at_k20"]
    p4 = a["p_four_legs_at_k20"]
    rows.append(f"  paper: four legs estimated by k = 20. here: MAP leg count at k = 20 is {k20}"
                f" (P(R={n}) = {p4:.2f}), {a['right_legs_at_k20']} of the published legs "
                f"within {100 * LEG_MATCH_M:.0f} cm of a true leg; the MAP count is {n} for "
                f"{STEADY_FRAMES} frames in a row first at k = "
                f"{a['first_frame_with_all_legs']}; "
                f"{100 * (a['share_frames_from_k20_with_all_legs'] or 0):.0f}% of frames from "
                f"k = 20 on have the MAP count {n} -> "
                f"{'matches' if k20 == n else 'does NOT match'}" if p4 is not None else
                "  no leg count data")
    clean = a["false_legs_total"] == 0 and a["false_chairs_total"] == 0
    rows.append(f"  paper: no false positive. here: {a['false_legs_total']} published legs "
                f"more than {100 * LEG_MATCH_M:.0f} cm from a true leg, in "
                f"{a['frames_with_false_legs']} of {a['frames']} frames; "
                f"{a['false_chairs_total']} verified chairs away from the chair -> "
                f"{'matches' if clean else 'does NOT match'}")
    rows.append(f"  (not in the paper) chair verified in {a['frames_chair_verified']} frames; "
                f"max vote {a['max_vote_max']:.2f}")
    return rows


def _text2(a: dict[str, Any]) -> list[str]:
    th = a["threshold"]
    rows = [f"Experiment 2 (second paper, cafeteria, {a['frames']} frames):"]
    ok = all(c["best_score"] >= th for c in a["chairs"])
    got = ", ".join(f"chair {c['id']} ({c['design']}): best {c['best_score']:.2f}, first at "
                    f"k = {c['first_verified_frame']}" for c in a["chairs"])
    rows.append(f"  paper: both chairs verified above {th:g}. here: {got} -> "
                f"{'matches' if ok else 'does NOT match'}")
    bad = sum(t["verified_as_chair_frames"] for t in a["tables"])
    tabs = ", ".join(f"{t['kind']} ({t['design']}): {t['verified_as_chair_frames']} frames"
                     for t in a["tables"])
    rows.append(f"  paper: the round table and the coffee table are rejected. here: verified "
                f"as a chair — {tabs}; {a['other_false_chairs']} other false chairs -> "
                f"{'matches' if bad == 0 else 'does NOT match'}")
    rows.append(f"  max vote over the run {a['max_vote_max']:.2f}")
    return rows


def _check_png(path: Path) -> str:
    size = path.stat().st_size
    return f"{path} ({size / 1024:.0f} kB{', OVER 300 kB' if size > MAX_PNG_BYTES else ''})"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("docs") / "figures",
                        help="folder of the PNGs (default docs/figures)")
    parser.add_argument("--data", type=Path, default=Path("data") / "experiments",
                        help="folder of the recordings (default data/experiments)")
    parser.add_argument("--only", choices=("paper1", "paper2"), default=None,
                        help="run one experiment")
    parser.add_argument("--frames", type=int, default=0,
                        help="frames of each recording (default: 300 and 450, as the papers)")
    parser.add_argument("--remake", action="store_true",
                        help="simulate the recordings again even if they exist")
    parser.add_argument("--params", action="append", default=[], metavar="FILE",
                        help="parameter YAML overriding the nodes' files (repeatable)")


def run(args: argparse.Namespace) -> int:
    from chair_perception.core.ground_truth import load_ground_truth
    from chair_perception.errors import ChairPerceptionError
    from chair_perception.tools.bench import paper_parameters
    from chair_perception.tools.detect import load_pipeline_config
    from chair_perception.tools.evaluate import evaluate_scene, table
    from chair_perception.tools.plot import collect_run, plot_counts, plot_snapshot

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    try:
        config = load_pipeline_config(args.params)
    except ChairPerceptionError as exc:
        print(f"experiments: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    text: list[str] = []
    pngs: list[Path] = []
    summary: dict[str, Any] = {}
    scores = []
    todo = [e for e in ("paper1", "paper2") if args.only in (None, e)]
    for name in todo:
        folder = args.data / name
        frames = args.frames or (PAPER1_FRAMES if name == "paper1" else PAPER2_FRAMES)
        gt = folder / "ground_truth.json"
        if args.remake or not gt.is_file() or \
                len(load_ground_truth(gt).frames) != frames:
            t0 = time.perf_counter()
            folder.parent.mkdir(parents=True, exist_ok=True)
            (make_paper1 if name == "paper1" else make_paper2)(folder, frames)
            log(f"experiments: wrote {folder} ({frames} frames, "
                f"{time.perf_counter() - t0:.0f} s)")
        truth = load_ground_truth(gt)
        t0 = time.perf_counter()
        snap = (min(20, frames - 1),) if name == "paper1" else ()
        # The first paper's figures show P(R_k = r) of one filter over the view: its
        # parameters (no tiles, N = 1000, M = 5); the second paper's, the shipped graph.
        cfg = paper_parameters(config) if name == "paper1" else config
        rec = collect_run(folder, cfg, snapshot_frames=snap)
        log(f"experiments: {name}: {len(rec.stamps_s)} frames through the pipeline in "
            f"{time.perf_counter() - t0:.0f} s")
        if name == "paper2":
            # The snapshot: of the frames with the most verified chairs, the strongest.
            counts = np.asarray(rec.verified)
            strength = np.array([sum(v) for v in rec.verified_scores]) if len(counts) else \
                np.zeros(0)
            best = np.flatnonzero(counts == counts.max()) if len(counts) else np.zeros(1, int)
            k = int(best[np.argmax(strength[best])]) if len(counts) else 0
            rec2 = collect_run(folder, config, max_frames=k + 1, snapshot_frames=(k,),
                               votes=False)
            snaps = rec2.snapshots
        else:
            snaps = rec.snapshots
        scores.append(evaluate_scene(name, rec.lines, truth))
        if name == "paper1":
            a = analyse_paper1(rec, truth)
            text += _text1(a)
            pngs.append(plot_counts(rec, args.out / "paper1_counts.png",
                                    title="camera rising past one chair: P(R_k = r) and the "
                                    "maximum vote (first paper fig. 7a)", marks={"k=20": 20}))
            for k, s in snaps.items():
                pngs.append(plot_snapshot(s, args.out / "paper1_k20.png", title=(
                    f"camera rising past one chair, frame k = {k}: voxels r,g,b = linear, "
                    "planar, spherical; + particles by part count (red 1 ... magenta 4); "
                    "boxes: legs red, seat green, back blue")))
        else:
            a = analyse_paper2(rec, truth)
            text += _text2(a)
            pngs.append(plot_counts(rec, args.out / "paper2_counts.png",
                                    title="cafeteria: P(R_k = r) per part type and the "
                                    "maximum vote (second paper fig. 5c)"))
            for k, s in snaps.items():
                pngs.append(plot_snapshot(s, args.out / "paper2_snapshot.png", title=(
                    f"cafeteria, frame k = {k}: voxels by shape factor, particles, part boxes"
                    "; bold boxes = parts of verified chairs")))
        summary[name] = a
        summary[name]["drops"] = rec.drops
    text += ["", "evaluate's figures (chair map against ground truth):",
             table([s.summary() for s in scores])]
    text += ["", "figures:"] + [f"  {_check_png(p)}" for p in pngs]
    (args.out / "experiments.json").write_text(json.dumps(summary, indent=1, default=float)
                                               + "\n")
    print("\n".join(text))
    return 0
