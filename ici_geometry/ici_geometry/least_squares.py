"""The project's one Levenberg-Marquardt: pose fits, the F refinement, the Kruppa fit, the bundle adjustment.

The loop is the textbook method: solve the damped normal equations, accept a
step that lowers the cost, adapt the damping. What differs between problems
plugs in:

* the linear algebra: ``evaluate(state)`` returns either ``(residuals,
  jacobian)`` (dense: Marquardt's diagonal scaling, a Cholesky solve) or any
  :class:`Linearization` - e.g. the bundle adjustment's Schur complement,
  which builds its Jacobians only when a state is accepted;
* the cost: a robust loss lives in the linearization (the bundle adjustment's
  Cauchy weights, by IRLS), the loop only compares costs;
* the damping policy: :class:`Marquardt` (x10 / /10, the default) or
  :class:`Nielsen` (from the gain ratio of actual to predicted decrease,
  which does not zig-zag on ill-conditioned problems).

States live on any manifold: ``retract(state, step)`` applies a step (plain
addition for vectors). The result says how the fit ended (:data:`CONVERGED`,
:data:`NO_DESCENT`, :data:`MAX_ITERATIONS`), with the initial and final cost.
scipy's least_squares spends most of its time on bookkeeping at the sizes here
(4-10 parameters, tens of residuals), which is why the project has its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dposv, dpotrf, dpotri

from ici_geometry.errors import InvalidInput, NoSolution

State = TypeVar('State')
Evaluation = tuple[NDArray[np.float64], NDArray[np.float64]]  # residuals, Jacobian

CONVERGED = 'converged'  # the last step changed the cost by less than the tolerance (or the cost is ~0)
NO_DESCENT = 'no_descent'  # no damping gave a step that lowers the cost (a minimum to rounding, or a kink)
MAX_ITERATIONS = 'max_iterations'  # stopped by the iteration cap while still descending: not a minimum yet


class Linearization(Protocol):
    """The problem at one state: its cost and the damped Gauss-Newton steps from it."""

    cost: float

    def step(self, damping: float) -> Any | None: ...  # None: the damped system is not positive definite

    def predicted_reduction(self, damping: float, step: Any) -> float: ...  # cost decrease the linear model promises


@dataclass
class DenseLinearization:
    """r(x) and J = dr/dx: (J^T J + damping diag(J^T J)) step = -J^T r, by Cholesky (LAPACK posv)."""

    residuals: NDArray[np.float64]
    jacobian: NDArray[np.float64]
    cost: float = field(init=False)

    def __post_init__(self) -> None:
        self.cost = float(self.residuals @ self.residuals)
        self._normal: NDArray[np.float64] | None = None

    def _system(self):
        if self._normal is None:
            self._normal = self.jacobian.T @ self.jacobian
            self._gradient = -(self.jacobian.T @ self.residuals)
            self._diagonal = np.maximum(self._normal.diagonal(), 1e-12)
        return self._normal, self._gradient, self._diagonal

    def step(self, damping: float) -> NDArray[np.float64] | None:
        normal, gradient, diagonal = self._system()
        damped = normal.copy()
        damped.flat[:: len(diagonal) + 1] += damping * diagonal
        _, step, info = dposv(damped, gradient)
        return step if info == 0 else None

    def predicted_reduction(self, damping: float, step: NDArray[np.float64]) -> float:
        _, gradient, diagonal = self._system()
        # |r|^2 - |r + J d|^2 with (N + damping D) d = g: d.g + damping d.D.d
        return float(step @ gradient + damping * step @ (diagonal * step))


@dataclass(frozen=True)
class Marquardt:
    """Damping x ``factor`` on a rejected step, / ``factor`` on an accepted one."""

    initial: float = 1e-4
    factor: float = 10.0
    floor: float = 1e-12
    limit: float = 1e12  # no descent below this damping: give up

    def controller(self) -> _Controller:
        return _Controller(self, self.initial, 0.0)

    def accepted(self, damping: float, growth: float, gain: float) -> tuple[float, float]:
        return max(damping / self.factor, self.floor), growth

    def rejected(self, damping: float, growth: float) -> tuple[float, float]:
        return damping * self.factor, growth


@dataclass(frozen=True)
class Nielsen:
    """Nielsen (1999): scale by max(1/3, 1 - (2 gain - 1)^3) on success, grow 2, 4, 8, ... on failure."""

    initial: float = 1e-4
    floor: float = 1e-12
    limit: float = 1e10
    needs_gain = True

    def controller(self) -> _Controller:
        return _Controller(self, self.initial, 2.0)

    def accepted(self, damping: float, growth: float, gain: float) -> tuple[float, float]:
        return max(damping * max(1.0 / 3.0, 1.0 - (2.0 * min(gain, 1.0) - 1.0) ** 3), self.floor), 2.0

    def rejected(self, damping: float, growth: float) -> tuple[float, float]:
        return damping * growth, 2.0 * growth


@dataclass
class _Controller:
    policy: Marquardt | Nielsen
    damping: float
    growth: float

    def accept(self, gain: float) -> None:
        self.damping, self.growth = self.policy.accepted(self.damping, self.growth, gain)

    def reject(self) -> None:
        self.damping, self.growth = self.policy.rejected(self.damping, self.growth)

    @property
    def exhausted(self) -> bool:
        return not self.damping < self.policy.limit


@dataclass(frozen=True)
class LMOptions:
    """When to stop and how to damp. ``absolute_cost``: a cost below it is a perfect fit (noise-free data)."""

    max_iterations: int = 50
    relative_tolerance: float = 1e-6  # chi^2 ~ m at the optimum: smaller changes are statistically irrelevant
    absolute_cost: float = 0.0
    damping: Marquardt | Nielsen = field(default_factory=Marquardt)

    def __post_init__(self) -> None:
        if self.max_iterations < 1 or not self.relative_tolerance >= 0 or not self.absolute_cost >= 0:
            raise InvalidInput(f'invalid LMOptions: {self}')


@dataclass(frozen=True)
class Fit(Generic[State]):
    state: State
    linearization: Any  # the problem at ``state`` (a DenseLinearization for dense problems)
    iterations: int
    status: str = CONVERGED  # how the fit ended: CONVERGED, NO_DESCENT or MAX_ITERATIONS
    initial_cost: float = float('nan')

    @property
    def cost(self) -> float:
        return float(self.linearization.cost)

    @property
    def residuals(self) -> NDArray[np.float64]:
        return self.linearization.residuals

    @property
    def jacobian(self) -> NDArray[np.float64]:
        return self.linearization.jacobian

    @property
    def converged(self) -> bool:
        return self.status != MAX_ITERATIONS


def levenberg_marquardt(
    evaluate: Callable[[State], Evaluation | Linearization | None],
    retract: Callable[[State, Any], State],
    state: State,
    *,
    options: LMOptions | None = None,
    max_iterations: int | None = None,
    relative_tolerance: float | None = None,
    invalid_start: str = 'the initial pose puts landmarks behind the camera',
) -> Fit[State]:
    """Minimise the cost of ``evaluate(state)``; ``evaluate`` returns None for an invalid state (e.g. points behind).

    ``max_iterations`` and ``relative_tolerance`` are shortcuts for the fields of ``options``.
    A step is accepted when it lowers the cost; the fit has converged when the decrease (or, for a
    rejected step, the increase) is at most ``relative_tolerance`` of the cost. A fit stopped by the
    iteration cap is not at a minimum, and its covariance describes nothing.
    """
    options = options or LMOptions()
    if max_iterations is not None or relative_tolerance is not None:
        options = LMOptions(max_iterations if max_iterations is not None else options.max_iterations,
                            relative_tolerance if relative_tolerance is not None else options.relative_tolerance,
                            options.absolute_cost, options.damping)
    current = _linearize(evaluate(state))
    if current is None:
        raise NoSolution(invalid_start)
    initial_cost, tolerance = current.cost, options.relative_tolerance
    control = options.damping.controller()
    needs_gain = getattr(options.damping, 'needs_gain', False)
    iteration, status = 0, MAX_ITERATIONS
    for iteration in range(1, options.max_iterations + 1):  # noqa: B007 - reported
        improved = converged = False
        while not control.exhausted:
            step = current.step(control.damping)
            if step is None:  # not positive definite at this damping
                control.reject()
                continue
            candidate = retract(state, step)
            trial = _linearize(evaluate(candidate))
            if trial is not None and trial.cost < current.cost:
                gain = 1.0
                if needs_gain:
                    gain = (current.cost - trial.cost) / max(current.predicted_reduction(control.damping, step), 1e-300)
                converged = current.cost - trial.cost <= tolerance * current.cost or trial.cost <= options.absolute_cost
                state, current = candidate, trial
                control.accept(gain)
                improved = True
                break
            if trial is not None and trial.cost - current.cost <= tolerance * current.cost:
                converged = True  # no better, but no worse than the tolerance either: at the minimum to rounding
                break
            control.reject()
        if converged:
            status = CONVERGED
            break
        if not improved:
            status = NO_DESCENT
            break
    return Fit(state, current, iteration, status, initial_cost)


def _linearize(evaluation) -> Linearization | None:
    if evaluation is None or not isinstance(evaluation, tuple):
        return evaluation
    return DenseLinearization(*evaluation)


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


# Cauchy loss scale in robust standard deviations: an inlier at 1 sigma keeps 93 % of its weight. Measured
# (bench/selfcalib.py, 15 trials, sigma 0.5-2 px): 3.0 gave the same accuracy but the bundle adjustment's
# reweighting took 25-40 % longer; 3.7 is where the two former rules (3 x 1.4826 MAD / sqrt 2 in the bundle
# adjustment, 2.5 x median in the Kruppa fit) both were, to 4 %.
CAUCHY_SCALE = 3.7


def robust_sigma(norms: NDArray[np.float64], dimension: int) -> float:
    """The per-coordinate noise sigma from the norms of ``dimension``-dimensional residual blocks.

    The project's one robust-scale rule. For Gaussian residuals |r|^2 / sigma^2 is chi-square with
    ``dimension`` degrees, so median |r| = sigma sqrt(median of chi-square): a median is not moved
    by the outliers the robust loss is there for (up to half of the blocks).
    """
    return float(np.median(norms)) / math.sqrt(chi_square_quantile(0.5, dimension))


FIT_TEST_SIGNIFICANCE = 1e-3  # a fit the noise explains fails the chi-square test one time in a thousand


def explained_by_noise(cost: float, dof: int, sigma: float, significance: float = FIT_TEST_SIGNIFICANCE) -> bool:
    """Whether pixel noise ``sigma`` explains a fit's cost: cost / sigma^2 is chi-square with ``dof`` degrees if so.

    With fewer than 3 redundant measurements the fit absorbs the noise and there is nothing to test: True.
    """
    return dof < 3 or cost / sigma**2 <= chi_square_quantile(1.0 - significance, dof)


def chi_square_quantile(probability: float, dof: int) -> float:
    """The ``probability`` quantile of chi-square with ``dof`` degrees of freedom.

    For the goodness-of-fit tests of the nodes; scipy.special's inverse incomplete gamma
    (chi2.ppf without importing scipy.stats, which costs most of a second at start-up).
    """
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(dof / 2.0, probability))
