"""Structure verification: from estimated parts to chairs (second paper, section II.B).

Every estimated part (a box from one of the part filters) casts its votes for the seat centre
into a 3D voting grid, following the implicit shape model (:mod:`.shape_model`): a ring of
radius ``radial_mean_m`` around the part, ``dz_mean_m`` below it, Gaussian across, the model's
spread inflated by the part's position std. Each vote peaks at the part type's weight (1 by
default, the paper's equal weights), so the value of the voting space counts agreeing parts and
the paper's threshold of 2.9 means "about three parts agree".

Local maxima of the voting space (non-maximum suppression with
``scipy.ndimage.maximum_filter``) above the threshold are chair hypotheses. At each hypothesis,
strongest first, the model's parts are projected back and compared with the estimated parts
(the box check: position within the model's spread and extents within a factor of the model's);
the parts that pass belong to that hypothesis and to no other. With ``retry_min_vote`` > 0 the
maxima are found in a window of a third of the suppression radius, and one within the radius
of a stronger maximum that failed is examined too when it reaches ``retry_min_vote``: a part
estimate beside its place (an office chair's seat slid 20 cm sideways onto an arm) makes the
strongest maximum there, and that one fails, while the chair's column and back agree at its
place 20 cm away. The hypothesis becomes a chair
when the votes of its own parts still reach the threshold and every required part type (the
back, by default) is among them — with ``required_min_vote_fraction`` > 0, one part of each
required type must also vote at least that share of its peak at the chair: the box check is
lenient (unseen designs), so without it a stray box over a stool's seat passes as its back.
With ``refit_without_seat``, a hypothesis that fails with a seat estimate among its parts is
fitted again to its other parts and checked once more there: the seat's vote is the sharpest
(the model puts it at the centre itself), so a far seat estimate slid 15–20 cm beside its
place (onto an office chair's arm) pulls the maximum off the chair, where its back fails the
box check.

Why a table or a stool is no chair: both have legs and a plate. The shape model's Gaussians
already keep most of their votes apart (a table's plate is about 0.72 m high, not 0.45 m; its
legs stand on a wider ring), but a stool has the legs and seat of a chair. What no stool or table
has is a back at the right place above and beside the seat, so the back is a required part type.
A table's leg under its edge can still look like a post with a "back" above it, a wall or a
cabinet front like a back with legs, and two neighbouring chairs' parts like a third chair.
Given the frame's occupied voxels, three checks of the space itself reject them
(:func:`seat_support_share`, :func:`seat_clearance_share`, :func:`below_back_share`): a chair
has something to sit on at its seat centre and room above it — above the centre of its matched
legs too, when three or more carry it (a bar stool's foot ring and upper legs make a "seat"
and a "back" beside the stool, whose real seat is over its legs) — and its back stands on
posts, not on a solid face down to the floor. They measure occupancy in cells, not a design's
shape, and were set on training-design recordings from the measures of every verified
hypothesis (``scripts/voxel_check_measures.py``). What the camera cannot see is not empty:
with the camera's position (``verify(..., camera_xyz)``) and ``seat_hidden_weight`` > 0, a
cell of the seat's square whose line of sight passes the voxels of something well before it
(a table's top in front of a chair behind the table) counts part of an occupied cell
(:class:`LineOfSight`).

A far chair's back is often in the voxels before the back filter holds it (a thin plate of
few, noisy voxels at 4 m). With ``voxel_back_min_share`` > 0, a seat estimate that has
``voxel_back_min_legs`` fitting legs and no fitting back gets one found in the voxels
(:func:`find_voxel_back`: the densest upright plate of the model back's width at the model's
distance, in any direction round the seat), which then votes and is checked like any back.

The chair's pose: the seat centre, refined by a weighted least-squares fit of the model to its
matched parts; the heading from the back (the sitter faces away from it) or, without a back,
from the layout of the legs (then ambiguous by a quarter turn).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from chair_perception.core.config import param, validate
from chair_perception.core.geometry import OccupiedCells, finite_rows, in_square
from chair_perception.core.shape_model import PartModel, ShapeModel
from chair_perception.errors import ConfigError, ModelError

#: File name of the shape model in the package's ``config/models``.
SHAPE_MODEL_FILE = "shape_model.json"


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class ChairPart:
    """A part that belongs to a verified chair (odom frame).

    ``center_m`` (3,) box centre, ``size_m`` (3,) full extents along the box's own x, y, z
    (metres), ``yaw_rad`` rotation of the box about z, ``probability`` its existence
    probability from the part filter (for a back found in the voxels, ``voxel_back_min_share``,
    the share of its plate's cells that hold a voxel).
    """

    part_type: str
    center_m: NDArray[np.float64]
    size_m: NDArray[np.float64]
    yaw_rad: float
    probability: float


@dataclass(frozen=True)
class Chair:
    """A verified chair (odom frame).

    ``position_m`` (3,) seat centre; ``yaw_rad`` the direction the sitter faces (from the seat
    centre towards its front edge); ``score`` the vote strength (from the verifier: the votes
    of its own parts at its position; from the chair map: the track's evidence); ``parts`` its
    matched parts; ``track_id`` and ``in_view`` are set by the chair map.
    """

    position_m: NDArray[np.float64]
    yaw_rad: float
    score: float
    parts: tuple[ChairPart, ...]
    track_id: int = -1
    in_view: bool = True


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class VerifierConfig:
    """Parameters of the structure verifier (node ``structure_verifier``)."""

    part_types: tuple[str, ...] = param(
        ("leg", "seat", "back"), "part types that vote (one /parts/<type> topic each)",
        read_only=True,
    )
    shape_model_path: str = param(
        "", "implicit shape model JSON; empty: the package's config/models/shape_model.json",
        read_only=True,
    )
    vote_grid_resolution_m: float = param(
        0.04, "cell size of the 3D voting grid (m)", low=0.005, high=0.25
    )
    vote_threshold: float = param(
        2.9, "minimum vote strength of a chair (about the number of agreeing parts)",
        low=0.0, high=100.0,
    )
    nms_radius_m: float = param(
        0.3, "radius of the non-maximum suppression in the voting space (m)", low=0.0, high=2.0
    )
    retry_min_vote: float = param(
        0.0, "a maximum within nms_radius_m of a stronger one that failed verification is "
        "examined too when its grid value reaches this (0 = never: plain suppression); the "
        "grid's maxima are then found in a window of a third of the radius", low=0.0,
        high=100.0,
    )
    candidate_fraction: float = param(
        0.7, "a maximum of the (discretised) voting grid is examined when it reaches this "
        "fraction of vote_threshold; the chair's score is then computed exactly",
        low=0.1, high=1.0,
    )
    vote_cutoff_sigma: float = param(
        3.0, "a vote is cast up to this many standard deviations from its ring", low=1.0,
        high=10.0,
    )
    min_vote_std_m: float = param(
        0.05, "floor of the model's radial and vertical spread when voting (m); keeps chair "
        "designs unlike the training ones within reach", low=0.0, high=0.5,
    )
    required_part_types: tuple[str, ...] = param(
        ("back", "seat"), "part types a chair must have among its matched parts (tables and "
        "stools have legs and a plate, not a back; shelves have legs and panels: the back in "
        "its relation to the seat is what only a chair has)",
    )
    min_matched_types: int = param(
        2, "minimum number of distinct part types among a chair's parts", low=1, high=16
    )
    min_matched_parts: int = param(
        1, "minimum number of parts a chair matches (all types together): a back and one "
        "leg may be a table's leg under its edge; a back and two more parts are a chair's "
        "structure", low=1, high=64
    )
    required_min_vote_fraction: float = param(
        0.0, "a required part type counts only when one of its matched parts votes at least "
        "this share of its peak at the chair (it is where the model puts it, not only inside "
        "the box check); 0 = the box check alone", low=0.0, high=1.0,
    )
    min_part_probability: float = param(
        0.5, "parts with a lower existence probability do not vote", low=0.0, high=1.0
    )
    vote_weighting: str = param(
        "model", "peak of a part's vote: 'model' = its type's weight in the shape model "
        "(learned from how well the type tells chairs from tables and stools; the back "
        "counts most), 'equal' = 1 for every part (the paper)", choices=("model", "equal"),
    )
    weight_by_probability: bool = param(
        False, "scale each part's vote by its existence probability (the paper: equal weights)"
    )
    vertical_extent_allowance: float = param(
        0.5, "a part's centre may lie this fraction of the difference between its vertical "
        "extent and the model's away from the model's height without penalty (0 = the "
        "paper's plain Gaussian)", low=0.0, high=1.0,
    )
    max_vertical_allowance_m: float = param(
        0.2, "cap of that vertical allowance (m)", low=0.0, high=1.0
    )
    tangential_part_types: tuple[str, ...] = param(
        ("back",), "part types whose box's long horizontal axis runs across the direction to "
        "the seat centre (a back plate): the box check rejects an elongated one lying along "
        "it (the side panel of a shelf) and the heading uses its axis; [''] = none",
    )
    opposed_part_types: tuple[str, ...] = param(
        ("back",), "part types a chair has on one side only: a second one fitting the model "
        "opposite the first (more than 120° round the seat) rejects the hypothesis (a shelf's "
        "two side panels); [''] = none",
    )
    tangential_min_elongation: float = param(
        1.6, "a box counts as elongated when its long horizontal side is this many times its "
        "short one (then its axis is checked)", low=1.0, high=100.0,
    )
    yaw_layout_kappa: float = param(
        3.0, "concentration of the heading cues that repeat (legs every quarter turn, the "
        "back's and the seat's box axes)", low=0.1, high=100.0,
    )
    yaw_side_kappa: float = param(
        1.5, "concentration of the back's direction from the seat centre as heading cue "
        "(broad: it decides between the legs' quarter turns)", low=0.1, high=100.0,
    )
    yaw_seat_weight: float = param(
        0.5, "weight of the seat box's axes as heading cue (quarter-turn ambiguous)",
        low=0.0, high=10.0,
    )
    match_sigma: float = param(
        2.5, "box check: a part matches the projected model part within this many (inflated) "
        "standard deviations, radially and vertically", low=0.1, high=10.0,
    )
    match_margin_m: float = param(
        0.04, "box check: extra position tolerance (m)", low=0.0, high=1.0
    )
    match_size_ratio: float = param(
        3.0, "box check: the largest horizontal and the vertical extent (+ match_margin_m) "
        "must be at most this factor of the model's (smaller is fine: parts are often seen in "
        "part); 0 disables the size check", low=0.0, high=100.0,
    )
    limit_part_counts: bool = param(
        True, "a chair takes at most as many parts of a type as the most of any training chair"
    )
    refine_position: bool = param(
        True, "refine the seat centre by a least-squares fit of the model to the matched parts"
    )
    refit_without_seat: bool = param(
        False, "a hypothesis that fails with a seat_part_type estimate among its parts is fitted "
        "again to its other parts (two or more) and checked at that centre: a far seat "
        "estimate slid beside its place pulls the hypothesis off the chair, and the back "
        "then fails the box check there"
    )
    max_verify_range_m: float = param(
        0.0, "a hypothesis whose seat centre is farther than this from the camera "
        "(horizontally) is not examined: near the end of a time-of-flight camera's range a "
        "wall's points scatter half a metre deep, and any part can be seen in them; 0 = off "
        "(needs the camera's position)", low=0.0, high=100.0,
    )
    open_below_back_max_occupancy: float = param(
        1.0, "a chair's back stands on legs: below it, between open_below_floor_m and "
        "open_below_seat_gap_m under the seat, at most this share of the cells across the "
        "back's width may be occupied (a wall or a cabinet front is solid down to the floor); "
        "1 = no check. Needs the occupied voxels (verify(..., occupied))", low=0.0, high=1.0,
    )
    open_below_floor_m: float = param(
        0.08, "bottom of the region checked below the back, above the floor (m)", low=0.0,
        high=2.0,
    )
    open_below_seat_gap_m: float = param(
        0.1, "top of the region checked below the back: this far below the seat centre (m)",
        low=0.0, high=2.0,
    )
    open_below_cell_m: tuple[float, ...] = param(
        (0.03, 0.07), "cells of that region: across the back's width, and vertically (m)",
        low=0.005, high=1.0, length=2,
    )
    open_below_depth_m: float = param(
        0.06, "half depth of that region in front of and behind the back's plane (m)",
        low=0.0, high=1.0,
    )
    open_above_back_max_occupancy: float = param(
        1.0, "a chair's back ends: above it, in its plane (the same depth as below) from "
        "open_above_gap_m to open_above_gap_m + open_above_height_m over its top, at most "
        "this share of the cells across its width may be occupied (a wall goes on: the "
        "shadow a chair casts on a wall behind it looks like legs and a back); 1 = no check",
        low=0.0, high=1.0,
    )
    back_seen_min_layers: int = param(
        0, "a matched back is seen now: its box, within half its depth + open_below_depth_m "
        "of its plane, holds the frame's occupied voxels in at least this many voxel "
        "layers (distinct voxel-centre heights). A back estimate the camera does not see "
        "now (kept by its filter from earlier clouds) or a table's edge a layer thick "
        "makes no chair in this frame. 0 = no check. Needs the occupied voxels",
        low=0, high=100,
    )
    back_min_rise_m: float = param(
        0.0, "a chair's back rises over its seat: the frame's occupied voxels in the back's "
        "plane (as open_below_back_max_occupancy's region, at any height) reach at least "
        "this far above the seat centre. A bar stool's upper legs between its foot ring and "
        "its plate pass for a back over a seat at the ring, and end at the plate, 0.2-0.3 m "
        "over it. 0 = no check. Needs the occupied voxels",
        low=0.0, high=2.0,
    )
    open_above_gap_m: float = param(
        0.05, "bottom of the region checked above the back, over the back's top (m)",
        low=0.0, high=2.0,
    )
    open_above_height_m: float = param(
        0.3, "height of the region checked above the back (m)", low=0.01, high=2.0,
    )
    seat_support_min_share: float = param(
        0.0, "a chair has a seat to sit on: at least this share of the cells of a square of "
        "2 seat_support_half_m around the seat centre must hold a voxel within "
        "seat_support_dz_m of the seat's height (a back and legs around empty space are a "
        "table's legs beside a wall, a stool's legs, two chairs' parts); 0 = no check. Needs "
        "the occupied voxels", low=0.0, high=1.0,
    )
    seat_support_min_share_with_seat: float = param(
        -1.0, "seat_support_min_share for a hypothesis with a seat_part_type estimate among "
        "its matched parts: the seat filter has found the plate, and a far seat, seen at a "
        "grazing angle, fills only a few of the square's cells; -1 = seat_support_min_share",
        low=-1.0, high=1.0,
    )
    seat_support_half_m: float = param(
        0.15, "half side of the square of the seat check (m)", low=0.01, high=1.0,
    )
    seat_support_dz_m: float = param(
        0.08, "height tolerance of the seat check around the seat centre (m)", low=0.0,
        high=1.0,
    )
    seat_support_cell_m: float = param(
        0.06, "cell of the seat check's square (m)", low=0.005, high=1.0,
    )
    seat_support_height_search_m: float = param(
        0.0, "the seat check (and its mirror check) also looks this far above and below the "
        "hypothesis' seat height, in steps of seat_support_dz_m, and keeps the best: a "
        "hypothesis without a seat estimate takes its height from legs and back, which puts "
        "a high or low seat a few centimetres off; 0 = the hypothesis' height only",
        low=0.0, high=0.5,
    )
    seat_hidden_weight: float = param(
        0.0, "a cell of the seat check's square that the camera cannot see counts as this "
        "much of an occupied cell: the line of sight to it (at the seat's height) passes an "
        "occupied voxel more than seat_hidden_min_distance_m before it, as a table's top "
        "hides the seat of a chair standing behind the table (its legs seen under the top, "
        "its back over it), or a high back the seat of a chair seen from behind. Only "
        "something that far off counts, not what stands at the seat (a table's own top "
        "hides the space under it). 0 = off. Needs the camera position",
        low=0.0, high=1.0,
    )
    seat_hidden_min_distance_m: float = param(
        0.35, "what hides a seat cell must be at least this far before it along the line of "
        "sight (m)", low=0.0, high=5.0,
    )
    seat_hidden_cell_m: float = param(
        0.05, "lattice of the line-of-sight test of the seat cells (m)", low=0.005, high=1.0,
    )
    seat_hidden_voxel_height_m: float = param(
        0.07, "height of a voxel in the line-of-sight test (the voxel_preprocessor's "
        "voxel_size_m z: a voxel blocks over its height, no gaps between a wall's rows)",
        low=0.0, high=1.0,
    )
    seat_hidden_min_cells: int = param(
        2, "occupied cells a line of sight must pass to be blocked (1: one is enough, as a "
        "thin, sparsely sampled table top seen at a grazing angle leaves; 2: one stray "
        "voxel, a flying pixel, hides nothing)", low=1, high=100,
    )
    seat_hidden_min_share: float = param(
        0.0, "hidden cells count only when at least this share of the square's empty cells "
        "is hidden (a seat hidden whole or mostly, not a few cells behind a stray voxel; "
        "0 = any)", low=0.0, high=1.0,
    )
    seat_hidden_min_parts: int = param(
        0, "hidden cells count only for a hypothesis of at least this many matched parts "
        "(a chair behind a table shows its back and legs; a leg and a back alone, with no "
        "seat seen, is too little to take the unseen square for a seat: an open shelf's "
        "upright and a 'back' on it that hides the square); 0 = any", low=0, high=64,
    )
    seat_hidden_mirror_check: bool = param(
        False, "a seat that passes only through hidden cells is refused when the square "
        "mirrored through a matched back's centre (the back's other side) shows more seat "
        "than its own, by a cell or more: the chair stands there, facing the other way"
    )
    mirror_on_back_axis: bool = param(
        False, "the mirror check's other side on the back's axis: the hypothesis' distance "
        "from an elongated back's plane (tangential_min_elongation) taken to the other side "
        "along the line through the back's centre square to the back, not the hypothesis "
        "reflected through the back's centre. A hypothesis pulled sideways by one leg "
        "mirrors beside the true chair's seat; the seat stands on the back's axis"
    )
    mirror_search_m: float = param(
        0.0, "the mirror checks also look for the other side's seat up to this much farther "
        "from the back than the hypothesis (in steps of seat_support_cell_m): a hypothesis "
        "hugging the back mirrors onto the back's foot, the chair's seat is farther out",
        low=0.0, high=1.0,
    )
    seat_clearance_max_share: float = param(
        1.0, "a chair's seat has room to sit above it: at most this share of the cells of the "
        "same square may hold a voxel between seat_clearance_m above the seat (a table's "
        "legs under its top are no chair), around the seat centre and, with three or more "
        "matched legs, around their centre; 1 = no check. Needs the occupied voxels",
        low=0.0, high=1.0,
    )
    seat_over_clearance_min: float = param(
        -1.0, "the seat check's share minus the clearance check's share must be at least "
        "this: a hypothesis with little to sit on and much above it (a bar stool's foot ring "
        "under its seat) is no chair even when each share alone passes; -1 = no check",
        low=-1.0, high=1.0,
    )
    seatless_over_clearance_min: float = param(
        -1.0, "seat_over_clearance_min for a hypothesis none of whose matched parts is a "
        "seat_part_type estimate: with no seat seen, the voxels must not show much more "
        "above the seat than to sit on (a table's leg and apron, a stool's legs and upper "
        "frame are no chair); the stricter of the two applies; -1 = no check",
        low=-1.0, high=1.0,
    )
    seatless_required_min_width_m: float = param(
        0.0, "a hypothesis of no more parts than min_matched_parts and no seat_part_type "
        "estimate among them (one leg and a back) rests on two sticks: the widest of its "
        "parts of each required type must then be at least this wide (longer horizontal "
        "side, m). A back seen so is broad; a post or a strip of wall noise beside a leg is "
        "no chair. A back seen edge-on is narrow, but then the seat is in view, and legs "
        "enough give a structure of their own; 0 = no check",
        low=0.0, high=2.0,
    )
    seat_part_type: str = param(
        "seat", "the part type that is the seat plate (for seatless_over_clearance_min and "
        "seatless_required_min_width_m)",
    )
    voxel_back_min_share: float = param(
        0.0, "a seat estimate with voxel_back_min_legs leg estimates around it and no back "
        "estimate where the model puts the back gets one found in the occupied voxels: the "
        "thin upright plate of the model's back width, from voxel_back_gap_m over the seat "
        "to the model back's top, at the model's distance (up to voxel_back_max_spreads "
        "beyond it) in any direction round the seat, in which at least this share of the "
        "(open_below_cell_m) cells hold a voxel. It then votes and is checked as a back "
        "estimate would be (a far back is in the voxels before a back filter holds it); "
        "0 = off. Needs the occupied voxels",
        low=0.0, high=1.0,
    )
    voxel_back_min_legs: int = param(
        2, "leg estimates (part type 'leg') that must fit the model round a seat estimate "
        "before a back is looked for in its voxels", low=0, high=16,
    )
    voxel_back_gap_m: float = param(
        0.1, "the voxel back's plate starts this far over the seat centre (m)", low=0.0,
        high=1.0,
    )
    voxel_back_depth_m: float = param(
        0.16, "thickness of the voxel back's plate (m; a tilted back leans across it)",
        low=0.01, high=1.0,
    )
    voxel_back_max_spreads: float = param(
        2.0, "the voxel back is looked for up to this many of the model back's radial "
        "spreads (at least min_vote_std_m) beyond its mean distance from the seat centre, "
        "from half a spread inside it", low=0.0, high=10.0,
    )
    voxel_back_max_clearance_share: float = param(
        1.0, "seat_clearance_max_share for a hypothesis whose back was found in the voxels: "
        "a sitter's space over the seat is empty (a bar stool's foot ring with its legs "
        "and seat plate over it makes a seat and a plate); 1 = as seat_clearance_max_share",
        low=0.0, high=1.0,
    )
    voxel_back_directions: int = param(
        36, "directions round the seat the voxel back is looked for in", low=4, high=720,
    )
    seat_clearance_m: tuple[float, ...] = param(
        (0.15, 0.45), "heights above the seat centre of the clearance check (m)", low=0.0,
        high=3.0, length=2,
    )

    @property
    def uses_voxels(self) -> bool:
        """True when a voxel check is on (then ``verify`` wants the occupied voxels)."""
        return (self.seat_support_min_share > 0.0 or self.seat_clearance_max_share < 1.0
                or self.seat_over_clearance_min > -1.0
                or self.seatless_over_clearance_min > -1.0
                or self.open_below_back_max_occupancy < 1.0
                or self.open_above_back_max_occupancy < 1.0
                or self.back_seen_min_layers > 0
                or self.back_min_rise_m > 0.0
                or self.voxel_back_min_share > 0.0)

    def __post_init__(self) -> None:
        # A ROS parameter file cannot hold an empty array: [""] stands for "none".
        object.__setattr__(
            self, "required_part_types", tuple(t for t in self.required_part_types if t)
        )
        for name in ("tangential_part_types", "opposed_part_types"):
            object.__setattr__(self, name, tuple(t for t in getattr(self, name) if t))
        validate(self)
        if not self.part_types:
            raise ConfigError("parameter 'part_types' must name at least one part type")
        if len(set(self.part_types)) != len(self.part_types):
            raise ConfigError("parameter 'part_types' lists a part type twice")
        if any(not t for t in self.part_types):
            raise ConfigError("parameter 'part_types' has an empty name")
        if self.voxel_back_min_share > 0.0 and not {"back", self.seat_part_type} <= set(
                self.part_types):
            raise ConfigError(
                "parameter 'voxel_back_min_share' > 0 needs the part types 'back' and "
                f"'{self.seat_part_type}' (seat_part_type) in part_types")
        missing = [t for t in self.required_part_types if t not in self.part_types]
        if missing:
            raise ConfigError(
                f"parameter 'required_part_types' has {', '.join(missing)}; allowed: "
                f"a subset of part_types ({', '.join(self.part_types)})"
            )


def resolve_shape_model_path(path: str) -> Path:
    """Where the shape model file is: ``path`` as given (absolute, or relative to the working
    directory, then to the package root), or, when empty, the package's
    ``config/models/shape_model.json`` (source tree or installed share directory).
    Raises ``ModelError`` when it is not found."""
    package_root = Path(__file__).resolve().parents[2]
    share = Path(sys.prefix) / "share" / "chair_perception"
    if path:
        p = Path(path).expanduser()
        candidates = [p] if p.is_absolute() else [p, package_root / p, share / p]
    else:
        candidates = [
            package_root / "config" / "models" / SHAPE_MODEL_FILE,
            share / "config" / "models" / SHAPE_MODEL_FILE,
        ]
    for c in candidates:
        if c.is_file():
            return c
    raise ModelError(
        f"shape model not found (looked at {', '.join(str(c) for c in candidates)}); "
        "run `chair-perception learn-shape`"
    )


def load_shape_model(config: VerifierConfig) -> ShapeModel:
    """The shape model named by ``config.shape_model_path``, checked against ``part_types``."""
    model = ShapeModel.load(resolve_shape_model_path(config.shape_model_path))
    check_model(config, model)
    return model


def check_model(config: VerifierConfig, model: ShapeModel) -> None:
    """``ModelError`` when the model lacks a configured part type."""
    missing = [t for t in config.part_types if t not in model.parts]
    if missing:
        raise ModelError(
            f"shape model has no part type {', '.join(missing)} "
            f"(it has {', '.join(model.part_types)})"
        )


# --------------------------------------------------------------------------- internals


@dataclass(frozen=True)
class _Votes:
    """The voting parts (P, flattened over part types) and their rings (J rows: one a part
    and ring of its type's model; a part's vote is the largest of its rows')."""

    types: tuple[str, ...]           # (P,) part type of each part
    index: NDArray[np.int64]         # (P,) row in its PartEstimates
    centers: NDArray[np.float64]     # (P, 3)
    sizes: NDArray[np.float64]       # (P, 3)
    yaws: NDArray[np.float64]        # (P,)
    probs: NDArray[np.float64]       # (P,)
    weight: NDArray[np.float64]      # (P,) peak of the vote
    size_ok: NDArray[np.bool_]       # (P,) box check on the extents
    owner: NDArray[np.int64]         # (J,) part of each ring row
    mu_r: NDArray[np.float64]        # (J,) ring radius
    mu_z: NDArray[np.float64]        # (J,) height of the part above the seat centre
    s_r: NDArray[np.float64]         # (J,) inflated radial std
    s_z: NDArray[np.float64]         # (J,) inflated vertical std
    a_z: NDArray[np.float64]         # (J,) vertical dead zone from the part's extent (m)
    found: NDArray[np.bool_]         # (P,) found in the voxels, not estimated by a filter

    def __len__(self) -> int:
        return len(self.types)

    def of_type(self, part_type: str) -> NDArray[np.bool_]:
        """(P,) True for the parts of ``part_type``."""
        return np.fromiter((t == part_type for t in self.types), dtype=bool,
                           count=len(self.types))


def _find(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


class StructureVerifier:
    """Votes, finds maxima, checks the structure: ``verify(parts) -> list[Chair]``.

    Stateless between calls (the chair map keeps the memory); the configuration may be
    replaced between calls with :meth:`set_config`. ``trace``: None, or a list to which
    every examined hypothesis appends ``(centre (3,), outcome)``, the outcome ``"verified"``
    or the first check it failed (``"score"``, ``"no back within reach"``, ``"support"``,
    ...; ``"suppressed"`` for a maximum near one examined before): why a chair was not
    found (``scripts/missed_chairs.py``).
    """

    def __init__(self, config: VerifierConfig, model: ShapeModel) -> None:
        check_model(config, model)
        self._config = config
        self._model = model
        #: Farthest a part can be from a seat centre and still match (ring + spread + slack).
        self._reach_m = 2.0 * max(
            (m.radial_mean_m + 4.0 * max(m.radial_std_m, config.min_vote_std_m)
             for m in model.parts.values()), default=1.0) + 0.5
        self.trace: list[tuple[NDArray[np.float64], str]] | None = None

    def _note(self, centre: NDArray[np.float64], outcome: str) -> None:
        """When tracing, note ``outcome`` for the hypothesis at ``centre``."""
        if self.trace is not None:
            self.trace.append((np.array(centre, dtype=np.float64), outcome))

    @property
    def config(self) -> VerifierConfig:
        return self._config

    @property
    def model(self) -> ShapeModel:
        return self._model

    def set_config(self, config: VerifierConfig) -> None:
        check_model(config, self._model)
        self._config = config

    # ------------------------------------------------------------------ public

    def verify(self, parts: Mapping[str, Any], occupied: ArrayLike | None = None,
               camera_xyz: ArrayLike | None = None) -> list[Chair]:
        """Chairs among the estimated parts.

        ``parts`` maps a part type to its ``PartEstimates`` (odom frame; any object with
        ``centers_m`` (K, 3), ``sizes_m`` (K, 3), ``yaws_rad`` (K,), ``probabilities`` (K,),
        ``position_std_m`` (K, 3)). Types not configured are ignored; configured types that
        are missing simply cast no votes. ``occupied`` (V, 3): the frame's occupied voxel
        centres (odom), for the seat-support and open-below-the-back checks (skipped
        without them); ``camera_xyz`` (3,): the camera's position (odom) in that frame, for
        the seat cells it cannot see (``seat_hidden_weight``). Returns chairs sorted by
        score, strongest first.
        """
        votes = self._collect(parts)
        if len(votes) == 0:
            return []
        occ = None
        if occupied is not None and self._config.uses_voxels:
            occ = np.asarray(occupied, dtype=np.float64).reshape(-1, 3)
            finite = finite_rows(occ)
            if not finite.all():
                occ = occ[finite]
        # The line of sight only with the weight on and a camera position that is one.
        sight = None
        cfg = self._config
        camera = None if camera_xyz is None else np.asarray(camera_xyz, dtype=np.float64)
        if (occ is not None and camera is not None and camera.size == 3
                and np.all(np.isfinite(camera)) and cfg.seat_hidden_weight > 0.0):
            sight = LineOfSight(camera, occ, cfg.seat_hidden_cell_m,
                                cfg.seat_hidden_voxel_height_m, cfg.seat_hidden_min_cells)
        if occ is not None and len(occ) and self._config.voxel_back_min_share > 0.0:
            found = self._voxel_backs(votes, occ)
            if found is not None:
                votes = self._collect(parts, {"back": found})
        # Hypotheses farther than max_verify_range_m from the camera are not examined.
        origin = (camera[0:2] if cfg.max_verify_range_m > 0.0 and camera is not None
                  and camera.size == 3 and np.all(np.isfinite(camera)) else None)
        taken = np.zeros(len(votes), dtype=bool)
        chairs: list[Chair] = []
        examined: list[NDArray[np.float64]] = []
        failed: list[NDArray[np.float64]] = []
        r, retry = self._config.nms_radius_m, self._config.retry_min_vote

        def near(centre: NDArray[np.float64], others: list[NDArray[np.float64]]) -> bool:
            return any(np.linalg.norm(centre - c) <= r for c in others)

        # Non-maximum suppression, strongest first: a maximum within the radius of one
        # examined before is dropped; with retry_min_vote, only within the radius of a
        # verified chair, or of a failed maximum unless it reaches retry_min_vote itself.
        for value, centre in self._hypotheses(votes):
            if retry <= 0.0:
                if near(centre, examined):
                    self._note(centre, "suppressed")
                    continue
            elif near(centre, [c.position_m for c in chairs]) or (
                    value < retry and near(centre, failed)):
                self._note(centre, "suppressed")
                continue
            if (origin is not None
                    and float(np.hypot(*(centre[0:2] - origin))) > cfg.max_verify_range_m):
                self._note(centre, "beyond range")  # suppresses no nearer neighbour
                continue
            examined.append(centre)
            chair, members = self._verify_hypothesis(votes, centre, taken, occ, sight)
            if chair is not None:
                taken[members] = True
                chairs.append(chair)
            else:
                failed.append(centre)
        chairs.sort(key=lambda c: -c.score)
        return chairs

    def vote_grid(
        self, parts: Mapping[str, Any]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """The whole voting space, for pictures and tests: (grid (X, Y, Z) float64,
        origin (3,) = centre of cell (0, 0, 0) in odom (m), resolution (m))."""
        votes = self._collect(parts)
        res = self._config.vote_grid_resolution_m
        if len(votes) == 0:
            return np.zeros((0, 0, 0)), np.zeros(3), res
        lo, hi = self._vote_boxes(votes)
        glo, ghi = lo.min(axis=0), hi.max(axis=0)
        grid = np.zeros(tuple(int(v) for v in ghi - glo), dtype=np.float64)
        for i in range(len(votes)):
            self._add_part_vote(grid, glo, votes, i, lo, hi)
        return grid, (glo + 0.5) * res, res

    def votes_at(self, parts: Mapping[str, Any], centers_m: NDArray[np.float64]) -> NDArray[
        np.float64
    ]:
        """Summed votes of all voting parts at seat centres ``centers_m`` (N, 3) -> (N,)."""
        votes = self._collect(parts)
        c = np.asarray(centers_m, dtype=np.float64).reshape(-1, 3)
        if len(votes) == 0:
            return np.zeros(len(c))
        return self._part_values(votes, c).sum(axis=1)

    # ------------------------------------------------------------------ steps

    def _part_model(self, part_type: str) -> PartModel:
        return self._model[part_type]

    def _collect(self, parts: Mapping[str, Any],
                 found: Mapping[str, VoxelParts] | None = None) -> _Votes:
        """The voting parts: every configured type's estimates of at least
        ``min_part_probability``, then the parts ``found`` in the voxels (their probability
        is their plate's occupied share, not a filter's existence probability)."""
        cfg = self._config
        floor2 = cfg.min_vote_std_m**2
        cols: dict[str, list[Any]] = {k: [] for k in (
            "index", "centers", "sizes", "yaws", "probs", "weight", "size_ok",
            "owner", "mu_r", "mu_z", "s_r", "s_z", "a_z", "found")}
        types: list[str] = []
        sources: list[tuple[str, Any, float, bool]] = [
            (t, parts.get(t), cfg.min_part_probability, False) for t in cfg.part_types]
        if found:
            sources += [(t, found.get(t), 0.0, True) for t in cfg.part_types]
        for t, est, min_probability, from_voxels in sources:
            if est is None:
                continue
            centers = np.asarray(est.centers_m, dtype=np.float64).reshape(-1, 3)
            k = len(centers)
            if k == 0:
                continue
            sizes = np.asarray(est.sizes_m, dtype=np.float64).reshape(k, 3)
            yaws = np.asarray(est.yaws_rad, dtype=np.float64).reshape(k)
            probs = np.asarray(est.probabilities, dtype=np.float64).reshape(k)
            std = np.asarray(est.position_std_m, dtype=np.float64).reshape(k, 3)
            std = np.where(np.isfinite(std), std, 0.0)
            ok = (
                np.isfinite(centers).all(axis=1)
                & np.isfinite(sizes).all(axis=1)
                & np.isfinite(probs)
                & (probs >= min_probability)
            )
            idx = np.flatnonzero(ok)
            if idx.size == 0:
                continue
            m = self._part_model(t)
            first = len(types)
            types.extend([t] * len(idx))
            w = np.full(len(idx), m.weight if cfg.vote_weighting == "model" else 1.0)
            if cfg.weight_by_probability:
                w = w * np.clip(probs[idx], 0.0, 1.0)
            cols["index"].append(idx)
            cols["centers"].append(centers[idx])
            cols["sizes"].append(sizes[idx])
            cols["yaws"].append(np.where(np.isfinite(yaws[idx]), yaws[idx], 0.0))
            cols["probs"].append(probs[idx])
            cols["weight"].append(w)
            cols["size_ok"].append(self._size_check(m, sizes[idx]))
            cols["found"].append(np.full(len(idx), from_voxels))
            sxy2 = 0.5 * (std[idx, 0] ** 2 + std[idx, 1] ** 2)
            sz2 = std[idx, 2] ** 2
            # A part taller or shorter than the model's, anchored at one end (a high back
            # standing on the seat, longer legs under a higher seat) or seen only in part (the
            # top rail of a back), has its centre up to half the difference away.
            a_z = np.minimum(
                cfg.vertical_extent_allowance * np.abs(np.abs(sizes[idx, 2]) - m.size_m[2]),
                cfg.max_vertical_allowance_m,
            )
            for ring in m.rings:
                cols["owner"].append(first + np.arange(len(idx)))
                cols["mu_r"].append(np.full(len(idx), ring.radial_mean_m))
                cols["mu_z"].append(np.full(len(idx), ring.dz_mean_m))
                cols["s_r"].append(np.sqrt(max(ring.radial_std_m**2, floor2) + sxy2))
                cols["s_z"].append(np.sqrt(max(ring.dz_std_m**2, floor2) + sz2))
                cols["a_z"].append(a_z)
        if not types:
            e3 = np.zeros((0, 3))
            e = np.zeros(0)
            return _Votes((), np.zeros(0, np.int64), e3, e3, e, e, e, np.zeros(0, bool),
                          np.zeros(0, np.int64), e, e, e, e, e, np.zeros(0, bool))
        cat = {k: np.concatenate(v) for k, v in cols.items()}
        return _Votes(
            types=tuple(types),
            index=cat["index"].astype(np.int64),
            centers=cat["centers"],
            sizes=cat["sizes"],
            yaws=cat["yaws"],
            probs=cat["probs"],
            weight=cat["weight"],
            size_ok=cat["size_ok"].astype(bool),
            owner=cat["owner"].astype(np.int64),
            mu_r=cat["mu_r"],
            mu_z=cat["mu_z"],
            s_r=cat["s_r"],
            s_z=cat["s_z"],
            a_z=cat["a_z"],
            found=cat["found"].astype(bool),
        )

    def _size_check(self, m: PartModel, sizes: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Extents of the estimated boxes (K, 3) against the model's: the largest horizontal
        and the vertical extent at most ``match_size_ratio`` times the model's, both with the
        position margin ``match_margin_m`` added (a 2 cm seat is as much a seat as a 6 cm
        one). Only too large is rejected: a part filter often holds part of a part (one side
        post of a back, its top rail, the upper half of a leg), whereas a 1 m plate is no
        seat."""
        ratio = self._config.match_size_ratio
        if ratio <= 0.0:
            return np.ones(len(sizes), dtype=bool)
        a = self._config.match_margin_m
        s = np.abs(sizes)
        horiz = np.maximum(s[:, 0], s[:, 1]) + a
        vert = s[:, 2] + a
        mh = max(m.size_m[0], m.size_m[1]) + a
        mv = m.size_m[2] + a
        return np.asarray((horiz <= mh * ratio) & (vert <= mv * ratio))

    def _row_values(self, votes: _Votes, c: NDArray[np.float64]) -> NDArray[np.float64]:
        """Vote of every ring row (J) at every centre c (N, 3) -> (N, J)."""
        d = votes.centers[votes.owner][None, :, :] - c[:, None, :]
        rho = np.hypot(d[..., 0], d[..., 1])
        ez = np.maximum(0.0, np.abs(d[..., 2] - votes.mu_z) - votes.a_z) / votes.s_z
        e = ((rho - votes.mu_r) / votes.s_r) ** 2 + ez**2
        return np.asarray(votes.weight[votes.owner] * np.exp(-0.5 * e))

    def _part_values(self, votes: _Votes, c: NDArray[np.float64]) -> NDArray[np.float64]:
        """Vote of every part (P, the largest of its rings) at centres c (N, 3) -> (N, P)."""
        rows = self._row_values(votes, c)
        out = np.zeros((len(votes), rows.shape[0]))
        np.maximum.at(out, votes.owner, rows.T)
        return out.T

    def _vote_boxes(
        self, votes: _Votes
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Cell index ranges [lo, hi) (P, 3) on the global lattice that each part's votes
        touch (the union over its rings)."""
        res = self._config.vote_grid_resolution_m
        k = self._config.vote_cutoff_sigma
        p = votes.centers[votes.owner]
        reach_xy = votes.mu_r + k * votes.s_r
        zc = p[:, 2] - votes.mu_z
        reach_z = k * votes.s_z + votes.a_z
        lo_m = np.stack([p[:, 0] - reach_xy, p[:, 1] - reach_xy, zc - reach_z], axis=1)
        hi_m = np.stack([p[:, 0] + reach_xy, p[:, 1] + reach_xy, zc + reach_z], axis=1)
        lo_r = np.floor(lo_m / res).astype(np.int64)
        hi_r = np.floor(hi_m / res).astype(np.int64) + 1
        n = len(votes)
        lo = np.full((n, 3), np.iinfo(np.int64).max, dtype=np.int64)
        hi = np.full((n, 3), np.iinfo(np.int64).min, dtype=np.int64)
        np.minimum.at(lo, votes.owner, lo_r)
        np.maximum.at(hi, votes.owner, hi_r)
        return lo, hi

    def _add_part_vote(
        self,
        grid: NDArray[np.float64],
        origin: NDArray[np.int64],
        votes: _Votes,
        i: int,
        lo: NDArray[np.int64],
        hi: NDArray[np.int64],
    ) -> None:
        """Add part i's vote (largest over its rings) to ``grid``, whose cell (0, 0, 0) is
        lattice cell ``origin``; ``lo``/``hi`` (P, 3) from :meth:`_vote_boxes`."""
        res = self._config.vote_grid_resolution_m
        axes = [(np.arange(lo[i, a], hi[i, a]) + 0.5) * res for a in range(3)]
        p = votes.centers[i]
        dx = (p[0] - axes[0])[:, None]
        dy = (p[1] - axes[1])[None, :]
        rho = np.sqrt(dx * dx + dy * dy)
        # A cell stands for every centre inside it: widen the votes by half a cell so that a
        # cell's value is close to the best value within it, not the value at its centre.
        q2 = (0.5 * res) ** 2
        best = np.zeros((len(axes[0]), len(axes[1]), len(axes[2])))
        for j in np.flatnonzero(votes.owner == i):
            s_r = math.sqrt(votes.s_r[j] ** 2 + q2)
            s_z = math.sqrt(votes.s_z[j] ** 2 + q2)
            er = ((rho - votes.mu_r[j]) / s_r) ** 2                          # (X, Y)
            dz = np.maximum(0.0, np.abs(p[2] - axes[2] - votes.mu_z[j]) - votes.a_z[j])
            ez = (dz / s_z) ** 2                                             # (Z,)
            np.maximum(best, np.exp(-0.5 * (er[:, :, None] + ez[None, None, :])), out=best)
        sl = tuple(slice(int(lo[i, a] - origin[a]), int(hi[i, a] - origin[a])) for a in range(3))
        grid[sl] += votes.weight[i] * best

    def _hypotheses(self, votes: _Votes) -> list[tuple[float, NDArray[np.float64]]]:
        """Local maxima of the voting space above ``candidate_fraction * vote_threshold``:
        (value, centre (3,)) sorted by value, strongest first; local within ``nms_radius_m``
        (a third of it with ``retry_min_vote`` > 0). :meth:`verify` suppresses the ones
        near a stronger one as it examines them.

        Parts are grouped by overlapping vote boxes, and each group gets its own grid, so the
        memory follows the parts, not the extent of the scene."""
        cfg = self._config
        res = cfg.vote_grid_resolution_m
        lo, hi = self._vote_boxes(votes)
        n = len(votes)
        parent = list(range(n))
        overlap = np.all((lo[:, None, :] < hi[None, :, :]) & (lo[None, :, :] < hi[:, None, :]),
                         axis=2)
        for a, b in zip(*np.nonzero(np.triu(overlap, 1)), strict=True):
            ra, rb = _find(parent, int(a)), _find(parent, int(b))
            if ra != rb:
                parent[rb] = ra
        groups: dict[int, list[int]] = {}
        for i in range(n):
            groups.setdefault(_find(parent, i), []).append(i)
        window = cfg.nms_radius_m / 3.0 if cfg.retry_min_vote > 0.0 else cfg.nms_radius_m
        size = 2 * round(window / res) + 1
        floor = cfg.candidate_fraction * cfg.vote_threshold
        found: list[tuple[float, NDArray[np.float64]]] = []
        for members in groups.values():
            # A group can only reach the threshold if its parts' peaks sum to it.
            if votes.weight[members].sum() < floor:
                continue
            glo = lo[members].min(axis=0)
            ghi = hi[members].max(axis=0)
            grid = np.zeros(tuple(int(v) for v in ghi - glo), dtype=np.float64)
            for i in members:
                self._add_part_vote(grid, glo, votes, i, lo, hi)
            if size > 1:
                maxf = ndimage.maximum_filter(grid, size=size, mode="constant", cval=0.0)
            else:
                maxf = grid
            peaks = np.argwhere((grid >= maxf) & (grid >= floor) & (grid > 0.0))
            for cell in peaks:
                found.append((float(grid[tuple(cell)]), (glo + cell + 0.5) * res))
        found.sort(key=lambda h: -h[0])
        return found

    def _match(
        self, votes: _Votes, centre: NDArray[np.float64], free: NDArray[np.bool_],
        limit: bool = True,
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Box check at a hypothesis: the free parts that match one of the model's parts
        projected back at ``centre`` (3,) (at most ``count_max`` a type, strongest votes
        first), and for each the ring row it matches best. Returns (parts, rows)."""
        cfg = self._config
        d = votes.centers[votes.owner] - centre
        rho = np.hypot(d[:, 0], d[:, 1])
        ok = (
            (np.abs(rho - votes.mu_r) <= cfg.match_sigma * votes.s_r + cfg.match_margin_m)
            & (np.abs(d[:, 2] - votes.mu_z)
               <= cfg.match_sigma * votes.s_z + cfg.match_margin_m + votes.a_z)
            & free[votes.owner]
            & votes.size_ok[votes.owner]
        )
        if cfg.tangential_part_types:
            ok &= self._tangential_ok(votes, centre)[votes.owner]
        v = self._row_values(votes, centre[None, :])[0]
        best_row: dict[int, int] = {}
        for j in np.flatnonzero(ok):
            i = int(votes.owner[j])
            if i not in best_row or v[j] > v[best_row[i]]:
                best_row[i] = int(j)
        if cfg.limit_part_counts and limit:
            keep: list[int] = []
            for t in dict.fromkeys(votes.types[i] for i in best_row):
                idx = sorted((i for i in best_row if votes.types[i] == t),
                             key=lambda i: -v[best_row[i]])
                keep.extend(idx[: self._part_model(t).count_max])
        else:
            keep = list(best_row)
        keep.sort()
        return (np.asarray(keep, dtype=np.int64),
                np.asarray([best_row[i] for i in keep], dtype=np.int64))

    def _opposed(self, votes: _Votes, centre: NDArray[np.float64],
                 members: NDArray[np.int64]) -> bool:
        """True when a part of an ``opposed_part_types`` type that is not a member also fits
        the model at ``centre`` and lies more than 120° round from the member of that type:
        two backs facing each other across a plate make a shelf or a cabinet, not a chair."""
        types = self._config.opposed_part_types
        if not types:
            return False
        fit, _ = self._match(votes, centre, np.ones(len(votes), dtype=bool), limit=False)
        mine = {int(i) for i in members}
        for t in types:
            own = [i for i in mine if votes.types[i] == t]
            other = [int(i) for i in fit if int(i) not in mine and votes.types[int(i)] == t]
            for a in own:
                da = votes.centers[a, :2] - centre[:2]
                for b in other:
                    db = votes.centers[b, :2] - centre[:2]
                    na, nb = float(np.linalg.norm(da)), float(np.linalg.norm(db))
                    if na < 0.05 or nb < 0.05:
                        continue
                    if float(da @ db) / (na * nb) < math.cos(math.radians(120.0)):
                        return True
        return False

    def _tangential_ok(self, votes: _Votes, centre: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(P,) False for parts of a ``tangential_part_types`` type whose box is elongated
        (``tangential_min_elongation``) with its long horizontal axis within 45° of the
        direction from ``centre`` (3,): a back plate runs across that direction, a shelf's
        side panel along it."""
        cfg = self._config
        is_t = np.array([t in cfg.tangential_part_types for t in votes.types], dtype=bool)
        sx, sy = np.abs(votes.sizes[:, 0]), np.abs(votes.sizes[:, 1])
        elong = np.maximum(sx, sy) / np.maximum(np.minimum(sx, sy), 1e-3)
        axis = votes.yaws + np.where(sx >= sy, 0.0, 0.5 * np.pi)
        d = votes.centers[:, :2] - centre[:2]
        radial = np.arctan2(d[:, 1], d[:, 0])
        far = np.hypot(d[:, 0], d[:, 1]) >= 0.05
        along = np.abs(np.cos(axis - radial)) > math.cos(math.pi / 4)
        bad = is_t & far & (elong >= cfg.tangential_min_elongation) & along
        return np.asarray(~bad)

    def _refine(
        self, votes: _Votes, rows: NDArray[np.int64], centre: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Seat centre that best explains the matched parts: robust weighted least squares of
        the ring residuals ``(rho_j - mu_r)/s_r`` and ``(dz_j - mu_z)/s_z`` from ``centre``
        (soft-L1 loss, :func:`fit_seat_centre`)."""
        x = fit_seat_centre(votes.centers[votes.owner[rows]], votes.mu_r[rows],
                            votes.mu_z[rows], votes.s_r[rows], votes.s_z[rows],
                            votes.a_z[rows], centre)
        # The fit refines within the hypothesis' neighbourhood; it may not wander off.
        if not np.all(np.isfinite(x)) or np.linalg.norm(x - centre) > self._config.nms_radius_m:
            return centre
        return x

    def _yaw(self, votes: _Votes, members: NDArray[np.int64], centre: NDArray[np.float64],
             v: NDArray[np.float64]) -> float:
        """Heading of a verified chair from every cue its parts give, combined robustly.

        Each cue says ``heading = mu (mod 2 pi / n)`` and scores a candidate heading theta
        with ``w * exp(kappa * (cos(n * (theta - mu)) - 1))``; the heading is the best
        candidate on a half-degree grid of the summed scores (a circular mode, so one wrong
        cue moves it little, unlike a mean). The cues, their part's vote as weight:

        - layout of the parts about the seat centre (the shape model's learned harmonic:
          ``n * phi ~ direction_mean``): the legs give the heading up to a quarter turn
          (sharp, ``yaw_layout_kappa``); the back's direction gives it fully but loosely
          (``yaw_side_kappa``; a back seen as one side post is 45° off), which decides
          between the legs' quarter turns;
        - the box of a ``tangential_part_types`` part (the back): its long horizontal axis
          is across the heading (n = 2), weighted by how elongated the box is (a post has
          no axis);
        - the box of the most central part (the seat): its sides are along and across the
          heading (n = 4), weight ``yaw_seat_weight``.

        Parts nearer than 5 cm to the centre have no direction.
        """
        cfg = self._config
        n_list: list[float] = []
        mu_list: list[float] = []
        w_list: list[float] = []
        k_list: list[float] = []

        def cue(n: float, mu: float, w: float, kappa: float) -> None:
            if w > 0.0 and math.isfinite(mu):
                n_list.append(n)
                mu_list.append(mu)
                w_list.append(w)
                k_list.append(kappa)

        members_i = [int(i) for i in members]
        for i in members_i:
            t = votes.types[i]
            m = self._part_model(t)
            d = votes.centers[i] - centre
            if math.hypot(float(d[0]), float(d[1])) >= 0.05 and m.direction_resultant >= 0.5:
                n = m.direction_harmonic
                phi = math.atan2(float(d[1]), float(d[0]))
                kappa = cfg.yaw_side_kappa if n == 1 else cfg.yaw_layout_kappa
                cue(n, (n * phi - m.direction_mean_rad) / n, float(v[i]) * m.direction_resultant,
                    kappa)
            if t in cfg.tangential_part_types:
                long_axis, elong = box_long_axis(votes.sizes[i], float(votes.yaws[i]))
                w = float(np.clip((elong - 1.2) / 1.3, 0.0, 1.0))
                cue(2, long_axis + 0.5 * math.pi, w * float(v[i]), cfg.yaw_layout_kappa)
        if members_i:
            central = min(members_i,
                          key=lambda i: self._part_model(votes.types[i]).radial_mean_m)
            if self._part_model(votes.types[central]).radial_mean_m < 0.05:
                cue(4, float(votes.yaws[central]), cfg.yaw_seat_weight * float(v[central]),
                    cfg.yaw_layout_kappa)
        if not w_list:
            return 0.0
        theta = np.linspace(-math.pi, math.pi, 720, endpoint=False)
        n_a = np.asarray(n_list)[:, None]
        mu_a = np.asarray(mu_list)[:, None]
        score = np.sum(
            np.asarray(w_list)[:, None]
            * np.exp(np.asarray(k_list)[:, None] * (np.cos(n_a * (theta[None, :] - mu_a)) - 1.0)),
            axis=0,
        )
        return float(math.remainder(float(theta[int(np.argmax(score))]), 2.0 * math.pi))

    def _voxel_backs(self, votes: _Votes, occupied: NDArray[np.float64]) -> VoxelParts | None:
        """Backs found in the voxels (``voxel_back_min_share``) for the seat estimates that
        have ``voxel_back_min_legs`` fitting leg estimates and no fitting back estimate;
        None when there are none."""
        cfg = self._config
        back = self._part_model("back")  # the config and the model checks guarantee it
        everything = np.ones(len(votes), dtype=bool)
        rows: list[tuple[NDArray[np.float64], NDArray[np.float64], float, float]] = []
        for i in np.flatnonzero(votes.of_type(cfg.seat_part_type)):
            seat = votes.centers[int(i)]
            fit, _ = self._match(votes, seat, everything, limit=False)
            fit_types = [votes.types[int(j)] for j in fit]
            if "back" in fit_types or fit_types.count("leg") < cfg.voxel_back_min_legs:
                continue
            plate = find_voxel_back(seat, occupied, back, cfg)
            if plate is not None:
                rows.append(plate)
        if not rows:
            return None
        centres, sizes, yaws, shares = (np.array(column) for column in zip(*rows, strict=True))
        return VoxelParts(centers_m=centres, sizes_m=sizes, yaws_rad=yaws,
                          probabilities=shares, position_std_m=np.zeros_like(centres))

    def _has_seat(self, votes: _Votes, members: NDArray[np.int64]) -> bool:
        """True when a ``seat_part_type`` estimate is among the matched parts."""
        return bool(votes.of_type(self._config.seat_part_type)[members].any())

    def _seatless_parts_wide(self, votes: _Votes, members: NDArray[np.int64]) -> bool:
        """False for a hypothesis of at most ``min_matched_parts`` parts, none a seat
        estimate, whose widest matched part of a required type is narrower than
        ``seatless_required_min_width_m`` (longer horizontal side)."""
        cfg = self._config
        if members.size > cfg.min_matched_parts or self._has_seat(votes, members):
            return True
        for t in cfg.required_part_types:
            own = members[votes.of_type(t)[members]]
            widths = np.abs(votes.sizes[own, 0:2]).max(axis=1)
            if own.size and float(widths.max()) < cfg.seatless_required_min_width_m:
                return False
        return True

    def _free_space_refusal(self, votes: _Votes, members: NDArray[np.int64],
                            centre: NDArray[np.float64], occupied: NDArray[np.float64],
                            sight: LineOfSight | None = None) -> str:
        """The voxel checks of a hypothesis: something to sit on at the seat centre
        (:func:`seat_support_share`; with ``sight``, the cells the camera cannot see count
        ``seat_hidden_weight``), room above it (:func:`seat_clearance_share`), and of its
        backs: seen now (:func:`back_seen_layers`), rising over the seat
        (:func:`back_rise`), open space under it (:func:`below_back_share`) and over it.
        The name of the first check that fails, "" when all pass."""
        cfg = self._config
        # Every check looks at the seat's square or under a matched back: crop once.
        reach = max(self._reach_m + 0.5, cfg.seat_support_half_m)
        occupied = occupied[in_square(occupied, centre, reach)]
        legs = members[votes.of_type("leg")[members]]
        backs = members[votes.of_type("back")[members]]
        clearance = room_to_sit_share(centre, votes.centers[legs], occupied, cfg)
        max_clearance = cfg.seat_clearance_max_share
        if backs.size and votes.found[backs].all():  # its back came from the voxels
            max_clearance = min(max_clearance, cfg.voxel_back_max_clearance_share)
        if clearance > max_clearance:
            return "clearance"
        seated = self._has_seat(votes, members)
        min_support = cfg.seat_support_min_share
        if cfg.seat_support_min_share_with_seat >= 0.0 and seated:
            min_support = cfg.seat_support_min_share_with_seat
        margin = cfg.seat_over_clearance_min
        if not seated:
            margin = max(margin, cfg.seatless_over_clearance_min)
        needed = max(min_support, clearance + margin)
        support = seat_support_share(centre, occupied, cfg)
        if support < needed and sight is not None and members.size >= cfg.seat_hidden_min_parts:
            # Only now the line of sight (the costly part): a seat the camera cannot see.
            seen = support
            support = seat_support_share(centre, occupied, cfg, sight)
            if support >= needed and cfg.seat_hidden_mirror_check:
                # A back hides this square, and the camera sees more seat on the back's
                # other side: the chair is there, facing the other way.
                cell = 1.0 / _square_side(cfg) ** 2

                def normal(i: int) -> NDArray[np.float64] | None:
                    if not cfg.mirror_on_back_axis:
                        return None
                    return back_normal(votes.sizes[i], float(votes.yaws[i]),
                                       cfg.tangential_min_elongation)

                if any(mirrored_support(centre, votes.centers[i], occupied, cfg, normal(i))
                       >= seen + cell - 1e-9 for i in backs):
                    return "mirrored seat"
        if support < needed:
            return "support"

        def unseen(i: int) -> bool:
            return back_seen_layers(votes.centers[i], votes.sizes[i], float(votes.yaws[i]),
                                    occupied, cfg) < cfg.back_seen_min_layers

        def low(i: int) -> bool:
            return back_rise(votes.centers[i], votes.sizes[i], float(votes.yaws[i]), centre,
                             occupied, cfg) < cfg.back_min_rise_m

        def open_below(i: int) -> bool:
            return below_back_share(votes.centers[i], votes.sizes[i], float(votes.yaws[i]),
                                    centre, occupied, cfg) > cfg.open_below_back_max_occupancy

        def open_above(i: int) -> bool:
            return above_back_share(votes.centers[i], votes.sizes[i], float(votes.yaws[i]),
                                    occupied, cfg) > cfg.open_above_back_max_occupancy

        # The best-placed back decides each check: it fails when every back fails it (one
        # back of the chair is enough).
        checks = (("back unseen", cfg.back_seen_min_layers > 0, unseen),
                  ("back too low", cfg.back_min_rise_m > 0.0, low),
                  ("open below back", cfg.open_below_back_max_occupancy < 1.0, open_below),
                  ("open above back", cfg.open_above_back_max_occupancy < 1.0, open_above))
        for name, on, fails in checks:
            if backs.size and on and all(fails(int(i)) for i in backs):
                return name
        return ""

    def _verify_hypothesis(
        self, votes: _Votes, centre: NDArray[np.float64], taken: NDArray[np.bool_],
        occupied: NDArray[np.float64] | None = None, sight: LineOfSight | None = None,
    ) -> tuple[Chair | None, NDArray[np.int64]]:
        cfg = self._config
        free = ~taken
        members, rows = self._match(votes, centre, free)
        if members.size == 0:
            self._note(centre, "no part matches")
            return None, members
        for t in cfg.required_part_types:
            # No free part of a required type within reach: no fit can make this a chair.
            own = free & votes.of_type(t)
            if not np.any(np.hypot(*(votes.centers[own, 0:2] - centre[None, 0:2]).T)
                          < self._reach_m):
                self._note(centre, f"no {t} within reach")
                return None, members
        if cfg.refine_position:
            refined = self._refine(votes, rows, centre)
            again, rows2 = self._match(votes, refined, free)
            if again.size >= members.size:
                centre, members, rows = refined, again, rows2
        chair = self._accept(votes, centre, members, occupied, sight)
        if chair is None and cfg.refit_without_seat:
            # A seat estimate beside its place (seen at range, slid onto an arm) pulls the
            # hypothesis off the chair: fit the centre to the other parts and check again.
            seat = votes.of_type(cfg.seat_part_type)[members]
            if seat.any() and np.count_nonzero(~seat) >= 2:
                refit = self._refine(votes, rows[~seat], centre)
                again, _ = self._match(votes, refit, free)
                if again.size:
                    chair = self._accept(votes, refit, again, occupied, sight)
                    if chair is not None:
                        members = again
        return chair, members

    def _accept(
        self, votes: _Votes, centre: NDArray[np.float64], members: NDArray[np.int64],
        occupied: NDArray[np.float64] | None, sight: LineOfSight | None = None,
    ) -> Chair | None:
        """The chair of the matched parts ``members`` at ``centre`` when every check passes
        (score, required types, part counts, the opposed and voxel checks), else None."""
        cfg = self._config
        v = self._part_values(votes, centre[None, :])[0]
        score = float(v[members].sum())
        types = {votes.types[int(i)] for i in members}
        if score < cfg.vote_threshold:
            self._note(centre, "score")
            return None
        if any(t not in types for t in cfg.required_part_types):
            self._note(centre, "required type unmatched")
            return None
        if cfg.required_min_vote_fraction > 0.0:
            for t in cfg.required_part_types:
                share = max(float(v[int(i)] / max(float(votes.weight[int(i)]), 1e-12))
                            for i in members if votes.types[int(i)] == t)
                if share < cfg.required_min_vote_fraction:
                    self._note(centre, "required vote fraction")
                    return None
        if len(types) < cfg.min_matched_types or members.size < cfg.min_matched_parts:
            self._note(centre, "part counts")
            return None
        if cfg.seatless_required_min_width_m > 0.0 and not self._seatless_parts_wide(
                votes, members):
            self._note(centre, "seatless too narrow")
            return None
        if self._opposed(votes, centre, members):
            self._note(centre, "opposed")
            return None
        if occupied is not None and len(occupied):
            refusal = self._free_space_refusal(votes, members, centre, occupied, sight)
            if refusal:
                self._note(centre, refusal)
                return None
        self._note(centre, "verified")
        yaw = self._yaw(votes, members, centre, v)
        parts = tuple(
            ChairPart(
                part_type=votes.types[int(i)],
                center_m=votes.centers[int(i)].copy(),
                size_m=votes.sizes[int(i)].copy(),
                yaw_rad=float(votes.yaws[int(i)]),
                probability=float(votes.probs[int(i)]),
            )
            for i in members
        )
        return Chair(position_m=centre.copy(), yaw_rad=yaw, score=score, parts=parts)


@dataclass(frozen=True)
class VoxelParts:
    """Parts found in the occupied voxels rather than by a part filter, in the fields of a
    ``PartEstimates`` table (odom frame); ``probabilities`` are the occupied shares."""

    centers_m: NDArray[np.float64]
    sizes_m: NDArray[np.float64]
    yaws_rad: NDArray[np.float64]
    probabilities: NDArray[np.float64]
    position_std_m: NDArray[np.float64]


def find_voxel_back(
    seat_center: NDArray[np.float64], occupied: NDArray[np.float64], back: PartModel,
    cfg: VerifierConfig,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float] | None:
    """The back of a chair whose seat centre is ``seat_center`` (3,), looked for in the
    occupied voxel centres ``occupied`` (V, 3): an upright plate ``voxel_back_depth_m`` thick,
    as wide as the model's ``back``, from ``voxel_back_gap_m`` over the seat to the model
    back's top (``dz_mean_m`` + half its height), its plane across the direction from the
    seat, at distances from the model's ``radial_mean_m`` - half a spread to +
    ``voxel_back_max_spreads`` spreads (the spread at least ``min_vote_std_m``), in half
    spreads, in ``voxel_back_directions`` directions. The
    plate's (u, z) cells (``open_below_cell_m``) holding a voxel, as a share of all, score a
    candidate; the best one with at least ``voxel_back_min_share`` (among equals the one
    nearest the model's distance) is returned, centred at the median distance of its voxels,
    as (centre (3,), size (3,) along its own x (across the seat direction), y, z, yaw,
    share), else None."""
    width = float(back.size_m[0])
    z_lo = float(seat_center[2]) + cfg.voxel_back_gap_m
    z_hi = float(seat_center[2]) + back.dz_mean_m + 0.5 * float(back.size_m[2])
    cell_u, cell_z = cfg.open_below_cell_m
    nu = max(1, math.ceil(width / cell_u))
    nz = math.floor((z_hi - z_lo) / cell_z)
    if nz < 1:
        return None
    spread = max(back.radial_std_m, cfg.min_vote_std_m)
    radii = back.radial_mean_m + spread * np.arange(-0.5, cfg.voxel_back_max_spreads + 0.01,
                                                    0.5)
    radii = radii[radii > 0.0]
    half_depth = 0.5 * cfg.voxel_back_depth_m
    reach = float(radii.max()) + half_depth + 0.5 * width
    d = occupied[:, 0:2] - seat_center[None, 0:2]
    z = occupied[:, 2]
    near = in_square(d, (0.0, 0.0), reach) & (z >= z_lo) & (z < z_lo + nz * cell_z)
    d, z = d[near], z[near]
    if len(d) == 0:
        return None
    phi = np.linspace(-math.pi, math.pi, cfg.voxel_back_directions, endpoint=False)
    out = d @ np.stack([np.cos(phi), np.sin(phi)])                      # (V, D) along
    across = d @ np.stack([-np.sin(phi), np.cos(phi)])                  # (V, D) across
    iz = np.minimum(((z - z_lo) / cell_z).astype(np.int64), nz - 1)     # (V,)
    iu = np.floor((across + 0.5 * width) / cell_u).astype(np.int64)     # (V, D)
    in_width = (iu >= 0) & (iu < nu)
    cells = nu * nz
    occupied_cells = np.zeros((len(phi), len(radii), cells), dtype=bool)
    for k, r in enumerate(radii):
        v_idx, d_idx = np.nonzero(in_width & (np.abs(out - r) <= half_depth))
        occupied_cells[d_idx, k, iu[v_idx, d_idx] * nz + iz[v_idx]] = True
    share = occupied_cells.mean(axis=2)                                 # (D, R)
    # The largest share; among equals the distance nearest the model's (then the first).
    best = int(np.lexsort((np.tile(np.abs(radii - back.radial_mean_m), len(phi)),
                           -share.ravel()))[0])
    di, ri = divmod(best, len(radii))
    if share[di, ri] < cfg.voxel_back_min_share:
        return None
    direction = float(phi[di])
    # The plate's distance: the middle of its voxels (the slabs overlap; a thin back fills
    # several equally).
    in_slab = in_width[:, di] & (np.abs(out[:, di] - radii[ri]) <= half_depth)
    r = float(np.median(out[in_slab, di]))
    centre = np.array([seat_center[0] + r * math.cos(direction),
                       seat_center[1] + r * math.sin(direction), 0.5 * (z_lo + z_hi)])
    size = np.array([width, cfg.voxel_back_depth_m, z_hi - z_lo])
    yaw = float(math.remainder(direction + 0.5 * math.pi, 2.0 * math.pi))
    return centre, size, yaw, float(share[di, ri])


def below_back_share(back_center: NDArray[np.float64], back_size: NDArray[np.float64],
                     back_yaw: float, centre: NDArray[np.float64],
                     occupied: NDArray[np.float64], cfg: VerifierConfig) -> float:
    """Share of the (u, z) cells occupied under a back (odom, metres): u along the back's
    longer horizontal side, |v| across it within half its depth + ``open_below_depth_m``, z
    from ``open_below_floor_m`` to ``open_below_seat_gap_m`` under the seat centre
    ``centre``. A chair's back stands on two posts; a wall or a cabinet front is solid."""
    z_lo = cfg.open_below_floor_m
    return _back_plane_share(back_center, back_size, back_yaw, occupied, cfg, z_lo,
                             float(centre[2]) - cfg.open_below_seat_gap_m)


def back_seen_layers(back_center: NDArray[np.float64], back_size: NDArray[np.float64],
                     back_yaw: float, occupied: NDArray[np.float64],
                     cfg: VerifierConfig) -> int:
    """Voxel layers holding an occupied voxel inside the back's box (the distinct heights of
    those voxels' centres): over its width and height, within half its depth +
    ``open_below_depth_m`` of its plane (the region of :func:`below_back_share`)."""
    _, _, in_plane = _back_plane(back_center, back_size, back_yaw, occupied, cfg)
    inside = in_plane & (np.abs(occupied[:, 2] - float(back_center[2]))
                         <= 0.5 * float(back_size[2]))
    if not inside.any():
        return 0
    # Voxel centres of one layer share their height (to the millimetre after /voxels).
    return int(np.unique(np.round(occupied[inside, 2], 3)).size)


def back_rise(back_center: NDArray[np.float64], back_size: NDArray[np.float64],
              back_yaw: float, centre: NDArray[np.float64], occupied: NDArray[np.float64],
              cfg: VerifierConfig) -> float:
    """How far the back rises over the seat centre ``centre``: the highest occupied voxel
    centre in the back's plane (the region of :func:`below_back_share`, at any height) less
    the seat's height (m); -inf when no voxel is there."""
    _, _, in_plane = _back_plane(back_center, back_size, back_yaw, occupied, cfg)
    if not in_plane.any():
        return -math.inf
    return float(occupied[in_plane, 2].max()) - float(centre[2])


def above_back_share(back_center: NDArray[np.float64], back_size: NDArray[np.float64],
                     back_yaw: float, occupied: NDArray[np.float64],
                     cfg: VerifierConfig) -> float:
    """Share of the cells of the back's plane (as :func:`below_back_share`) occupied from
    ``open_above_gap_m`` to ``open_above_gap_m + open_above_height_m`` over the back's top.
    A chair's back ends there; a wall, a cabinet or a shelf goes on."""
    top = float(back_center[2]) + 0.5 * float(back_size[2]) + cfg.open_above_gap_m
    return _back_plane_share(back_center, back_size, back_yaw, occupied, cfg, top,
                             top + cfg.open_above_height_m)


def _back_plane(back_center: NDArray[np.float64], back_size: NDArray[np.float64],
                back_yaw: float, occupied: NDArray[np.float64], cfg: VerifierConfig
                ) -> tuple[NDArray[np.float64], float, NDArray[np.bool_]]:
    """(u, width, in_plane) of the occupied voxels against a back: u along its longer
    horizontal side from its centre, its width, and whether each voxel lies over that width
    within half its depth + ``open_below_depth_m`` of its plane (at any height)."""
    width, depth = float(max(back_size[0], back_size[1])), float(min(back_size[0],
                                                                    back_size[1]))
    axis = back_yaw + (0.5 * math.pi if back_size[1] > back_size[0] else 0.0)
    cu, su = math.cos(axis), math.sin(axis)
    d = occupied[:, 0:2] - back_center[None, 0:2]
    u = d[:, 0] * cu + d[:, 1] * su
    v = -d[:, 0] * su + d[:, 1] * cu
    in_plane = (np.abs(u) < 0.5 * width) & (np.abs(v) <= 0.5 * depth + cfg.open_below_depth_m)
    return u, width, in_plane


def _back_plane_share(back_center: NDArray[np.float64], back_size: NDArray[np.float64],
                      back_yaw: float, occupied: NDArray[np.float64], cfg: VerifierConfig,
                      z_lo: float, z_hi: float) -> float:
    """Share of the (u, z) cells (``open_below_cell_m``) holding a voxel between heights
    z_lo and z_hi: u along the back's longer horizontal side over its width, within half
    its depth + ``open_below_depth_m`` of its plane."""
    cell_u, cell_z = cfg.open_below_cell_m
    nz = math.floor((z_hi - z_lo) / cell_z)
    if nz < 1:
        return 0.0
    u, width, in_plane = _back_plane(back_center, back_size, back_yaw, occupied, cfg)
    nu = max(1, math.ceil(width / cell_u))
    z = occupied[:, 2]
    inside = in_plane & (z >= z_lo) & (z < z_lo + nz * cell_z)
    if not inside.any():
        return 0.0
    iu = np.minimum(((u[inside] + 0.5 * width) / cell_u).astype(np.int64), nu - 1)
    iz = np.minimum(((z[inside] - z_lo) / cell_z).astype(np.int64), nz - 1)
    return float(np.unique(iu * nz + iz).size / (nu * nz))


def room_to_sit_share(centre: NDArray[np.float64], leg_centers: NDArray[np.float64],
                      occupied: NDArray[np.float64], cfg: VerifierConfig) -> float:
    """The clearance check's share (:func:`seat_clearance_share`) around the seat centre and,
    with three or more matched legs (L, 3) (they carry the seat: a sitter's room is above
    them too), around their centre at the seat's height; the larger of the two."""
    share = seat_clearance_share(centre, occupied, cfg)
    if len(leg_centers) >= 3:
        c = np.asarray(leg_centers, dtype=np.float64).mean(axis=0)
        share = max(share, seat_clearance_share(np.array([c[0], c[1], centre[2]]), occupied,
                                                cfg))
    return share


def seat_support_share(centre: NDArray[np.float64], occupied: NDArray[np.float64],
                       cfg: VerifierConfig, sight: LineOfSight | None = None) -> float:
    """Share of the cells of the square around the seat centre (``seat_support_half_m``,
    cells of ``seat_support_cell_m``, axis aligned) that hold a voxel within
    ``seat_support_dz_m`` of the seat's height. With ``sight``, each other cell that the
    camera cannot see at the seat's height (:meth:`LineOfSight.hidden`, beyond
    ``seat_hidden_min_distance_m``) adds ``seat_hidden_weight`` of a cell. With
    ``seat_support_height_search_m``, the best share over the seat heights tried."""
    step = cfg.seat_support_dz_m
    n = int(cfg.seat_support_height_search_m / step + 1e-9) if step > 0.0 else 0
    best = 0.0
    for k in range(-n, n + 1):
        best = max(best, _seat_support_at(float(centre[2]) + k * step, centre, occupied, cfg,
                                          sight))
        if best >= 1.0:
            break
    return best


def _seat_support_at(z: float, centre: NDArray[np.float64], occupied: NDArray[np.float64],
                     cfg: VerifierConfig, sight: LineOfSight | None) -> float:
    """:func:`seat_support_share` at the seat height ``z``."""
    held = _square_cells(centre, occupied, cfg, z - cfg.seat_support_dz_m,
                         z + cfg.seat_support_dz_m)
    share = float(np.count_nonzero(held)) / held.size
    if sight is None or cfg.seat_hidden_weight <= 0.0 or held.all():
        return share
    xy = square_cell_centres(centre, cfg)[~held]
    points = np.column_stack([xy, np.full(len(xy), z)])
    n_hidden = float(np.count_nonzero(sight.hidden(points, cfg.seat_hidden_min_distance_m)))
    if n_hidden < cfg.seat_hidden_min_share * len(points):
        return share
    return share + cfg.seat_hidden_weight * n_hidden / held.size


def mirrored_through_back(centre: NDArray[np.float64], back_center: NDArray[np.float64],
                          normal: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Where the seat of the same back facing the other way would be (at ``centre``'s
    height): ``centre`` reflected horizontally through the back's centre, or with
    ``normal`` (a horizontal unit vector square to the back's plane) on the line through the
    back's centre along ``normal``, as far from the back's plane as ``centre`` on its other
    side."""
    out = np.asarray(centre, dtype=np.float64).copy()
    back = np.asarray(back_center, dtype=np.float64)[0:2]
    if normal is None:
        out[0:2] = 2.0 * back - out[0:2]
    else:
        n = np.asarray(normal, dtype=np.float64)[0:2]
        out[0:2] = back - float(np.dot(out[0:2] - back, n)) * n
    return out


def box_long_axis(size: NDArray[np.float64], yaw_rad: float) -> tuple[float, float]:
    """A box's long horizontal axis (rad, about z) and elongation (long side / short side),
    from ``size`` (3,) along the box axes turned ``yaw_rad``."""
    sx, sy = abs(float(size[0])), abs(float(size[1]))
    return (yaw_rad + (0.0 if sx >= sy else 0.5 * math.pi),
            max(sx, sy) / max(min(sx, sy), 1e-3))


def back_normal(size: NDArray[np.float64], yaw_rad: float,
                min_elongation: float) -> NDArray[np.float64] | None:
    """The horizontal unit vector square to a back's plane, from its box: across its long
    horizontal side (:func:`box_long_axis`); None for a box less elongated than
    ``min_elongation`` (its plane is not known)."""
    long_axis, elong = box_long_axis(size, yaw_rad)
    if elong < min_elongation:
        return None
    across = long_axis + 0.5 * math.pi
    return np.array([math.cos(across), math.sin(across)])


def mirrored_support(centre: NDArray[np.float64], back_center: NDArray[np.float64],
                     occupied: NDArray[np.float64], cfg: VerifierConfig,
                     normal: NDArray[np.float64] | None = None) -> float:
    """The best seat support (:func:`seat_support_share`, seen cells only) on the back's
    other side: at :func:`mirrored_through_back` (with ``normal``, on the back's axis) and
    up to ``mirror_search_m`` farther out from the back along the same line."""
    mirror = mirrored_through_back(centre, back_center, normal)
    out = mirror[0:2] - np.asarray(back_center, dtype=np.float64)[0:2]
    norm = float(np.hypot(*out))
    best = seat_support_share(mirror, occupied, cfg)
    if norm <= 1e-6:  # on the back's centre: no line to search along
        return best
    step = out / norm * cfg.seat_support_cell_m
    for k in range(1, int(cfg.mirror_search_m / cfg.seat_support_cell_m + 1e-9) + 1):
        at = mirror.copy()
        at[0:2] += k * step
        best = max(best, seat_support_share(at, occupied, cfg))
    return best


def seat_clearance_share(centre: NDArray[np.float64], occupied: NDArray[np.float64],
                         cfg: VerifierConfig) -> float:
    """Share of the cells of the same square that hold a voxel ``seat_clearance_m`` above
    the seat (where a sitter's thighs and body go; a table's top is there)."""
    z = float(centre[2])
    lo, hi = cfg.seat_clearance_m
    return _square_share(centre, occupied, cfg, z + lo, z + hi)


def _square_share(centre: NDArray[np.float64], occupied: NDArray[np.float64],
                  cfg: VerifierConfig, z_lo: float, z_hi: float) -> float:
    held = _square_cells(centre, occupied, cfg, z_lo, z_hi)
    return float(np.count_nonzero(held)) / held.size


def _square_side(cfg: VerifierConfig) -> int:
    return max(1, round(2.0 * cfg.seat_support_half_m / cfg.seat_support_cell_m))


def _square_cells(centre: NDArray[np.float64], occupied: NDArray[np.float64],
                  cfg: VerifierConfig, z_lo: float, z_hi: float) -> NDArray[np.bool_]:
    """Which cells (n·n, row i·n + j, i along x) of the seat check's square around
    ``centre`` hold a voxel with z in [z_lo, z_hi]."""
    h = cfg.seat_support_half_m
    n = _square_side(cfg)
    held = np.zeros(n * n, dtype=bool)
    d = occupied[:, 0:2] - centre[None, 0:2]
    sel = (np.abs(d[:, 0]) < h) & (np.abs(d[:, 1]) < h) & (occupied[:, 2] >= z_lo) & (
        occupied[:, 2] <= z_hi)
    if sel.any():
        ij = np.minimum(((d[sel] + h) / (2.0 * h / n)).astype(np.int64), n - 1)
        held[ij[:, 0] * n + ij[:, 1]] = True
    return held


def square_cell_centres(centre: NDArray[np.float64], cfg: VerifierConfig
                        ) -> NDArray[np.float64]:
    """The (x, y) centres (n·n, 2) of the seat check's cells, in :func:`_square_cells`'
    order."""
    h = cfg.seat_support_half_m
    n = _square_side(cfg)
    off = -h + (np.arange(n) + 0.5) * (2.0 * h / n)
    gx, gy = np.meshgrid(off, off, indexing="ij")
    return np.column_stack([centre[0] + gx.ravel(), centre[1] + gy.ravel()])


class LineOfSight:
    """The camera position and a frame's occupied voxels (odom), for the seat check's cells
    the camera cannot see; the lattice (:class:`~chair_perception.core.geometry.OccupiedCells`)
    is built on first use, once a frame."""

    def __init__(self, camera_xyz: ArrayLike, occupied: NDArray[np.float64], cell_m: float,
                 voxel_height_m: float, min_cells: int = 2) -> None:
        self.camera_xyz = np.asarray(camera_xyz, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(self.camera_xyz)):
            raise ValueError(f"camera position {self.camera_xyz} is not finite")
        self._occupied = occupied
        self._cell_m = float(cell_m)
        self._height_m = float(voxel_height_m)
        #: Distinct occupied cells a line of sight must pass to count as blocked.
        self.min_cells = max(1, int(min_cells))
        self._cells: OccupiedCells | None = None

    def hidden(self, points: NDArray[np.float64], stop_before_m: float) -> NDArray[np.bool_]:
        """Which ``points`` (P, 3) the camera cannot see: their line of sight passes
        :attr:`min_cells` occupied cells up to ``stop_before_m`` before them."""
        if self._cells is None:
            self._cells = OccupiedCells(self._occupied, self._cell_m, self._height_m)
        return np.asarray(self._cells.crossed_many(self.camera_xyz, points, stop_before_m)
                          >= self.min_cells)


def chair_parts_by_type(chair: Chair) -> dict[str, list[ChairPart]]:
    """The parts of a chair grouped by part type."""
    out: dict[str, list[ChairPart]] = {}
    for p in chair.parts:
        out.setdefault(p.part_type, []).append(p)
    return out


@numba.njit(cache=True)
def _plane_residuals(p: NDArray[np.float64], mu_r: NDArray[np.float64],
                     s_r: NDArray[np.float64], cx: float, cy: float,
                     r: NDArray[np.float64], jac: NDArray[np.float64]) -> float:
    """Horizontal ring residuals and their Jacobian (in place) at (cx, cy); the cost."""
    cost = 0.0
    for j in range(p.shape[0]):
        dx, dy = p[j, 0] - cx, p[j, 1] - cy
        rho = math.sqrt(dx * dx + dy * dy + 1e-8)
        r[j] = (rho - mu_r[j]) / s_r[j]
        jac[j, 0] = -dx / (rho * s_r[j])
        jac[j, 1] = -dy / (rho * s_r[j])
        cost += 2.0 * (math.sqrt(1.0 + r[j] * r[j]) - 1.0)
    return cost


@numba.njit(cache=True)
def _height_residuals(p: NDArray[np.float64], mu_z: NDArray[np.float64],
                      s_z: NDArray[np.float64], a_z: NDArray[np.float64], cz: float,
                      r: NDArray[np.float64], jac: NDArray[np.float64]) -> float:
    """Vertical residuals (0 within the allowance) and d r / d c_z (in place); the cost."""
    cost = 0.0
    for j in range(p.shape[0]):
        e = p[j, 2] - cz - mu_z[j]
        if abs(e) > a_z[j]:
            r[j] = (e - a_z[j] if e > 0 else e + a_z[j]) / s_z[j]
            jac[j] = -1.0 / s_z[j]
        else:
            r[j] = 0.0
            jac[j] = 0.0
        cost += 2.0 * (math.sqrt(1.0 + r[j] * r[j]) - 1.0)
    return cost


@numba.njit(cache=True, inline="always")
def _lm_update(cost: float, cost_t: float, step_norm: float, lam: float
               ) -> tuple[bool, bool, float]:
    """Levenberg–Marquardt bookkeeping of one trial step: (keep it, stop, new damping). A
    step that lowers the cost is kept and the damping eased; one that does not raises it."""
    if cost_t < cost:
        stop = cost - cost_t <= 1e-12 * max(cost, 1.0) or step_norm < 1e-7
        return True, stop, max(lam / 10.0, 1e-9)
    lam *= 4.0
    return False, lam > 1e8, lam


@numba.njit(cache=True)
def _fit_seat_centre(p: NDArray[np.float64], mu_r: NDArray[np.float64],
                     mu_z: NDArray[np.float64], s_r: NDArray[np.float64],
                     s_z: NDArray[np.float64], a_z: NDArray[np.float64],
                     start: NDArray[np.float64], iterations: int) -> NDArray[np.float64]:
    n = p.shape[0]
    c = start.copy()
    r, r_t = np.empty(n), np.empty(n)
    jac, jac_t = np.empty((n, 2)), np.empty((n, 2))
    # Plane: Levenberg-Marquardt on the reweighted 2x2 normal equations.
    cost = _plane_residuals(p, mu_r, s_r, c[0], c[1], r, jac)
    lam = 1e-3
    for _ in range(iterations):
        a00 = a01 = a11 = g0 = g1 = 0.0
        for j in range(n):
            q = 1.0 + r[j] * r[j]
            w = 1.0 / math.sqrt(q)  # rho'(r^2): the gradient's weight
            h = w / q  # rho' + 2 rho'' r^2: the loss's own curvature (Gauss-Newton)
            a00 += h * jac[j, 0] * jac[j, 0]
            a01 += h * jac[j, 0] * jac[j, 1]
            a11 += h * jac[j, 1] * jac[j, 1]
            g0 += w * jac[j, 0] * r[j]
            g1 += w * jac[j, 1] * r[j]
        d00 = a00 + lam * a00 + 1e-9
        d11 = a11 + lam * a11 + 1e-9
        det = d00 * d11 - a01 * a01
        if det <= 0.0:
            break
        sx = -(d11 * g0 - a01 * g1) / det
        sy = -(d00 * g1 - a01 * g0) / det
        cost_t = _plane_residuals(p, mu_r, s_r, c[0] + sx, c[1] + sy, r_t, jac_t)
        accept, stop, lam = _lm_update(cost, cost_t, math.hypot(sx, sy), lam)
        if accept:
            c[0] += sx
            c[1] += sy
            r, r_t = r_t, r
            jac, jac_t = jac_t, jac
            cost = cost_t
        if stop:
            break
    # Height: the same on the one variable c_z.
    jz, jz_t = np.empty(n), np.empty(n)
    cost = _height_residuals(p, mu_z, s_z, a_z, c[2], r, jz)
    lam = 1e-3
    for _ in range(iterations):
        a1 = g = 0.0
        for j in range(n):
            q = 1.0 + r[j] * r[j]
            w = 1.0 / math.sqrt(q)
            a1 += w / q * jz[j] * jz[j]
            g += w * jz[j] * r[j]
        if a1 <= 0.0:
            break
        step = -g / (a1 * (1.0 + lam))
        cost_t = _height_residuals(p, mu_z, s_z, a_z, c[2] + step, r_t, jz_t)
        accept, stop, lam = _lm_update(cost, cost_t, abs(step), lam)
        if accept:
            c[2] += step
            r, r_t = r_t, r
            jz, jz_t = jz_t, jz
            cost = cost_t
        if stop:
            break
    return c


def fit_seat_centre(parts: ArrayLike, mu_r: ArrayLike, mu_z: ArrayLike, s_r: ArrayLike,
                    s_z: ArrayLike, a_z: ArrayLike, start: ArrayLike,
                    iterations: int = 1000) -> NDArray[np.float64]:
    """Seat centre c (3,) minimising sum rho(r_j^2), rho(z) = 2 (sqrt(1 + z) - 1) (soft L1),
    over the residuals of the parts (P, 3) about it: horizontal ``(|p_j - c|_xy - mu_r)/s_r``
    and vertical ``e/s_z`` with ``e`` the height offset ``p_jz - c_z - mu_z`` less the
    allowance ``a_z`` (0 within it).

    The two are decoupled (the horizontal residuals do not depend on c_z, the vertical ones
    not on c_xy), so each is solved on its own: Levenberg–Marquardt steps on the normal
    equations of the robust cost (gradient weights rho'(r^2) = (1 + r^2)^-1/2, curvature
    weights rho' + 2 rho'' r^2 = (1 + r^2)^-3/2, positive for this loss), a step kept only
    when it lowers the cost, so the result is never worse than ``start``. The
    optimum of ``scipy.optimize.least_squares(loss="soft_l1")`` from the same start, in a
    compiled kernel (the verifier refits every hypothesis of every frame).
    """
    p = np.ascontiguousarray(parts, dtype=np.float64).reshape(-1, 3)
    c0 = np.ascontiguousarray(start, dtype=np.float64).reshape(3)
    if p.shape[0] == 0:
        return c0.copy()

    def col(v: ArrayLike) -> NDArray[np.float64]:
        return np.ascontiguousarray(v, dtype=np.float64).reshape(p.shape[0])

    return np.asarray(_fit_seat_centre(p, col(mu_r), col(mu_z), col(s_r), col(s_z), col(a_z),
                                       c0, int(iterations)))


def warmup() -> None:
    """Compile (or load from the cache) the verifier's kernel; the node calls this at start."""
    fit_seat_centre(np.zeros((2, 3)), np.full(2, 0.1), np.zeros(2), np.ones(2), np.ones(2),
                    np.zeros(2), np.zeros(3))
