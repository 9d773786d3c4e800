"""Sec. 6.2 grown over a whole bag: every keyframe that shares enough tracks joins one reconstruction.

:func:`~ici_localizer.pose_and_structure.pose_and_structure` needs landmarks every view sees, so it
bootstraps from ten frames. A scan around an object turns its tracks over: a face seen at the start
is gone half-way. Past the bootstrap the reconstruction grows as COLMAP's incremental mapper grows
one, with the paper's camera (every keyframe its own fx, fy, u0, v0; zero skew):

1. Register: the next keyframe (the bootstrap's spacing on) is localized against the landmarks so far
   (Sec. 4.1 inside RANSAC, :func:`~ici_localizer.frames.localize_frame`): its pose and its intrinsics.
   Where it cannot be (too few of its landmarks known yet), a frame nearer the last keyframe is tried.
2. Triangulate: ids seen by MIN_TRACK_VIEWS registered keyframes, with MIN_PARALLAX_DEG between their
   rays, join at their linear triangulation if they are in front and fit to RANSAC's threshold.
3. Adjust: whenever the keyframes grew by GROWTH since the last adjustment, and at the end, one joint
   fit of every keyframe's pose and intrinsics and every landmark (:class:`~ici_localizer.structure.
   StructureProblem`, tracks missing where a view does not see them), in the bootstrap's gauge (the
   first camera, and the second camera's largest centre coordinate, held) with the intrinsics priors,
   points that do not fit removed. The keyframes' drift between adjustments is the registrations'.

The final adjustment's residuals must be explained by the pixel noise (else Refuted, as the
bootstrap's), and its covariances are the landmarks'. With ``shared_intrinsics`` (a lens that held
still) the final fit gives every keyframe one set of intrinsics when the data do not refute it (a
likelihood ratio against the keyframes' own, as the learning windows test it).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import Degenerate, IciError, Refuted
from ici_geometry.least_squares import chi_square_quantile, explained_by_noise
from ici_localizer.frames import LocalizerSettings, localize_frame
from ici_localizer.intrinsics_priors import IntrinsicsPriors
from ici_localizer.pose_and_structure import PRIOR_SCALE_FLOOR, Reconstruction, refine_metric
from ici_localizer.structure import (
    Landmark,
    _check_points,
    _kept,
    _Observations,
    _per_point_rms,
    fit_noise,
    linear_triangulation,
    observations_of,
    pixel_parallax_deg,
)
from ici_msgs_shim import LandmarkMap, Observations

MIN_TRACK_VIEWS = 3  # registered keyframes a new landmark needs before it is triangulated
MIN_PARALLAX_DEG = 2.0  # between its rays: less gives no depth worth adjusting
GROWTH = 1.25  # keyframes since the last joint adjustment, as a factor: COLMAP's rule of growing by a quarter
REGISTRATION_THRESHOLD_SIGMAS = 3.0  # RANSAC's threshold in the registrations' noise sigmas
MAX_REMOVAL_ROUNDS = 3  # of removing points that do not fit, per adjustment
SHARING_FALSE_ALARM = 1e-3  # chance that a still lens's keyframes are given their own intrinsics for nothing


@dataclass
class GrownReconstruction:
    """Every registered keyframe's pose and intrinsics and every landmark, in the bootstrap's frame and unit."""

    keyframes: list[int]  # indices into the frames
    poses: list[tuple[NDArray[np.float64], NDArray[np.float64]]]
    intrinsics: NDArray[np.float64]  # (N, 4): fx, fy, u0, v0 per keyframe
    landmarks: dict[int, Landmark]
    sigma_px: float  # the final fit's noise
    shared_intrinsics: bool  # the final fit gave every keyframe one set of intrinsics
    counts: Counter[str] = field(default_factory=Counter)  # registered, unregistered_<why>, triangulated, removed


@dataclass
class _Keyframe:
    index: int
    R: NDArray[np.float64]
    t: NDArray[np.float64]
    k: NDArray[np.float64]  # fx, fy, u0, v0, skew 0
    observations: dict[int, NDArray[np.float64]]


def grow_reconstruction(frames: list[Observations], bootstrap: Reconstruction, chosen: list[int], *,
                        priors: IntrinsicsPriors | None, sigma_px: float, ransac_threshold_px: float = 3.0,
                        shared_intrinsics: bool = False, known_distance: tuple[int, int, float] | None = None,
                        progress: Callable[[int, int, int, int], None] | None = None) -> GrownReconstruction:
    """Grow ``bootstrap`` (made from ``frames[chosen]``) over every later frame (module docstring).

    ``known_distance``: (id1, id2, metres) the bootstrap was scaled by: the final map is scaled to it
    exactly and its covariances carry that scale's uncertainty (:func:`scaled_to_distance`); without it the
    unit stays the bootstrap's. ``progress(frame, frames, keyframes, landmarks)`` after each registration attempt.
    Raises Refuted when the final adjustment's residuals are more than ``sigma_px`` explains, Degenerate
    when it does not determine its unknowns."""
    keyframes = [_Keyframe(i, R, t, np.array([c.fx, c.fy, c.u0, c.v0, 0.0]), _observed(frames[i]))
                 for i, (R, t), c in zip(chosen, bootstrap.poses, bootstrap.intrinsics)]
    points = {int(pid): landmark.position.copy() for pid, landmark in bootstrap.landmarks.items()}
    counts: Counter[str] = Counter()
    # a registration is the joint adjustment's start, which tests the fit; the landmarks it is made against
    # carry the drift since the last adjustment, so it is judged at RANSAC's noise level, not the pixels'
    settings = LocalizerSettings(ransac_threshold_px=ransac_threshold_px, distortion='none',
                                 pixel_noise_px=max(sigma_px, ransac_threshold_px / REGISTRATION_THRESHOLD_SIGMAS))
    rng = np.random.default_rng(0)
    spacing = max(chosen[1] - chosen[0], 1) if len(chosen) > 1 else 1
    adjusted, prior, last = len(keyframes), None, chosen[-1]
    while last + 1 < len(frames):
        keyframe, prior, tried = _register(frames, last, spacing, points, settings, rng, prior, counts)
        last = tried
        if progress is not None:
            progress(last + 1, len(frames), len(keyframes) + (keyframe is not None), len(points))
        if keyframe is None:
            continue
        keyframes.append(keyframe)
        counts['registered'] += 1
        counts['triangulated'] += _triangulate(keyframes, points, ransac_threshold_px)
        if len(keyframes) >= GROWTH * adjusted:
            _adjust(keyframes, points, priors, sigma_px, counts)
            adjusted = len(keyframes)
    ids, covariances, sigma, shared, linearization = _final(keyframes, points, priors, sigma_px, shared_intrinsics, counts)
    if known_distance is not None:
        first, second, metres = known_distance
        if first not in ids or second not in ids:
            raise Degenerate(f'the landmarks of the known distance, {first} and {second}, did not stay in the grown map')
        position = np.array([points[pid] for pid in ids])
        factor, covariances = scaled_to_distance(position, linearization, sigma, ids.index(first), ids.index(second), metres)
        points.update({pid: factor * position[i] for i, pid in enumerate(ids)})
        for keyframe in keyframes:
            keyframe.t = factor * keyframe.t
    views = Counter(pid for keyframe in keyframes for pid in keyframe.observations if pid in points)
    landmarks = {pid: Landmark(points[pid].copy(), c, views[pid], float('nan')) for pid, c in zip(ids, covariances)}
    return GrownReconstruction([kf.index for kf in keyframes], [(kf.R, kf.t) for kf in keyframes],
                               np.array([kf.k[:4] for kf in keyframes]), landmarks, sigma, shared, counts)


def _observed(frame: Observations) -> dict[int, NDArray[np.float64]]:
    finite = np.all(np.isfinite(frame.pixels), axis=1)
    return {int(pid): uv for pid, uv in zip(frame.ids[finite].tolist(), frame.pixels[finite])}


def _register(frames, last: int, spacing: int, points, settings: LocalizerSettings, rng, prior, counts):
    """(keyframe or None, the pose to track from, the last frame tried): the frame ``spacing`` on from ``last``,
    else the frames between, nearest last (more of their landmarks are known)."""
    ids = np.fromiter(points, dtype=np.int64, count=len(points))
    landmark_map = LandmarkMap.create('map', ids, np.array([points[int(i)] for i in ids]))
    furthest = min(last + spacing, len(frames) - 1)
    for index in [furthest, *range(last + 1, furthest)]:
        frame = frames[index]
        outcome = localize_frame(frame.ids, frame.pixels, landmark_map, settings, rng, prior)
        if (estimate := outcome.estimate) is None:
            counts[f'unregistered_{outcome.category}'] += 1
            continue
        observations = _observed(frame)
        known = [int(pid) for pid in frame.ids[np.all(np.isfinite(frame.pixels), axis=1)].tolist() if int(pid) in points]
        for position, pid in enumerate(known):  # RANSAC's outliers among the known landmarks stay out of this view
            if not estimate.inliers[position]:
                del observations[pid]
        k = np.array([estimate.fx, estimate.fy, estimate.u0, estimate.v0, 0.0])
        return _Keyframe(index, estimate.R, estimate.t, k, observations), estimate, index
    return None, None, furthest


def _problem(keyframes: list[_Keyframe], ids: list[int]) -> _Observations:
    return observations_of([keyframe.observations for keyframe in keyframes], ids)


def _triangulate(keyframes: list[_Keyframe], points: dict[int, NDArray[np.float64]], threshold_px: float) -> int:
    """Add the unmapped ids the newest keyframe sees that MIN_TRACK_VIEWS keyframes see with parallax; their count."""
    sightings = Counter(pid for keyframe in keyframes for pid in keyframe.observations)
    ids = [pid for pid in keyframes[-1].observations if pid not in points and sightings[pid] >= MIN_TRACK_VIEWS]
    if not ids:
        return 0
    obs = _problem(keyframes, ids)
    k = np.array([kf.k for kf in keyframes])
    Rs, ts = [kf.R for kf in keyframes], [kf.t for kf in keyframes]
    start = linear_triangulation(k, Rs, ts, obs)
    depth = np.einsum('oij,oj->oi', np.array(Rs)[obs.view], start[obs.point])[:, 2] + np.array(ts)[obs.view, 2]
    in_front = np.bincount(obs.point, weights=depth <= 0, minlength=len(ids)) == 0
    fits = _per_point_rms(start, k, Rs, ts, obs) <= threshold_px
    good = in_front & fits & (pixel_parallax_deg(k, Rs, obs) >= MIN_PARALLAX_DEG)
    for i in np.flatnonzero(good):
        points[ids[i]] = start[i]
    return int(good.sum())


def _fit(keyframes: list[_Keyframe], points, priors, prior_scale_px: float, sets=None):
    """The joint fit of every keyframe and landmark, points that do not fit removed: (fit, problem, ids)."""
    ids = sorted(points)
    obs = _problem(keyframes, ids)
    for _ in range(MAX_REMOVAL_ROUNDS + 1):
        k = np.array([kf.k for kf in keyframes])
        result = refine_metric([kf.R for kf in keyframes], [kf.t for kf in keyframes], k,
                               np.array([points[pid] for pid in ids]), obs, priors, prior_scale_px, sets)
        if result is None:
            raise Degenerate('the grown reconstruction left the valid region in its joint adjustment')
        fit, problem = result
        Rs, ts = problem.poses(fit.state)
        centres = np.array([-R.T @ t for R, t in zip(Rs, ts)])
        bad = _check_points(fit.state.points, fit.state.k, Rs, ts, obs, True, MIN_PARALLAX_DEG, centres)
        if not bad:
            break
        keep = np.ones(len(ids), dtype=bool)
        keep[list(bad)] = False
        ids, obs = _kept(ids, obs, keep)
    return fit, problem, ids, bad


def _adjust(keyframes: list[_Keyframe], points, priors, sigma_px: float, counts, sets=None):
    """Adjust everything, write the result back (points that do not fit leave the map); (sigma, fit, problem, ids)."""
    fit, problem, ids, _ = _fit(keyframes, points, priors, sigma_px, sets)
    sigma, _ = fit_noise(fit, problem, sigma_px)
    scale = max(sigma, PRIOR_SCALE_FLOOR * sigma_px)
    if priors is not None and abs(scale / sigma_px - 1) > 0.1:  # the priors weigh against the noise the fit finds
        fit, problem, ids, _ = _fit(keyframes, points, priors, scale, sets)
        sigma, _ = fit_noise(fit, problem, sigma_px)
    counts['adjustments'] += 1
    counts['removed'] += len(points) - len(ids)
    Rs, ts = problem.poses(fit.state)
    for keyframe, R, t, k in zip(keyframes, Rs, ts, fit.state.k):
        keyframe.R, keyframe.t, keyframe.k = R, t, k.copy()
    points.clear()
    points.update({pid: fit.state.points[i].copy() for i, pid in enumerate(ids)})
    return sigma, fit, problem, ids


def _final(keyframes: list[_Keyframe], points, priors, sigma_px: float, shared_intrinsics: bool, counts):
    """(ids, covariances, sigma, shared) of the last adjustment; with ``shared_intrinsics``, one set of intrinsics
    for every keyframe unless a likelihood ratio against their own refutes it."""
    sigma, fit, problem, ids = _adjust(keyframes, points, priors, sigma_px, counts)
    shared = False
    if shared_intrinsics and len(keyframes) > 1:
        trial = [replace(kf, k=kf.k.copy()) for kf in keyframes]
        trial_points = dict(points)
        try:
            t_sigma, t_fit, t_problem, t_ids = _adjust(trial, trial_points, priors, sigma_px, Counter(),
                                                       np.zeros(len(keyframes), dtype=np.intp))
            extra = 4 * (len(keyframes) - 1)
            shared = t_ids == ids and (t_fit.cost - fit.cost) / sigma**2 <= chi_square_quantile(1.0 - SHARING_FALSE_ALARM, extra)
        except IciError:
            shared = False
        if shared:
            keyframes[:], sigma, fit, problem = trial, t_sigma, t_fit, t_problem
            points.clear()
            points.update(trial_points)
        else:
            counts['shared_refuted'] += 1
    _, dof = fit_noise(fit, problem, sigma_px)
    if not explained_by_noise(fit.cost, dof, sigma_px):
        raise Refuted(f'the grown reconstruction of {len(keyframes)} keyframes leaves {sigma:.2f} px noise, more than '
                      f'sigma_px {sigma_px:g} explains (chi-square, {dof} dof)')
    covariances, _ = fit.linearization.covariances(sigma)  # Degenerate for a critical configuration
    return ids, 0.5 * (covariances + covariances.transpose(0, 2, 1)), sigma, shared, fit.linearization


def scaled_to_distance(points: NDArray[np.float64], linearization, sigma: float, a: int, b: int, metres: float):
    """(factor, covariances): the factor that makes points ``a`` and ``b`` ``metres`` apart, and every point's
    covariance once scaled by it, to first order (an S-transform: the scale's gauge moves from the held camera
    coordinate to the distance, so each point inherits the distance's uncertainty as it grows from it).

    X'_i = s X_i with s = metres / L, L = |X_a - X_b|, u = (X_a - X_b) / L: dX'_i = s (dX_i + B_i (dX_a - dX_b)),
    B_i = -X_i u^T / L, so Cov(X'_i) = s^2 (C_ii + B_i D_i^T + D_i B_i^T + B_i E B_i^T) with D_i = Cov(X_i, X_a - X_b)
    and E = Cov(X_a - X_b)."""
    difference = points[a] - points[b]
    length = float(np.linalg.norm(difference))
    factor, u = metres / length, difference / length
    covariances, _ = linearization.covariances(sigma)
    with_a, with_b = linearization.cross_covariances(sigma, a), linearization.cross_covariances(sigma, b)
    D = with_a - with_b  # noqa: N806
    E = D[a] - D[b]  # noqa: N806 - Cov(X_a - X_b, X_a - X_b)
    B = -points[:, :, None] * u[None, None, :] / length  # noqa: N806
    BD = np.matmul(B, D.transpose(0, 2, 1))  # noqa: N806
    scaled = covariances + BD + BD.transpose(0, 2, 1) + np.matmul(np.matmul(B, E), B.transpose(0, 2, 1))
    return factor, factor**2 * 0.5 * (scaled + scaled.transpose(0, 2, 1))
