# part_filter for chair legs: vertical sticks, axis-aligned boxes (first paper, section V).
/**:
  ros__parameters:
    part_type: leg
    model_path: models/leg.json            # relative to the package's config directory
    num_particles: 300                     # N, per tile (the paper: 1000 over the whole view)
    max_parts: 5                           # M
    transition_stay: 0.7                   # Markov chain of R, rows normalised
    transition_up: 0.1
    transition_other: 0.05
    position_noise_std_m: [0.01, 0.01, 0.05]   # C_u = diag(100, 100, 2500) mm^2
    size_noise_std_m: [0.003, 0.003, 0.02]
    yaw_noise_std_rad: 0.0
    size_min_m: [0.015, 0.015, 0.15]
    size_max_m: [0.08, 0.08, 0.55]
    height_min_m: 0.08                     # band of the box centre above the floor
    height_max_m: 0.40
    has_yaw: false
    likelihood_b: 0.5                      # chosen by evaluate-parts on TRAIN-design runs:
    likelihood_c: -0.6                     # a part survives where a > (1 - b c)/2 = 0.65
    resample_ess_fraction: 0.5
    existence_threshold: 0.5
    existence_gate_xy_m: 0.06
    existence_gate_z_m: 0.2
    birth_candidates: 64                   # per tile
    birth_band_min_m: 0.08                 # voxel centres proposed for births
    birth_band_max_m: 0.60
    birth_shape_preference: [1.0, 0.2, 0.1]   # linear, planar, spherical
    birth_uniform_weight: 0.05
    birth_score_floor: 0.02
    birth_size_log_std: 0.2
    birth_centering_iterations: 0      # 0: born at the drawn voxel, as the paper (see part_back)
    birth_yaw_from_voxels: false
    birth_attempts: 3
    min_separation_m: 0.12             # two legs are never closer than ~12 cm centre to centre
    min_separation_z_m: 1.0            # parts of a kind never stack
    seed: 1
    voxel_size_m: [0.015, 0.015, 0.07]     # must match voxel_preprocessor
    frame_id: odom
    max_marker_particles: 1000
    feature_threads: 1                     # numba threads for box features; >1 only with cores to spare
    # Tiles: the odom plane cut into 1 m squares, each with its own filter of N particles and
    # M parts (a room holds far more than M = 5 legs); 0 = one filter (the paper's setting).
    tile_size_m: 1.0
    tile_margin_m: 0.1
    tile_min_voxels: 6
    max_tiles: 24                        # a far chair's tile too (16 left it out in busy rooms)
    max_parts_total: 20
