"""Sessions: keyframe selection from tracks and from images, and the pure assess / record split."""

from __future__ import annotations

import numpy as np
import pytest

from ici_geometry.scene import KRUPPA_TABLE_1 as KRUPPA_MOTIONS
from ici_selfcalib.session import Assessment, ImageSession, SessionConstancy, SessionSettings, TrackSession


def texture(rng, shape=(240, 320)) -> np.ndarray:
    """Blurred noise: corner-rich, so SIFT finds hundreds of distinctive features."""
    import cv2

    noise = rng.integers(0, 256, (shape[0] + 80, shape[1] + 80), dtype=np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), 2.0)


def test_image_keyframes_need_parallax_and_chain_features_into_tracks() -> None:
    rng = np.random.default_rng(2)
    scene = texture(rng)
    session = ImageSession(SessionSettings(image_size=(320, 240), keyframe_parallax_px=10.0), max_features=800)
    views = [scene[40:280, 40 + dx:360 + dx] for dx in (0, 2, 20, 40)]  # the camera pans right by 0, 2, 20, 40 px
    became = [session.add_image(k, view) for k, view in enumerate(views)]
    assert became == [True, False, True, True]  # 2 px is below the 10 px parallax
    assert session.frames_seen == 4 and len(session.keyframes) == 3 and session.stamps == [0, 2, 3]
    first, second, third = session.keyframes
    common = sorted(set(first) & set(second) & set(third))
    assert len(common) > 50
    # a track is one scene point: it moves left by the pan in every view
    shifts = np.array([[second[k][0] - first[k][0], third[k][0] - first[k][0]] for k in common])
    assert np.median(shifts, axis=0) == pytest.approx([-20.0, -40.0], abs=0.5)
    with pytest.raises(ValueError, match='the session is for 320x240'):
        session.add_image(9, scene[:100, :100])
    session.reset()
    assert session.keyframes == [] and session.generation == 1 and session.add_image(10, views[0])


def test_assess_is_pure_and_record_keeps_the_outcome() -> None:
    session = TrackSession(SessionSettings(image_size=(640, 480)))
    frames = [{1: (0.0, 0.0)}] * 2
    assessment = session.assess(frames)
    assert assessment.calibration is None and '2 keyframes' in assessment.reason and session.last_reason == 'no keyframes yet'
    session.record(frames, assessment, stamps=[0, 1])
    assert session.last_reason == assessment.reason and session.calibrations == 0


def test_tracks_beyond_the_cap_are_subsampled_consistently_across_frames() -> None:
    """20000 tracks per frame, cap 500: the same 500 ids in every frame (they still link the keyframes)."""
    rng = np.random.default_rng(5)
    session = TrackSession(SessionSettings(image_size=(640, 480), max_tracks_per_frame=500, keyframe_parallax_px=1.0))
    ids = np.arange(20000)
    for k in range(3):
        order = rng.permutation(len(ids))  # a tracker may list its tracks in any order
        pixels = rng.uniform(0, 480, size=(len(ids), 2)) + 10 * k
        assert session.add_frame(k, ids[order], pixels[order])
    kept = [set(frame) for frame in session.keyframes]
    assert all(len(k) == 500 for k in kept) and kept[0] == kept[1] == kept[2]


# --- constant intrinsics across the session -------------------------------------------------------
# Calibrations of sliding windows of 12 keyframes drawn around a (possibly changing) focal length with a
# relative std of 0.7 % (the walk bag's windows: 4-5 px at 600 px), fy = 1.02 fx. Independent draws are the
# hard case for false alarms: real overlapping windows share data and correlate.
WINDOW, STD = 12, 0.007


def window_calibration(rng, focal: float, k: int):
    from ici_selfcalib.calibration import Calibration
    from ici_selfcalib.session import WindowCalibration

    fx, fy = focal * (1 + STD * rng.normal()), 1.02 * focal * (1 + STD * rng.normal())
    u0, v0 = 320 + 3 * rng.normal(), 240 + 3 * rng.normal()
    std = {'fx': STD * focal, 'fy': STD * 1.02 * focal, 'u0': 3.0, 'v0': 3.0}
    calibration = Calibration(fx, fy, u0, v0, np.pi / 2, np.array([[fx, 0, u0], [0, fy, v0], [0, 0, 1]]), std, 0.5,
                              np.empty(0), 'svd+bundle adjustment', 5)
    return WindowCalibration(calibration, k, k + WINDOW - 1)  # keyframe k .. k + 11 (stamps: keyframe numbers)


def served_over(focal_of_keyframe, n_windows: int, seed: int = 0):
    """(served? per window, the SessionConstancy) for windows starting at keyframes 0, 1, 2, ..."""
    from ici_selfcalib.session import SessionConstancy

    rng, constancy = np.random.default_rng(seed), SessionConstancy()
    served = [constancy.admit(window_calibration(rng, focal_of_keyframe(k + WINDOW / 2), k), 0.02) == ''
              for k in range(n_windows)]
    return served, constancy


def test_a_constant_camera_keeps_its_calibration_over_a_long_session() -> None:
    """Two tests per window at 1e-3 each, and the 2 % gate on top: over 300 windows about 0.35 false
    changes happen (40 seeds: 0.35 on average, at most 3); more than 3 has a Poisson probability below 1e-3."""
    served, constancy = served_over(lambda k: 600.0, 300)
    withheld = constancy.changes * SessionConstancy.CONFIRMING_WINDOWS * WINDOW  # at most, after each false change
    assert constancy.changes <= 3 and sum(served) >= 300 - withheld


def test_a_zoom_is_withdrawn_and_not_served_again() -> None:
    """The walk bag's zoom: 1.7 % per window of keyframes. The first windows are served (nothing refutes
    them yet); once the drift passes the test nothing is: four disjoint windows span 5 % of zoom, far
    beyond the test (40 seeds: the first change after 2-27 windows, nothing served after it)."""
    served, constancy = served_over(lambda k: 450.0 * 1.017 ** (k / WINDOW), 300)
    first_change = served.index(False)
    assert 0 < first_change < 3 * WINDOW and constancy.changes >= 1
    assert not any(served[first_change:])


def test_a_lens_change_is_served_again_once_four_disjoint_windows_agree() -> None:
    """600 px for 100 keyframes, then 800 px: refuted by the first window of the new lens; the next starts
    a chain, served from the fourth disjoint window on (3 windows of 12 keyframes later), not before."""
    served, constancy = served_over(lambda k: 600.0 if k < 100 else 800.0, 200)
    step = served.index(False)
    assert step == 100 - WINDOW // 2 and constancy.changes == 1  # the first window centred on the new lens
    again = served.index(True, step)
    assert again == step + 1 + (SessionConstancy.CONFIRMING_WINDOWS - 1) * WINDOW and all(served[again:])


def test_a_refuted_window_withdraws_the_calibration_until_reset() -> None:
    rng = np.random.default_rng(1)
    session = TrackSession(SessionSettings(image_size=(640, 480)))
    frames = [{}] * WINDOW
    first = window_calibration(rng, 600.0, 0).calibration
    assert session.record(frames, Assessment(first, ''), stamps=list(range(WINDOW))) is first and session.last is first
    refusal = Assessment(None, 'intrinsics not constant: ...', refuted=True)
    assert session.record(frames, refusal, stamps=list(range(1, WINDOW + 1))) is None and session.last is None
    again = window_calibration(rng, 600.0, 2).calibration  # agrees, but one window does not confirm a new lens
    assert session.record(frames, Assessment(again, ''), stamps=list(range(2, WINDOW + 2))) is None
    assert session.last is None and session.last_reason.startswith('the intrinsics changed 1 time(s)')
    session.reset()  # the user says: a new lens
    assert session.record(frames, Assessment(again, ''), stamps=list(range(3, WINDOW + 3))) is again


def test_a_window_that_cannot_calibrate_the_camera_still_refutes_a_served_calibration_it_excludes() -> None:
    """A turntable-like window (every rotation about the image's y axis, Sec. 7.1's scene otherwise) is
    critical: it cannot give a calibration, but it can refute one (:mod:`ici_selfcalib.verify`). Measured
    on 3 seeds at 0.5 px: the truth's likelihood ratio is 0.0, focal lengths 15 % long give 1360-1870,
    against a limit of 26 (chi-square(8) at 1e-3). A served fy 15 % long alone lies on the motion's
    critical family (the aspect ratio about the rotation axis is what it leaves undetermined): 0.0,
    not refuted - the window does not judge what it cannot see."""
    from dataclasses import replace

    from ici_geometry.scene import kruppa_sequence

    def frames_of(sequence):
        return [{int(i): (float(u), float(v)) for i, (u, v) in zip(f.ids, f.pixels)} for f in sequence.frames]

    def scaled(calibration, fx: float, fy: float):
        K = calibration.K.copy()
        K[0, 0], K[1, 1] = K[0, 0] * fx, K[1, 1] * fy
        return replace(calibration, fx=calibration.fx * fx, fy=calibration.fy * fy, K=K)

    axis = (0.0, 1.0, 0.0)
    critical = frames_of(kruppa_sequence(seed=1, noise_px=0.5, motions=tuple((t, axis, a) for t, _, a in KRUPPA_MOTIONS)))
    session = TrackSession(SessionSettings(image_size=(640, 480)))
    served = session.assess(frames_of(kruppa_sequence(seed=11, noise_px=0.5))).calibration
    assert served is not None
    alone = session.assess(critical)
    assert alone.calibration is None and not alone.refuted and 'rotation axes parallel' in alone.reason
    assert not session.assess(critical, served).refuted
    assert not session.assess(critical, scaled(served, 1.0, 1.15)).refuted
    zoomed = session.assess(critical, scaled(served, 1.15, 1.15))
    assert zoomed.refuted and 'cannot calibrate the camera itself' in zoomed.reason
    # in the session: a window that neither calibrates nor refutes leaves the calibration served, counted as
    # unconfirmed (the node's diagnostics say so); a refuting one withdraws it, as any refuting window does
    frames = [{}] * WINDOW
    assert session.record(frames, Assessment(served, ''), stamps=list(range(WINDOW))) is served
    assert (session.calibrated_until_ns, session.unconfirmed_windows) == (WINDOW - 1, 0)
    for _ in range(2):
        assert session.record(frames, alone, stamps=list(range(1, WINDOW + 1))) is None and session.last is served
    assert session.unconfirmed_windows == 2 and session.calibrated_until_ns == WINDOW - 1
    assert session.record(frames, zoomed, stamps=list(range(1, WINDOW + 1))) is None and session.last is None
