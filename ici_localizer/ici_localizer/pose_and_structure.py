"""Poses and structure together, every intrinsic unknown and varying (Werman et al., Sec. 6.2).

N views of n points, no pose and no point known: 3n + 6(N - 1) unknowns up to scale, with
the first camera as the world frame, against 2N(n - 2) invariants (Sec. 6.2): N >= 8 and
n >= 6. The paper fits from near the truth and warns of local minima; this needs no start:

1. *Projective reconstruction* of the points every view sees, by iterative projective
   factorization (Sturm and Triggs 1996): the rescaled measurements [lambda_ij x_ij] have
   rank 4; alternate a rank-4 SVD and the projective depths lambda, rows and columns balanced.
2. *Metric upgrade* from zero skew alone. With P_1 = [I | 0], the absolute dual quadric is
   Q* = H diag(1, 1, 1, 0) H^T, H = [[K_1, 0], [-p^T K_1, 1]] (K_1: 4 unknowns, p: the plane at
   infinity, 3), and each other view's dual image of the absolute conic w*_i = P_i Q* P_i^T
   must have zero skew: (w12 w33 - w13 w23) = 0, one equation per view, so 8 views give 7
   equations for the 7 unknowns (the paper's "8 views are necessary"). Solved from the
   weighted linear absolute quadric (:mod:`ici_localizer.absolute_quadric`, which reaches a
   plane at infinity anywhere in the projective frame) and from many random starts; each
   solution that puts every point in front of every camera is a candidate. With ``priors``
   (:mod:`ici_localizer.intrinsics_priors`: aspect near 1, principal point near the image
   centre, a focal-length range) every view's intrinsics of w*_i join the zero-skew equations:
   the motions people record (orbits whose optical axes meet near one point) are critical for
   zero skew alone.
3. *Joint refinement*: the reprojection error over every pose, every view's (fx, fy, u0, v0)
   and the points (the LM of :mod:`ici_localizer.structure`), the scale held by one
   coordinate of the second camera's centre. The candidate with the lowest cost wins; two
   distinct candidates that fit equally well are refused as ambiguous, as are configurations
   whose refinement cannot fix the unknowns (critical motions: the normal matrix is singular).
   The priors, when given, join this fit too, and the result reports their share of each
   intrinsic's information.

Points seen in fewer than every view are triangulated afterwards from the views that see
them (:func:`~ici_localizer.structure.triangulate_known_motion` with the estimated poses and
intrinsics); ``known_distance`` between two landmarks makes the result metric.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry import Intrinsics, decompose_projection
from ici_geometry.errors import Degenerate, IciError, InvalidInput, NoSolution, Refuted
from ici_geometry.least_squares import explained_by_noise, levenberg_marquardt
from ici_localizer.absolute_quadric import LinearWeights, linear_absolute_quadric, upgrade_from_quadric
from ici_localizer.intrinsics_priors import IntrinsicsPriors
from ici_localizer.motion import GeneralMotion
from ici_localizer.structure import (
    Landmark,
    StructureProblem,
    StructureState,
    _flatten,
    fit_noise,
    fit_structure,
    triangulate_known_motion,
)

MIN_VIEWS, MIN_POINTS = 8, 6  # the counting minimum (Sec. 6.2); 9 views make the metric upgrade over-determined
FACTORIZATION_ITERATIONS = 500
UPGRADE_STARTS = 40
AMBIGUITY_FOCAL_GAP = 0.01  # candidates whose first focal lengths differ by more than this are distinct
SKEW_SIGMA = 1e-3  # sine of a view's skew angle, against the priors' unit sigmas in the upgrade: nearly exact
LINEAR_FOCAL_SCALES = (0.5, 1.0, 2.0)  # of the expected focal length: the linear starts' normalisations
PRIOR_REWEIGHTING = 0.1  # the fit's noise this far (relative) from sigma_px: the priors are refitted at the fit's
PRIOR_SCALE_FLOOR = 0.1  # of sigma_px: the least noise the priors are weighed against
PLAUSIBLE_ASPECT = (0.75, 1.33)  # fy / fx: beyond, a near-critical motion's wrong member (a 200 deg orbit's at 0.64)
MAX_RELATIVE_SIGMA = 0.1  # median largest landmark sigma / depth beyond which a map's bootstrap is refused


@dataclass(frozen=True)
class Reconstruction:
    """Every view's pose (the first is (I, 0)) and intrinsics, and the landmarks, up to scale unless ``scale_known``.

    The unit, unless known, is the median depth of the landmarks every view sees, in the first camera;
    the covariances are in the refinement's gauge (the first camera and the second camera's centre's
    largest coordinate fixed).
    """

    poses: list[tuple[NDArray[np.float64], NDArray[np.float64]]]
    intrinsics: list[Intrinsics]
    landmarks: dict[Hashable, Landmark]
    rms_px: float
    sigma_px: float
    scale_known: bool
    candidates: int  # metric upgrades that survived the cheirality test
    prior_share: NDArray[np.float64] | None = None  # (N, 4): the priors' share of each view's fx, fy, u0, v0 information


def projective_factorization(pixels: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Cameras (N, 3, 4) and points (4, n) with pixels ~ P_i X_j, and the relative 5th singular value left.

    Sturm-Triggs: each view's pixels normalised (centroid 0, RMS radius sqrt 2), depths from 1,
    alternately a rank-4 factorization and depths projected on the rays, balanced each time.
    """
    views, n = pixels.shape[:2]
    normalizers = []
    x = np.empty((views, n, 3))
    for i in range(views):
        centre = pixels[i].mean(axis=0)
        scale = math.sqrt(2.0) / max(float(np.sqrt(np.mean(np.sum((pixels[i] - centre) ** 2, axis=1)))), 1e-300)
        T = np.array([[scale, 0, -scale * centre[0]], [0, scale, -scale * centre[1]], [0, 0, 1.0]])  # noqa: N806
        normalizers.append(T)
        x[i] = np.column_stack([pixels[i], np.ones(n)]) @ T.T
    depths = np.ones((views, n))
    residual = 1.0
    for _ in range(FACTORIZATION_ITERATIONS):
        for _ in range(3):  # balance: unit rows (views) and columns (points)
            depths /= np.sqrt(np.sum((depths[:, :, None] * x) ** 2, axis=(1, 2)))[:, None]
            depths /= np.sqrt(np.sum((depths[:, :, None] * x) ** 2, axis=(0, 2)))[None, :]
        W = (depths[:, :, None] * x).transpose(0, 2, 1).reshape(3 * views, n)  # noqa: N806
        u, s, vt = np.linalg.svd(W, full_matrices=False)
        P = (u[:, :4] * s[:4]).reshape(views, 3, 4)  # noqa: N806
        X = vt[:4]  # noqa: N806
        new_residual = float(s[4] / s[0]) if len(s) > 4 else 0.0
        projected = np.einsum('vij,jn->vni', P, X)  # (views, n, 3)
        depths = np.sum(projected * x, axis=2) / np.sum(x * x, axis=2)
        if abs(residual - new_residual) <= 1e-12 * max(residual, 1e-300) or new_residual < 1e-14:
            residual = new_residual
            break
        residual = new_residual
    cameras = np.array([np.linalg.inv(T) @ Pi for T, Pi in zip(normalizers, P)])
    return cameras, X, residual


def projective_residuals(cameras: NDArray[np.float64], points: NDArray[np.float64], pixels: NDArray[np.float64]):
    """Reprojection residuals (2Nn) of P_i X_j and their Jacobian on (every P's 12 entries, every X's 4)."""
    views, n = pixels.shape[:2]
    h = np.einsum('vij,jn->vni', cameras, points)  # (N, n, 3)
    w = h[:, :, 2]
    u, v = h[:, :, 0] / w, h[:, :, 1] / w
    residuals = np.concatenate([(u - pixels[:, :, 0]).ravel(), (v - pixels[:, :, 1]).ravel()])
    jac = np.zeros((2, views, n, 12 * views + 4 * n))
    X = points.T  # noqa: N806  (n, 4)
    for i in range(views):
        cols = slice(12 * i, 12 * i + 12)
        block_u = np.zeros((n, 12))
        block_u[:, 0:4] = X / w[i][:, None]
        block_u[:, 8:12] = -(u[i] / w[i])[:, None] * X
        block_v = np.zeros((n, 12))
        block_v[:, 4:8] = X / w[i][:, None]
        block_v[:, 8:12] = -(v[i] / w[i])[:, None] * X
        jac[0, i, :, cols], jac[1, i, :, cols] = block_u, block_v
        for j in range(n):
            point_cols = slice(12 * views + 4 * j, 12 * views + 4 * j + 4)
            jac[0, i, j, point_cols] = (cameras[i, 0] - u[i, j] * cameras[i, 2]) / w[i, j]
            jac[1, i, j, point_cols] = (cameras[i, 1] - v[i, j] * cameras[i, 2]) / w[i, j]
    return residuals, jac.reshape(2 * views * n, -1)


def refine_projective(cameras, points, pixels):
    """Projective bundle adjustment (the shared LM): the factorization's rank-4 fit made a reprojection fit.

    Iterative factorization converges slowly (to ~0.5 px on exact data after hundreds of steps);
    a few LM steps on the reprojection error make it exact. Every P and X is kept at unit norm.
    """
    views = len(cameras)

    def unpack(x):
        return x[:12 * views].reshape(views, 3, 4), x[12 * views:].reshape(-1, 4).T

    def evaluate(x):
        cams, pts = unpack(x)
        if np.any(np.abs(np.einsum('vj,jn->vn', cams[:, 2], pts)) < 1e-12):
            return None
        return projective_residuals(cams, pts, pixels)

    def retract(x, step):
        cams, pts = unpack(x + step)
        cams = cams / np.linalg.norm(cams.reshape(views, -1), axis=1)[:, None, None]
        pts = pts / np.linalg.norm(pts, axis=0)
        return np.concatenate([cams.ravel(), pts.T.ravel()])

    start = retract(np.concatenate([cameras.ravel(), points.T.ravel()]), 0.0)
    fit = levenberg_marquardt(evaluate, retract, start, max_iterations=200, relative_tolerance=1e-15)
    return unpack(fit.state)


def _canonical(cameras, points):
    """Transform so that the first camera is [I | 0]."""
    first = cameras[0]
    centre = np.linalg.svd(first)[2][-1]  # first @ centre = 0
    H0 = np.linalg.inv(np.vstack([first, centre]))  # noqa: N806  first @ H0 = [I | 0]
    return np.einsum('vij,jk->vik', cameras, H0), np.linalg.solve(H0, points)


def _upgrade_matrix(q: NDArray[np.float64]) -> NDArray[np.float64]:
    fx, fy, u0, v0, p1, p2, p3 = q
    K = np.array([[fx, 0.0, u0], [0.0, fy, v0], [0.0, 0.0, 1.0]])  # noqa: N806
    H = np.eye(4)  # noqa: N806
    H[:3, :3] = K
    H[3, :3] = -np.array([p1, p2, p3]) @ K
    return H


def _dual_images(qs: NDArray[np.float64], cameras: NDArray[np.float64]) -> NDArray[np.float64]:
    """w*_i = P_i Q* P_i^T = M M^T, M = P_i H[:, :3], for a batch of upgrades qs (B, 7): (B, N, 3, 3)."""
    fx, fy, u0, v0 = qs[:, 0], qs[:, 1], qs[:, 2], qs[:, 3]
    columns = np.zeros((len(qs), 4, 3))  # H[:, :3] = [[K], [-p^T K]]
    columns[:, 0, 0], columns[:, 0, 2] = fx, u0
    columns[:, 1, 1], columns[:, 1, 2] = fy, v0
    columns[:, 2, 2] = 1.0
    columns[:, 3] = -np.einsum('bi,bij->bj', qs[:, 4:7], columns[:, :3])
    M = np.einsum('vij,bjk->bvik', cameras, columns)  # noqa: N806
    return np.einsum('bvij,bvkj->bvik', M, M)


def upgrade_residuals_batch(qs: NDArray[np.float64], cameras: NDArray[np.float64],
                            priors: IntrinsicsPriors | None) -> NDArray[np.float64]:
    """The metric upgrade's residuals for a batch of upgrades (B, 7): (B, R), a row of NaN where w*_i is no camera's.

    Residuals: each view's sine of the skew angle of w*_i (views 2..N); with priors, those over
    SKEW_SIGMA followed by every view's prior residuals on its (fx, fy, u0, v0) of w*_i (skew ignored).
    """
    w = _dual_images(qs, cameras)
    first = w[:, :, 0, 0] * w[:, :, 2, 2] - w[:, :, 0, 2] ** 2
    second = w[:, :, 1, 1] * w[:, :, 2, 2] - w[:, :, 1, 2] ** 2
    valid = np.all(first[:, 1:] > 0, axis=1) & np.all(second[:, 1:] > 0, axis=1)
    with np.errstate(invalid='ignore', divide='ignore'):
        skew = (w[:, 1:, 0, 1] * w[:, 1:, 2, 2] - w[:, 1:, 0, 2] * w[:, 1:, 1, 2]) / np.sqrt(first[:, 1:] * second[:, 1:])
    if priors is None:
        skew[~valid] = np.nan
        return skew
    k = _intrinsics_of_dual_images(w)
    valid &= np.all(k[:, :, 0] > 0, axis=1) & np.all(k[:, :, 1] > 0, axis=1)
    out = np.full((len(qs), skew.shape[1] + 4 * cameras.shape[0]), np.nan)
    if np.any(valid):
        prior = priors.residuals(k[valid].reshape(-1, 4))[0].reshape(int(valid.sum()), -1)
        out[valid] = np.concatenate([skew[valid] / SKEW_SIGMA, prior], axis=1)
    return out


def _intrinsics_of_dual_images(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 4) fx, fy, u0, v0 of dual images w (..., 3, 3), skew ignored; NaN focal lengths where w is no camera's."""
    with np.errstate(invalid='ignore', divide='ignore'):
        w = w / w[..., 2:3, 2:3]
        u0, v0 = w[..., 0, 2], w[..., 1, 2]
        fx2, fy2 = w[..., 0, 0] - u0**2, w[..., 1, 1] - v0**2
        return np.stack([np.where(fx2 > 0, np.sqrt(np.abs(fx2)), np.nan), np.where(fy2 > 0, np.sqrt(np.abs(fy2)), np.nan),
                         u0, v0], axis=-1)


def skew_residuals(q: NDArray[np.float64], cameras: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Each view's sine of the skew angle of w*_i = P_i Q* P_i^T (views 2..N); None where w* is not a conic of a camera."""
    return upgrade_residuals(q, cameras, None)


def view_intrinsics(q: NDArray[np.float64], cameras: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Every view's (fx, fy, u0, v0) of w*_i for upgrade q (skew ignored), or None where a w*_i is no camera's."""
    k = _intrinsics_of_dual_images(_dual_images(np.asarray(q, dtype=float)[None], cameras))[0]
    return None if np.any(np.isnan(k)) else k


def upgrade_residuals(q: NDArray[np.float64], cameras: NDArray[np.float64],
                      priors: IntrinsicsPriors | None) -> NDArray[np.float64] | None:
    """:func:`upgrade_residuals_batch` of one upgrade, None where it is invalid."""
    r = upgrade_residuals_batch(np.asarray(q, dtype=float)[None], cameras, priors)[0]
    return None if np.any(np.isnan(r)) else r


def _upgrade_linearization(q: NDArray[np.float64], cameras: NDArray[np.float64], priors: IntrinsicsPriors | None,
                           step: float = 1e-7):
    """(residuals, Jacobian by central differences) at q, all 15 evaluations in one batch; None where invalid."""
    deltas = step * np.maximum(1.0, np.abs(q))
    qs = np.tile(q, (2 * len(q) + 1, 1))
    qs[1:len(q) + 1] += np.diag(deltas)
    qs[len(q) + 1:] -= np.diag(deltas)
    r = upgrade_residuals_batch(qs, cameras, priors)
    if np.any(np.isnan(r)):
        return None
    return r[0], ((r[1:len(q) + 1] - r[len(q) + 1:]) / (2 * deltas[:, None])).T


def _linear_starts(cameras: NDArray[np.float64], pixels: NDArray[np.float64],
                   priors: IntrinsicsPriors | None) -> list[NDArray[np.float64]]:
    """Upgrades from the weighted linear absolute quadric, normalised at a few focal lengths around the expected one."""
    if priors is not None:
        centre, focal = priors.centre, priors.focal_mid
        weights = LinearWeights(focal=2 * priors.focal_log_sigma, aspect=2 * priors.aspect_sigma,
                                principal_point=priors.principal_point_sigma_px / focal)
    else:  # the pixels' centroid and spread stand in for the image's centre and a focal length
        flat = pixels.reshape(-1, 2)
        centre = flat.mean(axis=0)
        focal = 2.0 * float(np.sqrt(np.mean(np.sum((flat - centre) ** 2, axis=1))))
        weights = LinearWeights()
    out = []
    for scale in LINEAR_FOCAL_SCALES:
        try:
            out.append(upgrade_from_quadric(linear_absolute_quadric(cameras, centre, scale * focal, weights)))
        except NoSolution:
            continue
    return out


def metric_upgrades(cameras: NDArray[np.float64], pixels: NDArray[np.float64], rng: np.random.Generator,
                    starts: int = UPGRADE_STARTS, priors: IntrinsicsPriors | None = None) -> list[NDArray[np.float64]]:
    """Solutions q = (fx, fy, u0, v0, p) of the upgrade equations (:func:`upgrade_residuals`), distinct, best first.

    Starts: the linear absolute quadric's (:func:`_linear_starts`), then ``starts`` random ones:
    principal point near the first view's pixel centroid, focal lengths of 0.3-3 image spreads,
    the plane at infinity near the affine one. The Jacobian is by central differences.
    """
    centre = pixels[0].mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((pixels[0] - centre) ** 2, axis=1))))
    found: list[tuple[float, NDArray[np.float64]]] = []

    def residuals(q):
        return upgrade_residuals(q, cameras, priors)

    def evaluate(q):
        return _upgrade_linearization(q, cameras, priors)

    def random_start():
        focal = spread * math.exp(rng.uniform(math.log(0.3), math.log(3.0)))
        return np.array([focal, focal * rng.uniform(0.8, 1.25), centre[0] + rng.normal(0, spread / 3),
                         centre[1] + rng.normal(0, spread / 3), *rng.normal(0, 1.0 / focal, 3)])

    for q0 in [*_linear_starts(cameras, pixels, priors), *(random_start() for _ in range(starts))]:
        if residuals(q0) is None:
            continue
        try:
            fit = levenberg_marquardt(evaluate, lambda q, d: q + d, q0, max_iterations=200, relative_tolerance=1e-14)
        except NoSolution:
            continue
        q = fit.state
        if q[0] <= 0 or q[1] <= 0:
            continue
        if not any(abs(q[0] / other[0] - 1) < 1e-6 and abs(q[1] / other[1] - 1) < 1e-6 for _, other in found):
            found.append((math.sqrt(fit.cost / max(len(cameras) - 1, 1)), q))
    found.sort(key=lambda item: item[0])
    return [q for _, q in found]


def _metric_cameras(cameras, points, q):
    """(Rs, ts, k (N, 5), Euclidean points (n, 3)) for upgrade q, or None if a point is behind a camera.

    The upgrade fixes the metric frame up to a similarity that may include a reflection; the
    reflected frame is tried too (at most one of the two puts every point in front).
    """
    for reflection in (np.eye(4), np.diag([1.0, 1.0, -1.0, 1.0])):
        metric = _metric_frame(cameras, points, _upgrade_matrix(q) @ reflection)
        if metric is not None:
            return metric
    return None


def _metric_frame(cameras, points, H):  # noqa: N803
    metric = np.einsum('vij,jk->vik', cameras, H)
    X = np.linalg.solve(H, points)  # noqa: N806
    if np.any(np.abs(X[3]) < 1e-12 * np.abs(X).max()):
        return None
    euclidean = (X[:3] / X[3]).T
    Rs, ts, ks = [], [], []
    for P in metric:  # noqa: N806
        try:
            K, R, t = decompose_projection(P)  # noqa: N806
        except IciError:
            return None
        Rs.append(R)
        ts.append(t)
        ks.append([K[0, 0], K[1, 1], K[0, 2], K[1, 2], 0.0])
    R0, t0 = Rs[0], ts[0]  # noqa: N806  the first camera as the world frame (it is [K_1 | 0] up to rounding)
    euclidean = euclidean @ R0.T + t0
    Rs = [R @ R0.T for R in Rs]
    ts = [t - R @ t0 for R, t in zip(Rs, ts)]
    depths = np.array([euclidean @ R[2] + t[2] for R, t in zip(Rs, ts)])
    if not np.all(depths > 0):
        return None
    k = np.array(ks)
    if np.any(k[:, :2] <= 0):
        return None
    return Rs, ts, k, euclidean


def pose_and_structure(
    observations: Sequence[Mapping[Hashable, ArrayLike]],
    *,
    known_distance: tuple[Hashable, Hashable, float] | None = None,
    rng: np.random.Generator | int | None = 0,
    starts: int = UPGRADE_STARTS,
    sigma_px: float = 1.0,
    allow_minimal: bool = False,
    priors: IntrinsicsPriors | None = None,
    max_relative_sigma: float | None = None,
) -> Reconstruction:
    """Poses, intrinsics and structure from tracks alone (Sec. 6.2).

    Args:
        observations: one dict per view, landmark id -> (u, v).
        known_distance: (id1, id2, metres) to make the result metric.
        rng: seed or generator of the metric upgrade's starts.
        starts: how many starts the metric upgrade tries.
        sigma_px: the pixels' noise: for covariances when the fit cannot estimate it, and the level
            the reconstruction's residuals must be explained by (else Refuted).
        allow_minimal: with exactly 8 views, return the reconstruction when only one of the
            metric upgrades found puts the points in front of the cameras. Off by default: at
            N = 8 the zero-skew equations are as many as the upgrade's unknowns, each of their
            real roots is an exact fit, and a root the search did not find may be the true one
            (measured, bench/structure.md: of 20 Sec. 7.8 scenes 8 exact, 12 refused, none wrong).
        priors: soft priors on every view's intrinsics (needs the image size), in the upgrade and the
            joint fit; their share of each intrinsic's information is reported. None: zero skew alone.
        max_relative_sigma: refuse a reconstruction whose landmarks (those every view sees) have a median
            largest sigma above this fraction of their depth in the first camera: it fits the tracks but
            does not determine the scene (near-critical motion: measured on a 100 deg orbit at 0.5 px with
            zero skew alone, 9 % off with sigmas of 25 % of the depth). The sigmas include the scale's
            (the gauge holds one coordinate of the second camera), so this is a map's test
            (``ici-map-from-bag`` uses MAX_RELATIVE_SIGMA); None (default): no such test.

    Raises:
        InvalidInput: fewer than 8 views or 6 points seen in every view;
        Degenerate: a critical configuration (the refinement cannot fix the unknowns), two
            different reconstructions that fit equally well (ambiguous), or landmarks uncertain by
            more than ``max_relative_sigma`` of their depth;
        NoSolution: no metric upgrade puts the points in front of the cameras;
        Refuted: the best reconstruction's residuals are more than ``sigma_px`` explains, the priors
            contradict the tracks, or a view's fy/fx is outside PLAUSIBLE_ASPECT (no lens makes it: the
            wrong member of a near-critical family, measured on a 200 deg orbit at 0.5 px: 0.64-0.72,
            33 % of the scene off, outside its covariance).
    """
    generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    views = len(observations)
    if views < MIN_VIEWS:
        raise InvalidInput(f'pose and structure with every intrinsic unknown needs N >= {MIN_VIEWS} views, got {views}')
    common = [pid for pid in observations[0] if all(pid in view for view in observations[1:])]
    if len(common) < MIN_POINTS:
        raise InvalidInput(f'{len(common)} landmarks are seen in every view; Sec. 6.2 needs n >= {MIN_POINTS}')
    pixels = np.array([[np.asarray(view[pid], dtype=float) for pid in common] for view in observations])
    if pixels.shape[2:] != (2,) or not np.all(np.isfinite(pixels)):
        raise InvalidInput('every pixel must be two finite numbers')

    if views == MIN_VIEWS and not allow_minimal:
        raise Degenerate('with exactly 8 views the zero-skew constraints only just fix the metric upgrade: several '
                         'reconstructions fit exactly and the data cannot tell which is right; add a view, or pass '
                         'allow_minimal=True to accept a unique candidate')
    cameras, points, rank_residual = projective_factorization(pixels)
    cameras, points = refine_projective(cameras, points, pixels)
    cameras, points = _canonical(cameras, points)
    candidates = []
    for q in metric_upgrades(cameras, pixels, generator, starts, priors):
        metric = _metric_cameras(cameras, points, q)
        if metric is not None:
            candidates.append(metric)
    if not candidates:
        raise NoSolution('no metric upgrade of the projective reconstruction puts every point in front of every camera '
                         f'(the factorization left {rank_residual:.1e} of rank 4)')
    obs_dicts = [{pid: view[pid] for pid in common} for view in observations]
    ids, obs = _flatten(obs_dicts, views, {})
    order = [common.index(pid) for pid in ids]  # the candidates' points are in ``common`` order
    fits = []
    for Rs, ts, k, euclidean in candidates:  # noqa: N806
        fit = refine_metric(Rs, ts, k, euclidean[order], obs, priors, sigma_px)
        if fit is not None:
            fits.append(fit)
    if not fits:
        raise NoSolution('no candidate reconstruction refined to a fit with every point in front of the cameras')
    fits.sort(key=lambda item: item[0].cost)
    best, problem = fits[0]
    m = 2 * len(obs.view)
    sigma, dof = fit_noise(best, problem, sigma_px)
    if not explained_by_noise(best.cost, dof, sigma_px):
        prior = problem.prior(best.state)
        if prior is not None and explained_by_noise(best.cost - float(prior[0] @ prior[0]), dof - problem.prior_rows, sigma_px):
            worst = np.abs(prior[0] / sigma_px).reshape(views, 4).max(axis=0)
            raise Refuted('the intrinsics priors contradict the tracks: the pixels alone fit to the noise, the priors do not '
                          f'(largest prior residuals in sigmas: aspect {worst[0]:.1f}, u0 {worst[1]:.1f}, v0 {worst[2]:.1f}, '
                          f'focal {worst[3]:.1f}); widen them, or pass priors=None')
        raise Refuted(f'the best reconstruction leaves {sigma:.2f} px noise, more than sigma_px {sigma_px:g} explains '
                      f'(chi-square, {dof} dof): these tracks are not views of one rigid scene by zero-skew pinhole cameras '
                      '(a distorting lens bends them: undistort them with its calibration first)')
    for other, _ in fits[1:]:
        if other.cost <= best.cost + max(9.0 * sigma**2, 1e-9 * m) and \
                abs(other.state.k[0, 0] / best.state.k[0, 0] - 1) > AMBIGUITY_FOCAL_GAP:
            raise Degenerate(f'ambiguous: {len(fits)} metric reconstructions refine to costs {best.cost:.3g} and '
                             f'{other.cost:.3g}, within the noise of each other, with focal lengths '
                             f'{best.state.k[0, 0]:.1f} and {other.state.k[0, 0]:.1f}')
    prior_scale = max(sigma, PRIOR_SCALE_FLOOR * sigma_px)
    if priors is not None and abs(prior_scale / sigma_px - 1) > PRIOR_REWEIGHTING:
        # the priors weigh against the pixels' noise: refit at the noise the fit found rather than the one assumed
        # (floored: on exact data a vanishing weight would leave a critical direction to rounding)
        refit = refine_metric(*problem.poses(best.state), best.state.k, best.state.points, obs, priors, prior_scale)
        if refit is not None:
            best, problem = refit
            sigma, dof = fit_noise(best, problem, sigma_px)
    aspects = best.state.k[:, 1] / best.state.k[:, 0]
    if np.any(aspects < PLAUSIBLE_ASPECT[0]) or np.any(aspects > PLAUSIBLE_ASPECT[1]):
        worst = int(np.argmax(np.abs(np.log(aspects))))
        raise Refuted(f'the best reconstruction needs a camera no lens makes: fy/fx {aspects[worst]:.2f} in view {worst} '
                      f'(plausible {PLAUSIBLE_ASPECT[0]}-{PLAUSIBLE_ASPECT[1]}); the motion is near-critical for zero skew '
                      'alone (e.g. an orbit): give priors on the intrinsics')
    covariances, _ = best.linearization.covariances(sigma)  # Degenerate for a critical configuration
    share = best.linearization.prior_share()
    share = None if share is None else share[:4 * views].reshape(views, 4)
    state = best.state
    Rs, ts = problem.poses(state)  # noqa: N806
    intrinsics = [Intrinsics(*(float(c) for c in row[:4])) for row in state.k]
    landmarks = {pid: Landmark(state.points[i], covariances[i], views, float('nan')) for i, pid in enumerate(ids)}
    if max_relative_sigma is not None:
        largest = np.sqrt(np.maximum(np.linalg.eigvalsh(0.5 * (covariances + covariances.transpose(0, 2, 1)))[:, -1], 0.0))
        relative = float(np.median(largest / np.abs(state.points[:, 2])))
        if not relative <= max_relative_sigma:
            raise Degenerate(f'the reconstruction fits the tracks ({math.sqrt(best.cost / m):.2f} px RMS) but does not '
                             f'determine the scene: its landmarks are uncertain by {100 * relative:.0f} % of their depth '
                             f'(limit {100 * max_relative_sigma:.0f} %); the motion is near-critical for unknown, varying '
                             'intrinsics (e.g. a camera that only pans or orbits): give priors on the intrinsics, more '
                             'varied views, or a survey')
    # every other landmark seen by 3 or more views, from the estimated cameras
    rest = [{pid: uv for pid, uv in view.items() if pid not in landmarks} for view in observations]
    if sum(len(view) for view in rest):
        try:
            extra = triangulate_known_motion(list(zip(Rs, ts)), rest, intrinsics=intrinsics, sigma_px=sigma, min_views=3)
            landmarks.update(extra)
        except IciError:  # nothing more to add: the core reconstruction stands
            pass
    scale_known = known_distance is not None
    if scale_known:
        first, second, metres = known_distance
        if first not in landmarks or second not in landmarks:
            raise InvalidInput(f'known_distance names {first!r} and {second!r}: both must be reconstructed')
        length = float(np.linalg.norm(landmarks[first].position - landmarks[second].position))
        if not (metres > 0 and length > 0):
            raise InvalidInput('known_distance must be a positive distance between distinct landmarks')
        factor = metres / length
    else:  # the upgrade's unit is arbitrary (bags/walk's was 1e-5 of its depths, and its learning broke on it)
        factor = 1.0 / float(np.median(np.abs(state.points[:, 2])))
    landmarks = {pid: Landmark(l.position * factor, l.covariance * factor**2, l.views, l.rms_px) for pid, l in landmarks.items()}
    ts = [t * factor for t in ts]
    rms = math.sqrt(best.cost / m)
    return Reconstruction(list(zip(Rs, ts)), intrinsics, landmarks, rms, sigma, scale_known, len(candidates), share)


def refine_metric(Rs, ts, k, points, obs, priors=None, sigma_px=1.0, intrinsics_of_view=None):  # noqa: N803
    """The joint fit of a metric reconstruction from its start: (fit, problem), or None if it leaves the valid region.

    Its gauge: the first camera and the second camera's largest centre coordinate held (the scale).
    ``intrinsics_of_view``: views that share their intrinsics (:class:`~ici_localizer.structure.StructureProblem`)."""
    stations = tuple(GeneralMotion().state_from_pose(R, t) for R, t in zip(Rs[1:], ts[1:]))
    centre = -Rs[1].T @ ts[1]
    axis = int(np.argmax(np.abs(centre)))
    if abs(centre[axis]) < 1e-12:
        return None
    problem = StructureProblem(list(Rs), list(ts), obs, estimate_k=True, station_views=tuple(range(1, len(Rs))),
                               priors=priors, prior_scale_px=sigma_px, intrinsics_of_view=intrinsics_of_view)
    problem = replace(problem, held=(problem.station_columns(0).start + axis,))
    try:
        fit = fit_structure(problem, StructureState(points, problem.shared(k), stations))
    except NoSolution:
        return None
    return fit, problem
