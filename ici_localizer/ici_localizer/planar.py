"""Pose from coplanar landmarks through the homography of their plane (a wall, a floor, a board).

The image of a plane is a homography, x ~ H (x_p, y_p, 1) for plane
coordinates (x_p, y_p), with H ~ K [r1 r2 t] (Zhang 2000, Sec. 2). Its 8
degrees of freedom are all one view of a plane tells: the pose takes 6, so 2
constraints remain for the intrinsics, from r1 . r2 = 0 and |r1| = |r2|:

* ``'none'`` (K known): the pose follows from K^-1 H directly;
* ``'f'`` (square pixels, known principal point): with H' the homography in
  pixels centred on the principal point, columns a, b, both constraints are
  linear in f^2,

      a1 b1 + a2 b2 + f^2 a3 b3 = 0,    a1^2 + a2^2 - b1^2 - b2^2 + f^2 (a3^2 - b3^2) = 0,

  solved together in least squares; f is unobservable when the plane is
  parallel to the image (a3 = b3 = 0), which is refused;
* ``'f u0 v0'`` and ``'fx fy u0 v0'`` have 3 and 4 unknown intrinsics, more
  than the 2 constraints: one view of a plane cannot fix them (refused in
  :func:`ici_localizer.pose.estimate_pose`).

Four points fix H exactly, so :func:`planar_pose` on four landmarks is the
minimal solver RANSAC draws for 'f' on a plane.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Intrinsics
from ici_geometry.errors import Degenerate, NoSolution
from ici_localizer.minimal import CameraSolution

MAX_FOCAL_OVER_SPREAD = 100.0  # f at most 100x the landmarks' image spread (they would span 0.6 deg)
MIN_TILT = math.radians(2.0)  # a plane closer to parallel to the image leaves f unobservable (error ~ noise / tilt)


def plane_frame(world: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(centroid, E): E's columns are two in-plane axes and the normal, a rotation (det +1)."""
    centre = world.mean(axis=0)
    _, _, vt = np.linalg.svd(world - centre)
    E = vt.T.copy()
    if np.linalg.det(E) < 0:
        E[:, 2] = -E[:, 2]
    return centre, E


def homography(plane_xy: NDArray[np.float64], image_xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """H with image ~ H (plane, 1), by the normalised DLT (n >= 4; exact for n = 4)."""
    def normalizer(points):
        centre = points.mean(axis=0)
        scale = math.sqrt(2.0) / max(float(np.sqrt(np.mean(np.sum((points - centre) ** 2, axis=1)))), 1e-300)
        return np.array([[scale, 0, -scale * centre[0]], [0, scale, -scale * centre[1]], [0, 0, 1.0]])

    Tp, Ti = normalizer(plane_xy), normalizer(image_xy)
    p = plane_xy @ Tp[:2, :2].T + Tp[:2, 2]
    q = image_xy @ Ti[:2, :2].T + Ti[:2, 2]
    n = len(p)
    A = np.zeros((2 * n, 9))
    ones = np.ones(n)
    P = np.column_stack([p, ones])
    A[0::2, 0:3] = P
    A[0::2, 6:9] = -q[:, :1] * P
    A[1::2, 3:6] = P
    A[1::2, 6:9] = -q[:, 1:] * P
    _, singular, vt = np.linalg.svd(A)
    if len(singular) >= 8 and singular[7] < 1e-9 * singular[0]:
        raise Degenerate('degenerate landmark configuration for the homography (three of four points collinear)')
    H = np.linalg.solve(Ti, vt[-1].reshape(3, 3) @ Tp)
    return H / np.linalg.norm(H)


def focal_from_homography(H_centred: NDArray[np.float64]) -> float:  # noqa: N803
    """f from a homography in pixels centred on the principal point (square pixels, zero skew).

    The pixels are expected scaled by their RMS radius about the principal point, so f comes out in
    those units, and a real camera's f is below MAX_FOCAL_OVER_SPREAD.
    """
    a, b = H_centred[:, 0], H_centred[:, 1]
    coefficients = np.array([a[2] * b[2], a[2] ** 2 - b[2] ** 2])
    constants = np.array([a[0] * b[0] + a[1] * b[1], a[0] ** 2 + a[1] ** 2 - b[0] ** 2 - b[1] ** 2])
    def tilt(f2: float) -> float:
        """sin of the angle between the plane and the image: |(r1_z, r2_z)| for the unit r1, r2 this f^2 gives."""
        in_image = (a[0] ** 2 + a[1] ** 2 + b[0] ** 2 + b[1] ** 2) / f2
        return math.sqrt(2.0 * (a[2] ** 2 + b[2] ** 2) / (in_image + a[2] ** 2 + b[2] ** 2))

    def parallel(angle: float) -> Degenerate:
        return Degenerate(f'the plane is {math.degrees(math.asin(min(angle, 1.0))):.1f} deg from parallel to the image '
                          f'(need {math.degrees(MIN_TILT):.0f}): its view does not fix the focal length')

    squared = float(coefficients @ coefficients)
    if not (math.isfinite(squared) and squared > 0.0):
        raise parallel(0.0)
    f2 = -float(coefficients @ constants) / squared
    if not f2 > 0:
        # near-parallel, the sign of f^2 is rounding noise: it is the parallel plane if even the largest
        # focal length considered leaves it within MIN_TILT (the tilt grows with f)
        if (largest := tilt(MAX_FOCAL_OVER_SPREAD**2)) < MIN_TILT:
            raise parallel(largest)
        raise NoSolution('the homography implies no real focal length (f^2 <= 0)')
    if (angle := tilt(f2)) < MIN_TILT:
        raise parallel(angle)
    return math.sqrt(f2)


def pose_from_homography(H: NDArray[np.float64], K: NDArray[np.float64]):  # noqa: N803
    """(R_plane, t) with K^-1 H ~ [r1 r2 t], the plane in front of the camera (t_z > 0)."""
    M = np.linalg.solve(K, H)
    scale = 0.5 * (np.linalg.norm(M[:, 0]) + np.linalg.norm(M[:, 1]))
    if not scale > 0:
        raise NoSolution('the homography has a zero column')
    M = M / scale
    if M[2, 2] < 0:  # the plane's origin (the landmarks' centroid) must be in front of the camera
        M = -M
    r1, r2 = M[:, 0], M[:, 1]
    U, _, Vt = np.linalg.svd(np.column_stack([r1, r2, np.cross(r1, r2)]))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return R, M[:, 2]


def planar_pose(world: NDArray[np.float64], pixels: NDArray[np.float64], intrinsics: Intrinsics | None = None,
                principal_point: tuple[float, float] | None = None) -> CameraSolution:
    """Pose (and, with ``principal_point`` only, the focal length) of a camera viewing coplanar landmarks.

    Give either the camera's ``intrinsics`` ('none') or its ``principal_point`` (square pixels, 'f').
    Raises Degenerate (collinear points, a plane parallel to the image for 'f') or NoSolution.
    """
    centre, E = plane_frame(world)
    plane_xy = (world - centre) @ E[:, :2]
    if intrinsics is None:
        u0, v0 = principal_point
        centred = pixels - [u0, v0]
        spread = max(float(np.sqrt(np.mean(np.sum(centred**2, axis=1)))), 1e-300)  # RMS radius about the principal point
        f = spread * focal_from_homography(homography(plane_xy, centred / spread))
        intrinsics = Intrinsics(f, f, u0, v0)
    K = intrinsics.K
    H = homography(plane_xy, pixels)
    R_plane, t_plane = pose_from_homography(H, K)
    # x_cam = R_plane (E^T (X - centre)) + t_plane
    R = R_plane @ E.T
    t = t_plane - R @ centre
    if np.any(world @ R[2] + t[2] <= 0):
        raise NoSolution('the homography puts landmarks behind the camera')
    return CameraSolution(R, t, intrinsics)
