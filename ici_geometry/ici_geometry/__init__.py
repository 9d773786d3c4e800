"""ROS-free geometry shared by every ici package.

Conventions (the README's Architecture section; every package follows them):

* a pose is ``(R, t)`` mapping world to camera, ``x_cam = R @ X + t``;
* the camera frame is the ROS optical frame: x right, y down, z forward;
* pixels have their origin at the centre of the top-left pixel, u right, v down;
* ``K = [[fx, s, u0], [0, fy, v0], [0, 0, 1]]`` with zero skew ``s`` unless stated.

Failures raise the types of :mod:`ici_geometry.errors` (all ValueError).
"""

from ici_geometry.camera import (
    Camera,
    CameraKnowledge,
    Intrinsics,
    decompose_projection,
    implausibility,
    project,
    projection_matrix,
)
from ici_geometry.distortion import Distortion
from ici_geometry.errors import Degenerate, IciError, InvalidInput, NoSolution, Refuted
from ici_geometry.rotations import (
    look_at,
    quaternion_xyzw_from_rotation,
    rotation_angle_deg,
    rotation_from_quaternion_xyzw,
    rotation_from_rotvec,
    rotvec_from_rotation,
)

__all__ = [
    'Camera',
    'CameraKnowledge',
    'Distortion',
    'Degenerate',
    'IciError',
    'Intrinsics',
    'InvalidInput',
    'NoSolution',
    'Refuted',
    'decompose_projection',
    'implausibility',
    'look_at',
    'project',
    'projection_matrix',
    'quaternion_xyzw_from_rotation',
    'rotation_angle_deg',
    'rotation_from_quaternion_xyzw',
    'rotation_from_rotvec',
    'rotvec_from_rotation',
]
