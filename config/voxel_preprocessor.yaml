# voxel_preprocessor: registration, accumulation, voxels and shape factors
# (first paper, sections III and IV-A; DESIGN 2.1-2.3). Values are the papers' defaults.
/**:
  ros__parameters:
    accumulate_clouds: 5                  # K registered clouds per voxel set
    voxel_size_m: [0.015, 0.015, 0.07]    # elongated along z
    min_points_per_voxel: 3               # n
    support_reference_range_m: 3.0        # r0: a point at range r > 3 m counts (r/r0)^2 towards n
                                          #   (a far surface keeps its voxels; 0 = off, the
                                          #   paper); measured: see README "Quality"
    support_max_weight: 0.0               # the most a point counts (0 = no bound); 2.78 (the
                                          #   weight of 5 m): a lone far point never makes a
                                          #   voxel, 1.7x the speed (config/realtime.yaml)
    support_reference_focal_px: 200.0     # r0 is for this camera (sqrt(fx fy), px: 176x144 over
                                          #   47.5x39.6 deg); a cloud's own focal length, read
                                          #   from its rays, scales r0 (0 = r0 as it is)
    window_voxels: [21, 21, 15]           # shape-factor window (odd); figure 3 uses [11, 11, 3]
    normalization: sum                    # sum (eq. 2) | max (eq. 1) | volume (eq. 3)
    camera_mount_xyz: [0.0, 0.0, 1.1]     # metres in base_link
    camera_mount_rpy: [0.0, 0.2618, 0.0]  # camera body frame in base_link; pitch > 0 looks down
    max_range_m: 7.5
    min_range_m: 0.1
    z_min_m: -0.5
    z_max_m: 2.0
    floor_crop_m: 0.0                     # e.g. 0.02 drops the floor band |z| < 2 cm
    pixel_stride: 0                       # keep every s-th row and column of the cloud; 0 =
                                          #   from its focal length f: the largest s with
                                          #   f / s >= 1.5 x 200 px (176x144, 352x288: 1;
                                          #   640x480: 2): the models were trained at
                                          #   176x144, a VGA camera at full resolution finds
                                          #   half the chairs (see README)
    range_smoothing_px: 0                 # 1: average each range over its 3x3 same-surface
                                          # neighbours (organised clouds); off: see README
    range_smoothing_gate: 0.03            # depth edge: neighbour range off by > 3 % of range
    range_min_support: 1                  # with smoothing: drop pixels with fewer neighbours
    odom_timeout_s: 0.5
    odom_buffer_s: 2.0
    max_interpolation_gap_s: 0.2
    max_extrapolation_s: 0.02
    max_pending_clouds: 10                # clouds waiting for odometry (a 30 Hz camera's 1/3 s:
                                          #   odometry slower than the camera); more: overrun
    static_base: false                    # true: no /odom, the camera stands still at the origin
    depth_images: false                   # true: depth images (camera/depth/image + camera_info)
                                          #   in place of PointCloud2 on camera/points
    shape_factor_threads: 1
    publish_markers: true
    odom_frame: odom
    base_frame: base_link
    camera_frame: camera_optical_frame
    cloud_axes: auto                      # optical, or read from the clouds' rays (a cloud in
                                          # a camera body frame, x forward, turned to optical)
