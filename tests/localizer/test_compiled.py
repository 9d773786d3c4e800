"""The compiled kernels against the Python path (the oracle), on the same scenes.

Both paths run the same algorithm with the same decisions; only the order of
floating-point operations differs (loops against numpy/LAPACK calls). A
converged fit's state then agrees to a few ulp times the conditioning of the
fit, which for these scenes (n >= 6, cond(J^T J) < 1e8 after the Hartley and
invariant whitening) stays below 1e-11; the tests allow 1e-9 on poses and
intrinsics (relative), and 1e-9 times cond(J^T J) on the covariance, whose
inverse amplifies rounding by exactly that. Discrete outcomes (inlier sets,
RANSAC's sample counts, exceptions and their messages) must be identical.
"""

from __future__ import annotations

import numpy as np
import pytest

from ici_geometry.ransac import RansacOptions
from ici_localizer import compiled
from ici_localizer.pose import PoseEstimate, estimate_pose
from tests.helpers.localizer_problems import random_problem

pytestmark = pytest.mark.skipif(not compiled.compiled_path_available(), reason='numba is not installed')

TOLERANCE = 1e-9


def assert_same(fast: PoseEstimate, slow: PoseEstimate) -> None:
    np.testing.assert_allclose(fast.R, slow.R, rtol=0, atol=TOLERANCE)
    scale = max(1.0, float(np.abs(slow.t).max()))
    np.testing.assert_allclose(fast.t, slow.t, rtol=0, atol=TOLERANCE * scale)
    focal = slow.fx
    for name in ('fx', 'fy', 'u0', 'v0'):
        assert abs(getattr(fast, name) - getattr(slow, name)) <= TOLERANCE * focal, name
    # the covariance is sigma_hat^2 times the unit one; on exact data sigma_hat is rounding noise
    # (1e-14 px), so the two are compared apart: sigma to 1e-9 px, the unit covariance as above
    unit_fast, unit_slow = fast.covariance / fast.sigma_px**2, slow.covariance / slow.sigma_px**2
    condition = np.linalg.cond(unit_slow)
    np.testing.assert_allclose(unit_fast, unit_slow, rtol=0, atol=TOLERANCE * condition * np.abs(unit_slow).max())
    assert abs(fast.rms_px - slow.rms_px) <= TOLERANCE * max(1.0, slow.rms_px)
    assert abs(fast.sigma_px - slow.sigma_px) <= TOLERANCE * max(1.0, slow.sigma_px)
    np.testing.assert_array_equal(fast.inliers, slow.inliers)
    assert (fast.dof, fast.solutions, fast.motion, fast.unknown_intrinsics, fast.converged) == (
        slow.dof, slow.solutions, slow.motion, slow.unknown_intrinsics, slow.converged)
    if slow.ransac is None:
        assert fast.ransac is None
    else:
        a, b = fast.ransac, slow.ransac
        assert (a.iterations, a.inliers, a.refinements, a.degenerate_samples, a.hypotheses) == (
            b.iterations, b.inliers, b.refinements, b.degenerate_samples, b.hypotheses)


def both(*args, **kwargs):
    """(compiled, python): each an estimate or the exception it raised."""
    results = []
    for flag in (True, False):
        try:
            results.append(estimate_pose(*args, compiled=flag, **kwargs))
        except ValueError as exc:
            results.append(exc)
    return results


def test_the_kernels_are_used_and_report_their_warm_up_time() -> None:
    times = compiled.warm_up()
    assert set(times) == {'solve_s', 'ransac_s'} and all(t >= 0 for t in times.values())
    p = random_problem(np.random.default_rng(3), 12, sigma=0.5)
    assert compiled.estimate_pose_compiled(p.world, p.pixels, None, None, None, 1.0) is not None


@pytest.mark.parametrize('n', [6, 8, 10, 20, 50, 120])
def test_general_solve_equals_the_python_path(n) -> None:
    rng = np.random.default_rng(100 + n)
    compared = 0
    for sigma in (0.0, 0.5, 2.0):
        for _ in range(15):
            p = random_problem(rng, n, sigma=sigma)
            fast, slow = both(p.world, p.pixels)
            if isinstance(slow, Exception):
                assert type(fast) is type(slow) and str(fast) == str(slow)
                continue
            if slow.iterations >= 50:  # stopped by the iteration cap, not converged: the paths may stop apart
                continue
            assert_same(fast, slow)
            compared += 1
    assert compared >= 40


def test_five_landmarks_exact_solutions_equal_the_python_path() -> None:
    rng = np.random.default_rng(5)
    compared = 0
    for _ in range(40):
        p = random_problem(rng, 5)
        fast, slow = both(p.world, p.pixels)
        if isinstance(slow, Exception):
            assert type(fast) is type(slow) and str(fast) == str(slow)
            continue
        # exact data, 6 equations for 6 unknowns: the state agrees, the iteration count (cost ~ 1e-30) need not
        assert_same(fast, slow)
        compared += 1
    assert compared >= 25


@pytest.mark.parametrize('outliers', [0.0, 0.3, 0.5])
def test_ransac_equals_the_python_path_sample_for_sample(outliers) -> None:
    rng = np.random.default_rng(int(100 * outliers))
    held = 0
    for trial in range(12):
        p = random_problem(rng, 50, sigma=1.0)
        pixels = p.pixels.copy()
        bad = rng.choice(50, int(outliers * 50), replace=False)
        pixels[bad] = rng.uniform(0, 640, (len(bad), 2))
        fast, slow = both(p.world, pixels, ransac_threshold_px=3.0, rng=trial)
        assert_same(fast, slow)
        # with a tracking prior: the pose from other noise on the same view (a previous frame), which holds,
        # and one 40 px off, which does not. (Not this frame's own optimum: started there, both fits only
        # wander within the cost's rounding floor, sqrt(eps * cost) standard deviations, ~3e-9 here.)
        previous = estimate_pose(p.world, p.true_pixels + rng.normal(0, 1.0, p.true_pixels.shape))
        for prior in (previous, estimate_pose(p.world[:10], p.true_pixels[:10] + 40.0)):
            fast, slow_tracked = both(p.world, pixels, ransac_threshold_px=3.0, rng=trial, prior=prior)
            assert_same(fast, slow_tracked)
            held += slow_tracked.ransac.iterations == 0
    assert held >= (12 if outliers < 0.5 else 0)  # the previous pose holds wherever half the landmarks are inliers


def test_ransac_options_reach_the_kernels() -> None:
    rng = np.random.default_rng(9)
    p = random_problem(rng, 40, sigma=1.0)
    pixels = p.pixels.copy()
    pixels[:20] = rng.uniform(0, 640, (20, 2))
    for options in (RansacOptions(threshold=2.0, min_iterations=200), RansacOptions(threshold=2.0, max_iterations=7),
                    RansacOptions(threshold=2.0, confidence=0.9, local_optimization=False),
                    RansacOptions(threshold=2.0, min_inlier_ratio=0.4)):
        fast, slow = both(p.world, pixels, ransac=options, rng=4)
        if isinstance(slow, Exception):
            assert type(fast) is type(slow) and str(fast) == str(slow)
            continue
        assert_same(fast, slow)
        assert slow.ransac.iterations >= options.min_iterations
        assert slow.ransac.iterations <= options.max_iterations


def test_bad_input_gets_the_python_paths_error() -> None:
    rng = np.random.default_rng(11)
    p = random_problem(rng, 10)
    cases = []
    nan = p.pixels.copy()
    nan[3, 1] = np.nan
    cases.append((p.world, nan))
    duplicate = p.world.copy()
    duplicate[4] = duplicate[1]
    cases.append((duplicate, p.pixels))
    planar = p.world.copy()
    planar[:, 2] = 7.0
    cases.append((planar, p.pixels))
    cases.append((p.world[:4], p.pixels[:4]))
    cases.append((p.world, p.pixels[:, :1]))
    cases.append((p.world, np.full_like(p.pixels, 1e30)))
    for world, pixels in cases:
        for kwargs in ({}, {'ransac_threshold_px': 2.0, 'rng': 0}):
            fast, slow = both(world, pixels, **kwargs)
            assert isinstance(slow, ValueError)
            assert type(fast) is type(slow) and str(fast) == str(slow)


def test_the_switch(monkeypatch) -> None:
    monkeypatch.delenv('ICI_COMPILED', raising=False)  # make test also runs this file with ICI_COMPILED=0
    assert compiled.compiled_path_enabled(None) is True
    assert compiled.compiled_path_enabled(False) is False
    monkeypatch.setenv('ICI_COMPILED', '0')
    assert compiled.compiled_path_enabled(None) is False
    assert compiled.compiled_path_enabled(True) is True  # an explicit request wins over the environment


def test_a_quartic_whose_two_leading_coefficients_vanish_gets_the_python_paths_answer() -> None:
    """Five grid points (found by the report's Sec. 4.1 table) whose zero-skew quartic has exactly zero
    x^4 and x^3 coefficients: the kernel divided by the vanishing leading one (ZeroDivisionError)."""
    world = np.array([[700.0, 0.0, 200.0], [650.0, -100.0, 0.0], [500.0, -50.0, 200.0], [550.0, 0.0, 200.0],
                      [500.0, 100.0, 200.0]])
    pixels = np.array([[319.30802639409615, 263.3251400668379], [295.30715327178746, 199.08401598556551],
                       [196.37495007410163, 232.16379735968815], [227.2992344937042, 262.38853888481486],
                       [195.63277621548792, 320.29952988239495]])
    fast, slow = both(world, pixels)
    assert isinstance(slow, ValueError)  # the Python path: no physically valid solution
    assert type(fast) is type(slow) and str(fast) == str(slow)
