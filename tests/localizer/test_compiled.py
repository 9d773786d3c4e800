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

from ici_geometry.errors import Degenerate, InvalidInput, NoSolution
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
    assert set(times) == {'solve_s', 'ransac_s', 'p4pf_s'} and all(t >= 0 for t in times.values())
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


# P4Pf's kernel and the Python solver find the roots of one 8 x 8 shift matrix written in different
# bases of the same null space (Gaussian elimination against pivoted QR): the roots agree to their
# conditioning times eps, which over 1000 scenes of this distribution was at most 2e-9 (relative).
P4PF_TOLERANCE = 1e-6


def _p4pf_both(world, pixels, pp):
    from ici_localizer.p4pf import solve_p4pf

    results = []
    for solve in (compiled.solve_p4pf_fast, solve_p4pf):
        try:
            results.append(solve(world, pixels, pp))
        except ValueError as exc:
            results.append(exc)
    return results


def test_p4pf_kernel_gives_the_python_solvers_solutions_in_its_order() -> None:
    from ici_geometry import rotation_angle_deg

    rng = np.random.default_rng(21)
    solved = 0
    for trial in range(300):
        p = random_problem(rng, 4, sigma=(0.0, 1.0, 3.0)[trial % 3], square=True)
        pp = (p.intrinsics.u0, p.intrinsics.v0)
        fast, slow = _p4pf_both(p.world, p.pixels, pp)
        assert type(fast) is type(slow)
        if isinstance(slow, ValueError):
            assert str(fast) == str(slow)
            continue
        assert len(fast) == len(slow)
        for a, b in zip(fast, slow):
            assert rotation_angle_deg(a.R, b.R) < P4PF_TOLERANCE
            assert np.linalg.norm(a.t - b.t) <= P4PF_TOLERANCE * np.linalg.norm(b.t)
            assert abs(a.intrinsics.fx / b.intrinsics.fx - 1) < P4PF_TOLERANCE
            assert (a.intrinsics.fx, a.intrinsics.u0, a.intrinsics.v0) == (a.intrinsics.fy, *pp)
        solved += bool(slow)
    assert solved >= 250  # a 4-point sample at 3 px has no physically valid camera now and then


def test_p4pf_kernel_hands_what_it_cannot_solve_to_the_python_solver() -> None:
    """Coplanar landmarks, a landmark at the principal point, a repeated and a non-finite one: the Python
    solver's error, with its message."""
    p = random_problem(np.random.default_rng(4), 4, square=True)
    pp = (p.intrinsics.u0, p.intrinsics.v0)
    cases = []
    flat = p.world.copy()
    flat[:, 2] = 7.0
    cases.append((flat, p.pixels))
    at_centre = p.pixels.copy()
    at_centre[2] = pp
    cases.append((p.world, at_centre))
    repeated = p.world.copy()
    repeated[3] = repeated[0]
    cases.append((repeated, p.pixels))
    broken = p.pixels.copy()
    broken[1, 0] = np.nan
    cases.append((p.world, broken))
    for world, pixels in cases:
        fast, slow = _p4pf_both(world, pixels, pp)
        assert isinstance(slow, (Degenerate, InvalidInput))  # each of these is refused, with the project's errors
        assert type(fast) is type(slow) and str(fast) == str(slow)


def test_focal_only_ransac_with_the_p4pf_kernel_equals_the_python_path() -> None:
    """'f' in RANSAC: the same samples, hypotheses equal to rounding, so the same consensus and statistics."""
    rng = np.random.default_rng(31)
    for trial in range(10):
        p = random_problem(rng, 50, sigma=1.0, square=True)
        pixels = p.pixels.copy()
        bad = rng.choice(50, 15, replace=False)
        pixels[bad] = rng.uniform(0, 640, (15, 2))
        fast, slow = both(p.world, pixels, unknown_intrinsics='f', principal_point=(p.intrinsics.u0, p.intrinsics.v0),
                          ransac_threshold_px=3.0, rng=trial)
        np.testing.assert_array_equal(fast.inliers, slow.inliers)
        a, b = fast.ransac, slow.ransac
        assert (a.iterations, a.inliers, a.refinements, a.degenerate_samples, a.hypotheses) == (
            b.iterations, b.inliers, b.refinements, b.degenerate_samples, b.hypotheses)
        np.testing.assert_allclose(fast.R, slow.R, rtol=0, atol=P4PF_TOLERANCE)
        assert abs(fast.fx / slow.fx - 1) < P4PF_TOLERANCE


def test_p4pf_kernels_real_eigenvalues_are_lapacks() -> None:
    """Francis QR written out: LAPACK's real eigenvalues of random, symmetric and companion 8 x 8 matrices to
    ~10 eps of the matrix's scale (backward stable: |error| <= c n eps |M| for well-separated eigenvalues; the
    worst over these matrices was 2e-14). A double eigenvalue is found twice, and the eigenvector step (the null
    vector of M - lambda I) refuses it, which sends the sample to the Python solver."""
    from ici_localizer import kernels, p4pf_kernel

    rng = np.random.default_rng(41)
    matrices = []
    for _ in range(200):
        A = rng.normal(size=(8, 8)) * 10.0 ** rng.uniform(-3, 3)
        companion = np.zeros((8, 8))
        companion[0], companion[1:, :-1] = rng.normal(size=8), np.eye(7)
        matrices += [A, A + A.T, companion]
    decided = 0
    for M in matrices:
        values = np.empty(8)
        count = p4pf_kernel._real_eigenvalues(M, values, p4pf_kernel.EIGENVALUE_SEPARATION)
        reference = np.linalg.eigvals(M)
        real = np.sort(reference[np.abs(reference.imag) <= 1e-8 * np.maximum(1.0, np.abs(reference))].real)
        if count < 0:
            continue
        decided += 1
        assert count == len(real)
        np.testing.assert_allclose(np.sort(values[:count]), real, rtol=0, atol=1e-12 * np.abs(M).max())
    assert decided >= 590
    Q, _ = np.linalg.qr(rng.normal(size=(8, 8)))
    repeated = Q @ np.diag([1.0, 2.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]) @ Q.T
    values = np.empty(8)
    assert p4pf_kernel._real_eigenvalues(repeated, values, p4pf_kernel.EIGENVALUE_SEPARATION) == 8
    np.testing.assert_allclose(np.sort(values), [1, 2, 2, 3, 4, 5, 6, 7], atol=1e-12)
    assert not kernels.null_space(repeated - 2.0 * np.eye(8), 7, p4pf_kernel.FALLBACK_TOLERANCE)[0]


def test_kernels_null_space_is_orthonormal_and_annihilated() -> None:
    """Gaussian elimination with complete pivoting, then Gram-Schmidt: A N = 0 to eps |A|, N^T N = I; a
    matrix of lower rank than asked is refused."""
    from ici_localizer import kernels, p4pf_kernel

    rng = np.random.default_rng(42)
    for m, n, rank in ((30, 35, 27), (4, 8, 4), (8, 8, 7)):
        A = rng.normal(size=(m, rank)) @ rng.normal(size=(rank, n))
        ok, N = kernels.null_space(A, rank, p4pf_kernel.FALLBACK_TOLERANCE)
        assert ok and N.shape == (n, n - rank)
        np.testing.assert_allclose(N.T @ N, np.eye(n - rank), atol=1e-12)
        assert np.abs(A @ N).max() < 1e-12 * np.abs(A).max() * n
        deficient = rng.normal(size=(m, rank - 1)) @ rng.normal(size=(rank - 1, n))
        assert not kernels.null_space(deficient, rank, p4pf_kernel.FALLBACK_TOLERANCE)[0]


def test_p4pf_kernel_survives_extreme_input() -> None:
    """Landmarks and pixels from 1e-150 to 1e150, repeated, collinear, at infinity or NaN: the kernel either
    solves (its solutions with f > 0 and a rotation) or hands the sample over, whose error is the project's."""
    rng = np.random.default_rng(51)
    for trial in range(400):
        world = rng.normal(size=(4, 3)) * 10.0 ** rng.uniform(-150, 150)
        pixels = rng.normal(size=(4, 2)) * 10.0 ** rng.uniform(-150, 150)
        kind = trial % 5
        if kind == 1:
            world[2] = world[0]
        elif kind == 2:
            pixels[:, 1] = 3.0 * pixels[:, 0]  # every image direction the same line through the principal point
        elif kind == 3:
            world[1, 0] = np.inf
        elif kind == 4:
            pixels[3, 1] = np.nan
        try:
            solutions = compiled.solve_p4pf_fast(world, pixels, (0.0, 0.0))
        except ValueError as exc:
            assert isinstance(exc, (Degenerate, InvalidInput, NoSolution)), repr(exc)
            continue
        for solution in solutions:
            assert solution.intrinsics.fx > 0
            np.testing.assert_allclose(solution.R @ solution.R.T, np.eye(3), atol=1e-9)
