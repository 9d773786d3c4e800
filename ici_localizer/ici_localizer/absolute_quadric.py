"""Weighted linear self-calibration: the absolute dual quadric from every view's weak constraints.

Pollefeys, Koch and Van Gool (IJCV 1999) and Pollefeys et al. ("Visual modeling with a hand-held
camera", IJCV 2004, Sec. 5.3): each view's dual image of the absolute conic is
w*_i ~ P_i Q* P_i^T, linear in the ten entries of the symmetric 4 x 4 Q*. In image coordinates
normalised so that the expected camera is K = I (principal point at the expected centre, focal
length at the expected one), a real camera gives, per view, the linear equations

    w11 - w33 = 0, w22 - w33 = 0   (focal length near the expected one)
    w11 - w22 = 0                   (aspect ratio near 1)
    w13 = 0, w23 = 0                (principal point near the centre)
    w12 = 0                         (zero skew)

each divided by its expected spread (times nu_i = w33, re-estimated: the equations hold up to the
unknown scale of P_i). The homogeneous least-squares solution, made rank 3 and positive
semi-definite, is Q* = H diag(1, 1, 1, 0) H^T; with P_1 = [I | 0] it gives the upgrade
H = [[K_1, 0], [-p^T K_1, 1]] of :mod:`ici_localizer.pose_and_structure` (K_1 K_1^T = Q*[:3, :3],
p = -(K_1 K_1^T)^-1 Q*[:3, 3]).

Unlike a search from random starts this works in any projective frame: the plane at infinity
of an exact projective factorization may be thousands of units from the affine one, where no
random start reaches it (a 200 deg orbit's). It is a start, not an estimate: the equations are
algebraic, and the nonlinear upgrade and the joint adjustment refine it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import NoSolution

REWEIGHTINGS = 3
_PAIRS = [(a, b) for a in range(4) for b in range(a, 4)]  # the ten entries of a symmetric 4 x 4


@dataclass(frozen=True)
class LinearWeights:
    """The expected spread of each equation in normalised coordinates (Pollefeys et al. 2004's 9, 0.2, 0.1, 0.01)."""

    focal: float = 9.0  # w11 - w33, w22 - w33
    aspect: float = 0.2  # w11 - w22
    principal_point: float = 0.1  # w13, w23
    skew: float = 0.01  # w12


def _entry_coefficients(P: NDArray[np.float64], row: int, col: int) -> NDArray[np.float64]:  # noqa: N803
    """Coefficients of the ten entries of Q* in (P Q* P^T)[row, col], for a stack of cameras P (N, 3, 4): (N, 10)."""
    out = np.empty((len(P), len(_PAIRS)))
    for index, (a, b) in enumerate(_PAIRS):
        value = P[:, row, a] * P[:, col, b]
        if a != b:
            value = value + P[:, row, b] * P[:, col, a]
        out[:, index] = value
    return out


def linear_absolute_quadric(cameras: NDArray[np.float64], centre: NDArray[np.float64], focal: float,
                            weights: LinearWeights = LinearWeights()) -> NDArray[np.float64]:
    """Q* (4 x 4, rank 3, positive semi-definite, Q*[2, 2] = 1 where possible) from cameras (N, 3, 4) in pixels.

    ``centre`` and ``focal``: the expected principal point and focal length (px) that normalise the
    images. Raises NoSolution when the estimate has no three eigenvalues of one sign.
    """
    T = np.array([[1.0 / focal, 0.0, -centre[0] / focal], [0.0, 1.0 / focal, -centre[1] / focal], [0.0, 0.0, 1.0]])  # noqa: N806
    P = np.einsum('ij,vjk->vik', T, cameras)  # noqa: N806
    P = P / np.linalg.norm(P.reshape(len(P), -1), axis=1)[:, None, None]  # noqa: N806
    w = {(r, c): _entry_coefficients(P, r, c) for r in range(3) for c in range(r, 3)}
    equations = [(w[0, 0] - w[2, 2], weights.focal), (w[1, 1] - w[2, 2], weights.focal),
                 (w[0, 0] - w[1, 1], weights.aspect), (w[0, 2], weights.principal_point),
                 (w[1, 2], weights.principal_point), (w[0, 1], weights.skew)]
    nu = np.ones(len(P))
    for _ in range(REWEIGHTINGS):
        rows = np.vstack([coefficients / (spread * nu[:, None]) for coefficients, spread in equations])
        x = np.linalg.svd(rows)[2][-1]
        Q = np.zeros((4, 4))  # noqa: N806
        for index, (a, b) in enumerate(_PAIRS):
            Q[a, b] = Q[b, a] = x[index]
        values, vectors = np.linalg.eigh(Q)
        order = np.argsort(-np.abs(values))
        values, vectors = values[order], vectors[:, order]
        if np.sum(values[:3] > 0) < 2:  # the homogeneous solution's sign is arbitrary
            values = -values
        if np.any(values[:3] <= 0):
            raise NoSolution('the linear absolute quadric is not positive semi-definite of rank 3: '
                             'the weak constraints contradict the projective reconstruction')
        Q = (vectors[:, :3] * values[:3]) @ vectors[:, :3].T  # noqa: N806
        nu = np.abs(np.einsum('vij,jk,vlk->vil', P, Q, P)[:, 2, 2])
        nu = np.where(nu > 1e-12 * nu.max(), nu, nu.max())
    return Q / Q[2, 2] if Q[2, 2] > 0 else Q


def upgrade_from_quadric(quadric: NDArray[np.float64]) -> NDArray[np.float64]:
    """The upgrade parameters q = (fx, fy, u0, v0, p1, p2, p3) of a Q* in the frame P_1 = [I | 0].

    K_1 is the upper-triangular factor of Q*[:3, :3] (its skew dropped: the upgrade has none), p the
    plane at infinity. Raises NoSolution when Q*[:3, :3] is not positive definite.
    """
    Q = quadric / quadric[2, 2]  # noqa: N806
    omega = Q[:3, :3]
    flip = np.eye(3)[::-1]  # an upper-triangular factor from the lower Cholesky of the flipped matrix
    try:
        lower = np.linalg.cholesky(flip @ omega @ flip)
    except np.linalg.LinAlgError:
        raise NoSolution('the absolute quadric\'s first image is not an ellipse: no camera has it') from None
    K = flip @ lower @ flip  # noqa: N806
    K = K / K[2, 2]  # noqa: N806
    p = -np.linalg.solve(omega, Q[:3, 3])
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *p])
