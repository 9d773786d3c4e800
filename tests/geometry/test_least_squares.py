"""The shared Levenberg-Marquardt: how it ends, its damping policies, a structured linearization, the robust scale."""

from __future__ import annotations

import numpy as np
import pytest

from ici_geometry.errors import InvalidInput, NoSolution
from ici_geometry.least_squares import (
    CONVERGED,
    MAX_ITERATIONS,
    NO_DESCENT,
    DenseLinearization,
    LMOptions,
    Marquardt,
    Nielsen,
    chi_square_quantile,
    levenberg_marquardt,
    robust_sigma,
)


def rosenbrock(x):
    """r = (10 (x1 - x0^2), 1 - x0): a curved valley, minimum 0 at (1, 1)."""
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]]), np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])


def add(x, step):
    return x + step


@pytest.mark.parametrize('policy', [Marquardt(), Nielsen()])
def test_both_damping_policies_reach_the_minimum_of_a_curved_valley(policy) -> None:
    fit = levenberg_marquardt(rosenbrock, add, np.array([-1.2, 1.0]),
                              options=LMOptions(max_iterations=200, relative_tolerance=1e-12, damping=policy))
    assert fit.status in (CONVERGED, NO_DESCENT) and fit.converged
    np.testing.assert_allclose(fit.state, [1.0, 1.0], atol=1e-6)  # cost ~1e-12 there: |x - 1| ~ 1e-6
    assert fit.initial_cost == pytest.approx(24.2) and fit.cost < 1e-10


def test_a_fit_stopped_by_the_cap_says_so() -> None:
    fit = levenberg_marquardt(rosenbrock, add, np.array([-1.2, 1.0]), max_iterations=2)
    assert fit.status == MAX_ITERATIONS and not fit.converged and fit.iterations == 2


def test_a_linear_problem_converges_in_one_step_to_its_least_squares_solution() -> None:
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(20, 3)), rng.normal(size=20)
    fit = levenberg_marquardt(lambda x: (A @ x - b, A), add, np.zeros(3), options=LMOptions(damping=Marquardt(initial=1e-12)))
    np.testing.assert_allclose(fit.state, np.linalg.lstsq(A, b, rcond=None)[0], atol=1e-9)
    assert fit.converged and fit.iterations <= 3


def test_an_invalid_start_is_no_solution_and_invalid_trial_steps_are_rejected() -> None:
    with pytest.raises(NoSolution, match='undefined here'):
        levenberg_marquardt(lambda x: None, add, np.zeros(2), invalid_start='undefined here')

    def evaluate(x):  # undefined for x0 > 1.5: the loop must damp its way around it
        return None if x[0] > 1.5 else rosenbrock(x)

    fit = levenberg_marquardt(evaluate, add, np.array([0.0, 0.0]), options=LMOptions(max_iterations=200))
    assert fit.state[0] <= 1.5 and fit.converged


def test_a_structured_linearization_plugs_in() -> None:
    """A linearization that solves its own system (as the bundle adjustment's Schur complement does)."""
    steps = []

    class Counting(DenseLinearization):
        def step(self, damping):
            steps.append(damping)
            return super().step(damping)

    fit = levenberg_marquardt(lambda x: Counting(*rosenbrock(x)), add, np.array([-1.2, 1.0]),
                              options=LMOptions(max_iterations=200, damping=Nielsen()))
    assert fit.converged and len(steps) >= fit.iterations
    np.testing.assert_allclose(fit.state, [1.0, 1.0], atol=1e-3)


def test_predicted_reduction_is_the_linear_models_decrease() -> None:
    rng = np.random.default_rng(1)
    A, b = rng.normal(size=(10, 4)), rng.normal(size=10)
    x = rng.normal(size=4)
    linear = DenseLinearization(A @ x - b, A)
    for damping in (0.0, 1e-2, 10.0):
        step = linear.step(damping)
        model = np.sum((A @ x - b + A @ step) ** 2)
        assert linear.predicted_reduction(damping, step) == pytest.approx(linear.cost - model, rel=1e-9, abs=1e-12)


def test_options_validate_themselves() -> None:
    with pytest.raises(InvalidInput):
        LMOptions(max_iterations=0)
    with pytest.raises(InvalidInput):
        LMOptions(relative_tolerance=-1.0)


@pytest.mark.parametrize('dimension', [1, 2, 3])
def test_robust_sigma_recovers_the_noise_and_ignores_outliers(dimension) -> None:
    """The median of N = 20000 chi norms has a relative std below 1 %: 3 % is over 3 std."""
    rng = np.random.default_rng(dimension)
    residuals = 2.0 * rng.normal(size=(20000, dimension))
    norms = np.linalg.norm(residuals, axis=1)
    assert robust_sigma(norms, dimension) == pytest.approx(2.0, rel=0.03)
    norms[:4000] = 1e6  # 20 % gross outliers move the median by a quantile shift only
    assert robust_sigma(norms, dimension) == pytest.approx(2.0, rel=0.35)
    assert chi_square_quantile(0.5, 2) == pytest.approx(2 * np.log(2), rel=1e-12)
