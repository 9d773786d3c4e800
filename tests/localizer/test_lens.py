"""Pose through a real lens: a known distortion held, radial terms estimated, and never a confident pinhole.

Noise-free frames must come out exact (to the fit's convergence, ~1e-8 relative). Under noise each
published pose is judged by its own covariance: the camera centre's d^2 is chi-square(3), whose
0.1 % point is 16.3; over N frames we require the mean below 4.5 (at most ~20 % optimistic in sigma)
and every value below 25, as the TF tests do.
"""

from __future__ import annotations

import numpy as np
import pytest
from localizer_problems import lens_problem

from ici_geometry import Camera, CameraKnowledge, Distortion, Intrinsics, rotation_angle_deg
from ici_geometry.errors import NoSolution
from ici_localizer import estimate_pose
from ici_localizer.frames import LocalizerSettings, localize_frame
from ici_localizer.lens import lens_evidence
from ici_msgs_shim import LandmarkMap

WEBCAM = Distortion('plumb_bob', (-0.28, 0.1))  # chessboard_right's lens, radial part
FOUR = frozenset({'fx', 'fy', 'u0', 'v0'})
START = Camera(Intrinsics(500.0, 500.0, 319.5, 239.5))  # what a solver is told before it estimates


def centre_d2(estimate, problem) -> float:
    error = estimate.camera_center - (-problem.R.T @ problem.t)
    return float(error @ np.linalg.solve(estimate.covariance[:3, :3], error))


def test_a_known_lens_gives_the_exact_pose_from_noise_free_pixels() -> None:
    problem = lens_problem(np.random.default_rng(0), 60, WEBCAM)
    for free in (FOUR, frozenset()):  # intrinsics unknown (solved with the lens), or known too
        camera = Camera(problem.intrinsics if not free else START.intrinsics, WEBCAM)
        estimate = estimate_pose(problem.world, problem.pixels, camera=CameraKnowledge(camera, free))
        assert rotation_angle_deg(estimate.R, problem.R) < 1e-6
        assert estimate.fx == pytest.approx(problem.intrinsics.fx, rel=1e-8)
        assert estimate.distortion == WEBCAM and estimate.free_distortion == ()


def test_estimated_radial_terms_are_exact_from_noise_free_pixels() -> None:
    problem = lens_problem(np.random.default_rng(1), 80, WEBCAM)
    estimate = estimate_pose(problem.world, problem.pixels, camera=CameraKnowledge(START, FOUR | {'k1', 'k2'}))
    assert rotation_angle_deg(estimate.R, problem.R) < 1e-6
    assert [estimate.fx, estimate.fy, estimate.u0, estimate.v0] == pytest.approx(
        [problem.intrinsics.fx, problem.intrinsics.fy, problem.intrinsics.u0, problem.intrinsics.v0], rel=1e-8)
    assert estimate.distortion.get('k1') == pytest.approx(-0.28, abs=1e-8)
    assert estimate.distortion.get('k2') == pytest.approx(0.1, abs=1e-7)
    assert estimate.free_distortion == ('k1', 'k2')


def test_with_ransac_the_lens_fit_takes_back_the_image_corners_and_refuses_the_outliers() -> None:
    """A pinhole consensus at 3 px misses the corners of a webcam lens (tens of px off): the lens fit
    classifies every landmark again, keeps the corners and only the planted outliers are left out."""
    rng = np.random.default_rng(2)
    problem = lens_problem(rng, 120, WEBCAM, sigma=0.5)
    pixels = problem.pixels.copy()
    outliers = rng.choice(120, 15, replace=False)
    pixels[outliers] += rng.uniform(30, 80, (15, 2)) * rng.choice([-1, 1], (15, 2))
    pinhole = estimate_pose(problem.world, pixels, ransac_threshold_px=3.0, rng=0)
    lens = estimate_pose(problem.world, pixels, ransac_threshold_px=3.0, rng=0,
                         camera=CameraKnowledge(START, FOUR | {'k1', 'k2'}))
    planted = np.zeros(120, dtype=bool)
    planted[outliers] = True
    assert pinhole.inliers.sum() < 105  # the pinhole lost good corners
    assert np.array_equal(lens.inliers, ~planted)
    assert centre_d2(lens, problem) < 16.3


@pytest.mark.parametrize('lens', [Distortion('plumb_bob', (-0.05,)), WEBCAM, Distortion('plumb_bob', (0.1, -0.01))])
def test_published_poses_through_an_unknown_lens_are_covered_by_their_covariance(lens: Distortion) -> None:
    """distortion 'auto' (the default): 40 frames, 20-200 landmarks, 0.5 px noise. The pinhole (before
    this) published every one of them with d^2 medians of 12-55."""
    rng = np.random.default_rng(3)
    settings = LocalizerSettings(pixel_noise_px=0.5, image_size=(640, 480))
    values = []
    for _ in range(40):
        problem = lens_problem(rng, int(rng.integers(20, 200)), lens, sigma=0.5)
        ids = np.arange(len(problem.world), dtype=np.uint32)
        outcome = localize_frame(ids, problem.pixels, LandmarkMap('map', ids, problem.world), settings)
        assert outcome.category == 'pose', outcome.reason
        assert outcome.estimate.free_distortion == ('k1', 'k2')  # the lens was detected and estimated
        values.append(centre_d2(outcome.estimate, problem))
    assert np.mean(values) < 4.5 and np.max(values) < 25.0, values


def test_distortion_none_refuses_a_frame_a_lens_explains_with_the_reason() -> None:
    rng = np.random.default_rng(4)
    problem = lens_problem(rng, 100, Distortion('plumb_bob', (-0.05,)), sigma=0.5)
    ids = np.arange(100, dtype=np.uint32)
    outcome = localize_frame(ids, problem.pixels, LandmarkMap('map', ids, problem.world),
                             LocalizerSettings(pixel_noise_px=0.5, distortion='none'))
    assert outcome.category == 'lens_distortion' and outcome.estimate is None
    assert 'k1 -0.0' in outcome.reason and 'set distortion to auto or estimate' in outcome.reason


def test_the_lens_test_rarely_refutes_a_pinhole() -> None:
    """On ideal pinhole frames the statistic is chi-square(2): at 1e-3, 300 frames give about 0.3 false
    refutations; more than 3 has a Poisson probability below 4e-4."""
    rng = np.random.default_rng(5)
    refuted = 0
    statistics = []
    for _ in range(300):
        problem = lens_problem(rng, int(rng.integers(20, 200)), Distortion.none(), sigma=0.5)
        estimate = estimate_pose(problem.world, problem.pixels)
        evidence = lens_evidence(problem.world, problem.pixels, estimate, CameraKnowledge(START, FOUR), 0.5)
        refuted += evidence.refutes_pinhole
        statistics.append(evidence.statistic)
    assert refuted <= 3
    assert 1.5 < np.mean(statistics) < 2.5  # chi-square(2) has mean 2: the score test is calibrated


def test_a_known_lens_calibrated_at_another_focal_length_is_not_held() -> None:
    """A zoom lens's distortion changes with its focal length: D calibrated at 500 px does not hold at 800 px,
    so the radial terms are estimated (and the pose stays honest)."""
    problem = lens_problem(np.random.default_rng(6), 150, Distortion('plumb_bob', (-0.05,)), sigma=0.5, focal=800.0)
    ids = np.arange(150, dtype=np.uint32)
    settings = LocalizerSettings(pixel_noise_px=0.5, lens=WEBCAM, lens_focal_px=500.0)
    outcome = localize_frame(ids, problem.pixels, LandmarkMap('map', ids, problem.world), settings)
    assert outcome.category == 'pose' and outcome.estimate.free_distortion == ('k1', 'k2')
    assert centre_d2(outcome.estimate, problem) < 16.3
    held = localize_frame(ids, problem.pixels, LandmarkMap('map', ids, problem.world),
                          LocalizerSettings(pixel_noise_px=0.5, lens=Distortion('plumb_bob', (-0.05,)), lens_focal_px=800.0))
    assert held.category == 'pose' and held.estimate.distortion.get('k1') == -0.05 and held.estimate.free_distortion == ()


def test_landmarks_beyond_a_known_lens_fold_are_no_solution() -> None:
    """k1 = -0.6 folds at r = 0.75: a frame of landmarks out at r ~ 0.9 cannot be seen through it."""
    lens = Distortion('plumb_bob', (-0.6,))
    rng = np.random.default_rng(7)
    world = np.column_stack([rng.uniform(-1, 1, 30) + 5.5 * np.sign(rng.uniform(-1, 1, 30)), rng.uniform(-1, 1, 30),
                             np.full(30, 6.0)])
    pixels = Camera(START.intrinsics).project(world)  # far out: no lens of this model maps them here
    with pytest.raises(NoSolution):
        estimate_pose(world, pixels, camera=CameraKnowledge(Camera(START.intrinsics, lens), frozenset()))
