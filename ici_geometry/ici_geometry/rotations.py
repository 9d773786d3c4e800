"""Rotations: rotation vectors, ROS quaternions (x, y, z, w) and look-at frames."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ici_geometry.errors import Degenerate, InvalidInput


def cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """a x b for 3-vectors or (n, 3) rows; several times faster than np.cross on small arrays."""
    return np.stack(
        [a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
         a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
         a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]],
        axis=-1,
    )


def hat(w: ArrayLike) -> NDArray[np.float64]:
    """The skew-symmetric matrix [w]x with [w]x v = w x v."""
    x, y, z = np.asarray(w, float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_from_rotvec(rotvec: ArrayLike) -> NDArray[np.float64]:
    """Rodrigues: the rotation by |w| radians about w / |w| (series near zero)."""
    x, y, z = (float(c) for c in np.asarray(rotvec, float).ravel())
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-12:  # sin(t)/t = 1 - t^2/6, (1 - cos t)/t^2 = 1/2 - t^2/24
        s, c = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = math.sqrt(theta2)
        s, c = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
    return np.array([
        [1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y],
        [c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x],
        [c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)],
    ])


def rotvec_from_rotation(R: ArrayLike) -> NDArray[np.float64]:  # noqa: N803
    return Rotation.from_matrix(np.asarray(R, float)).as_rotvec()


def quaternion_xyzw_from_rotation(R: ArrayLike) -> NDArray[np.float64]:  # noqa: N803
    """Unit quaternion in ROS order (x, y, z, w), with w >= 0 so that it is unique.

    Shepperd's method: the component largest in magnitude comes from the diagonal (no
    cancellation), the others from the off-diagonal sums and differences. A tenth of the time of
    scipy's Rotation, which the localizer paid twice per published pose.
    """
    R = np.asarray(R, float)
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    k = int(np.argmax([trace, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        w = 0.5 * math.sqrt(max(1.0 + trace, 0.0))
        s = 0.25 / w
        q = np.array([(R[2, 1] - R[1, 2]) * s, (R[0, 2] - R[2, 0]) * s, (R[1, 0] - R[0, 1]) * s, w])
    elif k == 1:
        x = 0.5 * math.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0))
        s = 0.25 / x
        q = np.array([x, (R[0, 1] + R[1, 0]) * s, (R[0, 2] + R[2, 0]) * s, (R[2, 1] - R[1, 2]) * s])
    elif k == 2:
        y = 0.5 * math.sqrt(max(1.0 - R[0, 0] + R[1, 1] - R[2, 2], 0.0))
        s = 0.25 / y
        q = np.array([(R[0, 1] + R[1, 0]) * s, y, (R[1, 2] + R[2, 1]) * s, (R[0, 2] - R[2, 0]) * s])
    else:
        z = 0.5 * math.sqrt(max(1.0 - R[0, 0] - R[1, 1] + R[2, 2], 0.0))
        s = 0.25 / z
        q = np.array([(R[0, 2] + R[2, 0]) * s, (R[1, 2] + R[2, 1]) * s, z, (R[1, 0] - R[0, 1]) * s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rotation_from_quaternion_xyzw(q: ArrayLike) -> NDArray[np.float64]:
    q = np.asarray(q, float)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        raise InvalidInput(f'a quaternion needs 4 finite components, not all zero; got {q!r}')
    return Rotation.from_quat(q).as_matrix()


def rotation_angle_deg(Ra: ArrayLike, Rb: ArrayLike) -> float:  # noqa: N803
    """Angle of the rotation that takes Rb to Ra, in degrees.

    Through the quaternion (atan2 of its vector and scalar parts), which stays
    accurate near zero where arccos((trace - 1) / 2) loses half the digits.
    """
    relative = np.asarray(Ra, float) @ np.asarray(Rb, float).T
    return float(np.degrees(Rotation.from_matrix(relative).magnitude()))


def look_at(
    camera_center: ArrayLike,
    target: ArrayLike,
    up: ArrayLike = (0.0, 0.0, 1.0),
) -> NDArray[np.float64]:
    """World-to-camera rotation of an optical frame at ``camera_center`` looking at ``target``.

    Optical frame: z along the line of sight, x to the right, y down (so -y is
    as close to ``up`` as the line of sight allows).
    """
    z = np.asarray(target, float) - np.asarray(camera_center, float)
    z /= np.linalg.norm(z)
    x = cross(z, np.asarray(up, float))
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise Degenerate('the line of sight is parallel to the up vector')
    x /= norm
    y = cross(z, x)
    return np.vstack([x, y, z])
