"""Topic and frame names of the wire contract, and the QoS each topic is offered with."""

from __future__ import annotations

from ici_msgs_shim.qos import LATCHED, RELIABLE, QosSpec

LANDMARKS = '/landmarks'  # sensor_msgs/PointCloud2 (id, u, v), one per image
LANDMARK_MAP = '/landmark_map'  # sensor_msgs/PointCloud2 (id, x, y, z), latched
GROUND_TRUTH_POSE = '/ground_truth/pose'  # geometry_msgs/PoseStamped, camera in map
GROUND_TRUTH_CAMERA_INFO = '/ground_truth/camera_info'  # sensor_msgs/CameraInfo per image
IMAGE = '/image'  # sensor_msgs/Image (mono8, rgb8, bgr8): image bags, for self-calibration

MAP_FRAME = 'map'
CAMERA_FRAME = 'camera_optical_frame'

POINT_CLOUD2 = 'sensor_msgs/msg/PointCloud2'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
IMAGE_MSG = 'sensor_msgs/msg/Image'

# (type, offered QoS) of every topic a recorded ici bag carries. A tracker's
# observations are offered reliably so that both reliable and sensor-data
# (best-effort) subscribers match; the map is latched for late joiners.
BAG_TOPICS: dict[str, tuple[str, QosSpec]] = {
    LANDMARK_MAP: (POINT_CLOUD2, LATCHED),
    LANDMARKS: (POINT_CLOUD2, RELIABLE),
    GROUND_TRUTH_POSE: (POSE_STAMPED, RELIABLE),
    GROUND_TRUTH_CAMERA_INFO: (CAMERA_INFO, RELIABLE),
}
