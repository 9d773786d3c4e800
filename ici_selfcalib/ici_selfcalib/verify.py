"""Does a window of keyframes that cannot calibrate the camera still refute the calibration being served?

A window fails to give a calibration of its own for reasons that say nothing about the camera: a
critical motion (parallel rotation axes, Sturm 1997), a Kruppa fit without a solution, a
covariance too wide to serve. Such a window used to leave the served calibration standing, and on
a camera that zooms while it pans (the walk bag, replayed live so that the worker sees only some
windows) a calibration of the walk's middle stayed published to its end, 16 % short of the focal
length.

Data that cannot *determine* the intrinsics can still *refute* them, by a likelihood ratio: the
window is reconstructed from the served K and lens (E = K^T F K of its best pair, PnP,
triangulation) and bundle-adjusted with the intrinsics free (rounds of triangulation and
adjustment, every track it explains), then on the same points and observations with them held
at the served values. Along the
directions a critical motion leaves undetermined the cost is flat, so a served K on the critical
family costs nothing, while a focal length the window's data exclude does; a Wald test on the free
fit would not do: along the flat directions it wanders (to fy = 2350 px from 766 on a turntable
window) where its covariance means nothing.

The held fits try the served focal lengths scaled by 1 and 1 +- ``max_focal_variation`` (a
difference must be large as well as improbable, as in every constancy test of the session) and the
cheapest counts. Its excess cost over the free fit, in units of the free fit's noise variance, is
chi-square with q degrees of freedom (q intrinsics, lens terms included) if the served K is the
truth; the served K carries the noise of its own window too, about as large again when its window
was as informative, so the limit is the 1 - CONSTANCY_SIGNIFICANCE quantile of chi-square(2 q).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ici_geometry.errors import IciError
from ici_geometry.least_squares import chi_square_quantile
from ici_selfcalib.bundle import (
    CONSTANCY_SIGNIFICANCE,
    MIN_POINTS,
    adjust_rounds,
    bundle_adjust,
    initial_reconstruction,
)
from ici_selfcalib.calibration import Calibration
from ici_selfcalib.tracks import SelfCalibrationOptions, estimate_pairs


@dataclass(frozen=True)
class ServedEvidence:
    """The window's verdict on a served calibration."""

    statistic: float  # (held cost - free cost) / sigma^2 at the best of the held focal scalings
    limit: float
    scale: float  # that scaling of the served focal lengths
    free_K: np.ndarray  # the free fit's intrinsics (meaningful only along the determined directions)

    @property
    def refutes(self) -> bool:
        return self.statistic > self.limit

    def describe(self) -> str:
        return (f'the window fits its own constant K {self.statistic:.0f} (chi-square) better than any within the '
                f'focal tolerance of the served one (limit {self.limit:.0f}; its own fx {self.free_K[0, 0]:.1f} '
                f'fy {self.free_K[1, 1]:.1f} px)')


def served_evidence(
    served: Calibration,
    tracks: Sequence[Mapping[int, tuple[float, float]]],
    max_focal_variation: float | None,
    options: SelfCalibrationOptions | None = None,
) -> ServedEvidence | None:
    """The likelihood-ratio test of the module docstring; None if the window cannot be reconstructed
    from the served calibration (then it neither confirms nor refutes it)."""
    options = options or SelfCalibrationOptions()
    radial = served.distortion.coefficients[:2] if served.distortion is not None else ()
    try:
        pairs = estimate_pairs(tracks, min_common=options.min_common_tracks, threshold_px=options.threshold_px)
        start = initial_reconstruction(pairs, tracks, served.K.copy(), options.skew, radial)
        if len(start.cameras) < 3 or len(start.points) < MIN_POINTS:
            return None
        free, free_fit = adjust_rounds(start, tracks)  # the window's own constant K, every track it explains
        held = []
        variation = max_focal_variation or 0.0
        for scale in sorted({1.0, 1.0 - variation, 1.0 + variation}):
            trial = free.copy()  # the same points and observations, in the same order: the residuals pair up
            trial.K = served.K.copy()
            trial.K[0, 0] *= scale
            trial.K[1, 1] *= scale
            trial.radial = np.asarray(radial, dtype=np.float64)
            held.append((scale, bundle_adjust(trial, tracks, hold_intrinsics=True)))
        scale, held_fit = min(held, key=lambda h: h[1].inlier_cost)
    except IciError:
        return None
    mask = free_fit.inliers
    statistic = float(np.sum(held_fit.residuals[mask] ** 2) - free_fit.inlier_cost) / free_fit.sigma_px**2
    q = len(free_fit.intrinsics)
    return ServedEvidence(max(statistic, 0.0), chi_square_quantile(1.0 - CONSTANCY_SIGNIFICANCE, 2 * q), scale, free.K.copy())


__all__ = ['ServedEvidence', 'served_evidence']
