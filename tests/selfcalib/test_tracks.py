"""calibrate_from_tracks: the Kruppa stage, its degeneracy checks and the bundle adjustment."""

from __future__ import annotations

import numpy as np
import pytest
from selfcalib_scenes import IMAGE_SIZE, section_7_1_tracks

from ici_geometry import Degenerate, InvalidInput
from ici_geometry.errors import NoSolution
from ici_geometry.scene import kruppa_sequence
from ici_selfcalib import calibrate_from_tracks
from ici_selfcalib.tracks import calibrate_tracks

TRUTH = np.array([840.0, 770.0, 310.0, 270.0])


def as_tracks(pixels):
    return [dict(enumerate(map(tuple, p))) for p in pixels]


def params(c):
    return np.array([c.fx, c.fy, c.u0, c.v0])


def vgg_tracks(shared_data, name):
    from ici_msgs_shim.vgg import load_vgg_set, vgg_frames

    data = load_vgg_set(shared_data / name)
    frames = vgg_frames(data)
    return data, frames, [dict(zip(f.ids.tolist(), map(tuple, f.pixels))) for f in frames]


def test_noise_free_tracks_give_the_exact_intrinsics_with_and_without_refinement() -> None:
    _, _, pixels = section_7_1_tracks(np.random.default_rng(0), sigma=0.0)
    for refine in (False, True):
        assert np.allclose(params(calibrate_from_tracks(as_tracks(pixels), IMAGE_SIZE, refine=refine)), TRUTH, rtol=1e-6)


def test_bundle_adjustment_improves_on_kruppa_and_reports_honest_uncertainty() -> None:
    rng = np.random.default_rng(21)
    kruppa, refined, z = [], [], []
    for _ in range(6):
        _, _, pixels = section_7_1_tracks(rng, sigma=1.0)
        tracks = as_tracks(pixels)
        kruppa.append(params(calibrate_tracks(tracks, IMAGE_SIZE).calibration))
        c = calibrate_from_tracks(tracks, IMAGE_SIZE)
        refined.append(params(c))
        z.append((params(c) - TRUTH) / np.array([c.std[k] for k in ('fx', 'fy', 'u0', 'v0')]))
    kruppa_error = np.mean(np.abs(np.array(kruppa) - TRUTH) / TRUTH, axis=0)
    refined_error = np.mean(np.abs(np.array(refined) - TRUTH) / TRUTH, axis=0)
    assert np.mean(refined_error) < np.mean(kruppa_error)
    assert np.all(refined_error < 0.02)  # the issue measured ~0.6 % at sigma = 1; 6 trials are noisy
    # standardised errors: RMS 1 if the standard deviations are right; allow a factor 2 either way
    assert 0.5 < np.sqrt(np.mean(np.array(z) ** 2)) < 2.0


def test_wadham_tracks_calibrate_within_ten_percent(shared_data) -> None:
    """Its ground truth was fitted with a K per view: 10 % is about as close as the truth is known."""
    data, frames, tracks = vgg_tracks(shared_data, 'wadham')
    truth = np.mean([[f.intrinsics.fx, f.intrinsics.fy] for f in frames], axis=0)
    c = calibrate_tracks(tracks, data.image_size).calibration
    assert np.all(np.abs(np.array([c.fx, c.fy]) - truth) / truth < 0.10)


@pytest.mark.parametrize('name', ['model_house', 'merton1'])
def test_critical_motions_are_refused_with_the_reason(shared_data, name) -> None:
    """model_house: planar motion; merton1: rotation axes within a few degrees (data README)."""
    data, _, tracks = vgg_tracks(shared_data, name)
    with pytest.raises(Degenerate, match='degenerate: rotation axes parallel'):
        calibrate_from_tracks(tracks, data.image_size)


def test_too_few_frames_or_pairs_are_refused() -> None:
    _, _, pixels = section_7_1_tracks(np.random.default_rng(1), sigma=0.5)
    with pytest.raises(InvalidInput, match='at least 3 frames'):
        calibrate_from_tracks(as_tracks(pixels[:2]), IMAGE_SIZE)
    sparse = [{k: v for k, v in frame.items() if k < 20} for frame in as_tracks(pixels)]
    with pytest.raises(Degenerate, match='usable frame pairs'):
        calibrate_from_tracks(sparse, IMAGE_SIZE)


def test_cramer_rao_bound_at_the_truth_matches_the_fitted_uncertainty() -> None:
    """bundle.intrinsics_covariance at the true scene is the bound the benchmark quotes.

    The bundle adjustment's own standard deviations come from the same Jacobian
    (of its inliers, unweighted) at its optimum, a fraction of a std away, scaled
    by the fitted sigma (~1 px from ~1500 residual dof: within ~4 %); they agree
    to 10 %. (With the Cauchy IRLS weights in the Jacobian they came out 11-16 %
    larger.)
    """
    from ici_selfcalib import bundle

    landmarks, cameras, pixels = section_7_1_tracks(np.random.default_rng(31), sigma=1.0)
    reconstruction = bundle.Reconstruction(np.diag([840.0, 770.0, 1.0]) + np.array([[0, 0, 310], [0, 0, 270], [0, 0, 0.0]]))
    reconstruction.cameras = dict(enumerate(cameras))
    reconstruction.points = dict(enumerate(landmarks))
    bound = np.sqrt(np.diag(bundle.intrinsics_covariance(reconstruction, as_tracks(pixels), 1.0)))
    c = calibrate_from_tracks(as_tracks(pixels), IMAGE_SIZE)
    _, fit = bundle.adjust_rounds(c.reconstruction.copy(), as_tracks(pixels))
    model = np.sqrt(np.diag(fit.covariance)[:4])
    assert np.allclose(model, bound, rtol=0.10)
    # what the calibration reports is the larger of the model's and the sandwich's (robust_intrinsics_covariance):
    # on Gaussian noise the sandwich's variances scatter by sqrt(2 / 300) = 8 % about the model's, so the
    # reported stds lie at or up to ~12 % above the model's (2 %: the re-adjusted state above is not c's exactly)
    reported = np.array([c.std[k] for k in ('fx', 'fy', 'u0', 'v0')])
    assert np.all(reported >= 0.98 * model) and np.all(reported <= 1.25 * bound)
    assert np.all(bound > 1.0) and np.all(bound < 20.0)  # a few px: the scale the benchmark reports


def test_a_bug_in_the_kruppa_fit_is_not_relabelled_a_critical_motion(monkeypatch) -> None:
    """The critical-motion diagnosis explains the fit's own refusals only; a bug surfaces as itself."""
    import ici_selfcalib.tracks as tracks_module

    def broken(*_args, **_kwargs):
        raise ValueError('operands could not be broadcast together')

    _, _, pixels = section_7_1_tracks(np.random.default_rng(1), sigma=0.5)
    monkeypatch.setattr(tracks_module, 'self_calibrate', broken)
    monkeypatch.setattr(tracks_module, 'critical_motion', lambda motions: 'rotation axes parallel (planted)')
    with pytest.raises(ValueError, match='operands could not be broadcast'):
        calibrate_tracks(as_tracks(pixels), IMAGE_SIZE)


def test_a_session_reports_refusals_and_lets_bugs_through(monkeypatch) -> None:
    import ici_selfcalib.session as session_module
    from ici_selfcalib.session import SessionSettings, TrackSession

    session = TrackSession(SessionSettings(image_size=IMAGE_SIZE))
    frames = as_tracks(section_7_1_tracks(np.random.default_rng(1), sigma=0.5)[2])

    def refuse(*_args, **_kwargs):
        raise Degenerate('degenerate: planted')

    def broken(*_args, **_kwargs):
        raise ValueError('operands could not be broadcast together')

    monkeypatch.setattr(session_module, 'calibrate_from_tracks', refuse)
    assessment = session.assess(frames)
    assert (assessment.calibration, assessment.reason, assessment.refuted) == (None, 'degenerate: planted', False)
    monkeypatch.setattr(session_module, 'calibrate_from_tracks', broken)
    with pytest.raises(ValueError, match='operands could not be broadcast'):
        session.assess(frames)


@pytest.mark.parametrize(('skew', 'varying', 'radial'), [(False, False, ()), (True, False, ()), (False, True, ()),
                                                    (True, True, ()), (False, False, (-0.2, 0.05)), (True, True, (-0.2,))])
def test_bundle_jacobians_match_finite_differences(skew, varying, radial) -> None:
    """d r / d(intrinsics[, lens], w, t[, focal scale]) and d r / d X against central differences.

    With and without the skew, for constant intrinsics and for the varying-focal model, with and
    without radial lens terms.
    """
    from ici_geometry import Intrinsics, rotation_from_rotvec
    from ici_geometry.scene import kruppa_sequence
    from ici_selfcalib import bundle

    K = Intrinsics(840.0, 770.0, 310.0, 270.0, skew=-25.0 if skew else 0.0).K
    sequence = kruppa_sequence(seed=4, noise_px=1.0, n_points=20, intrinsics=Intrinsics.from_matrix(K))
    reconstruction = bundle.Reconstruction(K, skew, radial)
    layout = reconstruction.layout
    reconstruction.cameras = {k: (f.R, f.t) for k, f in enumerate(sequence.frames)}
    reconstruction.points = dict(enumerate(sequence.landmarks))
    if varying:
        reconstruction.focal_scales = {k: 1.0 + 0.05 * k for k in reconstruction.cameras}
    tracks = [dict(zip(f.ids.tolist(), map(tuple, f.pixels))) for f in sequence.frames]
    _, _, cam, pt, uv, intr, Rs, ts, X, _, scales = bundle._unpack(reconstruction, tracks)
    r, xc, z, behind = bundle._project(intr, Rs, ts, X, cam, pt, uv, scales, layout)
    J_cam, J_point = bundle._jacobians(intr, Rs, ts, X, cam, pt, xc, z, behind, scales, layout)
    q, c = len(intr), 7 if varying else 6
    assert q == 4 + skew + len(radial)
    assert J_cam.shape == (len(cam), 2, q + c) and not behind.any()

    def residuals(d_intr=None, d_pose=None, d_point=None, d_scale=0.0):
        Rs2 = Rs if d_pose is None else np.array([rotation_from_rotvec(d_pose[:3]) @ R for R in Rs])
        ts2 = ts if d_pose is None else ts + d_pose[3:]
        return bundle._project(intr if d_intr is None else intr + d_intr, Rs2, ts2,
                               X if d_point is None else X + d_point, cam, pt, uv,
                               None if scales is None else scales + d_scale, layout)[0]

    # steps ~1e-6 of each quantity's scale: central differences good to ~1e-8 relative here
    for k, h in enumerate([1e-3] * q):
        e = np.zeros(q)
        e[k] = h
        numeric = (residuals(d_intr=e) - residuals(d_intr=-e)) / (2 * h)
        assert np.allclose(numeric, J_cam[:, :, k], rtol=1e-6, atol=1e-7)
    for k, h in enumerate([1e-7] * 3 + [1e-4] * 3):  # the same step applied to every camera at once
        e = np.zeros(6)
        e[k] = h
        numeric = (residuals(d_pose=e) - residuals(d_pose=-e)) / (2 * h)
        assert np.allclose(numeric, J_cam[:, :, q + k], rtol=1e-5, atol=1e-4)
    for k in range(3):
        e = np.zeros_like(X)
        e[:, k] = 1e-4
        numeric = (residuals(d_point=e) - residuals(d_point=-e)) / 2e-4
        assert np.allclose(numeric, J_point[:, :, k], rtol=1e-5, atol=1e-6)
    if varying:  # every camera's scale moved at once: each observation sees its own camera's
        numeric = (residuals(d_scale=1e-6) - residuals(d_scale=-1e-6)) / 2e-6
        assert np.allclose(numeric, J_cam[:, :, q + 6], rtol=1e-6, atol=1e-6)


def skewed_tracks(noise_px: float, theta_deg: float = 85.0):
    import math

    from ici_geometry import Intrinsics
    from ici_geometry.scene import kruppa_sequence

    theta = math.radians(theta_deg)
    truth = Intrinsics(840.0, 770.0 / math.sin(theta), 310.0, 270.0, skew=-840.0 / math.tan(theta))  # Sec. 2's A
    sequence = kruppa_sequence(seed=3, noise_px=noise_px, intrinsics=truth)
    return truth, [dict(zip(f.ids.tolist(), map(tuple, f.pixels))) for f in sequence.frames]


def test_skew_is_refined_too_and_the_result_describes_its_own_k() -> None:
    """With ``skew=True`` the bundle adjustment estimates K[0, 1]; skew_angle, std and iterations are its own."""
    import math

    truth, exact = skewed_tracks(0.0)
    c = calibrate_from_tracks(exact, IMAGE_SIZE, skew=True)
    assert c.method == 'svd+bundle adjustment' and c.initial is not None and c.initial.method == 'svd'
    assert np.allclose(c.K, truth.K, rtol=1e-8, atol=1e-6)  # noise-free: exact
    assert c.skew_angle == pytest.approx(math.radians(85.0), abs=1e-8)

    _, noisy = skewed_tracks(1.0)
    c = calibrate_from_tracks(noisy, IMAGE_SIZE, skew=True)
    assert c.skew_angle == pytest.approx(math.atan2(c.K[0, 0], -c.K[0, 1]), abs=1e-12)  # the angle K has
    assert set(c.std) == {'fx', 'fy', 'u0', 'v0', 'skew_angle'}
    assert abs(c.skew_angle - math.radians(85.0)) < 4 * c.std['skew_angle']  # within its own uncertainty
    assert c.std['skew_angle'] < c.initial.std['skew_angle']  # the bundle adjustment knows more than Kruppa
    assert c.pair_weights.size == 0 and c.initial.pair_weights.size >= 3 and c.dropped_pairs == c.initial.dropped_pairs


def test_a_zero_skew_refinement_reports_zero_skew() -> None:
    """Without ``skew`` the K is zero-skew, and so is what the result says of itself."""
    import math

    _, pixels = section_7_1_tracks(np.random.default_rng(5), sigma=1.0)[1:]
    c = calibrate_from_tracks(as_tracks(pixels), IMAGE_SIZE)
    assert c.K[0, 1] == 0.0 and c.skew_angle == math.pi / 2 and 'skew_angle' not in c.std
    assert c.residual == pytest.approx(1.0, rel=0.1)  # the bundle adjustment's reprojection RMS, px (sigma = 1)
    assert c.initial.residual != c.residual and c.iterations >= 1


def test_a_zooming_camera_refutes_constant_intrinsics() -> None:
    """Six views of a general motion while the focal length goes 600 -> 1100 px.

    Without the test the bundle adjustment returns one K with a ~1 % std (fx 946 +- 8 px here):
    confidently wrong for every view. Freeing each view's focal length recovers the zoom, so the
    calibration is refused with the per-view range.
    """
    from ici_geometry import Refuted
    from ici_geometry.scene import zoom_sequence

    sequence = zoom_sequence(seed=0, n_frames=6, noise_px=0.5, focal_range=(600.0, 1100.0))
    tracks = [dict(zip(f.ids.tolist(), map(tuple, f.pixels))) for f in sequence.frames]
    average = calibrate_from_tracks(tracks, sequence.image_size, max_focal_variation=None)
    assert average.std['fx'] < 0.02 * average.fx  # what would have been published
    with pytest.raises(Refuted, match=r'intrinsics not constant: .* finds (\d+)-(\d+) px') as refusal:
        calibrate_from_tracks(tracks, sequence.image_size)
    import re

    low, high = map(float, re.search(r'finds (\d+)-(\d+) px', str(refusal.value)).groups())
    assert 550 < low < 700 and 900 < high < 1200  # the per-view focal lengths follow the true 600-1100


@pytest.mark.parametrize('seed', range(4))
def test_constant_intrinsics_are_not_refuted(seed) -> None:
    """The Sec. 7.1 scenario at sigma = 1 px: the free per-view focal lengths agree within their noise."""
    from ici_selfcalib import bundle

    _, _, pixels = section_7_1_tracks(np.random.default_rng(100 + seed), sigma=1.0)
    tracks = as_tracks(pixels)
    result = calibrate_tracks(tracks, IMAGE_SIZE)
    reconstruction, _ = bundle.adjust_from(result, tracks, result.calibration.K * np.array([[1, 0, 1], [0, 1, 1], [0, 0, 1]]))
    variation = bundle.focal_variation(reconstruction, tracks)
    assert variation.chi_square < variation.limit and variation.spread < 0.02
    calibrate_from_tracks(tracks, IMAGE_SIZE)  # and the full path accepts it


def test_options_reach_every_stage_and_validate_themselves() -> None:
    """threshold_px reaches each pair's F, min_common_tracks the pair selection; shortcuts override options."""
    import pytest

    from ici_geometry import InvalidInput
    from ici_geometry.scene import KRUPPA_IMAGE_SIZE, kruppa_sequence
    from ici_selfcalib import SelfCalibrationOptions
    from ici_selfcalib.tracks import calibrate_tracks

    sequence = kruppa_sequence(seed=3, noise_px=1.0, chained=True)
    tracks = [dict(enumerate(map(tuple, f.pixels))) for f in sequence.frames]
    loose = calibrate_tracks(tracks, KRUPPA_IMAGE_SIZE, options=SelfCalibrationOptions(threshold_px=3.0))
    tight = calibrate_tracks(tracks, KRUPPA_IMAGE_SIZE, options=SelfCalibrationOptions(threshold_px=3.0), threshold_px=0.5)
    inliers = [sum(int(p.estimate.inliers.sum()) for p in result.pairs if p.estimate is not None) for result in (loose, tight)]
    assert inliers[1] < inliers[0]  # 1 px noise: a 0.5 px threshold drops a visible share of the true matches
    with pytest.raises(ValueError, match='only 0 usable frame pairs'):
        calibrate_tracks(tracks, KRUPPA_IMAGE_SIZE, options=SelfCalibrationOptions(min_common_tracks=100000))
    with pytest.raises(InvalidInput, match='threshold_px must be positive'):
        SelfCalibrationOptions(threshold_px=0.0)
    with pytest.raises(InvalidInput, match='ratio'):
        SelfCalibrationOptions(ratio=1.5)
    with pytest.raises(InvalidInput, match='unknown self-calibration options'):
        SelfCalibrationOptions().updated(threshold=1.0)


def test_held_intrinsics_stay_put_and_cost_more_than_free_ones() -> None:
    """bundle_adjust(hold_intrinsics=True) moves only poses and points (the served-calibration test holds the
    served K so): from a K 5 % long, K is unchanged (no step touches it: equal to rounding) and its covariance
    is zero; freeing it then lowers the cost far beyond chi-square(4) at 1e-3 (18.5) in units of the noise."""
    from ici_selfcalib import bundle

    _, _, pixels = section_7_1_tracks(np.random.default_rng(5), sigma=0.5)
    tracks = as_tracks(pixels)
    result = calibrate_tracks(tracks, IMAGE_SIZE)
    long_K = result.calibration.K * np.array([[1.05, 0, 1], [0, 1.05, 1], [0, 0, 1]])
    held = bundle.initial_reconstruction(result.pairs, tracks, long_K.copy())
    held_fit = bundle.bundle_adjust(held, tracks, hold_intrinsics=True)
    np.testing.assert_allclose(held.K, long_K, rtol=1e-12)
    assert not np.any(held_fit.covariance)  # none is computed for held parameters
    free = held.copy()
    free_fit = bundle.bundle_adjust(free, tracks)
    gain = (np.sum(held_fit.residuals[free_fit.inliers] ** 2) - free_fit.inlier_cost) / free_fit.sigma_px**2
    assert gain > 18.5 and abs(free.K[0, 0] / long_K[0, 0] - 1) > 0.02


@pytest.mark.parametrize(('k1', 'seed'), [(-0.3, 7), (-0.05, 5007)])
def test_a_lens_is_estimated_not_taken_for_a_zoom_nor_absorbed_into_the_focal_length(k1, seed) -> None:
    """Sec. 7.1 through plumb_bob (k1, 1.1 k1^2) at 0.5 px, two trials that went wrong: k1 -0.3, from the raw
    tracks' start, settled at fx +22 % and was refused as a zoom; k1 -0.05 passed the likelihood ratio (12 of
    13.8) and the pinhole's fx +7 % was served 13 of its stds off. Now the radial terms are kept (restart from
    undistorted tracks; the intrinsics' shift test), the focal lengths lie within 4 of their own std of the
    truth (measured 0.1-0.9) and so does k1."""
    from ici_geometry import Distortion
    from ici_geometry.scene import KRUPPA_INTRINSICS, kruppa_sequence

    sequence = kruppa_sequence(seed=seed, noise_px=0.5, lens=Distortion('plumb_bob', (k1, 1.1 * k1**2)))
    calibration = calibrate_from_tracks(as_tracks([f.pixels for f in sequence.frames]), IMAGE_SIZE)
    assert calibration.distortion is not None
    assert abs(calibration.fx - KRUPPA_INTRINSICS.fx) < 4 * calibration.std['fx']
    assert abs(calibration.fy - KRUPPA_INTRINSICS.fy) < 4 * calibration.std['fy']
    assert abs(calibration.distortion.coefficients[0] - k1) < 4 * calibration.std['k1']
    # the joint covariance it reports is the one its stds come from (the bench propagates it through the lens)
    assert calibration.covariance_names == ('fx', 'fy', 'u0', 'v0', 'k1', 'k2')
    stds = np.array([calibration.std[name] for name in calibration.covariance_names])
    assert np.allclose(np.sqrt(np.diag(calibration.covariance)), stds, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(calibration.covariance) > 0)


@pytest.mark.parametrize('seed', [0, 20])
def test_at_high_noise_a_start_that_drops_most_tracks_does_not_win_and_no_lens_is_invented(seed) -> None:
    """Sec. 7.1 at 4 px: seed 20's start at twice the Kruppa focal length kept 392 of 1176 observations and won
    on its median residual (fx 533 +- 46 px, 6.7 stds from 840); seed 0 kept a lens whose fit was worse than the
    pinhole's (likelihood ratio -0.09) on Hausman's shift alone (fx +32 %). Each result must now lie within 4 of
    its own stds of the truth, on a pinhole (the per-trial spread at 4 px is 2-3 %, the stds 4-6 %)."""
    truth = {'fx': 840.0, 'fy': 770.0, 'u0': 310.0, 'v0': 270.0}
    sequence = kruppa_sequence(seed=seed, noise_px=4.0)
    tracks = [dict(enumerate(map(tuple, f.pixels))) for f in sequence.frames]
    calibration = calibrate_from_tracks(tracks, (640, 480))
    assert calibration.distortion is None or calibration.distortion.is_identity
    for name, value in truth.items():
        assert abs(getattr(calibration, name) - value) < 4 * calibration.std[name], (name, calibration)


def test_a_lens_fit_worse_than_its_nested_pinhole_is_not_kept_on_the_shift_alone() -> None:
    from ici_selfcalib.bundle import LensEvidence

    worse = LensEvidence(None, None, statistic=-0.09, limit=13.8, shift=40.0, shift_limit=18.5)
    better = LensEvidence(None, None, statistic=2.0, limit=13.8, shift=40.0, shift_limit=18.5)
    assert not worse.significant and better.significant


def test_a_bundle_adjustment_that_settles_outside_the_focal_range_is_refused() -> None:
    """Sec. 7.1 at 4 px (the report's trial 1013): the grown reconstruction settles in a near-affine minimum,
    fx 7599 +- 159 px for the truth's 840, at a smaller residual than the truth's basin; beyond 10 image sizes
    (COLMAP's bogus-camera limit) it is refused instead of published with a 2 % std."""
    from ici_geometry.scene import kruppa_sequence

    sequence = kruppa_sequence(seed=1013, noise_px=0.0)
    unit = np.random.default_rng([1013, 7]).standard_normal((len(sequence.frames), *sequence.frames[0].true_pixels.shape))
    tracks = [dict(zip(f.ids.tolist(), map(tuple, f.true_pixels + 4.0 * n))) for f, n in zip(sequence.frames, unit)]
    with pytest.raises(NoSolution, match=r'outside 0.1-10x the image size'):
        calibrate_from_tracks(tracks, sequence.image_size)


@pytest.mark.parametrize('seed', range(3))
def test_random_pixels_are_refused_not_calibrated(seed) -> None:
    """300 random pixels in 6 frames (one id set): the Kruppa fit has no solution, the Bougnoux start's bundle
    adjustment reconstructs two views of a dozen points that it fits exactly, with a singular covariance whose
    pseudo-inverse read fx 224 +- 1e-8 px. Two views cannot determine the intrinsics: refused."""
    rng = np.random.default_rng(seed)
    frames = [{k: tuple(rng.uniform([0, 0], IMAGE_SIZE)) for k in range(300)} for _ in range(6)]
    with pytest.raises((Degenerate, NoSolution)):
        calibrate_from_tracks(frames, IMAGE_SIZE)
