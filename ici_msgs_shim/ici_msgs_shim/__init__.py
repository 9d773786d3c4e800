"""The wire contract of ici: how observations, maps and results travel in standard ROS 2 messages.

Only this package knows message layouts. Every conversion is written once and
works with both live rclpy messages (:class:`RclpyBackend`) and rosbags
typestore messages (:class:`RosbagsBackend`, ROS 2 Jazzy). Importing it does
not import rclpy.
"""

from ici_msgs_shim.backends import MessageBackend, RclpyBackend, RosbagsBackend, jazzy_typestore
from ici_msgs_shim.landmark_map import (
    LandmarkMap,
    combined_map,
    landmark_map_from_cloud,
    landmark_map_to_cloud,
    load_landmark_map,
    save_landmark_map,
)
from ici_msgs_shim.layout import MAP_LAYOUT, OBSERVATION_LAYOUT, LayoutError
from ici_msgs_shim.observations import Observations, observations_from_cloud, observations_to_cloud
from ici_msgs_shim.poses import (
    camera_from_camera_info,
    camera_info,
    image_size_of_camera_info,
    intrinsics_from_camera_info,
    pose_from_pose_stamped,
    pose_stamped,
)

__all__ = [
    'MAP_LAYOUT',
    'OBSERVATION_LAYOUT',
    'LandmarkMap',
    'LayoutError',
    'MessageBackend',
    'Observations',
    'RclpyBackend',
    'RosbagsBackend',
    'camera_from_camera_info',
    'camera_info',
    'combined_map',
    'image_size_of_camera_info',
    'intrinsics_from_camera_info',
    'jazzy_typestore',
    'landmark_map_from_cloud',
    'landmark_map_to_cloud',
    'load_landmark_map',
    'observations_from_cloud',
    'observations_to_cloud',
    'pose_from_pose_stamped',
    'pose_stamped',
    'save_landmark_map',
]
