"""Is a pair of views a fundamental matrix or a homography? Torr's Geometric Robust Information Criterion.

A homography explains the matches of a planar scene, or of a camera that only rotated, as well as a
fundamental matrix does, with one dimension fewer: F is then not determined by the data (any F
compatible with H fits), and its Kruppa constraints are noise. GRIC (Torr, "An assessment of
information criteria for motion model selection", CVPR 1997; Torr, Fitzgibbon and Zisserman,
"The problem of degeneracy in structure and motion recovery from uncalibrated image sequences",
IJCV 1999) scores each model M on all n matches:

    GRIC(M) = sum_i rho(e_i^2 / sigma^2) + lambda1 d n + lambda2 k,    rho(x) = min(x, lambda3 (r - d)),

with e_i the geometric (here first-order, Sampson) distance of match i from the model's manifold
in R^4 (r = 4), d that manifold's dimension (F: 3, H: 2), k the model's parameters (F: 7, H: 8),
lambda1 = ln r, lambda2 = ln(r n), lambda3 = 2. The lower score wins. rho caps an outlier's cost
at what a point off the manifold is worth, so both models are scored on the same matches without
choosing inliers first. With noise sigma an on-plane match costs about 2 under H and 1 under F,
so F wins only when enough matches leave the plane: about a fifth of them for a plane seen well.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

DATA_DIMENSION = 4  # r: a match is a point of R^4
CAP_FACTOR = 2.0  # lambda3


@dataclass(frozen=True)
class ModelScores:
    gric_fundamental: float
    gric_homography: float

    @property
    def homography_preferred(self) -> bool:
        return self.gric_homography <= self.gric_fundamental


def gric(squared_errors: NDArray[np.float64], sigma_px: float, manifold_dimension: int, parameters: int) -> float:
    """GRIC of one model from its matches' squared geometric distances (px^2) and the noise (px)."""
    n = len(squared_errors)
    r, d = DATA_DIMENSION, manifold_dimension
    data = np.minimum(squared_errors / sigma_px**2, CAP_FACTOR * (r - d)).sum()
    return float(data + math.log(r) * d * n + math.log(r * n) * parameters)


def homography_sampson_errors(H: NDArray[np.float64], pts1: NDArray[np.float64],  # noqa: N803
                              pts2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Squared Sampson distances (n,) of matches (pixels, (n, 2) each) from x2 ~ H x1: the first-order
    squared distance in R^4 from (x1, x2) to the nearest exact match. Its two algebraic residuals are
    e = (u2 a3 - a1, v2 a3 - a2) with a = H (u1, v1, 1); e^T (J J^T)^-1 e with J = de/d(u1, v1, u2, v2)."""
    x1 = np.column_stack([pts1, np.ones(len(pts1))])
    a = x1 @ H.T
    u2, v2 = pts2[:, 0], pts2[:, 1]
    e = np.column_stack([u2 * a[:, 2] - a[:, 0], v2 * a[:, 2] - a[:, 1]])
    J = np.zeros((len(pts1), 2, 4))
    J[:, 0, :2] = u2[:, None] * H[2, :2] - H[0, :2]
    J[:, 1, :2] = v2[:, None] * H[2, :2] - H[1, :2]
    J[:, 0, 2] = a[:, 2]
    J[:, 1, 3] = a[:, 2]
    JJt = J @ J.transpose(0, 2, 1)  # >= a3^2 I: singular only for a match H sends to infinity
    p, q, s = JJt[:, 0, 0], JJt[:, 0, 1], JJt[:, 1, 1]
    det = p * s - q * q
    with np.errstate(divide='ignore', invalid='ignore'):
        errors = (s * e[:, 0] ** 2 - 2 * q * e[:, 0] * e[:, 1] + p * e[:, 1] ** 2) / det
    return np.where(np.isfinite(errors) & (det > 0), errors, np.inf)


def model_scores(fundamental_squared_errors: NDArray[np.float64], homography_squared_errors: NDArray[np.float64],
                 sigma_px: float) -> ModelScores:
    """GRIC of F (d = 3, k = 7) and of H (d = 2, k = 8) on the same matches."""
    return ModelScores(gric(fundamental_squared_errors, sigma_px, 3, 7),
                       gric(homography_squared_errors, sigma_px, 2, 8))


__all__ = ['ModelScores', 'gric', 'homography_sampson_errors', 'model_scores']
