"""Pose through a real lens: known distortion, or radial terms estimated with the pose and intrinsics.

The invariants of Werman et al. (Sec. 2-3) are ratios of pixel differences of
an ideal pinhole; a lens bends every ray by a different amount, so the ratios
of raw pixels are not invariant and four free intrinsics absorb part of the
bend: the fit's residuals stay near the noise while the pose is off (the
issue's measurement: a published covariance missing the error 12-55 times
over, in d^2). Here the pinhole solution is only the start:

* **known distortion** (a calibrated ``CameraInfo``'s D): the pixels are
  undistorted with the current K (while K is unknown, the pinhole solve and the
  undistortion alternate until K settles), the pinhole pipeline solves them, and
  the maximum-likelihood fit in the *raw* pixels follows, with D held;
* **estimated distortion** (coefficients named free in the
  :class:`~ici_geometry.camera.CameraKnowledge`, e.g. k1 and k2): the pinhole
  solution of the raw pixels starts a fit of pose, intrinsics and coefficients
  in the raw pixels, :func:`~ici_localizer.residuals.lens_reprojection_residuals`.

A prior in the knowledge (e.g. the focal length a calibration gave, with its covariance) makes the
fit a MAP fit (:class:`ParameterPrior`): the same fit with the prior's rows added, so the
published covariance shrinks only as far as the prior and the pixels together allow.

With RANSAC, the pinhole's consensus (which misses the image's outer parts
under a strong lens) only starts the lens fit: every landmark is classified
again by the lens model, and the fit repeated until the set holds, as the
pinhole path's local optimisation does. A fitted lens must be valid where the
landmarks are: one that folds back inside their field of view
(:meth:`~ici_geometry.distortion.Distortion.max_radius`) is no solution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Camera, CameraKnowledge, Intrinsics
from ici_geometry.distortion import Distortion
from ici_geometry.errors import InvalidInput, NoSolution
from ici_geometry.least_squares import Fit, levenberg_marquardt, parameter_covariance
from ici_geometry.ransac import RansacOptions
from ici_localizer.intrinsics import IntrinsicsModel, intrinsics_model
from ici_localizer.motion import CameraState, MotionModel, motion_model
from ici_localizer.residuals import lens_reprojection_residuals

UNDISTORT_ROUNDS = 4  # pinhole solve / undistortion alternations while K is unknown (K moves < 0.1 % after 3)
LOCAL_ROUNDS = (3.0, 2.0, 1.0, 1.0, 1.0)  # threshold factors of the re-classification, as the pinhole path


def pinhole_arguments(knowledge: CameraKnowledge) -> dict:
    """``estimate_pose``'s intrinsics arguments for the knowledge's free intrinsics."""
    free = knowledge.free & {'f', 'fx', 'fy', 'u0', 'v0'}
    k = knowledge.camera.intrinsics
    if free == {'fx', 'fy', 'u0', 'v0'}:
        return {'unknown_intrinsics': 'fx fy u0 v0'}
    if free == {'f', 'u0', 'v0'}:
        return {'unknown_intrinsics': 'f u0 v0'}
    if free == {'f'}:
        return {'unknown_intrinsics': 'f', 'principal_point': (k.u0, k.v0)}
    if not free:
        return {'unknown_intrinsics': 'none', 'known_intrinsics': Intrinsics(k.fx, k.fy, k.u0, k.v0)}
    raise InvalidInput(f'free intrinsics {sorted(free)}: ici estimates fx fy u0 v0, f u0 v0, f, or none of them')


@dataclass(frozen=True)
class LensFit:
    camera: CameraState
    intrinsics: Intrinsics
    distortion: Distortion
    fit: Fit
    pose_covariance_unit: NDArray[np.float64]  # (p, p) for sigma = 1, the other parameters marginalised


@dataclass(frozen=True)
class ParameterPrior:
    """A Gaussian prior on some of a lens fit's free parameters, as residuals in pixel units.

    ``columns``: their positions among the fit's free parameters (after the pose's); ``mean``; and
    ``whitening`` W with W^T W = covariance^-1. The fit's pixel residuals are unweighted, so the prior's
    rows are sigma W (x - mean), sigma the pixel noise: the cost over sigma^2 is then the negative log
    posterior, and sigma^2 (J^T J)^-1 its covariance (a MAP fit).
    """

    columns: tuple[int, ...]
    mean: NDArray[np.float64]
    whitening: NDArray[np.float64]

    @classmethod
    def of(cls, knowledge: CameraKnowledge, intrinsics: IntrinsicsModel) -> ParameterPrior | None:
        """The knowledge's prior in the fit's order (intrinsics model's parameters, then the free coefficients)."""
        if knowledge.prior is None:
            return None
        names, mean, covariance = knowledge.prior
        order = intrinsics.parameter_names + knowledge.free_distortion
        missing = [name for name in names if name not in order]
        if missing:  # e.g. a prior on fx while the fit estimates f
            raise InvalidInput(f'a prior on {missing}: this fit estimates {list(order)}')
        try:
            whitening = np.linalg.cholesky(np.linalg.inv(covariance)).T
        except np.linalg.LinAlgError:
            raise InvalidInput('a prior needs a positive-definite covariance') from None
        return cls(tuple(order.index(name) for name in names), mean, whitening)

    def residuals(self, free_values: NDArray[np.float64], sigma: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(rows, their Jacobian over the free parameters)."""
        jacobian = np.zeros((len(self.columns), len(free_values)))
        jacobian[:, list(self.columns)] = sigma * self.whitening
        return sigma * self.whitening @ (free_values[list(self.columns)] - self.mean), jacobian


def fit_lens(model: MotionModel, intrinsics: IntrinsicsModel, distortion: Distortion, free: tuple[int, ...],
             start: CameraState, k0: Intrinsics, world: NDArray[np.float64], pixels: NDArray[np.float64],
             prior: ParameterPrior | None = None, sigma_px: float = 1.0) -> LensFit:
    """Maximum likelihood pose (and free intrinsics and coefficients) in the raw pixels; MAP under ``prior``."""
    p, m = model.dof, intrinsics.count

    def retract(state, delta):
        camera, k, d = state
        return model.retract(camera, delta[:p]), k + delta[p:p + m], d + delta[p + m:]

    def residuals(state):
        evaluated = lens_reprojection_residuals(model, intrinsics, distortion, free, state, world, pixels)
        if evaluated is None or prior is None:
            return evaluated
        rows, jacobian = prior.residuals(np.concatenate([state[1], state[2]]), sigma_px)
        return np.concatenate([evaluated[0], rows]), np.vstack([evaluated[1], np.hstack([np.zeros((len(rows), p)), jacobian])])

    d0 = np.array([distortion.coefficients[i] for i in free])
    fit = levenberg_marquardt(residuals, retract, (start, intrinsics.initial(k0), d0))
    camera, k, d = fit.state
    values = list(distortion.coefficients)
    for index, value in zip(free, d):
        values[index] = float(value)
    return LensFit(camera, intrinsics.intrinsics(k), Distortion(distortion.model, tuple(values)), fit,
                   parameter_covariance(fit, 1.0)[:p, :p])


def held_parameter_covariance(refined: LensFit, camera: Camera, known_std: dict[str, float],
                              world: NDArray[np.float64], p: int) -> NDArray[np.float64]:
    """The pose covariance (p x p) that the held parameters' stds add, to first order.

    At the optimum the fitted parameters theta move with a held one h as d theta = A d h,
    A = -(J^T J)^-1 J^T J_h (J, J_h: the residuals' Jacobians over theta and h), so a held h
    with covariance C_h adds A C_h A^T ("consider" parameters): the pose's spread over the
    values h may have, which no residual shows since h is not fitted.
    """
    if not known_std:
        return np.zeros((p, p))
    names = list(known_std)
    state = refined.camera
    _, _, d_parameters = camera.projection(world @ state.R.T + state.t)
    columns = [camera.parameter_names.index(name) for name in names]
    J_held = np.vstack([d_parameters[:, 0, columns], d_parameters[:, 1, columns]])  # u's then v's, as the residuals
    J = refined.fit.jacobian
    A = -np.linalg.lstsq(J, J_held, rcond=None)[0]
    C_held = np.diag([known_std[name] ** 2 for name in names])
    return (A @ C_held @ A.T)[:p, :p]


def lens_errors(state: CameraState, camera: Camera, world, pixels) -> NDArray[np.float64]:
    """Per-landmark pixel distance through the lens; infinite behind the camera or beyond the lens's fold."""
    points = world @ state.R.T + state.t
    projected = camera.project(points)
    errors = np.linalg.norm(projected - pixels, axis=1)
    with np.errstate(divide='ignore', invalid='ignore'):
        radius = np.hypot(points[:, 0], points[:, 1]) / points[:, 2]
    errors[~(points[:, 2] > 0) | ~(radius <= camera.distortion.max_radius())] = np.inf
    return errors


def estimate_pose_with_lens(world: NDArray[np.float64], pixels: NDArray[np.float64], knowledge: CameraKnowledge, *,
                            motion: str = 'general', planar_height: float = 0.0, ransac: RansacOptions | None = None,
                            rng=None, prior=None, prior_sigma_px: float = 1.0, min_inlier_ratio: float = 0.0,
                            compiled: bool | None = None):
    """:func:`~ici_localizer.pose.estimate_pose` through the knowledge's lens (module docstring)."""
    from ici_localizer.pose import PoseEstimate, _validated, estimate_pose

    world, image = _validated(world, pixels)
    model = motion_model(motion, planar_height)
    arguments = pinhole_arguments(knowledge)
    intrinsics = intrinsics_model(arguments['unknown_intrinsics'], arguments.get('principal_point'),
                                  arguments.get('known_intrinsics'))
    distortion = knowledge.camera.distortion
    free = tuple(distortion.names.index(name) for name in knowledge.free_distortion)
    parameter_prior = ParameterPrior.of(knowledge, intrinsics)
    pinhole_options = dict(motion=motion, planar_height=planar_height, ransac=ransac, rng=rng, prior=prior,
                           prior_sigma_px=prior_sigma_px, min_inlier_ratio=min_inlier_ratio, compiled=compiled)

    # the start: what a pinhole sees, from undistorted pixels when the lens is known
    usable = np.ones(len(world), dtype=bool)
    lens = distortion.with_values(**dict.fromkeys(knowledge.free_distortion, 0.0)) if free else distortion
    k_start = knowledge.camera.intrinsics
    if free or lens.is_identity:
        start = estimate_pose(world, image, **arguments, **pinhole_options)
    else:
        rounds = 1 if arguments['unknown_intrinsics'] == 'none' else UNDISTORT_ROUNDS
        if arguments['unknown_intrinsics'] != 'none':  # K unknown: the raw pixels' pinhole K starts the alternation
            k_start = estimate_pose(world, image, **arguments, **pinhole_options).intrinsics
        for _ in range(rounds):
            undistorted, usable = Camera(k_start, lens).undistort_pixels(image)
            if usable.sum() < 3:
                raise NoSolution(f'only {int(usable.sum())} landmarks lie where the known lens can be undistorted')
            start = estimate_pose(world[usable], undistorted[usable], **arguments, **pinhole_options)
            k_start = start.intrinsics
        start_inliers = np.zeros(len(world), dtype=bool)
        start_inliers[np.flatnonzero(usable)[start.inliers]] = True
        start = _with_inliers(start, start_inliers)

    state = model.state_from_pose(start.R, start.t)
    chosen = start.inliers.copy()
    refined = fit_lens(model, intrinsics, lens, free, state, start.intrinsics, world[chosen], image[chosen],
                       parameter_prior, prior_sigma_px)
    if ransac is not None:  # classify every landmark by the lens, refit until the set holds
        for factor in LOCAL_ROUNDS:
            errors = lens_errors(refined.camera, Camera(refined.intrinsics, refined.distortion), world, image)
            again = errors < factor * ransac.threshold
            if again.sum() < max(model.dof + intrinsics.count + len(free), 3):
                break
            if np.array_equal(again, chosen):
                if factor == 1.0:
                    break
                continue
            chosen = again
            refined = fit_lens(model, intrinsics, refined.distortion, free, refined.camera, refined.intrinsics,
                               world[chosen], image[chosen], parameter_prior, prior_sigma_px)
    if parameter_prior is not None:
        # the prior's rows are weighted by a noise level (ParameterPrior): prior_sigma_px was a guess, so refit
        # once under the noise the pixels show, which the covariance below uses too (MAP at the right balance)
        pixel_rows = 2 * int(chosen.sum())
        redundancy = len(refined.fit.residuals) - refined.fit.jacobian.shape[1]
        if redundancy >= 3:
            sigma_pixels = math.sqrt(float(np.sum(refined.fit.residuals[:pixel_rows] ** 2)) / redundancy)
            prior_sigma_px = max(sigma_pixels, 1e-6 * prior_sigma_px)
            refined = fit_lens(model, intrinsics, refined.distortion, free, refined.camera, refined.intrinsics,
                               world[chosen], image[chosen], parameter_prior, prior_sigma_px)
    camera = Camera(refined.intrinsics, refined.distortion)
    if not np.all(np.isfinite(lens_errors(refined.camera, camera, world[chosen], image[chosen]))):
        raise NoSolution(f'the fitted lens ({refined.distortion.model} {refined.distortion.coefficients}) folds back '
                         f'inside the landmarks\' field of view (valid to radius {refined.distortion.max_radius():.2f})')
    fit = refined.fit
    redundancy = len(fit.residuals) - fit.jacobian.shape[1]
    sigma = math.sqrt(fit.cost / redundancy) if redundancy >= 3 and parameter_prior is None else prior_sigma_px
    G = model.world_pose_jacobian(refined.camera)
    rms = float(np.sqrt(np.mean(lens_errors(refined.camera, camera, world[chosen], image[chosen]) ** 2)))
    k = refined.intrinsics
    pose_covariance = sigma**2 * refined.pose_covariance_unit + held_parameter_covariance(
        refined, camera, knowledge.known_std, world[chosen], model.dof)
    return PoseEstimate(
        R=refined.camera.R, t=refined.camera.t, fx=k.fx, fy=k.fy, u0=k.u0, v0=k.v0,
        covariance=G @ pose_covariance @ G.T, inliers=chosen, rms_px=rms, motion=model.name,
        unknown_intrinsics=intrinsics.name, iterations=fit.iterations, solutions=0, sigma_px=sigma,
        dof=max(redundancy, 0), ransac=start.ransac, converged=fit.converged,
        distortion=refined.distortion, free_distortion=knowledge.free_distortion,
    )


def _with_inliers(estimate, inliers: NDArray[np.bool_]):
    from dataclasses import replace

    return replace(estimate, inliers=inliers)


RADIAL = ('k1', 'k2')  # the terms estimated when the lens is unknown (COLMAP's RADIAL camera)
LENS_TEST_SIGNIFICANCE = 1e-3


@dataclass(frozen=True)
class LensEvidence:
    """How much better a radial lens explains a frame than the pinhole: the likelihood-ratio statistic."""

    statistic: float  # (pinhole cost - lens cost) / sigma^2, chi-square with len(terms) dof if the pinhole holds
    limit: float
    lens: Distortion  # the fitted radial lens

    @property
    def refutes_pinhole(self) -> bool:
        return self.statistic > self.limit


def lens_evidence(world: NDArray[np.float64], pixels: NDArray[np.float64], estimate, knowledge: CameraKnowledge,
                  sigma_px: float, *, motion: str = 'general', planar_height: float = 0.0,
                  terms: tuple[str, ...] = RADIAL, inflation: NDArray[np.float64] | None = None) -> LensEvidence:
    """Whether a pinhole ``estimate`` is refuted by a lens with radial ``terms``, on its inliers.

    The likelihood-ratio statistic of the two models in the raw pixels, to first order: from the
    estimate, one Gauss-Newton step of the pinhole (pose and free intrinsics) and one of the pinhole
    with the lens terms; the extra cost the terms remove, over ``sigma_px`` squared, is chi-square
    with a degree per term under the pinhole. ``sigma_px`` is the tracker's noise, not the fit's own:
    four free intrinsics absorb much of a lens into residuals that look like noise (the issue's
    measurement: 0.5 px residuals, a pose 12-55 d^2 off), but they cannot absorb it here. The step
    from the estimate (not from each model's minimum) makes it a score test, asymptotically the
    likelihood ratio, at the price of one Jacobian instead of two fits. ``inflation``: per inlier, how
    much its landmark's own uncertainty inflates the noise variance (learned landmarks,
    :func:`~ici_localizer.residuals.landmark_whitened_costs`); its residuals are weighed down by it.
    """
    from ici_geometry.least_squares import chi_square_quantile

    model = motion_model(motion, planar_height)
    arguments = pinhole_arguments(knowledge)
    intrinsics = intrinsics_model(arguments['unknown_intrinsics'], arguments.get('principal_point'),
                                  arguments.get('known_intrinsics'))
    inliers = estimate.inliers
    w, p = world[inliers], pixels[inliers]
    limit = chi_square_quantile(1.0 - LENS_TEST_SIGNIFICANCE, len(terms))
    none = Distortion('plumb_bob', ())
    pinhole_columns = model.dof + intrinsics.count
    if 2 * len(w) <= pinhole_columns + len(terms):  # the lens would fit exactly: nothing to test
        return LensEvidence(0.0, limit, none)
    free = tuple(none.names.index(t) for t in terms)
    state = (model.state_from_pose(estimate.R, estimate.t), intrinsics.initial(estimate.intrinsics), np.zeros(len(terms)))
    evaluated = lens_reprojection_residuals(model, intrinsics, none, free, state, w, p)
    if evaluated is None:
        raise NoSolution('the pose puts landmarks behind the camera')
    residuals, jacobian = evaluated
    if inflation is not None:
        weights = np.tile(1.0 / np.sqrt(np.asarray(inflation, dtype=np.float64)), 2)  # the u rows, then the v rows
        residuals, jacobian = residuals * weights, jacobian * weights[:, None]
    reductions, steps = [], []
    for columns in (pinhole_columns, jacobian.shape[1]):
        J = jacobian[:, :columns] / np.maximum(np.linalg.norm(jacobian[:, :columns], axis=0), 1e-300)  # equilibrated
        step, *_ = np.linalg.lstsq(J, -residuals, rcond=None)
        reductions.append(float(np.sum((J @ step) ** 2)))  # what one Gauss-Newton step removes of the cost
        steps.append(step / np.maximum(np.linalg.norm(jacobian[:, :columns], axis=0), 1e-300))
    statistic = (reductions[1] - reductions[0]) / sigma_px**2
    lens = none.with_values(**dict(zip(terms, steps[1][pinhole_columns:])))
    return LensEvidence(float(statistic), limit, lens)
