"""Adaptive intrinsics: a running estimate of the camera while the lens holds still or zooms smoothly.

Werman et al.'s premise is that every frame's intrinsics are unknown, and the
per-frame solve (:func:`~ici_localizer.frames.localize_frame`) is what lets ici
follow any zoom. While the lens holds still (or zooms steadily) it throws away
what earlier frames said: four free intrinsics cost the pose 5-6x the calibrated
camera's error. :class:`IntrinsicsTracker` keeps what they said, a Kalman filter
over (fx, fy, u0, v0) and the zoom rate r (fx, fy grow by 1 + r a frame), and
:func:`localize_adaptive` uses it:

1. the frame is solved per frame, as always (RANSAC, the lens, every gate);
2. its maximum-likelihood intrinsics k (covariance C, from the fit refined once
   more in the raw pixels) are tested against the filter's prediction (x, P):
   the innovation d^2 = (k - x)^T (C + P)^-1 (k - x) beyond the chi-square(4)
   quantile at ``change_significance`` is a change (a zoom starting or stopping, a
   focus change, a swapped lens): the per-frame solution is published and the
   filter restarts from it, its rate unknown;
3. otherwise the frame is fitted again as a MAP fit under the prediction
   (:class:`~ici_localizer.lens.ParameterPrior`): the published pose and
   covariance are those of the pixels and the prediction together; the filter
   takes k as its measurement. A lens that moves more than the model allows
   (focus breathing) shows as innovations larger than their chi-square(4)
   expectation; the prediction's covariance is widened by as much
   (:meth:`IntrinsicsTracker.fading`), so the pose is not held to a stale value.

``fixed`` mode is ``adaptive`` without the change test (a lens known not to move).
Motion models other than general, other unknown_intrinsics and estimated distortion are solved per
frame (their MAP fit is not built). Measured (bench/adaptive.md): a still lens's rotation comes within
1.3-1.9x of OpenCV given the true K (per frame: 5.4-6.4x), covariances calibrated; a 2 % a frame zoom
is caught on its first frame, followed at 2.9x (per frame 6.5x), and its end caught on the first held
frame; a smoothly zooming, breathing lens at 4.9x (per frame 6.4x) with 2 of 450 poses beyond the
0.1 % limit, which is why the node's default is still ``per_frame``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Camera, CameraKnowledge
from ici_geometry.errors import IciError, InvalidInput
from ici_geometry.least_squares import chi_square_quantile, parameter_covariance
from ici_localizer.frames import INTRINSICS_MODES, FrameOutcome, LocalizerSettings, localize_frame
from ici_localizer.intrinsics import intrinsics_model
from ici_localizer.lens import ParameterPrior, fit_lens
from ici_localizer.motion import motion_model
from ici_localizer.residuals import landmark_whitened_costs

MODES = INTRINSICS_MODES
FADING_WINDOW = 5  # frames whose innovations set the prior's fading factor
NAMES = ('fx', 'fy', 'u0', 'v0')


@dataclass(frozen=True)
class AdaptiveOptions:
    mode: str = 'adaptive'
    change_significance: float = 1e-4  # per-frame false-alarm rate of the change test
    focal_drift: float = 5e-4  # relative std per frame of fx, fy about the model's prediction (focus breathing)
    centre_drift_px: float = 0.05  # std per frame of u0, v0 while the lens holds
    rate_drift: float = 2e-4  # std per frame of the zoom rate (relative focal change per frame)
    rate_std: float = 0.05  # the zoom rate's std when the estimate (re)starts: 5 % a frame

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InvalidInput(f'intrinsics mode must be one of {MODES}, got {self.mode!r}')
        if not 0.0 < self.change_significance < 1.0:
            raise InvalidInput(f'change_significance must be in (0, 1), got {self.change_significance}')
        if not (self.focal_drift >= 0.0 and self.centre_drift_px >= 0.0 and self.rate_drift >= 0.0 and self.rate_std > 0.0):
            raise InvalidInput('the drifts must be non-negative and rate_std positive')


@dataclass
class IntrinsicsTracker:
    """The running estimate: a Kalman filter over x = (fx, fy, u0, v0, r), r the zoom rate.

    Between frames fx and fy grow by the factor 1 + r (a zoom is smooth: its rate changes little from one
    frame to the next, ``rate_drift``), u0 and v0 hold; each frame's own maximum-likelihood intrinsics
    are the measurement. A still lens has r = 0, and the filter learns that as it learns a zoom's rate.
    """

    options: AdaptiveOptions = AdaptiveOptions()
    state: NDArray[np.float64] | None = None  # (5,)
    state_covariance: NDArray[np.float64] | None = None  # (5, 5)
    fused: int = 0  # frames behind the estimate since it (re)started
    changes: int = 0  # changes detected
    last_change_ns: int | None = None
    last_statistic: float = float('nan')  # the last frame's innovation d^2
    recent: list[float] = field(default_factory=list)  # the innovations d^2 of the last FADING_WINDOW frames

    @property
    def mean(self) -> NDArray[np.float64] | None:
        """(fx, fy, u0, v0) now."""
        return None if self.state is None else self.state[:4]

    @property
    def covariance(self) -> NDArray[np.float64] | None:
        return None if self.state_covariance is None else self.state_covariance[:4, :4]

    @property
    def rate(self) -> float:
        return 0.0 if self.state is None else float(self.state[4])

    def fading(self) -> float:
        """lambda >= 1, the factor on the prediction's covariance: the recent innovations' mean over their
        expectation (4, chi-square(4)). A lens that moves more than the model says (focus breathing) shows as
        innovations larger than expected; weighting the prediction down by as much keeps the MAP fit from
        holding a stale value with a small covariance (a fading factor, as adaptive Kalman filters use)."""
        return max(1.0, float(np.mean(self.recent)) / 4.0) if self.recent else 1.0

    @property
    def limit(self) -> float:
        return chi_square_quantile(1.0 - self.options.change_significance, 4)

    def predict(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(x, P) for this frame before its pixels, or None before the first frame."""
        if self.state is None:
            return None
        fx, fy, u0, v0, r = self.state
        F = np.eye(5)
        F[0, 0] = F[1, 1] = 1.0 + r
        F[0, 4], F[1, 4] = fx, fy
        x = np.array([fx * (1 + r), fy * (1 + r), u0, v0, r])
        o = self.options
        Q = np.diag([(o.focal_drift * x[0]) ** 2, (o.focal_drift * x[1]) ** 2, o.centre_drift_px**2,
                     o.centre_drift_px**2, o.rate_drift**2])
        return x, F @ self.state_covariance @ F.T + Q

    def restart(self, k: NDArray[np.float64], C: NDArray[np.float64], stamp_ns: int | None, changed: bool) -> None:  # noqa: N803
        """Start again from one frame's intrinsics ``k`` (covariance ``C``), the zoom rate unknown."""
        self.state = np.concatenate([np.asarray(k, float), [0.0]])
        self.state_covariance = np.zeros((5, 5))
        self.state_covariance[:4, :4] = C
        self.state_covariance[4, 4] = self.options.rate_std**2
        self.fused, self.recent = 1, []
        if changed:
            self.changes += 1
            self.last_change_ns = stamp_ns

    def update(self, x: NDArray[np.float64], P: NDArray[np.float64], k: NDArray[np.float64],  # noqa: N803
               C: NDArray[np.float64]) -> None:  # noqa: N803
        """The Kalman update of the prediction (x, P) with the frame's intrinsics k (covariance C)."""
        S = P[:4, :4] + C
        gain = np.linalg.solve(S, P[:4, :]).T  # P H^T S^-1, H = [I 0]
        self.state = x + gain @ (k - x[:4])
        self.state_covariance = P - gain @ P[:4, :]
        self.state_covariance = 0.5 * (self.state_covariance + self.state_covariance.T)
        self.fused += 1

    @property
    def state_name(self) -> str:
        if self.options.mode == 'per_frame':
            return 'per_frame'
        if self.state is None or self.fused < 2:
            return 'converging'
        # a rate beyond 3 of its std: the filter follows a zoom
        zooming = abs(self.state[4]) > 3.0 * math.sqrt(max(self.state_covariance[4, 4], 0.0))
        return 'zooming' if zooming else 'holding'


def _refit(points, pixels, estimate, settings: LocalizerSettings, prior: ParameterPrior | None):
    """The frame's fit in the raw pixels from its estimate (pose, four intrinsics, its lens held), under ``prior``."""
    model = motion_model(settings.motion, settings.planar_height)
    intrinsics = intrinsics_model('fx fy u0 v0', None)
    distortion = estimate.camera.distortion
    state = model.state_from_pose(estimate.R, estimate.t)
    inliers = estimate.inliers
    refined = fit_lens(model, intrinsics, distortion, (), state, estimate.intrinsics, points[inliers], pixels[inliers],
                       prior, settings.pixel_noise_px)
    covariance = parameter_covariance(refined.fit, settings.pixel_noise_px)
    return refined, covariance, model


def localize_adaptive(ids, pixels, landmark_map, settings: LocalizerSettings, tracker: IntrinsicsTracker,
                      rng=None, prior=None, stamp_ns: int | None = None) -> FrameOutcome:
    """:func:`~ici_localizer.frames.localize_frame` with the running estimate (module docstring)."""
    outcome = localize_frame(ids, pixels, landmark_map, settings, rng, prior)
    estimate = outcome.estimate
    if tracker.options.mode == 'per_frame' or estimate is None or settings.motion != 'general' \
            or settings.unknown_intrinsics != 'fx fy u0 v0' or estimate.free_distortion:
        return outcome
    finite = np.all(np.isfinite(pixels), axis=1)
    known, points = landmark_map.lookup(ids[finite])
    image = pixels[finite][known]
    try:
        ml, ml_covariance, model = _refit(points, image, estimate, settings, None)
        p = model.dof
        k_ml = np.array([ml.intrinsics.fx, ml.intrinsics.fy, ml.intrinsics.u0, ml.intrinsics.v0])
        C_ml = ml_covariance[p:p + 4, p:p + 4]
        predicted = tracker.predict()
        if predicted is None:
            tracker.restart(k_ml, C_ml, stamp_ns, changed=False)
            return outcome
        x, P = predicted
        innovation = k_ml - x[:4]
        statistic = float(innovation @ np.linalg.solve(C_ml + P[:4, :4], innovation))
        tracker.last_statistic = statistic
        if tracker.options.mode == 'adaptive' and statistic > tracker.limit:
            tracker.restart(k_ml, C_ml, stamp_ns, changed=True)
            return outcome
        tracker.recent = (tracker.recent + [statistic])[-FADING_WINDOW:]
        P = P * tracker.fading()
        knowledge = CameraKnowledge(Camera(ml.intrinsics, estimate.camera.distortion), frozenset(NAMES),
                                    prior=(NAMES, x[:4], P[:4, :4]))
        map_fit, map_covariance, _ = _refit(points, image, replace(estimate, R=ml.camera.R, t=ml.camera.t),
                                            settings, ParameterPrior.of(knowledge, intrinsics_model('fx fy u0 v0', None)))
    except (IciError, np.linalg.LinAlgError):  # a refit that fails leaves the per-frame solution standing
        return outcome
    tracker.update(x, P, k_ml, C_ml)
    k = map_fit.intrinsics
    G = model.world_pose_jacobian(map_fit.camera)
    pose_covariance = G @ map_covariance[:p, :p] @ G.T
    covariances = landmark_map.lookup_covariances(ids[finite]) if hasattr(landmark_map, 'lookup_covariances') else None
    inliers = estimate.inliers
    if covariances is not None and np.any(covariances[inliers]):  # learned landmarks: as localize_frame inflates
        _, inflation = landmark_whitened_costs(map_fit.camera.R, map_fit.camera.t, Camera(k, estimate.camera.distortion),
                                               points[inliers], image[inliers], covariances[inliers],
                                               settings.pixel_noise_px)
        pose_covariance = pose_covariance * float(np.mean(inflation))
    adapted = replace(estimate, R=map_fit.camera.R, t=map_fit.camera.t, fx=k.fx, fy=k.fy, u0=k.u0, v0=k.v0,
                      covariance=pose_covariance)
    return replace(outcome, estimate=adapted)


__all__ = ['MODES', 'AdaptiveOptions', 'IntrinsicsTracker', 'localize_adaptive']
