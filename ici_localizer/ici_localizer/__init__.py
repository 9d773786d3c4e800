"""ici_localizer: camera pose from tracked landmarks when the intrinsics are unknown and vary.

The core (this package's modules other than ``node``) is plain numpy/scipy
and imports nothing from ROS. ``estimate_pose`` is the public entry point.
"""

from ici_localizer.pose import PoseEstimate, estimate_pose, required_landmarks

__all__ = ['PoseEstimate', 'estimate_pose', 'required_landmarks']
