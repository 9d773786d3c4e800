"""The two cost functions of the pose fit, each with its analytic Jacobian.

* :func:`invariant_residuals` - the paper's (Eqs. 38-39): observed minus model
  inner camera invariants, whitened by their covariance (generalised least
  squares). The intrinsics do not appear.
* :func:`reprojection_residuals` - pixels predicted minus observed, jointly
  over pose and the unknown intrinsics: maximum likelihood under Gaussian
  pixel noise. Used for the reduced intrinsics options (where it is what the
  invariants of a smaller group reduce to) and as the benchmark's reference.
* :func:`lens_reprojection_residuals` - the same through a lens (a distortion
  model of :mod:`ici_geometry.distortion`), over the pose, the unknown
  intrinsics and the distortion coefficients that are estimated.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Camera, Intrinsics
from ici_geometry.distortion import Distortion
from ici_localizer.intrinsics import IntrinsicsModel
from ici_localizer.invariants import InvariantSystem
from ici_localizer.motion import CameraState, MotionModel


def invariant_residuals(
    model: MotionModel,
    state: CameraState,
    world: NDArray[np.float64],
    system: InvariantSystem,
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Whitened E_J, E_K (Eq. 38) for all n - 2 triplets of each kind, and d/dtheta."""
    coordinates = model.normalized_coordinates(state, world)
    if coordinates is None:
        return None
    return system.whitened_residuals(*coordinates)


def reprojection_residuals(
    model: MotionModel,
    intrinsics: IntrinsicsModel,
    state: tuple[CameraState, NDArray[np.float64]],
    world: NDArray[np.float64],
    pixels: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Predicted minus observed pixels (u's then v's) over (theta, k)."""
    camera, k = state
    coordinates = model.normalized_coordinates(camera, world)
    if coordinates is None:
        return None
    c, dc = coordinates
    n = len(world)
    fx, fy, u0, v0 = intrinsics.expand @ k + intrinsics.offset
    focal = np.concatenate([np.full(n, fx), np.full(n, fy)])
    residuals = focal * c + np.concatenate([np.full(n, u0), np.full(n, v0)]) - np.concatenate([pixels[:, 0], pixels[:, 1]])
    d_full = np.zeros((2 * n, 4))  # d(u, v)/d(fx, fy, u0, v0)
    d_full[:n, 0], d_full[:n, 2] = c[:n], 1.0
    d_full[n:, 1], d_full[n:, 3] = c[n:], 1.0
    jacobian = np.hstack([focal[:, None] * dc, d_full @ intrinsics.expand])
    return residuals, jacobian


def lens_reprojection_residuals(
    model: MotionModel,
    intrinsics: IntrinsicsModel,
    distortion: Distortion,
    free: tuple[int, ...],
    state: tuple[CameraState, NDArray[np.float64], NDArray[np.float64]],
    world: NDArray[np.float64],
    pixels: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Predicted minus observed pixels (u's then v's) through a lens, over (theta, k, d).

    ``distortion`` gives the model and the coefficients held fixed; ``free`` the indices (in its
    coefficient order) of those estimated, whose current values are ``d``. The pinhole's
    normalised coordinates are distorted (:meth:`~ici_geometry.distortion.Distortion.jacobians`),
    then scaled and shifted by the intrinsics.
    """
    camera, k, d = state
    coordinates = model.normalized_coordinates(camera, world)
    if coordinates is None:
        return None
    c, dc = coordinates
    n = len(world)
    values = list(distortion.coefficients)
    for index, value in zip(free, d):
        values[index] = float(value)
    lens = Distortion(distortion.model, tuple(values))
    distorted, d_xy, d_coefficients = lens.jacobians(np.stack([c[:n], c[n:]], axis=1))
    fx, fy, u0, v0 = intrinsics.expand @ k + intrinsics.offset
    residuals = np.concatenate([fx * distorted[:, 0] + u0 - pixels[:, 0], fy * distorted[:, 1] + v0 - pixels[:, 1]])
    # d(x', y')/dtheta = d_xy @ d(x, y)/dtheta, per point
    dx, dy = dc[:n], dc[n:]
    d_theta = np.vstack([fx * (d_xy[:, 0, 0, None] * dx + d_xy[:, 0, 1, None] * dy),
                         fy * (d_xy[:, 1, 0, None] * dx + d_xy[:, 1, 1, None] * dy)])
    d_full = np.zeros((2 * n, 4))  # d(u, v)/d(fx, fy, u0, v0)
    d_full[:n, 0], d_full[:n, 2] = distorted[:, 0], 1.0
    d_full[n:, 1], d_full[n:, 3] = distorted[:, 1], 1.0
    d_lens = np.vstack([fx * d_coefficients[:, 0, list(free)], fy * d_coefficients[:, 1, list(free)]])
    return residuals, np.hstack([d_theta, d_full @ intrinsics.expand, d_lens])


def landmark_whitened_costs(
    R: NDArray[np.float64],  # noqa: N803
    t: NDArray[np.float64],
    camera: Camera | Intrinsics,
    world: NDArray[np.float64],
    pixels: NDArray[np.float64],
    covariances: NDArray[np.float64],
    sigma_px: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per landmark, r^T C^-1 r with C = sigma^2 I + J Cov(X) J^T (J = d pixel / d X), and tr C / (2 sigma^2).

    The reprojection residual r whitened by the pixel noise and by the landmark's own uncertainty
    (a triangulated or learned landmark, Sec. 5.1): chi-square with 2 degrees per landmark, less the
    fit's unknowns, if the model holds. The second value is how much the landmark inflates the noise.
    ``camera``: the frame's camera (through its lens), or its pinhole intrinsics.
    """
    lens = camera if isinstance(camera, Camera) else Camera(camera)
    projected, d_point, _ = lens.projection(world @ R.T + t)
    residuals = projected - pixels
    jac = d_point @ R
    total = sigma_px**2 * np.eye(2) + np.matmul(np.matmul(jac, covariances), jac.transpose(0, 2, 1))
    costs = np.einsum('na,nab,nb->n', residuals, np.linalg.inv(total), residuals)
    return costs, np.trace(total, axis1=1, axis2=2) / (2 * sigma_px**2)
