"""Sessions: keyframe selection from tracks and from images, and the pure assess / record split."""

from __future__ import annotations

import numpy as np
import pytest

from ici_selfcalib.session import ImageSession, SessionSettings, TrackSession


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
    calibration, reason = session.assess(frames)
    assert calibration is None and '2 keyframes' in reason and session.last_reason == 'no keyframes yet'
    session.record(frames, calibration, reason)
    assert session.last_reason == reason and session.calibrations == 0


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
