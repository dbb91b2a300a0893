# structure_verifier: part estimates -> verified chairs (second paper) + the chair map.
# Topics: /parts/<type> for each of part_types, /odom; out: /chairs, /chairs/markers.
/**:
  ros__parameters:
    # --- structure verification (core.verification.VerifierConfig)
    part_types: [leg, seat, back]       # one /parts/<type> topic each; the shape model has them
    shape_model_path: ""                # "" = the package's config/models/shape_model.json
    vote_grid_resolution_m: 0.04        # cell of the 3D voting grid
    vote_threshold: 2.9                 # the paper's: about three agreeing parts
    candidate_fraction: 0.7             # grid maxima above 0.7 * threshold are examined exactly
    nms_radius_m: 0.3                   # non-maximum suppression radius
    retry_min_vote: 0.0                 # off (plain suppression); 2.9: a maximum beside a
                                        #   stronger one that failed is examined too (an office
                                        #   chair whose seat estimate slid sideways): recall
                                        #   up, precision on held-out runs down, see README
    vote_cutoff_sigma: 3.0              # a vote reaches this many std from its ring
    min_vote_std_m: 0.085               # floor of the model's spreads (unseen chair designs:
                                        #   a back 0.36-0.40 m behind the seat, not the
                                        #   training chairs' 0.22 +- 0.04); chosen on
                                        #   training designs (data/tune + data/tune2):
                                        #   recall and precision both up over 0.05, see README
    required_part_types: [back]         # a table or a stool has legs and a plate, no back;
                                        # [""] = none required. The seat filter is the
                                        # weakest: requiring a seat estimate as well lost
                                        # most chairs (recall 0.12 on the suite)
    min_matched_types: 2                # distinct part types a chair needs
    min_matched_parts: 2                # parts in all (types together)
    required_min_vote_fraction: 0.2     # a required part must vote >= 0.2 of its peak at the
                                        #   chair (where the model puts it, not only inside
                                        #   the box check): a stool's stray "back" over its
                                        #   seat; verification_harness train: precision
                                        #   0.940 -> 0.968, recall 0.429 -> 0.414
    min_part_probability: 0.5           # parts below do not vote
    vote_weighting: model               # per type weight from the shape model (learned: 1 +
                                        # P(type|chair) - P(type|distractor); back ~2,
                                        # leg/seat ~1.17); "equal" = the paper (all 1)
    weight_by_probability: false        # the paper: all votes equal
    vertical_extent_allowance: 0.5      # a taller/shorter part may sit half the difference
    max_vertical_allowance_m: 0.2       #   higher/lower (0 = the paper's plain Gaussian)
    tangential_part_types: [back]       # a back's long axis runs across the seat direction
    opposed_part_types: [back]          # two backs facing across a plate: a shelf
    tangential_min_elongation: 1.6
    yaw_layout_kappa: 3.0               # heading cues: legs (quarter turn), box axes
    yaw_side_kappa: 1.5                 #   the back's side (broad; picks the quarter)
    yaw_seat_weight: 0.5
    match_sigma: 2.5                    # box check: position within 2.5 std (+ margin)
    match_margin_m: 0.04
    match_size_ratio: 3.0               # box check: extents at most a factor 3 (0 = off)
    limit_part_counts: true             # at most as many parts of a type as a training chair
    refine_position: true               # least-squares fit of the seat centre to the parts
    refit_without_seat: true            # a failed hypothesis fitted again without its seat
                                        #   estimate (a far seat slid beside its place pulls
                                        #   it off the chair), see README "Quality"
    max_verify_range_m: 6.5             # no hypothesis farther from the camera: at the end of
                                        #   its 7.5 m range a wall's points scatter half a
                                        #   metre deep (the first paper's room: a "leg" and a
                                        #   "back" in them at 7.5 m, precision 0.472 -> 1.000);
                                        #   no true chair of the benchmark sets is lost. Set it
                                        #   about 1 m short of your camera's range; 0 = off
    # voxel checks (skipped for a stamp whose /voxels did not arrive): chosen on TRAIN-design
    # recordings from the measures of every verified hypothesis (of 523 true and 240 false
    # verifications, 80 % of the true and 0.8 % of the false ones pass all three)
    seat_support_min_share: 0.2         # something to sit on: >= 20 % of the 6 cm cells of a
    seat_support_half_m: 0.15           #   30 cm square at the seat centre hold a voxel
    seat_support_dz_m: 0.08             #   within 8 cm of the seat's height
    seat_support_cell_m: 0.06
    seat_support_min_share_with_seat: -1.0  # -1: as seat_support_min_share, with a seat
                                        #   estimate among the parts or not
    seat_support_height_search_m: 0.08  # the seat check also 8 cm above and below the
                                        #   hypothesis' height (one seat_support_dz_m step): a
                                        #   seat without its estimate gets its height from legs
                                        #   and back, a few cm off on a high seat; furniture
                                        #   models: recall and precision up, the training
                                        #   designs and the suite as before (README)
    seat_hidden_weight: 0.25            # a square cell the camera cannot see (its line of sight
    seat_hidden_min_distance_m: 0.35    #   passes voxels 35 cm or more before it: a table's top
    seat_hidden_cell_m: 0.05            #   in front of a chair behind it, a high back seen from
    seat_hidden_voxel_height_m: 0.07    #   behind) counts a quarter of an occupied cell: a seat
                                        #   hidden whole passes (0.25 >= 0.2). Nearer blockers
                                        #   do not count (a table's own top: at 0.25 m a table
                                        #   was verified on training recordings); see README
    seat_hidden_min_cells: 1            # occupied 5 cm cells that block a line of sight: one
                                        #   (a far table's top, seen by an exact camera, is a
                                        #   sparse sheet of voxels) ...
    seat_hidden_min_share: 0.5          #   ... but hidden cells count only when half of the
                                        #   square's empty cells or more are hidden (a seat
                                        #   hidden whole, not a few cells behind a stray voxel:
                                        #   without it a table became a chair; see README)
    seat_hidden_min_parts: 0            # any (off); 3: hidden cells only for three matched
                                        #   parts or more. It keeps an open shelf's "back" and
                                        #   upright out (a live run's false chair), but loses
                                        #   true chairs behind tables at half the noise:
                                        #   recall 0.806 -> 0.693 (README)
    seat_hidden_mirror_check: true      # a seat passing only through hidden cells is refused
                                        #   when the camera sees more seat on its back's other
                                        #   side: the same back, the chair facing the other
                                        #   way (a dining chair at half the camera's noise,
                                        #   placed 0.4 m behind itself; see README)
    mirror_on_back_axis: true           # ... the other side's seat on the back's axis, as far
                                        #   from the back's plane as the hypothesis: a
                                        #   hypothesis of one back and one leg, pulled sideways
                                        #   by the leg, mirrors beside the true seat (the demo's
                                        #   Windsor chair; see README)
    mirror_search_m: 0.15               # ... the other side's seat looked for up to 15 cm
                                        #   farther from the back than the mirror point (a
                                        #   hypothesis hugging a folding chair's back mirrors
                                        #   onto the back's foot, the seat is farther out)
    seat_clearance_max_share: 0.55      # room to sit: at most 55 % of that square's cells
    seat_clearance_m: [0.15, 0.45]      #   occupied 15-45 cm above the seat (a table's top),
                                        #   around the seat centre and the matched legs' centre
    seat_over_clearance_min: -1.0       # off; -0.1 (seat share at most 0.1 below the clearance
                                        #   share) with birth centering for backs, see README
    seatless_over_clearance_min: -0.1   # that margin when no seat estimate is among the parts:
    seat_part_type: seat                #   a table's leg and apron, a stool's legs and frame
                                        #   (voxel_check_measures on data/tune, the checks
                                        #   as here: seatless, 63 of the 64 true and 2 of
                                        #   3 false pass; with max_tiles 32, 77 of 83 and 4
                                        #   of 7, no table or stool; see README)
    seatless_required_min_width_m: 0.15 # a leg and a back alone (no seat, no more parts than
                                        #   min_matched_parts): the back at least 15 cm wide.
                                        #   A post or a strip of a far wall's noise beside a
                                        #   "leg" is no chair; the true seatless chairs of the
                                        #   training recordings: 0.29 m or more (see README)
    voxel_back_min_share: 0.0           # off; > 0: a seat with legs and no back estimate gets
                                        #   a back found in the voxels (see README)
    open_below_back_max_occupancy: 0.35 # under the back, floor to 10 cm under the seat: at most
    open_below_floor_m: 0.08            #   35 % of the (3 cm x 7 cm) cells occupied (a wall or
    open_below_seat_gap_m: 0.1          #   a cabinet front is solid, a chair stands on posts)
    open_below_cell_m: [0.03, 0.07]
    open_below_depth_m: 0.06
    back_seen_min_layers: 2             # a matched back is seen now: the frame's voxels in
                                        #   at least two layers of its box (not a back its
                                        #   filter keeps from earlier clouds, nor a table's
                                        #   edge a layer thick)
    back_min_rise_m: 0.26               # a back rises over its seat: the frame's voxels in
                                        #   its plane reach 26 cm over the seat centre. A bar
                                        #   stool's upper legs over its foot ring end at its
                                        #   plate, 18-29 cm over the ring; every true chair of
                                        #   the training recordings the other checks pass
                                        #   reaches 0.26 m (furniture models: 2 of 2650
                                        #   refused), see README
    open_above_back_max_occupancy: 0.5  # the back ends: 5-35 cm over its top, in its plane, at
    open_above_gap_m: 0.05              #   most half the cells occupied (a wall goes on: the
    open_above_height_m: 0.3            #   shadow of a chair on a wall behind it has "legs"
                                        #   and a "back"; 99 % of the true verifications on
                                        #   the training recordings have under 0.25)
    # --- chair map (core.chair_map.ChairMapConfig)
    association_distance_m: 0.35
    merge_distance_m: 0.4               # two chairs' seat centres are never this close
    position_smoothing: 0.3
    yaw_smoothing: 0.3
    initial_score: 1.0
    hit_gain: 1.0
    max_score: 10.0
    miss_rate_per_s: 0.5                # evidence lost a second while in view and not verified
    max_dt_s: 1.0
    forget_below: 0.0
    min_hits: 2                         # reported once verified twice (a single strong
    confirm_vote_score: 0.0             #   verification is not enough: a stool, once)
    confirm_range_m: 4.0                # a verification beyond 4 m counts (4 / range)^2 of
                                        #   one towards min_hits (5 m: 0.64, 6 m: 0.44): far,
                                        #   a stool's or a table's legs and frame pass for a
                                        #   chair more often; 0 = every one counts one
    rival_part_types: [back]            # a back belongs to one chair: of two reported
    rival_part_distance_m: 0.15         #   chairs with their backs within 15 cm (one back seen
                                        #   as two chairs facing either way) only the one
                                        #   verified more often is reported
    rival_front_distance_m: 0.48        # ... and of two one in front of the other within 48 cm:
                                        #   a chair's front legs and arm seen again as another
                                        #   chair's rear legs and back (the papers' cafeteria:
                                        #   precision 0.880 -> 1.000); back to back, two chairs'
                                        #   seats are about 0.5 m apart or more (each 0.22 m or
                                        #   more from its back); side by side they may be closer
    rival_hidden_until_verified: true   # an outranked track stays unreported until verified
                                        #   again: the demo's Windsor chair's double came
                                        #   back when the chair's place drifted 8 cm off, to
                                        #   0.52 m (see README)
    occlusion_check: true               # /voxels: a hidden chair does not lose evidence
    occlusion_radius_m: 0.3
    occlusion_max_voxels: 2
    occlusion_floor_m: 0.06
    occlusion_clearance_m: 0.4
    occlusion_cell_m: 0.05
    occlusion_min_cells: 2
    occlusion_voxel_height_m: 0.07      # a voxel fills the cells over its height (as the
                                        #   voxel_preprocessor's voxel_size_m z): no gaps
    camera_mount_xyz: [0.0, 0.0, 1.1]   # as the voxel_preprocessor's
    camera_mount_rpy: [0.0, 0.2618, 0.0]
    camera_hfov_rad: 0.83               # 47.5 deg (SR-3000-like camera)
    camera_vfov_rad: 0.69               # 39.6 deg
    camera_max_range_m: 7.5
    view_min_range_m: 0.3
    view_margin_rad: 0.05
    # --- node plumbing (nodes.structure_verifier.VerifierNodeConfig)
    sync_timeout_s: 0.5                 # a stamp missing a type, or whose tables are in
                                        #   but not its /voxels, waits at most 0.5 s
    hold_parts_s: 0.5                   # a filter that skipped a stamp (it published a later
                                        #   one): its nearest table within 0.5 s stands in
    hold_voxels_s: 0.5                  # a stamp still without its /voxels: the newest earlier
                                        #   ones within 0.5 s; none: no chair verified (voxel
                                        #   checks keep tables out)
    publish_map: true                   # /chairs: all chairs of the map (false: verified now)
    odom_buffer_s: 5.0
    max_interpolation_gap_s: 0.2
    max_extrapolation_s: 0.02
    frame_id: odom
    static_base: false                    # true: no /odom, the camera stands still at the origin
    max_pending_stamps: 20
