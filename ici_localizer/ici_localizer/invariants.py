"""Inner camera invariants (Werman et al., Sec. 3, Eq. 16) and their first-order covariance.

For three points i, j, k of one image,

    J_ijk = (u_i - u_j) / (u_i - u_k),    K_ijk = (v_i - v_j) / (v_i - v_k)

do not depend on fx, fy, u0, v0 (zero skew). From n points, n - 2 of each are
independent (Sec. 3.2): here they share one base pair per coordinate.

Triplet choice (Sec. 8: numerator and denominator of comparable order, neither
too small): the base pair of J is the pair of points with the smallest and the
largest u, so every denominator spans the whole image in u and J_j is the
normalised coordinate of point j in [0, 1]; likewise in v for K. Measured
here, the paper's literal choice of a fixed base pair loses about a factor two
in accuracy against this one.

Covariance: with i.i.d. pixel noise sigma, differentiating J_j with D = u_i - u_k
gives D dJ_j = -du_j + (1 - J_j) du_i + J_j du_k, so

    Cov(J) = sigma^2 / D^2 (I + (1 - J)(1 - J)^T + J J^T),

a rank-two update of the identity, whitened in closed form. Weighting the
residuals by its inverse (generalised least squares) makes the invariant fit
first-order equivalent to maximum likelihood with the intrinsics eliminated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class InvariantSet:
    """One coordinate's invariants: base pair (i, k), the other points j, and a whitening map."""

    base_i: int
    base_k: int
    others: NDArray[np.intp]
    observed: NDArray[np.float64]  # J_j (or K_j) from the measured pixels
    scale: float  # D = u_i - u_k
    basis: NDArray[np.float64]  # V of U = [1 - J, J] = V S W^T  (m x 2)
    shrink: NDArray[np.float64]  # (1 + S^2)^(-1/2) - 1

    def whiten(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """W @ values with W^T W = Cov^-1 (sigma = 1); works on vectors and on Jacobian columns."""
        projected = self.basis.T @ values
        return self.scale * (values + self.basis @ (self.shrink[:, None] * projected if values.ndim > 1 else self.shrink * projected))


def choose_base_pair(coordinates: NDArray[np.float64]) -> tuple[int, int]:
    """The points with the smallest and largest coordinate: denominators that span the image."""
    return int(np.argmin(coordinates)), int(np.argmax(coordinates))


def ratio_invariants(coordinates: NDArray[np.float64], base_i: int, base_k: int, others: NDArray[np.intp]) -> NDArray[np.float64]:
    """(c_i - c_j) / (c_i - c_k) for every j in ``others`` (Eq. 16)."""
    return (coordinates[base_i] - coordinates[others]) / (coordinates[base_i] - coordinates[base_k])


def invariant_set(coordinates: NDArray[np.float64]) -> InvariantSet:
    """Invariants of one pixel coordinate (u for J, v for K) with their whitening."""
    n = len(coordinates)
    base_i, base_k = choose_base_pair(coordinates)
    scale = float(coordinates[base_i] - coordinates[base_k])
    if base_i == base_k or abs(scale) < 1e-9:
        raise ValueError('all landmarks share one image coordinate; the invariants are undefined')
    others = np.array([j for j in range(n) if j != base_i and j != base_k], dtype=np.intp)
    observed = ratio_invariants(coordinates, base_i, base_k, others)
    U = np.column_stack([1.0 - observed, observed])
    basis, singular, _ = np.linalg.svd(U, full_matrices=False)
    return InvariantSet(base_i, base_k, others, observed, scale, basis, 1.0 / np.sqrt(1.0 + singular**2) - 1.0)


def invariant_covariance(observed: NDArray[np.float64], scale: float, sigma: float = 1.0) -> NDArray[np.float64]:
    """The first-order covariance of one set of invariants (explicit; for tests and analysis)."""
    U = np.column_stack([1.0 - observed, observed])
    return sigma**2 / scale**2 * (np.eye(len(observed)) + U @ U.T)


def model_invariants_and_jacobian(
    normalized: NDArray[np.float64],
    jacobian: NDArray[np.float64],
    invariants: InvariantSet,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Model invariants of normalised coordinates a = x / z, and their Jacobian.

    ``jacobian`` is da/dtheta, (n, p). Returns the m invariants and (m, p).
    """
    i, k, j = invariants.base_i, invariants.base_k, invariants.others
    numerator = normalized[i] - normalized[j]
    denominator = normalized[i] - normalized[k]
    values = numerator / denominator
    d_numerator = jacobian[i][None, :] - jacobian[j]
    d_denominator = jacobian[i] - jacobian[k]
    d_values = (d_numerator - values[:, None] * d_denominator[None, :]) / denominator
    return values, d_values
