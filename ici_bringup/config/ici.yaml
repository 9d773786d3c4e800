# Both ici nodes: ici-bringup ici_bringup/config/ici.yaml  (or ros2 launch ici_bringup ici.launch.py)
ici_localizer:
  ros__parameters:
    map_file: ""                  # landmark map YAML; empty: the latched landmark_map topic
    motion: general
    unknown_intrinsics: "fx fy u0 v0"
    ransac_threshold_px: 3.0
ici_selfcalib:
  ros__parameters:
    image_width: 640
    image_height: 480
    output_yaml: ""               # e.g. /tmp/camera.yaml for camera_info_manager
    refine: true
