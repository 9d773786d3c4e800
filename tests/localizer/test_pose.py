"""estimate_pose: exactness, the minimal solver, special cases, RANSAC, invalid input, uncertainty."""

from __future__ import annotations

import numpy as np
import pytest
from localizer_problems import random_problem

from ici_geometry import Degenerate, Intrinsics, InvalidInput, project, rotation_angle_deg, rotvec_from_rotation
from ici_localizer import estimate_pose, required_landmarks
from ici_localizer.invariants import invariant_covariance, invariant_set
from ici_localizer.minimal import solve_p5_zero_skew
from ici_localizer.special_cases import rotation_y_pose, rotation_z_pose


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


# noise-free data: only floating-point rounding remains (LM converges to ~1e-12 relative)
EXACT_DEG, EXACT_REL = 1e-8, 1e-8


def assert_exact(estimate, R, t, intrinsics: Intrinsics) -> None:
    assert rotation_angle_deg(estimate.R, R) < EXACT_DEG
    assert np.linalg.norm(estimate.camera_center - (-R.T @ t)) < EXACT_REL * np.linalg.norm(t) + 1e-9
    for name in ('fx', 'fy', 'u0', 'v0'):
        assert getattr(estimate, name) == pytest.approx(getattr(intrinsics, name), rel=EXACT_REL)


@pytest.mark.parametrize('n', [6, 10, 50])
@pytest.mark.parametrize(('option', 'square'), [('fx fy u0 v0', False), ('f u0 v0', True), ('f', True)])
def test_general_motion_is_exact_on_noise_free_data(rng, n, option, square) -> None:
    for _ in range(10):
        p = random_problem(rng, n, square=square)
        pp = (p.intrinsics.u0, p.intrinsics.v0) if option == 'f' else None
        estimate = estimate_pose(p.world, p.pixels, unknown_intrinsics=option, principal_point=pp)
        assert_exact(estimate, p.R, p.t, p.intrinsics)
        assert estimate.rms_px < 1e-6 and estimate.inliers.all()


@pytest.mark.parametrize(('option', 'square'), [('f u0 v0', True), ('f', True)])
def test_reduced_intrinsics_are_exact_at_five_points(rng, option, square) -> None:
    for _ in range(10):
        p = random_problem(rng, 5, square=square)
        pp = (p.intrinsics.u0, p.intrinsics.v0) if option == 'f' else None
        assert_exact(estimate_pose(p.world, p.pixels, unknown_intrinsics=option, principal_point=pp), p.R, p.t, p.intrinsics)


def test_minimal_solver_returns_the_truth_among_at_most_four_solutions(rng) -> None:
    counts = []
    for _ in range(100):
        p = random_problem(rng, 5)
        solutions = solve_p5_zero_skew(p.world, p.pixels)
        assert 1 <= len(solutions) <= 4
        counts.append(len(solutions))
        best = min(rotation_angle_deg(s.R, p.R) + np.linalg.norm(s.t - p.t) for s in solutions)
        assert best < 1e-7
        for s in solutions:  # every returned solution is exact, zero-skew, and in front
            pixels, depth = project(s.intrinsics.K, s.R, s.t, p.world)
            assert np.abs(pixels - p.pixels).max() < 1e-6 and np.all(depth > 0)
    assert max(counts) > 1  # n = 5 is often ambiguous: that is why estimate_pose reports `solutions`


def test_five_points_report_the_number_of_exact_solutions(rng) -> None:
    for _ in range(20):
        p = random_problem(rng, 5)
        estimate = estimate_pose(p.world, p.pixels)
        assert estimate.solutions == len(solve_p5_zero_skew(p.world, p.pixels))


def rot_z(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def rot_y(a):
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1.0, 0], [-np.sin(a), 0, np.cos(a)]])


def ceiling_scene(rng, intrinsics):
    R, t = rot_z(rng.uniform(-3, 3)), np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(3, 5)])
    world = np.vstack([np.column_stack([rng.uniform(-2, 2, (5, 2)), np.zeros(5)]), rng.uniform(-2, 2, (4, 3)) * [1, 1, 0.4]])
    return R, t, world


def special_case_2_scene(rng):
    R, t = rot_y(rng.uniform(-1, 1)), np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(5, 8)])
    world = np.array([[0, 1.0, 0], [0, -1.2, 0], [1.5, 0.4, 0], [-1.1, -0.7, 0], [0, 0.6, 1.3], [0.8, -0.9, -1.1], [-1.3, 0.5, 0.9]])
    return R, t, world


def test_special_case_1_closed_form_is_exact_and_agrees_with_the_general_solver(rng) -> None:
    intrinsics = Intrinsics(700, 730, 300, 260)
    for _ in range(10):
        R, t, world = ceiling_scene(rng, intrinsics)
        pixels, _ = project(intrinsics.K, R, t, world)
        closed = rotation_z_pose(world, pixels)
        assert rotation_angle_deg(closed.R, R) < EXACT_DEG and np.linalg.norm(closed.t - t) < 1e-8
        constrained = estimate_pose(world, pixels, motion='rotation_z')
        general = estimate_pose(world, pixels)
        assert_exact(constrained, R, t, intrinsics)
        assert rotation_angle_deg(constrained.R, general.R) < EXACT_DEG


def test_special_case_2_closed_form_is_exact_and_agrees_with_the_general_solver(rng) -> None:
    intrinsics = Intrinsics(700, 730, 300, 260)
    for _ in range(10):
        R, t, world = special_case_2_scene(rng)
        pixels, _ = project(intrinsics.K, R, t, world)
        closed = rotation_y_pose(world, pixels)
        assert rotation_angle_deg(closed.R, R) < 1e-7 and np.linalg.norm(closed.t - t) < 1e-7
        assert_exact(estimate_pose(world, pixels, motion='rotation_y'), R, t, intrinsics)
        assert rotation_angle_deg(estimate_pose(world, pixels).R, R) < EXACT_DEG


def test_special_case_layouts_name_what_is_missing(rng) -> None:
    p = random_problem(rng, 8)
    with pytest.raises(ValueError, match=r'needs >= 3 landmarks on the plane Z = 0 and >= 2 off it.*got 0 on and 8 off'):
        rotation_z_pose(p.world, p.pixels)
    with pytest.raises(ValueError, match='2 landmarks on the Y axis'):
        rotation_y_pose(p.world, p.pixels)


def test_planar_motion_is_exact_from_four_landmarks(rng) -> None:
    intrinsics = Intrinsics(650, 690, 330, 230)
    for _ in range(10):
        R = rot_y(rng.uniform(-3, 3))
        center = np.array([rng.uniform(-1, 1), 0.4, rng.uniform(-1, 1)])
        world = center + R.T @ np.array([0, 0, 7.0]) + rng.uniform(-2, 2, (4, 3))
        pixels, _ = project(intrinsics.K, R, -R @ center, world)
        estimate = estimate_pose(world, pixels, motion='planar', planar_height=0.4)
        assert_exact(estimate, R, -R @ center, intrinsics)
        # planar fixes height and tilt: those rows of the covariance are zero
        assert np.allclose(estimate.covariance[[1, 3, 5]], 0, atol=1e-12)


@pytest.mark.parametrize(('motion', 'option', 'n_needed'), [
    ('general', 'fx fy u0 v0', 5), ('general', 'f u0 v0', 5), ('general', 'f', 4),
    ('planar', 'fx fy u0 v0', 4), ('rotation_z', 'fx fy u0 v0', 4), ('rotation_y', 'f', 3),
])
def test_counting_condition_names_what_is_missing(rng, motion, option, n_needed) -> None:
    assert required_landmarks(motion, option) == n_needed
    p = random_problem(rng, n_needed - 1)
    with pytest.raises(ValueError, match=f'at least {n_needed} landmarks are needed'):
        estimate_pose(p.world, p.pixels, motion=motion, unknown_intrinsics=option,
                      principal_point=(320, 240) if option == 'f' else None)


def test_ransac_survives_thirty_percent_gross_outliers(rng) -> None:
    sigma, errors_clean, errors_outliers = 1.0, [], []
    for _ in range(20):
        p = random_problem(rng, 30, sigma=sigma)
        corrupted = p.pixels.copy()
        bad = rng.choice(30, size=9, replace=False)
        corrupted[bad] = rng.uniform([0, 0], [640, 480], size=(9, 2))
        clean = estimate_pose(p.world, p.pixels)
        robust = estimate_pose(p.world, corrupted, ransac_threshold_px=4 * sigma, rng=rng)
        far = np.linalg.norm(corrupted[bad] - p.true_pixels[bad], axis=1) > 4 * sigma
        assert not robust.inliers[bad[far]].any(), 'gross outliers are rejected'
        assert robust.inliers.sum() >= 30 - 9 - 2
        errors_clean.append(rotation_angle_deg(clean.R, p.R))
        errors_outliers.append(rotation_angle_deg(robust.R, p.R))
    # with the outliers gone, 21 of 30 points remain: the error grows about as sqrt(30/21) = 1.2
    assert np.median(errors_outliers) < 1.6 * np.median(errors_clean)


def test_invariant_covariance_matches_monte_carlo(rng) -> None:
    u = rng.uniform(0, 640, 12)
    sigma = 0.5
    s = invariant_set(u)
    samples = np.array([invariant_set_values(u + rng.normal(0, sigma, 12), s) for _ in range(20000)])
    empirical = np.cov(samples.T)
    predicted = invariant_covariance(s.observed, s.scale, sigma)
    # first order: agreement to a few percent at sigma / span ~ 1e-3; MC error ~ 1 / sqrt(20000) ~ 1%
    assert np.allclose(empirical, predicted, rtol=0.08, atol=0.05 * np.abs(predicted).max())
    W = s.whitening
    assert np.allclose(W.T @ W @ invariant_covariance(s.observed, s.scale), np.eye(10), atol=1e-10)


def invariant_set_values(u, reference):
    return (u[reference.base_i] - u[reference.others]) / (u[reference.base_i] - u[reference.base_k])


def test_covariance_is_honest_on_noisy_data(rng) -> None:
    """Mahalanobis distances of the pose errors follow chi^2(6) (mean 6) to within 25%."""
    d2 = []
    for _ in range(200):
        p = random_problem(rng, 20, sigma=1.0)
        e = estimate_pose(p.world, p.pixels)
        d = np.concatenate([e.camera_center - (-p.R.T @ p.t), rotvec_from_rotation(e.R.T @ p.R)])
        d2.append(d @ np.linalg.solve(e.covariance, d))
    # sample mean of 200 chi^2(6) draws: 6 +- 0.24 (1 sd); allow first-order optimism of 25%
    assert 5.0 < np.mean(d2) < 7.5
    assert abs(e.sigma_px - 1.0) < 0.4  # the residuals estimate the pixel noise


@pytest.mark.parametrize(('world', 'pixels', 'reason'), [
    (np.zeros((6, 2)), np.zeros((6, 2)), r'world_points must be \(n, 3\)'),
    (np.ones((6, 3)), np.zeros((5, 2)), r'pixels must be \(6, 2\)'),
])
def test_malformed_shapes_are_rejected(world, pixels, reason) -> None:
    with pytest.raises(InvalidInput, match=reason):
        estimate_pose(world, pixels)


def test_nan_duplicates_and_degenerate_geometry_are_rejected(rng) -> None:
    p = random_problem(rng, 8)
    bad = p.pixels.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InvalidInput, match=r'non-finite coordinates at landmarks \[3\]'):
        estimate_pose(p.world, bad)
    world = p.world.copy()
    world[5] = world[2]
    with pytest.raises(InvalidInput, match=r'duplicate landmarks: identical world points at indices \[2, 5\]'):
        estimate_pose(world, p.pixels)
    flat = p.world.copy()
    flat[:, 2] = 8.0
    pixels, _ = project(p.intrinsics.K, p.R, p.t, flat)
    with pytest.raises(Degenerate, match='coplanar'):
        estimate_pose(flat, pixels)
    # square pixels do not help: a plane's view fixes 2 of the intrinsics, not 3 (the planar tests)
    with pytest.raises(Degenerate, match=r'coplanar; one view of a plane .* 3 intrinsics \(9 unknowns\)'):
        estimate_pose(flat, pixels, unknown_intrinsics='f u0 v0')


def test_option_errors_are_clear(rng) -> None:
    p = random_problem(rng, 8)
    with pytest.raises(InvalidInput, match="needs principal_point"):
        estimate_pose(p.world, p.pixels, unknown_intrinsics='f')
    with pytest.raises(InvalidInput, match='principal_point is given'):
        estimate_pose(p.world, p.pixels, principal_point=(1, 2))
    with pytest.raises(InvalidInput, match='motion must be one of'):
        estimate_pose(p.world, p.pixels, motion='helicopter')
    with pytest.raises(InvalidInput, match='unknown_intrinsics must be one of'):
        estimate_pose(p.world, p.pixels, unknown_intrinsics='k1')


def test_a_bug_inside_the_fit_is_not_reported_as_no_solution(rng, monkeypatch) -> None:
    """Only the solver's own verdicts mean "this start failed"; any other ValueError is a bug and surfaces.

    The Python path (the compiled kernels return statuses, not exceptions).
    """
    import ici_localizer.pose as pose

    def broken(*_args, **_kwargs):
        raise ValueError('operands could not be broadcast together')

    p = random_problem(rng, 12, sigma=0.5)
    monkeypatch.setattr(pose, '_refine', broken)
    with pytest.raises(ValueError, match='operands could not be broadcast'):
        estimate_pose(p.world, p.pixels, compiled=False)
    monkeypatch.undo()
    monkeypatch.setattr(pose, 'solve_p5_zero_skew', broken)  # inside RANSAC
    with pytest.raises(ValueError, match='operands could not be broadcast'):
        estimate_pose(p.world, p.pixels, ransac_threshold_px=2.0, rng=0, compiled=False)


def test_absurd_pixel_values_are_invalid_input_not_degenerate_geometry(rng) -> None:
    p = random_problem(rng, 8)
    corrupt = p.pixels.copy()
    corrupt[2, 0] = 1e30  # a corrupt float, which the DLT used to call coplanar
    with pytest.raises(InvalidInput, match=r'beyond 1e\+06 px .* at landmarks \[2\]'):
        estimate_pose(p.world, corrupt)
