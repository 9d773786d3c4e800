"""Bundle adjustment with constant intrinsics: the refinement after the Kruppa stage.

1. Metric reconstruction: the best pair's motion from E = A^T F A (Kruppa A),
   triangulation, the other views one at a time by PnP (OpenCV, RANSAC), each
   registered view's new tracks triangulated linearly, and a bundle adjustment
   whenever the views have grown by a quarter (COLMAP's incremental mapping).
2. Levenberg-Marquardt over the intrinsics (fx, fy, u0, v0, and the skew s of
   K = [[fx, s, u0], [0, fy, v0], [0, 0, 1]] when it is estimated too), the
   camera poses and the points, on the reprojection error with a Cauchy loss
   (iteratively reweighted). The points are eliminated by the Schur
   complement: each point's 3x3 block is inverted and the reduced camera
   system (q intrinsics + 6 views - 7 unknowns) is solved. The gauge (a
   similarity) is fixed by holding the first camera and the largest
   translation component of the second.
3. The covariance of the intrinsics from the reduced system at the optimum.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse

from ici_geometry import Camera, Intrinsics, rotation_from_rotvec
from ici_geometry.distortion import Distortion
from ici_geometry.errors import Degenerate, IciError, InvalidInput, NoSolution, Refuted
from ici_geometry.least_squares import (
    CAUCHY_SCALE,
    MAX_ITERATIONS,
    LMOptions,
    Nielsen,
    chi_square_quantile,
    levenberg_marquardt,
    robust_sigma,
)
from ici_selfcalib.calibration import Calibration
from ici_selfcalib.essential import motion_from_fundamental, triangulate_views
from ici_selfcalib.kruppa import ImageFrame

BEHIND_RESIDUAL_PX = 1e3  # residual given to an observation whose point is behind the camera
# converged when a step lowers the robust cost by less than this fraction; the IRLS tail below it
# only trades weight between outliers and moves the intrinsics by < 0.01 px (fountain_p11)
RELATIVE_COST_TOLERANCE = 1e-6
MIN_POINTS = 10  # fewer reconstructed points cannot pin the intrinsics down
MAX_ROUNDS = 4  # re-triangulation, a new Cauchy scale and bundle adjustment, until K settles


class Reconstruction:
    """Cameras (R, t) by frame index and points by track id, with the observations that tie them.

    ``skew``: whether K[0, 1] is a free parameter of the adjustment (else it is held at its value, 0).
    ``focal_scales``: None for constant intrinsics; else a focal-length factor per camera (frame),
    K_f = diag(s_f, s_f, 1) K about the principal point, the first camera's held at 1 - the
    varying-focal model against which constant intrinsics are tested.
    """

    def __init__(self, K: NDArray[np.float64], skew: bool = False, radial: ArrayLike = ()) -> None:  # noqa: N803
        self.K = K
        self.skew = skew
        self.radial = np.asarray(radial, dtype=np.float64)  # k1[, k2] of plumb_bob when the lens is estimated too
        self.cameras: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        self.points: dict[int, NDArray[np.float64]] = {}
        self.focal_scales: dict[int, float] | None = None

    @property
    def layout(self) -> Layout:
        return Layout(self.skew, len(self.radial))

    @property
    def distortion(self) -> Distortion:
        return Distortion('plumb_bob', tuple(self.radial))

    def copy(self) -> Reconstruction:
        other = Reconstruction(self.K.copy(), self.skew, self.radial.copy())
        other.cameras = {f: (R.copy(), t.copy()) for f, (R, t) in self.cameras.items()}
        other.points = {k: X.copy() for k, X in self.points.items()}
        other.focal_scales = None if self.focal_scales is None else dict(self.focal_scales)
        return other

    def ideal_pixels(self, pixels: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """What a pinhole with this K sees of raw ``pixels`` (undistorted by the estimated lens), and which are valid."""
        if not len(self.radial):
            return pixels, np.ones(len(pixels), dtype=bool)
        return Camera(Intrinsics.from_matrix(self.K), self.distortion).undistort_pixels(pixels)

    def projection(self, frame: int) -> NDArray[np.float64]:
        R, t = self.cameras[frame]
        return self.K @ np.hstack([R, t[:, None]])

    def drop_close_points(self, tracks) -> int:
        """Remove the points that :func:`close_points` finds; how many."""
        frames, point_ids, cam, pt, _ = _observations(self, tracks)
        if not len(cam):
            return 0
        Rs = np.array([self.cameras[f][0] for f in frames])
        ts = np.array([self.cameras[f][1] for f in frames])
        X = np.array([self.points[k] for k in point_ids])
        depth = np.einsum('mj,mj->m', Rs[cam][:, 2], X[pt]) + ts[cam][:, 2]
        close = close_points(depth, pt, len(point_ids))
        for k in np.flatnonzero(close):
            del self.points[point_ids[k]]
        return int(close.sum())

    def triangulate_tracks(self, tracks, max_error_px: float = 8.0) -> None:
        """Add every track seen by two or more cameras whose DLT point reprojects within ``max_error_px``."""
        frames = sorted(self.cameras)
        ids = sorted(set().union(*(tracks[f].keys() for f in frames)) - self.points.keys())
        if not ids:
            return
        seen = np.array([[k in tracks[f] for f in frames] for k in ids])
        pixels = np.array([[tracks[f].get(k, (0.0, 0.0)) for f in frames] for k in ids], float)
        if len(self.radial):  # triangulate the rays of the estimated lens, as a pinhole sees them
            ideal, valid = self.ideal_pixels(pixels.reshape(-1, 2))
            pixels, seen = ideal.reshape(pixels.shape), seen & valid.reshape(seen.shape)
        enough = seen.sum(axis=1) >= 2
        ids, seen, pixels = [k for k, e in zip(ids, enough) if e], seen[enough], pixels[enough]
        if not ids:
            return
        X = triangulate_views(np.array([self.projection(f) for f in frames]), pixels, seen)
        Rs = np.array([self.cameras[f][0] for f in frames])
        ts = np.array([self.cameras[f][1] for f in frames])
        xc = np.einsum('vij,nj->nvi', Rs, X) + ts  # (n, V, 3)
        with np.errstate(divide='ignore', invalid='ignore'):
            projected = xc @ self.K.T
            errors = np.linalg.norm(projected[..., :2] / projected[..., 2:] - pixels, axis=2)
        good = np.where(seen, (xc[..., 2] > 0) & (errors < max_error_px), True).all(axis=1) & np.isfinite(X).all(axis=1)
        for k, X_k in zip(np.array(ids)[good], X[good]):
            self.points[int(k)] = X_k


CLOSE_POINT_RATIO = 30.0  # a point this many times closer to a camera than the median observation is not trusted


def close_points(depth: NDArray[np.float64], pt: NDArray[np.intp], n_pts: int) -> NDArray[np.bool_]:
    """Per point: is it closer to one of its cameras than 1 / CLOSE_POINT_RATIO of the median observed depth?

    Such a point is a mismatched track triangulated next to a camera far more often than a real one (castle_p30:
    15 of 3091 points at depths of 0.05 where the median is 8). Its information grows as 1 / depth^2, up to
    1e9 times a typical point's, so it would decide the covariance alone: through a radial lens model a
    handful of them put fy's std at 0.06 px where the rest of the scene says 1.5.
    """
    if not len(depth):
        return np.zeros(n_pts, dtype=bool)
    limit = float(np.median(depth[depth > 0])) / CLOSE_POINT_RATIO if np.any(depth > 0) else 0.0
    nearest = np.full(n_pts, np.inf)
    np.minimum.at(nearest, pt, np.where(depth > 0, depth, np.inf))
    return nearest < limit


SEED_INLIER_SHARE = 0.8  # a seed pair needs this share of the best pair's inliers; among those, parallax decides


def seed_pairs(pairs) -> list:
    """The pairs to start a reconstruction from, best first: those with nearly the most inliers by parallax
    (their median distance from the best homography's prediction), as COLMAP weighs its initial pair by
    triangulation angle, then the others by inliers. Sec. 7.1 through a k1 -0.15 lens, every pair with
    all 300 tracks: seeded from the first, frames 0-1 (the least parallax), the adjustment settled at v0
    16 px off (0.55 px RMS at 0.5 px noise), from any other pair at the truth's minimum (0.50 px)."""
    most = max(int(p.estimate.inliers.sum()) for p in pairs)
    qualified = [p for p in pairs if p.estimate.inliers.sum() >= SEED_INLIER_SHARE * most]
    rest = [p for p in pairs if p.estimate.inliers.sum() < SEED_INLIER_SHARE * most]
    return (sorted(qualified, key=lambda p: -p.estimate.parallax_px)
            + sorted(rest, key=lambda p: -int(p.estimate.inliers.sum())))


def initial_reconstruction(pairs, tracks, K: NDArray[np.float64], skew: bool = False,  # noqa: N803
                           radial: ArrayLike = ()) -> Reconstruction:
    """Step 1 of the module docstring from the frame ``pairs`` (tracks.PairEstimate), through ``radial`` if given:
    the seed pair, then every other view registered with ``K`` as it is."""
    reconstruction = seed_reconstruction(pairs, tracks, K, skew, radial)
    register_views(reconstruction, tracks, [f for f in range(len(tracks)) if f not in reconstruction.cameras])
    return reconstruction


def seed_reconstruction(pairs, tracks, K: NDArray[np.float64], skew: bool = False,  # noqa: N803
                        radial: ArrayLike = ()) -> Reconstruction:
    """Two views from the first of :func:`seed_pairs` whose motion from E = K^T F K leaves MIN_POINTS triangulated."""
    used = [p for p in pairs if p.estimate is not None and not p.reason]
    if not used:
        raise NoSolution('no frame pair with a fundamental matrix to start a reconstruction from')
    for seed in seed_pairs(used):  # the next seed where a K far from the truth leaves too few points in front
        i, j = seed.frames
        inl = seed.estimate.inliers
        motion = motion_from_fundamental(seed.estimate.F, K, seed.pts1[inl], seed.pts2[inl])
        reconstruction = Reconstruction(K.copy(), skew, radial)
        reconstruction.cameras[i] = (np.eye(3), np.zeros(3))
        reconstruction.cameras[j] = (motion.R, motion.t)
        reconstruction.triangulate_tracks(tracks)
        if len(reconstruction.points) >= MIN_POINTS:
            break
    return reconstruction


GROWTH_BETWEEN_ADJUSTMENTS = 1.25  # views registered since the last bundle adjustment, as a factor (and up to 4)
GROWTH_ITERATIONS = 15  # per adjustment while growing (its reweighting tail, 30-50 more, moves K by < 0.2 std)


def grown_reconstruction(pairs, tracks, K: NDArray[np.float64], skew: bool = False) -> Reconstruction:  # noqa: N803
    """COLMAP's incremental mapping: the seed pair, then one view at a time (the one seeing most of the points
    first, by PnP with the intrinsics as they are), and a bundle adjustment with the intrinsics free whenever
    the views have grown by GROWTH_BETWEEN_ADJUSTMENTS since the last (after every view up to four).

    The intrinsics settle within the first few views (castle_p30 from a Bougnoux start 40 % short: fx 692 px
    at four views, the truth 690) and every later view is placed with them. Registering all views with the
    start's K and adjusting once (:func:`initial_reconstruction`) placed castle_p30's from the Kruppa K (fx
    577, fy 696) so that 3 of 30 never registered and the adjustment settled with fy 1.2 % long; grown, all
    30 are registered, fx +0.2 %, fy -0.4 %, at a smaller residual (0.234 px RMS against 0.276).
    A view that cannot be placed yet is tried again at the end.
    """
    reconstruction = seed_reconstruction(pairs, tracks, K, skew)
    remaining = [f for f in range(len(tracks)) if f not in reconstruction.cameras]
    adjusted, deferred = len(reconstruction.cameras), []
    while remaining:
        frame = max(remaining, key=lambda f: sum(k in reconstruction.points for k in tracks[f]))
        remaining.remove(frame)
        if register_views(reconstruction, tracks, [frame]):
            deferred.append(frame)
            continue
        views = len(reconstruction.cameras)
        if views <= 4 or views >= GROWTH_BETWEEN_ADJUSTMENTS * adjusted:
            reconstruction.drop_close_points(tracks)
            try:  # a few iterations place the next views well; adjust_rounds converges at the end
                bundle_adjust(reconstruction, tracks, max_iterations=GROWTH_ITERATIONS)
            except NoSolution:
                pass  # too few points yet: the next registration brings more
            reconstruction.triangulate_tracks(tracks)
            adjusted = views
    register_views(reconstruction, tracks, deferred)
    return reconstruction


def register_views(reconstruction: Reconstruction, tracks, frames: Sequence[int], min_points: int = 6) -> list[int]:
    """Add ``frames`` to ``reconstruction`` one at a time, the one seeing most of its points first: its pose by
    PnP inside RANSAC with the reconstruction's K and lens (OpenCV), then every track it completes triangulated.
    Returns the frames that could not be registered (fewer than ``min_points`` points seen, or no PnP)."""
    remaining, failed = list(frames), []
    while remaining:
        def seen(f):
            return [k for k in tracks[f] if k in reconstruction.points]
        frame = max(remaining, key=lambda f: len(seen(f)))
        ids = seen(frame)
        remaining.remove(frame)
        if len(ids) < min_points:
            failed.append(frame)
            continue
        object_points = np.array([reconstruction.points[k] for k in ids])
        image_points = np.array([tracks[frame][k] for k in ids], float)
        lens = np.array([*reconstruction.radial, 0.0, 0.0, 0.0][:4]) if len(reconstruction.radial) else None
        ok, rvec, tvec, _ = cv2.solvePnPRansac(object_points, image_points, reconstruction.K, lens, reprojectionError=4.0,
                                               iterationsCount=500, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            failed.append(frame)
            continue
        reconstruction.cameras[frame] = (cv2.Rodrigues(rvec)[0], tvec.ravel())
        reconstruction.triangulate_tracks(tracks)
    return failed


def _observations(reconstruction: Reconstruction, tracks):
    frames = sorted(reconstruction.cameras)
    point_ids = sorted(reconstruction.points)
    frame_index = {f: k for k, f in enumerate(frames)}
    point_index = {p: k for k, p in enumerate(point_ids)}
    cam, pt, uv = [], [], []
    for f in frames:
        for track, pixel in tracks[f].items():
            if track in point_index:
                cam.append(frame_index[f])
                pt.append(point_index[track])
                uv.append(pixel)
    return frames, point_ids, np.array(cam, int), np.array(pt, int), np.array(uv, float).reshape(-1, 2)


def _unpack(reconstruction: Reconstruction, tracks):
    """Observations, the state as arrays, the free camera parameters, and the focal scales (or None).

    Per camera the parameters are (w, t) and, in the varying-focal model, its focal scale. The
    gauge (a similarity) is fixed by holding the first camera and the largest translation
    component of the second; the first camera's scale is held at 1 (K is its intrinsics).
    """
    frames, point_ids, cam, pt, uv = _observations(reconstruction, tracks)
    K = reconstruction.K
    intr = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *([K[0, 1]] if reconstruction.skew else []), *reconstruction.radial])
    Rs = np.array([reconstruction.cameras[f][0] for f in frames])
    ts = np.array([reconstruction.cameras[f][1] for f in frames])
    X = np.array([reconstruction.points[p] for p in point_ids])
    scales = None if reconstruction.focal_scales is None else np.array([reconstruction.focal_scales.get(f, 1.0) for f in frames])
    q, c = len(intr), 6 if scales is None else 7
    gauge = {*range(q, q + c), q + c + 3 + int(np.argmax(np.abs(ts[1])))}
    keep = np.array([k for k in range(q + c * len(frames)) if k not in gauge])
    return frames, point_ids, cam, pt, uv, intr, Rs, ts, X, keep, scales


@dataclass(frozen=True)
class Layout:
    """The shared parameters of the adjustment: fx, fy, u0, v0, then the skew s if free, then ``radial`` lens terms."""

    skew: bool = False
    radial: int = 0

    @property
    def count(self) -> int:
        return 4 + self.skew + self.radial

    def skew_of(self, intr: NDArray[np.float64]) -> float:
        return float(intr[4]) if self.skew else 0.0

    def radial_of(self, intr: NDArray[np.float64]) -> NDArray[np.float64]:
        return intr[4 + self.skew:]


def intrinsic_matrix(intr: NDArray[np.float64], layout: Layout | None = None) -> NDArray[np.float64]:
    """K from (fx, fy, u0, v0[, s][, k1, k2]); without a layout, a fifth value is the skew."""
    layout = layout or Layout(skew=len(intr) == 5)
    skew = layout.skew_of(intr)
    return np.array([[intr[0], skew, intr[2]], [0, intr[1], intr[3]], [0, 0, 1.0]])


@dataclass(frozen=True)
class BundleFit:
    intrinsics: NDArray[np.float64]  # fx, fy, u0, v0[, s]
    covariance: NDArray[np.float64]  # q x q, of the intrinsics
    sigma_px: float  # RMS reprojection error of the inliers, per coordinate, dof-corrected
    inlier_fraction: float
    median_px: float  # median reprojection error over all observations: comparable between starts
    iterations: int  # Levenberg-Marquardt iterations (over every round, from adjust_from)
    focal_scales: NDArray[np.float64] | None = None  # varying-focal model: each camera's focal factor (first: 1)
    focal_scale_std: NDArray[np.float64] | None = None
    inlier_cost: float = float('nan')  # sum of the inliers' squared residuals (px^2)
    inliers: NDArray[np.bool_] | None = None  # per observation
    residuals: NDArray[np.float64] | None = None  # (m, 2) per observation, px
    converged: bool = True  # False: stopped by the iteration cap while still descending (not a minimum yet)


def _observation_intrinsics(intr, cam, scales, layout: Layout | None = None):
    """fx, fy and skew of each observation's camera: the shared ones, times its focal scale if any."""
    layout = layout or Layout(skew=len(intr) == 5)
    s = 1.0 if scales is None else scales[cam]
    return intr[0] * s, intr[1] * s, layout.skew_of(intr) * s


def _lens(a, b, coefficients):
    """Radial distortion of normalised coordinates: (a', b', g, dg / d rho) with a' = a g, g = 1 + k1 rho + k2 rho^2."""
    rho = a * a + b * b
    g = 1.0 + sum(k * rho ** (i + 1) for i, k in enumerate(coefficients))
    dg = sum((i + 1) * k * rho**i for i, k in enumerate(coefficients)) + 0.0 * rho
    return a * g, b * g, g, dg, rho


def _project(intr, Rs, ts, X, cam, pt, uv, scales=None, layout: Layout | None = None):
    """Reprojection residuals (m, 2), camera-frame points and which observations are behind."""
    layout = layout or Layout(skew=len(intr) == 5)
    xc = (Rs[cam] @ X[pt][:, :, None])[:, :, 0] + ts[cam]
    # an observation whose point is (nearly) behind its camera cannot veto a step: it gets a
    # fixed residual far out in the Cauchy tail and no gradient
    behind = xc[:, 2] <= 1e-6 * np.maximum(np.linalg.norm(xc, axis=1), 1e-12)
    z = np.where(behind, 1.0, xc[:, 2])
    fx, fy, skew = _observation_intrinsics(intr, cam, scales, layout)
    a, b, *_ = _lens(xc[:, 0] / z, xc[:, 1] / z, layout.radial_of(intr))
    r = np.column_stack([fx * a + skew * b + intr[2] - uv[:, 0], fy * b + intr[3] - uv[:, 1]])
    r[behind] = BEHIND_RESIDUAL_PX
    return r, xc, z, behind


def _jacobians(intr, Rs, ts, X, cam, pt, xc, z, behind, scales=None, layout: Layout | None = None):
    """Per observation: d r / d(fx, fy, u0, v0[, s][, k], w, t[, focal scale]) (m, 2, q + c) and d r / d X (m, 2, 3)."""
    layout = layout or Layout(skew=len(intr) == 5)
    m, q, c = len(cam), len(intr), 6 if scales is None else 7
    s = np.ones(m) if scales is None else scales[cam]
    fx, fy, skew = _observation_intrinsics(intr, cam, scales, layout)
    ideal_a, ideal_b = xc[:, 0] / z, xc[:, 1] / z
    a, b, g, dg, rho = _lens(ideal_a, ideal_b, layout.radial_of(intr))
    # d(a', b')/d(a, b), then d(a, b)/d(x_c): the lens between the pinhole and the pixels
    d_lens = np.empty((m, 2, 2))
    d_lens[:, 0, 0] = g + 2 * ideal_a * ideal_a * dg
    d_lens[:, 0, 1] = d_lens[:, 1, 0] = 2 * ideal_a * ideal_b * dg
    d_lens[:, 1, 1] = g + 2 * ideal_b * ideal_b * dg
    d_ab = np.zeros((m, 2, 3))
    d_ab[:, 0, 0], d_ab[:, 0, 2] = 1.0 / z, -ideal_a / z
    d_ab[:, 1, 1], d_ab[:, 1, 2] = 1.0 / z, -ideal_b / z
    pixel_scale = np.zeros((m, 2, 2))
    pixel_scale[:, 0, 0], pixel_scale[:, 0, 1], pixel_scale[:, 1, 1] = fx, skew, fy
    d_proj = pixel_scale @ d_lens @ d_ab  # d(u, v)/d(x_c)
    RX = xc - ts[cam]
    rotation_part = np.zeros((m, 3, 3))  # -[R X]x: d x_c / d w for R <- exp([w]x) R
    rotation_part[:, 0, 1], rotation_part[:, 0, 2], rotation_part[:, 1, 2] = RX[:, 2], -RX[:, 1], RX[:, 0]
    rotation_part[:, 1, 0], rotation_part[:, 2, 0], rotation_part[:, 2, 1] = -RX[:, 2], RX[:, 1], -RX[:, 0]
    J_cam = np.zeros((m, 2, q + c))
    J_cam[:, 0, 0], J_cam[:, 0, 2], J_cam[:, 1, 1], J_cam[:, 1, 3] = a * s, 1.0, b * s, 1.0
    if layout.skew:
        J_cam[:, 0, 4] = b * s
    for i in range(layout.radial):  # d(a', b')/dk_i = (a, b) rho^(i + 1)
        column = 4 + layout.skew + i
        J_cam[:, 0, column] = (fx * ideal_a + skew * ideal_b) * rho ** (i + 1)
        J_cam[:, 1, column] = fy * ideal_b * rho ** (i + 1)
    J_cam[:, :, q:q + 3] = d_proj @ rotation_part
    J_cam[:, :, q + 3:q + 6] = d_proj
    if c == 7:  # d r / d s of this camera's focal scale
        J_cam[:, 0, q + 6] = intr[0] * a + layout.skew_of(intr) * b
        J_cam[:, 1, q + 6] = intr[1] * b
    J_point = d_proj @ Rs[cam]
    J_cam[behind], J_point[behind] = 0.0, 0.0
    return J_cam, J_point


class _Sparsity:
    """Which observation touches which camera and point: fixed while one bundle adjustment runs.

    ``by_cam`` / ``by_point``: sparse 0/1 matrices (cameras x observations, points x observations), so that a
    sum of per-observation blocks over each camera or point is one sparse product. ``pairs``: every two
    observations (o1, o2) of one point in different cameras, with the camera pair they couple, for the
    camera-camera blocks of the Schur complement (a point seen by L cameras couples L (L - 1) / 2 pairs).
    """

    def __init__(self, cam: NDArray[np.intp], pt: NDArray[np.intp], n_cams: int, n_pts: int) -> None:
        m = len(cam)
        ones = np.ones(m)
        self.by_cam = sparse.csr_matrix((ones, (cam, np.arange(m))), shape=(n_cams, m))
        self.by_point = sparse.csr_matrix((ones, (pt, np.arange(m))), shape=(n_pts, m))
        order = np.argsort(pt, kind='stable')
        sorted_pt = pt[order]
        firsts, seconds = [], []
        for offset in range(1, n_cams):  # observations of one point lie together in pt order
            same = np.flatnonzero(sorted_pt[offset:] == sorted_pt[:-offset])
            if not len(same):
                break
            firsts.append(order[same])
            seconds.append(order[same + offset])
        self.first = np.concatenate(firsts) if firsts else np.zeros(0, np.intp)
        self.second = np.concatenate(seconds) if seconds else np.zeros(0, np.intp)
        block = cam[self.first] * n_cams + cam[self.second]
        self.by_pair = sparse.csr_matrix((np.ones(len(block)), (block, np.arange(len(block)))),
                                         shape=(n_cams * n_cams, len(block)))


class _NormalEquations:
    """The Gauss-Newton system of one IRLS step, points eliminated by the Schur complement.

    Camera parameters: the q shared intrinsics then the c of every camera ((w, t), and its focal
    scale in the varying-focal model); ``keep`` drops the gauge columns. The blocks are summed from
    the observations without forming any matrix as large as the Jacobian: U (dense, q + c n_cams
    square), W = Jc^T Jp split into the intrinsics' part per point (A, n_pts x q x 3) and the camera's
    part per observation (B, m x c x 3), V block-diagonal 3x3 per point. The reduced camera system
    S = U - W V^-1 W^T then costs a product per observation and per pair of observations of one point
    (:class:`_Sparsity`), not a dense (q + c n_cams) x 3 n_pts product: castle_p30's 30 views hold
    about 20000 points, each seen by a few of them.
    """

    def __init__(self, r, J_cam, J_point, weights, cam, pt, n_cams, n_pts, keep, q, sparsity: _Sparsity | None = None):
        m, c = len(cam), J_cam.shape[2] - q
        self.q, self.c, self.n_cams, self.cam, self.pt, self.keep = q, c, n_cams, cam, pt, keep
        self.sparsity = sparsity = sparsity or _Sparsity(cam, pt, n_cams, n_pts)
        sw = np.sqrt(weights)
        r_w = r * sw[:, None]
        Jc_w, Jp_w = J_cam * sw[:, None, None], J_point * sw[:, None, None]
        Jc_t = Jc_w.transpose(0, 2, 1)
        outer = (sparsity.by_cam @ (Jc_t @ Jc_w).reshape(m, -1)).reshape(n_cams, q + c, q + c)
        self.blocks = blocks = q + c * np.arange(n_cams)[:, None] + np.arange(c)  # each camera's columns
        n_cp = q + c * n_cams
        self.U = np.zeros((n_cp, n_cp))
        self.U[:q, :q] = outer[:, :q, :q].sum(axis=0)
        self.U[:q, blocks] = outer[:, :q, q:].transpose(1, 0, 2)
        self.U[blocks, :q] = outer[:, q:, :q]
        self.U[blocks[:, :, None], blocks[:, None, :]] = outer[:, q:, q:]
        g = (Jc_t @ r_w[:, :, None])[:, :, 0]
        self.g_c = np.zeros(n_cp)
        self.g_c[:q] = g[:, :q].sum(axis=0)
        self.g_c[blocks] = sparsity.by_cam @ g[:, q:]
        W_obs = Jc_t @ Jp_w  # (m, q + c, 3): this observation's share of W
        self.A = (sparsity.by_point @ W_obs[:, :q].reshape(m, -1)).reshape(n_pts, q, 3)
        self.B = np.ascontiguousarray(W_obs[:, q:])
        self.V = (sparsity.by_point @ (Jp_w.transpose(0, 2, 1) @ Jp_w).reshape(m, 9)).reshape(n_pts, 3, 3)
        self.g_p = sparsity.by_point @ (Jp_w.transpose(0, 2, 1) @ r_w[:, :, None])[:, :, 0]

    def reduced(self, damping: float):
        """The damped reduced camera system S, its right-hand side, and V^-1 per point."""
        q, c, n_cams, cam, pt, sparsity = self.q, self.c, self.n_cams, self.cam, self.pt, self.sparsity
        m, blocks = len(cam), self.blocks
        S = self.U + damping * np.diag(np.maximum(np.diag(self.U), 1e-9))
        V_diag = np.diagonal(self.V, axis1=1, axis2=2)
        # a point seen only from behind has a zero block: a tiny ridge keeps the elimination defined
        ridge = 1e-9 * max(float(V_diag.max(initial=0.0)), 1e-12)
        V_inv = np.linalg.inv(self.V + (damping * V_diag + ridge)[:, :, None] * np.eye(3))
        AV = self.A @ V_inv  # (n_pts, q, 3)
        BV = self.B @ V_inv[pt]  # (m, c, 3)
        B_t = self.B.transpose(0, 2, 1)
        S[:q, :q] -= np.einsum('pia,pja->ij', AV, self.A)
        shared = (sparsity.by_cam @ (AV[pt] @ B_t).reshape(m, -1)).reshape(n_cams, q, c)
        S[:q, blocks] -= shared.transpose(1, 0, 2)
        S[blocks, :q] -= shared.transpose(0, 2, 1)
        own = (sparsity.by_cam @ (BV @ B_t).reshape(m, -1)).reshape(n_cams, c, c)
        S[blocks[:, :, None], blocks[:, None, :]] -= own
        if len(sparsity.first):
            coupled = (BV[sparsity.first] @ B_t[sparsity.second]).reshape(len(sparsity.first), -1)
            cross = (sparsity.by_pair @ coupled).reshape(n_cams, n_cams, c, c)
            cross = cross.transpose(0, 2, 1, 3).reshape(n_cams * c, n_cams * c)
            camera_part = S[q:, q:]
            camera_part -= cross + cross.T  # pairs are listed once: (k1, k2) and its mirror (k2, k1)
        rhs = -self.g_c
        rhs[:q] += np.einsum('pia,pa->i', AV, self.g_p)
        rhs[blocks] += sparsity.by_cam @ (BV @ self.g_p[pt][:, :, None])[:, :, 0]
        keep = self.keep
        return S[np.ix_(keep, keep)], rhs[keep], V_inv

    def predicted_reduction(self, damping: float, d_c, d_p) -> float:
        """Decrease of the weighted squared residuals the linear model promises for this step."""
        D_c = np.maximum(np.diag(self.U), 1e-9)
        D_p = np.diagonal(self.V, axis1=1, axis2=2)
        gradient_term = float(self.g_c @ d_c + np.sum(self.g_p * d_p))
        return -gradient_term + damping * float(D_c @ d_c**2 + np.sum(D_p * d_p**2))

    def step(self, damping: float):
        S, rhs, V_inv = self.reduced(damping)
        d_keep = np.linalg.solve(S, rhs)
        d_c = np.zeros(self.U.shape[0])
        d_c[self.keep] = d_keep
        # W_p^T d_c: the intrinsics' part, then each observation's camera
        W_t_d = self.A.transpose(0, 2, 1) @ d_c[:self.q] + self.sparsity.by_point @ np.einsum(
            'oca,oc->oa', self.B, d_c[self.blocks][self.cam])
        d_p = -(V_inv @ (self.g_p + W_t_d)[:, :, None])[:, :, 0]
        return d_c, d_p


def _projected_sums(J_cam, J_point, weights, cam, pt, n_cams: int, q: int, residuals=None):
    """The camera parameters' information with the points eliminated, and (with ``residuals``) the sum of each
    point's score outer product g_p g_p^T, both (n_cp, n_cp), and the number of projected rows behind them.

    Each point's weighted rows are projected onto the orthogonal complement of its own Jacobian (the last
    2L - 3 columns of a complete QR of its 2L x 3 J_p): min over dX of |J_c dc + J_p dX + r|^2 is
    |P (J_c dc + r)|^2, so the points are eliminated exactly and the information J_c^T P J_c is positive
    semidefinite by construction. The Schur complement U - W V^-1 W^T is the same matrix in exact arithmetic,
    but it subtracts; a point close to a camera (castle_p30 grown through a lens: V up to 5e13 against a
    median of 2e4) leaves it cancelled to garbage, with negative diagonal entries and standard deviations of
    0.01 px. A point with fewer than two weighted observations carries no information and is left out; one
    whose rays are parallel loses its fourth-and-later direction too (conservative).
    """
    c = J_cam.shape[2] - q
    n_cp = q + c * n_cams
    information = np.zeros((n_cp, n_cp))
    scores_outer = None if residuals is None else np.zeros((n_cp, n_cp))
    rows_used = 0
    used = np.flatnonzero(weights > 0)
    order = used[np.argsort(pt[used], kind='stable')]
    counts = np.bincount(pt[order], minlength=int(pt.max(initial=-1)) + 1)
    starts = np.concatenate([[0], np.cumsum(counts)])
    sw = np.sqrt(weights)
    for length in np.unique(counts[counts >= 2]):
        points = np.flatnonzero(counts == length)
        obs = order[starts[points][:, None] + np.arange(length)]  # (points, L)
        J_p = (J_point[obs] * sw[obs][:, :, None, None]).reshape(len(points), 2 * length, 3)
        J_c = np.zeros((len(points), length, 2, n_cp))
        J_c[:, :, :, :q] = J_cam[obs][:, :, :, :q]
        columns = q + c * cam[obs][:, :, None] + np.arange(c)  # (points, L, c)
        rows = np.broadcast_to(np.arange(len(points))[:, None, None], columns.shape)
        views = np.broadcast_to(np.arange(length)[None, :, None], columns.shape)
        for axis in range(2):
            J_c[rows, views, axis, columns] = J_cam[obs][:, :, axis, q:]
        J_c = (J_c * sw[obs][:, :, None, None]).reshape(len(points), 2 * length, n_cp)
        Q, _ = np.linalg.qr(J_p, mode='complete')
        complement = Q[:, :, 3:].transpose(0, 2, 1)
        projected = complement @ J_c  # (points, 2L - 3, n_cp)
        flat = projected.reshape(-1, n_cp)
        information += flat.T @ flat
        rows_used += len(flat)
        if residuals is not None:
            r = (residuals[obs] * sw[obs][:, :, None]).reshape(len(points), 2 * length)
            scores = (projected.transpose(0, 2, 1) @ (complement @ r[:, :, None]))[:, :, 0]
            scores_outer += scores.T @ scores
    return information, scores_outer, rows_used


def reduced_information(J_cam, J_point, weights, cam, pt, n_cams: int, keep, q: int) -> NDArray[np.float64]:
    """The camera parameters' information with the points eliminated, over the ``keep`` columns
    (:func:`_projected_sums`: positive semidefinite by construction, unlike the Schur subtraction)."""
    information, _, _ = _projected_sums(J_cam, J_point, weights, cam, pt, n_cams, q)
    return information[np.ix_(keep, keep)]


def _linearized(reconstruction: Reconstruction, tracks):
    """The reconstruction's observations, residuals and Jacobians at its current state (as bundle_adjust sees it)."""
    frames, point_ids, cam, pt, uv, intr, Rs, ts, X, keep, scales = _unpack(reconstruction, tracks)
    layout = reconstruction.layout
    r, xc, z, behind = _project(intr, Rs, ts, X, cam, pt, uv, scales, layout)
    J_cam, J_point = _jacobians(intr, Rs, ts, X, cam, pt, xc, z, behind, scales, layout)
    return frames, point_ids, cam, pt, keep, intr, r, xc, behind, J_cam, J_point


def robust_intrinsics_covariance(reconstruction: Reconstruction, tracks, fit: BundleFit) -> NDArray[np.float64]:
    """The intrinsics' covariance that holds when the pixel errors are not what the model says: the larger of
    the model's (sigma^2 S^-1, ``fit.covariance``) and the sandwich estimate S^-1 M S^-1 with each point a
    cluster (Huber-White; M sums each point's score g_p g_p^T, its projected rows times its projected
    residuals; scaled by rows / degrees of freedom, HC1), combined as C_model + (C_sandwich - C_model)_+
    (the positive part of the difference), so that it is at least either in every direction.

    On ideal data both estimate the same matrix. Where the noise differs from point to point, and most where
    the points that fix the intrinsics are the noisier ones (a lens's blur towards the border), the model's
    pooled sigma makes its stds too small and the sandwich's are not (tests/selfcalib/test_bundle_normal.py).
    On fountain_p11 and castle_p30 it gives 1.0-1.35x the model's stds; castle's u0, 0.7 px from the truth,
    went from 4.3 to 3.6 stds off.
    """
    frames, point_ids, cam, pt, keep, intr, r, xc, behind, J_cam, J_point = _linearized(reconstruction, tracks)
    inliers = fit.inliers if fit.inliers is not None and len(fit.inliers) == len(cam) else \
        np.linalg.norm(r, axis=1) < 3 * CAUCHY_SCALE * max(fit.sigma_px, 1e-12)  # the fit's own, where it has them
    trusted = inliers & ~close_points(np.where(behind, -1.0, xc[:, 2]), pt, len(point_ids))[pt]
    q = len(intr)
    information, scores_outer, rows_used = _projected_sums(J_cam, J_point, trusted.astype(float), cam, pt,
                                                           len(frames), q, r)
    S_inv = np.linalg.pinv(information[np.ix_(keep, keep)])
    correction = rows_used / max(rows_used - len(keep), 1)  # HC1: the fitted residuals are smaller than the errors
    sandwich = correction * (S_inv @ scores_outer[np.ix_(keep, keep)] @ S_inv)[:q, :q]
    return at_least(fit.covariance[:q, :q], sandwich)


def at_least(covariance: NDArray[np.float64], other: NDArray[np.float64]) -> NDArray[np.float64]:
    """C + (other - C)_+: the smallest covariance (in the PSD order along the difference's eigenvectors) that is
    at least C and at least ``other`` in every direction."""
    values, vectors = np.linalg.eigh(other - covariance)
    return covariance + (vectors * np.maximum(values, 0.0)) @ vectors.T


JACKKNIFE_GROUPS = 5
JACKKNIFE_MIN_VIEWS = 10  # each dropped group at most a fifth of the views, so its fit stays near the full one
JACKKNIFE_ITERATIONS = 10  # from the full solution; castle_p30: stds within 5 % of 30 iterations' (fy 8.1 against 8.5 px)


def view_jackknife_covariance(reconstruction: Reconstruction, tracks,
                              groups: int = JACKKNIFE_GROUPS) -> NDArray[np.float64] | None:
    """The intrinsics' delete-group jackknife covariance over the views (Shao and Tu, The Jackknife and
    Bootstrap, Sec. 5.2): the views in ``groups`` interleaved groups (every G-th along the sequence), each
    dropped in turn and the adjustment rerun from the full solution (JACKKNIFE_ITERATIONS);
    C_J = (G - 1) / G sum_g (theta_g - mean)(theta_g - mean)^T.

    Every per-observation error model, the sandwich's too, takes the views as exchangeable samples of one
    camera. What differs from view to view (focus breathing, a lens model that fits some views worse, a
    view whose points sit where the others have none) shows only when views are left out. castle_p30: its
    fy and v0 moved by up to 12 and 6 px as groups were dropped, jackknife stds 5x the sandwich's (8.5 and
    3.7 px); fountain_p11: 0.6-1.1x. None below JACKKNIFE_MIN_VIEWS views, or when a group's fit fails.
    """
    frames = sorted(reconstruction.cameras)
    if len(frames) < max(JACKKNIFE_MIN_VIEWS, 2 * groups):
        return None
    estimates = []
    for g in range(groups):
        dropped = set(frames[g::groups])
        subset = reconstruction.copy()
        for frame in dropped:
            del subset.cameras[frame]
        kept_tracks = [{} if k in dropped else track for k, track in enumerate(tracks)]
        try:
            estimates.append(bundle_adjust(subset, kept_tracks, max_iterations=JACKKNIFE_ITERATIONS).intrinsics)
        except IciError:
            return None
    deviations = np.array(estimates) - np.mean(estimates, axis=0)
    return (groups - 1) / groups * deviations.T @ deviations


@dataclass(frozen=True)
class _BundleProblem:
    """What stays fixed while the bundle adjustment moves (intrinsics, poses, points, focal scales)."""

    cam: NDArray[np.intp]
    pt: NDArray[np.intp]
    uv: NDArray[np.float64]
    keep: NDArray[np.intp]
    n_cams: int
    n_pts: int
    q: int  # shared intrinsics
    c: int  # parameters per camera
    c_scale: float  # Cauchy scale (px)
    layout: Layout = Layout()
    sparsity: _Sparsity | None = None

    def linearize(self, state) -> _BundleLinearization:
        return _BundleLinearization(self, state)

    def retract(self, state, step):
        intr, Rs, ts, X, scales = state
        d_c, d_p = step
        d_pose = d_c[self.q:].reshape(self.n_cams, self.c)
        Rs_new = np.array([rotation_from_rotvec(w) @ R for w, R in zip(d_pose[:, :3], Rs)])
        return intr + d_c[:self.q], Rs_new, ts + d_pose[:, 3:6], X + d_p, None if scales is None else scales + d_pose[:, 6]


class _BundleLinearization:
    """The bundle problem at one state: its robust (Cauchy) cost now; Jacobians and the Schur system
    (:class:`_NormalEquations`, weighted by IRLS) only when the LM steps from it."""

    def __init__(self, problem: _BundleProblem, state) -> None:
        self.problem, self.state = problem, state
        intr, Rs, ts, X, scales = state
        self.r, self.xc, self.z, self.behind = _project(intr, Rs, ts, X, problem.cam, problem.pt, problem.uv, scales,
                                                        problem.layout)
        c2 = problem.c_scale**2
        self.cost = float(np.sum(c2 * np.log1p(np.sum(self.r**2, axis=1) / c2)))
        self._normal: _NormalEquations | None = None

    def normal(self) -> _NormalEquations:
        if self._normal is None:
            p = self.problem
            intr, Rs, ts, X, scales = self.state
            J_cam, J_point = _jacobians(intr, Rs, ts, X, p.cam, p.pt, self.xc, self.z, self.behind, scales, p.layout)
            weights = 1.0 / (1.0 + np.sum(self.r**2, axis=1) / p.c_scale**2)  # Cauchy
            self._normal = _NormalEquations(self.r, J_cam, J_point, weights, p.cam, p.pt, p.n_cams, p.n_pts, p.keep, p.q,
                                            p.sparsity)
        return self._normal

    def step(self, damping: float):
        try:
            return self.normal().step(damping)
        except np.linalg.LinAlgError:
            return None

    def predicted_reduction(self, damping: float, step) -> float:
        return self.normal().predicted_reduction(damping, *step)


def bundle_adjust(reconstruction: Reconstruction, tracks, *, max_iterations: int = 50,
                  hold_intrinsics: bool = False) -> BundleFit:
    """Refine intrinsics, poses and points in place (Levenberg-Marquardt, Cauchy loss by IRLS).

    ``hold_intrinsics``: the intrinsics (and lens) stay as they are, only poses and points move;
    the fit's covariance of the intrinsics is then zero.

    The shared :func:`~ici_geometry.least_squares.levenberg_marquardt` with the Schur complement
    (:class:`_NormalEquations`) as its linear algebra and Nielsen's damping. The gauge (a
    similarity) is fixed by holding the first camera and the largest translation component of
    the second. Stops when a step changes the robust cost by less than RELATIVE_COST_TOLERANCE or
    no damping makes it descend.
    """
    if len(reconstruction.cameras) < 2 or len(reconstruction.points) < MIN_POINTS:
        raise NoSolution(f'bundle adjustment needs 2 cameras and {MIN_POINTS} points, got '
                         f'{len(reconstruction.cameras)} and {len(reconstruction.points)}')
    frames, point_ids, cam, pt, uv, intr, Rs, ts, X, keep, scales = _unpack(reconstruction, tracks)
    n_cams, n_pts, q = len(frames), len(point_ids), len(intr)
    c = 6 if scales is None else 7
    layout = reconstruction.layout
    if hold_intrinsics:
        keep = keep[keep >= q]

    r, xc, z, behind = _project(intr, Rs, ts, X, cam, pt, uv, scales, layout)
    # Cauchy scale from the robust spread of the starting residuals (2-D per observation)
    c_scale = CAUCHY_SCALE * (robust_sigma(np.linalg.norm(r, axis=1), 2) + 1e-6)

    problem = _BundleProblem(cam, pt, uv, keep, n_cams, n_pts, q, c, c_scale, layout, _Sparsity(cam, pt, n_cams, n_pts))
    # Nielsen's damping update: on this ill-conditioned problem (depth and baseline trade off) the
    # classic x10 / /10 rule zig-zags. A cost ~0 is noise-free data fitted to 1e-9 px RMS.
    options = LMOptions(max_iterations=max_iterations, relative_tolerance=RELATIVE_COST_TOLERANCE,
                        absolute_cost=1e-18 * len(cam), damping=Nielsen(limit=1e10))
    fit = levenberg_marquardt(problem.linearize, problem.retract, (intr, Rs, ts, X, scales), options=options)
    intr, Rs, ts, X, scales = fit.state
    r, xc, z, behind = fit.linearization.r, fit.linearization.xc, fit.linearization.z, fit.linearization.behind
    iteration = fit.iterations

    # covariance of the intrinsics: sigma^2 (S^-1)[:4, :4] of the undamped reduced system of the
    # inliers, unweighted: the Cauchy weights (< 1 even on clean residuals) would inflate it ~10 %
    inliers = np.linalg.norm(r, axis=1) < 3 * c_scale
    J_cam, J_point = _jacobians(intr, Rs, ts, X, cam, pt, xc, z, behind, scales, layout)
    trusted = inliers & ~close_points(np.where(behind, -1.0, xc[:, 2]), pt, n_pts)[pt]  # (close_points: why)
    S = reduced_information(J_cam, J_point, trusted.astype(float), cam, pt, n_cams, keep, q)
    dof = max(2 * int(inliers.sum()) - (len(keep) + 3 * n_pts), 1)
    sigma_px = math.sqrt(float(np.sum(r[inliers] ** 2)) / dof)
    full_covariance = sigma_px**2 * np.linalg.pinv(S)
    # the gauge columns come after the intrinsics; held intrinsics are not in the system at all
    covariance = np.zeros((q, q)) if hold_intrinsics else full_covariance[:q, :q]
    scale_std = None
    if scales is not None:
        position = {int(k): i for i, k in enumerate(keep)}
        variances = [full_covariance[position[q + c * k + 6], position[q + c * k + 6]] if q + c * k + 6 in position else 0.0
                     for k in range(n_cams)]
        scale_std = np.sqrt(np.maximum(variances, 0.0))
        reconstruction.focal_scales = {f: float(s) for f, s in zip(frames, scales)}
    for k, f in enumerate(frames):
        reconstruction.cameras[f] = (Rs[k], ts[k])
    for k, p in enumerate(point_ids):
        reconstruction.points[p] = X[k]
    reconstruction.K = intrinsic_matrix(intr, layout)
    reconstruction.radial = layout.radial_of(intr).copy()
    median_px = float(np.median(np.linalg.norm(r, axis=1)))
    return BundleFit(intr, covariance, sigma_px, float(inliers.mean()), median_px, iteration, scales, scale_std,
                     float(np.sum(r[inliers] ** 2)), inliers, r, fit.status != MAX_ITERATIONS)


def intrinsics_covariance(reconstruction: Reconstruction, tracks, sigma_px: float) -> NDArray[np.float64]:
    """Covariance of (fx, fy, u0, v0[, s]) for Gaussian pixel noise sigma_px, linearised at this state.

    At the true cameras and points this is the Cramer-Rao bound of the bundle
    adjustment: no unbiased self-calibration from these tracks does better.
    """
    frames, _, cam, pt, keep, intr, _, _, _, J_cam, J_point = _linearized(reconstruction, tracks)
    S = reduced_information(J_cam, J_point, np.ones(len(cam)), cam, pt, len(frames), keep, len(intr))
    return sigma_px**2 * np.linalg.pinv(S)[:len(intr), :len(intr)]


FOCAL_RETRIES = (1.4, 0.7, 2.0)  # focal scalings tried when no start fits the tracks to the noise
# the focal lengths a bundle adjustment may end at, in image sizes (COLMAP's bogus-camera filter): at 4 px of noise
# on Sec. 7.1's 4 views a grown reconstruction settled in a near-affine minimum, fx 7599 +- 159 px for the truth's 840,
# at a smaller residual (3.76 px RMS) than the truth's basin (3.88)
FOCAL_RANGE = (0.1, 10.0)
# a second start at the image centre unless the Kruppa principal point is this close to it (fraction of
# the image size; Sec. 7.1 scenario: ~5 %, fountain_p11: 17 %)
CENTRED_START_SKIP = 0.10


def adjust_from(result, tracks, K: NDArray[np.float64], skew: bool = False) -> tuple[Reconstruction, BundleFit] | None:
    """Reconstruct from K view by view (:func:`grown_reconstruction`), then rounds of bundle adjustment until
    the intrinsics settle.

    Each round first triangulates the tracks that the refined cameras now
    explain, and starts the Cauchy scale afresh from the current residuals.
    The intrinsics have settled when a round moves each by less than a tenth
    of its standard deviation: further change is statistically irrelevant.
    """
    reconstruction = grown_reconstruction(result.pairs, tracks, K, skew)
    if len(reconstruction.cameras) < 2 or len(reconstruction.points) < MIN_POINTS:
        return None
    return adjust_rounds(reconstruction, tracks)


def adjust_rounds(reconstruction: Reconstruction, tracks) -> tuple[Reconstruction, BundleFit]:
    """Rounds of triangulation and bundle adjustment until the shared parameters settle (:func:`adjust_from`)."""
    previous, iterations = None, 0
    for _ in range(MAX_ROUNDS):
        reconstruction.triangulate_tracks(tracks)
        reconstruction.drop_close_points(tracks)
        fit = bundle_adjust(reconstruction, tracks)
        iterations += fit.iterations
        std = np.sqrt(np.maximum(np.diag(fit.covariance), 0.0))
        if previous is not None and np.all(np.abs(fit.intrinsics - previous) <= 0.1 * std):
            break
        previous = fit.intrinsics
    return reconstruction, replace(fit, iterations=iterations)


@dataclass(frozen=True)
class FocalVariation:
    """The varying-focal model fitted from the constant-K solution: does the focal length change?"""

    focal_lengths: NDArray[np.float64]  # per registered keyframe, px (fx of each)
    std: NDArray[np.float64]  # their standard deviations (the first keyframe's is 0: the reference)
    chi_square: float  # sum over the other keyframes of ((f_k / f_0 - 1) / std_k)^2
    limit: float  # its 1 - 1e-3 quantile for constant intrinsics
    sigma_px: float  # the varying model's reprojection RMS

    @property
    def spread(self) -> float:
        """Largest over smallest focal length, minus one."""
        return float(self.focal_lengths.max() / self.focal_lengths.min() - 1.0)


CONSTANCY_SIGNIFICANCE = 1e-3
MAX_FOCAL_VARIATION = 0.02  # per-keyframe focal lengths of a free fit further apart than this refute constancy


def focal_variation(reconstruction: Reconstruction, tracks) -> FocalVariation:
    """Free each keyframe's focal length (a common factor on fx, fy) and bundle-adjust a copy again.

    If the intrinsics are constant, the factors differ from one only by their noise:
    the chi-square of their deviations (from the first keyframe's, the reference)
    stays below its quantile. A zoom shows as a trend far beyond it (the synthetic
    zoom bag: chi-square 27000 for a limit of 31).
    """
    trial = reconstruction.copy()
    trial.focal_scales = {f: 1.0 for f in trial.cameras}
    fit = bundle_adjust(trial, tracks)
    scales, std = fit.focal_scales, fit.focal_scale_std
    chi_square = float(np.sum(((scales[1:] - 1.0) / np.maximum(std[1:], 1e-12)) ** 2))
    return FocalVariation(fit.intrinsics[0] * scales, fit.intrinsics[0] * std, chi_square,
                          chi_square_quantile(1.0 - CONSTANCY_SIGNIFICANCE, len(scales) - 1), fit.sigma_px)


def start_K(calibration: Calibration, skew: bool) -> NDArray[np.float64]:  # noqa: N802
    """A Kruppa calibration's K as a bundle adjustment's start: its skew zeroed unless the skew is estimated."""
    K = calibration.K.copy()
    if not skew:
        K[0, 1] = 0.0
    return K


MIN_INLIER_SHARE = 0.9  # of the most inliers any start kept, for a start's fit to compete on its median


def _best_adjustment(candidates):
    """The start's fit with the smallest median reprojection error among those that keep nearly as many
    observations as the best of them. The median alone favours a wrong minimum that calls most of the
    tracks outliers (Sec. 7.1 at 4 px: a start at twice the focal length kept 392 of 1176 observations and
    won on its median, 3.23 px against 3.39, with fx 533 +- 46 px against the truth's 840)."""
    if not candidates:
        return None
    most = max(int(np.sum(fit.inliers)) for _, fit in candidates)
    return min((c for c in candidates if np.sum(c[1].inliers) >= MIN_INLIER_SHARE * most), key=lambda c: c[1].median_px)


def refine_calibration(
    result, tracks: Sequence[Mapping[int, tuple[float, float]]], image_size: tuple[int, int], *, skew: bool = False,
    max_focal_variation: float | None = MAX_FOCAL_VARIATION, radial: int = 2,
) -> Calibration:
    """The Kruppa calibration refined by bundle adjustment over the tracks (with the skew if ``skew``).

    The result describes itself: its K, standard deviations, residual (px)
    and iterations are the bundle adjustment's; ``initial`` is the Kruppa
    calibration it started from (with that stage's pair weights).

    With ``radial`` (1 or 2, 0: none) the lens's radial terms are then estimated too and kept if the
    tracks need them (:func:`lens_evidence`); the result carries them in ``distortion``.

    Constant intrinsics are then tested (:func:`focal_variation`), with the lens as chosen (so an
    unmodelled lens is not taken for a zoom): if freeing
    each keyframe's focal length changes them by more than ``max_focal_variation``
    and beyond their noise, the calibration is refused (:class:`Refuted`) - a
    zooming camera's "constant K" is some average with a small, wrong std.
    ``None`` skips the test.

    Near critical motions the Kruppa principal point is poorly determined
    (fountain_p11: v0 off by a quarter of the image height) and the bundle
    adjustment from it can settle in a wrong minimum. So it starts twice, from
    the Kruppa K and from the Kruppa focal lengths with the principal point at
    the image centre (the start of Sec. 6.1), and keeps the fit with the
    smaller median reprojection error; the second start is skipped when the
    Kruppa principal point is already within ``CENTRED_START_SKIP`` of the
    image size from the centre (the same basin), or when the first start's adjustment ended
    there, fitting the tracks to the noise (fountain_p11, castle_p30: 2-3 s saved, the same
    result). If that still fits the tracks worse than
    the pixel noise the fundamental matrices measured, it restarts with the
    focal lengths scaled by ``FOCAL_RETRIES``.
    """
    noise = float(np.median([p.estimate.sigma_px for p in result.pairs if p.estimate is not None and not p.reason]))
    kruppa_K = start_K(result.calibration, skew)
    centred_K = kruppa_K.copy()
    centred_K[:2, 2] = ImageFrame.for_image(image_size).center
    starts = [kruppa_K]
    if np.hypot(*(kruppa_K[:2, 2] - centred_K[:2, 2])) > CENTRED_START_SKIP * max(image_size):
        starts.append(centred_K)
    def at_noise(fit: BundleFit) -> bool:  # fits as well as the noise allows
        return fit.sigma_px <= 1.5 * max(noise, 0.1)

    best, candidates = None, []
    for scale in (1.0, *FOCAL_RETRIES):
        adjusted = None
        for start in starts:
            if start is centred_K and adjusted is not None and at_noise(adjusted[1]) and np.hypot(
                    *(adjusted[0].K[:2, 2] - centred_K[:2, 2])) <= CENTRED_START_SKIP * max(image_size):
                continue  # the Kruppa start settled at the noise level near the centre: where this one would lead
            K = start.copy()
            K[0, 0] *= scale
            K[1, 1] *= scale
            if (adjusted := adjust_from(result, tracks, K, skew)) is not None:
                candidates.append(adjusted)
        best = _best_adjustment(candidates)
        if best is not None and at_noise(best[1]):
            break
    if best is None:
        raise NoSolution('bundle adjustment: too little of the scene could be reconstructed')
    reconstruction, fit = best
    if len(reconstruction.cameras) < 3:
        # two views hold 7 numbers (their F) for 9 unknowns (4 intrinsics, 5 of the motion): the fit's
        # covariance is singular, and its pseudo-inverse reads the undetermined directions as exact (random
        # pixels in 6 frames reconstructed 2 views of 11 points: fx 224 +- 1e-8 px)
        raise Degenerate(f'only {len(reconstruction.cameras)} of {len(tracks)} views could be reconstructed together: '
                         'two views cannot determine the intrinsics')
    lens = None
    if radial:
        lens = lens_evidence(result, reconstruction, tracks, radial, image_size)
        if lens.significant:
            reconstruction, fit = lens.reconstruction, lens.fit
    check_focal_range(fit, image_size)
    check_constancy(reconstruction, tracks, fit, max_focal_variation,
                    lens.describe() if lens is not None else 'with no lens modelled')
    kruppa = result.calibration
    return calibration_from_fit(reconstruction, fit, kruppa.method + '+bundle adjustment', initial=kruppa,
                                lens_statistic=lens.statistic if lens is not None else float('nan'), tracks=tracks)


def check_focal_range(fit: BundleFit, image_size: tuple[int, int]) -> None:
    """Raise :class:`NoSolution` if the fit's focal lengths lie outside FOCAL_RANGE image sizes."""
    side = float(max(image_size))
    if not all(FOCAL_RANGE[0] * side < f < FOCAL_RANGE[1] * side for f in fit.intrinsics[:2]):
        raise NoSolution(f'the bundle adjustment settled at focal lengths {fit.intrinsics[0]:.0f}, {fit.intrinsics[1]:.0f} '
                         f'px, outside {FOCAL_RANGE[0]:g}-{FOCAL_RANGE[1]:g}x the image size ({side:.0f} px)')


def check_constancy(reconstruction: Reconstruction, tracks, fit: BundleFit, max_focal_variation: float | None,
                    lens: str) -> None:
    """Raise :class:`Refuted` if a focal length per keyframe (:func:`focal_variation`) moves them further apart
    than ``max_focal_variation`` and beyond their noise (None: no test; ``lens``: how the lens was modelled)."""
    if max_focal_variation is None or len(reconstruction.cameras) < 3:
        return
    variation = focal_variation(reconstruction, tracks)
    if variation.chi_square > variation.limit and variation.spread > max_focal_variation:
        low, high = variation.focal_lengths.min(), variation.focal_lengths.max()
        raise Refuted(
            f'intrinsics not constant: with a focal length of its own per keyframe the bundle adjustment finds '
            f'{low:.0f}-{high:.0f} px ({100 * variation.spread:.0f}% apart; chi-square {variation.chi_square:.0f} > '
            f'{variation.limit:.0f}) and {variation.sigma_px:.2f} px RMS instead of {fit.sigma_px:.2f}, {lens}: a zoom '
            "or a focus change, not the lens; for a zooming camera use ici_localizer's per-frame intrinsics",
        )


def calibration_from_fit(reconstruction: Reconstruction, fit: BundleFit, method: str, *, initial: Calibration | None = None,
                         lens_statistic: float = float('nan'), tracks=None, jackknife: bool = True,
                         between_views: NDArray[np.float64] | None = None) -> Calibration:
    """The Calibration a bundle adjustment's intrinsics (and their covariance) describe; with the ``tracks`` it
    was fitted to, the covariance is :func:`robust_intrinsics_covariance` (at least the model's) and at least
    the views' jackknife: :func:`view_jackknife_covariance` if ``jackknife``, else ``between_views`` (an
    earlier solve's, of the same parameters), if given."""
    if tracks is not None:
        covariance = robust_intrinsics_covariance(reconstruction, tracks, fit)
        if jackknife:
            between_views = view_jackknife_covariance(reconstruction, tracks)
        if between_views is not None:
            covariance = at_least(covariance, between_views)
        fit = replace(fit, covariance=covariance)
    else:
        between_views = None
    fx, fy, u0, v0 = (float(v) for v in fit.intrinsics[:4])
    std = np.sqrt(np.maximum(np.diag(fit.covariance), 0.0))
    stds = {'fx': float(std[0]), 'fy': float(std[1]), 'u0': float(std[2]), 'v0': float(std[3])}
    layout = reconstruction.layout
    stds.update({name: float(std[4 + layout.skew + i]) for i, name in enumerate(('k1', 'k2')[:layout.radial])})
    names = ('fx', 'fy', 'u0', 'v0') + ('skew',) * layout.skew + ('k1', 'k2')[:layout.radial]
    skew_angle = math.pi / 2
    if layout.skew:
        # K[0, 1] = s = -fx cot(theta) (Sec. 2): theta = atan2(fx, -s), its std by first-order propagation
        s = float(fit.intrinsics[4])
        skew_angle = math.atan2(fx, -s)
        gradient = np.zeros(len(fit.intrinsics))
        gradient[0], gradient[4] = -s / (fx**2 + s**2), fx / (fx**2 + s**2)
        stds['skew_angle'] = float(math.sqrt(max(gradient @ fit.covariance @ gradient, 0.0)))
    return Calibration(
        fx=fx, fy=fy, u0=u0, v0=v0, skew_angle=skew_angle, K=reconstruction.K.copy(), std=stds,
        residual=fit.sigma_px, pair_weights=np.ones(0), method=method, iterations=fit.iterations, initial=initial,
        distortion=reconstruction.distortion if layout.radial else None, lens_statistic=lens_statistic,
        covariance=fit.covariance[:len(names), :len(names)].copy(), covariance_names=names,
        reconstruction=reconstruction,
        between_view_covariance=None if between_views is None else between_views[:len(names), :len(names)].copy(),
    )


LENS_SIGNIFICANCE = 1e-3
# the lens fit starts from the pinhole's reconstruction and from fresh ones with its focal lengths scaled by
# these: a lens trades off with the focal length, and on the Sec. 7.1 scene with k1 = +0.1 the pinhole's start
# settled at fx -4 % (0.545 px RMS) in 2 of 4 trials where a start 5-10 % longer reached the truth's basin (0.503)
LENS_FOCAL_STARTS = (1.08, 0.92)


@dataclass(frozen=True)
class LensEvidence:
    """The bundle adjustment with radial lens terms beside the pinhole's, on the same points and observations."""

    reconstruction: Reconstruction  # with the lens
    fit: BundleFit
    statistic: float  # (pinhole cost - lens cost) / sigma^2 over the lens fit's inliers: chi-square(terms) for a pinhole
    limit: float
    shift: float = 0.0  # how far the pinhole's intrinsics are from the lens fit's (chi-square(4) for a pinhole)
    shift_limit: float = math.inf

    @property
    def significant(self) -> bool:
        # the shift (Hausman's test) compares two optima; a lens fit that fits its own points worse than the
        # pinhole nested in it (statistic < 0) is not at its optimum, and its intrinsics say nothing of the
        # pinhole's bias (Sec. 7.1 at 4 px: statistic -0.09, shift beyond its limit, the lens fit's fx +32 %)
        return self.statistic > self.limit or (self.statistic > 0.0 and self.shift > self.shift_limit)

    def describe(self) -> str:
        k = ', '.join(f'k{i + 1} {v:+.4f}' for i, v in enumerate(self.reconstruction.radial))
        verdict = 'kept' if self.significant else 'not needed'
        return (f'with a radial lens tested ({k}: likelihood ratio {self.statistic:.0f}, limit {self.limit:.0f}; '
                f'intrinsics shift {self.shift:.0f}, limit {self.shift_limit:.0f}; {verdict})')


def intrinsics_shift(lens_fit: BundleFit, pinhole_fit: BundleFit) -> float:
    """Hausman's test of the pinhole: d^T (C_lens - C_pinhole)^+ d over (fx, fy, u0, v0), d their difference.

    If the lens is a pinhole both fits are consistent, the pinhole's the efficient one, and the
    difference's covariance is the difference of theirs: chi-square(4). A lens too weak for the
    likelihood ratio can still pull the pinhole's focal length far (Sec. 7.1, k1 -0.05: a trial at
    likelihood ratio 12 of 13.8 had the pinhole's fx +7 %, 13 of its stds off); that shows here.
    The difference's covariance is taken on its positive eigenvalues (the two are estimated, so it
    need not be exactly semidefinite).
    """
    d = lens_fit.intrinsics[:4] - pinhole_fit.intrinsics[:4]
    values, vectors = np.linalg.eigh(lens_fit.covariance[:4, :4] - pinhole_fit.covariance[:4, :4])
    keep = values > 1e-9 * max(float(values.max(initial=0.0)), 1e-300)
    projected = vectors[:, keep].T @ d
    return float(np.sum(projected**2 / values[keep]))


def corner_bend_px(lens: Reconstruction, image_size: tuple[int, int]) -> float:
    """How far the reconstruction's lens moves the farthest image corner (px)."""
    width, height = image_size
    corners = np.array([[0.0, 0.0], [width - 1.0, 0.0], [0.0, height - 1.0], [width - 1.0, height - 1.0]])
    normalized = (corners - lens.K[:2, 2]) / np.diag(lens.K)[:2]
    return float(np.max(np.linalg.norm(lens.distortion.distort(normalized) - normalized, axis=1)) * lens.K[0, 0])


def _from_undistorted_tracks(lens: Reconstruction, tracks, image_size: tuple[int, int]):
    """The lens fit started afresh from the tracks undistorted by ``lens``: F, Kruppa and the first
    reconstruction then see nearly a pinhole. From the raw tracks of a strong lens (k1 -0.3) the fundamental
    matrices are biased enough that the Kruppa K is 75 % long and every reconstruction from it settles in
    one wrong minimum (Sec. 7.1, 1 trial in 6: fx +22 %, 0.84 px RMS at 0.5 px noise, then taken for a zoom);
    the undistorted tracks start it in the truth's basin. None if they give no calibration."""
    from ici_selfcalib.tracks import calibrate_tracks

    camera = Camera(Intrinsics.from_matrix(lens.K), lens.distortion)
    if corner_bend_px(lens, image_size) < UNDISTORTED_RESTART_PX:
        return None  # the lens barely bends the image: the raw tracks' start stands
    undistorted = []
    for frame in tracks:
        ids = list(frame)
        pixels, valid = camera.undistort_pixels(np.array([frame[k] for k in ids], float).reshape(-1, 2))
        undistorted.append({k: (float(u), float(v)) for k, (u, v), ok in zip(ids, pixels, valid) if ok})
    try:
        kruppa = calibrate_tracks(undistorted, image_size)
        start = initial_reconstruction(kruppa.pairs, tracks, start_K(kruppa.calibration, lens.skew), lens.skew,
                                       lens.radial.copy())
        if len(start.cameras) < 2 or len(start.points) < MIN_POINTS:
            return None
        return adjust_rounds(start, tracks)
    except (NoSolution, Degenerate, InvalidInput):
        return None


UNDISTORTED_RESTART_PX = 2.0  # a lens moving the image corner less than this gets no restart from undistorted tracks


def lens_evidence(result, reconstruction: Reconstruction, tracks, terms: int = 2,
                  image_size: tuple[int, int] | None = None) -> LensEvidence:
    """Free ``terms`` radial coefficients (k1[, k2], COLMAP's SIMPLE_RADIAL / RADIAL) and test them.

    From the pinhole solution the lens model is adjusted in rounds (the tracks are triangulated
    through the lens as it is estimated, so the image's outer parts, beyond the pinhole's reach,
    come in), from the pinhole's reconstruction and fresh ones at LENS_FOCAL_STARTS (``result``: the Kruppa
    stage's, whose pairs start them), keeping the fit of smallest median residual; then the pinhole is adjusted again on exactly those points and observations. The
    cost it gains over the lens fit's inliers, in units of the lens fit's own noise variance (the
    larger model's, as in a nested F-test), is chi-square with a degree per term if the lens is an
    ideal pinhole: beyond its 1 - LENS_SIGNIFICANCE quantile the terms are kept, and also when the
    pinhole's intrinsics lie beyond the lens fit's (:func:`intrinsics_shift`). With ``image_size``, a
    lens that bends the image corner visibly is fitted once more from the tracks it undistorts
    (:func:`_from_undistorted_tracks`).
    """
    def evidence(lens: Reconstruction, lens_fit: BundleFit) -> LensEvidence:
        pinhole = lens.copy()  # the pinhole on exactly the lens fit's points and observations
        pinhole.radial = np.zeros(0)
        pinhole_fit = bundle_adjust(pinhole, tracks)
        mask = lens_fit.inliers
        statistic = float(np.sum(pinhole_fit.residuals[mask] ** 2) - lens_fit.inlier_cost) / lens_fit.sigma_px**2
        return LensEvidence(lens, lens_fit, statistic, chi_square_quantile(1.0 - LENS_SIGNIFICANCE, terms),
                            intrinsics_shift(lens_fit, pinhole_fit), chi_square_quantile(1.0 - LENS_SIGNIFICANCE, 4))

    first = reconstruction.copy()
    first.radial = np.zeros(terms)
    try:
        adjusted = adjust_rounds(first, tracks)
    except NoSolution:
        adjusted = None
    if adjusted is not None and image_size is not None:
        found = evidence(*adjusted)
        # a lens that barely bends the image from the pinhole's own start (significant or not: castle_p30's
        # k1 -0.0003 is, on 30 views): the other starts look for a strong lens's basin, and a lens fit stuck
        # in a wrong one still beats the pinhole by far (that is what brings them in)
        if corner_bend_px(adjusted[0], image_size) < UNDISTORTED_RESTART_PX:
            return found
    starts = []
    for scale in LENS_FOCAL_STARTS:  # fresh reconstructions: the pinhole's points and poses can hold the lens fit
        K = reconstruction.K.copy()
        K[0, 0] *= scale
        K[1, 1] *= scale
        fresh = initial_reconstruction(result.pairs, tracks, K, reconstruction.skew)
        if len(fresh.cameras) >= 2 and len(fresh.points) >= MIN_POINTS:
            starts.append(fresh)
    best = adjusted
    for start in starts:
        start.radial = np.zeros(terms)
        try:
            adjusted = adjust_rounds(start, tracks)
        except NoSolution:
            continue
        if best is None or adjusted[1].median_px < best[1].median_px:
            best = adjusted
    if best is None:
        raise NoSolution('bundle adjustment with a radial lens: too little of the scene could be reconstructed')
    if image_size is not None and (again := _from_undistorted_tracks(best[0], tracks, image_size)) is not None:
        if again[1].median_px < best[1].median_px:
            best = again
    return evidence(*best)
