"""Euclidean angles and length ratios measured directly from two calibrated views (Appendix A).

With the intrinsics A and the rotation R between the views, the plane at
infinity induces H_inf = A R A^-1 (Eq. 36). A 3D line seen as l in view 1 and
l' in view 2 meets the plane at infinity at the image point v = l x H_inf^T l'
of view 1; angles between lines (Eq. 34) and ratios of segment lengths (Eq. 37)
follow from the form S(m, n) = m^T A^-T A^-1 n (Eq. 35).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray


def _h(p: ArrayLike) -> NDArray[np.float64]:
    p = np.asarray(p, float)
    return np.append(p, 1.0) if p.shape == (2,) else p


class TwoViewMetric:
    def __init__(self, A: ArrayLike, R: ArrayLike) -> None:  # noqa: N803
        self.A = np.asarray(A, float)
        A_inv = np.linalg.inv(self.A)
        self.H_inf = self.A @ np.asarray(R, float) @ A_inv  # Eq. 36
        self.omega = A_inv.T @ A_inv  # S(m, n) = m^T omega n, Eq. 35

    def S(self, m: NDArray[np.float64], n: NDArray[np.float64]) -> float:  # noqa: N802
        return float(m @ self.omega @ n)

    def vanishing_point(self, a1, b1, a2, b2) -> NDArray[np.float64]:
        """Image in view 1 of the point at infinity of the 3D line through A and B (seen at a, b)."""
        l1 = np.cross(_h(a1), _h(b1))
        l2 = np.cross(_h(a2), _h(b2))
        return np.cross(l1, self.H_inf.T @ l2)

    def angle(self, segment_1, segment_2) -> float:
        """Angle (radians, in [0, pi/2]) between two 3D lines, each given as ((a1, b1), (a2, b2)) pixels."""
        v1 = self.vanishing_point(*segment_1[0], *segment_1[1])
        v2 = self.vanishing_point(*segment_2[0], *segment_2[1])
        cosine = abs(self.S(v1, v2)) / math.sqrt(self.S(v1, v1) * self.S(v2, v2))  # Eq. 34
        return math.acos(min(cosine, 1.0))

    def length_ratio(self, points_1: dict[str, ArrayLike], points_2: dict[str, ArrayLike]) -> float:
        """|AB| / |CD| from the pixels of A, B, C, D ('a', 'b', 'c', 'd') in both views (Eq. 37)."""
        def v(i: str, j: str) -> NDArray[np.float64]:
            return self.vanishing_point(points_1[i], points_1[j], points_2[i], points_2[j])

        ab, ac, bc, bd, cd = v('a', 'b'), v('a', 'c'), v('b', 'c'), v('b', 'd'), v('c', 'd')
        S = self.S

        def gram(x, y):
            return S(x, x) * S(y, y) - S(x, y) ** 2

        return math.sqrt(S(ab, ab) / S(cd, cd) * gram(ac, bc) / gram(ab, ac) * gram(bd, cd) / gram(bc, bd))
