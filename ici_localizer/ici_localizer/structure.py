"""Euclidean structure from known camera poses with unknown, varying intrinsics (Werman et al., Sec. 5.1).

With the poses (R_v, t_v) of N views known and the intrinsics unknown per view,
n points have 3n unknowns and the inner camera invariants give 2N(n - 2)
constraints (Sec. 5.1), so 2N(n - 2) >= 3n: three views of at least four
points. The invariants are the pixel coordinates with each view's affine map
u = fx a + u0, v = fy b + v0 (a = x/z, b = y/z) taken out; fitting them (whitened,
Sec. 8) is first-order equivalent to the maximum-likelihood fit of the points
and every view's (fx, fy, u0, v0) to the pixels, which is what is solved here:
Levenberg-Marquardt (:mod:`ici_geometry.least_squares`) on the reprojection
error over the points and the per-view intrinsics, the points eliminated by
their 3 x 3 blocks (Schur complement), so a step costs one 4N x 4N solve.
The intrinsics enter linearly, so the counting condition is the same:
2 sum_v n_v >= 4N + 3n.

With the intrinsics given (the node's case: each localized frame has its
estimate), every point is an independent 3-unknown fit, from N >= 2 views.

Start (intrinsics unknown): alternation between the linear triangulation of
every point with the current intrinsics and the linear fit of each view's
intrinsics to the current points, from a few guesses of the field of view;
the best reprojection fit of those starts wins.

Covariance: the point's 3 x 3 block of sigma^2 (J^T J)^-1 over all unknowns, so
it includes what the unknown intrinsics leave undetermined (checked against
Monte Carlo in the tests). Points seen from too few views, with too little
parallax, behind a camera, or not fitting, are left out and reported.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse

from ici_geometry import Intrinsics
from ici_geometry.errors import Degenerate, InvalidInput, NoSolution, Refuted
from ici_geometry.least_squares import (
    LMOptions,
    Nielsen,
    chi_square_quantile,
    explained_by_noise,
    levenberg_marquardt,
    robust_sigma,
)
from ici_localizer.intrinsics_priors import IntrinsicsPriors, prior_share
from ici_localizer.motion import CameraState, GeneralMotion

FIELD_OF_VIEW_GUESSES = (0.25, 0.6, 1.2)  # rad spanned by the RMS pixel spread: the starts of the alternation
ALTERNATION_STEPS = 30
MAX_ITERATIONS = 300  # the valleys of three-view problems are long: 100 was not always enough at n = 4-6
DENSE_CAMERA_UNKNOWNS = 40  # camera unknowns up to which the normal equations' camera blocks are dense products
MAX_CONDITION = 1e12  # of the scaled reduced normal matrix: beyond it the camera unknowns are not determined
MIN_PARALLAX_DEG = 2.0  # a point whose rays meet at a smaller angle has no depth worth reporting
MAX_REMOVALS = 10  # rounds of removing points that do not fit; after them, the last fit stands
FALSE_ALARM = 0.01  # chance that a round removes a point that fits (over all of them)
NOISE_FLOOR_PX = 1e-6  # below this the residuals are rounding, not noise  # a point whose residual exceeds this chi-square quantile does not fit
Pose = tuple[ArrayLike, ArrayLike]


@dataclass(frozen=True)
class Landmark:
    """A triangulated point: ``position`` in the world frame, its 3 x 3 ``covariance`` (m^2), from ``views`` views."""

    position: NDArray[np.float64]
    covariance: NDArray[np.float64]
    views: int
    rms_px: float


class Triangulation(dict):
    """id -> :class:`Landmark` for the points that were triangulated, with what was left out and why.

    ``rejected``: id -> reason; ``intrinsics``: each view's intrinsics (fitted, or as given);
    ``sigma_px``: the pixel noise the covariances assume (estimated when the fit is redundant);
    ``rms_px``: the fit's reprojection RMS.
    """

    def __init__(self, landmarks, rejected, intrinsics, sigma_px: float, rms_px: float) -> None:
        super().__init__(landmarks)
        self.rejected: dict[Hashable, str] = rejected
        self.intrinsics: list[Intrinsics] = intrinsics
        self.sigma_px = sigma_px
        self.rms_px = rms_px


@dataclass
class _Observations:
    """The measurements flattened: observation o is point ``point[o]`` in view ``view[o]`` at ``pixel[o]``."""

    view: NDArray[np.intp]
    point: NDArray[np.intp]
    pixel: NDArray[np.float64]
    n_views: int
    n_points: int


def triangulate_known_motion(
    poses: Sequence[Pose],
    observations: Sequence[Mapping[Hashable, ArrayLike]],
    intrinsics: Sequence[ArrayLike | Intrinsics] | None = None,
    *,
    sigma_px: float = 1.0,
    min_views: int | None = None,
    min_parallax_deg: float = MIN_PARALLAX_DEG,
) -> Triangulation:
    """Landmarks from N views with known poses (x_cam = R @ X + t) and unknown or given intrinsics.

    Args:
        poses: one (R, t) per view, world to camera.
        observations: one dict per view, landmark id -> (u, v) pixel.
        intrinsics: None (unknown, zero skew, may differ per view: Sec. 5.1), or one 3 x 3
            K (or :class:`~ici_geometry.Intrinsics`) per view.
        sigma_px: the pixels' noise (std per coordinate): assumed for the covariance when the fit
            has fewer than 3 redundant measurements (else the noise is estimated from the
            residuals), and the level the final fit's residuals must be explained by.
        min_views: views a point needs (default 3 with unknown intrinsics, 2 with given ones).
        min_parallax_deg: smallest angle between two of a point's rays.

    Raises:
        InvalidInput: malformed poses or observations, or fewer views or measurements than the
            counting condition 2N(n - 2) >= 3n needs.
        Degenerate: no baseline (every camera centre at one place) or views whose geometry cannot
            fix their intrinsics (the normal equations are singular).
        NoSolution: no start gave a fit with the points in front of the cameras.
        Refuted: the fit's residuals are more than ``sigma_px`` explains (chi-square, p < 1e-3),
            e.g. pixels that are not images of points seen from these poses.
    """
    known = intrinsics is not None
    Rs, ts = _validated_poses(poses)
    n_views = len(Rs)
    if len(observations) != n_views:
        raise InvalidInput(f'{n_views} poses but {len(observations)} observation sets: one dict per view')
    Ks = _validated_intrinsics(intrinsics, n_views) if known else None
    needed_views = min_views if min_views is not None else (2 if known else 3)
    if n_views < needed_views:
        raise InvalidInput(f'structure from known motion needs at least {needed_views} views, got {n_views}')
    centres = np.array([-R.T @ t for R, t in zip(Rs, ts)])
    if np.max(np.linalg.norm(centres - centres.mean(axis=0), axis=1)) < 1e-9 * max(1.0, np.abs(centres).max()):
        raise Degenerate('every camera centre is at one place (pure rotation): there is no baseline to triangulate from')

    rejected: dict[Hashable, str] = {}
    ids, obs = _flatten(observations, needed_views, rejected)
    if not ids:
        raise InvalidInput(f'no landmark is seen in {needed_views} or more views')
    if known:  # the rays are known before any fit: points without parallax would only stall it
        ids, obs = _without_parallax(ids, obs, Ks, Rs, min_parallax_deg, rejected)
        if not ids:
            return Triangulation({}, rejected, [_intrinsics(k) for k in Ks], sigma_px, float('nan'))
    views_used = np.unique(obs.view)
    if not known:
        # every view must see 3 points (2 fix its affine maps; more constrain the structure), and the count must close
        counts = np.bincount(obs.view, minlength=n_views)
        thin = [int(v) for v in range(n_views) if 0 < counts[v] < 3]
        if thin:
            raise InvalidInput(f'views {thin} see fewer than 3 triangulable landmarks: their intrinsics are not determined')
        unknowns = 4 * len(views_used) + 3 * len(ids)
        if 2 * len(obs.view) < unknowns:
            raise InvalidInput(
                f'{len(obs.view)} observations give {2 * len(obs.view)} measurements for {unknowns} unknowns '
                f'({len(views_used)} views x 4 intrinsics + {len(ids)} points x 3): 2N(n - 2) >= 3n is not met')

    removals, previous = 0, None
    while True:  # fit, drop the points that do not fit or have no parallax, refit from the last fit
        points, k, fit_sigma, rms, covariances, cost, dof = _solve(Rs, ts, Ks, obs, sigma_px, previous)
        bad = _check_points(points, k, Rs, ts, obs, not known, min_parallax_deg, centres) if removals <= MAX_REMOVALS else {}
        if not bad:
            break
        removals += 1
        keep_points = np.array([i not in bad for i in range(obs.n_points)])
        for i, reason in bad.items():
            rejected[ids[i]] = reason
        ids, obs = _kept(ids, obs, keep_points)
        if not ids:
            return Triangulation({}, rejected, [_intrinsics(k[v]) for v in range(n_views)], fit_sigma, rms)
        previous = (points[keep_points], k)
        counts = np.bincount(obs.view, minlength=n_views)
        if not known and np.any((counts < 3) & (counts > 0)):
            raise Degenerate('after removing the points that do not fit, a view sees fewer than 3: its intrinsics are lost')

    if not explained_by_noise(cost, dof, sigma_px):
        raise Refuted(f'the fit leaves {fit_sigma:.2f} px noise ({rms:.2f} px RMS) on {len(ids)} points, more than '
                      f'sigma_px {sigma_px:g} explains (chi-square, {dof} dof): the poses, the pixels or the camera '
                      'model do not agree')
    per_point_rms = _per_point_rms(points, k, Rs, ts, obs)
    counts = np.bincount(obs.point, minlength=obs.n_points)
    landmarks = {pid: Landmark(points[i], covariances[i], int(counts[i]), float(per_point_rms[i])) for i, pid in enumerate(ids)}
    return Triangulation(landmarks, rejected, [_intrinsics(k[v]) for v in range(n_views)], fit_sigma, rms)


def _validated_poses(poses) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    Rs, ts = [], []
    for index, pose in enumerate(poses):
        try:
            R, t = (np.asarray(p, dtype=float) for p in pose)
        except (TypeError, ValueError):
            raise InvalidInput(f'pose {index} is not an (R, t) pair') from None
        if R.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise InvalidInput(f'pose {index}: R must be a finite 3 x 3 and t a finite 3-vector')
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise InvalidInput(f'pose {index}: R is not a rotation')
        Rs.append(R)
        ts.append(t)
    return Rs, ts


def _validated_intrinsics(intrinsics, n_views: int) -> NDArray[np.float64]:
    if len(intrinsics) != n_views:
        raise InvalidInput(f'{n_views} poses but {len(intrinsics)} intrinsic matrices')
    ks = []
    for index, K in enumerate(intrinsics):
        if isinstance(K, Intrinsics):
            K = K.K  # noqa: N806
        K = np.asarray(K, dtype=float)  # noqa: N806
        if (K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0
                or np.any(K[[1, 2, 2], [0, 0, 1]] != 0) or K[2, 2] != 1):
            raise InvalidInput(f'intrinsics {index} must be a finite upper-triangular 3 x 3 K = [[fx, s, u0], [0, fy, v0], '
                               f'[0, 0, 1]] with positive focal lengths')
        ks.append([K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]])
    return np.array(ks)


def _flatten(observations, needed_views: int, rejected: dict) -> tuple[list[Hashable], _Observations]:
    seen: dict[Hashable, int] = {}
    for view in observations:
        if not isinstance(view, Mapping):
            raise InvalidInput('each view\'s observations must be a dict id -> (u, v)')
        for pid in view:
            seen[pid] = seen.get(pid, 0) + 1
    ids = [pid for pid, count in seen.items() if count >= needed_views]
    for pid, count in seen.items():
        if count < needed_views:
            rejected[pid] = f'seen in {count} view(s), {needed_views} needed'
    kept = set(ids)
    for v, view in enumerate(observations):
        for pid, uv in view.items():
            if pid not in kept:
                continue
            uv = np.asarray(uv, dtype=float)
            if uv.shape != (2,) or not np.all(np.isfinite(uv)):
                raise InvalidInput(f'view {v}, landmark {pid!r}: a pixel must be two finite numbers')
    return ids, observations_of(observations, ids)


def observations_of(views: Sequence[Mapping[Hashable, ArrayLike]], ids: Sequence[Hashable]) -> _Observations:
    """The observations of ``ids`` (point i is ``ids[i]``) in ``views`` (one dict id -> (u, v) per view),
    flattened; a view that lacks an id has no observation of it (tracks come and go)."""
    index = {pid: i for i, pid in enumerate(ids)}
    view_list, point_list, pixels = [], [], []
    for v, view in enumerate(views):
        for pid, uv in view.items():
            if pid in index:
                view_list.append(v)
                point_list.append(index[pid])
                pixels.append(uv)
    return _Observations(np.array(view_list, dtype=np.intp), np.array(point_list, dtype=np.intp),
                         np.array(pixels, dtype=float).reshape(-1, 2), len(views), len(ids))


def _ray_parallax_deg(rays: NDArray[np.float64], owners: NDArray[np.intp], n_points: int) -> NDArray[np.float64]:
    """Per point, the largest angle between two of its unit rays (world frame)."""
    parallax = np.zeros(n_points)
    order = np.argsort(owners, kind='stable')
    bounds = np.searchsorted(owners[order], np.arange(n_points + 1))
    for i in range(n_points):
        mine = rays[order[bounds[i]:bounds[i + 1]]]
        parallax[i] = math.degrees(math.acos(float(np.clip(mine @ mine.T, -1.0, 1.0).min())))
    return parallax


def pixel_parallax_deg(k: NDArray[np.float64], Rs, obs: _Observations) -> NDArray[np.float64]:
    """Per point, the largest angle between its rays as the given intrinsics and rotations cast them."""
    a, b = _normalized(k, obs.view, obs.pixel)
    rays = np.einsum('oji,oj->oi', np.array(Rs)[obs.view], np.column_stack([a, b, np.ones_like(a)]))
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return _ray_parallax_deg(rays, obs.point, obs.n_points)


def _without_parallax(ids, obs: _Observations, Ks, Rs, min_parallax_deg: float, rejected: dict):
    """Drop the points whose rays (from the given intrinsics) meet at less than ``min_parallax_deg``."""
    parallax = pixel_parallax_deg(Ks, Rs, obs)
    keep_points = parallax >= min_parallax_deg
    if np.all(keep_points):
        return ids, obs
    for i in np.flatnonzero(~keep_points):
        rejected[ids[i]] = f'parallax {parallax[i]:.2f} deg < {min_parallax_deg:g} deg: too little baseline for depth'
    return _kept(ids, obs, keep_points)


def _normalized(k: NDArray[np.float64], views: NDArray[np.intp], pixels: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """(a, b) = K^-1 (u, v) of each observation with its view's intrinsics (skew included)."""
    kv = k[views]
    b = (pixels[..., 1] - kv[..., 3]) / kv[..., 1]
    return (pixels[..., 0] - kv[..., 2] - kv[..., 4] * b) / kv[..., 0], b


def _kept(ids: list[Hashable], obs: _Observations, keep_points: NDArray[np.bool_]) -> tuple[list[Hashable], _Observations]:
    """The ids and observations of the points ``keep_points`` marks, the points renumbered."""
    remap = np.cumsum(keep_points) - 1
    keep = keep_points[obs.point]
    kept = [pid for i, pid in enumerate(ids) if keep_points[i]]
    return kept, _Observations(obs.view[keep], remap[obs.point[keep]], obs.pixel[keep], obs.n_views, len(kept))


def _intrinsics(k: NDArray[np.float64]) -> Intrinsics:
    return Intrinsics(float(k[0]), float(k[1]), float(k[2]), float(k[3]), skew=float(k[4]))


def _camera_points(points, Rs, ts, obs) -> NDArray[np.float64]:
    R = np.array(Rs)[obs.view]  # noqa: N806
    return np.einsum('oij,oj->oi', R, points[obs.point]) + np.array(ts)[obs.view]


def _residuals(points, k, Rs, ts, obs) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    xc = _camera_points(points, Rs, ts, obs)
    z = xc[:, 2]
    a, b = xc[:, 0] / z, xc[:, 1] / z
    kv = k[obs.view]
    projected = np.column_stack([kv[:, 0] * a + kv[:, 4] * b + kv[:, 2], kv[:, 1] * b + kv[:, 3]])
    return projected - obs.pixel, xc


def linear_triangulation(k, Rs, ts, obs) -> NDArray[np.float64]:
    """Each point by the homogeneous DLT over its views, pixels normalized by the views' intrinsics."""
    a, b = _normalized(k, obs.view, obs.pixel)
    P = np.concatenate([np.array(Rs), np.array(ts)[:, :, None]], axis=2)[obs.view]  # noqa: N806  (m, 3, 4)
    rows = np.concatenate([a[:, None] * P[:, 2] - P[:, 0], b[:, None] * P[:, 2] - P[:, 1]])
    owners = np.concatenate([obs.point, obs.point])
    normal = np.zeros((obs.n_points, 4, 4))
    np.add.at(normal, owners, rows[:, :, None] * rows[:, None, :])
    _, vectors = np.linalg.eigh(normal)
    homogeneous = vectors[:, :, 0]
    w = homogeneous[:, 3]
    w = np.where(np.abs(w) < 1e-12, 1e-12, w)
    return homogeneous[:, :3] / w[:, None]


def _fit_intrinsics(points, Rs, ts, obs) -> NDArray[np.float64]:
    """Each view's (fx, fy, u0, v0) by linear least squares given the points (u = fx a + u0, v = fy b + v0)."""
    xc = _camera_points(points, Rs, ts, obs)
    a, b = xc[:, 0] / xc[:, 2], xc[:, 1] / xc[:, 2]
    k = np.zeros((obs.n_views, 5))  # zero skew
    for v in range(obs.n_views):
        mine = obs.view == v
        if not np.any(mine):
            k[v, :2] = 1.0
            continue
        for coordinate, (values, pixel) in enumerate(((a[mine], obs.pixel[mine, 0]), (b[mine], obs.pixel[mine, 1]))):
            design = np.column_stack([values, np.ones_like(values)])
            (scale, offset), *_ = np.linalg.lstsq(design, pixel, rcond=None)
            k[v, coordinate], k[v, 2 + coordinate] = scale, offset
    return k


def _guessed_intrinsics(obs: _Observations, field: float) -> NDArray[np.float64]:
    """Square pixels, the principal point at the view's pixel centroid, the RMS spread spanning ``field`` rad."""
    k = np.zeros((obs.n_views, 5))  # zero skew
    for v in range(obs.n_views):
        mine = obs.pixel[obs.view == v]
        if len(mine):
            centre = mine.mean(axis=0)
            spread = max(float(np.sqrt(np.mean(np.sum((mine - centre) ** 2, axis=1)))), 1.0)
            k[v, :4] = (spread / field, spread / field, centre[0], centre[1])
        else:
            k[v, :2] = 1.0
    return k


def _in_front(points, Rs, ts, obs) -> bool:
    return bool(np.all(np.isfinite(points)) and np.all(_camera_points(points, Rs, ts, obs)[:, 2] > 0))


def _repaired(points, k, Rs, ts, obs) -> NDArray[np.float64]:
    """Points the linear triangulation put behind a camera, moved onto a ray of theirs at its view's median depth.

    With guessed intrinsics a few ill-conditioned points land behind a camera; the fit (which keeps
    every point in front) can start from anywhere in front and settle them itself.
    """
    xc = _camera_points(points, Rs, ts, obs)
    behind = np.zeros(obs.n_points, dtype=bool)
    np.logical_or.at(behind, obs.point, ~(xc[:, 2] > 0) | ~np.all(np.isfinite(xc), axis=1))
    if not np.any(behind) or np.all(behind):
        return points
    points = points.copy()
    front = ~behind[obs.point]
    for i in np.flatnonzero(behind):
        o = int(np.flatnonzero(obs.point == i)[0])  # the point's first observation
        v = obs.view[o]
        depths = xc[front & (obs.view == v), 2]
        depth = float(np.median(depths)) if len(depths) else float(np.median(xc[front, 2]))
        a, b = _normalized(k, v, obs.pixel[o])
        points[i] = Rs[v].T @ (depth * np.array([a, b, 1.0]) - ts[v])
    return points


def _starts(Rs, ts, obs) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """(points, intrinsics) from the alternation, one per field-of-view guess."""
    starts = []
    for field in FIELD_OF_VIEW_GUESSES:
        k = _guessed_intrinsics(obs, field)
        points = _repaired(linear_triangulation(k, Rs, ts, obs), k, Rs, ts, obs)
        for _ in range(ALTERNATION_STEPS):
            if not _in_front(points, Rs, ts, obs):
                break
            k_new = _fit_intrinsics(points, Rs, ts, obs)
            if not np.all(np.isfinite(k_new)) or np.any(k_new[:, :2] <= 0):
                break
            settled = np.max(np.abs(k_new - k) / np.maximum(np.abs(k[:, :1]), 1.0)) < 1e-6
            k = k_new
            points = _repaired(linear_triangulation(k, Rs, ts, obs), k, Rs, ts, obs)
            if settled:
                break
        if _in_front(points, Rs, ts, obs) and np.all(np.isfinite(k)):
            starts.append((points, k))
    return starts


@dataclass
class StructureState:
    """The unknowns: the points, every view's (fx, fy, u0, v0), and the poses of the stations that are unknown."""

    points: NDArray[np.float64]  # (n, 3)
    k: NDArray[np.float64]  # (N, 5): fx, fy, u0, v0 (estimated or given) and the skew s (given, else 0)
    stations: tuple[CameraState, ...] = ()  # GeneralMotion states of the problem's ``station_views``


@dataclass(frozen=True)
class StructureProblem:
    """Known poses (the stations' entries are ignored), the observations, and which unknowns are free.

    ``station_views``: views whose pose is unknown (Sec. 5.2: one; Sec. 6.2: all but the first).
    ``held``: camera unknowns held at their start (a gauge: e.g. one coordinate of a centre fixes the scale).
    ``held_points``: per point, True for one held at its start (a surveyed landmark: it anchors the views
    that see it, as in the node's windowed adjustment), or None for every point free.
    ``intrinsics_of_view``: per view, the index of the (fx, fy, u0, v0) it shares with the other views of
    that index (views taken while the lens held still), or None for every view its own. The state keeps
    one row of ``k`` per view; the views of one set must start with equal rows (:meth:`shared`).
    ``priors``: soft priors on every estimated (fx, fy, u0, v0) (:mod:`ici_localizer.intrinsics_priors`),
    their whitened residuals scaled by ``prior_scale_px`` (the pixels' sigma) to join the pixel cost.
    """

    Rs: list[NDArray[np.float64]]
    ts: list[NDArray[np.float64]]
    obs: _Observations
    estimate_k: bool
    station_views: tuple[int, ...] = ()
    held: tuple[int, ...] = ()
    held_points: NDArray[np.bool_] | None = None
    intrinsics_of_view: NDArray[np.intp] | None = None
    priors: IntrinsicsPriors | None = None
    prior_scale_px: float = 1.0

    def __post_init__(self) -> None:
        sets = self.intrinsics_of_view
        if sets is not None:
            sets = np.asarray(sets, dtype=np.intp)
            if sets.shape != (self.obs.n_views,) or sets.min() < 0 or len(np.unique(sets)) != sets.max() + 1:
                raise InvalidInput(f'intrinsics_of_view must number the {self.obs.n_views} views\' intrinsics sets '
                                   f'0, 1, ... without gaps, got {sets.tolist()}')
            object.__setattr__(self, 'intrinsics_of_view', sets)

    @property
    def _view_sets(self) -> NDArray[np.intp]:
        """Per view, the column block (of four) of its intrinsics."""
        return np.arange(self.obs.n_views) if self.intrinsics_of_view is None else self.intrinsics_of_view

    @property
    def intrinsics_sets(self) -> int:
        """How many (fx, fy, u0, v0) the problem estimates (0 when they are given)."""
        return (self.obs.n_views if self.intrinsics_of_view is None else int(self.intrinsics_of_view.max()) + 1) \
            if self.estimate_k else 0

    def shared(self, k: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per-view intrinsics ``k`` (N, 5) with the rows of each shared set replaced by their mean: a start."""
        if self.intrinsics_of_view is None:
            return k
        sets = self.intrinsics_of_view
        means = np.array([k[sets == index].mean(axis=0) for index in range(int(sets.max()) + 1)])
        return means[sets]

    @property
    def _all_unknowns(self) -> int:
        return 4 * self.intrinsics_sets + 6 * len(self.station_views)

    @property
    def _free(self) -> NDArray[np.intp]:
        return np.setdiff1d(np.arange(self._all_unknowns), np.asarray(self.held, dtype=np.intp))

    @property
    def camera_unknowns(self) -> int:
        return len(self._free)

    def station_columns(self, index: int) -> slice:
        """Columns of station ``index`` (its (C, w)) among all camera unknowns, before ``held`` is taken out."""
        first = 4 * self.intrinsics_sets + 6 * index
        return slice(first, first + 6)

    def poses(self, state: StructureState) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
        Rs, ts = list(self.Rs), list(self.ts)
        for view, station in zip(self.station_views, state.stations):
            Rs[view], ts[view] = station.R, station.t
        return Rs, ts

    def jacobians(self, state: StructureState):
        """Residuals (m, 2), camera points (m, 3), d r / d camera unknowns (m, 2, Q) and d r / d point (m, 2, 3).

        Camera unknowns: the (fx, fy, u0, v0) of each view or shared set in order (if estimated), then each station's
        (C, w) of :class:`~ici_localizer.motion.GeneralMotion` (world frame: REP 103 order), less ``held``.
        """
        Rs, ts = self.poses(state)
        obs, k = self.obs, state.k
        residuals, xc = _residuals(state.points, k, Rs, ts, obs)
        z = xc[:, 2]
        a, b = xc[:, 0] / z, xc[:, 1] / z
        m = len(z)
        kv = k[obs.view]
        d_cam = np.zeros((m, 2, 3))  # d(u, v) / d x_cam
        d_cam[:, 0, 0], d_cam[:, 0, 2] = kv[:, 0] / z, -kv[:, 0] * a / z
        d_cam[:, 1, 1], d_cam[:, 1, 2] = kv[:, 1] / z, -kv[:, 1] * b / z
        d_cam[:, 0, 1] += kv[:, 4] / z  # a given skew s: u = fx a + s b + u0
        d_cam[:, 0, 2] -= kv[:, 4] * b / z
        j_x = np.einsum('oai,oij->oaj', d_cam, np.array(Rs)[obs.view])
        if self.held_points is not None:
            j_x[self.held_points[obs.point]] = 0.0
        j_c = np.zeros((m, 2, self._all_unknowns))
        if self.estimate_k:
            rows, first = np.arange(m), 4 * self._view_sets[obs.view]
            j_c[rows, 0, first], j_c[rows, 0, first + 2] = a, 1.0
            j_c[rows, 1, first + 1], j_c[rows, 1, first + 3] = b, 1.0
        for index, (view, station) in enumerate(zip(self.station_views, state.stations)):
            mine = np.flatnonzero(obs.view == view)
            _, jac = GeneralMotion().camera_points(station, state.points[obs.point[mine]])  # (3, m_s, 6)
            j_c[mine, :, self.station_columns(index)] = np.einsum('oai,ioj->oaj', d_cam[mine], jac)
        return residuals, xc, j_c[:, :, self._free] if self.held else j_c, j_x

    @property
    def prior_rows(self) -> int:
        return 4 * self.intrinsics_sets if self.priors is not None else 0

    def prior(self, state: StructureState) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The priors' residuals (P,) and their Jacobian on the free camera unknowns (P, Q), in pixels; None without."""
        if self.priors is None or not self.estimate_k:
            return None
        sets = self.intrinsics_sets
        first_view = np.array([int(np.flatnonzero(self._view_sets == index)[0]) for index in range(sets)])
        r, jac = self.priors.residuals(state.k[first_view])
        full = np.zeros((4 * sets, self._all_unknowns))
        for index in range(sets):
            full[4 * index:4 * index + 4, 4 * index:4 * index + 4] = jac[index]
        scale = self.prior_scale_px
        return scale * r.ravel(), scale * (full[:, self._free] if self.held else full)

    def retract(self, state: StructureState, step) -> StructureState:
        d_x, d_c = step
        full = np.zeros(self._all_unknowns)
        full[self._free] = d_c
        k, stations = state.k, state.stations
        if self.estimate_k:
            k = k.copy()
            k[:, :4] += full[:4 * self.intrinsics_sets].reshape(-1, 4)[self._view_sets]
        stations = tuple(GeneralMotion().retract(station, full[self.station_columns(index)])
                         for index, station in enumerate(stations))
        return StructureState(state.points + d_x, k, stations)


def camera_blocks(residuals, j_c, j_x, obs: _Observations):
    """U = J_c^T J_c (Q, Q), g_c = -J_c^T r (Q,) and each point's coupling W_i = sum J_c^T J_x (n, Q, 3).

    An observation's camera Jacobian is zero outside its view's few columns (its intrinsics, its pose), so
    each view's block is summed over those columns alone: a 12-view learning window's U and W cost a fifth
    of the dense products (each point is seen once per view, so a view's rows of W are added without
    collisions).
    """
    n, q = obs.n_points, j_c.shape[2]
    if q <= DENSE_CAMERA_UNKNOWNS:  # a few views: the dense products cost less than a loop over them
        flat = j_c.reshape(-1, q)
        by_point = sparse.csr_matrix((np.ones(len(obs.point)), (obs.point, np.arange(len(obs.point)))), shape=(n, len(obs.point)))
        coupling = by_point @ np.matmul(j_c.transpose(0, 2, 1), j_x).reshape(len(obs.point), 3 * q)
        return flat.T @ flat, -flat.T @ residuals.reshape(-1), coupling.reshape(n, q, 3)
    U, g_c, W = np.zeros((q, q)), np.zeros(q), np.zeros((n, q, 3))  # noqa: N806
    order = np.argsort(obs.view, kind='stable')
    bounds = np.flatnonzero(np.diff(obs.view[order])) + 1
    for rows in np.split(order, bounds):
        block = j_c[rows]
        cols = np.flatnonzero(np.any(block != 0.0, axis=(0, 1)))
        if not len(cols):
            continue
        block = block[:, :, cols]
        flat = block.reshape(-1, len(cols))
        U[np.ix_(cols, cols)] += flat.T @ flat
        g_c[cols] -= flat.T @ residuals[rows].reshape(-1)
        coupling = np.matmul(block.transpose(0, 2, 1), j_x[rows])
        if len(np.unique(obs.point[rows])) == len(rows):
            W[np.ix_(obs.point[rows], cols)] += coupling
        else:  # a point twice in one view (not from _flatten): add with collisions
            np.add.at(W, (obs.point[rows][:, None], cols[None, :]), coupling)
    return U, g_c, W


class _StructureLinearization:
    """The damped normal equations with the points eliminated by their 3 x 3 blocks (Schur complement)."""

    def __init__(self, residuals, j_c, j_x, obs: _Observations, held_points: NDArray[np.bool_] | None = None,
                 prior: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None) -> None:
        self.cost = float(np.sum(residuals**2))
        n, m = obs.n_points, len(obs.point)
        # sums over each point's observations, as one sparse product (np.add.at is ten times slower)
        self.by_point = by_point = sparse.csr_matrix((np.ones(m), (obs.point, np.arange(m))), shape=(n, m))
        self.V = (by_point @ np.matmul(j_x.transpose(0, 2, 1), j_x).reshape(m, 9)).reshape(n, 3, 3)
        if held_points is not None:  # no rows in j_x: a unit block keeps them out of the step (their g_x and W are 0)
            self.V[held_points] = np.eye(3)
        self.g_x = -(by_point @ np.matmul(j_x.transpose(0, 2, 1), residuals[:, :, None])[:, :, 0])
        self.q = j_c.shape[2]
        if self.q:
            self.U, self.g_c, self.W = camera_blocks(residuals, j_c, j_x, obs)
        self.prior_information = None
        if prior is not None:  # soft priors on camera unknowns: rows of their own, in the camera block only
            r_prior, j_prior = prior
            self.cost += float(r_prior @ r_prior)
            self.prior_information = j_prior.T @ j_prior
            self.U = self.U + self.prior_information
            self.g_c = self.g_c - j_prior.T @ r_prior

    def _diagonals(self):
        return np.maximum(np.einsum('ijj->ij', self.V), 1e-12), (np.maximum(self.U.diagonal(), 1e-12) if self.q else None)

    def _reduced(self, damping: float):
        diag_v, diag_u = self._diagonals()
        V = self.V.copy()  # noqa: N806
        V[:, [0, 1, 2], [0, 1, 2]] += damping * diag_v
        v_inv = np.linalg.inv(V)
        if not self.q:
            return v_inv, None, None
        U = self.U.copy()  # noqa: N806
        U.flat[:: self.q + 1] += damping * diag_u
        wv = np.matmul(self.W, v_inv)  # W_i V_i^-1
        return v_inv, wv, U - _stacked(wv) @ _stacked(self.W).T

    def step(self, damping: float):
        try:
            v_inv, wv, reduced = self._reduced(damping)
        except np.linalg.LinAlgError:
            return None
        if not self.q:
            return np.matmul(v_inv, self.g_x[:, :, None])[:, :, 0], None
        rhs = self.g_c - _stacked(wv) @ self.g_x.reshape(-1)
        try:
            factor = np.linalg.cholesky(reduced)
        except np.linalg.LinAlgError:
            return None
        d_c = np.linalg.solve(factor.T, np.linalg.solve(factor, rhs))
        d_x = np.matmul(v_inv, (self.g_x - np.matmul(self.W.transpose(0, 2, 1), d_c))[:, :, None])[:, :, 0]
        return d_x, d_c

    def response(self, j_c, j_x, j_held) -> NDArray[np.float64]:
        """How the fit's points move per unit change of parameters held outside it: d X / d h (n, 3, h).

        ``j_c``/``j_x``: the fit's Jacobians at its solution (as :meth:`StructureProblem.jacobians` gives
        them); ``j_held`` (m, 2, h): the residuals' Jacobian with respect to the held parameters. At a
        minimum, a change dh moves the unknowns by -(J^T J)^-1 J^T J_held dh (the implicit function theorem),
        solved here for all h columns at once through the same Schur complement as a step.
        """
        n, h = self.V.shape[0], j_held.shape[2]
        m = j_x.shape[0]
        g_x = -(self.by_point @ np.einsum('oai,oah->oih', j_x, j_held).reshape(m, 3 * h)).reshape(n, 3, h)
        v_inv, wv, s_inv = self._inverses()
        if not self.q:
            return np.matmul(v_inv, g_x)
        g_c = -np.einsum('oaq,oah->qh', j_c, j_held)
        d_c = s_inv @ (g_c - _stacked(wv) @ g_x.reshape(3 * n, h))
        return np.matmul(v_inv, g_x - np.einsum('nqa,qh->nah', self.W, d_c))

    def predicted_reduction(self, damping: float, step) -> float:
        d_x, d_c = step
        diag_v, diag_u = self._diagonals()
        value = float(np.sum(d_x * self.g_x) + damping * np.sum(diag_v * d_x * d_x))
        if d_c is not None:
            value += float(d_c @ self.g_c + damping * np.sum(diag_u * d_c * d_c))
        return value

    def covariances(self, sigma: float) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """sigma^2 (J^T J)^-1: each point's 3 x 3 block (over all unknowns) and the camera unknowns' block.

        A held point's block is meaningless (sigma^2 I): it is not an unknown.

        Raises Degenerate when the camera unknowns are not determined (the reduced matrix is singular).
        """
        v_inv, wv, s_inv = self._inverses()
        if not self.q:
            return sigma**2 * v_inv, None
        coupled = np.matmul(np.matmul(wv.transpose(0, 2, 1), s_inv), wv)
        return sigma**2 * (v_inv + coupled), sigma**2 * s_inv

    def cross_covariances(self, sigma: float, j: int) -> NDArray[np.float64]:
        """sigma^2 (J^T J)^-1's blocks Cov(X_i, X_j) of every point i with point ``j`` (n, 3, 3): for a
        change of gauge that involves point j (e.g. a scale set by a known distance)."""
        v_inv, wv, s_inv = self._inverses()
        cross = np.zeros_like(v_inv) if not self.q else np.einsum('nqa,qr,rb->nab', wv, s_inv, wv[j])
        cross[j] += v_inv[j]
        return sigma**2 * cross

    def prior_share(self) -> NDArray[np.float64] | None:
        """Per free camera unknown, the priors' share of its information (0: the data alone), or None without priors."""
        if self.prior_information is None:
            return None
        _, _, s_inv = self._inverses()
        return prior_share(s_inv, self.prior_information)

    def _inverses(self):
        """(V_i^-1 per point, W_i V_i^-1, the reduced camera matrix's inverse or None) of the undamped normal
        equations; Degenerate when a point's block or the camera unknowns' reduced matrix is singular."""
        try:
            v_inv, wv, reduced = self._reduced(0.0)
        except np.linalg.LinAlgError:
            raise Degenerate('a point is not determined by its rays (its normal block is singular)') from None
        if not self.q:
            return v_inv, None, None
        diagonal = reduced.diagonal()
        scale = np.sqrt(np.maximum(diagonal, 1e-300))
        conditioned = reduced / np.outer(scale, scale) if np.all(diagonal > 1e-150) else None
        if conditioned is None or np.linalg.cond(conditioned) > MAX_CONDITION:
            raise Degenerate('the views cannot fix their unknowns with these points (the reduced normal matrix is singular): '
                             'e.g. collinear stations looking along their line, or too little relief')
        return v_inv, wv, np.linalg.inv(conditioned) / np.outer(scale, scale)


def _stacked(blocks: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n, q, 3) per-point blocks side by side as one q x 3n matrix."""
    return blocks.transpose(1, 0, 2).reshape(blocks.shape[1], -1)


def fit_structure(problem: StructureProblem, start: StructureState):
    """Levenberg-Marquardt on the reprojection error over the problem's unknowns (a Fit of StructureState)."""

    def evaluate(state: StructureState):
        residuals, xc, j_c, j_x = problem.jacobians(state)
        if np.any(xc[:, 2] <= 0) or (problem.priors is not None and np.any(state.k[:, :2] <= 0)):
            return None
        return _StructureLinearization(residuals, j_c, j_x, problem.obs, problem.held_points, problem.prior(state))

    options = LMOptions(max_iterations=MAX_ITERATIONS, relative_tolerance=1e-10, damping=Nielsen())
    return levenberg_marquardt(evaluate, problem.retract, start, options=options, invalid_start='the start puts points behind a camera')


def fit_noise(fit, problem: StructureProblem, sigma_px: float) -> tuple[float, int]:
    """(pixel noise sigma, redundancy) of a fit: estimated from its cost when it has 3 or more redundant
    measurements, else ``sigma_px``."""
    free_points = problem.obs.n_points - (int(problem.held_points.sum()) if problem.held_points is not None else 0)
    dof = 2 * len(problem.obs.view) + problem.prior_rows - 3 * free_points - problem.camera_unknowns
    return (math.sqrt(fit.cost / dof) if dof >= 3 else sigma_px), dof


def _solve(Rs, ts, Ks, obs, sigma_px, previous=None):
    """The reprojection fit: (points, intrinsics, sigma, rms, point covariances, cost, dof), from ``previous`` if given."""
    problem = StructureProblem(Rs, ts, obs, estimate_k=Ks is None)
    if previous is not None:
        starts = [previous]
    elif Ks is not None:
        starts = [(linear_triangulation(Ks, Rs, ts, obs), Ks)]
    else:
        starts = _starts(Rs, ts, obs)
    best, stalled = None, None
    for points, k in starts:
        try:
            fit = fit_structure(problem, StructureState(points, k))
        except NoSolution:
            continue
        if not fit.converged:
            stalled = fit
        elif best is None or fit.cost < best.cost:
            best = fit
    if best is None:
        # a fit that crawls along a flat valley, or no start at all: say so if it is a degeneracy (the
        # rank of the problem, here that of its linearization at a guess, is the same at every state)
        if stalled is not None:
            stalled.linearization.covariances(sigma_px)
        elif Ks is None:
            k = _guessed_intrinsics(obs, FIELD_OF_VIEW_GUESSES[1])
            guess = StructureState(linear_triangulation(k, Rs, ts, obs), k)
            residuals, _, j_c, j_x = problem.jacobians(guess)
            if np.all(np.isfinite(j_x)) and np.all(np.isfinite(j_c)):
                _StructureLinearization(residuals, j_c, j_x, obs).covariances(sigma_px)
        if previous is not None:  # the last fit's state did not lead anywhere: start afresh
            return _solve(Rs, ts, Ks, obs, sigma_px)
        raise NoSolution('no start converged to a fit with every point in front of the cameras')
    sigma, dof = fit_noise(best, problem, sigma_px)
    rms = math.sqrt(best.cost / (2 * len(obs.view)))
    covariances, _ = best.linearization.covariances(sigma)
    return best.state.points, best.state.k, sigma, rms, covariances, best.cost, dof


def _per_point_rms(points, k, Rs, ts, obs) -> NDArray[np.float64]:
    residuals, _ = _residuals(points, k, Rs, ts, obs)
    squared = np.bincount(obs.point, weights=np.sum(residuals**2, axis=1), minlength=obs.n_points)
    counts = np.bincount(obs.point, minlength=obs.n_points)
    return np.sqrt(squared / (2 * counts))


def _check_points(points, k, Rs, ts, obs, estimate_k: bool, min_parallax_deg, centres) -> dict[int, str]:
    """Points to leave out, with the reason: behind a camera, too little parallax, or not fitting."""
    bad: dict[int, str] = {}
    residuals, xc = _residuals(points, k, Rs, ts, obs)
    for o in np.flatnonzero(xc[:, 2] <= 0):
        bad[int(obs.point[o])] = f'behind camera {int(obs.view[o])}'
    rays = points[obs.point] - centres[obs.view]
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    parallax = _ray_parallax_deg(rays, obs.point, obs.n_points)
    for i in np.flatnonzero(parallax < min_parallax_deg):
        if int(i) not in bad:
            bad[int(i)] = f'parallax {parallax[i]:.2f} deg < {min_parallax_deg:g} deg: too little baseline for depth'
    if bad:
        return bad
    # points that do not fit, the noise level a median's (robust_sigma), not the fit's: an outlier
    # bends the per-view intrinsics and so every residual of its views
    m = 2 * len(obs.view)
    dof = m - 3 * obs.n_points - (4 * len(np.unique(obs.view)) if estimate_k else 0)
    if dof < 3:  # the fit absorbs the noise: nothing to test a point against
        return bad
    # the median residual, scaled up for what the fit absorbed (on average m / dof of the variance)
    noise = max(robust_sigma(np.linalg.norm(residuals, axis=1), 2) * math.sqrt(m / dof), NOISE_FLOOR_PX)
    squared = np.bincount(obs.point, weights=np.sum(residuals**2, axis=1), minlength=obs.n_points)
    counts = np.bincount(obs.point, minlength=obs.n_points)
    # a family-wise false-alarm rate: with n points, each is tested at 1 - FALSE_ALARM / n
    quantile = 1.0 - FALSE_ALARM / obs.n_points
    excess = squared / (noise**2 * np.array([chi_square_quantile(quantile, int(2 * c)) for c in counts]))
    worst = float(excess.max())
    # the gross ones first (a quarter of the worst excess and up): they bend the fit for the others
    for i in np.flatnonzero((excess > 1.0) & (excess >= 0.25 * worst)):
        bad[int(i)] = f'reprojection error {math.sqrt(squared[i] / (2 * counts[i])):.2f} px RMS does not fit (noise {noise:.2f} px)'
    return bad
