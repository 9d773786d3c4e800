"""Self-calibration that grows with its keyframes: each new keyframe joins the last reconstruction.

A full solve (:func:`ici_selfcalib.tracks.calibrate_from_tracks`: F for every pair of keyframes,
the Kruppa fit of Lourakis and Deriche Sec. 6, reconstructions from several starts, the lens test,
bundle adjustment) costs seconds and grows with the square of the keyframes. When a window gains
a keyframe, most of it was solved already: its cameras, points, K and lens are a start in the basin
of the new optimum. :func:`extend_calibration` registers the new keyframes into that reconstruction
by PnP inside RANSAC with the current K and lens (COLMAP's incremental registration), triangulates
the tracks they complete, and bundle-adjusts everything from there (rounds of triangulation and
adjustment until K settles, :func:`ici_selfcalib.bundle.adjust_rounds`), keeping the lens model
the last full solve chose.

The result passes the full solve's own checks: residuals at the level of the full solve that
made the start, no critical motion among the cameras (Sturm 1997, as
:func:`ici_selfcalib.tracks.critical_motion`), and the constancy test of the intrinsics
(:func:`ici_selfcalib.bundle.check_constancy`: a zoom is refuted the same way). Where the data
call for a full solve instead, :class:`StartUnusable` says why: no keyframe of the last full
solve is left in the window (the lens model was chosen on data that are gone), too few cameras
carried over, a keyframe that PnP cannot place, residuals above the start's, focal lengths outside
the range a bundle adjustment may end at (:func:`ici_selfcalib.bundle.check_focal_range`), or cameras in a
critical motion (the full solve's Kruppa stage is the one to refuse that, with its reason).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import IciError, NoSolution
from ici_selfcalib.bundle import (
    MIN_POINTS,
    Reconstruction,
    adjust_rounds,
    calibration_from_fit,
    check_constancy,
    check_focal_range,
    register_views,
)
from ici_selfcalib.calibration import Calibration
from ici_selfcalib.essential import RelativeMotion
from ici_selfcalib.tracks import critical_motion

MIN_REGISTRATION_POINTS = 20  # reconstructed points a new keyframe must see to be placed by PnP
RESIDUAL_GROWTH = 1.5  # a warm fit with its RMS above this times the full solve's is not the same camera model
INCREMENTAL_METHOD = 'svd+bundle adjustment, incremental'


class StartUnusable(IciError):
    """The last reconstruction cannot start this window's solve: a full solve is needed (the reason says why)."""

    kind = 'start_unusable'


@dataclass(frozen=True)
class WarmStart:
    """A solved reconstruction to extend, its cameras keyed by keyframe stamp (frame indices shift as the window slides)."""

    reconstruction: Reconstruction
    sigma_px: float  # the residual RMS of the full solve behind it
    solved_stamps: frozenset[int]  # the keyframes of that full solve: its lens model was chosen on them
    lens_statistic: float
    # the views' jackknife covariance of the last solve that computed one: extensions carry it instead of
    # recomputing (five more adjustments, 1.5 s on fountain_p11's window), as the floor of their covariance
    between_views: NDArray[np.float64] | None = None

    @classmethod
    def after(cls, calibration: Calibration, stamps: Sequence[int], previous: WarmStart | None = None) -> WarmStart | None:
        """The start a served ``calibration`` of keyframes ``stamps`` leaves (None if it has no reconstruction).

        ``previous``: the start it was extended from (its full solve stays the reference), None after a full solve.
        """
        reconstruction = calibration.reconstruction
        if reconstruction is None:
            return None
        keyed = reconstruction.copy()
        keyed.cameras = {int(stamps[f]): pose for f, pose in reconstruction.cameras.items()}
        keyed.focal_scales = None
        between_views = calibration.between_view_covariance
        if previous is None:
            return cls(keyed, calibration.residual, frozenset(int(s) for s in stamps), calibration.lens_statistic,
                       between_views)
        return cls(keyed, previous.sigma_px, previous.solved_stamps, previous.lens_statistic, between_views)


def camera_motions(reconstruction: Reconstruction) -> list[RelativeMotion]:
    """The relative motion of every pair of the reconstruction's cameras (x_j = R x_i + t)."""
    motions = []
    for (R_i, t_i), (R_j, t_j) in itertools.combinations(reconstruction.cameras.values(), 2):
        R = R_j @ R_i.T
        t = t_j - R @ t_i
        motions.append(RelativeMotion(R, t / max(float(np.linalg.norm(t)), 1e-12), 0))
    return motions


def extend_calibration(
    start: WarmStart,
    tracks: Sequence[Mapping[int, tuple[float, float]]],
    stamps: Sequence[int],
    image_size: tuple[int, int],
    *,
    max_focal_variation: float | None,
) -> Calibration:
    """Constant intrinsics of the window ``tracks`` (keyframes stamped ``stamps``) from ``start`` (module docstring).

    Raises :class:`StartUnusable` when a full solve is needed, :class:`~ici_geometry.errors.Refuted` when
    the window refutes constant intrinsics (the full solve's test, on the extended reconstruction).
    """
    if not start.solved_stamps & set(stamps):
        raise StartUnusable('no keyframe of the last full solve is left in the window')
    index = {int(s): f for f, s in enumerate(stamps)}
    previous = start.reconstruction
    reconstruction = Reconstruction(previous.K.copy(), previous.skew, previous.radial.copy())
    reconstruction.cameras = {index[s]: (R.copy(), t.copy()) for s, (R, t) in previous.cameras.items() if s in index}
    if len(reconstruction.cameras) < 2:
        raise StartUnusable(f'{len(reconstruction.cameras)} camera(s) of the last reconstruction left in the window')
    seen = {}
    for f in reconstruction.cameras:
        for k in tracks[f]:
            seen[k] = seen.get(k, 0) + 1
    # a point keeps its place while two of the carried cameras still see it (its track id is its identity)
    reconstruction.points = {k: X.copy() for k, X in previous.points.items() if seen.get(k, 0) >= 2}
    if len(reconstruction.points) < MIN_POINTS:
        raise StartUnusable(f'{len(reconstruction.points)} points of the last reconstruction left in the window')
    reconstruction.triangulate_tracks(tracks)
    new = [f for f in range(len(tracks)) if f not in reconstruction.cameras]
    failed = register_views(reconstruction, tracks, new, min_points=MIN_REGISTRATION_POINTS)
    if failed:
        raise StartUnusable(f'keyframe(s) {failed} could not be registered into the last reconstruction')
    try:
        reconstruction, fit = adjust_rounds(reconstruction, tracks)
    except NoSolution as exc:
        raise StartUnusable(f'the extended bundle adjustment failed: {exc}') from None
    if not fit.converged:  # still descending after every round: the start was not in the optimum's basin
        raise StartUnusable(f'the extended bundle adjustment did not converge in {fit.iterations} iterations')
    if fit.sigma_px > RESIDUAL_GROWTH * max(start.sigma_px, 0.1):
        raise StartUnusable(f'the extended reconstruction fits to {fit.sigma_px:.2f} px RMS, its start to '
                            f'{start.sigma_px:.2f}')
    if (reason := critical_motion(camera_motions(reconstruction))) is not None:
        raise StartUnusable(f'the extended cameras are near a critical motion ({reason})')
    try:
        check_focal_range(fit, image_size)
    except NoSolution as exc:
        raise StartUnusable(str(exc)) from None
    lens = ('with the lens of the last full solve' if len(reconstruction.radial)
            else 'with no lens (the last full solve needed none)')
    check_constancy(reconstruction, tracks, fit, max_focal_variation, lens)
    # the views' jackknife once the window first has enough views for one, then carried
    return calibration_from_fit(reconstruction, fit, INCREMENTAL_METHOD, lens_statistic=start.lens_statistic,
                                tracks=tracks, jackknife=start.between_views is None, between_views=start.between_views)


__all__ = ['StartUnusable', 'WarmStart', 'camera_motions', 'extend_calibration']
