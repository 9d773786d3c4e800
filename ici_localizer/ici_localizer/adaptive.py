"""Adaptive intrinsics: a running estimate of the camera while the lens holds still, drifts or zooms.

Werman et al.'s premise is that every frame's intrinsics are unknown, and the
per-frame solve (:func:`~ici_localizer.frames.localize_frame`) is what lets ici
follow any zoom. While the lens holds still (or zooms steadily) it throws away
what earlier frames said: four free intrinsics cost the pose 5-6x the calibrated
camera's error. :class:`IntrinsicsTracker` keeps what they said in a
multiple-model filter: five Kalman filters over (fx, fy, u0, v0) - a lens that
holds still, one that drifts, one that breathes (white jitter about its trend),
one that zooms steadily (a zoom rate r and a principal-point velocity) and one
that zooms and breathes. The likeliest over the last few frames predicts each
frame (with hysteresis: another model must gain ``switch_margin`` nats), and
:func:`localize_adaptive` uses it:

1. the frame is solved per frame, as always (RANSAC, the lens, every gate);
2. its maximum-likelihood intrinsics k (covariance C, from the fit linearized at
   the per-frame solution in the raw pixels) are tested against the filters' predictions (x, P, jitter J):
   the innovation d^2 = (k - x)^T (C + P + J)^-1 (k - x) of every model beyond the
   chi-square(4) quantile at ``change_significance`` is a change (a zoom starting or
   stopping, a focus change, a swapped lens): the per-frame solution is published
   and the filters restart from it, the rates unknown;
3. otherwise the frame is fitted again as a MAP fit under the chosen prediction (covariance P + J;
   one Gauss-Newton step from the per-frame solution, :meth:`FrameLinearization.step`): the published pose
   and covariance are those of the pixels and the prediction together; every filter
   takes k as its measurement. A lens that moves more than every model allows shows as
   innovations significantly larger than their chi-square(4) expectation; the
   prediction's covariance is widened by as much (:meth:`IntrinsicsTracker.fading`),
   so the pose is not held to a stale value.

``fixed`` mode is ``adaptive`` without the change test (a lens known not to move).
Motion models other than general, other unknown_intrinsics and estimated distortion are solved per
frame (their MAP fit is not built). Frames that rest on learned landmarks are fitted under the still
lens's prior but not fused (their errors are shared between frames, so fusing those frames' intrinsics
would be overconfident), and per frame while the lens moves. Measured
(bench/adaptive.md, 5 sequences of 90 frames, ratios to OpenCV given each frame's true K after 20
frames): a still lens 1.3x rotation and 1.1x centre with 300 landmarks, 1.6x and 1.2x with 40 (per frame
5.4-6.4x and 2.5-2.6x; the exact fusion of all earlier frames' intrinsics: 1.3x, 1.1x and 1.5x, 1.1x); a steady 600-1100 px zoom 2.0x and 1.8x (per frame 6.5x); a 2 % a frame zoom and
its end each caught within two frames, 1.6x and 1.0x 20-44 frames after it; a breathing zoom 3.3x; no
change declared on 900 still-lens frames; the centre's d^2 mean 2.8-3.1 in every scene, 4 of 2200 poses
beyond the 0.1 % limit (per frame: 7).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Intrinsics
from ici_geometry.errors import IciError, InvalidInput, NoSolution
from ici_geometry.least_squares import chi_square_quantile
from ici_localizer.frames import INTRINSICS_MODES, FrameOutcome, LocalizerSettings, localize_frame
from ici_localizer.intrinsics import intrinsics_model
from ici_localizer.motion import motion_model
from ici_localizer.residuals import lens_reprojection_residuals, reprojection_residuals

MODES = INTRINSICS_MODES
FADING_WINDOW = 5  # frames whose innovations set the prior's fading factor
MODEL_WINDOW = 20  # frames whose likelihoods choose the model
MAP_ITERATIONS = 5  # Gauss-Newton steps of a frame's MAP fit at most
# frames on learned landmarks in a row that the still lens does not predict before it counts as a change: their
# landmarks' errors are shared, so one such frame's refutation is not independent evidence (a still lens was
# declared changed 18 m past the map at one)
LEARNED_CHANGE_RUN = 3
# a step that moves the intrinsics by less, relative to the focal length, ends the fit: the linearization's error
# is second order in the step's size against the scene's geometry, not against the frame's information. Steps in
# std units failed both ways: 0.1 MAP std relinearized nearly every frame (+0.3 ms at 300 landmarks), and 2 of the
# frame's own stds left a 10-landmark frame 2 m off at d^2 83 (bench/learning.md, still lens, seed 0)
MAP_STEP_TOLERANCE = 2e-3
# a frame whose own intrinsics lie farther from the prior (relative to the focal length) is published per frame:
# from there Gauss-Newton can settle in another basin (a 10-landmark frame whose own focal length was 17 % short
# converged 2 m off, at d^2 83, bench/learning.md, still lens, seed 0); such a frame's own solution is loose, and
# says so
MAP_MAX_DISTANCE = 0.05
NAMES = ('fx', 'fy', 'u0', 'v0')


@dataclass(frozen=True)
class AdaptiveOptions:
    mode: str = 'adaptive'
    change_significance: float = 1e-4  # per-frame false-alarm rate of the change test
    still_focal_drift: float = 1e-5  # relative std per frame of fx, fy of a lens that holds still
    still_centre_drift_px: float = 0.002  # std per frame of its u0, v0
    focal_drift: float = 5e-4  # relative std per frame of fx, fy of a drifting or zooming lens
    centre_drift_px: float = 0.05  # std per frame of its u0, v0
    focal_jitter: float = 0.004  # relative std of a breathing lens's fx, fy about their trend, each frame
    centre_jitter_px: float = 0.5  # std of its u0, v0 about theirs
    switch_margin: float = 3.0  # log-likelihood (nats, over MODEL_WINDOW frames) another model must gain to predict
    fading_significance: float = 0.01  # the recent innovations' excess must be this unlikely to widen the prior
    rate_drift: float = 2e-4  # std per frame of the zoom rate (relative focal change per frame)
    rate_std: float = 0.05  # the zoom rate's std when the estimate (re)starts: 5 % a frame
    centre_rate_drift_px: float = 0.005  # std per frame of the principal point's velocity along a zoom
    centre_rate_std_px: float = 0.5  # its std (px a frame) when the estimate (re)starts

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InvalidInput(f'intrinsics mode must be one of {MODES}, got {self.mode!r}')
        if not 0.0 < self.change_significance < 1.0:
            raise InvalidInput(f'change_significance must be in (0, 1), got {self.change_significance}')
        drifts = (self.still_focal_drift, self.still_centre_drift_px, self.focal_drift, self.centre_drift_px,
                  self.rate_drift, self.focal_jitter, self.centre_jitter_px, self.centre_rate_drift_px)
        if not (all(d >= 0.0 for d in drifts) and self.rate_std > 0.0 and self.centre_rate_std_px >= 0.0):
            raise InvalidInput('the drifts and centre_rate_std_px must be non-negative and rate_std positive')
        if not 0.0 < self.fading_significance < 1.0:
            raise InvalidInput(f'fading_significance must be in (0, 1), got {self.fading_significance}')


@dataclass
class IntrinsicsFilter:
    """A Kalman filter over x = (fx, fy, u0, v0, r, du, dv): fx and fy grow by 1 + r a frame (r the zoom rate),
    u0 and v0 by du, dv (the principal point moving along a zoom), each with a random-walk drift; each frame's
    intrinsics are x's plus a white jitter (focus breathing: relative ``focal_jitter`` on fx, fy,
    ``centre_jitter_px`` on u0, v0). ``rate_std`` and ``centre_rate_std`` 0 (with their drifts 0) keep the
    rates at 0: a lens that holds or drifts."""

    focal_drift: float
    centre_drift_px: float
    rate_drift: float = 0.0
    rate_std: float = 0.0
    centre_rate_drift_px: float = 0.0
    centre_rate_std_px: float = 0.0
    focal_jitter: float = 0.0
    centre_jitter_px: float = 0.0
    state: NDArray[np.float64] | None = None  # (7,)
    covariance: NDArray[np.float64] | None = None  # (7, 7)

    def predict(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The next frame's trend x and its covariance (7, 7), without the jitter."""
        fx, fy, u0, v0, r, du, dv = self.state
        F = np.eye(7)
        F[0, 0] = F[1, 1] = 1.0 + r
        F[0, 4], F[1, 4] = fx, fy
        F[2, 5] = F[3, 6] = 1.0
        x = np.array([fx * (1 + r), fy * (1 + r), u0 + du, v0 + dv, r, du, dv])
        Q = np.diag([0.0, 0.0, self.centre_drift_px**2, self.centre_drift_px**2, self.rate_drift**2,
                     self.centre_rate_drift_px**2, self.centre_rate_drift_px**2])
        Q[:2, :2] = self.focal_drift**2 * np.outer(x[:2], x[:2])  # the focal length drifts, the aspect does not
        return x, F @ self.covariance @ F.T + Q

    def jitter(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """(4, 4) covariance of one frame's intrinsics about the trend x. Breathing scales the focal length, so
        fx and fy move together (the pixels' aspect holds): rank one along (fx, fy). Measured: an independent
        jitter on each let the no-jitter model look likelier on a breathing lens (the per-frame fit knows
        fx - fy far better than their common scale, and the jitter's share across that direction cost it
        likelihood), which then predicted a frame at d^2 30 against the family-wise limit of 28."""
        J = np.diag([0.0, 0.0, self.centre_jitter_px**2, self.centre_jitter_px**2])
        J[:2, :2] = self.focal_jitter**2 * np.outer(x[:2], x[:2])
        return J

    def frame_prior(self, x: NDArray[np.float64], P: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N803
        """(4, 4) covariance of the frame's intrinsics under the prediction (x, P): the trend's and the jitter."""
        return P[:4, :4] + self.jitter(x)

    def restart(self, k: NDArray[np.float64], C: NDArray[np.float64]) -> None:  # noqa: N803
        self.state = np.concatenate([np.asarray(k, float), np.zeros(3)])
        self.covariance = np.diag([0.0] * 4 + [self.rate_std**2] + [self.centre_rate_std_px**2] * 2)
        self.covariance[:4, :4] = C + self.jitter(k)

    def update(self, x, P, k, C) -> None:  # noqa: N803
        """The Kalman update of the prediction (x, P) with the frame's intrinsics k (covariance C)."""
        gain = np.linalg.solve(self.frame_prior(x, P) + C, P[:4, :]).T  # P H^T S^-1, H = [I 0]
        self.state = x + gain @ (k - x[:4])
        covariance = P - gain @ P[:4, :]
        self.covariance = 0.5 * (covariance + covariance.T)


FILTER_FIELDS = ('focal_drift', 'centre_drift_px', 'rate_drift', 'rate_std', 'centre_rate_drift_px',
                 'centre_rate_std_px', 'focal_jitter', 'centre_jitter_px')  # IntrinsicsFilter's parameters, in order


@dataclass
class FilterBank:
    """:class:`IntrinsicsFilter`'s equations for several filters at once, stacked: one numpy call each
    instead of one per filter (the tracker runs five every frame; measured 0.8 ms a frame as separate
    filters). IntrinsicsFilter stays the reference, and the tests compare the two."""

    names: tuple[str, ...]
    parameters: NDArray[np.float64]  # (m, 8), FILTER_FIELDS
    state: NDArray[np.float64] | None = None  # (m, 7)
    covariance: NDArray[np.float64] | None = None  # (m, 7, 7)

    @classmethod
    def of(cls, filters: dict[str, IntrinsicsFilter]) -> FilterBank:
        return cls(tuple(filters), np.array([[getattr(f, name) for name in FILTER_FIELDS] for f in filters.values()]))

    def filter(self, name: str) -> IntrinsicsFilter:
        """The named filter as an IntrinsicsFilter (a copy)."""
        i = self.names.index(name)
        return IntrinsicsFilter(*(float(v) for v in self.parameters[i]),
                                state=None if self.state is None else self.state[i].copy(),
                                covariance=None if self.covariance is None else self.covariance[i].copy())

    def predict(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        focal_drift, centre_drift, rate_drift, _, centre_rate_drift, _, _, _ = self.parameters.T
        fx, fy, u0, v0, r, du, dv = self.state.T
        m = len(self.state)
        F = np.tile(np.eye(7), (m, 1, 1))
        F[:, 0, 0] = F[:, 1, 1] = 1.0 + r
        F[:, 0, 4], F[:, 1, 4] = fx, fy
        F[:, 2, 5] = F[:, 3, 6] = 1.0
        x = np.column_stack([fx * (1 + r), fy * (1 + r), u0 + du, v0 + dv, r, du, dv])
        Q = np.zeros((m, 7, 7))
        Q[:, 2, 2] = Q[:, 3, 3] = centre_drift**2
        Q[:, 4, 4] = rate_drift**2
        Q[:, 5, 5] = Q[:, 6, 6] = centre_rate_drift**2
        Q[:, :2, :2] = focal_drift[:, None, None] ** 2 * x[:, :2, None] * x[:, None, :2]
        return x, F @ self.covariance @ F.transpose(0, 2, 1) + Q

    def jitter(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        focal_jitter, centre_jitter = self.parameters[:, 6], self.parameters[:, 7]
        J = np.zeros((len(self.parameters), 4, 4))
        J[:, 2, 2] = J[:, 3, 3] = centre_jitter**2
        J[:, :2, :2] = focal_jitter[:, None, None] ** 2 * x[:, :2, None] * x[:, None, :2]
        return J

    def frame_prior(self, x: NDArray[np.float64], P: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N803
        return P[:, :4, :4] + self.jitter(x)

    def restart(self, k: NDArray[np.float64], C: NDArray[np.float64]) -> None:  # noqa: N803
        m = len(self.parameters)
        self.state = np.zeros((m, 7))
        self.state[:, :4] = k
        self.covariance = np.zeros((m, 7, 7))
        self.covariance[:, 4, 4] = self.parameters[:, 3] ** 2
        self.covariance[:, 5, 5] = self.covariance[:, 6, 6] = self.parameters[:, 5] ** 2
        self.covariance[:, :4, :4] = C + self.jitter(self.state)

    def update(self, x, P, k, C) -> None:  # noqa: N803
        gain = np.linalg.solve(self.frame_prior(x, P) + C, P[:, :4, :]).transpose(0, 2, 1)  # (m, 7, 4)
        self.state = x + np.einsum('mij,mj->mi', gain, k - x[:, :4])
        covariance = P - gain @ P[:, :4, :]
        self.covariance = 0.5 * (covariance + covariance.transpose(0, 2, 1))


@functools.lru_cache(maxsize=64)
def _quantile(probability: float, dof: int) -> float:  # a few fixed quantiles, asked for every frame
    return chi_square_quantile(probability, dof)


@dataclass
class IntrinsicsTracker:
    """The running estimate: five Kalman filters over the intrinsics (a multiple-model filter), for a lens
    that holds still, drifts (a principal point that wanders), breathes (white jitter about the trend),
    zooms steadily, or zooms and breathes.

    Each frame's own maximum-likelihood intrinsics are every filter's measurement. The one whose recent
    innovations are the likeliest (summed log-likelihood over MODEL_WINDOW frames) predicts the frame.
    A still lens is predicted with almost no drift, so its estimate averages every frame since the last
    change (measured: the drifting model's 5e-4 a frame alone holds the focal length to what ~6 frames
    say, 1.4x the calibrated camera's rotation error against 1.17x); a steady zoom with its rate, so it
    is followed rather than restarted each frame.
    """

    options: AdaptiveOptions = AdaptiveOptions()
    bank: FilterBank | None = None
    model: str = 'still'  # the filter that predicted the last frame
    fused: int = 0  # frames behind the estimate since it (re)started
    changes: int = 0  # changes detected
    last_change_ns: int | None = None
    change_stamps: list[int] = field(default_factory=list)  # the stamps of the last few changes, oldest first
    unfused: int = 0  # frames that rest on learned landmarks: fitted under the prior (if any), not fused
    from_learned: bool = False  # the estimate restarted at a learned-landmark frame: not a prior for others
    learned_refutations: int = 0  # learned-landmark frames in a row the still lens did not predict
    last_statistic: float = float('nan')  # the last frame's innovation d^2 (of the chosen filter)
    recent: list[float] = field(default_factory=list)  # the chosen filter's innovations d^2, last FADING_WINDOW frames
    likelihoods: dict[str, list[float]] = field(default_factory=dict)  # log-likelihoods per filter, same window

    def __post_init__(self) -> None:
        o = self.options
        breathing = dict(focal_jitter=o.focal_jitter, centre_jitter_px=o.centre_jitter_px)
        zooming = dict(rate_drift=o.rate_drift, rate_std=o.rate_std, centre_rate_drift_px=o.centre_rate_drift_px,
                       centre_rate_std_px=o.centre_rate_std_px)
        steady, drifting = (o.still_focal_drift, o.still_centre_drift_px), (o.focal_drift, o.centre_drift_px)
        self.bank = FilterBank.of({'still': IntrinsicsFilter(*steady),
                                   'drifting': IntrinsicsFilter(*drifting),
                                   'breathing': IntrinsicsFilter(*drifting, **breathing),
                                   'zooming': IntrinsicsFilter(*steady, **zooming),
                                   'zooming, breathing': IntrinsicsFilter(*drifting, **zooming, **breathing)})
        self.likelihoods = {name: [] for name in self.bank.names}

    @property
    def filters(self) -> dict[str, IntrinsicsFilter]:
        """Every filter, as IntrinsicsFilter copies."""
        return {name: self.bank.filter(name) for name in self.bank.names}

    @property
    def chosen(self) -> IntrinsicsFilter:
        return self.bank.filter(self.model)

    @property
    def mean(self) -> NDArray[np.float64] | None:
        """(fx, fy, u0, v0) now."""
        return None if self.bank.state is None else self.bank.state[self.bank.names.index(self.model), :4]

    @property
    def covariance(self) -> NDArray[np.float64] | None:
        return None if self.bank.state is None else self.bank.covariance[self.bank.names.index(self.model), :4, :4]

    @property
    def rate(self) -> float:
        return 0.0 if self.bank.state is None else float(self.bank.state[self.bank.names.index(self.model), 4])

    def fading(self) -> float:
        """lambda >= 1, the factor on the prediction's covariance. A lens that moves more than every model
        allows shows as innovations larger than their chi-square(4) expectation; weighting the prediction
        down by as much (their mean over 4) keeps the MAP fit from holding a stale value with a small
        covariance (a fading factor, as adaptive Kalman filters use). Only an excess that is significant
        (the recent sum beyond its chi-square(4 m) quantile at ``fading_significance``) fades: the mean of
        a few chi-square(4) draws exceeds 4 about half the time, and fading on that noise cost a still lens
        a quarter of its accuracy (measured 1.49x the calibrated camera's rotation error against 1.17x)."""
        if not self.recent:
            return 1.0
        total = float(np.sum(self.recent))
        if total <= _quantile(1.0 - self.options.fading_significance, 4 * len(self.recent)):
            return 1.0
        return max(1.0, total / (4.0 * len(self.recent)))

    @property
    def limit(self) -> float:
        return _quantile(1.0 - self.options.change_significance, 4)

    def assess(self, k: NDArray[np.float64], C: NDArray[np.float64]):  # noqa: N803
        """This frame's predictions against its intrinsics k (covariance C): (x, P) of the filter chosen, the
        smallest d^2, every filter's prediction, and whether the chosen one's d^2 is beyond the limit; None
        before the first frame."""
        if self.bank.state is None:
            return None
        X, Ps = self.bank.predict()
        S = self.bank.frame_prior(X, Ps) + C
        innovations = k - X[:, :4]
        d2 = np.einsum('mi,mi->m', innovations, np.linalg.solve(S, innovations[:, :, None])[:, :, 0])
        logdet = np.linalg.slogdet(S)[1]
        names = self.bank.names
        statistics = dict(zip(names, d2.tolist()))
        spread = dict(zip(names, logdet.tolist()))
        for name in names:
            self.likelihoods[name] = (self.likelihoods[name] + [-0.5 * (statistics[name] + spread[name])])[-MODEL_WINDOW:]
        predictions = (X, Ps)
        # the model holds until another is likelier by switch_margin; then the most permissive of those within
        # the margin of the likeliest takes over, so a tighter model predicts only once the frames prefer it
        # clearly (measured: switching to the likeliest over 5 frames let a breathing lens be predicted without
        # its jitter for a few frames, one of them at d^2 66 against the chi-square(3) 0.1 % limit of 16.3)
        totals = {name: sum(values) for name, values in self.likelihoods.items()}
        best = max(totals.values())
        if totals[self.model] < best - self.options.switch_margin:
            self.model = max((name for name in names if totals[name] >= best - self.options.switch_margin),
                             key=spread.get)
        i = names.index(self.model)
        x, P = X[i], Ps[i]
        self.last_statistic = statistics[self.model]
        return x, P, min(statistics.values()), predictions, statistics[self.model] > self.limit

    def restart(self, k: NDArray[np.float64], C: NDArray[np.float64], stamp_ns: int | None, changed: bool) -> None:  # noqa: N803
        """Start again from one frame's intrinsics ``k`` (covariance ``C``), the zoom rate unknown."""
        self.bank.restart(np.asarray(k, float), np.asarray(C, float))
        self.fused, self.recent, self.model, self.from_learned, self.learned_refutations = 1, [], 'still', False, 0
        self.likelihoods = {name: [] for name in self.bank.names}
        if changed:
            self.changes += 1
            self.last_change_ns = stamp_ns
            if stamp_ns is not None:
                self.change_stamps = (self.change_stamps + [int(stamp_ns)])[-8:]

    def update(self, predictions, k, C) -> None:  # noqa: N803
        """Every filter takes the frame's intrinsics k (covariance C); ``predictions``: assess's (x, P) of all."""
        self.bank.update(*predictions, k, C)
        self.fused += 1
        self.from_learned = False

    def absorb_calibration(self, k: NDArray[np.float64], C: NDArray[np.float64]) -> str:  # noqa: N803
        """A calibration (a calibrated ``camera_info``: ici_selfcalib's or the driver's) as a source of the prior.

        Before any frame it starts the estimate ('seeded'): the first frames are fitted under it, or refute it
        (a change: the lens is not where it was calibrated). Once frames have spoken it is tested against the
        current estimate like a frame (chi-square(4) at ``change_significance``): consistent, it is fused
        ('fused'); refuted, it is left out ('refuted': a calibration of another zoom or focus, or a stale one),
        so a still lens takes the calibration and a zoomed one keeps what its frames say. 'ignored' per frame.
        """
        k, C = np.asarray(k, float), np.asarray(C, float)
        if self.options.mode == 'per_frame':
            return 'ignored'
        if self.bank.state is None:
            self.restart(k, C, None, changed=False)
            self.fused = 0
            return 'seeded'
        state, covariance = self.chosen.state, self.chosen.covariance
        innovation = k - state[:4]
        if float(innovation @ np.linalg.solve(covariance[:4, :4] + C, innovation)) > self.limit:
            return 'refuted'
        self.bank.update(self.bank.state, self.bank.covariance, k, C)
        return 'fused'

    @property
    def segment(self) -> int | None:
        """The lens setting the last frame was taken with, as a label: frames with one label were taken while
        the lens held still (the still model predicts them, no change between them), so a learning window may
        give them one set of intrinsics (:class:`~ici_localizer.learning.LandmarkLearner`). None while the
        lens moves (another model predicts it), before the first frame, and per frame."""
        if self.options.mode == 'per_frame' or self.bank.state is None or self.model != 'still' or self.from_learned:
            return None
        return self.changes

    def held_prior(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(mean, covariance) of fx fy u0 v0 the still model predicts, read only: the prior of a frame that rests
        on learned landmarks (:func:`localize_adaptive`); None when there is none to give (:attr:`segment`)."""
        if self.segment is None:
            return None
        X, Ps = self.bank.predict()
        i = self.bank.names.index(self.model)
        return X[i, :4], self.chosen.frame_prior(X[i], Ps[i])

    @property
    def state_name(self) -> str:
        if self.options.mode == 'per_frame':
            return 'per_frame'
        if self.bank.state is None or self.fused < 2:
            return 'converging'
        return {'still': 'holding'}.get(self.model, self.model)


@dataclass(frozen=True)
class FrameLinearization:
    """A frame's fit in the raw pixels (pose, fx fy u0 v0, its lens held) linearized at its per-frame
    solution: the normal equations J^T J, J^T r of the unweighted pixel residuals, and the noise sigma."""

    model: object
    camera: object  # the motion model's CameraState
    k: NDArray[np.float64]  # (fx, fy, u0, v0)
    information: NDArray[np.float64]  # J^T J
    gradient: NDArray[np.float64]  # J^T r
    sigma: float
    cost: float = float('nan')  # r^T r
    estimate: object = None  # the PoseEstimate it was linearized at (its inliers, lens and noise)
    jacobian: NDArray[np.float64] | None = None  # J (u rows, then v rows)

    def landmark_spread(self, covariances: NDArray[np.float64],
                        prior: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None) -> NDArray[np.float64]:
        """The covariance the inlier landmarks' own errors (``covariances``, 3 x 3 each, independent, in the
        inliers' order) give the frame's maximum-likelihood parameters, or its MAP ones under ``prior`` (as
        :meth:`step` takes it): H^-1 (sum_o J_o^T S_o J_o) H^-1, S_o = A_o Sigma_o A_o^T the pixel covariance
        landmark o's error makes, H = J^T J (+ the prior's information). A_o = d pixel / d X is minus the
        Jacobian's camera-centre columns (general motion: the pixel depends on X - C), the lens included."""
        n = len(covariances)
        du, dv = -self.jacobian[:n, :3], -self.jacobian[n:, :3]
        suu = np.einsum('oi,oij,oj->o', du, covariances, du)
        svv = np.einsum('oi,oij,oj->o', dv, covariances, dv)
        suv = np.einsum('oi,oij,oj->o', du, covariances, dv)
        ju, jv = self.jacobian[:n], self.jacobian[n:]
        cross = ju.T @ (suv[:, None] * jv)
        spread = ju.T @ (suu[:, None] * ju) + jv.T @ (svv[:, None] * jv) + cross + cross.T
        inverse = np.linalg.inv(self._normal_equations(prior)[0])
        return inverse @ spread @ inverse

    def _normal_equations(self, prior: tuple[NDArray[np.float64], NDArray[np.float64]] | None):
        """(H, g): J^T J and J^T r, with the prior's rows sigma W (k - mean) added to the intrinsics' block."""
        H, g = self.information.copy(), self.gradient.copy()
        if prior is not None:
            p = self.model.dof
            mean, covariance = prior
            information = self.sigma**2 * np.linalg.inv(covariance)
            H[p:p + 4, p:p + 4] += information
            g[p:p + 4] += information @ (self.k - mean)
        return H, g

    def map_cost(self, prior: tuple[NDArray[np.float64], NDArray[np.float64]]) -> float:
        """r^T r + sigma^2 (k - mean)^T covariance^-1 (k - mean): the MAP fit's cost here."""
        mean, covariance = prior
        offset = self.k - mean
        return self.cost + self.sigma**2 * float(offset @ np.linalg.solve(covariance, offset))

    def step(self, prior: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None):
        """One Gauss-Newton step from the per-frame solution: to the maximum-likelihood fit, or under ``prior``
        (mean, covariance of fx fy u0 v0) to the MAP fit, its rows sigma W (k - mean) as
        :class:`~ici_localizer.lens.ParameterPrior` has them. The per-frame solution is the ML fit already
        (the gradient is ~0), and an accepted prior lies within the frame's own uncertainty of it, so one
        step from there is the MAP fit to second order, at the cost of a 10 x 10 solve instead of a second
        Levenberg-Marquardt run. Returns (pose state, k, covariance of all parameters)."""
        p = self.model.dof
        H, g = self._normal_equations(prior)
        delta = -np.linalg.solve(H, g)
        covariance = self.sigma**2 * np.linalg.inv(H)
        return self.model.retract(self.camera, delta[:p]), self.k + delta[p:p + 4], 0.5 * (covariance + covariance.T)


def linearize_frame(points, pixels, estimate, settings: LocalizerSettings) -> FrameLinearization:
    """The frame's :class:`FrameLinearization` at ``estimate`` over its inliers."""
    model = motion_model(settings.motion, settings.planar_height)
    intrinsics = intrinsics_model('fx fy u0 v0', None)
    camera = model.state_from_pose(estimate.R, estimate.t)
    k = np.array([estimate.fx, estimate.fy, estimate.u0, estimate.v0])  # the model's parameters as they are
    inliers = estimate.inliers
    lens = estimate.camera.distortion
    if lens.is_identity:  # a pinhole: the plain reprojection, no lens to evaluate
        evaluated = reprojection_residuals(model, intrinsics, (camera, k), points[inliers], pixels[inliers])
    else:
        evaluated = lens_reprojection_residuals(model, intrinsics, lens, (), (camera, k, np.zeros(0)),
                                                points[inliers], pixels[inliers])
    if evaluated is None:
        raise NoSolution('a landmark lies behind the camera at the per-frame solution')
    residuals, jacobian = evaluated
    # the noise the frame's own fit estimated, as its per-frame covariance has it (the tracker's pixel_noise_px
    # is an upper bound the fit test uses; on the wadham frame 0.19 px against 1 px, a 27x larger covariance)
    sigma = estimate.sigma_px if estimate.dof >= 3 else settings.pixel_noise_px
    return FrameLinearization(model, camera, k, jacobian.T @ jacobian, jacobian.T @ residuals, float(sigma),
                              float(residuals @ residuals), estimate, jacobian)


def _relative_step(move: NDArray[np.float64], k: NDArray[np.float64]) -> float:
    """The largest change of fx, fy (relative) and u0, v0 (relative to the mean focal length)."""
    focal = 0.5 * (abs(k[0]) + abs(k[1]))
    return float(max(abs(move[0] / k[0]), abs(move[1] / k[1]), abs(move[2]) / focal, abs(move[3]) / focal))


def map_fit(frame: FrameLinearization, points, pixels, settings: LocalizerSettings,
            prior: tuple[NDArray[np.float64], NDArray[np.float64]]):
    """The MAP fit under ``prior`` by Gauss-Newton from the per-frame solution ``frame``: one step, and more,
    each re-linearized, while a step still moves the intrinsics by more than MAP_STEP_TOLERANCE of the
    focal length and lowers the MAP cost. One step is the MAP fit to second order when the prior lies close to the frame's
    own solution; a frame with few or distant landmarks (its intrinsics loose) can sit far from it, and
    one step then left the centre 0.15 m off with a covariance claiming 0.016 m (d^2 82, bags/walk's
    still-lens variant, 19 landmarks 10-20 m away). Returns (frame linearized at the fit, pose, k, covariance);
    raises NoSolution when the steps stop lowering the cost, or MAP_ITERATIONS are not enough, before they
    settle, and when the frame's own intrinsics are more than MAP_MAX_DISTANCE from the prior's."""
    if _relative_step(prior[0] - frame.k, frame.k) > MAP_MAX_DISTANCE:
        raise NoSolution(f'the frame\'s own intrinsics are more than {100 * MAP_MAX_DISTANCE:g} % of the focal length '
                         'from the running estimate: too far for Gauss-Newton from them to be trusted')
    for iteration in range(MAP_ITERATIONS):
        pose, k, covariance = frame.step(prior)
        if _relative_step(k - frame.k, frame.k) < MAP_STEP_TOLERANCE:
            return frame, pose, k, covariance
        if iteration == MAP_ITERATIONS - 1:
            break
        at = replace(frame.estimate, R=pose.R, t=pose.t, fx=float(k[0]), fy=float(k[1]), u0=float(k[2]), v0=float(k[3]))
        try:
            moved = linearize_frame(points, pixels, at, settings)
        except IciError:  # the step put a landmark behind the camera
            break
        if not moved.map_cost(prior) < frame.map_cost(prior):
            break
        frame = moved
    # Gauss-Newton did not reach the optimum: its state has the optimum's small covariance without being
    # there (measured: a 10-landmark frame whose own focal length was 17 % off the prior's ended 2 m off at
    # d^2 83). The caller publishes the frame's own solution instead.
    raise NoSolution('the MAP fit under the running estimate did not converge')


def localize_adaptive(ids, pixels, landmark_map, settings: LocalizerSettings, tracker: IntrinsicsTracker,
                      rng=None, prior=None, stamp_ns: int | None = None) -> FrameOutcome:
    """:func:`~ici_localizer.frames.localize_frame` with the running estimate (module docstring)."""
    outcome = localize_frame(ids, pixels, landmark_map, settings, rng, prior)
    estimate = outcome.estimate
    if estimate is None or settings.motion != 'general' or settings.unknown_intrinsics != 'fx fy u0 v0' \
            or estimate.free_distortion:
        return outcome
    finite = np.all(np.isfinite(pixels), axis=1)
    known, points = landmark_map.lookup(ids[finite])
    image = pixels[finite][known]
    covariances = landmark_map.lookup_covariances(ids[finite]) if hasattr(landmark_map, 'lookup_covariances') else None
    learned = covariances is not None and bool(np.any(covariances[estimate.inliers]))
    if learned:
        # learned landmarks: their errors are shared by every frame that sees them, so the frames' intrinsics
        # are not independent measurements and fusing them would be overconfident (measured on bags/walk: a
        # learned-landmark pose at d^2 36 against the family-wise limit of 28). Not fused; fitted under the
        # still lens's prior, which the survey's frames made and which these landmarks did not touch.
        if tracker.options.mode != 'per_frame':
            tracker.unfused += 1
        return _on_learned_landmarks(outcome, points, image, covariances[estimate.inliers], settings, tracker, stamp_ns)
    if tracker.options.mode == 'per_frame':
        return outcome
    try:
        frame = linearize_frame(points, image, estimate, settings)
        p = frame.model.dof
        _, k_ml, ml_covariance = frame.step()
        C_ml = ml_covariance[p:p + 4, p:p + 4]
        assessed = tracker.assess(k_ml, C_ml)
        if assessed is None:
            tracker.restart(k_ml, C_ml, stamp_ns, changed=False)
            return outcome
        x, P, statistic, predictions, refuted = assessed
        if tracker.options.mode == 'adaptive' and statistic > tracker.limit:  # no model predicted this frame
            tracker.restart(k_ml, C_ml, stamp_ns, changed=True)
            return outcome
        if tracker.options.mode == 'adaptive' and refuted:
            # the other model predicted it, the likelier so far did not: no prior this frame, both filters learn
            tracker.update(predictions, k_ml, C_ml)
            return outcome
        tracker.recent = (tracker.recent + [tracker.last_statistic])[-FADING_WINDOW:]
        fading = tracker.fading()
        predictions = (predictions[0], predictions[1] * fading)
        try:
            frame, pose, k_map, map_covariance = map_fit(frame, points, image, settings,
                                                         (x[:4], fading * tracker.chosen.frame_prior(x, P)))
        except NoSolution:  # published per frame; its intrinsics are a measurement as any frame's
            tracker.update(predictions, k_ml, C_ml)
            return outcome
    except (IciError, np.linalg.LinAlgError):  # a frame that cannot be linearized keeps its per-frame solution
        return outcome
    tracker.update(predictions, k_ml, C_ml)
    return _adapted(outcome, frame, pose, k_map, map_covariance)


def _adapted(outcome: FrameOutcome, frame: FrameLinearization, pose, k_map, map_covariance) -> FrameOutcome:
    """The outcome with its estimate replaced by the MAP fit (pose, k_map, covariance of all parameters, in
    the motion model's coordinates)."""
    p = frame.model.dof
    k = Intrinsics(*(float(value) for value in k_map))
    G = frame.model.world_pose_jacobian(pose)
    pose_covariance = G @ map_covariance[:p, :p] @ G.T
    adapted = replace(outcome.estimate, R=pose.R, t=pose.t, fx=k.fx, fy=k.fy, u0=k.u0, v0=k.v0, covariance=pose_covariance)
    return replace(outcome, estimate=adapted)


def _with_landmark_spread(outcome: FrameOutcome, frame: FrameLinearization, spread: NDArray[np.float64]) -> FrameOutcome:
    """The per-frame outcome with ``spread`` (what its learned landmarks' own errors do to the frame's own fit,
    :meth:`FrameLinearization.landmark_spread`) added to its pose covariance. Free intrinsics pass a landmark
    error into the pose through the focal length: a 1.5 % focal error is 0.12 m along the optical axis at 8 m,
    which the pixels' covariance alone does not hold (measured: d^2 up to 47 at the map's edge,
    bench/learning.py, still lens, seed 1)."""
    p = frame.model.dof
    G = frame.model.world_pose_jacobian(frame.camera)
    covariance = outcome.estimate.covariance + G @ spread[:p, :p] @ G.T
    return replace(outcome, estimate=replace(outcome.estimate, covariance=0.5 * (covariance + covariance.T)))


def _on_learned_landmarks(outcome: FrameOutcome, points, image, covariances, settings: LocalizerSettings,
                          tracker: IntrinsicsTracker, stamp_ns: int | None) -> FrameOutcome:
    """A frame on learned landmarks (``covariances``: its inliers'): the MAP fit under the still lens's
    prediction, which it does not update; per frame otherwise, with the landmarks' spread in its covariance.

    The prediction is tested first, as a fused frame's is (chi-square(4) at ``change_significance``), with
    what the landmarks' own errors do to the frame's intrinsics added to its covariance
    (:meth:`FrameLinearization.landmark_spread`; without it, a still lens was declared changed 7 m past the
    map, bench/learning.py): a frame it does not predict is a change (a zoom past the map) and is published
    per frame, and the estimate restarts from it but gives learned frames no prior until a surveyed frame
    confirms it (:attr:`IntrinsicsTracker.from_learned`); a change past the map takes LEARNED_CHANGE_RUN such
    frames in a row, a single one is published per frame. With no still lens to lean on (it moves, no
    estimate yet, or ``per_frame``) the frame is published per frame."""
    try:
        frame = linearize_frame(points, image, outcome.estimate, settings)
        spread = frame.landmark_spread(covariances)
    except (IciError, np.linalg.LinAlgError):  # not linearizable here: the outcome as the frame's fit gives it
        return outcome
    prior = tracker.held_prior()
    if prior is None:
        return _with_landmark_spread(outcome, frame, spread)
    try:
        p = frame.model.dof
        _, k_ml, ml_covariance = frame.step()
        C_ml = ml_covariance[p:p + 4, p:p + 4] + spread[p:p + 4, p:p + 4]
        mean, covariance = prior
        innovation = k_ml - mean
        if tracker.options.mode == 'adaptive' \
                and float(innovation @ np.linalg.solve(covariance + C_ml, innovation)) > tracker.limit:
            tracker.learned_refutations += 1
            if tracker.learned_refutations >= LEARNED_CHANGE_RUN:
                tracker.restart(k_ml, C_ml, stamp_ns, changed=True)
                tracker.from_learned = True
            return _with_landmark_spread(outcome, frame, spread)
        tracker.learned_refutations = 0
        fitted, pose, k_map, map_covariance = map_fit(frame, points, image, settings, prior)
        # the landmarks' errors through the MAP fit (the prior takes part of them from the focal length)
        map_covariance = map_covariance + fitted.landmark_spread(covariances, prior)
    except (IciError, np.linalg.LinAlgError):
        return _with_landmark_spread(outcome, frame, spread)
    return _adapted(outcome, fitted, pose, k_map, map_covariance)


__all__ = ['MODES', 'AdaptiveOptions', 'IntrinsicsTracker', 'localize_adaptive']
