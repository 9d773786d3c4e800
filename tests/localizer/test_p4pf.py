"""The 4-point pose and focal length solver (P4Pf) and the three-quadric intersection beneath it.

Noise-free scenes must be recovered to rounding. The tolerance, 1e-6 (degrees,
relative focal length, relative translation), is the solver's conditioning
times machine epsilon with a wide margin: over 3000 scenes of the benchmark's
distribution the worst error was 3.5e-9 and the median 2e-13.
"""

from __future__ import annotations

import numpy as np
import pytest

from ici_geometry import Degenerate, InvalidInput, rotation_angle_deg
from ici_geometry.ransac import RansacOptions
from ici_localizer import estimate_pose
from ici_localizer.intrinsics import intrinsics_model
from ici_localizer.motion import motion_model
from ici_localizer.p4pf import intersect_three_quadrics, solve_p4pf
from ici_localizer.pose import PoseRansacEstimator
from tests.helpers.localizer_problems import random_problem

EXACT = 1e-6


def _error(solution, problem) -> float:
    return max(rotation_angle_deg(solution.R, problem.R), abs(solution.intrinsics.fx / problem.intrinsics.fx - 1),
               float(np.linalg.norm(solution.t - problem.t) / np.linalg.norm(problem.t)))


@pytest.mark.parametrize('seed', range(200))
def test_p4pf_recovers_noise_free_scenes_first(seed) -> None:
    """The true camera is among the solutions, ranked first by the unused rotation constraint."""
    problem = random_problem(np.random.default_rng(seed), 4, square=True)
    pp = (problem.intrinsics.u0, problem.intrinsics.v0)
    solutions = solve_p4pf(problem.world, problem.pixels, pp)
    assert 1 <= len(solutions) <= 8
    assert _error(solutions[0], problem) < EXACT
    for solution in solutions:
        np.testing.assert_allclose(solution.R @ solution.R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(solution.R) > 0 and solution.intrinsics.fx > 0
        assert (solution.intrinsics.u0, solution.intrinsics.v0) == pp
        assert np.all(problem.world @ solution.R[2] + solution.t[2] > 0)


def test_three_quadrics_meet_where_they_were_made_to() -> None:
    """Quadrics built to vanish at a chosen point: it is found, and every root found satisfies all three."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        point = rng.normal(size=4)
        point /= np.linalg.norm(point)
        quadrics = []
        for _ in range(3):
            S = rng.normal(size=(4, 4))
            S = S + S.T
            S -= (point @ S @ point) * np.outer(point, point)  # now point^T S point = 0 (|point| = 1)
            quadrics.append(S)
        roots = intersect_three_quadrics(quadrics)
        assert len(roots) <= 8
        scale = max(np.abs(S).max() for S in quadrics)
        for root in roots:
            assert max(abs(root @ S @ root) for S in quadrics) < 1e-9 * scale
        assert min(min(np.linalg.norm(root - point), np.linalg.norm(root + point)) for root in roots) < 1e-8


def test_p4pf_refuses_what_it_cannot_solve() -> None:
    problem = random_problem(np.random.default_rng(0), 4, square=True)
    pp = (problem.intrinsics.u0, problem.intrinsics.v0)
    with pytest.raises(InvalidInput):
        solve_p4pf(problem.world[:3], problem.pixels[:3], pp)
    flat = problem.world.copy()
    flat[:, 2] = 7.0  # coplanar: the homography solver's case
    with pytest.raises(Degenerate, match='coplanar'):
        solve_p4pf(flat, problem.pixels, pp)
    at_centre = problem.pixels.copy()
    at_centre[2] = pp  # one image direction undefined
    with pytest.raises(Degenerate, match='principal point'):
        solve_p4pf(problem.world, at_centre, pp)


def test_estimate_pose_with_focal_only_solves_four_landmarks_and_samples_four() -> None:
    """n = 4 is the counting minimum for 'f' (8 measurements, 7 unknowns); RANSAC draws 4-point samples."""
    problem = random_problem(np.random.default_rng(11), 4, square=True)
    pp = (problem.intrinsics.u0, problem.intrinsics.v0)
    estimate = estimate_pose(problem.world, problem.pixels, unknown_intrinsics='f', principal_point=pp)
    assert rotation_angle_deg(estimate.R, problem.R) < EXACT and abs(estimate.fx / problem.intrinsics.fx - 1) < EXACT

    rng = np.random.default_rng(12)
    problem = random_problem(rng, 40, sigma=0.5, square=True)
    pp = (problem.intrinsics.u0, problem.intrinsics.v0)
    pixels = problem.pixels.copy()
    outliers = rng.choice(40, 12, replace=False)
    pixels[outliers] += rng.uniform(30, 80, (12, 2)) * rng.choice([-1, 1], (12, 2))
    estimate = estimate_pose(problem.world, pixels, unknown_intrinsics='f', principal_point=pp,
                             ransac=RansacOptions(threshold=3.0), rng=np.random.default_rng(1))
    assert estimate.ransac.iterations >= 1 and estimate.ransac.inliers == 28
    estimator = PoseRansacEstimator(motion_model('general'), intrinsics_model('f', pp), problem.world, pixels)
    assert estimator.sample_size == 4
    expected = np.ones(40, dtype=bool)
    expected[outliers] = False
    np.testing.assert_array_equal(estimate.inliers, expected)
    with pytest.raises(InvalidInput, match='RansacOptions'):
        estimate_pose(problem.world, pixels, unknown_intrinsics='f', principal_point=pp, ransac=True)
    # 0.5 px noise on 28 landmarks 6-10 m away: the rotation is good to a few hundredths of a degree
    assert rotation_angle_deg(estimate.R, problem.R) < 0.2 and abs(estimate.fx / problem.intrinsics.fx - 1) < 0.02
