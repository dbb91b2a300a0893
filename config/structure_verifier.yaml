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
    vote_cutoff_sigma: 3.0              # a vote reaches this many std from its ring
    min_vote_std_m: 0.05                # floor of the model's spreads (unseen chair designs)
    required_part_types: [back]         # a table or a stool has legs and a plate, no back;
                                        # [""] = none required
    min_matched_types: 2                # distinct part types a chair needs
    min_part_probability: 0.5           # parts below do not vote
    weight_by_probability: false        # the paper: all votes equal
    match_sigma: 2.5                    # box check: position within 2.5 std (+ margin)
    match_margin_m: 0.04
    match_size_ratio: 3.0               # box check: extents within a factor 3 (0 = off)
    limit_part_counts: true             # at most as many parts of a type as a training chair
    refine_position: true               # least-squares fit of the seat centre to the parts
    # --- chair map (core.chair_map.ChairMapConfig)
    association_distance_m: 0.35
    merge_distance_m: 0.25
    position_smoothing: 0.3
    yaw_smoothing: 0.3
    initial_score: 1.0
    hit_gain: 1.0
    max_score: 10.0
    miss_rate_per_s: 0.5                # evidence lost a second while in view and not verified
    max_dt_s: 1.0
    forget_below: 0.0
    min_hits: 2                         # reported once verified twice
    camera_mount_xyz: [0.0, 0.0, 1.1]   # as the voxel_preprocessor's
    camera_mount_rpy: [0.0, 0.2618, 0.0]
    camera_hfov_rad: 0.83               # 47.5 deg (SR-3000-like camera)
    camera_vfov_rad: 0.69               # 39.6 deg
    camera_max_range_m: 7.5
    view_min_range_m: 0.3
    view_margin_rad: 0.05
    # --- node plumbing (nodes.structure_verifier.VerifierNodeConfig)
    sync_timeout_s: 0.5
    publish_map: true                   # /chairs: all chairs of the map (false: verified now)
    odom_buffer_s: 5.0
    max_interpolation_gap_s: 0.2
    max_extrapolation_s: 0.02
    frame_id: odom
    max_pending_stamps: 20
