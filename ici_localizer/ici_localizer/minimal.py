"""Closed-form pose and intrinsics from 5 landmarks with unknown fx, fy, u0, v0 (zero skew).

Five correspondences give 10 linear equations on the 12 entries of
P = K [R | t] (DLT), leaving a 2-D null space P = P1 + lambda P2. Zero skew
is the quartic (m1 x m3) . (m2 x m3) = 0 on the rows m of P's left 3x3 block
(for M = K R it equals skew * fy), so there are at most 4 exact cameras and no
starting guess is needed. Even exact data often has more than one physically
valid solution at n = 5: prefer more points where you can.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Intrinsics, decompose_projection
from ici_geometry.errors import Degenerate, InvalidInput
from ici_localizer.dlt import normalized_dlt


@dataclass(frozen=True)
class CameraSolution:
    R: NDArray[np.float64]  # world to camera
    t: NDArray[np.float64]
    intrinsics: Intrinsics


def skew_quartic(P1: NDArray[np.float64], P2: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N803
    """Coefficients (highest first) of (m1 x m3).(m2 x m3) for M = M1 + lambda M2.

    Each cross product is a quadratic in lambda with vector coefficients
    c0 + lambda c1 + lambda^2 c2; their dot product is the quartic.
    """
    (a1, a2, a3), (b1, b2, b3) = P1[:, :3].tolist(), P2[:, :3].tolist()  # 3-vectors: plain floats are fastest
    c13 = (_cross(a1, a3), _add(_cross(a1, b3), _cross(b1, a3)), _cross(b1, b3))
    c23 = (_cross(a2, a3), _add(_cross(a2, b3), _cross(b2, a3)), _cross(b2, b3))
    ascending = [0.0] * 5
    for p in range(3):
        for q in range(3):
            ascending[p + q] += _dot(c13[p], c23[q])
    return np.array(ascending[::-1])


def _cross(a: list[float], b: list[float]) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _add(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float]:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _dot(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def solve_p5_zero_skew(world: NDArray[np.float64], pixels: NDArray[np.float64]) -> list[CameraSolution]:
    """All cameras (K zero-skew, R, t) that project the 5 world points exactly onto the pixels.

    Only solutions with positive focal lengths and every point in front of the
    camera are returned, in increasing fx. Raises ValueError for degenerate input (the DLT
    system has a null space larger than 2, e.g. coplanar landmarks).
    """
    world = np.asarray(world, float)
    pixels = np.asarray(pixels, float)
    if world.shape != (5, 3) or pixels.shape != (5, 2):
        raise InvalidInput('the minimal solver takes exactly 5 landmarks')
    system = normalized_dlt(world, pixels)
    _, singular, vt = np.linalg.svd(system.matrix)  # 10 singular values; vt is 12 x 12
    if singular[-1] < 1e-9 * singular[0]:
        # rank below 10: the null space is 3-D or more (degenerate configuration)
        raise Degenerate('degenerate landmark configuration for the 5-point solver (coplanar or collinear points)')
    P1, P2 = vt[-2].reshape(3, 4), vt[-1].reshape(3, 4)

    coefficients = skew_quartic(P1, P2)
    leading = coefficients[0]
    if not np.any(coefficients):
        raise Degenerate('degenerate landmark configuration for the 5-point solver (its quartic vanishes)')
    if abs(leading) < 1e-12 * np.max(np.abs(coefficients)):
        roots = np.roots(coefficients[1:])  # degree drops: one root went to infinity, i.e. P2 itself
        candidates = [P2]
    else:
        companion = np.zeros((4, 4))
        companion[0] = -coefficients[1:] / leading
        companion[1:, :3] = np.eye(3)
        roots = np.linalg.eigvals(companion)
        candidates = []
    candidates += [P1 + root.real * P2 for root in roots if abs(root.imag) < 1e-8 * max(1.0, abs(root))]

    solutions = []
    for P_normalized in candidates:
        P = system.pixels_from_normalized @ P_normalized @ system.normalized_from_world
        try:
            K, R, t = decompose_projection(P)
        except (InvalidInput, Degenerate):  # a non-finite or at-infinity candidate is no camera
            continue
        depth = world @ R[2] + t[2]
        if np.all(depth > 0) and K[0, 0] > 0 and K[1, 1] > 0:
            solutions.append(CameraSolution(R, t, Intrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))))
    # a canonical order (by fx): the order of the roots depends on the null-space basis, and RANSAC's
    # local optimisation on the first of several better hypotheses depends on the order
    return sorted(solutions, key=lambda solution: solution.intrinsics.fx)
