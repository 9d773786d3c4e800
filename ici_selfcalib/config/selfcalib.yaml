# Parameters of the ici_selfcalib node (ros2 run ici_selfcalib ici_selfcalib --ros-args --params-file ...)
ici_selfcalib:
  ros__parameters:
    source: landmarks             # 'landmarks' (tracked points, PointCloud2 id,u,v) or 'image' (sensor_msgs/Image)
    image_width: 640              # required for landmarks; for images taken from the first image
    image_height: 480
    camera_name: camera
    output_yaml: ""               # camera_calibration_parsers YAML written on every published update
    min_common_tracks: 30         # tracks (or matches) a keyframe shares with the last
    keyframe_parallax_px: 20.0    # median motion of those since the last keyframe
    window_keyframes: 12
    max_tracks_per_frame: 2000    # a fixed subsample beyond: memory and time stay bounded
    max_relative_std: 0.05        # withhold estimates less certain than 5 %
    max_focal_variation: 0.02     # refuse when per-keyframe focal lengths differ more (a zoom): use ici_localizer
    refine: true                  # bundle adjustment after the Kruppa stage
    features: sift                # image source: sift or orb
    max_features: 4000
    match_ratio: 0.8              # Lowe's ratio test
    landmarks_reliable: false
    landmarks_queue_depth: 10
    image_reliable: true          # big images need it (best effort loses most above ~0.5 MB); false for a best-effort driver
    image_queue_depth: 5
    diagnostic_updater:
      period: 1.0
