"""ici_localizer: camera pose from tracked landmarks when the intrinsics are unknown and vary.

The core (this package's modules other than ``node``) is plain numpy/scipy
and imports nothing from ROS. ``estimate_pose`` (Sec. 4) is the public entry point; beyond the map,
``triangulate_known_motion`` (Sec. 5.1), ``interpolate_pose`` (5.2) and ``interpolate_invariants`` (5.3), ``planar_motion_and_structure`` (6.1) and ``pose_and_structure`` (6.2, with ``IntrinsicsPriors``).
"""

from ici_localizer.interpolation import PredictedImage, interpolate_invariants, interpolate_pose
from ici_localizer.intrinsics_priors import IntrinsicsPriors
from ici_localizer.planar_structure import PlanarMotionStructure, planar_motion_and_structure
from ici_localizer.pose import PoseEstimate, estimate_pose, required_landmarks
from ici_localizer.pose_and_structure import Reconstruction, pose_and_structure
from ici_localizer.structure import Landmark, Triangulation, triangulate_known_motion

__all__ = [
    'IntrinsicsPriors',
    'Landmark',
    'PlanarMotionStructure',
    'PoseEstimate',
    'PredictedImage',
    'Reconstruction',
    'Triangulation',
    'estimate_pose',
    'interpolate_invariants',
    'interpolate_pose',
    'planar_motion_and_structure',
    'pose_and_structure',
    'required_landmarks',
    'triangulate_known_motion',
]
