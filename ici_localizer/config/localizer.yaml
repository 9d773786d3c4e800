# Parameters of the ici_localizer node (ros2 run ici_localizer ici_localizer --ros-args --params-file ...)
ici_localizer:
  ros__parameters:
    map_file: ""                 # landmark map YAML; empty: use the latched landmark_map topic
    map_frame: ""                 # frame_id of the poses; empty: the map's own frame_id
    motion: general              # general | planar | rotation_z | rotation_y
    unknown_intrinsics: "fx fy u0 v0"   # or "f u0 v0" (square pixels) or "f" (+ principal_point)
    principal_point_std_px: 0.0  # with "f": how far principal_point may be off (one std, px); the pose covariance carries it
    ransac_threshold_px: 0.0     # > 0 enables 5-point RANSAC with this inlier threshold
    ransac_seed: 0               # RANSAC sampling is seeded, so a replayed bag gives the same poses
    min_landmarks: 6             # known landmarks (and inliers) a frame needs
    min_inlier_ratio: 0.5        # inliers / known landmarks below this: no pose
    pixel_noise_px: 1.0          # tracker noise; a fit it cannot explain (chi-square, p < 0.001) gives no pose
    planar_height: 0.0
    # the lens: auto holds a known one (below, or a calibrated camera_info's D) near the focal length it was
    # calibrated at, else estimates k1, k2 on frames whose pixels refute a pinhole; none | known | estimate
    distortion: auto
    intrinsics_mode: adaptive  # adaptive (a still, drifting or steadily zooming lens fused, changes detected) | per_frame | fixed
    camera_info_focal_std: 0.01  # a calibrated camera_info as the running estimate's prior: its focal std (relative)
    camera_info_principal_std_px: 3.0  # and its principal point's
    distortion_model: plumb_bob  # plumb_bob | rational_polynomial | equidistant
    # distortion_coefficients: [-0.28, 0.10, 0.0, 0.0, -0.02]   # CameraInfo's D order; unset: from camera_info
    image_width: 0
    image_height: 0
    diagnostic_updater:
      period: 1.0                # seconds between /diagnostics messages
    landmarks_reliable: false    # true: every frame (bag evaluation); false: sensor-data QoS, latest frames
    landmarks_queue_depth: 5
    # TF and the robot's base (read at start-up; see the README's "With a robot stack")
    publish_tf: true             # false: leave /tf to others (e.g. robot_localization fusing base_pose_with_covariance)
    camera_frame: ""             # the camera optical frame; empty: the landmarks' frame_id
    base_frame: ""               # empty: TF map -> camera; set: base_pose_with_covariance and TF map -> base (or map -> odom)
    odom_frame: ""               # with base_frame: TF map -> odom once odom -> base is on /tf (REP 105)
    transform_tolerance_s: 0.1   # how far odometry may be from an image time (interpolated, never extrapolated further)
    # camera_in_base: [x, y, z, qx, qy, qz, qw]   # the optical frame in base_frame; unset: from /tf_static and /tf
