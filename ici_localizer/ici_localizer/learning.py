"""Adopting landmarks that are not in the map (Werman et al., Sec. 5: "arbitrary landmarks"; no ROS here).

Every localized frame has a pose and its own intrinsics. Frames whose camera has moved
``keyframe_distance_m`` (or turned ``keyframe_angle_deg``) since the last keyframe become
keyframes, and the last ``window`` keyframes are adjusted together each time one is added:
a bundle adjustment over their poses, every keyframe's (fx, fy, u0, v0), the learned
landmarks they see and the *candidates* (unmapped ids seen from at least ``min_views``
keyframes with ``min_parallax_deg`` between their rays), with the surveyed landmarks held
where the map puts them (Sec. 5.1 with the poses refined too: :class:`~ici_localizer.
structure.StructureProblem` with held points). The oldest ``held_keyframes`` poses are held
as well, so the window keeps the frame and scale after the surveyed landmarks leave view.

Keyframes taken while the lens held still share one (fx, fy, u0, v0) in the window (issue 22, item 3):
the running estimate of the camera (:mod:`ici_localizer.adaptive`) labels each frame with its segment
(the lens setting between two detected changes), and a window's keyframes of one segment are one set
of intrinsics, four unknowns instead of four per keyframe, so the poses, depths and scale of the window
are fixed by more redundant data. The window tests that itself: a shared fit whose residuals exceed
the noise, and that the keyframes' own intrinsics explain significantly better (a likelihood ratio),
is split into per-keyframe intrinsics (counted: ``windows_split``; ``windows_shared`` otherwise), so a
change the running estimate missed costs only the sharing.

A candidate is *learned* - added to the map and used for later poses - once the largest
standard deviation of its covariance is at most ``max_sigma_m``. While its keyframes are in
the window a learned landmark keeps being refined; after that it is frozen.

Why a window, not one triangulation per landmark from the frames' poses: each localized pose
is off by its own noise, so landmarks triangulated from single poses carry those errors and
the next poses, fitted to those landmarks, carry them on; on the walk scene that lost the
track 10 m past the map. The joint fit makes the new landmarks and the poses that see them
agree.

What is not modelled: the held poses and the frozen landmarks are treated as exact, so the
covariances are of the window given them, and the error grows slowly with the distance
driven past the map (as odometry does). ``max_sigma_m`` should be set well below the
accuracy one needs.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Hashable
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import block_diag

from ici_geometry import rotation_angle_deg
from ici_geometry.errors import IciError, InvalidInput
from ici_geometry.least_squares import chi_square_quantile, explained_by_noise
from ici_localizer.motion import GeneralMotion
from ici_localizer.pose import PoseEstimate
from ici_msgs_shim import combined_map
from ici_localizer.structure import (
    Landmark,
    StructureProblem,
    StructureState,
    _check_points,
    _kept,
    _per_point_rms,
    fit_noise,
    fit_structure,
    linear_triangulation,
    observations_of,
    pixel_parallax_deg,
)

MAX_REMOVAL_ROUNDS = 3  # of dropping points that do not fit, per adjustment
SHARING_FALSE_ALARM = 1e-3  # chance that a still segment's keyframes are split for nothing (per window)


@dataclass(frozen=True)
class LearningOptions:
    min_views: int = 3  # keyframes a candidate needs before it is triangulated
    min_parallax_deg: float = 2.0  # smallest angle between two of its rays
    max_sigma_m: float = 0.1  # largest 1-sigma axis of its covariance (with the shared error) for it to be used
    window: int = 12  # keyframes adjusted together
    held_keyframes: int = 2  # the window's oldest keyframes, whose poses are held (the frame and scale)
    keyframe_distance_m: float = 0.5  # camera motion that makes a localized frame a keyframe
    keyframe_angle_deg: float = 30.0  # or camera rotation
    pixel_noise_px: float = 1.0  # the tracker's noise: the window's residuals must be explained by it

    def validate(self) -> LearningOptions:
        if self.min_views < 2:
            raise InvalidInput(f'learn_min_views must be at least 2 (a point needs two rays), got {self.min_views}')
        if not (self.max_sigma_m > 0 and math.isfinite(self.max_sigma_m)):
            raise InvalidInput(f'learn_max_sigma_m must be positive, got {self.max_sigma_m}')
        if not 0 <= self.min_parallax_deg < 90:
            raise InvalidInput(f'learn_min_parallax_deg must be in [0, 90), got {self.min_parallax_deg}')
        if not 1 <= self.held_keyframes < self.window or self.window < self.min_views:
            raise InvalidInput(f'the window ({self.window} keyframes) must exceed held_keyframes ({self.held_keyframes}) '
                               f'and be at least min_views ({self.min_views})')
        if not (self.keyframe_distance_m > 0 and self.keyframe_angle_deg > 0 and self.pixel_noise_px > 0):
            raise InvalidInput('keyframe_distance_m, keyframe_angle_deg and pixel_noise_px must be positive')
        return self


@dataclass
class _Keyframe:
    R: NDArray[np.float64]
    t: NDArray[np.float64]
    k: NDArray[np.float64]  # fx, fy, u0, v0, skew (0)
    observations: dict[int, NDArray[np.float64]]  # every finite observation of the frame: id -> (u, v)
    pose_covariance: NDArray[np.float64]  # 6 x 6 of its (C, w), as published (with the shared part)
    segment: Hashable | None = None  # keyframes of one segment were taken with one lens setting; None: its own

    @property
    def centre(self) -> NDArray[np.float64]:
        return -self.R.T @ self.t


@dataclass
class LandmarkLearner:
    """The window of keyframes, the learned landmarks, and counters of what happened (for diagnostics)."""

    options: LearningOptions = field(default_factory=LearningOptions)
    learned: dict[int, Landmark] = field(default_factory=dict)
    counts: Counter[str] = field(default_factory=Counter)  # keyframes, adjustments, refuted windows, rejected points
    changed: bool = False  # the learned landmarks changed since the owner last cleared this (to republish a map)
    _window: deque[_Keyframe] = field(default_factory=deque)
    _surveyed: dict[int, NDArray[np.float64]] = field(default_factory=dict)  # the surveyed landmarks the window sees
    # per learned landmark, the uncertainty of the window's frame it was learned in (its held poses' centres):
    # an error all landmarks of a window share, so it does not average out over them
    _shared: dict[int, NDArray[np.float64]] = field(default_factory=dict)
    # where window adjustments run: None inline (replays are reproducible), or an executor (the node's worker
    # thread: off the frame path, so a 46 ms adjustment does not hold up the frames behind it); see collect()
    executor: Executor | None = field(default=None, repr=False, compare=False)
    # the adjustment running there: (its future, the window's keyframes when it started, the counts then)
    _pending: tuple[Future, list[_Keyframe], Counter[str]] | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.options.validate()

    @property
    def candidates(self) -> int:
        """Unmapped ids the window sees that are not learned (yet)."""
        seen = {pid for frame in self._window for pid in frame.observations}
        return len(seen - self._surveyed.keys() - self.learned.keys())

    def observe(self, estimate: PoseEstimate, ids: NDArray[np.uint32], pixels: NDArray[np.float64],
                surveyed: NDArray[np.bool_], surveyed_points: NDArray[np.float64], segment: Hashable | None = None) -> list[int]:
        """Take one localized frame; return the ids learned from it (empty unless it is a keyframe).

        ``ids``/``pixels``: the frame's observations (unique ids, finite pixels); ``surveyed``: which of
        them the surveyed map holds, at ``surveyed_points`` (in the same order). ``segment``: the lens
        setting the frame was taken with (the running estimate's :attr:`~ici_localizer.adaptive.
        IntrinsicsTracker.segment`): keyframes of one segment share their intrinsics in the window's
        adjustment (module docstring); None gives the frame its own.

        With an ``executor`` the window's adjustment runs there and what it learned arrives with a later
        frame (:meth:`collect`); a keyframe taken while one runs is adjusted with the next window
        (counted: ``adjustments_deferred``).
        """
        learned = self.collect()
        if not self._is_keyframe(estimate):
            return learned
        self.counts['keyframes'] += 1
        k = np.array([estimate.fx, estimate.fy, estimate.u0, estimate.v0, 0.0])
        self._window.append(_Keyframe(estimate.R, estimate.t, k, {int(p): uv for p, uv in zip(ids.tolist(), pixels)},
                                      estimate.covariance.copy(), segment))
        for pid, point in zip(ids[surveyed].tolist(), surveyed_points):
            self._surveyed[int(pid)] = np.asarray(point, dtype=float)
        if len(self._window) > self.options.window:
            self._window.popleft()
            seen = {pid for frame in self._window for pid in frame.observations}
            self._surveyed = {pid: x for pid, x in self._surveyed.items() if pid in seen}
        if len(self._window) < max(self.options.min_views, self.options.held_keyframes + 1):
            return learned
        if self.executor is None:
            return learned + self._adjust_counted()
        if self._pending is not None:
            self.counts['adjustments_deferred'] += 1
            return learned
        self._pending = (self.executor.submit(_adjusted_window, self._copy()), list(self._window), Counter(self.counts))
        return learned + self.collect()  # an executor that has finished already (e.g. runs inline) is taken in now

    def collect(self, wait: bool = False) -> list[int]:
        """Take in the executor's window adjustment if it has finished (``wait``: once it has); the ids it learned.

        The learned landmarks are the adjustment's (only an adjustment changes them, and one runs at a time);
        its keyframes' refined poses and intrinsics go to those still in the window; its counts are added.
        """
        if self._pending is None or not (wait or self._pending[0].done()):
            return []
        future, frames, counts_then = self._pending
        self._pending = None
        adjusted, learned = future.result()
        self.learned, self._shared = adjusted.learned, adjusted._shared
        for key, value in adjusted.counts.items():
            self.counts[key] += value - counts_then[key]
        current = {id(frame) for frame in self._window}
        for frame, fitted in zip(frames, adjusted._window):
            if id(frame) in current:
                frame.R, frame.t, frame.k = fitted.R, fitted.t, fitted.k
        self.changed = self.changed or adjusted.changed
        return learned

    def _copy(self) -> LandmarkLearner:
        """What an adjustment reads and writes, copied (it reassigns keyframe fields and dict entries, never mutates
        an array), so this learner goes on taking frames meanwhile."""
        return LandmarkLearner(self.options, dict(self.learned), Counter(self.counts), False,
                               deque(replace(frame) for frame in self._window), dict(self._surveyed), dict(self._shared))

    def _adjust_counted(self) -> list[int]:
        try:
            return self._adjust()
        except IciError as exc:  # the window cannot be adjusted (e.g. no baseline yet): learn nothing from it
            self.counts[f'window_{exc.kind}'] += 1
            return []

    def lost(self) -> None:
        """The track was lost (a frame without a pose): start a new window; the learned landmarks stay.

        The keyframes before the gap may share no landmark with the next one, and their held poses
        would anchor the new window to a frame it is not connected to.
        """
        if self._window:
            self.counts['windows_restarted'] += 1
        self._window.clear()
        self._surveyed.clear()

    def shared_uncertainty(self, estimate: PoseEstimate, ids: NDArray[np.uint32]) -> PoseEstimate:
        """``estimate`` (from landmarks ``ids``, its inliers) with the learned landmarks' common error added.

        A pose fitted to learned landmarks inherits their errors, and those are correlated (the
        landmarks of one window share its poses' errors, including the rotation and scale drift this
        model has no term for), so no number of them averages them out. The mean total covariance
        (own plus shared) of the learned inliers is added to the position block: the bound for fully
        correlated landmark errors. Measured on three walk seeds (bench/learning.md) it keeps every
        pose's d^2 under the 0.1 % limit, where adding the shared part alone let scale drift through
        (d^2 up to 54); the price is covariances about 1.5x too large near the map. Without learned
        inliers the estimate is returned as it is.
        """
        shared = [self._shared[int(pid)] + self.learned[int(pid)].covariance for pid in ids.tolist() if int(pid) in self._shared]
        if not shared:
            return estimate
        covariance = estimate.covariance.copy()
        covariance[:3, :3] += np.mean(shared, axis=0)
        return replace(estimate, covariance=covariance)

    def _is_keyframe(self, estimate: PoseEstimate) -> bool:
        if not self._window:
            return True
        last = self._window[-1]
        moved = float(np.linalg.norm(estimate.camera_center - last.centre))
        return (moved >= self.options.keyframe_distance_m
                or rotation_angle_deg(estimate.R, last.R) >= self.options.keyframe_angle_deg)

    def _problem_points(self):
        """(ids, observations, start positions, held mask) of the window's points: surveyed, learned, candidates."""
        frames = list(self._window)
        sightings: dict[int, list[int]] = {}
        for v, frame in enumerate(frames):
            for pid in frame.observations:
                sightings.setdefault(pid, []).append(v)
        ids = [pid for pid, views in sightings.items()
               if pid in self._surveyed or pid in self.learned or len(views) >= self.options.min_views]
        obs = observations_of([frame.observations for frame in frames], ids)
        # surveyed landmarks, and learned ones too few keyframes still see to refine, anchor the window as they are
        held = np.array([pid in self._surveyed or (pid in self.learned and len(sightings[pid]) < self.options.min_views)
                         for pid in ids], dtype=bool)
        Rs, ts, k = [f.R for f in frames], [f.t for f in frames], np.array([f.k for f in frames])
        start = linear_triangulation(k, Rs, ts, obs)  # candidates start here; the others where they are
        for i, pid in enumerate(ids):
            if pid in self._surveyed:
                start[i] = self._surveyed[pid]
            elif pid in self.learned:
                start[i] = self.learned[pid].position
        # candidates whose rays barely meet have no depth: leave them for later keyframes
        parallax = pixel_parallax_deg(k, Rs, obs)
        keep = held | np.array([pid in self.learned for pid in ids]) | (parallax >= self.options.min_parallax_deg)
        self.counts['candidate_parallax'] += int((~keep).sum())
        if not np.all(keep):
            ids, obs = _kept(ids, obs, keep)
            start, held = start[keep], held[keep]
        return ids, obs, start, held, (Rs, ts, k)

    def _intrinsics_sets(self) -> NDArray[np.intp] | None:
        """Per keyframe, the index of the intrinsics it shares (one per segment, one per keyframe without);
        None when no two keyframes share. The held keyframes keep their own: a held pose is held with the
        intrinsics its frame was fitted with (measured: sharing them left the held views' residuals at
        0.8 px RMS against 0.4, and every window of a still lens split)."""
        labels: dict[Hashable, int] = {}
        sets = []
        for v, frame in enumerate(self._window):
            shares = frame.segment is not None and v >= self.options.held_keyframes
            key = ('segment', frame.segment) if shares else ('keyframe', v)
            sets.append(labels.setdefault(key, len(labels)))
        return np.array(sets, dtype=np.intp) if len(labels) < len(sets) else None

    def _shared_or_own(self, Rs, ts, obs, state, stations, held):
        """The window's first fit: with a segment's keyframes sharing their intrinsics, unless the data refute it.

        The shared fit is kept when its residuals are at the noise level; otherwise the keyframes' own
        intrinsics are fitted too, and the shared set is refuted when it costs more than chance allows:
        the likelihood ratio (cost difference over the own fit's noise) beyond its chi-square(4 (N - S))
        quantile at SHARING_FALSE_ALARM (a zoom or focus change inside the segment the running estimate
        missed, e.g. past the map where the frames are not fused). Returns (problem, fit)."""
        sets = self._intrinsics_sets()
        own = StructureProblem(Rs, ts, obs, estimate_k=True, station_views=stations, held_points=held)
        if sets is None:
            return own, fit_structure(own, state)
        shared = replace(own, intrinsics_of_view=sets)
        shared_state = replace(state, k=shared.shared(state.k))
        try:
            fit = fit_structure(shared, shared_state)
        except IciError:  # e.g. the mean intrinsics put a point behind a camera: the keyframes' own then
            fit = None
        if fit is not None and fit.converged:
            _, dof = fit_noise(fit, shared, self.options.pixel_noise_px)
            if explained_by_noise(fit.cost, dof, self.options.pixel_noise_px):
                self.counts['windows_shared'] += 1
                return shared, fit
        own_fit = fit_structure(own, state)
        sigma, _ = fit_noise(own_fit, own, self.options.pixel_noise_px)
        extra = 4 * (shared.obs.n_views - shared.intrinsics_sets)
        if fit is not None and fit.converged \
                and (fit.cost - own_fit.cost) / sigma**2 <= chi_square_quantile(1.0 - SHARING_FALSE_ALARM, extra):
            self.counts['windows_shared'] += 1
            return shared, fit
        self.counts['windows_split'] += 1
        return own, own_fit

    def _adjust(self) -> list[int]:
        """Bundle-adjust the window; learn the candidates it determines well enough."""
        ids, obs, points, held, (Rs, ts, k) = self._problem_points()
        n_held = self.options.held_keyframes
        stations = tuple(range(n_held, len(Rs)))
        state = StructureState(points, k, tuple(GeneralMotion().state_from_pose(Rs[v], ts[v]) for v in stations))
        problem, fit = self._shared_or_own(Rs, ts, obs, state, stations, held)
        for round_ in range(MAX_REMOVAL_ROUNDS + 2):
            if round_:
                problem = replace(problem, obs=obs, held_points=held)
                fit = fit_structure(problem, state)
            state = fit.state
            if round_ > MAX_REMOVAL_ROUNDS:  # the last removal's refit stands as it is
                fitted_Rs, fitted_ts = problem.poses(state)
                break
            fitted_Rs, fitted_ts = problem.poses(state)
            centres = np.array([-R.T @ t for R, t in zip(fitted_Rs, fitted_ts)])
            bad = _check_points(state.points, state.k, fitted_Rs, fitted_ts, obs, True, 0.0, centres)
            if not bad:
                break
            keep = np.ones(obs.n_points, dtype=bool)
            keep[list(bad)] = False
            for i in bad:
                if ids[i] in self.learned:  # a learned landmark the window no longer agrees with
                    del self.learned[ids[i]]
                    del self._shared[ids[i]]
                    self.changed = True
                    self.counts['unlearned'] += 1
                else:
                    self.counts['surveyed_not_fitting' if held[i] else 'candidate_not_fitting'] += 1
            ids, obs = _kept(ids, obs, keep)
            state = StructureState(state.points[keep], state.k, state.stations)
            held = held[keep]
        sigma, dof = fit_noise(fit, problem, self.options.pixel_noise_px)
        if not fit.converged or not explained_by_noise(fit.cost, dof, self.options.pixel_noise_px):
            self.counts['window_refuted'] += 1  # the poses, landmarks and pixels do not agree: learn nothing now
            return []
        covariances, _ = fit.linearization.covariances(sigma)
        self.counts['adjustments'] += 1
        self.changed = True
        for frame, R, t, kv in zip(self._window, fitted_Rs, fitted_ts, state.k):
            frame.R, frame.t, frame.k = R, t, kv
        views = np.bincount(obs.point, minlength=obs.n_points)
        rms = _per_point_rms(state.points, state.k, fitted_Rs, fitted_ts, obs)
        spread = self._held_spread(problem, fit, state, ids, held)
        new = []
        for i, pid in enumerate(ids):
            if held[i]:
                continue
            covariance = 0.5 * (covariances[i] + covariances[i].T)
            landmark = Landmark(state.points[i].copy(), covariance, int(views[i]), float(rms[i]))
            refined = pid in self.learned
            shared = 0.5 * (spread[i] + spread[i].T)
            if refined or math.sqrt(max(float(np.linalg.eigvalsh(covariance + shared)[-1]), 0.0)) <= self.options.max_sigma_m:
                self.learned[pid] = landmark
                self._shared[pid] = shared
                if not refined:
                    new.append(pid)
            else:
                self.counts['candidate_uncertain'] += 1
        return new

    def _held_spread(self, problem: StructureProblem, fit, state: StructureState, ids, held) -> NDArray[np.float64]:
        """Per point of the window (n, 3, 3), the covariance what the window holds gives it: its held keyframes'
        poses and the learned landmarks it holds (those too few of its keyframes see to refine).

        Both are constants of the fit but estimates: each held pose has the covariance it was published with
        (6 x 6 over (C, w), earlier windows' errors included), each held landmark its own plus shared one. A
        change h of them moves every point by d X / d h (:meth:`~ici_localizer.structure.
        _StructureLinearization.response`), so X inherits S Sigma_h S^T. That carries the scale the window
        takes from its anchors, which a landmark 8 m away from a 0.5 m baseline magnifies 16 times: adding
        only the held centres' covariance (as this module did before) let the learned landmarks' errors
        outgrow their covariances 15 m past the map (d^2 median 4-10, bench/learning.py, still lens, seed 1).
        The anchors' errors are taken as independent, except the part the held landmarks share (the errors
        of the windows they were learned in), which no number of them averages out: its mean is added whole.
        """
        n_held = self.options.held_keyframes
        Rs, ts = problem.poses(state)
        motion = GeneralMotion()
        of_held = replace(problem, station_views=tuple(range(n_held)), held=(), held_points=None)
        at = StructureState(state.points, state.k, tuple(motion.state_from_pose(Rs[v], ts[v]) for v in range(n_held)))
        _, _, j_c_held, j_x_all = of_held.jacobians(at)
        first = 4 * of_held.intrinsics_sets
        anchored = [i for i in np.flatnonzero(held) if ids[i] in self.learned]  # surveyed landmarks are exact
        j_held = np.zeros((len(problem.obs.view), 2, 6 * n_held + 3 * len(anchored)))
        j_held[:, :, :6 * n_held] = j_c_held[:, :, first:first + 6 * n_held]
        for column, i in enumerate(anchored):
            mine = problem.obs.point == i
            j_held[mine, :, 6 * n_held + 3 * column:6 * n_held + 3 * column + 3] = j_x_all[mine]
        _, _, j_c, j_x = problem.jacobians(state)
        response = fit.linearization.response(j_c, j_x, j_held)  # (n, 3, h)
        poses = response[:, :, :6 * n_held]
        sigma_poses = block_diag(*(frame.pose_covariance for frame in list(self._window)[:n_held]))
        spread = np.einsum('nah,hk,nbk->nab', poses, sigma_poses, poses)
        if anchored:
            points = response[:, :, 6 * n_held:].reshape(len(response), 3, len(anchored), 3)
            totals = np.array([self.learned[ids[i]].covariance + self._shared[ids[i]] for i in anchored])
            spread += np.einsum('napc,pcd,nbpd->nab', points, totals, points)
            spread += np.mean([self._shared[ids[i]] for i in anchored], axis=0)
        return spread

    def positions(self) -> tuple[NDArray[np.uint32], NDArray[np.float64], NDArray[np.float64]]:
        """The learned landmarks' ids (ascending), positions (map frame) and covariances (m^2, their own).

        Their own covariance is from the window they were adjusted in; the error they share with the
        other landmarks of that window is added to the poses by :meth:`shared_uncertainty`, and to the
        covariances a saved map writes (:meth:`total_covariances`).
        """
        ids = np.array(sorted(self.learned), dtype=np.uint32)
        landmarks = [self.learned[int(i)] for i in ids]
        return (ids, np.array([lm.position for lm in landmarks]).reshape(-1, 3),
                np.array([lm.covariance for lm in landmarks]).reshape(-1, 3, 3))

    def total_covariances(self, ids: NDArray[np.uint32]) -> NDArray[np.float64]:
        """Own plus shared covariance of the learned landmarks ``ids``: what a map of them alone can claim."""
        return np.array([self.learned[int(i)].covariance + self._shared[int(i)] for i in ids]).reshape(-1, 3, 3)

    def landmark_map(self, survey):
        """``survey`` with the learned landmarks and their total covariances: the map the next frames are
        localized against (and the one a saved map writes). Their totals, not their own covariances: a frame
        posed with free intrinsics passes its landmarks' errors into its pose (:func:`~ici_localizer.adaptive.
        localize_adaptive`), and with their own covariances alone the walk's frames at the map's edge sat at
        d^2 30 against the 0.1 % limit of 26 (tests/localizer/test_learning.py, per frame)."""
        ids, points, _ = self.positions()
        return combined_map(survey, ids, points, self.total_covariances(ids))


def _adjusted_window(learner: LandmarkLearner) -> tuple[LandmarkLearner, list[int]]:
    """A window adjustment in an executor: the learner copy after it, and the ids it learned."""
    return learner, learner._adjust_counted()


def learn_from_frame(learner: LandmarkLearner, estimate: PoseEstimate, ids: NDArray[np.uint32], pixels: NDArray[np.float64],
                     landmark_map, survey, segment: Hashable | None = None) -> PoseEstimate:
    """One localized frame into ``learner``; the estimate with its learned landmarks' common error (to publish).

    The loop of the node, ``ici-map-from-bag`` and the benchmark. ``ids``/``pixels``: the frame's finite
    observations; ``landmark_map``: what the frame was localized against (survey and learned);
    ``survey``: the surveyed map alone (both with ``lookup``). When ``learner.changed`` is set afterwards,
    the caller rebuilds its map from :meth:`LandmarkLearner.positions`. ``segment``: the lens setting
    (:meth:`LandmarkLearner.observe`).
    """
    known, _ = landmark_map.lookup(ids)
    estimate = learner.shared_uncertainty(estimate, ids[known][estimate.inliers])
    if estimate.distortion is not None and not estimate.distortion.is_identity:
        # the learner triangulates pinhole rays: what an ideal lens with the frame's K would have seen
        pixels, valid = estimate.camera.undistort_pixels(pixels)
        ids, pixels = ids[valid], pixels[valid]
    in_survey, survey_points = survey.lookup(ids)
    learner.observe(estimate, ids, pixels, in_survey, survey_points, segment)
    return estimate
