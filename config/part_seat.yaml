# part_filter for chair seats: horizontal plates with a yaw (second paper).
/**:
  ros__parameters:
    part_type: seat
    model_path: models/seat.json
    num_particles: 200                 # per tile
    max_parts: 2                       # per 1 m tile
    transition_stay: 0.7
    transition_up: 0.1
    transition_other: 0.05
    position_noise_std_m: [0.01, 0.01, 0.01]
    size_noise_std_m: [0.01, 0.01, 0.005]
    yaw_noise_std_rad: 0.05
    size_min_m: [0.30, 0.30, 0.02]
    size_max_m: [0.60, 0.60, 0.12]
    height_min_m: 0.30
    height_max_m: 0.65
    has_yaw: true
    likelihood_b: 0.5                  # b, c chosen by evaluate-parts on TRAIN-design runs
    likelihood_c: -0.6
    resample_ess_fraction: 0.5
    existence_threshold: 0.5
    existence_gate_xy_m: 0.12
    existence_gate_z_m: 0.08
    birth_candidates: 48               # per tile
    birth_band_min_m: 0.28
    birth_band_max_m: 0.70
    birth_shape_preference: [0.2, 1.0, 0.3]
    birth_uniform_weight: 0.05
    birth_score_floor: 0.02
    birth_size_m: [0.42, 0.42, 0.05]   # a seat plate is ~40-45 cm wide and deep
    birth_size_log_std: 0.15
    birth_centering_iterations: 0      # 0: born at the drawn voxel, as the paper (see part_back)
    birth_yaw_from_voxels: false
    birth_attempts: 3
    min_separation_m: 0.35             # two seats: at least a seat width apart
    min_separation_z_m: 1.0            # parts of a kind never stack
    seed: 2
    voxel_size_m: [0.015, 0.015, 0.07]
    frame_id: odom
    max_marker_particles: 600
    feature_threads: 1                     # numba threads for box features; >1 only with cores to spare
    tile_size_m: 1.0                   # see part_leg.yaml
    tile_margin_m: 0.1
    tile_min_voxels: 6
    max_tiles: 24                        # a far chair's tile too (16 left it out in busy rooms)
    max_parts_total: 8
