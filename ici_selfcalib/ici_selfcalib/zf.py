"""Classical Kruppa equations, as in Zeller-Faugeras (the paper's ZF baseline, Sec. 4.2 and 7.1).

F K F^T = gamma [e']x K [e']x^T (Eq. 20); ZF keeps the two constraints of the
top row of Eq. 21, X11 / Y11 = X12 / Y12 = X22 / Y22 with X = F K F^T and
Y = [e']x K [e']x^T. When a translation lies along the x axis, F and [e']x both
have a zero first row, all of X11, X12, Y11, Y12 vanish and these constraints
are 0 / 0: the singular case of Table 2, which the simplified equations avoid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry.rotations import hat


@dataclass(frozen=True)
class ClassicalKruppaPair:
    RESIDUALS = 2  # the two constraints of the top row of Eq. 21

    F: NDArray[np.float64]
    epipole_cross: NDArray[np.float64]  # [e']x, e' the left null vector of F (F^T e' = 0)

    @classmethod
    def from_fundamental(cls, F: NDArray[np.float64]) -> ClassicalKruppaPair:  # noqa: N803
        U, _, _ = np.linalg.svd(F)
        return cls(np.asarray(F, float), hat(U[:, 2]))

    def residuals(self, K: NDArray[np.float64]) -> NDArray[np.float64]:
        X = self.F @ K @ self.F.T
        Y = self.epipole_cross @ K @ self.epipole_cross.T
        with np.errstate(divide='ignore', invalid='ignore'):
            q = np.array([X[0, 0] / Y[0, 0], X[0, 1] / Y[0, 1], X[1, 1] / Y[1, 1]])
        return np.array([q[0] - q[1], q[0] - q[2]])

    def residual_jacobian_K(self, K: NDArray[np.float64]) -> NDArray[np.float64]:
        F, E = self.F, self.epipole_cross
        X, Y = F @ K @ F.T, E @ K @ E.T
        entries = [(0, 0), (0, 1), (1, 1)]
        dq = []
        for a, b in entries:
            dX, dY = np.outer(F[a], F[b]).ravel(), np.outer(E[a], E[b]).ravel()
            with np.errstate(divide='ignore', invalid='ignore'):
                dq.append((dX * Y[a, b] - X[a, b] * dY) / Y[a, b] ** 2)
        return np.array([dq[0] - dq[1], dq[0] - dq[2]])
