# part_filter for chair backs: sticks or plates above the seat, with a yaw (second paper).
/**:
  ros__parameters:
    part_type: back
    model_path: models/back.json
    num_particles: 200                 # per tile
    max_parts: 2                       # per 1 m tile
    transition_stay: 0.7
    transition_up: 0.1
    transition_other: 0.05
    position_noise_std_m: [0.01, 0.01, 0.03]
    size_noise_std_m: [0.01, 0.004, 0.02]
    yaw_noise_std_rad: 0.05
    size_min_m: [0.02, 0.02, 0.15]
    size_max_m: [0.55, 0.10, 0.70]
    height_min_m: 0.55
    height_max_m: 1.20
    has_yaw: true
    likelihood_b: 0.5                  # b, c chosen by evaluate-parts on TRAIN-design runs
    likelihood_c: -0.6
    resample_ess_fraction: 0.5
    existence_threshold: 0.5
    existence_gate_xy_m: 0.12
    existence_gate_z_m: 0.2
    birth_candidates: 48               # per tile
    birth_band_min_m: 0.50
    birth_band_max_m: 1.30
    birth_shape_preference: [0.6, 1.0, 0.3]
    birth_uniform_weight: 0.05
    birth_score_floor: 0.02
    birth_size_m: [0.38, 0.04, 0.38]   # a back is ~35-45 cm wide, thin, 30-50 cm tall
    birth_size_log_std: 0.2
    birth_centering_iterations: 3      # a candidate moves to the middle of the voxels under
    birth_yaw_from_voxels: true        #   its footprint and turns along them: more backs and
                                       #   chairs, fewer false ones with the boosted trees (0: born
                                       #   at the drawn voxel, as the paper); see README
    birth_attempts: 3
    min_separation_m: 0.35             # two backs: at least a seat width apart
    min_separation_z_m: 1.0            # parts of a kind never stack
    seed: 3
    voxel_size_m: [0.015, 0.015, 0.07]
    frame_id: odom
    max_marker_particles: 600
    feature_threads: 1                     # numba threads for box features; >1 only with cores to spare
    tile_size_m: 1.0                   # see part_leg.yaml
    tile_margin_m: 0.1
    tile_min_voxels: 6
    max_tiles: 24                        # a far chair's tile too (16 left it out in busy rooms)
    max_parts_total: 8
