# Parameters of the ici_selfcalib node (ros2 run ici_selfcalib ici_selfcalib --ros-args --params-file ...)
ici_selfcalib:
  ros__parameters:
    image_width: 640              # required
    image_height: 480             # required
    camera_name: camera
    output_yaml: ""               # camera_calibration_parsers YAML written on every published update
    min_common_tracks: 30
    keyframe_parallax_px: 20.0
    window_keyframes: 12
    max_relative_std: 0.05        # withhold estimates less certain than 5 %
    refine: true                  # bundle adjustment after the Kruppa stage
    landmarks_reliable: false
    landmarks_queue_depth: 10
    diagnostics_period_s: 1.0
