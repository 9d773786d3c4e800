"""Camera pose from known landmarks when the intrinsics are unknown and vary (Sec. 4).

:func:`estimate_pose` is the public entry point. With the paper's unknowns
(fx, fy, u0, v0) it fits the pose to the inner camera invariants (Eqs. 16,
38-39) by Levenberg-Marquardt, weighted by their covariance, then recovers
the intrinsics linearly; with fewer unknowns (square pixels, a known
principal point) it fits pose and intrinsics jointly to the reprojection
error. Starts come from the closed-form 5-point solver, the DLT or the
paper's closed forms for constrained motion, optionally inside RANSAC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry import Camera, CameraKnowledge, Distortion, Intrinsics, project
from ici_geometry.errors import Degenerate, InvalidInput, NoSolution
from ici_geometry.least_squares import Fit, levenberg_marquardt, parameter_covariance
from ici_geometry.ransac import RansacOptions, RansacStats
from ici_geometry.ransac import ransac as run_ransac
from ici_localizer.compiled import compiled_path_enabled, estimate_pose_compiled, solve_p4pf_fast
from ici_localizer.dlt import dlt_pose
from ici_localizer.intrinsics import IntrinsicsModel, intrinsics_model
from ici_localizer.invariants import InvariantSystem
from ici_localizer.minimal import CameraSolution, solve_p5_zero_skew
from ici_localizer.motion import MOTION_DOF, CameraState, MotionModel, motion_model
from ici_localizer.p4pf import solve_p4pf
from ici_localizer.planar import planar_pose
from ici_localizer.residuals import invariant_residuals, reprojection_residuals

PLANARITY_TOLERANCE = 1e-6  # smallest / largest singular value of the centred landmarks
MAX_PIXEL = 1e6  # |u|, |v| beyond this are corrupt, not a huge image: they would read as degenerate geometry


@dataclass(frozen=True)
class PoseEstimate:
    """A camera pose with the intrinsics it implies and how far to trust it.

    ``R``, ``t``: world to camera, x_cam = R @ X + t. ``covariance``: 6x6 over
    the camera pose in the world frame (x, y, z, rotation about X, Y, Z), the
    REP 103 / PoseWithCovariance order; zero rows and columns for degrees of
    freedom a constrained motion fixes. ``inliers``: landmarks used.
    ``rms_px``: reprojection RMS of the inliers with the fitted intrinsics.
    ``solutions``: how many exact solutions the minimal problem had (n = 5
    without RANSAC; more than one means the answer is ambiguous), else 0.
    """

    R: NDArray[np.float64]
    t: NDArray[np.float64]
    fx: float
    fy: float
    u0: float
    v0: float
    covariance: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    rms_px: float
    motion: str
    unknown_intrinsics: str
    iterations: int
    solutions: int = 0
    sigma_px: float = field(default=float('nan'))  # pixel noise the covariance assumes (estimated if dof >= 3)
    dof: int = 0  # redundancy of the fit: its cost / sigma_px^2 is chi-square with dof degrees if the model holds
    ransac: RansacStats | None = None  # how the RANSAC search went (None without RANSAC; iterations 0: the prior held)
    converged: bool = True  # False: the fit was stopped by its iteration cap, not at a minimum (covariance meaningless)
    distortion: Distortion | None = None  # the lens the pose was fitted through (None: an ideal pinhole)
    free_distortion: tuple[str, ...] = ()  # its coefficients this fit estimated

    @property
    def camera_center(self) -> NDArray[np.float64]:
        return -self.R.T @ self.t

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.fx, self.fy, self.u0, self.v0)

    @property
    def camera(self) -> Camera:
        """The camera of this frame: its intrinsics and the lens (a pinhole if none)."""
        return Camera(self.intrinsics, self.distortion or Distortion.none())


def required_landmarks(motion: str, unknown_intrinsics: str) -> int:
    """Smallest n whose constraints cover the unknowns.

    One view gives 2n measurements; the unknown intrinsics use k of them
    (2(n - 2) invariants remain for k = 4, Sec. 3.2), the rest must cover
    the motion's degrees of freedom.
    """
    k = {'fx fy u0 v0': 4, 'f u0 v0': 3, 'f': 1, 'none': 0}[unknown_intrinsics]
    return math.ceil((MOTION_DOF[motion] + k) / 2)


def _validated(world_points: ArrayLike, pixels: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    world = np.asarray(world_points, dtype=float)
    image = np.asarray(pixels, dtype=float)
    if world.ndim != 2 or world.shape[1] != 3:
        raise InvalidInput(f'world_points must be (n, 3), got shape {world.shape}')
    if image.shape != (len(world), 2):
        raise InvalidInput(f'pixels must be ({len(world)}, 2) to match world_points, got shape {image.shape}')
    if not (np.all(np.isfinite(world)) and np.all(np.isfinite(image))):
        bad = np.flatnonzero(~(np.isfinite(world).all(axis=1) & np.isfinite(image).all(axis=1)))
        raise InvalidInput(f'non-finite coordinates at landmarks {bad.tolist()}')
    if np.any(np.abs(image) > MAX_PIXEL):
        bad = np.flatnonzero(np.any(np.abs(image) > MAX_PIXEL, axis=1))
        raise InvalidInput(f'pixel coordinates beyond {MAX_PIXEL:g} px (no image is that large) at landmarks {bad[:10].tolist()}')
    for name, points in (('world points', world), ('pixels', image)):
        order = np.lexsort(points.T)
        repeated = np.flatnonzero(np.all(points[order[1:]] == points[order[:-1]], axis=1))
        if repeated.size:
            indices = sorted({int(order[i]) for i in repeated} | {int(order[i + 1]) for i in repeated})
            raise InvalidInput(f'duplicate landmarks: identical {name} at indices {indices}')
    return world, image


def _check_geometry(world: NDArray[np.float64], model: MotionModel, unknown: str) -> bool:
    """Refuse configurations one view cannot solve; True if the landmarks are coplanar (and solvable)."""
    centred = world - world.mean(axis=0)
    singular = np.sqrt(np.maximum(np.linalg.eigvalsh(centred.T @ centred)[::-1], 0.0))
    if singular[1] < PLANARITY_TOLERANCE * singular[0]:
        raise Degenerate('degenerate geometry: the landmarks are collinear')
    planar = bool(singular[2] < PLANARITY_TOLERANCE * singular[0])
    if planar and model.name == 'general' and unknown in ('fx fy u0 v0', 'f u0 v0'):
        count = 4 if unknown == 'fx fy u0 v0' else 3
        raise Degenerate(
            f'degenerate geometry: the landmarks are coplanar; one view of a plane (a homography, 8 constraints) '
            f'cannot fix the pose and {count} intrinsics ({6 + count} unknowns): use unknown_intrinsics \'f\' or \'none\'',
        )
    return planar


def _fit_invariants(model: MotionModel, start: CameraState, world, pixels, literal: bool = False) -> Fit:
    """LM on the invariants; ``literal`` uses the paper's fixed base pair, unweighted (for comparison)."""
    system = InvariantSystem.from_pixels(pixels, literal)
    return levenberg_marquardt(lambda s: invariant_residuals(model, s, world, system), model.retract, start)


def _fit_reprojection(model: MotionModel, intrinsics: IntrinsicsModel, start: CameraState, k0, world, pixels) -> Fit:
    def retract(state, delta):
        camera, k = state
        return model.retract(camera, delta[: model.dof]), k + delta[model.dof:]

    return levenberg_marquardt(
        lambda s: reprojection_residuals(model, intrinsics, s, world, pixels), retract, (start, np.asarray(k0, float)),
    )


@dataclass(frozen=True)
class _Refined:
    camera: CameraState
    k: NDArray[np.float64]
    fit: Fit
    pose_covariance_unit: NDArray[np.float64]  # (p, p) covariance of theta for sigma = 1


def _refine(model, intrinsics, start: CameraState, k0, world, pixels) -> _Refined:
    if intrinsics.name == 'fx fy u0 v0':
        fit = _fit_invariants(model, start, world, pixels)
        camera = fit.state
        c, _ = model.normalized_coordinates(camera, world)
        k = intrinsics.fit(c[: len(world)], c[len(world):], pixels)
        return _Refined(camera, k, fit, parameter_covariance(fit, 1.0))
    if k0 is None:
        coordinates = model.normalized_coordinates(start, world)
        if coordinates is None:
            raise NoSolution('the initial pose puts landmarks behind the camera')
        k0 = intrinsics.fit(coordinates[0][: len(world)], coordinates[0][len(world):], pixels)
    fit = _fit_reprojection(model, intrinsics, start, k0, world, pixels)
    camera, k = fit.state
    return _Refined(camera, k, fit, parameter_covariance(fit, 1.0)[: model.dof, : model.dof])


def reprojection_errors(R, t, intrinsics: Intrinsics, world, pixels) -> NDArray[np.float64]:  # noqa: N803
    """Per-landmark pixel distance; infinite behind the camera."""
    projected, depth = project(intrinsics.K, R, t, world)
    errors = np.linalg.norm(projected - pixels, axis=1)
    errors[~(depth > 0)] = np.inf
    return errors


def _initial_cameras(model: MotionModel, intrinsics: IntrinsicsModel, world, pixels,
                     planar: bool) -> tuple[list[CameraSolution | CameraState], int]:
    """Starting poses (with intrinsics where known) and the number of exact minimal solutions."""
    from ici_localizer.special_cases import closed_form_start

    special = closed_form_start(model, world, pixels)
    if special is not None:
        return [special], 0
    n = len(world)
    if model.name != 'general' and (planar or n < 6):
        return heading_search_starts(model, world), 0
    if intrinsics.name == 'none':
        solutions = calibrated_poses(world, pixels, intrinsics.intrinsics(np.zeros(0)))
        if not solutions:
            raise NoSolution('no pose puts the landmarks in front of the calibrated camera')
        return solutions, len(solutions) if n == 3 else 0
    if planar:  # 'f' (the others are refused by _check_geometry)
        return [planar_pose(world, pixels, principal_point=intrinsics.principal_point)], 0
    if n == 4 and intrinsics.name == 'f':
        solutions = solve_p4pf(world, pixels, principal_point=intrinsics.principal_point)
        if not solutions:
            raise NoSolution('the 4-point focal-length problem has no physically valid solution')
        return solutions, 0  # over-determined by one: the fit, not a count of exact roots, decides
    if n == 5:
        solutions = solve_p5_zero_skew(world, pixels)
        if not solutions:
            raise NoSolution('the 5-point problem has no physically valid solution (points behind the camera)')
        return solutions, len(solutions)
    if n >= 6:
        K, R, t = dlt_pose(world, pixels)
        return [CameraSolution(R, t, Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2]))], 0
    raise InvalidInput(f'general motion needs at least 5 landmarks, got {n}')


def calibrated_poses(world, pixels, intrinsics: Intrinsics) -> list[CameraSolution]:
    """Poses of a calibrated camera: every P3P solution for 3 landmarks, OpenCV's SQPnP for more.

    SQPnP (Terzakis and Lourakis 2020) is globally optimal for the algebraic cost, planar or not;
    the reprojection fit that follows makes it maximum likelihood.
    """
    import cv2

    K = intrinsics.K
    try:
        if len(world) == 3:
            count, rvecs, tvecs = cv2.solveP3P(world, pixels, K, None, flags=cv2.SOLVEPNP_P3P)
            candidates = [(cv2.Rodrigues(r)[0], np.asarray(t, float).ravel()) for r, t in zip(rvecs[:count], tvecs[:count])]
        else:
            ok, rvec, tvec = cv2.solvePnP(world, pixels, K, None, flags=cv2.SOLVEPNP_SQPNP)
            candidates = [(cv2.Rodrigues(rvec)[0], tvec.ravel())] if ok else []
    except cv2.error as exc:  # a degenerate sample (e.g. collinear points)
        raise Degenerate(f'OpenCV could not solve the calibrated pose: {str(exc).strip().splitlines()[-1]}') from exc
    return [CameraSolution(R, t, intrinsics) for R, t in candidates if np.all(world @ R[2] + t[2] > 0)]


def heading_search_starts(model: MotionModel, world, headings: int = 16) -> list[CameraState]:
    """Starts for constrained motions with too few landmarks for a closed form or the DLT.

    These models have one angle; try ``headings`` of them, each with the
    camera backed off from the landmarks' centroid along its line of sight at
    two distances, and let the fit decide. Slower (tens of fits) but needs
    nothing beyond the counting condition.
    """
    centroid = world.mean(axis=0)
    spread = float(np.linalg.norm(world - centroid, axis=1).max())
    starts = []
    for angle in np.linspace(-np.pi, np.pi, headings, endpoint=False):
        for distance in (2.0 * spread, 6.0 * spread):
            state = model.state_at_heading(float(angle), centroid, distance)
            if np.all(world @ state.R[2] + state.t[2] > 0):
                starts.append(state)
    if not starts:
        raise NoSolution(f'no heading puts the landmarks in front of a {model.name!r} camera')
    return starts


def _solve(model, intrinsics, world, pixels, planar: bool = False) -> tuple[_Refined, int]:
    starts, solutions = _initial_cameras(model, intrinsics, world, pixels, planar)
    best = None
    for start in starts:
        if isinstance(start, CameraState):  # a search start: the intrinsics follow from the pose
            state, k0 = start, None
        elif intrinsics.name == 'fx fy u0 v0':  # the invariant fit does not use them: the intrinsics follow from the pose
            state, k0 = model.state_from_pose(start.R, start.t), None
        else:
            state, k0 = model.state_from_pose(start.R, start.t), intrinsics.initial(start.intrinsics)
        try:
            refined = _refine(model, intrinsics, state, k0, world, pixels)
        except (Degenerate, NoSolution):  # this start leads nowhere valid; others may
            continue
        if best is None or refined.fit.cost < best.fit.cost - 1e-12 * max(best.fit.cost, 1.0) or (
            abs(refined.fit.cost - best.fit.cost) <= 1e-12 * max(best.fit.cost, 1.0) and _aspect_gap(refined, intrinsics) < _aspect_gap(best, intrinsics)
        ):
            best = refined
    if best is None:
        raise NoSolution('no start converged to a pose with every landmark in front of the camera')
    return best, solutions


def _aspect_gap(refined: _Refined, intrinsics: IntrinsicsModel) -> float:
    """Tie-break between exact minimal solutions: prefer square-ish pixels."""
    k = intrinsics.intrinsics(refined.k)
    return abs(math.log(abs(k.fy / k.fx))) if k.fx and k.fy else math.inf  # 0 for 'none' and 'f': no tie-break


@dataclass(frozen=True)
class _Hypothesis:
    camera: CameraState
    k: NDArray[np.float64]
    refined: _Refined | None = None  # set when the hypothesis is a fit to an inlier set


class PoseRansacEstimator:
    """The pose problem as a RANSAC estimator (:mod:`ici_geometry.ransac`), with each option's minimal solver.

    * four unknown intrinsics and 'f u0 v0': the 5-point zero-skew solver (minimal for both);
    * 'f' off a plane: the 4-point P4Pf solver (:mod:`ici_localizer.p4pf`), minimal;
    * 'f' on a plane: the 4-point homography solver (:mod:`ici_localizer.planar`), minimal;
    * 'none': P3P (3 points), minimal.

    Hypotheses are put into the caller's model before they are scored: the motion model's
    nearest state (``state_from_pose``) and, for the reduced intrinsics options, the intrinsics
    of that model fitted linearly to the sample (Sec. 4.1), so a hypothesis is classified as the
    model it will be refined in. The constrained motions draw the general solvers' samples (their
    closed forms need landmarks at special places).
    """

    def __init__(self, model: MotionModel, intrinsics: IntrinsicsModel, world, pixels, planar: bool = False,
                 compiled: bool = False) -> None:
        self.model, self.intrinsics, self.world, self.pixels = model, intrinsics, world, pixels
        self.data = len(world)
        self._p4pf = solve_p4pf_fast if compiled else solve_p4pf  # the same solutions (compiled.solve_p4pf_fast)
        if intrinsics.name == 'none':
            self.sample_size, self._solver = 3, self._calibrated
        elif planar and intrinsics.name == 'f':
            self.sample_size, self._solver = 4, self._planar_focal
        elif intrinsics.name == 'f':
            self.sample_size, self._solver = 4, self._focal
        else:
            self.sample_size, self._solver = 5, solve_p5_zero_skew

    def _calibrated(self, world, pixels) -> list[CameraSolution]:
        return calibrated_poses(world, pixels, self.intrinsics.intrinsics(np.zeros(0)))

    def _planar_focal(self, world, pixels) -> list[CameraSolution]:
        try:
            return [planar_pose(world, pixels, principal_point=self.intrinsics.principal_point)]
        except NoSolution:  # no real focal length or points behind: no hypothesis from this sample
            return []

    def _focal(self, world, pixels) -> list[CameraSolution]:
        try:
            return self._p4pf(world, pixels, self.intrinsics.principal_point)
        except Degenerate:  # a nearly coplanar sample, or a landmark at the principal point
            return []

    def generate(self, sample) -> list[_Hypothesis]:
        hypotheses = []
        for solution in self._solver(self.world[sample], self.pixels[sample]):
            camera = self.model.state_from_pose(solution.R, solution.t)
            if self.intrinsics.name == 'fx fy u0 v0' and self.model.name == 'general':
                k = np.array([solution.intrinsics.fx, solution.intrinsics.fy, solution.intrinsics.u0, solution.intrinsics.v0])
            else:
                coordinates = self.model.normalized_coordinates(camera, self.world[sample])
                if coordinates is None:
                    continue
                n = len(sample)
                k = self.intrinsics.fit(coordinates[0][:n], coordinates[0][n:], self.pixels[sample])
            hypotheses.append(_Hypothesis(camera, k))
        return hypotheses

    def errors(self, hypothesis: _Hypothesis) -> NDArray[np.float64]:
        camera = hypothesis.camera
        return reprojection_errors(camera.R, camera.t, self.intrinsics.intrinsics(hypothesis.k), self.world, self.pixels)

    def refine(self, hypothesis: _Hypothesis, inliers) -> _Hypothesis | None:
        try:
            refined = _refine(self.model, self.intrinsics, hypothesis.camera, hypothesis.k,
                              self.world[inliers], self.pixels[inliers])
        except (Degenerate, NoSolution):  # the hypothesis stays as it was
            return None
        return _Hypothesis(refined.camera, refined.k, refined)


def _prior_hypothesis(estimator: PoseRansacEstimator, prior: PoseEstimate, options: RansacOptions):
    """(fit, the landmarks it was fitted on, its inliers) from the previous pose (tracking), or None.

    The previous pose classifies with ``PRIOR_THRESHOLD_FACTOR`` times the threshold (the camera has
    moved since; the first factor of the threshold schedule that follows), is refined on that set,
    and holds if the refined pose explains ``PRIOR_MIN_INLIER_RATIO`` (and ``min_inlier_ratio``) of
    the landmarks within the threshold itself.
    """
    model, intrinsics = estimator.model, estimator.intrinsics
    if prior.motion != model.name or prior.unknown_intrinsics != intrinsics.name:
        return None
    needed = max(options.min_inlier_ratio, PRIOR_MIN_INLIER_RATIO)
    k = intrinsics.initial(prior.intrinsics)
    hypothesis = _Hypothesis(model.state_from_pose(prior.R, prior.t), k)
    near = estimator.errors(hypothesis) < PRIOR_THRESHOLD_FACTOR * options.threshold
    if near.sum() <= estimator.sample_size or near.mean() < needed:
        return None
    refined = estimator.refine(hypothesis, near)
    if refined is None:
        return None
    inliers = estimator.errors(refined) < options.threshold
    if inliers.sum() <= estimator.sample_size or inliers.mean() < needed:
        return None
    return refined.refined, near, inliers


PRIOR_MIN_INLIER_RATIO = 0.5  # a prior explaining fewer landmarks than this does not hold: sample instead
PRIOR_THRESHOLD_FACTOR = 3.0


def estimate_pose(
    world_points: ArrayLike,
    pixels: ArrayLike,
    *,
    motion: str = 'general',
    unknown_intrinsics: str = 'fx fy u0 v0',
    principal_point: tuple[float, float] | None = None,
    known_intrinsics: Intrinsics | None = None,
    ransac: RansacOptions | None = None,
    ransac_threshold_px: float | None = None,
    rng: np.random.Generator | int | None = None,
    planar_height: float = 0.0,
    prior_sigma_px: float = 1.0,
    min_inlier_ratio: float = 0.0,
    prior: PoseEstimate | None = None,
    compiled: bool | None = None,
    camera: CameraKnowledge | None = None,
) -> PoseEstimate:
    """Pose of a camera with unknown, per-frame intrinsics from n known landmarks.

    Args:
        world_points: (n, 3) landmark positions in the world (map) frame.
        pixels: (n, 2) their image positions (origin at the centre of the top-left pixel).
        motion: ``general`` (6 DOF, n >= 5), ``rotation_z`` (Sec. 4.2), ``rotation_y``
            (Sec. 4.3), or ``planar`` (rotation about Y, centre at Y = ``planar_height``).
        unknown_intrinsics: ``fx fy u0 v0`` (the paper's case), ``f u0 v0`` (square
            pixels), ``f`` (square pixels, ``principal_point`` given) or ``none`` (a
            calibrated camera, ``known_intrinsics`` given: a plain landmark localizer).
            Coplanar landmarks (a wall, a board) are solved with ``f`` and ``none``, from
            their homography; with more unknown intrinsics one view of a plane cannot
            fix them, which is refused.
        ransac: if given, reject landmarks whose reprojection error exceeds its threshold
            (pixels) by RANSAC (:mod:`ici_geometry.ransac`); the statistics are in the
            result's ``ransac``.
        ransac_threshold_px, min_inlier_ratio: shortcuts for
            ``ransac=RansacOptions(threshold=..., min_inlier_ratio=...)``. RANSAC stops
            looking once a consensus of ``min_inlier_ratio`` would have been found; the
            caller refuses a smaller one.
        rng: seed or generator for RANSAC.
        prior: a recent pose of this camera (tracking). With RANSAC, if it explains at least
            half of the landmarks (and ``min_inlier_ratio``), it is refined on them and no
            sample is drawn; otherwise RANSAC samples as usual.
        prior_sigma_px: pixel noise assumed for the covariance when there are too few
            redundant measurements to estimate it (fewer than 3).
        compiled: use the compiled kernels (:mod:`ici_localizer.kernels`) for general motion with
            unknown fx, fy, u0, v0, and the compiled P4Pf (:mod:`ici_localizer.p4pf_kernel`) in RANSAC
            for 'f': True, False, or None for the default (on when numba imports, unless the
            environment sets ICI_COMPILED=0). The result is the same to rounding.
        camera: what is known of the camera, as one value (:class:`~ici_geometry.camera.CameraKnowledge`:
            the intrinsics and the lens, and which of them to estimate); it replaces
            ``unknown_intrinsics``, ``principal_point`` and ``known_intrinsics``, which are its shortcuts
            for a pinhole. With a lens (known distortion, or coefficients to estimate) the pose is
            fitted through it (:mod:`ici_localizer.lens`), and the result carries its ``distortion``.
            A ``prior`` in it (e.g. a calibration's intrinsics with their covariance) makes that fit
            a MAP fit, its rows weighted with ``prior_sigma_px`` as the pixels' noise.

    Raises:
        InvalidInput, Degenerate, NoSolution (all ValueError): malformed input (shapes, NaN,
            duplicates), too few landmarks for the unknowns, degenerate geometry, or no
            valid solution.
    """
    if ransac is None and ransac_threshold_px is not None:
        ransac = RansacOptions(threshold=float(ransac_threshold_px), min_inlier_ratio=min_inlier_ratio)
    if ransac is not None and not isinstance(ransac, RansacOptions):
        raise InvalidInput(f'ransac must be a RansacOptions (or None), got {type(ransac).__name__}')
    if camera is not None:
        from ici_localizer.lens import estimate_pose_with_lens, pinhole_arguments

        if not isinstance(camera, CameraKnowledge):
            raise InvalidInput(f'camera must be a CameraKnowledge, got {type(camera).__name__}')
        if (unknown_intrinsics, principal_point, known_intrinsics) != ('fx fy u0 v0', None, None):
            raise InvalidInput('camera replaces unknown_intrinsics, principal_point and known_intrinsics: give one or the other')
        if camera.free_distortion or not camera.camera.distortion.is_identity or camera.known_std or camera.prior is not None:
            return estimate_pose_with_lens(world_points, pixels, camera, motion=motion, planar_height=planar_height,
                                           ransac=ransac, rng=rng, prior=prior, prior_sigma_px=prior_sigma_px,
                                           min_inlier_ratio=min_inlier_ratio, compiled=compiled)
        arguments = pinhole_arguments(camera)
        unknown_intrinsics = arguments['unknown_intrinsics']
        principal_point, known_intrinsics = arguments.get('principal_point'), arguments.get('known_intrinsics')
    if (motion == 'general' and unknown_intrinsics == 'fx fy u0 v0' and principal_point is None and known_intrinsics is None
            and compiled_path_enabled(compiled)):
        estimate = estimate_pose_compiled(world_points, pixels, ransac, rng, prior, prior_sigma_px)
        if estimate is not None:
            return estimate
    world, image = _validated(world_points, pixels)
    model = motion_model(motion, planar_height)
    intrinsics = intrinsics_model(unknown_intrinsics, principal_point, known_intrinsics)
    n, needed = len(world), required_landmarks(motion, unknown_intrinsics)
    if n < needed:
        raise InvalidInput(
            f'motion {motion!r} with unknown intrinsics {unknown_intrinsics!r} has {model.dof} + {intrinsics.count} '
            f'unknowns; {n} landmarks give {2 * n} measurements, at least {needed} landmarks are needed',
        )
    planar = _check_geometry(world, model, unknown_intrinsics)
    if ransac is None:
        refined, solutions = _solve(model, intrinsics, world, image, planar)
        return _result(model, intrinsics, refined, world, image, np.ones(n, dtype=bool), solutions, prior_sigma_px)

    estimator = PoseRansacEstimator(model, intrinsics, world, image, planar, compiled=compiled_path_enabled(compiled))
    if n <= estimator.sample_size:
        raise InvalidInput(f'RANSAC needs more landmarks than the {estimator.sample_size} of a minimal sample, got {n}')
    tracked = _prior_hypothesis(estimator, prior, ransac) if prior is not None else None
    if tracked is not None:
        (refined, fitted, held), solutions = tracked, 0
        stats = RansacStats(0, int(held.sum()), float(held.mean()), 1, 0, 1, float('nan'))
    else:
        generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        found = run_ransac(estimator, ransac, generator)
        stats = found.stats
        if found.model.refined is None or found.refined_on is None:
            refined, solutions = _solve(model, intrinsics, world[found.inliers], image[found.inliers], planar)
            fitted = found.inliers
        else:
            refined, solutions, fitted = found.model.refined, 0, found.refined_on
    # Local optimisation (LO-RANSAC): a 5-point hypothesis is noisy and can lock onto a wrong fit of
    # a subset, so re-classify with each refined camera, the threshold shrinking from 3x to 1x.
    # A refit is needed only when the set changes: on clean data one fit does (100 Hz with RANSAC).
    for factor in (3.0, 2.0, 1.0, 1.0, 1.0):
        k = intrinsics.intrinsics(refined.k)
        errors = reprojection_errors(refined.camera.R, refined.camera.t, k, world, image)
        new_inliers = errors < factor * ransac.threshold
        if new_inliers.sum() < needed:
            break
        if np.array_equal(new_inliers, fitted):
            if factor == 1.0:
                break  # the final threshold keeps the set the last fit was made from
            continue
        fitted = new_inliers
        refined = _refine(model, intrinsics, refined.camera, refined.k, world[fitted], image[fitted])
    # the landmarks the returned fit was made from
    return _result(model, intrinsics, refined, world, image, fitted, solutions, prior_sigma_px, stats)


def _result(model, intrinsics, refined: _Refined, world, pixels, inliers, solutions, prior_sigma_px,
            stats: RansacStats | None = None) -> PoseEstimate:
    camera, k = refined.camera, intrinsics.intrinsics(refined.k)
    errors = reprojection_errors(camera.R, camera.t, k, world[inliers], pixels[inliers])
    rms = float(np.sqrt(np.mean(errors**2)))
    redundancy = len(refined.fit.residuals) - refined.fit.jacobian.shape[1]
    sigma = math.sqrt(refined.fit.cost / redundancy) if redundancy >= 3 else prior_sigma_px
    G = model.world_pose_jacobian(camera)
    covariance = sigma**2 * G @ refined.pose_covariance_unit @ G.T
    return PoseEstimate(
        R=camera.R, t=camera.t, fx=k.fx, fy=k.fy, u0=k.u0, v0=k.v0,
        covariance=covariance, inliers=inliers, rms_px=rms, motion=model.name,
        unknown_intrinsics=intrinsics.name, iterations=refined.fit.iterations,
        solutions=solutions, sigma_px=sigma, dof=max(redundancy, 0), ransac=stats, converged=refined.fit.converged,
    )
