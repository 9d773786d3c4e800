"""Self-calibration from tracked points: pairs, fundamental matrices, Kruppa, degeneracy checks.

``calibrate_from_tracks`` takes frames of tracked points (dicts id -> (u, v)),
estimates F for every pair of frames that shares enough tracks, drops pairs
that cannot constrain the intrinsics (too few inliers, a homography explains
them, too little parallax), fits the simplified Kruppa equations with the
covariance weights and a robust loss (where that fit has no solution and a bundle adjustment follows,
the pairs' focal lengths by Bougnoux's formula start it instead: :mod:`ici_selfcalib.focal`), and
then checks the recovered motions
for the critical sequences of Kruppa-based self-calibration (Sturm 1997):
rotation axes all parallel (planar or turntable motion) or almost no rotation.
In those cases it raises instead of returning a wrong K.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace

import numpy as np

from ici_geometry.errors import Degenerate, IciError, InvalidInput, NoSolution
from ici_selfcalib.calibration import Calibration, self_calibrate
from ici_selfcalib.essential import RelativeMotion, motion_from_fundamental
from ici_selfcalib.focal import bougnoux_start
from ici_selfcalib.fundamental import FundamentalEstimate, estimate_fundamental
from ici_selfcalib.kruppa import ImageFrame

MIN_COMMON_TRACKS = 30
PARALLEL_AXES_DEG = 10.0  # all rotation axes within this cone: planar / turntable motion
MIN_ROTATION_DEG = 2.0  # every rotation smaller: near-pure translation


class Unset:
    def __repr__(self) -> str:
        return 'UNSET'


UNSET = Unset()  # a keyword shortcut that was not given (None is a value: max_focal_variation=None, no test)


@dataclass(frozen=True)
class SelfCalibrationOptions:
    """Every setting of the pipeline tracks -> F per pair -> Kruppa -> bundle adjustment (and, from images, features)."""

    threshold_px: float = 3.0  # RANSAC inlier threshold of each pair's F (Sampson distance, px)
    min_common_tracks: int = MIN_COMMON_TRACKS  # a pair of frames sharing fewer tracks is left out
    skew: bool = False  # estimate the angle between the image axes too
    refine: bool = True  # bundle adjustment after the Kruppa stage
    max_focal_variation: float | None = 0.02  # constancy test of the intrinsics (None: no test)
    radial_terms: int = 2  # lens terms the bundle adjustment tries (k1, k2: COLMAP's RADIAL) and keeps if needed; 0: none
    features: str = 'sift'  # from images: 'sift' or 'orb'
    max_features: int = 4000
    ratio: float = 0.8  # Lowe's ratio test of the matches

    def __post_init__(self) -> None:
        if not (math.isfinite(self.threshold_px) and self.threshold_px > 0):
            raise InvalidInput(f'threshold_px must be positive, got {self.threshold_px}')
        if self.min_common_tracks < 8:
            raise InvalidInput(f'min_common_tracks must be at least 8 (the eight-point algorithm), got {self.min_common_tracks}')
        if self.max_focal_variation is not None and not self.max_focal_variation > 0:
            raise InvalidInput(f'max_focal_variation must be positive or None, got {self.max_focal_variation}')
        if not 0.0 < self.ratio <= 1.0:
            raise InvalidInput(f'ratio must be in (0, 1], got {self.ratio}')
        if self.radial_terms not in (0, 1, 2):
            raise InvalidInput(f'radial_terms must be 0, 1 or 2, got {self.radial_terms}')
        if self.max_features < 8:
            raise InvalidInput(f'max_features must be at least 8, got {self.max_features}')

    def updated(self, **shortcuts) -> SelfCalibrationOptions:
        """These options with the keyword shortcuts that were given (not UNSET)."""
        given = {name: value for name, value in shortcuts.items() if value is not UNSET}
        unknown = set(given) - {f.name for f in fields(self)}
        if unknown:
            raise InvalidInput(f'unknown self-calibration options {sorted(unknown)}')
        return replace(self, **given) if given else self


@dataclass(frozen=True)
class PairEstimate:
    frames: tuple[int, int]
    estimate: FundamentalEstimate | None
    reason: str  # why the pair is unused ('' if used)
    pts1: np.ndarray
    pts2: np.ndarray


def pair_correspondences(tracks: Sequence[Mapping[int, tuple[float, float]]], i: int, j: int):
    common = sorted(set(tracks[i]) & set(tracks[j]))
    return (np.array([tracks[i][k] for k in common], float).reshape(-1, 2),
            np.array([tracks[j][k] for k in common], float).reshape(-1, 2))


def estimate_pairs(tracks, min_common: int = MIN_COMMON_TRACKS, threshold_px: float = 3.0) -> list[PairEstimate]:
    pairs = []
    for i, j in itertools.combinations(range(len(tracks)), 2):
        pts1, pts2 = pair_correspondences(tracks, i, j)
        if len(pts1) < min_common:
            pairs.append(PairEstimate((i, j), None, f'{len(pts1)} common tracks (< {min_common})', pts1, pts2))
            continue
        try:
            estimate = estimate_fundamental(pts1, pts2, threshold_px=threshold_px)
        except IciError as exc:  # the pair is unusable, and the reason says why
            pairs.append(PairEstimate((i, j), None, str(exc), pts1, pts2))
            continue
        pairs.append(PairEstimate((i, j), estimate, '; '.join(estimate.flags), pts1, pts2))
    return pairs


def critical_motion(motions: Sequence[RelativeMotion]) -> str | None:
    """Why a set of relative motions cannot fix the intrinsics, or None."""
    angles = [math.degrees(m.rotation_angle) for m in motions]
    if max(angles) < MIN_ROTATION_DEG:
        return f'near-pure translation: every rotation is below {MIN_ROTATION_DEG} deg (critical for Kruppa)'
    axes = [m.rotation_axis for m, a in zip(motions, angles) if a >= MIN_ROTATION_DEG]
    spread = max(
        (math.degrees(math.acos(min(abs(float(a @ b)), 1.0))) for a, b in itertools.combinations(axes, 2)),
        default=0.0,
    )
    if spread < PARALLEL_AXES_DEG:
        return (f'rotation axes parallel within {spread:.1f} deg (planar or turntable motion): '
                'a critical motion for Kruppa self-calibration')
    return None


@dataclass(frozen=True)
class TrackCalibration:
    calibration: Calibration
    pairs: list[PairEstimate]
    motions: list[RelativeMotion]


def calibrate_tracks(
    tracks: Sequence[Mapping[int, tuple[float, float]]],
    image_size: tuple[int, int],
    *,
    options: SelfCalibrationOptions | None = None,
    skew: bool | Unset = UNSET,
    threshold_px: float | Unset = UNSET,
) -> TrackCalibration:
    """The Kruppa stage with everything it used and why pairs were left out.

    ``skew``, ``threshold_px``: shortcuts for the fields of ``options``.
    """
    options = (options or SelfCalibrationOptions()).updated(skew=skew, threshold_px=threshold_px)
    skew = options.skew
    if len(tracks) < 3:
        raise InvalidInput(f'self-calibration needs at least 3 frames, got {len(tracks)}')
    pairs = estimate_pairs(tracks, min_common=options.min_common_tracks, threshold_px=options.threshold_px)
    used = [p for p in pairs if p.estimate is not None and not p.reason]
    if 2 * len(used) < (5 if skew else 4):
        reasons = '; '.join(f'{p.frames}: {p.reason}' for p in pairs if p.reason)
        raise Degenerate(f'only {len(used)} usable frame pairs ({reasons})')
    try:
        calibration = self_calibrate(
            [p.estimate.F for p in used], image_size, covariances=[p.estimate.covariance for p in used], skew=skew,
        )
    except (Degenerate, NoSolution) as failure:
        # the Kruppa fit failed or gave intrinsics no camera has: a critical motion is the likeliest
        # cause and the one worth reporting; a nominal K is enough to see it
        motions = [motion_from_fundamental(p.estimate.F, nominal_intrinsics(image_size), p.pts1[p.estimate.inliers],
                                           p.pts2[p.estimate.inliers]) for p in used]
        reason = critical_motion(motions)
        if reason is not None:
            raise Degenerate(f'degenerate: {reason}') from None
        if isinstance(failure, Degenerate) or not options.refine:
            raise
        # no critical motion, yet no Kruppa solution (a fit poisoned by pairs near a homography): the bundle
        # adjustment, which grows its reconstruction view by view and so does not need a close start, starts
        # from the pairs' median focal length by Bougnoux's formula with the principal point at the centre
        try:
            calibration = bougnoux_start([p.estimate.F for p in used], image_size)
        except NoSolution as exc:
            raise NoSolution(f'{failure}; {exc}') from None
    trusted = [p for p, w in zip(used, calibration.pair_weights) if w >= 0.1]
    motions = [motion_from_fundamental(p.estimate.F, calibration.K, p.pts1[p.estimate.inliers],
                                       p.pts2[p.estimate.inliers]) for p in trusted]
    reason = critical_motion(motions)
    if reason is not None:
        raise Degenerate(f'degenerate: {reason}')
    return TrackCalibration(calibration, pairs, motions)


def nominal_intrinsics(image_size: tuple[int, int]) -> np.ndarray:
    """A camera with a ~53 degree field of view across the larger side, principal point at the centre."""
    f = float(max(image_size))
    u0, v0 = ImageFrame.for_image(image_size).center
    return np.array([[f, 0, u0], [0, f, v0], [0, 0, 1.0]])


def calibrate_from_tracks(
    tracks: Sequence[Mapping[int, tuple[float, float]]],
    image_size: tuple[int, int],
    *,
    options: SelfCalibrationOptions | None = None,
    refine: bool | Unset = UNSET,
    skew: bool | Unset = UNSET,
    max_focal_variation: float | None | Unset = UNSET,
    threshold_px: float | Unset = UNSET,
) -> Calibration:
    """Constant intrinsics from point tracks (a list of frames, each a dict id -> (u, v)).

    ``options`` (:class:`SelfCalibrationOptions`) holds every setting; the keywords are shortcuts for
    its fields. ``refine`` adds a bundle adjustment over the tracks after the Kruppa stage (see
    :mod:`ici_selfcalib.bundle`); ``skew`` estimates the angle between the image axes in both
    stages. With ``refine``, constant intrinsics are tested too: per-keyframe focal lengths further
    apart than ``max_focal_variation`` (and beyond their noise) raise :class:`Refuted` (None: no
    test). Raises InvalidInput, Degenerate, NoSolution or Refuted (all ValueError) for malformed,
    critical, unsolvable or zooming data, with the reason.
    """
    options = (options or SelfCalibrationOptions()).updated(
        refine=refine, skew=skew, max_focal_variation=max_focal_variation, threshold_px=threshold_px)
    result = calibrate_tracks(tracks, image_size, options=options)
    if not options.refine:
        return result.calibration
    from ici_selfcalib.bundle import refine_calibration

    return refine_calibration(result, tracks, image_size, skew=options.skew, max_focal_variation=options.max_focal_variation,
                              radial=options.radial_terms)


__all__ = ['SelfCalibrationOptions', 'calibrate_from_tracks', 'calibrate_tracks', 'critical_motion']
