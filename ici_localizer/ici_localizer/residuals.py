"""The two cost functions of the pose fit, each with its analytic Jacobian.

* :func:`invariant_residuals` - the paper's (Eqs. 38-39): observed minus model
  inner camera invariants, whitened by their covariance (generalised least
  squares). The intrinsics do not appear.
* :func:`reprojection_residuals` - pixels predicted minus observed, jointly
  over pose and the unknown intrinsics: maximum likelihood under Gaussian
  pixel noise. Used for the reduced intrinsics options (where it is what the
  invariants of a smaller group reduce to) and as the benchmark's reference.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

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
