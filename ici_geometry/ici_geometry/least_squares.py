"""A small Levenberg-Marquardt for few parameters and analytic Jacobians (pose fits, Kruppa fits).

scipy's least_squares spends most of its time on bookkeeping at this size
(4-10 parameters, tens of residuals); this loop is the textbook method with
Marquardt's diagonal scaling and nothing else. States live on any manifold:
``retract(state, step)`` applies a step (plain addition for vectors).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dposv, dpotrf, dpotri

from ici_geometry.errors import NoSolution

State = TypeVar('State')
Evaluation = tuple[NDArray[np.float64], NDArray[np.float64]]  # residuals, Jacobian


CONVERGED = 'converged'  # the last step changed the cost by less than the relative tolerance
NO_DESCENT = 'no_descent'  # no damping gave a step that lowers the cost (a minimum to rounding, or a kink)
MAX_ITERATIONS = 'max_iterations'  # stopped by the iteration cap while still descending: not a minimum yet


@dataclass(frozen=True)
class Fit(Generic[State]):
    state: State
    residuals: NDArray[np.float64]
    jacobian: NDArray[np.float64]
    iterations: int
    status: str = CONVERGED  # how the fit ended: CONVERGED, NO_DESCENT or MAX_ITERATIONS
    initial_cost: float = float('nan')

    @property
    def cost(self) -> float:
        return float(self.residuals @ self.residuals)

    @property
    def converged(self) -> bool:
        return self.status != MAX_ITERATIONS


def levenberg_marquardt(
    evaluate: Callable[[State], Evaluation | None],
    retract: Callable[[State, NDArray[np.float64]], State],
    state: State,
    *,
    max_iterations: int = 50,
    relative_tolerance: float = 1e-6,  # chi^2 ~ m at the optimum: smaller changes are statistically irrelevant
    invalid_start: str = 'the initial pose puts landmarks behind the camera',
) -> Fit[State]:
    """Minimise |r(state)|^2. ``evaluate`` returns None for an invalid state (e.g. points behind).

    The result's ``status`` says how it ended (CONVERGED, NO_DESCENT, MAX_ITERATIONS); a fit
    stopped by the cap is not at a minimum, and its covariance describes nothing.
    """
    evaluation = evaluate(state)
    if evaluation is None:
        raise NoSolution(invalid_start)
    residuals, jacobian = evaluation
    cost = residuals @ residuals
    initial_cost = float(cost)
    damping = 1e-4
    iteration = 0
    status = MAX_ITERATIONS
    for iteration in range(1, max_iterations + 1):  # noqa: B007 - reported
        normal = jacobian.T @ jacobian
        gradient = -(jacobian.T @ residuals)
        diagonal = np.maximum(normal.diagonal(), 1e-12)
        improved = converged = False
        while damping < 1e12:
            # (J^T J + damping diag(J^T J)) step = -J^T r is positive definite: Cholesky (LAPACK posv)
            damped = normal.copy()
            damped.flat[:: len(diagonal) + 1] += damping * diagonal
            _, step, info = dposv(damped, gradient)
            if info != 0:
                damping *= 10.0
                continue
            candidate = retract(state, step)
            trial = evaluate(candidate)
            if trial is not None and (trial_cost := trial[0] @ trial[0]) < cost:
                converged = cost - trial_cost <= relative_tolerance * cost
                state, (residuals, jacobian), cost = candidate, trial, trial_cost
                damping = max(damping / 10.0, 1e-12)
                improved = True
                break
            if trial is not None and trial_cost - cost <= relative_tolerance * cost:
                converged = True  # no better, but no worse than the tolerance either: at the minimum to rounding
                break
            damping *= 10.0
        if converged:
            status = CONVERGED
            break
        if not improved:
            status = NO_DESCENT
            break
    return Fit(state, residuals, jacobian, iteration, status, initial_cost)


def parameter_covariance(fit: Fit, sigma: float) -> NDArray[np.float64]:
    """sigma^2 (J^T J)^-1 at the optimum, by Cholesky (LAPACK potrf/potri: a tenth of a pinv's time);
    the pseudo-inverse only where J^T J is not positive definite (a direction is unobservable)."""
    normal = fit.jacobian.T @ fit.jacobian
    factor, info = dpotrf(normal, lower=False, clean=True)
    if info == 0:
        inverse, info = dpotri(factor, lower=False)
        if info == 0:
            upper = np.triu(inverse)
            return sigma**2 * (upper + np.triu(inverse, 1).T)
    return sigma**2 * np.linalg.pinv(normal)


def chi_square_quantile(probability: float, dof: int) -> float:
    """The ``probability`` quantile of chi-square with ``dof`` degrees of freedom.

    For the goodness-of-fit tests of the nodes; scipy.special's inverse incomplete gamma
    (chi2.ppf without importing scipy.stats, which costs most of a second at start-up).
    """
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(dof / 2.0, probability))
