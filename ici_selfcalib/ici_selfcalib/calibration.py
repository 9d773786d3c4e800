"""Intrinsics from fundamental matrices: the simplified Kruppa fit (Eq. 33), or classical ZF.

``self_calibrate`` starts from the closed form of Sec. 6.1 and runs
Levenberg-Marquardt over (alpha_u, alpha_v, u0, v0) or, with ``skew=True``,
also the angle theta between the image axes. Residuals are the pi_ij of
every pair, unweighted or divided by their standard deviations (Eqs. 31-32).
Those depend on K, so they are re-evaluated at the current K between LM
runs (iteratively reweighted least squares), together with the weights of a
Cauchy loss over pairs that keeps a few wrong fundamental matrices from
dragging the fit; the passes stop when both settle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry.camera import implausibility
from ici_geometry.distortion import Distortion
from ici_geometry.errors import Degenerate, InvalidInput, NoSolution
from ici_geometry.least_squares import CAUCHY_SCALE, levenberg_marquardt, robust_sigma
from ici_selfcalib.kruppa import (
    ImageFrame,
    RatioConstraints,
    SimplifiedKruppa,
    closed_form_focals,
    intrinsic_matrix,
    intrinsic_matrix_jacobian,
)
from ici_selfcalib.zf import classical_kruppa


@dataclass(frozen=True)
class Calibration:
    """Intrinsics as the stage that produced them (``method``) estimated them; every field is that stage's.

    ``fx`` = K[0, 0], ``fy`` = K[1, 1], ``skew_angle`` the angle theta between
    the image axes of K (pi/2: zero skew; K[0, 1] = -fx cot theta, Sec. 2).
    """

    fx: float
    fy: float
    u0: float
    v0: float
    skew_angle: float  # theta in radians (pi/2 for zero skew), the angle K has
    K: NDArray[np.float64]  # 3x3 intrinsic matrix in pixels (the paper's A)
    std: dict[str, float]  # standard deviations, pixels (and radians for skew_angle, when it was estimated)
    residual: float  # RMS at the optimum: Kruppa, of the (weighted) pi residuals; bundle adjustment, px per coordinate
    pair_weights: NDArray[np.float64]  # Kruppa: final robust weight of each pair (1: fully trusted); else empty
    method: str  # 'svd', 'zf', or 'svd+bundle adjustment'
    iterations: int  # Levenberg-Marquardt iterations of this stage
    initial: Calibration | None = None  # a refinement: the Kruppa calibration it started from
    distortion: Distortion | None = None  # the lens's radial terms when the bundle adjustment kept them (plumb_bob)
    lens_statistic: float = float('nan')  # the likelihood ratio that decided it (bundle.lens_evidence), if tested
    covariance: NDArray[np.float64] | None = None  # joint covariance of ``covariance_names`` (a bundle adjustment's)
    covariance_names: tuple[str, ...] = ()  # e.g. ('fx', 'fy', 'u0', 'v0', 'k1', 'k2'); 'skew' is K[0, 1]
    # the views' jackknife covariance (bundle.view_jackknife_covariance) that ``covariance`` is at least, if any
    between_view_covariance: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)
    # a bundle adjustment's: the bundle.Reconstruction it ended at (cameras by frame index, points by track id),
    # from which the next, larger window can start (ici_selfcalib.incremental)
    reconstruction: Any = field(default=None, repr=False, compare=False)

    @property
    def dropped_pairs(self) -> list[int]:
        """Pairs the robust Kruppa loss all but ignored (weight below 0.1), of this stage or the one refined."""
        weights = self.pair_weights if self.initial is None else self.initial.pair_weights
        return [int(i) for i in np.flatnonzero(weights < 0.1)]


def _parameters_to_pixels(params: NDArray[np.float64], frame: ImageFrame) -> NDArray[np.float64]:
    return frame.to_pixels(intrinsic_matrix(params))


def self_calibrate(
    fundamentals: Sequence[ArrayLike],
    image_size: tuple[int, int],
    *,
    covariances: Sequence[ArrayLike] | None = None,
    skew: bool = False,
    method: str = 'svd',
    robust: bool = True,
    max_iterations: int = 100,
) -> Calibration:
    """Constant intrinsics of one camera from N >= 2 (4 unknowns) or 3 (5 unknowns) fundamental matrices.

    ``fundamentals`` satisfy x2^T F x1 = 0 in pixels; ``covariances`` (9x9, row-major
    vec(F)) switch on the weighting of Eqs. 31-32 (SVD method only). Raises
    ValueError for invalid input, unconstrained parameters, or a fit whose
    intrinsics no camera has (see :func:`implausibility`).
    """
    if method not in {'svd', 'zf'}:
        raise InvalidInput(f"method must be 'svd' or 'zf', got {method!r}")
    Fs = [np.asarray(F, float) for F in fundamentals]
    if any(F.shape != (3, 3) or not np.all(np.isfinite(F)) for F in Fs):
        raise InvalidInput('every fundamental matrix must be a finite 3x3 matrix')
    unknowns = 5 if skew else 4
    if 2 * len(Fs) < unknowns:
        raise InvalidInput(f'{unknowns} unknowns need at least {math.ceil(unknowns / 2)} fundamental matrices, got {len(Fs)}')
    if covariances is not None and len(covariances) != len(Fs):
        raise InvalidInput('one covariance per fundamental matrix')
    if covariances is not None and method == 'zf':
        raise InvalidInput('weighting is implemented for the SVD method only')
    frame = ImageFrame.for_image(image_size)
    normalised = [frame.fundamental(F, None if covariances is None else np.asarray(covariances[k], float))
                  for k, F in enumerate(Fs)]
    Fns = [Fn for Fn, _ in normalised]
    if method == 'svd':
        pairs = SimplifiedKruppa.from_fundamentals(Fns, None if covariances is None else [c for _, c in normalised])
    else:
        pairs = classical_kruppa(Fns)

    defined = pairs.defined()
    if defined.sum() < unknowns:
        undefined_pairs = np.flatnonzero(~defined.all(axis=1)).tolist()
        raise Degenerate(
            f'the fundamental matrices do not constrain every intrinsic parameter: {int((~defined).sum())} of '
            f'{defined.size} constraints are 0 / 0 for every K (pairs {undefined_pairs}), {int(defined.sum())} remain '
            f'for {unknowns} unknowns; e.g. ZF with translations along an image axis (Table 2)',
        )
    start_pairs = pairs if method == 'svd' else SimplifiedKruppa.from_fundamentals(Fns)  # rank < 2: Degenerate
    try:
        starts = [closed_form_focals(start_pairs)]
    except NoSolution:
        # e.g. translations along an image axis make every pair's conics dependent (Table 2):
        # start from a few fields of view instead, principal point at the centre
        starts = [(f, f) for f in (0.6, 1.0, 1.6)]
    weights = np.ones(len(pairs))
    weighted = covariances is not None
    scales = _residual_scales(pairs, None, weighted, defined)
    params = _best_start(pairs, starts, skew, weights, scales, max_iterations)
    total_iterations = 0
    for _ in range(10):
        if weighted:
            scales = _residual_scales(pairs, params, weighted, defined)
        previous = params
        params, residuals, jacobian, iterations = _levenberg_marquardt(pairs, params, weights, scales, max_iterations)
        total_iterations += iterations
        new_weights = weights
        if robust:
            blocks = residuals.reshape(len(pairs), -1)
            per_pair = np.sqrt(np.sum(blocks**2, axis=1) / np.maximum(weights, 1e-12))
            # Cauchy scale from the robust spread of the pairs that constrain anything
            scale = CAUCHY_SCALE * max(robust_sigma(per_pair[defined.any(axis=1)], blocks.shape[1]), 1e-12)
            new_weights = 1.0 / (1.0 + (per_pair / scale) ** 2)
        settled = bool(np.all(np.abs(new_weights - weights) <= 1e-3 + 1e-5 * np.abs(weights)))  # np.allclose, atol 1e-3
        weights = new_weights
        # the normalised frame has unit scale ~ the image size: 1e-5 of it is < 0.01 px
        if settled and (not weighted or iterations <= 1 or np.max(np.abs(params - previous)) < 1e-5):
            break

    params[:2] = np.abs(params[:2])  # the same K: alpha enters only squared
    # Rank: relative to the largest singular value of the fitted (weighted) Jacobian, and absolutely for
    # the raw one. Unweighted, the residuals are differences of ratios of forms in unit vectors, in a
    # frame where focal lengths are ~1, so a constraining pair has derivatives of order one; a
    # Jacobian that is all rounding noise (pure translation: every K fits, ~1e-13) has no rank at all.
    raw = _evaluate(pairs, params, np.ones(len(pairs)), np.where(defined, 1.0, np.inf))
    singular = np.linalg.svd(jacobian, compute_uv=False)
    raw_singular = np.linalg.svd(raw[1], compute_uv=False) if raw is not None else np.zeros(len(params))
    rank = min(int(np.sum(singular >= 1e-8 * singular[0])), int(np.sum(raw_singular >= 1e-8 * max(raw_singular[0], 1.0))))
    if rank < len(params):
        raise Degenerate(
            f'the fundamental matrices do not constrain every intrinsic parameter (Jacobian rank {rank} < '
            f'{len(params)}); e.g. pure translation (a critical motion) or too few independent pairs',
        )
    A = _parameters_to_pixels(params, frame)
    m, p = int(defined.sum()), len(params)  # undefined residuals are held at zero
    sigma2 = float(residuals @ residuals) / max(m - p, 1) if not weighted else max(float(residuals @ residuals) / max(m - p, 1), 1e-300)
    covariance = sigma2 * np.linalg.pinv(jacobian.T @ jacobian)
    std_n = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    std = {'fx': std_n[0] * frame.scale, 'fy': std_n[1] * frame.scale, 'u0': std_n[2] * frame.scale, 'v0': std_n[3] * frame.scale}
    if skew:
        std['skew_angle'] = float(std_n[4])
    calibration = Calibration(
        fx=float(A[0, 0]), fy=float(A[1, 1]), u0=float(A[0, 2]), v0=float(A[1, 2]),
        skew_angle=float(params[4]) if skew else math.pi / 2, K=A, std=std,
        residual=float(np.sqrt(np.sum(residuals**2) / m)), pair_weights=weights, method=method,
        iterations=total_iterations,
    )
    # far-off noise or a near-critical motion can drive the fit to intrinsics no camera has
    if (reason := implausibility(calibration, image_size)) is not None:
        raise NoSolution(f'the Kruppa fit gave implausible intrinsics ({reason})')
    return calibration


def _residual_scales(pairs: RatioConstraints, params, weighted: bool, defined) -> NDArray[np.float64]:
    """Standard deviation of every residual (Eq. 31) at ``params``; ones when unweighted or before a start.

    Undefined (0 / 0) residuals get an infinite scale: :func:`_evaluate` holds them at zero.
    """
    if not weighted or params is None:
        scales = np.ones((len(pairs), pairs.residual_count))
    else:
        A = intrinsic_matrix(params)
        K = A @ A.T
        with np.errstate(divide='ignore', invalid='ignore'):
            variances = pairs.residual_variances(K)
        scales = np.sqrt(np.where(np.isfinite(variances) & (variances > 0), variances, 1.0))
    return np.where(defined, scales, np.inf)


def _best_start(pairs, starts, skew, weights, scales, max_iterations) -> NDArray[np.float64]:
    best, best_cost = None, math.inf
    for au, av in starts:
        params = np.array([au, av, 0.0, 0.0] + ([math.pi / 2] if skew else []))
        if len(starts) == 1:
            return params
        try:
            fitted, residuals, _, _ = _levenberg_marquardt(pairs, params, weights, scales, max_iterations)
        except NoSolution:  # the residuals are undefined at this start
            continue
        fitted[:2] = np.abs(fitted[:2])  # K = A A^T depends on alpha_u, alpha_v only through their squares
        if residuals @ residuals < best_cost and fitted[0] > 0 and fitted[1] > 0:
            best, best_cost = fitted, residuals @ residuals
    if best is None:
        raise NoSolution('no start led to a valid calibration (degenerate fundamental matrices?)')
    return best


class _KruppaResiduals:
    """The weighted, scaled Kruppa residuals and their Jacobian in (alpha_u, alpha_v, u0, v0[, theta]), with
    everything that does not depend on the parameters (the forms stacked, the weights over the scales)
    prepared once per fit: the evaluation is most of a Kruppa fit's time."""

    def __init__(self, pairs: RatioConstraints, weights, scales) -> None:
        self.forms = np.concatenate([pairs.numerators, pairs.denominators], axis=1)  # (N, 6, 9)
        self.differences = pairs.differences
        used = np.isfinite(scales)  # undefined residuals (infinite scale) are held at zero
        self.factor = np.where(used, np.sqrt(weights)[:, None] / np.where(used, scales, 1.0), 0.0)  # (N, R)
        self.unused = None if used.all() else ~used

    def __call__(self, params):
        A = intrinsic_matrix(params)
        X = intrinsic_matrix_jacobian(params).transpose(2, 0, 1) @ A.T  # dA A^T, one 3x3 per parameter
        dK = (X + X.transpose(0, 2, 1)).reshape(len(params), 9)  # d(A A^T) = dA A^T + A dA^T
        k = (A @ A.T).ravel()
        values, slopes = self.forms @ k, self.forms @ dK.T  # (N, 6), (N, 6, p)
        n, d = values[:, :3], values[:, 3:]
        # a trial K can make a ratio 0 / 0 (a degenerate pair); non-finite results reject that step below
        with np.errstate(divide='ignore', invalid='ignore'):
            q = n / d
            dq = (slopes[:, :3] - q[:, :, None] * slopes[:, 3:]) / d[:, :, None]  # d(n / d) = (dn - q dd) / d
            residuals = (q @ self.differences.T) * self.factor  # (N, R)
            jacobian = np.matmul(self.differences, dq) * self.factor[:, :, None]  # (N, R, p)
        if self.unused is not None:
            residuals[self.unused], jacobian[self.unused] = 0.0, 0.0
        residuals, jacobian = residuals.ravel(), jacobian.reshape(len(residuals.ravel()), -1)
        if not (np.isfinite(residuals).all() and np.isfinite(jacobian).all()):
            return None
        return residuals, jacobian


def _evaluate(pairs: RatioConstraints, params, weights, scales):
    return _KruppaResiduals(pairs, weights, scales)(params)


def _levenberg_marquardt(pairs, params, weights, scales, max_iterations):
    fit = levenberg_marquardt(
        _KruppaResiduals(pairs, weights, scales), lambda p, step: p + step, np.asarray(params, float),
        max_iterations=max_iterations,
        relative_tolerance=1e-10,  # Kruppa residuals are not whitened: their cost is no chi^2 to size a tolerance by
        invalid_start='the Kruppa residuals are undefined at the start (degenerate fundamental matrices)',
    )
    return fit.state, fit.residuals, fit.jacobian, fit.iterations
