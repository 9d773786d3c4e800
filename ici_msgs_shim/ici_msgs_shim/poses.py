"""Camera poses and intrinsics as geometry_msgs/PoseStamped and sensor_msgs/CameraInfo.

Internally a pose is (R, t) with x_cam = R @ X + t (world to camera). On the
wire, a PoseStamped is the camera optical frame's pose in the map frame: its
position is the camera centre C = -R^T t and its orientation rotates camera
axes into map axes (R^T), quaternion (x, y, z, w) per REP 103.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Camera, Distortion, Intrinsics, quaternion_xyzw_from_rotation, rotation_from_quaternion_xyzw
from ici_geometry.errors import InvalidInput
from ici_msgs_shim.backends import MessageBackend
from ici_msgs_shim.stamps import header, stamp_ns_of


def pose_stamped(
    backend: MessageBackend,
    stamp_ns: int,
    frame_id: str,
    R: NDArray[np.float64],  # noqa: N803
    t: NDArray[np.float64],
) -> Any:
    """PoseStamped of the camera in ``frame_id`` from the world-to-camera (R, t)."""
    center = -np.asarray(R).T @ np.asarray(t)
    qx, qy, qz, qw = quaternion_xyzw_from_rotation(np.asarray(R).T)
    pose = backend.new(
        'geometry_msgs/msg/Pose',
        position=backend.new('geometry_msgs/msg/Point', x=center[0], y=center[1], z=center[2]),
        orientation=backend.new('geometry_msgs/msg/Quaternion', x=qx, y=qy, z=qz, w=qw),
    )
    return backend.new('geometry_msgs/msg/PoseStamped', header=header(backend, stamp_ns, frame_id), pose=pose)


def pose_from_pose_stamped(msg: Any) -> tuple[int, str, NDArray[np.float64], NDArray[np.float64]]:
    """(stamp_ns, frame_id, R, t) with (R, t) world to camera."""
    p, q = msg.pose.position, msg.pose.orientation
    camera_to_world = rotation_from_quaternion_xyzw([q.x, q.y, q.z, q.w])
    R = camera_to_world.T
    t = -R @ np.array([p.x, p.y, p.z])
    return stamp_ns_of(msg.header), str(msg.header.frame_id), R, t


def camera_info(
    backend: MessageBackend,
    stamp_ns: int,
    frame_id: str,
    intrinsics: Intrinsics | None,
    image_size: tuple[int, int],
    distortion: Distortion | None = None,
) -> Any:
    """CameraInfo of a monocular camera: K, the distortion (D = 0, plumb_bob, if None), R = I, P = [K | 0].

    ``intrinsics`` None: an uncalibrated camera, as sensor_msgs/CameraInfo defines it (K, R, P zero).
    P = [K | 0] says the rectified image keeps K (``image_proc`` then undistorts onto the same
    pinhole; camera_calibration may choose a tighter K' there, which a consumer reads from P).
    """
    K = intrinsics.K if intrinsics is not None else np.zeros((3, 3))
    distortion = distortion or Distortion.none()
    width, height = image_size
    return backend.new(
        'sensor_msgs/msg/CameraInfo',
        header=header(backend, stamp_ns, frame_id),
        height=int(height),
        width=int(width),
        distortion_model=distortion.model,
        d=backend.float64_array(np.array(distortion.coefficients)),
        k=backend.float64_array(K.ravel()),
        r=backend.float64_array((np.eye(3) if intrinsics is not None else np.zeros((3, 3))).ravel()),
        p=backend.float64_array(np.hstack([K, np.zeros((3, 1))]).ravel()),
        binning_x=0,
        binning_y=0,
        roi=backend.new(
            'sensor_msgs/msg/RegionOfInterest', x_offset=0, y_offset=0, height=0, width=0, do_rectify=False,
        ),
    )


def is_uncalibrated(msg: Any) -> bool:
    """A CameraInfo whose K is all zero: the camera is not (or no longer) calibrated."""
    return not np.any(np.asarray(msg.k, dtype=np.float64))


def intrinsics_from_camera_info(msg: Any) -> tuple[int, str, Intrinsics, tuple[int, int]]:
    """(stamp_ns, frame_id, intrinsics from K, (width, height)); InvalidInput for an uncalibrated one."""
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    return stamp_ns_of(msg.header), str(msg.header.frame_id), Intrinsics.from_matrix(K), (int(msg.width), int(msg.height))


def image_size_of_camera_info(msg: Any) -> tuple[int, int] | None:
    """(width, height) of any CameraInfo, calibrated or not; None when it leaves them 0."""
    width, height = int(msg.width), int(msg.height)
    return (width, height) if width > 0 and height > 0 else None


def camera_from_camera_info(msg: Any) -> tuple[int, str, Camera]:
    """(stamp_ns, frame_id, the camera of the raw image: K, D and its model, the image size).

    InvalidInput for an uncalibrated CameraInfo (K = 0) and for a distortion model ici does not
    know (``plumb_bob``, ``rational_polynomial``, ``equidistant``; an empty one with no
    coefficients is a pinhole).
    """
    stamp_ns, frame_id, intrinsics, size = intrinsics_from_camera_info(msg)
    model, coefficients = str(msg.distortion_model), tuple(float(v) for v in msg.d)
    if not model and not any(coefficients):
        model = 'plumb_bob'
    return stamp_ns, frame_id, Camera(intrinsics, Distortion(model, coefficients), size if all(size) else None)


def pose_with_covariance_stamped(
    backend: MessageBackend,
    stamp_ns: int,
    frame_id: str,
    R: NDArray[np.float64],  # noqa: N803
    t: NDArray[np.float64],
    covariance: NDArray[np.float64],
) -> Any:
    """PoseWithCovarianceStamped of the camera; ``covariance`` is 6x6 over (x, y, z, rot X, Y, Z).

    The rotation block is about the fixed axes of ``frame_id``, as REP 103 and
    robot_localization expect; it is written row-major into the 36 entries.
    """
    covariance = np.asarray(covariance, dtype=np.float64)
    if covariance.shape != (6, 6):
        raise InvalidInput(f'covariance must be 6x6, got {covariance.shape}')
    stamped = pose_stamped(backend, stamp_ns, frame_id, R, t)
    with_covariance = backend.new(
        'geometry_msgs/msg/PoseWithCovariance', pose=stamped.pose, covariance=backend.float64_array(covariance.ravel()),
    )
    return backend.new('geometry_msgs/msg/PoseWithCovarianceStamped', header=stamped.header, pose=with_covariance)
