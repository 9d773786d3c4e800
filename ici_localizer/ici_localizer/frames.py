"""One tracked frame in, a pose or a counted, explained rejection out (no ROS here).

The node calls :func:`localize_frame` for every landmark message; everything
that can go wrong with real input ends as a :class:`FrameOutcome` with a
category (for counters) and a human-readable reason (for diagnostics).

A solved frame is published only if the evidence supports it (:func:`evidence_against`):
enough inliers in count and as a fraction of the known landmarks, residuals
the expected pixel noise explains (a chi-square test), and intrinsics a
camera can have. RANSAC finds a consensus even in random pixels (6 of 300
landmarks agree with some minimal sample); these gates are what keeps such a
frame from becoming a confident, wrong pose.
"""

from __future__ import annotations

import math

import time
from collections import Counter, deque
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Camera, CameraKnowledge, Distortion, Intrinsics, implausibility
from ici_geometry.errors import IciError, InvalidInput
from ici_geometry.least_squares import FIT_TEST_SIGNIFICANCE, chi_square_quantile, explained_by_noise
from ici_localizer.intrinsics import OPTIONS
from ici_localizer.lens import RADIAL, lens_evidence
from ici_localizer.motion import MOTION_DOF
from ici_localizer.pose import PoseEstimate, estimate_pose, required_landmarks
from ici_localizer.residuals import landmark_whitened_costs

# A RANSAC consensus must be at least twice the 5-point sample: random pixels give a 5-point sample
# plus a chance inlier or two (measured: 6 of 300), never ten
MIN_RANSAC_CONSENSUS = 10
# How the lens is modelled: 'auto' holds a known lens at its focal length and otherwise fits a pinhole,
# switching to estimated k1, k2 on a frame whose pixels refute the pinhole (lens_evidence); 'none' fits a
# pinhole and refuses such a frame; 'known' holds the given lens; 'estimate' fits k1, k2 on every frame
DISTORTION_OPTIONS = ('auto', 'none', 'known', 'estimate')
# How the intrinsics are carried between frames (ici_localizer.adaptive): solved afresh per frame (the paper's
# premise), a running estimate of a lens that holds still with zooms detected, or that estimate never restarted
INTRINSICS_MODES = ('per_frame', 'adaptive', 'fixed')


@dataclass(frozen=True)
class LocalizerSettings:
    motion: str = 'general'
    unknown_intrinsics: str = 'fx fy u0 v0'
    principal_point: tuple[float, float] | None = None  # used with unknown_intrinsics 'f' only
    principal_point_std_px: float = 0.0  # how far principal_point may be off (e.g. assumed at the centre); 0: exact
    known_intrinsics: tuple[float, float, float, float] | None = None  # (fx, fy, u0, v0), used with 'none' only
    ransac_threshold_px: float | None = None
    min_landmarks: int = 6
    planar_height: float = 0.0
    min_inlier_ratio: float = 0.5  # inliers / known landmarks below this: no pose
    pixel_noise_px: float = 1.0  # the tracker's noise (std per coordinate) the fit must be explained by
    image_size: tuple[int, int] | None = None  # for the plausibility of the intrinsics, if known
    tracking: bool = True  # with RANSAC, try the previous frame's pose before sampling
    distortion: str = 'auto'  # DISTORTION_OPTIONS: how the lens is modelled
    lens: Distortion | None = None  # a known lens (CameraInfo's D, or the parameters); None: unknown
    lens_focal_px: float | None = None  # the focal length (fx) the known lens was calibrated at, if known
    lens_focal_tolerance: float = 0.05  # a frame's focal length further from it than this: the known D does not apply
    intrinsics_mode: str = 'adaptive'  # INTRINSICS_MODES: per-frame intrinsics, or a running estimate (ici_localizer.adaptive)

    def validate(self, *, complete: bool = True) -> LocalizerSettings:
        """Raise InvalidInput naming the first invalid setting.

        ``complete=False`` accepts a combination a frame cannot use yet (``unknown_intrinsics`` 'f'
        before its ``principal_point``): parameters are set one at a time, and each frame checks
        :meth:`incomplete` instead.
        """
        if self.motion not in MOTION_DOF:
            raise InvalidInput(f'motion must be one of {sorted(MOTION_DOF)}, got {self.motion!r}')
        if self.unknown_intrinsics not in OPTIONS:
            raise InvalidInput(f'unknown_intrinsics must be one of {list(OPTIONS)}, got {self.unknown_intrinsics!r}')
        if self.principal_point is not None and not (
            len(self.principal_point) == 2 and all(np.isfinite(c) for c in self.principal_point)
        ):
            raise InvalidInput(f'principal_point must be two finite numbers [u0, v0], got {list(self.principal_point)}')
        if not (math.isfinite(self.principal_point_std_px) and self.principal_point_std_px >= 0):
            raise InvalidInput(f'principal_point_std_px must be finite and >= 0, got {self.principal_point_std_px}')
        if self.known_intrinsics is not None and not (
            len(self.known_intrinsics) == 4 and all(np.isfinite(c) for c in self.known_intrinsics)
            and self.known_intrinsics[0] > 0 and self.known_intrinsics[1] > 0
        ):
            raise InvalidInput(f'camera intrinsics must be [fx, fy, u0, v0] with positive focal lengths, got '
                               f'{list(self.known_intrinsics)}')
        if self.ransac_threshold_px is not None and not self.ransac_threshold_px > 0:
            raise InvalidInput('ransac_threshold_px must be positive (or unset)')
        if not 0.0 <= self.min_inlier_ratio <= 1.0:
            raise InvalidInput(f'min_inlier_ratio must be in [0, 1], got {self.min_inlier_ratio}')
        if not (np.isfinite(self.pixel_noise_px) and self.pixel_noise_px > 0):
            raise InvalidInput(f'pixel_noise_px must be positive, got {self.pixel_noise_px}')
        if self.intrinsics_mode not in INTRINSICS_MODES:
            raise InvalidInput(f'intrinsics_mode must be one of {list(INTRINSICS_MODES)}, got {self.intrinsics_mode!r}')
        if self.distortion not in DISTORTION_OPTIONS:
            raise InvalidInput(f'distortion must be one of {list(DISTORTION_OPTIONS)}, got {self.distortion!r}')
        needed = required_landmarks(self.motion, self.unknown_intrinsics)
        if self.min_landmarks < needed:
            raise InvalidInput(
                f'min_landmarks {self.min_landmarks} is below the {needed} that motion {self.motion!r} with '
                f'unknown intrinsics {self.unknown_intrinsics!r} needs',
            )
        if complete and (problem := self.incomplete()) is not None:
            raise InvalidInput(problem)
        return self

    def incomplete(self) -> str | None:
        """Why a frame cannot be solved with these settings yet, or None."""
        if self.unknown_intrinsics == 'f' and self.principal_point is None:
            return "unknown_intrinsics 'f' needs principal_point [u0, v0]"
        if self.unknown_intrinsics == 'none' and self.known_intrinsics is None:
            return ("unknown_intrinsics 'none' needs the camera's intrinsics: parameter camera_intrinsics "
                    '[fx, fy, u0, v0] or a calibrated CameraInfo on camera_info')
        if self.distortion == 'known' and self.lens is None:
            return ("distortion 'known' needs the lens: parameters distortion_model and distortion_coefficients, or a "
                    'calibrated CameraInfo on camera_info')
        return None

    def knowledge(self, lens: str) -> CameraKnowledge:
        """What a frame's fit is told about the camera: the intrinsics option, and the lens ``lens`` says
        ('pinhole', 'known': the settings' lens held, 'radial': k1 and k2 estimated)."""
        k = self.known_intrinsics or (0.0, 0.0) + tuple(self.principal_point or (0.0, 0.0))
        free = {'fx fy u0 v0': {'fx', 'fy', 'u0', 'v0'}, 'f u0 v0': {'f', 'u0', 'v0'}, 'f': {'f'}, 'none': set()}
        intrinsics = Intrinsics(k[0] or 1.0, k[1] or 1.0, k[2], k[3])
        rough = {'u0': self.principal_point_std_px, 'v0': self.principal_point_std_px} \
            if self.unknown_intrinsics == 'f' and self.principal_point_std_px > 0 else {}
        if lens == 'known':
            return CameraKnowledge(Camera(intrinsics, self.lens), frozenset(free[self.unknown_intrinsics]), known_std=rough)
        extra = set(RADIAL) if lens == 'radial' else set()
        return CameraKnowledge(Camera(intrinsics), frozenset(free[self.unknown_intrinsics] | extra), known_std=rough)

    def ignored(self) -> str | None:
        """A setting that has no effect with the others (for diagnostics), or None."""
        if self.principal_point is not None and self.unknown_intrinsics != 'f':
            return f"principal_point is ignored: unknown_intrinsics {self.unknown_intrinsics!r} estimates it"
        return None


@dataclass(frozen=True)
class FrameOutcome:
    estimate: PoseEstimate | None
    # 'pose' or why not: 'layout', 'no_map', 'settings', 'duplicate_ids', 'too_few_landmarks', the
    # solver's verdict by exception type ('invalid_input', 'degenerate', 'no_solution'), or the
    # evidence against a solution ('not_converged', 'too_few_inliers', 'poor_fit', 'implausible_intrinsics')
    category: str
    reason: str
    known: int = 0
    unknown: int = 0
    dropped_non_finite: int = 0


@dataclass
class LocalizerStats:
    """Totals since start-up, and the outcomes of the last ``window_s`` seconds (what holds now)."""

    frames: int = 0
    poses: int = 0
    unknown_ids: int = 0
    non_finite_pixels: int = 0
    learning_errors: int = 0  # internal errors while learning landmarks (the frames' poses were still published)
    rejected: Counter[str] = field(default_factory=Counter)
    last_reason: str = ''
    window_s: float = 5.0
    recent: deque[tuple[float, str, str, float]] = field(default_factory=deque)  # (monotonic s, category, reason, latency s)

    def record(self, outcome: FrameOutcome, now_s: float | None = None, latency_s: float = float('nan')) -> None:
        """Count one frame; ``latency_s``: from its publication to the end of its processing, if known."""
        self.frames += 1
        self.unknown_ids += outcome.unknown
        self.non_finite_pixels += outcome.dropped_non_finite
        if outcome.estimate is not None:
            self.poses += 1
        else:
            self.rejected[outcome.category] += 1
            self.last_reason = outcome.reason
        self.recent.append((time.monotonic() if now_s is None else now_s, outcome.category, outcome.reason, latency_s))
        self._prune(self.recent[-1][0])

    def _prune(self, now_s: float) -> None:
        while self.recent and self.recent[0][0] < now_s - self.window_s:
            self.recent.popleft()

    def window(self, now_s: float | None = None) -> RecentFrames:
        """The frames of the last ``window_s`` seconds."""
        self._prune(time.monotonic() if now_s is None else now_s)
        rejected = Counter(category for _, category, _, _ in self.recent if category != 'pose')
        last = next((reason for _, category, reason, _ in reversed(self.recent) if category != 'pose'), '')
        latencies = np.array([latency for *_, latency in self.recent if np.isfinite(latency)])
        return RecentFrames(len(self.recent), len(self.recent) - sum(rejected.values()), rejected, last, self.window_s,
                            latencies)


@dataclass(frozen=True)
class RecentFrames:
    frames: int
    poses: int
    rejected: Counter[str]
    last_reason: str  # of the latest rejection in the window
    seconds: float
    latencies_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))

    @property
    def rate_hz(self) -> float:
        return self.frames / self.seconds

    def latency_ms(self, percentile: float) -> float:
        return float(np.percentile(self.latencies_s, percentile) * 1e3) if self.latencies_s.size else float('nan')


def rejected(category: str, reason: str, **counts: int) -> FrameOutcome:
    return FrameOutcome(None, category, reason, **counts)


def localize_frame(
    ids: NDArray[np.uint32],
    pixels: NDArray[np.float64],
    landmark_map,
    settings: LocalizerSettings,
    rng: np.random.Generator | None = None,
    prior: PoseEstimate | None = None,
) -> FrameOutcome:
    """Pose of one frame of observations against a :class:`~ici_msgs_shim.LandmarkMap`.

    ``prior``: the previous frame's pose, if it was published; with RANSAC and ``settings.tracking``
    it is refined on the landmarks it explains and sampling happens only if it does not hold.
    """
    if landmark_map is None:
        return rejected('no_map', 'no landmark map yet')
    if (problem := settings.incomplete()) is not None:
        return rejected('settings', problem)
    unique, counts = np.unique(ids, return_counts=True)
    if np.any(counts > 1):
        return rejected('duplicate_ids', f'duplicate landmark ids in one frame: {unique[counts > 1][:10].tolist()}')
    finite = np.all(np.isfinite(pixels), axis=1)
    ids, pixels = ids[finite], pixels[finite]
    dropped = int((~finite).sum())
    known, points = landmark_map.lookup(ids)
    n_known, n_unknown = int(known.sum()), int((~known).sum())
    if n_known < settings.min_landmarks:
        return rejected(
            'too_few_landmarks', f'{n_known} known landmarks, need {settings.min_landmarks}',
            known=n_known, unknown=n_unknown, dropped_non_finite=dropped,
        )
    counts = {'known': n_known, 'unknown': n_unknown, 'dropped_non_finite': dropped}
    covariances = landmark_map.lookup_covariances(ids) if hasattr(landmark_map, 'lookup_covariances') else None
    try:
        estimate = _estimate_through_the_lens(points, pixels[known], settings, rng, prior if settings.tracking else None,
                                              covariances)
    except IciError as exc:  # only the solver's own verdicts; any other exception is a bug and propagates
        return rejected(exc.kind, str(exc), **counts)
    except LensRefutesPinhole as exc:
        return rejected('lens_distortion', str(exc), **counts)
    whitened, inflation = None, None
    if covariances is not None and np.any(covariances[estimate.inliers]):
        inliers = estimate.inliers
        costs, inflation = landmark_whitened_costs(estimate.R, estimate.t, estimate.camera, points[inliers],
                                                   pixels[known][inliers], covariances[inliers], settings.pixel_noise_px)
        whitened = float(costs.sum())
    if (evidence := evidence_against(estimate, n_known, settings, whitened)) is not None:
        return rejected(*evidence, **counts)
    if inflation is not None:
        # First order the pose covariance is proportional to the pixel noise variance, and a landmark with
        # covariance Cov(X) adds J Cov(X) J^T to its pixels' noise: scale by the mean inflation over the
        # inliers. Exact when every landmark inflates it alike; the errors learned landmarks share are
        # added by the learner (LandmarkLearner.shared_uncertainty), not here.
        estimate = replace(estimate, covariance=estimate.covariance * float(np.mean(inflation)))
    return FrameOutcome(estimate, 'pose', '', **counts)


class LensRefutesPinhole(Exception):  # noqa: N818 - a verdict, caught in localize_frame
    """distortion 'none', and the frame's pixels refute the pinhole."""


def _estimate_through_the_lens(points, pixels, settings: LocalizerSettings, rng, prior, covariances=None) -> PoseEstimate:
    """The frame's pose with the lens modelled as ``settings.distortion`` says (DISTORTION_OPTIONS).

    ``covariances``: of the landmarks (learned ones are uncertain), so that the lens test weighs each
    landmark's residual by the noise it has, not only the tracker's.
    """
    options = dict(motion=settings.motion, ransac_threshold_px=settings.ransac_threshold_px, rng=rng,
                   planar_height=settings.planar_height, min_inlier_ratio=settings.min_inlier_ratio, prior=prior)
    mode = settings.distortion
    if mode == 'estimate':
        return estimate_pose(points, pixels, camera=settings.knowledge('radial'), **options)
    if settings.lens is not None and mode in ('auto', 'known'):
        estimate = estimate_pose(points, pixels, camera=settings.knowledge('known'), **options)
        if settings.lens_focal_px is None or abs(estimate.fx / settings.lens_focal_px - 1) <= settings.lens_focal_tolerance:
            return estimate
        # the lens was calibrated at another focal length: a zoom lens's distortion changes with it
        return estimate_pose(points, pixels, camera=settings.knowledge('radial'), **options)
    estimate = estimate_pose(points, pixels, camera=settings.knowledge('pinhole'), **options)
    inflation = None
    if covariances is not None and np.any(covariances[estimate.inliers]):
        _, inflation = landmark_whitened_costs(estimate.R, estimate.t, estimate.camera, points[estimate.inliers],
                                               pixels[estimate.inliers], covariances[estimate.inliers], settings.pixel_noise_px)
    evidence = lens_evidence(points, pixels, estimate, settings.knowledge('pinhole'), settings.pixel_noise_px,
                             motion=settings.motion, planar_height=settings.planar_height, inflation=inflation)
    if not evidence.refutes_pinhole:
        return estimate
    if mode == 'none':
        k1, k2 = evidence.lens.get('k1'), evidence.lens.get('k2')
        raise LensRefutesPinhole(
            f'a lens with k1 {k1:+.3f}, k2 {k2:+.3f} explains the pixels better than the pinhole distortion: none '
            f'assumes (likelihood ratio {evidence.statistic:.0f} > {evidence.limit:.1f} at pixel_noise_px '
            f'{settings.pixel_noise_px:g}): its pose would be biased; set distortion to auto or estimate, or give the lens')
    return estimate_pose(points, pixels, camera=settings.knowledge('radial'), **options)


def evidence_against(estimate: PoseEstimate, n_known: int, settings: LocalizerSettings,
                     whitened_cost: float | None = None) -> tuple[str, str] | None:
    """(category, reason) if the data do not support ``estimate``, else None.

    * convergence: a fit its iteration cap stopped is not at a minimum;
    * inliers: at least ``min_landmarks`` (with RANSAC at least MIN_RANSAC_CONSENSUS) and at least
      ``min_inlier_ratio`` of the known landmarks;
    * fit: the fit's own cost against the pixel noise sigma. Its residuals are whitened for unit
      pixel noise (the invariants by their first-order covariance, Eqs. 38-39; reprojection errors
      as they are), so with the noise sigma_hat it estimates, T = dof sigma_hat^2 / sigma^2 is
      chi-square with the fit's dof if the model and the noise level hold; T beyond its 1 - 1e-3
      quantile means the fit does not explain the data (outliers left in, a wrong solution). The
      reprojection errors of the invariant fit are not used: that fit is not their minimum, and at
      500 dof their few-percent excess alone would fail good frames one time in ten. When some
      inliers are uncertain (learned) landmarks, ``whitened_cost`` is the sum over the inliers of the
      reprojection residuals whitened by sigma^2 I + J Cov(X) J^T
      (:func:`~ici_localizer.residuals.landmark_whitened_costs`) and the test is on it: the fit's own cost knows nothing
      of the landmarks' errors and would refuse every frame that uses learned ones;
    * intrinsics: positive focal lengths, aspect within 2, and with the image size a focal length
      and principal point a real camera can have (:func:`ici_geometry.implausibility`).
    """
    if not estimate.converged:
        return 'not_converged', (f'the fit stopped at its iteration cap ({estimate.iterations}) before reaching a minimum: '
                                 'its pose and covariance are not an estimate')
    inliers = int(estimate.inliers.sum())
    ratio = inliers / max(n_known, 1)
    needed = max(settings.min_landmarks, MIN_RANSAC_CONSENSUS if settings.ransac_threshold_px else 0)
    if inliers < needed or ratio < settings.min_inlier_ratio:
        return 'too_few_inliers', (f'{inliers} of {n_known} landmarks are inliers ({100 * ratio:.0f}%; need '
                                   f'{needed} and {100 * settings.min_inlier_ratio:.0f}%)')
    if whitened_cost is not None:
        limit = chi_square_quantile(1.0 - FIT_TEST_SIGNIFICANCE, max(estimate.dof, 1))
        if estimate.dof >= 3 and whitened_cost > limit:
            return 'poor_fit', (f'the reprojection residuals on {inliers} inliers, whitened by pixel_noise_px '
                                f'{settings.pixel_noise_px:g} and the learned landmarks\' covariances, are more than '
                                f'they explain (chi-square {whitened_cost:.0f} > {limit:.0f}, {estimate.dof} dof)')
    elif not explained_by_noise(estimate.dof * estimate.sigma_px**2, estimate.dof, settings.pixel_noise_px):
        # (with fewer than 3 dof sigma_px is the prior, not an estimate, and there is no test)
        statistic = estimate.dof * estimate.sigma_px**2 / settings.pixel_noise_px**2
        limit = chi_square_quantile(1.0 - FIT_TEST_SIGNIFICANCE, estimate.dof)
        return 'poor_fit', (f'the fit leaves {estimate.sigma_px:.2f} px noise ({estimate.rms_px:.2f} px RMS) on '
                            f'{inliers} inliers, more than pixel_noise_px {settings.pixel_noise_px:g} explains '
                            f'(chi-square {statistic:.0f} > {limit:.0f}, {estimate.dof} dof)')
    if (reason := implausibility(estimate.intrinsics, settings.image_size)) is not None:
        return 'implausible_intrinsics', f'the pose implies intrinsics no camera has: {reason}'
    return None
