# camera_sim: simulated ToF camera (SR-3000 geometry) on a robot approaching furniture.
# It is the clock source (/clock); it runs on wall time itself, never on sim time.
/**:
  ros__parameters:
    scene: cafeteria             # single_chair, cafeteria, dining_set, office, no_chair, random
    seed: 0                      # scene, path and noise all follow from it
    designs: all                 # chair designs: all, train, heldout
    frame_rate_hz: 15.0          # camera frames a second (sim time)
    odom_rate_multiple: 2        # /odom messages per cloud (>= 2)
    frames: 0                    # clouds to publish then stop; 0 = forever, the run loops
    duration_s: 0.0              # one run in sim s; 0 = until the robot stops, plus 2 s
    start_time_s: 1.0            # sim time of the first frame
    camera_mount_xyz: [0.0, 0.0, 1.1]      # camera in base_link, metres
    camera_mount_rpy: [0.0, 0.2618, 0.0]   # radians; pitch > 0 tilts down (15 deg)
    camera_frame: camera_optical_frame
    odom_frame: odom
    base_frame: base_link
    publish_clock: true
    real_time_factor: 1.0        # sim seconds per wall second
    markers_period_s: 0.5        # ground-truth markers every this many sim seconds; 0 = none
    exit_on_end: true            # exit after `frames` clouds (frames > 0)
    camera:
      width: 176
      height: 144
      hfov_deg: 47.5
      vfov_deg: 39.6
      max_range_m: 7.5
      min_range_m: 0.15
      ambiguity_range_m: 7.5
      sigma0_m: 0.004            # range noise 1 sigma at sigma_ref_range_m (SR-4000: ~4 mm)
      sigma_ref_range_m: 1.3
      sigma_min_m: 0.002
      vignetting_gain: 1.0       # noise x (1 + gain q^2) towards the corners
      reference_reflectance: 0.8
      reflectance_noise_exponent: 0.5
      wiggle_amplitude_m: 0.005
      flying_pixel_edge_m: 0.05
      flying_pixel_probability: 0.6
      outlier_fraction: 0.002
      dropout_fraction: 0.01
      min_amplitude: 0.004
      min_cos_incidence: 0.06
      intensity_scale: 1000.0
    robot:
      speed_mps: 0.4
      max_yaw_rate_rps: 0.5
      accel_mps2: 0.5
      approach_distance_m: 1.0
      pass_distance_m: 1.6
      stop_distance_m: 0.45
      dt_s: 0.01
      odom_speed_scale_std: 0.02
      odom_yaw_scale_std: 0.01
      odom_speed_noise_std: 0.01
      odom_yaw_noise_std: 0.01
      odom_yaw_bias_walk: 0.001
