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

from ici_geometry import Camera, CameraKnowledge, Distortion, Intrinsics, rotation_angle_deg, rotation_from_rotvec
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


def test_a_principal_point_known_only_roughly_widens_the_covariance_to_cover_its_error() -> None:
    """A camera whose principal point is 10.5 px off the image centre, posed with only f estimated and
    the principal point assumed at the centre (what a planar target forces: chessboard_right's is 9 px
    off). Held exactly, the covariance ignores the assumption and misses the error; held with
    known_std 12.8 px (2 % of the image width) it enters the covariance to first order and covers it.
    40 frames, 20-200 landmarks 4-8 m ahead, 0.5 px noise: measured 36 of 40 beyond the 0.1 % limit
    (16.3) when held exactly, none when held with its std (the limit allows 1 in 1000)."""
    from ici_geometry.scene import visible_observations

    rng = np.random.default_rng(7)
    truth = Intrinsics(500.0, 500.0, 330.0, 250.0)
    assumed = Camera(Intrinsics(500.0, 500.0, 319.5, 239.5))
    exact = CameraKnowledge(assumed, frozenset({'f'}))
    rough = CameraKnowledge(assumed, frozenset({'f'}), known_std={'u0': 12.8, 'v0': 12.8})
    beyond = {'exact': 0, 'rough': 0}
    for _ in range(40):
        n = int(rng.integers(20, 200))
        R = rotation_from_rotvec(rng.normal(size=3) * 0.5)
        t = -R @ rng.normal(size=3)
        local = np.column_stack([rng.uniform(-4, 4, 8 * n), rng.uniform(-3, 3, 8 * n), rng.uniform(4, 8, 8 * n)])
        world = (local - t) @ R
        inside, pixels = visible_observations(truth, R, t, world, (640, 480))
        world, pixels = world[inside][:n], pixels[inside][:n] + rng.normal(0, 0.5, (min(n, int(inside.sum())), 2))
        centre = -R.T @ t
        for name, knowledge in (('exact', exact), ('rough', rough)):
            estimate = estimate_pose(world, pixels, camera=knowledge)
            error = estimate.camera_center - centre
            beyond[name] += float(error @ np.linalg.solve(estimate.covariance[:3, :3], error)) > 16.3
    assert beyond['exact'] >= 20  # the premise: an exactly held wrong principal point is confidently wrong
    assert beyond['rough'] <= 1


def test_known_std_first_order_matches_a_refit_with_the_held_value_moved() -> None:
    """The consider covariance rests on d theta = A d h: move the held u0 by 2 px, refit, and the pose
    moves as A predicts (to second order: 5 % of the move, at 2 px against a 500 px focal length)."""
    from ici_localizer.lens import held_parameter_covariance  # noqa: F401 - the function under test

    problem = lens_problem(np.random.default_rng(8), 80, WEBCAM)
    camera = Camera(problem.intrinsics, WEBCAM)
    base = estimate_pose(problem.world, problem.pixels, camera=CameraKnowledge(camera, frozenset({'f'})))
    k = problem.intrinsics
    moved = Camera(Intrinsics(k.fx, k.fy, k.u0 + 2.0, k.v0), WEBCAM)
    refit = estimate_pose(problem.world, problem.pixels, camera=CameraKnowledge(moved, frozenset({'f'})))
    one_px = estimate_pose(problem.world, problem.pixels, camera=CameraKnowledge(camera, frozenset({'f'}), known_std={'u0': 1.0}))
    # the added covariance is (A e_u0)(A e_u0)^T for a 1 px std: its centre block's square root along the move
    shift = refit.camera_center - base.camera_center
    added = one_px.covariance[:3, :3] - base.covariance[:3, :3]
    predicted_sq = float(shift @ added @ shift) / float(shift @ shift)  # (A e_u0 . direction)^2 per px^2
    assert np.sqrt(predicted_sq) * 2.0 == pytest.approx(np.linalg.norm(shift), rel=0.05)


def test_a_prior_on_the_intrinsics_makes_a_map_fit_between_free_and_known_intrinsics() -> None:
    """The knowledge's prior (names, mean, covariance) adds sigma W (x - mean) rows to the fit. A prior
    that says nothing (a 10^4 px std) leaves the maximum-likelihood fit; one that pins the intrinsics at
    the truth (0.001 px) gives the calibrated camera's pose and covariance, which four free intrinsics
    widen severalfold (the issue's 5-6x). Tolerances: both limits are exact up to the prior's residual
    weight, (sigma / prior std)^2 against the pixels' information, below 1e-4 here."""
    problem = lens_problem(np.random.default_rng(11), 60, WEBCAM, sigma=0.5)
    held = Camera(START.intrinsics, WEBCAM)
    names = ('fx', 'fy', 'u0', 'v0')
    truth = np.array([problem.intrinsics.fx, problem.intrinsics.fy, problem.intrinsics.u0, problem.intrinsics.v0])

    def fit(prior=None, free=FOUR, camera=held):
        return estimate_pose(problem.world, problem.pixels, prior_sigma_px=0.5,
                             camera=CameraKnowledge(camera, free, prior=prior))

    free = fit()
    loose = fit((names, truth + 3.0, np.eye(4) * 1e8))
    assert [loose.fx, loose.fy, loose.u0, loose.v0] == pytest.approx([free.fx, free.fy, free.u0, free.v0], abs=1e-3)
    known = fit(free=frozenset(), camera=Camera(problem.intrinsics, WEBCAM))
    pinned = fit((names, truth, np.eye(4) * 1e-6))
    rotation_std = np.sqrt(np.trace(known.covariance[3:, 3:]))
    assert np.radians(rotation_angle_deg(pinned.R, known.R)) < 0.01 * rotation_std
    assert np.trace(pinned.covariance) == pytest.approx(np.trace(known.covariance), rel=0.01)
    assert np.trace(free.covariance) > 3 * np.trace(known.covariance)


def test_a_prior_needs_a_positive_definite_covariance() -> None:
    problem = lens_problem(np.random.default_rng(12), 30, WEBCAM)
    knowledge = CameraKnowledge(Camera(START.intrinsics, WEBCAM), FOUR, prior=(('fx', 'fy'), [500.0, 500.0], np.zeros((2, 2))))
    with pytest.raises(ValueError, match='positive-definite'):
        estimate_pose(problem.world, problem.pixels, camera=knowledge)


def test_a_priors_weight_follows_the_noise_the_pixels_show_not_the_guess() -> None:
    """The prior's rows are sigma W (x - mean): weighted by a guessed 1 px on 0.2 px pixels, the prior
    would count 25x too much. The fit refits under the pixels' own noise estimate, so the guess does not
    matter: the same pose and covariance with prior_sigma_px 1.0 as with 0.2 (the truth), to the spread
    of that estimate (60 landmarks: its relative std is 1/sqrt(2 x 60 - 10), 10 %; measured within 1 %)."""
    problem = lens_problem(np.random.default_rng(13), 60, WEBCAM, sigma=0.2)
    names = ('fx', 'fy', 'u0', 'v0')
    truth = np.array([problem.intrinsics.fx, problem.intrinsics.fy, problem.intrinsics.u0, problem.intrinsics.v0])
    knowledge = CameraKnowledge(Camera(START.intrinsics, WEBCAM), FOUR, prior=(names, truth + [4, -4, 3, -3],
                                                                               np.diag([25.0, 25.0, 16.0, 16.0])))
    guessed, right = (estimate_pose(problem.world, problem.pixels, prior_sigma_px=s, camera=knowledge) for s in (1.0, 0.2))
    assert np.trace(guessed.covariance) == pytest.approx(np.trace(right.covariance), rel=0.1)
    assert guessed.fx == pytest.approx(right.fx, abs=0.1 * np.sqrt(25.0))
