"""Fundamental matrices from point correspondences, with the covariance the Kruppa weights need.

``estimate_fundamental``: OpenCV's USAC (MAGSAC++) picks the inliers; the
normalised 8-point algorithm gives a linear F on them; Levenberg-Marquardt
then minimises the Sampson error over a minimal rank-2 parameterisation,
F = U diag(1, s, 0) V^T with U, V updated by left rotations (7 parameters),
in Hartley-normalised coordinates. The 9x9 covariance of F (the paper's
Lambda_F, Sec. 6.2) is sigma^2 G (J^T J)^-1 G^T with G = dF/dtheta and J the
final Jacobian; sigma is estimated from the residuals.

Flags say when a pair should not be used for self-calibration: too few
inliers, a homography that is the better model by GRIC (:mod:`ici_selfcalib.gric`;
a planar scene or a pure rotation: F is then not unique), or too little parallax.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry import rotation_from_rotvec
from ici_geometry.errors import InvalidInput, NoSolution
from ici_geometry.least_squares import LMOptions, Marquardt, levenberg_marquardt, parameter_covariance
from ici_geometry.rotations import hat
from ici_selfcalib.gric import CAP_FACTOR, DATA_DIMENSION, ModelScores, gric, homography_sampson_errors

MIN_INLIERS = 15
MIN_NOISE_PX = 0.1  # the noise level below which residuals are not trusted to be Gaussian (JPEG, corner refinement)


@dataclass(frozen=True)
class FundamentalEstimate:
    F: NDArray[np.float64]  # x2^T F x1 = 0 in pixels, unit Frobenius norm
    covariance: NDArray[np.float64]  # 9x9 over row-major vec(F)
    inliers: NDArray[np.bool_]
    sigma_px: float  # RMS Sampson error of the inliers
    homography_inlier_ratio: float  # inliers of the best homography / inliers of F
    parallax_px: float  # median distance of F-inliers from the best homography's prediction
    model_scores: ModelScores  # GRIC of F and of the best homography on all matches
    flags: tuple[str, ...]

    @property
    def usable(self) -> bool:
        return not self.flags


def _normalizer(points: NDArray[np.float64]) -> NDArray[np.float64]:
    centre = points.mean(axis=0)
    scale = np.sqrt(2) / max(np.mean(np.linalg.norm(points - centre, axis=1)), 1e-12)
    return np.array([[scale, 0, -scale * centre[0]], [0, scale, -scale * centre[1]], [0, 0, 1.0]])


def _homogeneous(points: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.column_stack([points, np.ones(len(points))])


def eight_point(x1: NDArray[np.float64], x2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Linear rank-2 F from >= 8 homogeneous correspondences (already normalised)."""
    A = np.einsum('ni,nj->nij', x2, x1).reshape(len(x1), 9)
    if len(A) < 9:  # a thin SVD of fewer than 9 rows would not return the null vector
        A = np.vstack([A, np.zeros((9 - len(A), 9))])
    _, _, vt = np.linalg.svd(A, full_matrices=False)  # thin: the full U of n points is n x n (3 GB at 20000)
    U, d, Vt = np.linalg.svd(vt[-1].reshape(3, 3))
    return U @ np.diag([d[0], d[1], 0.0]) @ Vt


def sampson_residuals(F: NDArray[np.float64], x1: NDArray[np.float64], x2: NDArray[np.float64]):  # noqa: N803
    """Sampson distances (n,) and their derivatives with respect to row-major vec(F) (n, 9)."""
    Fx1 = x1 @ F.T
    Ftx2 = x2 @ F
    e = np.sum(x2 * Fx1, axis=1)
    g2 = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    g = np.sqrt(g2)
    r = e / g
    de = np.einsum('ni,nj->nij', x2, x1).reshape(-1, 9)
    # d(Fx1)_k / dF_ij = delta_ki x1_j ; d(F^T x2)_k / dF_ij = x2_i delta_kj
    dg2 = np.zeros((len(x1), 3, 3))
    dg2[:, 0, :] += 2 * Fx1[:, :1] * x1
    dg2[:, 1, :] += 2 * Fx1[:, 1:2] * x1
    dg2[:, :, 0] += 2 * Ftx2[:, :1] * x2
    dg2[:, :, 1] += 2 * Ftx2[:, 1:2] * x2
    dr = de / g[:, None] - (e / (2 * g2 * g))[:, None] * dg2.reshape(-1, 9)
    return r, dr


def _rank2_jacobian(U: NDArray[np.float64], s: float, V: NDArray[np.float64]) -> NDArray[np.float64]:
    """dF/dtheta (9, 7) for F = exp([a]x) U diag(1, s, 0) V^T exp([b]x)^T, theta = (a, b, s) at zero."""
    F = U @ np.diag([1.0, s, 0.0]) @ V.T
    generators = [hat(e) for e in np.eye(3)]
    columns = [(E @ F).ravel() for E in generators]  # d/da_k of exp([a]x) F
    columns += [(F @ E.T).ravel() for E in generators]  # d/db_k of F exp([b]x)^T
    columns.append((U @ np.diag([0.0, 1.0, 0.0]) @ V.T).ravel())
    return np.array(columns).T


def refine_fundamental(F0: NDArray[np.float64], x1: NDArray[np.float64], x2: NDArray[np.float64], iterations: int = 30):  # noqa: N803
    """Sampson LM over the rank-2 parameterisation; returns F, (7, 7) (J^T J)^-1, dF/dtheta, residuals.

    F = U diag(1, s, 0) V^T with U, V rotations updated multiplicatively and s additively (the
    shared :func:`~ici_geometry.least_squares.levenberg_marquardt`, damping from 1e-3).
    """
    U, d, Vt = np.linalg.svd(F0)
    start = (U * np.sign(np.linalg.det(U)), Vt.T * np.sign(np.linalg.det(Vt)), d[1] / d[0])

    def matrix(state):
        U, V, s = state
        return U @ np.diag([1.0, s, 0.0]) @ V.T

    def parameter_jacobian(state):  # dF/dtheta
        U, V, s = state
        return _rank2_jacobian(U, s, V)

    def evaluate(state):
        r, dr = sampson_residuals(matrix(state), x1, x2)
        return r, dr @ parameter_jacobian(state)

    def retract(state, step):
        U, V, s = state
        return rotation_from_rotvec(step[:3]) @ U, rotation_from_rotvec(step[3:6]) @ V, s + step[6]

    options = LMOptions(max_iterations=iterations, relative_tolerance=1e-12, damping=Marquardt(initial=1e-3, limit=1e10))
    fit = levenberg_marquardt(evaluate, retract, start, options=options,
                              invalid_start='the Sampson residuals are undefined at the start')
    return matrix(fit.state), parameter_covariance(fit, 1.0), parameter_jacobian(fit.state), fit.residuals


def _homography_scores(H, p1, p2, f_errors, noise_px) -> ModelScores:  # noqa: N803
    """GRIC of F and of the better of the robust H and its least-squares refit on the matches GRIC counts as
    on it: MAGSAC's H is fitted at twice F's threshold, and a loose H would bias the choice towards F."""
    h_errors = homography_sampson_errors(H, p1, p2)
    on_plane = h_errors < CAP_FACTOR * (DATA_DIMENSION - 2) * noise_px**2
    score = gric(h_errors, noise_px, 2, 8)
    if on_plane.sum() >= 8 and (refit := cv2.findHomography(p1[on_plane], p2[on_plane], 0)[0]) is not None:
        score = min(score, gric(homography_sampson_errors(refit, p1, p2), noise_px, 2, 8))
    return ModelScores(gric(f_errors, noise_px, 3, 7), score)


def estimate_fundamental(
    pts1: ArrayLike,
    pts2: ArrayLike,
    *,
    threshold_px: float = 3.0,
    confidence: float = 0.999,
    rng_seed: int = 0,
) -> FundamentalEstimate:
    """F with x2^T F x1 = 0 from matched pixels (n >= 8), its covariance, inliers and usability flags."""
    p1, p2 = np.asarray(pts1, float), np.asarray(pts2, float)
    if p1.ndim != 2 or p1.shape[1] != 2 or p1.shape != p2.shape:
        raise InvalidInput(f'pts1 and pts2 must both be (n, 2), got {p1.shape} and {p2.shape}')
    if not (np.all(np.isfinite(p1)) and np.all(np.isfinite(p2))):
        raise InvalidInput('non-finite pixel coordinates')
    if len(p1) < 8:
        raise InvalidInput(f'a fundamental matrix needs at least 8 correspondences, got {len(p1)}')
    cv2.setRNGSeed(rng_seed)
    F_robust, mask = cv2.findFundamentalMat(p1, p2, cv2.USAC_MAGSAC, threshold_px, confidence, 10000)
    if F_robust is None or F_robust.shape != (3, 3):
        raise NoSolution('no fundamental matrix is consistent with these correspondences')
    inliers = mask.ravel().astype(bool)
    if inliers.sum() < 8:
        raise NoSolution(f'only {int(inliers.sum())} correspondences agree on a fundamental matrix')
    T1, T2 = _normalizer(p1[inliers]), _normalizer(p2[inliers])
    F_n = None
    for _ in range(3):  # refine, then re-classify with the refined F (the robust stage's F is rough)
        x1 = _homogeneous(p1[inliers]) @ T1.T
        x2 = _homogeneous(p2[inliers]) @ T2.T
        F_n, cov_theta_unit, G, residuals_n = refine_fundamental(eight_point(x1, x2) if F_n is None else F_n, x1, x2)
        distances, _ = sampson_residuals(T2.T @ F_n @ T1, _homogeneous(p1), _homogeneous(p2))
        reclassified = np.abs(distances) < threshold_px
        if np.array_equal(reclassified, inliers) or reclassified.sum() < 8:
            break
        inliers = reclassified

    # back to pixels: F = T2^T F_n T1, then unit norm; residuals back to pixel units via the scale
    F_px = T2.T @ F_n @ T1
    norm = np.linalg.norm(F_px)
    F = F_px / norm
    r_px, _ = sampson_residuals(F, _homogeneous(p1[inliers]), _homogeneous(p2[inliers]))
    dof = max(int(inliers.sum()) - 7, 1)
    sigma_px = float(np.sqrt(r_px @ r_px / dof))
    sigma_n = float(np.sqrt(residuals_n @ residuals_n / dof))
    linear = np.kron(T2.T, T1.T)  # vec_r(T2^T F_n T1) = (T2^T kron T1^T) vec_r(F_n)
    f = F.ravel()
    J = (np.eye(9) - np.outer(f, f)) / norm @ linear @ G
    covariance = sigma_n**2 * J @ cov_theta_unit @ J.T

    H, h_mask = cv2.findHomography(p1, p2, cv2.USAC_MAGSAC, 2.0 * threshold_px)
    noise_px = max(sigma_px, MIN_NOISE_PX)
    f_errors = sampson_residuals(F, _homogeneous(p1), _homogeneous(p2))[0] ** 2
    if H is None:
        ratio, parallax = 0.0, float('inf')
        scores = ModelScores(gric(f_errors, noise_px, 3, 7), float('inf'))
    else:
        scores = _homography_scores(H, p1, p2, f_errors, noise_px)
        ratio = float(h_mask.sum() / inliers.sum())
        predicted = _homogeneous(p1[inliers]) @ H.T
        parallax = float(np.median(np.linalg.norm(predicted[:, :2] / predicted[:, 2:] - p2[inliers], axis=1)))
    flags = []
    if inliers.sum() < MIN_INLIERS:
        flags.append(f'too few inliers ({int(inliers.sum())} < {MIN_INLIERS})')
    if scores.homography_preferred:
        flags.append(f'a homography is the better model (GRIC {scores.gric_homography:.0f} against '
                     f"F's {scores.gric_fundamental:.0f}: a planar scene or a pure rotation)")
    # parallax relative to the noise: matches that a homography predicts to within ~3 sigma leave F undetermined
    if parallax < 3.0 * noise_px:
        flags.append(f'too little parallax ({parallax:.2f} px median off the best homography, noise {sigma_px:.2f} px)')
    return FundamentalEstimate(F, covariance, inliers, sigma_px, ratio, parallax, scores, tuple(flags))
