"""Adaptive intrinsics (ici_localizer.adaptive): a still lens fused over frames, a zoom detected and followed.

Scenes: ici_geometry.scene.zoom_sequence with the jitters and drifts off (a still lens, fx 700 px,
fy = 1.03 fx) or a focal profile that holds, zooms 2 % a frame for 15 frames and holds again; 0.5 px.
Tolerances: the change test's false-alarm rate is 1e-4 per frame (90 frames: below 1 % for any alarm);
a 2 % step is 7-20 of the per-frame focal std at 300 landmarks but only 5 of a breathing lens's
jitter, so it is caught within two frames. The fused poses' centre d^2 is
chi-square(3): over 40 frames its mean is 3 +- 0.4, so [2, 4] holds unless the covariance is off by
a third.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ici_geometry import rotation_angle_deg
from ici_geometry.errors import InvalidInput, NoSolution
from ici_geometry.scene import zoom_sequence
from ici_localizer.adaptive import (
    MAP_STEP_TOLERANCE,
    AdaptiveOptions,
    IntrinsicsTracker,
    linearize_frame,
    localize_adaptive,
    map_fit,
)
from ici_localizer.frames import LocalizerSettings, localize_frame
from ici_localizer.intrinsics import intrinsics_model
from ici_localizer.residuals import reprojection_residuals
from ici_msgs_shim import LandmarkMap

SETTINGS = LocalizerSettings(pixel_noise_px=0.5, image_size=(640, 480))


def sequence(profile, n_landmarks: int = 300, frames: int = 90, seed: int = 5):
    return zoom_sequence(seed=seed, n_frames=frames, n_landmarks=n_landmarks, noise_px=0.5, focus_jitter=0.0,
                         principal_drift_px=0.0, principal_jitter_px=0.0, focal_profile=profile)


def still(s):
    return np.full_like(s, 700.0)


def step(s):  # 90 frames: hold 0-30, zoom 2 % a frame on 31-45, hold
    k = np.arange(len(s))
    return 700.0 * 1.02 ** np.clip(k - 30, 0, 15)


def run(seq, mode: str):
    landmark_map = LandmarkMap('map', seq.landmark_ids, seq.landmarks)
    tracker = IntrinsicsTracker(AdaptiveOptions(mode=mode))
    rows = []
    for frame in seq.frames:
        estimate = localize_adaptive(frame.ids, frame.pixels, landmark_map, SETTINGS, tracker, stamp_ns=frame.stamp_ns).estimate
        error = estimate.camera_center - (-frame.R.T @ frame.t)
        rows.append((rotation_angle_deg(estimate.R, frame.R), float(error @ np.linalg.solve(estimate.covariance[:3, :3], error)),
                     tracker.changes))
    return np.array(rows), tracker


def test_a_still_lens_is_fused_into_a_better_pose_with_an_honest_covariance_and_no_false_change() -> None:
    seq = sequence(still)
    per_frame, _ = run(seq, 'per_frame')
    adaptive, tracker = run(seq, 'adaptive')
    assert tracker.changes == 0 and tracker.state_name == 'holding'
    settled = slice(20, 60)
    # measured 0.018-0.025 deg against 0.067-0.082 per frame (the true-K oracle: 0.014-0.020)
    assert np.median(adaptive[settled, 0]) < 0.5 * np.median(per_frame[settled, 0])
    assert 2.0 <= np.mean(adaptive[settled, 1]) <= 4.0
    assert np.sum(adaptive[:, 1] > 16.27) <= 1  # chi^2(3) 0.1 %: 0.09 expected in 90 frames
    truth = np.array([700.0, 721.0, 319.5, 239.5])
    assert np.all(np.abs(tracker.mean - truth) < 5 * np.sqrt(np.diag(tracker.covariance))), (tracker.mean, tracker.covariance)


def test_a_zoom_is_detected_on_its_first_frame_followed_and_its_end_detected_too() -> None:
    seq = sequence(step)
    adaptive, tracker = run(seq, 'adaptive')
    changes = adaptive[:, 2]
    # a 2 % step is 5 of a breathing lens's jitter (0.4 %) along the focal length: its first frame may pass as
    # breathing (measured d^2 15.7 against 23.5; the pixels then outweigh the prior's focal length), the next
    # cannot (52.6). The same for the first held frame.
    assert changes[30] == 0 and changes[32] == 1  # within two frames of the zoom's start
    assert changes[45] == 1  # the filter learned the zoom's rate and followed it
    assert changes[47] == 2 and changes[-1] == 2  # within two held frames the zoom's continuation is refuted
    assert tracker.state_name == 'holding' and tracker.fused == 90 - int(np.argmax(changes == 2))
    assert abs(tracker.mean[0] - 700.0 * 1.02**15) < 5 * np.sqrt(tracker.covariance[0, 0])


def test_fixed_mode_never_restarts_and_per_frame_is_localize_frame() -> None:
    seq = sequence(step, frames=40)
    _, tracker = run(seq, 'fixed')
    assert tracker.changes == 0
    landmark_map = LandmarkMap('map', seq.landmark_ids, seq.landmarks)
    frame = seq.frames[3]
    tracker = IntrinsicsTracker(AdaptiveOptions(mode='per_frame'))
    ours = localize_adaptive(frame.ids, frame.pixels, landmark_map, SETTINGS, tracker).estimate
    theirs = localize_frame(frame.ids, frame.pixels, landmark_map, SETTINGS).estimate
    np.testing.assert_allclose(ours.R, theirs.R, atol=1e-12)
    assert tracker.mean is None


def test_options_are_validated() -> None:
    with pytest.raises(InvalidInput, match='intrinsics mode'):
        AdaptiveOptions(mode='sometimes')
    with pytest.raises(InvalidInput, match='change_significance'):
        AdaptiveOptions(change_significance=0.0)


def test_the_zoom_filters_prediction_jacobian_matches_finite_differences() -> None:
    from ici_localizer.adaptive import IntrinsicsFilter

    state = np.array([812.0, 840.0, 321.0, 236.0, 0.013, 0.07, -0.04])
    f = IntrinsicsFilter(0.0, 0.0, state=state, covariance=np.eye(7))
    _, propagated = f.predict()  # F I F^T with no drift

    def mean(x):
        return IntrinsicsFilter(0.0, 0.0, state=x, covariance=np.eye(7)).predict()[0]

    h = 1e-6 * np.maximum(np.abs(state), 1.0)
    F = np.column_stack([(mean(state + h[j] * np.eye(7)[j]) - mean(state - h[j] * np.eye(7)[j])) / (2 * h[j])
                         for j in range(7)])
    np.testing.assert_allclose(propagated, F @ F.T, rtol=1e-7, atol=1e-6)


def test_a_steady_zoom_with_a_moving_principal_point_is_followed_by_the_zooming_model() -> None:
    # 600 -> 1100 px over 90 frames (0.68 % a frame), the principal point moving 6 px along it: the
    # zooming model (rate, principal-point velocity) predicts it; measured 0.026-0.027 deg settled against
    # 0.080-0.097 per frame (seeds 2, 3). The frames share the fused prior's error, so their d^2 are
    # correlated and the mean over 70 frames spreads more than independent draws' (measured 2.2 and 3.6)
    seq = zoom_sequence(seed=2, n_frames=90, n_landmarks=300, noise_px=0.5, focus_jitter=0.0, principal_jitter_px=0.0)
    per_frame, _ = run(seq, 'per_frame')
    adaptive, tracker = run(seq, 'adaptive')
    assert tracker.changes == 0 and tracker.state_name.startswith('zooming')
    rate_std = np.sqrt(tracker.chosen.covariance[4, 4])  # measured 3.3e-4, the error 1.3e-4
    assert abs(tracker.rate - ((1100 / 600) ** (1 / 89) - 1)) < 5 * rate_std
    settled = slice(20, 90)
    assert np.median(adaptive[settled, 0]) < 0.5 * np.median(per_frame[settled, 0])
    assert 1.5 <= np.mean(adaptive[settled, 1]) <= 4.5
    assert np.sum(adaptive[:, 1] > 16.27) <= 1


def test_a_breathing_lens_predicts_each_frame_with_its_jitter() -> None:
    from ici_localizer.adaptive import IntrinsicsFilter

    f = IntrinsicsFilter(0.0, 0.0, focal_jitter=0.004, centre_jitter_px=0.5)
    k, C = np.array([800.0, 824.0, 320.0, 240.0]), np.diag([4.0, 4.0, 9.0, 9.0])
    f.restart(k, C)
    x, P = f.predict()
    J = np.diag([0.0, 0.0, 0.25, 0.25])
    J[:2, :2] = 0.004**2 * np.outer([800.0, 824.0], [800.0, 824.0])  # a focal-length scale: fx, fy together
    np.testing.assert_allclose(f.frame_prior(x, P), C + 2 * J, rtol=1e-12)  # the trend's (C + J) and this frame's J


def test_the_prior_fades_only_on_a_significant_excess() -> None:
    tracker = IntrinsicsTracker(AdaptiveOptions())
    tracker.recent = [7.0, 2.0, 6.5, 3.0, 5.0]  # mean 4.7: an ordinary draw of five chi-square(4)
    assert tracker.fading() == 1.0
    tracker.recent = [14.0, 11.0, 16.0, 9.0, 12.0]  # sum 62 beyond chi-square(20)'s 1 % quantile 37.6
    assert tracker.fading() == pytest.approx(62.0 / 20.0)


def test_a_calibration_seeds_the_estimate_is_fused_when_it_agrees_and_left_out_when_refuted() -> None:
    seq = sequence(still, frames=30)
    truth = np.array([700.0, 721.0, 319.5, 239.5])
    calibration_cov = np.diag([3.5**2, 3.6**2, 3.0**2, 3.0**2])  # 0.5 % and 3 px, a self-calibration's std
    landmark_map = LandmarkMap('map', seq.landmark_ids, seq.landmarks)
    tracker = IntrinsicsTracker(AdaptiveOptions())
    assert tracker.absorb_calibration(truth + [2.0, 2.0, -1.5, 1.0], calibration_cov) == 'seeded'
    first = localize_adaptive(seq.frames[0].ids, seq.frames[0].pixels, landmark_map, SETTINGS, tracker).estimate
    per_frame = localize_frame(seq.frames[0].ids, seq.frames[0].pixels, landmark_map, SETTINGS).estimate
    assert tracker.changes == 0 and tracker.fused == 1  # the first frame is fitted under the calibration
    # the calibration's std is near what one frame of 300 landmarks says: measured 0.87 of the trace
    assert np.trace(first.covariance[:3, :3]) < 0.95 * np.trace(per_frame.covariance[:3, :3])
    for frame in seq.frames[1:]:
        localize_adaptive(frame.ids, frame.pixels, landmark_map, SETTINGS, tracker)
    # a calibration of the same lens (within its std) is fused; one of a zoom 5 % away is refused
    assert tracker.absorb_calibration(truth - [3.0, 3.0, 2.0, -2.0], calibration_cov) == 'fused'
    before = tracker.mean.copy()
    assert tracker.absorb_calibration(truth * [1.05, 1.05, 1.0, 1.0], calibration_cov) == 'refuted'
    np.testing.assert_allclose(tracker.mean, before, rtol=0, atol=1e-9)
    # seeded with a calibration of another zoom: only the zooming model (its rate may be 5 % a frame) predicts
    # the first frame, so it is fitted with the calibration's principal point but its own focal length
    tracker = IntrinsicsTracker(AdaptiveOptions())
    tracker.absorb_calibration(truth * [1.05, 1.05, 1.0, 1.0], calibration_cov)
    ours = localize_adaptive(seq.frames[0].ids, seq.frames[0].pixels, landmark_map, SETTINGS, tracker).estimate
    assert tracker.model.startswith('zooming') and abs(ours.fx - per_frame.fx) < 0.2 * abs(735.0 - per_frame.fx)
    for frame in seq.frames[1:10]:
        localize_adaptive(frame.ids, frame.pixels, landmark_map, SETTINGS, tracker)
    assert np.all(np.abs(tracker.mean - truth) < 5 * np.sqrt(np.diag(tracker.covariance))), tracker.mean
    assert IntrinsicsTracker(AdaptiveOptions(mode='per_frame')).absorb_calibration(truth, calibration_cov) == 'ignored'


def test_the_filter_bank_is_the_separate_filters_stacked() -> None:
    """The tracker runs its five filters stacked (FilterBank); IntrinsicsFilter is the reference. Both are
    the same arithmetic on 7 x 7 matrices: equal to rounding (1e-9 relative)."""
    from ici_localizer.adaptive import FilterBank

    rng = np.random.default_rng(3)
    filters = IntrinsicsTracker(AdaptiveOptions()).filters
    bank = FilterBank.of(filters)
    k, C = np.array([700.0, 721.0, 320.0, 240.0]), np.diag([4.0, 4.5, 6.0, 7.0])
    bank.restart(k, C)
    for f in filters.values():
        f.restart(k, C)
    for _ in range(6):
        measured = k * (1.0 + rng.normal(0.0, 0.01, 4))
        X, Ps = bank.predict()
        for i, f in enumerate(filters.values()):
            x, P = f.predict()
            np.testing.assert_allclose(X[i], x, rtol=1e-12)
            np.testing.assert_allclose(Ps[i], P, rtol=1e-9, atol=1e-12 * np.abs(P).max())
            np.testing.assert_allclose(bank.frame_prior(X, Ps)[i], f.frame_prior(x, P), rtol=1e-9, atol=1e-12)
            f.update(x, P, measured, C)
        bank.update(X, Ps, measured, C)
        for i, f in enumerate(filters.values()):
            np.testing.assert_allclose(bank.state[i], f.state, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(bank.covariance[i], f.covariance, rtol=1e-9, atol=1e-12 * np.abs(f.covariance).max())


def _frame_linearization(seq, index: int = 10):
    landmark_map = LandmarkMap('map', seq.landmark_ids, seq.landmarks)
    frame = seq.frames[index]
    estimate = localize_frame(frame.ids, frame.pixels, landmark_map, SETTINGS).estimate
    known, points = landmark_map.lookup(frame.ids)
    return linearize_frame(points, frame.pixels[known], estimate, SETTINGS), points, frame.pixels[known], estimate


def test_the_landmarks_spread_propagates_their_covariance_through_the_frames_fit() -> None:
    """FrameLinearization.landmark_spread is the Gauss-Newton propagation H^-1 J^T A Sigma A^T J H^-1: its
    d pixel / d X (A, minus the Jacobian's camera-centre columns) against central differences of the frame's
    residuals (1e-6 m), assembled the same way, to 1e-6 of the largest entry (the differences' rounding and
    second order)."""
    frame, points, pixels, estimate = _frame_linearization(sequence(still, n_landmarks=60))
    inliers = np.flatnonzero(estimate.inliers)
    world, image = points[inliers], pixels[inliers]
    intrinsics = intrinsics_model('fx fy u0 v0', None)

    def residuals(world):
        return reprojection_residuals(frame.model, intrinsics, (frame.camera, frame.k), world, image)[0]

    n, stds = len(world), np.array([[0.01, 0.02, 0.03], [0.05, 0.01, 0.02]])
    covariances = np.zeros((n, 3, 3))
    spread_numeric = np.zeros((10, 10))
    for row, which in enumerate((3, 17)):
        covariances[which] = np.diag(stds[row]) ** 2
        for axis in range(3):
            plus, minus = world.copy(), world.copy()
            plus[which, axis] += 1e-6
            minus[which, axis] -= 1e-6
            d_pixels = (residuals(plus) - residuals(minus)) / 2e-6  # (2n,): d r / d X_axis
            response = np.linalg.solve(frame.information, frame.jacobian.T @ d_pixels)
            spread_numeric += stds[row, axis] ** 2 * np.outer(response, response)
    spread = frame.landmark_spread(covariances)
    assert np.abs(spread - spread_numeric).max() <= 1e-6 * np.abs(spread_numeric).max()


def test_the_map_fit_iterates_to_the_map_optimum() -> None:
    """map_fit ends where a further Gauss-Newton step no longer moves the intrinsics by MAP_STEP_TOLERANCE
    of the frame's own std, even under a prior far from the frame's own fit (25 landmarks: the frame's
    intrinsics are loose, so one step from them is not the optimum)."""
    frame, points, pixels, estimate = _frame_linearization(sequence(still, n_landmarks=25))
    truth = np.array([700.0, 721.0, 319.5, 239.5])
    prior = (truth + np.array([6.0, 6.0, -4.0, 4.0]), np.diag([0.5, 0.5, 0.3, 0.3]) ** 2)
    at, pose, k, covariance = map_fit(frame, points, pixels, SETTINGS, prior)
    p = frame.model.dof
    refined = replace(estimate, R=pose.R, t=pose.t, fx=k[0], fy=k[1], u0=k[2], v0=k[3])
    there = linearize_frame(points, pixels, refined, SETTINGS)
    _, k_next, _ = there.step(prior)
    move = k_next - k
    own = np.linalg.inv(there.information)[p:p + 4, p:p + 4] * there.sigma**2
    assert float(move @ np.linalg.solve(own, move)) < MAP_STEP_TOLERANCE**2
    _, k_once, _ = frame.step(prior)
    assert np.abs(k_once - k).max() > np.abs(k_next - k).max()  # one step was not there yet
    far = (truth * np.array([1.1, 1.1, 1.0, 1.0]), prior[1])  # 10 % of the focal length away: not bridged
    with pytest.raises(NoSolution, match='too far'):
        map_fit(frame, points, pixels, SETTINGS, far)
