"""Adaptive intrinsics: a running estimate of the camera while the lens holds still, dropped when it moves.

Werman et al.'s premise is that every frame's intrinsics are unknown, and the
per-frame solve (:func:`~ici_localizer.frames.localize_frame`) is what lets ici
follow a zoom. While the lens holds still it throws away what earlier frames
said: four free intrinsics cost the pose 4-6x the calibrated camera's error.
:class:`IntrinsicsTracker` keeps what they said as a Gaussian over
(fx, fy, u0, v0), and :func:`localize_adaptive` uses it:

1. the frame is solved per frame, as always (RANSAC, the lens, every gate);
2. its maximum-likelihood intrinsics k (covariance C, from the fit refined once
   more in the raw pixels) are tested against the running estimate m (covariance
   P, widened by the drift Q a still lens has - focus breathing): the innovation
   d^2 = (k - m)^T (C + P + Q)^-1 (k - m) beyond the chi-square(4) quantile at
   ``change_significance`` is a change (a zoom, a focus change, a swapped lens);
3. without a change the frame is fitted again as a MAP fit under the prior
   (m, P + Q) (:class:`~ici_localizer.lens.ParameterPrior`): the published pose
   and covariance are those of the pixels and the prior together, and the
   posterior becomes the new running estimate (a Kalman update with a random-walk
   model); with a change the per-frame solution is published and the running
   estimate restarts from it. A lens that moves more than Q allows without a
   change (focus breathing, a slow zoom) shows as innovations larger than their
   chi-square(4) expectation; the prior's covariance is widened by as much
   (:meth:`IntrinsicsTracker.fading`), so the pose is not held to a stale value.

``fixed`` mode is ``adaptive`` without the change test (a lens known not to move).
Motion models other than general, other unknown_intrinsics and estimated distortion are solved per
frame (their MAP fit is not built). Measured (bench/adaptive.md): a still lens's pose comes within
1.3-1.9x of OpenCV given the true K (per frame: 5.4-6.4x), covariances calibrated; a 2 % a frame zoom
is caught on its first frame. Not yet for a smoothly zooming, breathing lens: the random-walk model
lags a ramp, and 5 of 450 poses lie beyond the 0.1 % limit there (a focal-length velocity model is
the missing piece) - which is why the node's default is still ``per_frame``.
"""

from __future__ import annotations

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
    focal_drift: float = 5e-4  # relative std per frame of fx, fy while the lens holds (focus breathing)
    centre_drift_px: float = 0.05  # std per frame of u0, v0 while the lens holds

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InvalidInput(f'intrinsics mode must be one of {MODES}, got {self.mode!r}')
        if not 0.0 < self.change_significance < 1.0:
            raise InvalidInput(f'change_significance must be in (0, 1), got {self.change_significance}')
        if not (self.focal_drift >= 0.0 and self.centre_drift_px >= 0.0):
            raise InvalidInput('the drifts must be non-negative')


@dataclass
class IntrinsicsTracker:
    """The running estimate of (fx, fy, u0, v0): mean, covariance, and how it came about."""

    options: AdaptiveOptions = AdaptiveOptions()
    mean: NDArray[np.float64] | None = None
    covariance: NDArray[np.float64] | None = None
    fused: int = 0  # frames behind the estimate since it (re)started
    changes: int = 0  # changes detected
    last_change_ns: int | None = None
    last_statistic: float = float('nan')  # the last frame's innovation d^2
    recent: list[float] = field(default_factory=list)  # the innovations d^2 of the last FADING_WINDOW frames

    def fading(self) -> float:
        """lambda >= 1, the factor on the prior's covariance: the recent innovations' mean over their expectation
        (4, chi-square(4)). A lens that moves more than Q says (focus breathing, a slow zoom) shows as innovations
        larger than expected; weighting the prior down by as much keeps the MAP fit from holding a stale value
        with a small covariance (an adaptive fading factor, as adaptive Kalman filters use)."""
        return max(1.0, float(np.mean(self.recent)) / 4.0) if self.recent else 1.0

    @property
    def limit(self) -> float:
        return chi_square_quantile(1.0 - self.options.change_significance, 4)

    def drift(self) -> NDArray[np.float64]:
        """Q: how far a still lens's intrinsics may move in a frame."""
        f = self.options.focal_drift * self.mean[:2]
        c = np.full(2, self.options.centre_drift_px)
        return np.diag(np.concatenate([f, c]) ** 2)

    def prior(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(mean, covariance) of this frame's intrinsics before its pixels: the estimate widened by Q."""
        if self.mean is None:
            return None
        return self.mean, self.covariance + self.drift()

    def restart(self, mean: NDArray[np.float64], covariance: NDArray[np.float64], stamp_ns: int | None,
                changed: bool) -> None:
        self.mean, self.covariance, self.fused = np.asarray(mean, float), np.asarray(covariance, float), 1
        self.recent = []
        if changed:
            self.changes += 1
            self.last_change_ns = stamp_ns

    @property
    def state(self) -> str:
        if self.options.mode == 'per_frame':
            return 'per_frame'
        return 'converging' if self.mean is None or self.fused < 2 else 'holding'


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
        before = tracker.prior()
        if before is None:
            tracker.restart(k_ml, C_ml, stamp_ns, changed=False)
            return outcome
        mean, covariance = before
        innovation = k_ml - mean
        statistic = float(innovation @ np.linalg.solve(C_ml + covariance, innovation))
        tracker.last_statistic = statistic
        if tracker.options.mode == 'adaptive' and statistic > tracker.limit:
            tracker.restart(k_ml, C_ml, stamp_ns, changed=True)
            return outcome
        tracker.recent = (tracker.recent + [statistic])[-FADING_WINDOW:]
        covariance = covariance * tracker.fading()
        knowledge = CameraKnowledge(Camera(ml.intrinsics, estimate.camera.distortion), frozenset(NAMES),
                                    prior=(NAMES, mean, covariance))
        map_fit, map_covariance, _ = _refit(points, image, replace(estimate, R=ml.camera.R, t=ml.camera.t),
                                            settings, ParameterPrior.of(knowledge, intrinsics_model('fx fy u0 v0', None)))
    except (IciError, np.linalg.LinAlgError):  # a refit that fails leaves the per-frame solution standing
        return outcome
    k = map_fit.intrinsics
    tracker.mean = np.array([k.fx, k.fy, k.u0, k.v0])
    tracker.covariance = map_covariance[p:p + 4, p:p + 4]
    tracker.fused += 1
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
