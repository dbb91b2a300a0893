"""Score detections against the simulator's ground truth, per scene and overall.

``chair-perception evaluate DETECTIONS.jsonl --truth RECORDING/ground_truth.json [--json OUT]``;
several pairs (``evaluate A.jsonl B.jsonl --truth A/ --truth B/``) or a folder of recordings
(``evaluate DIR``: every sub-folder with a ``ground_truth.json`` and its detections, either
``<sub>/detections.jsonl`` or ``DIR/<sub>.jsonl``). A detections argument may also be a
recording of the graph (a rosbag2 folder or ``.mcap`` file with ``/chairs``, as ``launch
--record`` writes it): each ``/chairs`` message is one line, its header stamp and each pose's
position and yaw (a PoseArray carries no score and no parts, so the part figures are empty:
parts are scored only for chairs whose line lists them).

Every detection line (the chair map after one cloud, odom frame) is compared with the ground
truth of the frame with that stamp, moved into odom with the frame's ``T_odom_world``. Reported
chairs and true chairs are paired (Hungarian, seat-centre distance at most
``--match-distance-m``). Figures:

- in-view recall: over frames, the share of true chairs in view that have been in view at least
  ``--min-view-frames`` frames (8) and are paired with a reported chair;
- precision: paired reported chairs / reported chairs (all map chairs, in view or not);
- false chairs a frame: unpaired reported chairs / frames (and near which kind of object);
- seat-centre error (median, mean; metres; 3D) and yaw error (median, degrees) of the pairs,
  and the seat-centre error's horizontal part (median) and height offset (median, signed);
- frames to first detection: from the frame a chair comes into view to its first pairing;
- chairs still known at the end: of the chairs that were in view long enough, the share paired
  in the last line;
- parts: the reported parts of paired chairs against the true part boxes (a leg within 8 cm
  horizontally, a seat within 10 cm, a back within 15 cm): precision and recall by type (not
  scored for a chair whose truth has no part boxes, a furniture model's).

A looping run (``make demo``: the simulator starts again every scene; a looping bag) is
scored pass by pass, each from its own start (the graph cleared its map when time went back),
and pooled: the lines, in the order they were written, are cut where the stamps jump back by
more than a second.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from chair_perception.core.stamps import StampGuard

#: Part matching tolerance by type: (metres, horizontal only).
PART_TOLERANCE: dict[str, tuple[float, bool]] = {
    "leg": (0.08, True), "seat": (0.10, False), "back": (0.15, False),
}
_DEFAULT_PART_TOLERANCE = (0.15, False)
#: Range bins of the in-view recall (robot to seat centre, metres): a chair at 6 m is a few
#: pixels wide on a 176 × 144 camera.
RANGE_BINS_M: tuple[tuple[str, float, float], ...] = (
    ("0-3 m", 0.0, 3.0), ("3-5 m", 3.0, 5.0), ("over 5 m", 5.0, math.inf),
)


@dataclass
class SceneScore:
    """Counts of one scene (pooled for the overall figures)."""

    name: str
    frames: int = 0
    expected: int = 0
    recalled: int = 0
    reported: int = 0
    true_positive: int = 0
    false_positive: int = 0
    centre_errors_m: list[float] = field(default_factory=list)
    centre_errors_xy_m: list[float] = field(default_factory=list)
    centre_errors_z_m: list[float] = field(default_factory=list)
    yaw_errors_deg: list[float] = field(default_factory=list)
    frames_to_first: list[int] = field(default_factory=list)
    never_detected: int = 0
    seen_chairs: int = 0
    known_at_end: int = 0
    false_near: dict[str, int] = field(default_factory=dict)
    parts_reported: dict[str, int] = field(default_factory=dict)
    parts_matched: dict[str, int] = field(default_factory=dict)
    parts_true: dict[str, int] = field(default_factory=dict)
    parts_found: dict[str, int] = field(default_factory=dict)
    unmatched_lines: int = 0
    range_expected: dict[str, int] = field(default_factory=dict)
    range_recalled: dict[str, int] = field(default_factory=dict)
    missed_after_first: int = 0

    def merge(self, other: SceneScore) -> None:
        for name in ("frames", "expected", "recalled", "reported", "true_positive",
                     "false_positive", "never_detected", "seen_chairs", "known_at_end",
                     "unmatched_lines", "missed_after_first"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        for name in ("centre_errors_m", "centre_errors_xy_m", "centre_errors_z_m",
                     "yaw_errors_deg", "frames_to_first"):
            getattr(self, name).extend(getattr(other, name))
        for name in ("false_near", "parts_reported", "parts_matched", "parts_true",
                     "parts_found", "range_expected", "range_recalled"):
            mine = getattr(self, name)
            for k, v in getattr(other, name).items():
                mine[k] = mine.get(k, 0) + v

    def summary(self) -> dict[str, Any]:
        def ratio(a: int, b: int) -> float | None:
            return a / b if b else None

        def med(v: list[float] | list[int]) -> float | None:
            return float(np.median(v)) if v else None

        parts = {}
        for t in sorted(set(self.parts_reported) | set(self.parts_true)):
            parts[t] = {
                "precision": ratio(self.parts_matched.get(t, 0), self.parts_reported.get(t, 0)),
                "recall": ratio(self.parts_found.get(t, 0), self.parts_true.get(t, 0)),
                "reported": self.parts_reported.get(t, 0),
                "true": self.parts_true.get(t, 0),
            }
        return {
            "scene": self.name,
            "frames": self.frames,
            "in_view_recall": ratio(self.recalled, self.expected),
            "in_view_recall_by_range": {
                label: {"recall": ratio(self.range_recalled.get(label, 0),
                                        self.range_expected.get(label, 0)),
                        "expected": self.range_expected.get(label, 0)}
                for label, _, _ in RANGE_BINS_M},
            "precision": ratio(self.true_positive, self.reported),
            "false_chairs_per_frame": ratio(self.false_positive, self.frames),
            "false_chairs_near": dict(sorted(self.false_near.items())),
            "seat_centre_error_m_median": med(self.centre_errors_m),
            "seat_centre_error_m_mean": float(np.mean(self.centre_errors_m))
            if self.centre_errors_m else None,
            "seat_centre_error_xy_m_median": med(self.centre_errors_xy_m),
            "seat_centre_error_z_m_median": med(self.centre_errors_z_m),
            "yaw_error_deg_median": med(self.yaw_errors_deg),
            "frames_to_first_detection_median": med(self.frames_to_first),
            "chairs_never_detected": self.never_detected,
            # Where the recall goes: missed in-view chair-frames before the chair was first
            # reported at its place, and after (lost from the map or reported off its place).
            "missed_chair_frames": {
                "before_first_detection": self.expected - self.recalled - self.missed_after_first,
                "after_first_detection": self.missed_after_first},
            "chairs_seen": self.seen_chairs,
            "chairs_known_at_end": ratio(self.known_at_end, self.seen_chairs),
            "parts": parts,
            "counts": {"expected": self.expected, "recalled": self.recalled,
                       "reported": self.reported, "true_positive": self.true_positive,
                       "false_positive": self.false_positive,
                       "lines_without_truth_frame": self.unmatched_lines},
        }


def is_recording(path: Path) -> bool:
    """A rosbag2 folder or an ``.mcap`` file (not a JSON lines file)."""
    return path.is_dir() or path.suffix == ".mcap"


def detections_from_recording(path: Path, topic: str = "/chairs") -> list[dict[str, Any]]:
    """Detection lines of a recording of the graph: one a ``topic`` message (PoseArray, odom
    frame), with its header stamp and each pose's position and yaw about z. Raises
    ``ValueError`` when the recording cannot be read or has no such message."""
    from chair_perception.errors import BagError
    from chair_perception.io.bags import BagReader

    out: list[dict[str, Any]] = []
    try:
        with BagReader(path, topics=[topic]) as reader:
            for m in reader.messages_as_written():
                msg: Any = reader.deserialize(m)
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                chairs = []
                for pose in msg.poses:
                    q = pose.orientation
                    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y),
                                     1.0 - 2.0 * (q.y * q.y + q.z * q.z))
                    chairs.append({"position": [pose.position.x, pose.position.y,
                                                pose.position.z], "yaw": yaw})
                out.append({"stamp": stamp, "chairs": chairs})
    except BagError as exc:
        raise ValueError(str(exc)) from exc
    if not out:
        raise ValueError(f"{path}: no {topic} message")
    return out


def read_detections(path: Path) -> list[dict[str, Any]]:
    """The JSON lines of ``detect`` (``ValueError`` naming the line when malformed), or the
    lines of a recording's ``/chairs`` (:func:`detections_from_recording`)."""
    if is_recording(path):
        return detections_from_recording(path)
    out = []
    with path.open(encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
                float(d["stamp"])
                list(d["chairs"])
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{path}:{n}: not a detection line ({exc})") from exc
            out.append(d)
    return out


def _pair(det: np.ndarray, truth: np.ndarray, gate: float) -> list[tuple[int, int, float]]:
    if len(det) == 0 or len(truth) == 0:
        return []
    d = np.linalg.norm(det[:, None, :] - truth[None, :, :], axis=2)
    cost = np.where(d <= gate, d, 1e6)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c), float(d[r, c])) for r, c in zip(rows, cols, strict=True)
            if d[r, c] <= gate]


def _match_parts(score: SceneScore, reported: list[dict[str, Any]], truth: Any) -> None:
    types = {p.get("type", "") for p in reported} | {p.part_type for p in truth.parts}
    for t in types:
        if t not in PART_TOLERANCE:
            continue
        rep = np.array([p["center"] for p in reported if p.get("type") == t],
                       dtype=np.float64).reshape(-1, 3)
        tru = np.array([p.center_m for p in truth.parts if p.part_type == t],
                       dtype=np.float64).reshape(-1, 3)
        tol, horizontal = PART_TOLERANCE.get(t, _DEFAULT_PART_TOLERANCE)
        a, b = (rep[:, :2], tru[:, :2]) if horizontal else (rep, tru)
        pairs = _pair(a, b, tol)
        score.parts_reported[t] = score.parts_reported.get(t, 0) + len(rep)
        score.parts_true[t] = score.parts_true.get(t, 0) + len(tru)
        score.parts_matched[t] = score.parts_matched.get(t, 0) + len(pairs)
        score.parts_found[t] = score.parts_found.get(t, 0) + len(pairs)


def passes(lines: Sequence[dict[str, Any]], jump_s: float = 1.0) -> list[list[dict[str, Any]]]:
    """``lines`` (in the order they were written) cut where the stamps jump back by more
    than ``jump_s`` (:class:`~chair_perception.core.stamps.StampGuard`, as the nodes see
    it): the passes of a looping run (``make demo``, a looping bag), each of which the graph
    began from an empty map."""
    guard = StampGuard(jump_s)
    out: list[list[dict[str, Any]]] = []
    for line in lines:
        if guard.check(float(line["stamp"])) == "jump" or not out:
            out.append([])
        out[-1].append(line)
    return out


def evaluate_passes(name: str, cut: Sequence[Sequence[dict[str, Any]]], truth: Any,
                    **kwargs: Any) -> SceneScore:
    """:func:`evaluate_scene` of each pass (:func:`passes`) against the same truth, pooled:
    a chair's first find and what is known at the end are each pass's own."""
    score = SceneScore(name)
    for part in cut:
        score.merge(evaluate_scene(name, part, truth, **kwargs))
    return score


def evaluate_scene(
    name: str,
    lines: Sequence[dict[str, Any]],
    truth: Any,
    *,
    match_distance_m: float = 0.3,
    min_view_frames: int = 8,
    near_m: float = 0.6,
) -> SceneScore:
    """Score one recording's detection lines against its ``GroundTruth``."""
    score = SceneScore(name)
    frames = list(truth.frames)
    if not frames:
        raise ValueError(f"{name}: ground truth has no frames")
    stamps = np.array([f.stamp_s for f in frames])
    period = float(np.median(np.diff(stamps))) if len(stamps) > 1 else 1.0
    if lines:
        # A run stopped early (a pass cut by --duration) is scored up to its last line: the
        # chairs it never came to are not missed at its end.
        end = max(float(line["stamp"]) for line in lines) + 0.5 * period
        keep = max(1, int(np.count_nonzero(stamps <= end)))
        frames, stamps = frames[:keep], stamps[:keep]
    chairs = [o for o in truth.objects if o.kind == "chair"]
    others = [o for o in truth.objects if o.kind != "chair"]
    chair_ids = [c.object_id for c in chairs]
    # Cumulative in-view frame counts of each chair over the ground-truth frames.
    view_counts = np.zeros((len(frames), len(chairs)), dtype=np.int64)
    running = np.zeros(len(chairs), dtype=np.int64)
    first_in_view: dict[int, int] = {}
    for k, f in enumerate(frames):
        ids = set(f.in_view)
        for j, cid in enumerate(chair_ids):
            if cid in ids:
                running[j] += 1
                first_in_view.setdefault(cid, k)
        view_counts[k] = running
    first_detected: dict[int, int] = {}
    last_pairs: set[int] = set()
    for line in sorted(lines, key=lambda d: float(d["stamp"])):
        stamp = float(line["stamp"])
        k = int(np.argmin(np.abs(stamps - stamp)))
        if abs(stamps[k] - stamp) > 0.5 * period:
            score.unmatched_lines += 1
            continue
        f = frames[k]
        t = f.T_odom_world
        true_pos = np.array([t[:3, :3] @ c.position_m + t[:3, 3] for c in chairs]).reshape(-1, 3)
        true_yaw = np.array([c.yaw_rad for c in chairs]) + math.atan2(t[1, 0], t[0, 0])
        reported = list(line["chairs"])
        det = np.array([c["position"] for c in reported], dtype=np.float64).reshape(-1, 3)
        pairs = _pair(det, true_pos, match_distance_m)
        score.frames += 1
        score.reported += len(reported)
        score.true_positive += len(pairs)
        score.false_positive += len(reported) - len(pairs)
        paired_det = {r for r, _, _ in pairs}
        for r in range(len(reported)):
            if r in paired_det:
                continue
            if others:
                centres = np.array([t[:3, :3] @ o.position_m + t[:3, 3] for o in others])
                d = np.linalg.norm(centres[:, :2] - det[r, :2], axis=1)
                j = int(np.argmin(d))
                kind = others[j].kind if d[j] <= near_m else "nothing"
            else:
                kind = "nothing"
            score.false_near[kind] = score.false_near.get(kind, 0) + 1
        paired_truth = {c: r for r, c, _ in pairs}
        in_view = set(f.in_view)
        for j, cid in enumerate(chair_ids):
            if cid in in_view and view_counts[k, j] >= min_view_frames:
                score.expected += 1
                hit = j in paired_truth
                score.recalled += hit
                score.missed_after_first += not hit and cid in first_detected
                w = chairs[j].position_m
                rng = math.hypot(w[0] - f.true_pose[0], w[1] - f.true_pose[1])
                label = next(lb for lb, lo, hi in RANGE_BINS_M if lo <= rng < hi)
                score.range_expected[label] = score.range_expected.get(label, 0) + 1
                score.range_recalled[label] = score.range_recalled.get(label, 0) + hit
        for r, c, dist in pairs:
            score.centre_errors_m.append(dist)
            score.centre_errors_xy_m.append(float(np.linalg.norm(det[r, :2] - true_pos[c, :2])))
            score.centre_errors_z_m.append(float(det[r, 2] - true_pos[c, 2]))
            yaw = float(reported[r].get("yaw", 0.0))
            score.yaw_errors_deg.append(
                abs(math.degrees(math.remainder(yaw - true_yaw[c], 2 * math.pi)))
            )
            first_detected.setdefault(chair_ids[c], k)
            # A /chairs PoseArray has no parts, a chair modelled as a mesh no part boxes:
            # nothing to score.
            if "parts" in reported[r] and chairs[c].parts:
                _match_parts(score, list(reported[r]["parts"]), chairs[c].transformed(t))
        last_pairs = set(paired_truth)
    for j, cid in enumerate(chair_ids):
        if view_counts[-1, j] >= min_view_frames:
            score.seen_chairs += 1
            if j in last_pairs:
                score.known_at_end += 1
        if cid in first_in_view and view_counts[-1, j] >= min_view_frames:
            if cid in first_detected:
                score.frames_to_first.append(max(0, first_detected[cid] - first_in_view[cid]))
            else:
                score.never_detected += 1
    return score


def _fmt(v: Any, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def table(summaries: Sequence[dict[str, Any]]) -> str:
    head = (f"{'scene':<28}{'frames':>7}{'recall':>8}{'prec':>7}{'FP/fr':>7}{'err cm':>8}"
            f"{'yaw °':>7}{'1st':>5}{'end':>6}  parts P/R leg seat back")
    rows = [head, "-" * len(head)]
    for s in summaries:
        err = s["seat_centre_error_m_median"]
        parts = s["parts"]
        pr = " ".join(
            f"{_fmt(parts.get(t, {}).get('precision'), '.2f')}/"
            f"{_fmt(parts.get(t, {}).get('recall'), '.2f')}" for t in ("leg", "seat", "back")
        )
        rows.append(
            f"{s['scene'][:27]:<28}{s['frames']:>7}{_fmt(s['in_view_recall'], '.3f'):>8}"
            f"{_fmt(s['precision'], '.3f'):>7}{_fmt(s['false_chairs_per_frame'], '.3f'):>7}"
            f"{_fmt(None if err is None else 100 * err, '.1f'):>8}"
            f"{_fmt(s['yaw_error_deg_median'], '.1f'):>7}"
            f"{_fmt(s['frames_to_first_detection_median'], '.0f'):>5}"
            f"{_fmt(s['chairs_known_at_end'], '.2f'):>6}  {pr}"
        )
    return "\n".join(rows)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("detections", nargs="+", type=Path,
                        help="detection JSON lines files (from detect) or recordings of the "
                        "graph with /chairs (launch --record), or one folder of recordings")
    parser.add_argument("--truth", action="append", type=Path, default=[],
                        help="ground_truth.json (or its recording folder), one per detections "
                        "file, in the same order")
    parser.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    parser.add_argument("--match-distance-m", type=float, default=0.3,
                        help="largest seat-centre distance of a correct chair (default 0.3)")
    parser.add_argument("--min-view-frames", type=int, default=8,
                        help="frames in view before a chair counts for recall (default 8)")


def _pairs(args: argparse.Namespace) -> list[tuple[str, Path, Path]]:
    if len(args.detections) == 1 and args.detections[0].is_dir() and not args.truth \
            and not (args.detections[0] / "metadata.yaml").is_file():
        root = args.detections[0]
        out = []
        for sub in sorted(p for p in root.iterdir() if (p / "ground_truth.json").is_file()):
            for cand in (sub / "detections.jsonl", root / f"{sub.name}.jsonl"):
                if cand.is_file():
                    out.append((sub.name, cand, sub / "ground_truth.json"))
                    break
        if not out:
            raise ValueError(f"{root}: no recording with ground_truth.json and detections")
        return out
    if len(args.truth) != len(args.detections):
        raise ValueError(f"{len(args.detections)} detections files but {len(args.truth)} "
                         "--truth files; give one --truth a detections file")
    out = []
    for det, tru in zip(args.detections, args.truth, strict=True):
        name = tru.name if tru.is_dir() else tru.parent.name
        out.append((name or det.stem, det, tru))
    return out


def run(args: argparse.Namespace) -> int:
    from chair_perception.core.ground_truth import load_ground_truth

    try:
        pairs = _pairs(args)
        scores = []
        for name, det, tru in pairs:
            truth = load_ground_truth(tru)
            lines = read_detections(det)
            cut = passes(lines)
            if len(cut) > 1:
                print(f"evaluate: {det}: {len(cut)} passes (the stamps start again: a looping "
                      "run), each scored from its own start")
            scores.append(evaluate_passes(name, cut, truth,
                                          match_distance_m=args.match_distance_m,
                                          min_view_frames=args.min_view_frames))
    except (OSError, ValueError) as exc:
        msg = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        where = f" {exc.filename}" if isinstance(exc, OSError) and exc.filename else ""
        print(f"evaluate:{where} {' '.join(str(msg).split())}", file=sys.stderr)
        return 2
    total = SceneScore("overall")
    for s in scores:
        total.merge(s)
    summaries = [s.summary() for s in scores]
    overall = total.summary()
    print(table([*summaries, overall] if len(summaries) > 1 else summaries))
    by_range = overall["in_view_recall_by_range"]
    print("in-view recall by range: " + ", ".join(
        f"{label} {_fmt(v['recall'], '.3f')} ({v['expected']} chair-frames)"
        for label, v in by_range.items()))
    xy, z = overall["seat_centre_error_xy_m_median"], overall["seat_centre_error_z_m_median"]
    if xy is not None and z is not None:
        print(f"seat-centre error (the err column, 3D) horizontally {100 * xy:.1f} cm median, "
              f"in height {100 * z:+.1f} cm median (reported minus true)")
    missed = overall["missed_chair_frames"]
    print(f"missed in-view chair-frames: {missed['before_first_detection']} before the chair "
          f"was first found, {missed['after_first_detection']} after")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"scenes": summaries, "overall": overall,
                                         "match_distance_m": args.match_distance_m,
                                         "min_view_frames": args.min_view_frames},
                                        indent=2) + "\n")
    return 0
