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

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import Degenerate


@dataclass(frozen=True)
class InvariantSet:
    """One coordinate's invariants: base pair (i, k), the other points j, and a whitening map."""

    base_i: int
    base_k: int
    others: NDArray[np.intp]
    observed: NDArray[np.float64]  # J_j (or K_j) from the measured pixels
    scale: float  # D = u_i - u_k
    basis: NDArray[np.float64]  # V (m x 2), orthonormal columns spanning U = [1 - J, J]
    shrink: NDArray[np.float64]  # (1 + l)^(-1/2) - 1 for the eigenvalues l of U^T U

    @property
    def whitening(self) -> NDArray[np.float64]:
        """W = D (I + V diag(shrink) V^T), W^T W = Cov(J)^-1 for sigma = 1 (explicit, for tests)."""
        return self.scale * (np.eye(len(self.observed)) + (self.basis * self.shrink) @ self.basis.T)


def choose_base_pair(coordinates: NDArray[np.float64]) -> tuple[int, int]:
    """The points with the smallest and largest coordinate: denominators that span the image."""
    return int(np.argmin(coordinates)), int(np.argmax(coordinates))


def ratio_invariants(coordinates: NDArray[np.float64], base_i: int, base_k: int, others: NDArray[np.intp]) -> NDArray[np.float64]:
    """(c_i - c_j) / (c_i - c_k) for every j in ``others`` (Eq. 16)."""
    return (coordinates[base_i] - coordinates[others]) / (coordinates[base_i] - coordinates[base_k])


def invariant_set(coordinates: NDArray[np.float64], literal: bool = False) -> InvariantSet:
    """Invariants of one pixel coordinate (u for J, v for K) with their whitening.

    ``literal=True`` is the paper's choice, kept for comparison: the first two
    landmarks as the base pair, residuals unweighted (Eqs. 38-39).
    """
    n = len(coordinates)
    base_i, base_k = (0, 1) if literal else choose_base_pair(coordinates)
    scale = float(coordinates[base_i] - coordinates[base_k])
    if base_i == base_k or abs(scale) < 1e-9:
        raise Degenerate('all landmarks share one image coordinate; the invariants are undefined')
    keep = np.ones(n, dtype=bool)
    keep[[base_i, base_k]] = False
    others = np.flatnonzero(keep)
    observed = ratio_invariants(coordinates, base_i, base_k, others)
    if literal:
        return InvariantSet(base_i, base_k, others, observed, 1.0, np.zeros((len(others), 2)), np.zeros(2))
    basis, shrink = _inverse_sqrt_identity_plus_gram(observed)
    return InvariantSet(base_i, base_k, others, observed, scale, basis, shrink)


def _inverse_sqrt_identity_plus_gram(observed: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(I + U U^T)^(-1/2) = I + V diag(shrink) V^T for U = [1 - J, J], via the 2x2 eigenproblem of U^T U.

    With U^T U = E diag(l) E^T, the columns of V = U E diag(l)^(-1/2) are
    orthonormal and U U^T = V diag(l) V^T, so shrink = (1 + l)^(-1/2) - 1. A
    zero eigenvalue (U of rank one) contributes nothing.
    """
    p, q = 1.0 - observed, observed
    g11, g12, g22 = float(p @ p), float(p @ q), float(q @ q)
    half_trace, half_gap = (g11 + g22) / 2.0, math.hypot((g11 - g22) / 2.0, g12)
    eigenvalues = (half_trace + half_gap, half_trace - half_gap)
    if abs(g12) > 1e-300:
        vectors = [(eigenvalue - g22, g12) for eigenvalue in eigenvalues]
    else:
        vectors = [(1.0, 0.0), (0.0, 1.0)] if g11 >= g22 else [(0.0, 1.0), (1.0, 0.0)]
    columns, shrink = [], []
    for eigenvalue, (e1, e2) in zip(eigenvalues, vectors):
        if eigenvalue <= 1e-12 * max(eigenvalues[0], 1e-300):
            columns.append(np.zeros(len(observed)))
            shrink.append(0.0)
            continue
        norm = math.hypot(e1, e2) * math.sqrt(eigenvalue)
        columns.append((e1 * p + e2 * q) / norm)
        shrink.append(1.0 / math.sqrt(1.0 + eigenvalue) - 1.0)
    return np.column_stack(columns), np.array(shrink)


def invariant_covariance(observed: NDArray[np.float64], scale: float, sigma: float = 1.0) -> NDArray[np.float64]:
    """The first-order covariance of one set of invariants (explicit; for tests and analysis)."""
    U = np.column_stack([1.0 - observed, observed])
    return sigma**2 / scale**2 * (np.eye(len(observed)) + U @ U.T)


@dataclass(frozen=True)
class InvariantSystem:
    """J and K together: indices into c = [a; b] and one block-diagonal whitening matrix."""

    base_i: NDArray[np.intp]
    base_k: NDArray[np.intp]
    others: NDArray[np.intp]
    observed: NDArray[np.float64]  # [J; K]
    scale: NDArray[np.float64]  # D per row: D_J for the J rows, D_K for the K rows
    basis: NDArray[np.float64]  # (2m, 4): V_J in rows/columns of J, V_K in those of K
    shrink: NDArray[np.float64]  # (4,)

    @classmethod
    def from_pixels(cls, pixels: NDArray[np.float64], literal: bool = False) -> InvariantSystem:
        n = len(pixels)
        j_set, k_set = invariant_set(pixels[:, 0], literal), invariant_set(pixels[:, 1], literal)
        m = len(j_set.others)
        basis = np.zeros((2 * m, 4))
        basis[:m, :2], basis[m:, 2:] = j_set.basis, k_set.basis
        return cls(
            base_i=np.concatenate([np.full(m, j_set.base_i), np.full(m, n + k_set.base_i)]),
            base_k=np.concatenate([np.full(m, j_set.base_k), np.full(m, n + k_set.base_k)]),
            others=np.concatenate([j_set.others, n + k_set.others]),
            observed=np.concatenate([j_set.observed, k_set.observed]),
            scale=np.concatenate([np.full(m, j_set.scale), np.full(m, k_set.scale)]),
            basis=basis,
            shrink=np.concatenate([j_set.shrink, k_set.shrink]),
        )

    def whitened_residuals(self, c: NDArray[np.float64], dc: NDArray[np.float64]):
        """W (observed - model) and its Jacobian, for c = [a; b] and dc/dtheta."""
        ci, dci = c[self.base_i], dc[self.base_i]
        denominator = ci - c[self.base_k]
        # a trial step can put a base pair at one coordinate: the residuals are then not finite, and the
        # least-squares loop refuses that step (no warning: it is an outcome, not a fault)
        with np.errstate(divide='ignore', invalid='ignore'):
            values = (ci - c[self.others]) / denominator
            d_values = ((dci - dc[self.others]) - values[:, None] * (dci - dc[self.base_k])) / denominator[:, None]
        stacked = np.empty((len(values), 1 + dc.shape[1]))
        stacked[:, 0] = self.observed - values
        stacked[:, 1:] = -d_values
        # W S = D (S + V diag(shrink) V^T S): O(m), whatever the number of landmarks
        whitened = self.scale[:, None] * (stacked + self.basis @ (self.shrink[:, None] * (self.basis.T @ stacked)))
        return whitened[:, 0], whitened[:, 1:]
