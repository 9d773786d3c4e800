"""Direct linear transform: P from world-pixel correspondences, with Hartley normalisation.

Both normalisations are similarities (isotropic scale and shift), so a
zero-skew camera stays zero-skew in the normalised frames; the 5-point solver
relies on that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry import decompose_projection


@dataclass(frozen=True)
class NormalizedDLT:
    matrix: NDArray[np.float64]  # (2n, 12): A p = 0 for p = vec(P_normalised), row-major
    pixels_from_normalized: NDArray[np.float64]  # T^-1 (3x3)
    normalized_from_world: NDArray[np.float64]  # U (4x4)

    def projection(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Un-normalised P = T^-1 P_n U for a null vector p of the normalised system."""
        return self.pixels_from_normalized @ p.reshape(3, 4) @ self.normalized_from_world


def _similarity(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    centre = points.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((points - centre) ** 2, axis=1))))
    if scale < 1e-12:
        raise ValueError('all points coincide')
    return centre, scale


def normalized_dlt(world: NDArray[np.float64], pixels: NDArray[np.float64]) -> NormalizedDLT:
    world_centre, world_scale = _similarity(world)
    pixel_centre, pixel_scale = _similarity(pixels)
    X = np.column_stack([(world - world_centre) / world_scale, np.ones(len(world))])
    x = (pixels - pixel_centre) / pixel_scale
    n = len(world)
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = X
    A[0::2, 8:12] = -x[:, :1] * X
    A[1::2, 4:8] = X
    A[1::2, 8:12] = -x[:, 1:2] * X
    T_inv = np.array([[pixel_scale, 0, pixel_centre[0]], [0, pixel_scale, pixel_centre[1]], [0, 0, 1.0]])
    U = np.eye(4)
    U[:3, :3] /= world_scale
    U[:3, 3] = -world_centre / world_scale
    return NormalizedDLT(A, T_inv, U)


def dlt_projection(world: NDArray[np.float64], pixels: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares P (3x4) from n >= 6 correspondences in general position (not coplanar)."""
    if len(world) < 6:
        raise ValueError(f'the DLT needs at least 6 landmarks, got {len(world)}')
    system = normalized_dlt(world, pixels)
    _, singular, vt = np.linalg.svd(system.matrix, full_matrices=False)
    if singular[10] < 1e-9 * singular[0]:
        raise ValueError('degenerate landmark configuration for the DLT (coplanar or collinear points)')
    return system.projection(vt[11])


def dlt_pose(world: NDArray[np.float64], pixels: NDArray[np.float64]):
    """(K, R, t) of the DLT camera by RQ decomposition; K may have a little skew."""
    return decompose_projection(dlt_projection(world, pixels))
