"""The papers' pictures as PNG, from the command line (``chair-perception plot``).

- ``plot counts BAG --out FILE.png [--frames N]``: P(R_k = r) over the frames k for every
  part type, and the maximum vote strength with the verification threshold (first paper
  figure 7a, second paper figures 4a and 5c). Colours as the papers': black none, red 1,
  green 2, blue 3, magenta 4, yellow 5, cyan 6.
- ``plot snapshot BAG --frame K --out FILE.png``: frame K (0-based processed cloud) from
  above and in perspective: the registered cloud (grey), the voxels coloured by shape factor
  (r, g, b = linear, planar, spherical), the particles (coloured by their part count, size by
  weight), the estimated part boxes (legs red, seats green, backs blue) and the verified
  chairs (first paper figures 2, 5, 7b; second paper figures 1, 5).
- ``plot roc --out FILE.png``: the part classifiers' ROC curves on held-out chair designs
  (first paper figure 6), from ``roc`` data in ``config/models/training_metrics.json`` when
  ``train`` wrote it, otherwise recomputed with the shipped models on a few held-out runs.

The pipeline runs as ``detect`` runs it (:class:`chair_perception.tools.frames.FrameRunner`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from chair_perception.core.pipeline import PipelineConfig

#: Colours of the part counts r = 0, 1, 2, ... (first paper, figure 7).
COUNT_COLOURS = ("black", "red", "green", "blue", "magenta", "gold", "cyan", "orange",
                 "purple")
PART_COLOURS = {"leg": (0.9, 0.1, 0.1), "seat": (0.1, 0.7, 0.1), "back": (0.1, 0.3, 0.9)}
OTHER_PART_COLOUR = (0.5, 0.5, 0.5)
MAX_CLOUD_POINTS = 6000
MAX_VOXELS = 8000
MAX_PARTICLES = 150


@dataclass
class Snapshot:
    """What one frame shows (odom frame, metres)."""

    index: int
    stamp_s: float
    cloud_m: NDArray[np.float64]                 # (P, 3) registered points (subsampled)
    voxel_centers_m: NDArray[np.float64]         # (V, 3)
    shape_factors: NDArray[np.float32]           # (V, 3)
    voxel_size_m: NDArray[np.float64]            # (3,)
    particles: dict[str, tuple[Any, Any, Any]]   # type -> boxes (N, M, 7), counts, weights
    parts: dict[str, Any]                        # type -> PartEstimates
    verified: list[Any]
    chairs: list[Any]
    camera_xyz_m: NDArray[np.float64]            # (3,)


@dataclass
class RunRecord:
    """Per-frame figures of one run of the pipeline over a recording."""

    stamps_s: list[float] = field(default_factory=list)
    counts: dict[str, list[NDArray[np.float64]]] = field(default_factory=dict)
    max_vote: list[float] = field(default_factory=list)
    verified: list[int] = field(default_factory=list)
    verified_scores: list[list[float]] = field(default_factory=list)
    verified_positions: list[NDArray[np.float64]] = field(default_factory=list)  # (C, 3)
    legs: list[NDArray[np.float64]] = field(default_factory=list)  # (K, 3) published legs
    lines: list[dict[str, Any]] = field(default_factory=list)
    snapshots: dict[int, Snapshot] = field(default_factory=dict)
    drops: dict[str, int] = field(default_factory=dict)
    threshold: float = 0.0

    def count_matrix(self, part_type: str) -> NDArray[np.float64]:
        """(F, M+1) P(R_k = r) of ``part_type``."""
        return np.array(self.counts.get(part_type, []), dtype=np.float64)


def collect_run(bag: str | Path, config: PipelineConfig, *, max_frames: int = 0,
                snapshot_frames: tuple[int, ...] = (), votes: bool = True,
                rng: np.random.Generator | None = None) -> RunRecord:
    """Run the pipeline over ``bag``; keep counts, max votes, detect's lines and snapshots."""
    from chair_perception.core.pipeline import Pipeline
    from chair_perception.core.preprocess import register_points
    from chair_perception.tools.detect import frame_to_json
    from chair_perception.tools.frames import FrameRunner, max_vote

    pipeline = Pipeline(config)
    runner = FrameRunner(bag, config, pipeline=pipeline, max_frames=max_frames)
    rec = RunRecord(threshold=float(config.verifier.vote_threshold))
    rng = rng if rng is not None else np.random.default_rng(0)
    for result, ex in runner:
        rec.stamps_s.append(result.stamp_s)
        for t, est in result.parts.items():
            rec.counts.setdefault(t, []).append(np.asarray(est.count_probabilities, float))
        rec.max_vote.append(max_vote(pipeline, result) if votes else
                            max((c.score for c in result.verified), default=0.0))
        rec.verified.append(len(result.verified))
        rec.verified_scores.append([float(c.score) for c in result.verified])
        rec.verified_positions.append(
            np.array([c.position_m for c in result.verified], np.float64).reshape(-1, 3))
        legs = result.parts.get("leg")
        rec.legs.append(np.zeros((0, 3)) if legs is None else
                        np.asarray(legs.centers_m, np.float64).reshape(-1, 3))
        rec.lines.append(frame_to_json(result))
        if ex.index in snapshot_frames:
            pts = register_points(pipeline.preprocessor.last_optical, ex.T_odom_base,
                                  config.preprocessor)
            if len(pts) > MAX_CLOUD_POINTS:
                pts = pts[rng.choice(len(pts), MAX_CLOUD_POINTS, replace=False)]
            cam = ex.T_odom_base @ config.preprocessor.T_base_optical
            rec.snapshots[ex.index] = Snapshot(
                ex.index, result.stamp_s, np.asarray(pts, np.float64),
                result.voxels.centers_m, result.voxels.shape_factors,
                np.asarray(result.voxels.voxel_size_m, np.float64),
                {t: f.particles() for t, f in pipeline.filters.items()},
                dict(result.parts), list(result.verified), list(result.chairs),
                np.asarray(cam[:3, 3], np.float64))
    rec.drops = dict(runner.drops)
    return rec


# --------------------------------------------------------------------------- drawing


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, out: str | Path) -> Path:
    """Lay out ``fig``, write it as PNG to ``out`` (folders made as needed), close it."""
    fig.tight_layout()
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    _plt().close(fig)
    return path


def plot_counts(rec: RunRecord, out: str | Path, *, title: str = "",
                marks: dict[str, float] | None = None) -> Path:
    """P(R_k = r) over k for each part type, and the maximum vote strength (last row)."""
    plt = _plt()
    types = list(rec.counts)
    fig, axes = plt.subplots(len(types) + 1, 1, figsize=(8, 1.7 * (len(types) + 1) + 0.6),
                             dpi=100, sharex=True, squeeze=False)
    k = np.arange(len(rec.stamps_s))
    for ax, t in zip(axes[:-1, 0], types, strict=True):
        p = rec.count_matrix(t)
        for r in range(p.shape[1] if p.ndim == 2 else 0):
            ax.plot(k, p[:, r], color=COUNT_COLOURS[r % len(COUNT_COLOURS)], lw=1.2,
                    label="none" if r == 0 else str(r))
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel(f"P(R={'r'}) {t}")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, ncol=min(9, max(1, p.shape[1])), frameon=False)
    ax = axes[-1, 0]
    ax.plot(k, rec.max_vote, color="k", lw=1.2, label="max vote")
    ax.axhline(rec.threshold, color="tab:orange", ls="--", lw=1,
               label=f"threshold {rec.threshold:g}")
    ver = np.flatnonzero(np.asarray(rec.verified) > 0)
    if len(ver):
        ax.plot(ver, np.asarray(rec.max_vote)[ver], "o", ms=2, color="tab:green",
                label="chair verified")
    ax.set_ylabel("max vote")
    ax.set_xlabel("frame k")
    ax.grid(alpha=0.3)
    ax.set_ylim(0.0, 1.25 * max(max(rec.max_vote, default=0.0), rec.threshold))
    ax.legend(loc="upper left", fontsize=7, ncol=3, frameon=False)
    for name, x in (marks or {}).items():
        for a in axes[:, 0]:
            a.axvline(x, color="grey", ls=":", lw=1)
        axes[0, 0].text(x, 1.0, f" {name}", fontsize=7, va="top", color="grey")
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, out)


def _box_corners(center: Any, size: Any, yaw: float) -> NDArray[np.float64]:
    """(8, 3) corners of a box turned by ``yaw`` about z."""
    h = 0.5 * np.asarray(size, np.float64)
    sx, sy, sz = np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")
    local = np.stack([sx.ravel() * h[0], sy.ravel() * h[1], sz.ravel() * h[2]], axis=1)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return local @ rot.T + np.asarray(center, np.float64)


_EDGES = [(0, 1), (0, 2), (0, 4), (1, 3), (1, 5), (2, 3), (2, 6), (3, 7), (4, 5), (4, 6),
          (5, 7), (6, 7)]


def _draw_box(ax2: Any, ax3: Any, center: Any, size: Any, yaw: float, colour: Any,
              lw: float = 1.2) -> None:
    c = _box_corners(center, size, yaw)
    top = c[[0, 2, 6, 4, 0], :2]  # z = -h corners in ring order (x-, y-), (x-, y+), ...
    ax2.plot(top[:, 0], top[:, 1], color=colour, lw=lw)
    for i, j in _EDGES:
        ax3.plot(*zip(c[i], c[j], strict=True), color=colour, lw=lw)


def _frame_limits(snap: Snapshot) -> tuple[NDArray[np.float64], float, float]:
    """Centre (3,), half width (m) and top (m) of the region to draw: the estimated parts
    (± 1 m) when there are any, else the bulk of the voxels."""
    cam = snap.camera_xyz_m
    centres = [np.asarray(e.centers_m).reshape(-1, 3) for e in snap.parts.values()]
    centres = [c for c in centres if len(c)]
    if centres:
        allc = np.concatenate(centres)
        lo, hi = allc.min(axis=0) - 1.0, allc.max(axis=0) + 1.0
    elif len(snap.voxel_centers_m):
        lo = np.percentile(snap.voxel_centers_m, 2, axis=0) - 0.1
        hi = np.percentile(snap.voxel_centers_m, 98, axis=0) + 0.1
    elif len(snap.cloud_m):
        lo, hi = snap.cloud_m.min(axis=0), snap.cloud_m.max(axis=0)
    else:
        lo, hi = cam - 1.0, cam + 1.0
    half = 0.5 * float(max(hi[0] - lo[0], hi[1] - lo[1]))
    mid = 0.5 * (lo + hi)
    return mid, half, max(1.2, float(hi[2]))


def _inside(p: NDArray[np.float64], mid: NDArray[np.float64], half: float,
            top: float) -> NDArray[np.bool_]:
    return np.asarray((np.abs(p[:, 0] - mid[0]) <= half) & (np.abs(p[:, 1] - mid[1]) <= half)
                      & (p[:, 2] <= top) & (p[:, 2] >= 0.0))


def plot_snapshot(snap: Snapshot, out: str | Path, *, title: str = "",
                  rng: np.random.Generator | None = None) -> Path:
    """A frame from above (left) and in perspective (right)."""
    plt = _plt()
    rng = rng if rng is not None else np.random.default_rng(0)
    fig = plt.figure(figsize=(12, 5.6), dpi=90)
    ax2 = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    mid, half, top = _frame_limits(snap)
    cloud = snap.cloud_m[_inside(snap.cloud_m, mid, half, top)]
    ax2.scatter(cloud[:, 0], cloud[:, 1], s=0.3, c="0.75", lw=0, rasterized=True)
    ax3.scatter(cloud[:, 0], cloud[:, 1], cloud[:, 2], s=0.3, c="0.75", lw=0,
                depthshade=False, rasterized=True)
    vc, sf = snap.voxel_centers_m, np.clip(np.asarray(snap.shape_factors, np.float64), 0, 1)
    keep = _inside(vc, mid, half, top)
    vc, sf = vc[keep], sf[keep]
    if len(vc) > MAX_VOXELS:
        keep = rng.choice(len(vc), MAX_VOXELS, replace=False)
        vc, sf = vc[keep], sf[keep]
    if len(vc):
        order = np.argsort(vc[:, 2])  # the top voxels drawn last in the view from above
        ax2.scatter(vc[order, 0], vc[order, 1], s=1.5, c=sf[order], lw=0, rasterized=True)
        ax3.scatter(vc[:, 0], vc[:, 1], vc[:, 2], s=1.5, c=sf, lw=0, depthshade=False,
                    rasterized=True)
    for t, (boxes, counts, weights) in snap.particles.items():
        n = len(counts)
        idx = rng.choice(n, min(n, MAX_PARTICLES), replace=False) if n else np.zeros(0, int)
        wmax = float(np.max(weights)) if n and np.max(weights) > 0 else 1.0
        for i in idx:
            r = int(counts[i])
            if r == 0:
                continue
            cen = boxes[i, :r, :3]
            cen = cen[_inside(cen, mid, half, top)]
            size = 2 + 14 * float(weights[i]) / wmax
            colour = COUNT_COLOURS[r % len(COUNT_COLOURS)]
            ax2.scatter(cen[:, 0], cen[:, 1], s=size, c=colour, marker="+", lw=0.5, alpha=0.5)
            ax3.scatter(cen[:, 0], cen[:, 1], cen[:, 2], s=size, c=colour, marker="+",
                        lw=0.5, alpha=0.4, depthshade=False)
        del t
    for t, est in snap.parts.items():
        colour = PART_COLOURS.get(t, OTHER_PART_COLOUR)
        for c, s, y in zip(est.centers_m, est.sizes_m, est.yaws_rad, strict=True):
            _draw_box(ax2, ax3, c, s, float(y), colour, lw=1.0)
    for ch in snap.verified:
        p = np.asarray(ch.position_m)
        for part in ch.parts:
            _draw_box(ax2, ax3, part.center_m, part.size_m, float(part.yaw_rad),
                      PART_COLOURS.get(part.part_type, OTHER_PART_COLOUR), lw=2.2)
        d = 0.3 * np.array([math.cos(ch.yaw_rad), math.sin(ch.yaw_rad)])
        ax2.annotate("", xy=(p[0] + d[0], p[1] + d[1]), xytext=(p[0], p[1]),
                     arrowprops={"arrowstyle": "->", "color": "k", "lw": 1.5})
        ax2.text(p[0], p[1], f" chair {ch.score:.1f}", fontsize=8)
        ax3.scatter([p[0]], [p[1]], [p[2]], s=40, c="k", marker="*")
    cam = snap.camera_xyz_m
    ax2.set_xlim(mid[0] - half, mid[0] + half)
    ax2.set_ylim(mid[1] - half, mid[1] + half)
    if abs(cam[0] - mid[0]) <= half and abs(cam[1] - mid[1]) <= half:
        ax2.plot([cam[0]], [cam[1]], "k^", ms=7)
    ax3.set_xlim(mid[0] - half, mid[0] + half)
    ax3.set_ylim(mid[1] - half, mid[1] + half)
    ax3.set_zlim(0.0, top)
    ax2.set_aspect("equal", adjustable="box")
    ax2.set_xlabel("x odom (m)")
    ax2.set_ylabel("y odom (m)")
    ax2.set_title("from above", fontsize=9)
    ax3.set_xlabel("x")
    ax3.set_ylabel("y")
    ax3.set_zlabel("z")
    ax3.view_init(elev=25, azim=200)
    ax3.set_title("perspective", fontsize=9)
    fig.suptitle(title or f"frame {snap.index} (t = {snap.stamp_s:.2f} s): voxels r,g,b = "
                 "linear, planar, spherical; + particles by part count; boxes: legs red, "
                 "seat green, back blue; bold = verified chair", fontsize=9)
    return _save(fig, out)


# --------------------------------------------------------------------------- ROC


def roc_curves(models_dir: Path, types: tuple[str, ...], *, runs: int = 6,
               log: Any = None) -> dict[str, dict[str, Any]]:
    """type -> {"fpr", "tpr", "auc", "source"}: stored by ``train`` when available (``roc``
    of ``training_metrics.json``), else recomputed with the shipped model on ``runs``
    held-out runs (``train``'s evaluation runs: held-out designs, seeds >= 10000)."""
    metrics_path = models_dir / "training_metrics.json"
    metrics = json.loads(metrics_path.read_text()) if metrics_path.is_file() else {}
    out: dict[str, dict[str, Any]] = {}
    missing = []
    for t in types:
        m = metrics.get(t, {}) if isinstance(metrics.get(t), dict) else {}
        roc = m.get("roc")
        if isinstance(roc, dict) and "fpr" in roc and "tpr" in roc:
            out[t] = {"fpr": np.asarray(roc["fpr"]), "tpr": np.asarray(roc["tpr"]),
                      "auc": m.get("auc_heldout"), "source": "training_metrics.json"}
        else:
            missing.append(t)
    if missing:
        from sklearn.metrics import roc_auc_score, roc_curve

        from chair_perception.core.classifier import PartClassifier
        from chair_perception.tools import train

        cfg_dir = train._config_dir()
        cfgs = {t: train.load_filter_config(t, cfg_dir) for t in missing}
        _, evaluation = train.plan_runs(False)
        evaluation = evaluation[:runs]
        if log:
            log(f"plot roc: no stored ROC data for {', '.join(missing)}; recomputing on "
                f"{len(evaluation)} held-out runs")
        models = {t: PartClassifier.load(models_dir / f"{t}.json", part_type=t)
                  for t in missing}
        specs = {t: models[t].feature_spec for t in missing}  # each model's own layout
        data = train.collect(evaluation, cfgs, specs, 6, 12.0, 1, log or (lambda _m: None))
        for t in missing:
            clf = models[t]
            x = np.concatenate([d[0] for d in data[t]])
            y = np.concatenate([d[1] for d in data[t]])
            p = clf.predict_proba(x)
            fpr, tpr, _ = roc_curve(y, p)
            out[t] = {"fpr": fpr, "tpr": tpr, "auc": float(roc_auc_score(y, p)),
                      "boxes": len(y),
                      "source": f"recomputed on {len(evaluation)} of train's held-out runs"}
    return out


def plot_roc(curves: dict[str, dict[str, Any]], out: str | Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 5), dpi=100)
    for t, c in curves.items():
        auc = c.get("auc")
        label = f"{t}" + (f": AUC {auc:.3f}" if auc is not None else "") + (
            f" ({c['boxes']} boxes)" if "boxes" in c else "")
        ax.plot(c["fpr"], c["tpr"], lw=2, color=PART_COLOURS.get(t, OTHER_PART_COLOUR),
                label=label)
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    sources = sorted({c["source"] for c in curves.values()})
    ax.set_title("part classifiers, held-out chair designs\n(" + "; ".join(sources) + ")",
                 fontsize=8)
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    return _save(fig, out)


# --------------------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", required=True)
    c = sub.add_parser("counts", help="P(R=r) over time and the max vote strength")
    c.add_argument("bag", type=Path, help="recording (rosbag2 folder or .mcap)")
    c.add_argument("--out", type=Path, required=True, help="PNG to write")
    c.add_argument("--frames", type=int, default=0, help="at most N frames (0 = all)")
    s = sub.add_parser("snapshot", help="one frame from above and in perspective")
    s.add_argument("bag", type=Path, help="recording (rosbag2 folder or .mcap)")
    s.add_argument("--frame", type=int, required=True, help="processed frame K (0-based)")
    s.add_argument("--out", type=Path, required=True, help="PNG to write")
    r = sub.add_parser("roc", help="the part classifiers' ROC curves")
    r.add_argument("--out", type=Path, required=True, help="PNG to write")
    r.add_argument("--models", type=Path, default=None,
                   help="folder of the models (default: the package's config/models)")
    r.add_argument("--runs", type=int, default=6,
                   help="held-out runs to recompute the ROC on, when train stored none")
    for p in (c, s):
        p.add_argument("--params", action="append", default=[], metavar="FILE",
                       help="parameter YAML overriding the nodes' files (repeatable)")


def run(args: argparse.Namespace) -> int:
    from chair_perception.errors import ChairPerceptionError
    from chair_perception.tools.detect import load_pipeline_config, package_config_dir

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    try:
        if args.what == "roc":
            models = args.models or package_config_dir() / "models"
            types = load_pipeline_config().part_types
            path = plot_roc(roc_curves(models, types, runs=args.runs, log=log), args.out)
        else:
            config = load_pipeline_config(args.params)
            if args.what == "counts":
                if args.frames < 0:
                    raise ValueError("--frames must be >= 0")
                rec = collect_run(args.bag, config, max_frames=args.frames)
                if not rec.stamps_s:
                    raise ValueError(f"{args.bag}: no cloud could be processed")
                path = plot_counts(rec, args.out, title=f"{args.bag.name}: part counts and "
                                   "the maximum vote")
            else:
                if args.frame < 0:
                    raise ValueError("--frame must be >= 0")
                rec = collect_run(args.bag, config, max_frames=args.frame + 1,
                                  snapshot_frames=(args.frame,), votes=False)
                if args.frame not in rec.snapshots:
                    raise ValueError(f"{args.bag} has only {len(rec.stamps_s)} processed "
                                     f"frames; --frame {args.frame} is beyond them")
                path = plot_snapshot(rec.snapshots[args.frame], args.out)
    except (ChairPerceptionError, ValueError, OSError) as exc:
        print(f"plot: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(f"plot: wrote {path} ({path.stat().st_size / 1024:.0f} kB)")
    return 0
