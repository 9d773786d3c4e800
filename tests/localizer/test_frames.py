"""localize_frame: every way a frame can fail ends as a counted category with the reason; bugs surface."""

from __future__ import annotations

import numpy as np
import pytest
from localizer_problems import random_problem

from ici_geometry import project
from ici_localizer.frames import LocalizerSettings, localize_frame
from ici_msgs_shim import LandmarkMap


def frame_of(problem):
    ids = np.arange(len(problem.world), dtype=np.uint32)
    return ids, LandmarkMap.create('map', ids, problem.world)


def test_a_good_frame_gives_a_pose() -> None:
    p = random_problem(np.random.default_rng(0), 20, sigma=0.5)
    ids, landmark_map = frame_of(p)
    outcome = localize_frame(ids, p.pixels, landmark_map, LocalizerSettings())
    assert outcome.category == 'pose' and outcome.estimate is not None and outcome.known == 20


def test_the_solvers_verdicts_are_counted_by_kind() -> None:
    rng = np.random.default_rng(1)
    p = random_problem(rng, 20, sigma=0.5)
    ids, landmark_map = frame_of(p)
    settings = LocalizerSettings()

    twin = p.pixels.copy()
    twin[7] = twin[3]  # two landmarks on one pixel: malformed input
    outcome = localize_frame(ids, twin, landmark_map, settings)
    assert outcome.category == 'invalid_input' and 'duplicate landmarks' in outcome.reason

    flat_world = p.world.copy()
    flat_world[:, 2] = p.world[0, 2]  # a plane seen once cannot fix a pose and four intrinsics
    flat_pixels, _ = project(p.intrinsics.K, p.R, p.t, flat_world)
    outcome = localize_frame(ids, flat_pixels, LandmarkMap.create('map', ids, flat_world), settings)
    assert outcome.category == 'degenerate' and 'coplanar' in outcome.reason

    # pixels that belong to no camera, with a threshold nothing but a minimal sample meets
    garbage = rng.uniform([0, 0], [640, 480], size=p.pixels.shape)
    outcome = localize_frame(ids, garbage, landmark_map, LocalizerSettings(ransac_threshold_px=1e-3), rng)
    assert outcome.category == 'no_solution' and 'RANSAC found no consistent set' in outcome.reason


def test_a_bug_in_the_solver_propagates_instead_of_being_counted(monkeypatch) -> None:
    import ici_localizer.frames as frames

    def broken(*_args, **_kwargs):
        raise ValueError('operands could not be broadcast together')

    p = random_problem(np.random.default_rng(2), 20, sigma=0.5)
    ids, landmark_map = frame_of(p)
    monkeypatch.setattr(frames, 'estimate_pose', broken)
    with pytest.raises(ValueError, match='operands could not be broadcast'):
        localize_frame(ids, p.pixels, landmark_map, LocalizerSettings())


@pytest.mark.parametrize('n', [12, 50, 300])
def test_garbage_frames_never_become_poses(n) -> None:
    """Random pixels and real pixels shuffled among mapped ids: 20 frames of each, with and without RANSAC.

    RANSAC alone finds a consensus of 6 in 300 random pixels (a 5-point sample and a chance inlier);
    the inlier count and ratio, the noise test and the plausibility of the intrinsics must refuse them all.
    """
    rng = np.random.default_rng(n)
    for ransac in (None, 3.0):
        settings = LocalizerSettings(ransac_threshold_px=ransac, image_size=(640, 480))
        outcomes = []
        for _ in range(20):
            p = random_problem(rng, n, sigma=0.5)
            ids, landmark_map = frame_of(p)
            random_pixels = rng.uniform([0, 0], [640, 480], size=p.pixels.shape)
            shuffled = p.pixels[rng.permutation(n)]
            outcomes += [localize_frame(ids, px, landmark_map, settings, rng) for px in (random_pixels, shuffled)]
        assert [o.category for o in outcomes if o.estimate is not None] == [], ransac


def test_outliers_are_a_poor_fit_without_ransac_and_removed_with_it() -> None:
    rng = np.random.default_rng(7)
    p = random_problem(rng, 100, sigma=0.5)
    ids, landmark_map = frame_of(p)
    corrupted = p.pixels.copy()
    corrupted[:15] += rng.uniform(20, 40, size=(15, 2))
    plain = localize_frame(ids, corrupted, landmark_map, LocalizerSettings())
    assert plain.category == 'poor_fit' and 'more than pixel_noise_px 1 explains' in plain.reason
    robust = localize_frame(ids, corrupted, landmark_map, LocalizerSettings(ransac_threshold_px=3.0), rng)
    assert robust.category == 'pose' and not robust.estimate.inliers[:15].any() and robust.estimate.inliers[15:].all()
    strict = localize_frame(ids, corrupted, landmark_map, LocalizerSettings(ransac_threshold_px=3.0, min_inlier_ratio=0.9), rng)
    assert strict.category == 'too_few_inliers' and '85 of 100 landmarks are inliers (85%' in strict.reason


def test_the_noise_test_rejects_about_one_good_frame_in_a_thousand() -> None:
    """Its false-alarm rate is its significance: 400 clean frames at the stated noise, none or a few rejected."""
    rng = np.random.default_rng(8)
    rejected = 0
    for _ in range(400):
        p = random_problem(rng, 12, sigma=1.0)
        ids, landmark_map = frame_of(p)
        rejected += localize_frame(ids, p.pixels, landmark_map, LocalizerSettings()).category == 'poor_fit'
    assert rejected <= 4  # expected 0.4; P(> 4) < 1e-4 for a binomial(400, 1e-3)


def test_intrinsics_no_camera_has_are_refused_when_the_image_size_is_known() -> None:
    rng = np.random.default_rng(9)
    p = random_problem(rng, 20, sigma=0.5)
    ids, landmark_map = frame_of(p)
    tiny = LocalizerSettings(image_size=(20, 15))  # a 500-1200 px focal length is 25-60 sizes of a 20 px image
    outcome = localize_frame(ids, p.pixels, landmark_map, tiny)
    assert outcome.category == 'implausible_intrinsics' and 'for a 20x15 image' in outcome.reason


def test_an_incomplete_combination_is_a_counted_rejection_until_completed() -> None:
    from ici_geometry import InvalidInput

    p = random_problem(np.random.default_rng(10), 20, sigma=0.5, square=True)
    ids, landmark_map = frame_of(p)
    waiting = LocalizerSettings(unknown_intrinsics='f').validate(complete=False)
    outcome = localize_frame(ids, p.pixels, landmark_map, waiting)
    assert outcome.category == 'settings' and 'needs principal_point' in outcome.reason
    with pytest.raises(InvalidInput, match='needs principal_point'):
        waiting.validate()
    with pytest.raises(InvalidInput, match='principal_point must be two finite numbers'):
        LocalizerSettings(unknown_intrinsics='f', principal_point=(float('nan'), 1.0)).validate()
    complete = LocalizerSettings(unknown_intrinsics='f', principal_point=(p.intrinsics.u0, p.intrinsics.v0))
    assert localize_frame(ids, p.pixels, landmark_map, complete).category == 'pose'


def test_published_covariances_match_the_errors_with_outliers_present() -> None:
    """The synthetic zoom sequence (0.5 px noise) with 20 % of the tracks 10-50 px off, RANSAC at 3 px.

    As in the node's test on the clean bag, each pose error is judged by its own covariance: d^2 is
    chi-square(6) (mean 6); the mean over 60 frames below 9 (the covariance at most ~20 % optimistic
    in sigma) and every d^2 below 40 (p ~ 1e-6 for a correct covariance).
    """
    from ici_geometry import rotvec_from_rotation
    from ici_geometry.scene import zoom_sequence

    rng = np.random.default_rng(11)
    sequence = zoom_sequence(seed=5, n_frames=60, noise_px=0.5)
    landmark_map = LandmarkMap.create('map', sequence.landmark_ids, sequence.landmarks)
    settings = LocalizerSettings(ransac_threshold_px=3.0, pixel_noise_px=0.5, image_size=sequence.image_size)
    d2 = []
    for frame in sequence.frames:
        pixels = frame.pixels.copy()
        bad = rng.random(len(pixels)) < 0.2
        pixels[bad] += rng.uniform(10, 50, size=(int(bad.sum()), 2)) * rng.choice([-1, 1], size=(int(bad.sum()), 2))
        outcome = localize_frame(frame.ids, pixels, landmark_map, settings, rng)
        assert outcome.category == 'pose', outcome.reason
        e = outcome.estimate
        assert not e.inliers[bad].any()
        d = np.concatenate([e.camera_center - (-frame.R.T @ frame.t), rotvec_from_rotation(e.R.T @ frame.R)])
        d2.append(d @ np.linalg.solve(e.covariance, d))
    assert np.mean(d2) < 9.0 and np.max(d2) < 40.0, f'mean d2 {np.mean(d2):.1f}, max {np.max(d2):.1f}'
