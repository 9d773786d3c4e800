"""Derivatives of the SVD of a 3x3 matrix with respect to its entries (Lourakis-Deriche, App. B).

For A = U D V^T, dD_kk/dA_ij = U_ik V_jk (Eq. 41), and dU = U Psi_U, dV^T = Psi_V V^T
(Eq. 42), i.e. dV = V Psi_V^T, with the antisymmetric Psi_U = U^T dU, Psi_V = dV^T V
(the definitions that make Eq. 39 hold; the appendix's text writes V^T dV) solving,
for each pair k < l, the 2x2 system (after Eq. 41)

    d_l psi_U[k, l] + d_k psi_V[k, l] =  U_ik V_jl
    d_k psi_U[k, l] + d_l psi_V[k, l] = -U_il V_jk

For a fundamental matrix d_3 = 0, which these systems tolerate as long as the
two non-zero singular values differ (d_1 != d_2).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import Degenerate


def svd_jacobian(U: NDArray[np.float64], d: NDArray[np.float64], V: NDArray[np.float64]):  # noqa: N803
    """dd/dA (3, 9), dU/dA (3, 3, 9), dV/dA (3, 3, 9); A's entries in row-major order (i, j) -> 3 i + j."""
    dd, dU, dV = svd_jacobians(U[None], d[None], V[None])  # noqa: N806
    return dd[0], dU[0], dV[0]


def svd_jacobians(U: NDArray[np.float64], d: NDArray[np.float64], V: NDArray[np.float64]):  # noqa: N803
    """:func:`svd_jacobian` of N matrices at once: U, V (N, 3, 3), d (N, 3) -> (N, 3, 9), (N, 3, 3, 9), (N, 3, 3, 9)."""
    n = len(U)
    dd = np.einsum('nik,njk->nkij', U, V).reshape(n, 3, 9)  # Eq. 41
    psi_u, psi_v = np.zeros((n, 9, 3, 3)), np.zeros((n, 9, 3, 3))  # one antisymmetric pair per entry of A
    for k, l in ((0, 1), (0, 2), (1, 2)):
        # [[d_l, d_k], [d_k, d_l]] (psi_U, psi_V) = (b1, b2), by Cramer's rule, for all 9 entries at once
        b1 = np.einsum('ni,nj->nij', U[:, :, k], V[:, :, l]).reshape(n, 9)
        b2 = -np.einsum('ni,nj->nij', U[:, :, l], V[:, :, k]).reshape(n, 9)
        dk, dl = d[:, k:k + 1], d[:, l:l + 1]
        determinant = dl**2 - dk**2
        if np.any(np.abs(determinant[:, 0]) < 1e-14 * np.maximum(d[:, 0] ** 2, 1e-300)):
            raise Degenerate('repeated singular values: the SVD is not differentiable here')
        psi_u[:, :, k, l] = (b1 * dl - dk * b2) / determinant
        psi_v[:, :, k, l] = (dl * b2 - dk * b1) / determinant
        psi_u[:, :, l, k], psi_v[:, :, l, k] = -psi_u[:, :, k, l], -psi_v[:, :, k, l]
    dU = np.einsum('nab,nebc->nace', U, psi_u)  # noqa: N806 - dU = U Psi_U
    dV = np.einsum('nab,necb->nace', V, psi_v)  # noqa: N806 - dV = V Psi_V^T
    return dd, dU, dV
