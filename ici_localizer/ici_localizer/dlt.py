"""Direct linear transform: P from world-pixel correspondences, with Hartley normalisation.

Both normalisations are similarities (isotropic scale and shift), so a
zero-skew camera stays zero-skew in the normalised frames; the 5-point solver
relies on that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dsyevd

from ici_geometry import decompose_projection
from ici_geometry.errors import Degenerate, InvalidInput


@dataclass(frozen=True)
class NormalizedDLT:
    matrix: NDArray[np.float64]  # (2n, 12): A p = 0 for p = vec(P_normalised), row-major
    pixels_from_normalized: NDArray[np.float64]  # T^-1 (3x3)
    normalized_from_world: NDArray[np.float64]  # U (4x4)

    def projection(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Un-normalised P = T^-1 P_n U for a null vector p of the normalised system."""
        return self.pixels_from_normalized @ p.reshape(3, 4) @ self.normalized_from_world


def normalized_dlt(world: NDArray[np.float64], pixels: NDArray[np.float64]) -> NormalizedDLT:
    n = len(world)
    world_centre, pixel_centre = world.mean(axis=0), pixels.mean(axis=0)
    X = np.ones((n, 4))
    X[:, :3] = world - world_centre
    x = pixels - pixel_centre
    world_scale = math.sqrt(float(np.einsum('ij,ij->', X[:, :3], X[:, :3])) / n)  # RMS distance to the centroid
    pixel_scale = math.sqrt(float(np.einsum('ij,ij->', x, x)) / n)
    if world_scale < 1e-12 or pixel_scale < 1e-12:
        raise Degenerate('all points coincide')
    X[:, :3] /= world_scale
    x /= pixel_scale
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = X
    A[1::2, 4:8] = X
    A[:, 8:12] = -x.reshape(-1, 1) * np.repeat(X, 2, axis=0)  # rows alternate u, v
    T_inv = np.array([[pixel_scale, 0, pixel_centre[0]], [0, pixel_scale, pixel_centre[1]], [0, 0, 1.0]])
    U = np.zeros((4, 4))
    U[:3, :3] = np.eye(3) / world_scale
    U[:3, 3] = -world_centre / world_scale
    U[3, 3] = 1.0
    return NormalizedDLT(A, T_inv, U)


def dlt_projection(world: NDArray[np.float64], pixels: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares P (3x4) from n >= 6 correspondences in general position (not coplanar)."""
    if len(world) < 6:
        raise InvalidInput(f'the DLT needs at least 6 landmarks, got {len(world)}')
    system = normalized_dlt(world, pixels)
    # the null vector from the 12x12 normal matrix (LAPACK syevd): after Hartley normalisation its
    # squared conditioning is harmless for a starting point, and it is twice as fast as an SVD here
    eigenvalues, eigenvectors, info = dsyevd(system.matrix.T @ system.matrix)
    if info != 0 or eigenvalues[1] < 1e-18 * eigenvalues[-1]:
        raise Degenerate('degenerate landmark configuration for the DLT (coplanar or collinear points)')
    return system.projection(eigenvectors[:, 0])


def dlt_pose(world: NDArray[np.float64], pixels: NDArray[np.float64]):
    """(K, R, t) of the DLT camera by RQ decomposition; K may have a little skew."""
    return decompose_projection(dlt_projection(world, pixels))
