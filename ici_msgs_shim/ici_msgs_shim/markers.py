"""visualization_msgs markers for RViz and Foxglove: the landmark map by state, and the camera's frustum.

Live outputs only, so built as rclpy messages (a Marker has some twenty fields; nothing records them).

* :func:`landmark_markers` - a MarkerArray of two SPHERE_LISTs in the map frame: ``surveyed``
  landmarks (exact: no covariance) in blue and ``learned`` ones (with a covariance) in orange,
  each sphere 1 % of the map's extent across.
* :func:`frustum_marker` - a LINE_LIST: the camera centre joined to the four image corners
  back-projected through the frame's own camera (intrinsics and lens: a barrel lens sees wider
  than its K alone says) to ``depth`` (camera optical frame: z forward), and the corners joined;
  drawn in the map frame, so it needs no TF.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Camera, Intrinsics
from ici_msgs_shim.backends import rclpy_message_class
from ici_msgs_shim.landmark_map import LandmarkMap
from ici_msgs_shim.stamps import header

SURVEYED_RGBA = (0.2, 0.55, 1.0, 1.0)
LEARNED_RGBA = (1.0, 0.55, 0.1, 1.0)
FRUSTUM_RGBA = (0.1, 0.85, 0.3, 1.0)
SPHERE_LIST, LINE_LIST, ADD = 7, 5, 0  # visualization_msgs/Marker constants


def _marker(stamp_ns: int, frame_id: str, namespace: str, kind: int, size: float, rgba, points: NDArray[np.float64]) -> Any:
    from ici_msgs_shim.backends import RclpyBackend

    backend = RclpyBackend()
    point, color = rclpy_message_class('geometry_msgs/msg/Point'), rclpy_message_class('std_msgs/msg/ColorRGBA')
    marker = rclpy_message_class('visualization_msgs/msg/Marker')()
    marker.header = header(backend, stamp_ns, frame_id)
    marker.ns, marker.id, marker.type, marker.action = namespace, 0, kind, ADD
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = marker.scale.z = float(size)
    marker.color = color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    marker.points = [point(x=float(x), y=float(y), z=float(z)) for x, y, z in np.asarray(points, dtype=float).reshape(-1, 3)]
    return marker


def landmark_markers(stamp_ns: int, landmark_map: LandmarkMap) -> Any:
    """MarkerArray: surveyed and learned landmarks of ``landmark_map``, in its frame."""
    points = landmark_map.points
    learned = (np.any(landmark_map.covariances.reshape(len(points), -1) != 0, axis=1)
               if landmark_map.covariances is not None else np.zeros(len(points), dtype=bool))
    extent = float(np.ptp(points, axis=0).max()) if len(points) > 1 else 1.0
    size = max(0.01 * extent, 1e-6)
    array = rclpy_message_class('visualization_msgs/msg/MarkerArray')()
    array.markers = [
        _marker(stamp_ns, landmark_map.frame_id, 'surveyed', SPHERE_LIST, size, SURVEYED_RGBA, points[~learned]),
        _marker(stamp_ns, landmark_map.frame_id, 'learned', SPHERE_LIST, size, LEARNED_RGBA, points[learned]),
    ]
    return array


def frustum_corners(R: NDArray[np.float64], t: NDArray[np.float64], camera: Camera | Intrinsics,  # noqa: N803
                    image_size: tuple[int, int], depth: float) -> NDArray[np.float64]:
    """The image corners back-projected to ``depth`` along the optical axis, in the world frame (4, 3).

    A corner beyond the lens model's valid radius is drawn at that radius, in its direction."""
    camera = camera if isinstance(camera, Camera) else Camera(camera)
    width, height = image_size
    pixels = np.array([[0.0, 0.0], [width - 1.0, 0.0], [width - 1.0, height - 1.0], [0.0, height - 1.0]])
    xy, valid = camera.normalized(pixels)
    if not np.all(valid):
        pinhole, _ = Camera(camera.intrinsics).normalized(pixels)
        limit = camera.distortion.max_radius()
        xy[~valid] = pinhole[~valid] * (limit / np.linalg.norm(pinhole[~valid], axis=1))[:, None]
    rays = np.column_stack([xy, np.ones(4)]) * depth  # camera frame, z = depth
    return rays @ np.asarray(R) + (-np.asarray(R).T @ np.asarray(t))  # R^T x + C


def frustum_marker(stamp_ns: int, frame_id: str, R: NDArray[np.float64], t: NDArray[np.float64],  # noqa: N803
                   camera: Camera | Intrinsics, image_size: tuple[int, int], depth: float) -> Any:
    """Marker (LINE_LIST) of the camera's field of view to ``depth``, in ``frame_id`` (the map's)."""
    centre = -np.asarray(R).T @ np.asarray(t)
    corners = frustum_corners(R, t, camera, image_size, depth)
    segments = [point for corner in corners for point in (centre, corner)]
    segments += [point for k in range(4) for point in (corners[k], corners[(k + 1) % 4])]
    return _marker(stamp_ns, frame_id, 'camera', LINE_LIST, 0.02 * depth, FRUSTUM_RGBA, np.array(segments))
