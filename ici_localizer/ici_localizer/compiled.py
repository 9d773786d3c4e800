"""The switch and the adapter between :func:`ici_localizer.pose.estimate_pose` and the compiled kernels.

The kernels (:mod:`ici_localizer.kernels`, numba) are used when numba imports
and the caller has not turned them off (``compiled=False``, or the
environment variable ``ICI_COMPILED=0``). They cover general motion with
unknown fx, fy, u0, v0, with or without RANSAC and a tracking prior, and
P4Pf, the minimal solver of 'f' in RANSAC (:mod:`ici_localizer.p4pf_kernel`); on
anything else, and whenever a kernel reports a case it does not decide, the
Python path runs and its result (or its error) is the answer.

RANSAC draws its uniforms from the caller's generator in the order the
Python loop does (:func:`ici_geometry.ransac.draw_uniforms`), so both paths
see the same samples and, from one seed, return the same pose to rounding.
"""

from __future__ import annotations

import dataclasses
import os
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from ici_geometry import Intrinsics
from ici_geometry.ransac import RansacOptions, RansacStats, draw_uniforms
from ici_localizer.minimal import CameraSolution
from ici_localizer.p4pf import MAX_SOLUTIONS, solve_p4pf

if TYPE_CHECKING:
    from ici_localizer.pose import PoseEstimate


@cache
def _p4pf_kernel():
    """The compiled P4Pf module, or None without numba."""
    try:
        from ici_localizer import p4pf_kernel
    except ImportError:
        return None
    return p4pf_kernel


def solve_p4pf_fast(world, pixels, principal_point):
    """:func:`ici_localizer.p4pf.solve_p4pf` from its kernel; the Python solver where the kernel gives the sample back.

    The same solutions in the same order to rounding (tests/localizer/test_compiled.py compares them
    scene for scene); only the Python solver raises, so its errors and messages are the answer's.
    """
    kernel = _p4pf_kernel()
    world_array = np.ascontiguousarray(world, dtype=np.float64)
    pixel_array = np.ascontiguousarray(pixels, dtype=np.float64)
    if kernel is None or world_array.shape != (4, 3) or pixel_array.shape != (4, 2):
        return solve_p4pf(world, pixels, principal_point)
    u0, v0 = (float(c) for c in principal_point)
    Rs, ts, focals = np.empty((MAX_SOLUTIONS, 3, 3)), np.empty((MAX_SOLUTIONS, 3)), np.empty(MAX_SOLUTIONS)
    count = kernel.solve_p4pf_kernel(world_array, pixel_array, u0, v0, Rs, ts, focals)
    if count < 0:
        return solve_p4pf(world, pixels, principal_point)
    return [CameraSolution(Rs[i], ts[i], Intrinsics(f, f, u0, v0)) for i, f in enumerate(focals[:count].tolist())]


@cache
def _kernels():
    """The kernel module, or None if numba is not installed or does not import."""
    try:
        from ici_localizer import kernels
    except ImportError:
        return None
    return kernels


def compiled_path_available() -> bool:
    return _kernels() is not None


def compiled_path_enabled(requested: bool | None = None) -> bool:
    """Whether a solve uses the kernels: ``requested`` if given, else the default (ICI_COMPILED, numba present)."""
    if requested is None:
        requested = os.environ.get('ICI_COMPILED', '1') != '0'
    return requested and compiled_path_available()


def warm_up() -> dict[str, float] | None:
    """Compile or load every kernel now (seconds per stage), so that the first frame is not late; None without numba."""
    kernels = _kernels()
    if kernels is None:
        return None
    return {**kernels.warm_up(), 'p4pf_s': _p4pf_kernel().warm_up()}


def _as_arrays(world_points, pixels):
    world = np.ascontiguousarray(world_points, dtype=np.float64)
    image = np.ascontiguousarray(pixels, dtype=np.float64)
    if world.ndim != 2 or world.shape[1] != 3 or image.shape != (len(world), 2):
        return None
    return world, image


def estimate_pose_compiled(world_points, pixels, ransac: RansacOptions | None, rng, prior: PoseEstimate | None,
                           prior_sigma_px: float) -> PoseEstimate | None:
    """The pose for general motion and unknown fx, fy, u0, v0 from the kernels, or None (use the Python path)."""
    kernels = _kernels()
    try:
        arrays = _as_arrays(world_points, pixels)
    except (TypeError, ValueError):  # not numbers: the Python path says what is wrong
        return None
    if arrays is None:
        return None
    world, image = arrays
    if ransac is None:
        status, R, t, covariance, values, solutions, inliers = kernels.solve_general(world, image, float(prior_sigma_px))
        if status != kernels.OK:
            return None
        return _estimate(R, t, covariance, values, solutions, inliers, None)
    return _estimate_ransac(kernels, world, image, ransac, rng, prior, prior_sigma_px)


def _estimate_ransac(kernels, world, image, options: RansacOptions, rng, prior, prior_sigma_px):
    from ici_localizer.pose import PRIOR_MIN_INLIER_RATIO, PRIOR_THRESHOLD_FACTOR

    n, sample_size = len(world), 5
    if n <= sample_size:
        return None
    cap = options.iteration_cap(n, sample_size)
    use_prior = prior is not None and prior.motion == 'general' and prior.unknown_intrinsics == 'fx fy u0 v0'
    if use_prior:
        prior_R = np.ascontiguousarray(prior.R, dtype=np.float64)
        prior_t = np.ascontiguousarray(prior.t, dtype=np.float64)
        prior_k = np.array([prior.fx, prior.fy, prior.u0, prior.v0])
    else:
        prior_R, prior_t, prior_k = np.eye(3), np.zeros(3), np.zeros(4)
    generator = None

    def run(uniforms):
        return kernels.ransac_general(
            world, image, uniforms, cap, options.threshold, options.confidence, options.min_iterations,
            options.min_inlier_ratio, options.local_optimization, use_prior, prior_R, prior_t, prior_k,
            PRIOR_MIN_INLIER_RATIO, PRIOR_THRESHOLD_FACTOR, float(prior_sigma_px))

    # The Python path draws nothing when the prior holds: try it before drawing, to keep the streams equal.
    result = run(np.empty((0, sample_size))) if use_prior else None
    if result is None or result[0] == kernels.NEED_MORE_SAMPLES:
        generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        uniforms = draw_uniforms(generator, cap, sample_size, first=True)
        result = run(uniforms)
        if result[0] == kernels.NEED_MORE_SAMPLES:  # the rest, as the Python loop draws it; the loop reruns
            result = run(np.vstack([uniforms, draw_uniforms(generator, cap, sample_size, first=False)]))
    status, R, t, covariance, values, fitted, counts, score = result
    if status != kernels.OK:
        return None
    samples, inliers, refinements, degenerate, hypotheses = counts.tolist()
    stats = RansacStats(samples, inliers, inliers / n, refinements, degenerate, hypotheses, float(score))
    return _estimate(R, t, covariance, values, 0, fitted, stats)


_ESTIMATE_FIELDS = ('R', 't', 'fx', 'fy', 'u0', 'v0', 'covariance', 'inliers', 'rms_px', 'motion', 'unknown_intrinsics',
                    'iterations', 'solutions', 'sigma_px', 'dof', 'ransac', 'converged', 'distortion', 'free_distortion')


@cache
def _pose_estimate_type():
    from ici_localizer.pose import PoseEstimate  # pose imports this module: resolved at first use

    if {field.name for field in dataclasses.fields(PoseEstimate)} != set(_ESTIMATE_FIELDS):
        raise AssertionError('PoseEstimate gained or lost a field: update compiled._ESTIMATE_FIELDS and _estimate')
    return PoseEstimate


def _estimate(R, t, covariance, values, solutions, inliers, stats) -> PoseEstimate:  # noqa: N803
    """The PoseEstimate of the kernels' output (their _summary: pose._result's numbers).

    Built without the frozen dataclass's __init__, whose object.__setattr__ per field was 3 of the 4 us
    this adapter added to a 16 us solve at n = 10; every field is set (_ESTIMATE_FIELDS, checked once)."""
    fx, fy, u0, v0, rms, sigma, dof, iterations, converged = values.tolist()
    estimate = object.__new__(_pose_estimate_type())
    estimate.__dict__.update(zip(_ESTIMATE_FIELDS, (
        R, t, fx, fy, u0, v0, covariance, inliers, rms, 'general', 'fx fy u0 v0', int(iterations), int(solutions),
        sigma, int(dof), stats, converged > 0.0, None, ())))
    return estimate
