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
from ici_localizer.invariants import InvariantSet, model_invariants_and_jacobian
from ici_localizer.motion import CameraState, MotionModel

MIN_DEPTH = 1e-9


def normalized_coordinates(
    model: MotionModel, state: CameraState, world: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
    """a = x/z, b = y/z and their Jacobians (n, p); None if a landmark is not in front."""
    xc, jac = model.camera_points(state, world)
    z = xc[:, 2]
    if np.any(z <= MIN_DEPTH):
        return None
    a, b = xc[:, 0] / z, xc[:, 1] / z
    da = (jac[0] - a[:, None] * jac[2]) / z[:, None]
    db = (jac[1] - b[:, None] * jac[2]) / z[:, None]
    return a, b, da, db


def invariant_residuals(
    model: MotionModel,
    state: CameraState,
    world: NDArray[np.float64],
    sets: tuple[InvariantSet, InvariantSet],
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Whitened E_J, E_K (Eq. 38) for all n - 2 triplets of each kind, and d/dtheta."""
    coordinates = normalized_coordinates(model, state, world)
    if coordinates is None:
        return None
    a, b, da, db = coordinates
    j_set, k_set = sets
    j_model, dj = model_invariants_and_jacobian(a, da, j_set)
    k_model, dk = model_invariants_and_jacobian(b, db, k_set)
    residuals = np.concatenate([j_set.whiten(j_set.observed - j_model), k_set.whiten(k_set.observed - k_model)])
    jacobian = -np.vstack([j_set.whiten(dj), k_set.whiten(dk)])
    return residuals, jacobian


def reprojection_residuals(
    model: MotionModel,
    intrinsics: IntrinsicsModel,
    state: tuple[CameraState, NDArray[np.float64]],
    world: NDArray[np.float64],
    pixels: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Predicted minus observed pixels (u's then v's) over (theta, k)."""
    camera, k = state
    coordinates = normalized_coordinates(model, camera, world)
    if coordinates is None:
        return None
    a, b, da, db = coordinates
    fx, fy, u0, v0 = intrinsics.expand @ k + intrinsics.offset
    n = len(a)
    residuals = np.concatenate([fx * a + u0 - pixels[:, 0], fy * b + v0 - pixels[:, 1]])
    d_full = np.zeros((2 * n, 4))  # d(u, v)/d(fx, fy, u0, v0)
    d_full[:n, 0], d_full[:n, 2] = a, 1.0
    d_full[n:, 1], d_full[n:, 3] = b, 1.0
    jacobian = np.hstack([np.vstack([fx * da, fy * db]), d_full @ intrinsics.expand])
    return residuals, jacobian
