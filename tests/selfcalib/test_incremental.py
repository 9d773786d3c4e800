"""The incremental solve: a new keyframe registered into the last reconstruction, checked as a full solve is."""

from __future__ import annotations

import numpy as np
import pytest

from ici_geometry import Refuted
from ici_geometry.scene import kruppa_sequence
from ici_selfcalib.images import FEATURE_ID_SPAN, build_tracks
from ici_selfcalib.incremental import INCREMENTAL_METHOD, StartUnusable, WarmStart, extend_calibration
from ici_selfcalib.session import SessionSettings, TrackSession
from ici_selfcalib.tracks import calibrate_from_tracks


def general_motion(seed: int, n_frames: int = 8) -> tuple:
    """Sec. 7.1's camera and scene (200 points seen by every view, 0.5 px) from ``n_frames`` - 1 random general
    displacements of the reference view (6-10 deg about random axes): no critical motion among any of them."""
    rng = np.random.default_rng(seed)
    motions = []
    for _ in range(n_frames - 1):
        axis = rng.normal(size=3)
        motions.append((tuple(rng.uniform(-700, 700, 3)), tuple(axis / np.linalg.norm(axis)), float(rng.uniform(6, 10))))
    return kruppa_sequence(seed=seed, noise_px=0.5, n_points=200, motions=tuple(motions), chained=False)


def constant_camera(seed: int, n_frames: int = 8, zoom_from: int | None = None, zoom: float = 1.0):
    """Frames (id -> pixel), stamps and image size of :func:`general_motion`; from frame ``zoom_from`` on the
    focal lengths are ``zoom`` times longer (the same points and poses, reprojected)."""
    sequence = general_motion(seed, n_frames)
    rng = np.random.default_rng(seed + 1000)
    frames = []
    for k, f in enumerate(sequence.frames):
        if zoom_from is not None and k >= zoom_from:
            K = f.intrinsics.K @ np.diag([zoom, zoom, 1.0])
            K[:2, 2] = f.intrinsics.K[:2, 2]
            x = (sequence.landmarks @ f.R.T + f.t) @ K.T
            pixels = x[:, :2] / x[:, 2:] + rng.normal(0.0, 0.5, (len(x), 2))
            inside = np.all((pixels >= 0) & (pixels < sequence.image_size), axis=1)
            frames.append(dict(zip(f.ids[inside].tolist(), map(tuple, pixels[inside]))))
        else:
            frames.append(dict(zip(f.ids.tolist(), map(tuple, f.pixels))))
    return frames, [int(f.stamp_ns) for f in sequence.frames], sequence.image_size


def start_from(frames, stamps, image_size) -> WarmStart:
    return WarmStart.after(calibrate_from_tracks(frames, image_size), stamps)


@pytest.mark.parametrize('seed', range(2))
def test_an_extended_window_lands_where_a_full_solve_of_it_does(seed) -> None:
    """Both are the bundle adjustment's optimum of the same tracks, reached from two starts; the rounds stop
    once K moves less than 0.1 std a round, so they agree to a few tenths of a std (0.5 allowed)."""
    frames, stamps, size = constant_camera(seed)
    start = start_from(frames[:5], stamps[:5], size)
    extended = extend_calibration(start, frames, stamps, size, max_focal_variation=0.02)
    full = calibrate_from_tracks(frames, size)
    assert extended.method == INCREMENTAL_METHOD and extended.reconstruction is not None
    for k in ('fx', 'fy', 'u0', 'v0'):
        assert abs(getattr(extended, k) - getattr(full, k)) < 0.5 * full.std[k], k
        assert extended.std[k] == pytest.approx(full.std[k], rel=0.1), k  # the same information, the same std
    assert len(extended.reconstruction.cameras) == len(frames)


def test_the_incremental_solve_tests_constancy_as_the_full_one_does() -> None:
    """Five keyframes at one focal length start it; three more zoomed 1.2 % in, against a limit of 0.5 %: the
    extended window's focal length per keyframe refutes constant intrinsics (the fit is still at the noise
    level, so the incremental path is the one that decides)."""
    frames, stamps, size = constant_camera(0)
    zooming, _, _ = constant_camera(0, zoom_from=5, zoom=1.012)
    start = start_from(frames[:5], stamps[:5], size)
    with pytest.raises(Refuted, match='intrinsics not constant'):
        extend_calibration(start, zooming, stamps, size, max_focal_variation=0.005)
    extend_calibration(start, frames, stamps, size, max_focal_variation=0.005)  # the constant camera passes


@pytest.mark.parametrize('zoom', [1.025, 1.15])
def test_a_zoom_is_refuted_whichever_solve_sees_it(zoom) -> None:
    """Five keyframes at one focal length are served; three more zoom in. An extended fit too poor to be the
    same camera model (RMS beyond 1.5x its start's) hands over to the full solve, which refutes it."""
    frames, stamps, size = constant_camera(3)
    zooming, _, _ = constant_camera(3, zoom_from=5, zoom=zoom)
    session = TrackSession(SessionSettings(image_size=size, keyframe_parallax_px=0.0))
    for stamp, frame in zip(stamps[:5], frames[:5]):
        session.add_frame(stamp, np.array(list(frame)), np.array(list(frame.values())))
    assert session.calibrate() is not None and session.warm is not None
    for stamp, frame in zip(stamps[5:], zooming[5:]):
        session.add_frame(stamp, np.array(list(frame)), np.array(list(frame.values())))
    assert session.calibrate() is None and session.last is None and session.warm is None
    assert session.last_reason.startswith('intrinsics not constant') and session.last_solve
    with pytest.raises(Refuted):
        calibrate_from_tracks(zooming, size)


def test_a_start_that_cannot_be_extended_says_why(monkeypatch) -> None:
    from dataclasses import replace

    from ici_selfcalib import incremental

    frames, stamps, size = constant_camera(4)
    start = start_from(frames[:5], stamps[:5], size)
    adjust_rounds = incremental.adjust_rounds

    def still_descending(reconstruction, tracks):  # an adjustment the iteration cap stopped
        reconstruction, fit = adjust_rounds(reconstruction, tracks)
        return reconstruction, replace(fit, converged=False)

    monkeypatch.setattr(incremental, 'adjust_rounds', still_descending)
    with pytest.raises(StartUnusable, match='did not converge'):
        extend_calibration(start, frames, stamps, size, max_focal_variation=0.02)
    monkeypatch.undo()
    with pytest.raises(StartUnusable, match='no keyframe of the last full solve'):
        extend_calibration(start, frames[5:], stamps[5:], size, max_focal_variation=0.02)
    # focal lengths beyond 10 image sizes (an 80-px-wide image for the scene's 840 px): the full solve's limit
    with pytest.raises(StartUnusable, match=r'outside 0.1-10x the image size'):
        extend_calibration(start, frames, stamps, (80, 60), max_focal_variation=0.02)
    renamed = {k + 10**9: uv for k, uv in frames[5].items()}  # a keyframe that shares no track with the reconstruction
    with pytest.raises(StartUnusable, match=r'keyframe\(s\) \[5\] could not be registered'):
        extend_calibration(start, frames[:5] + [renamed], stamps[:6], size, max_focal_variation=0.02)


def test_a_session_solves_fully_once_then_incrementally_and_fully_again_when_it_must() -> None:
    frames, stamps, size = constant_camera(5, n_frames=10)
    session = TrackSession(SessionSettings(image_size=size, keyframe_parallax_px=0.0, window=6))
    solves = []
    for stamp, frame in zip(stamps, frames):
        assert session.add_frame(stamp, np.array(list(frame)), np.array(list(frame.values())))
        if len(session.keyframes) >= 4:
            assert session.calibrate() is not None, session.last_reason
            solves.append(session.last_solve)
    # the window of 6 turns over: after 6 keyframes none of the first full solve's is left
    assert solves[0] == 'full' and solves[1:6] == ['incremental'] * 5
    assert solves[6] == 'full (no keyframe of the last full solve is left in the window)'
    assert session.solves == {'full': 2, 'incremental': 5}
    session.reset()
    assert session.warm is None


def test_image_tracks_keep_their_ids_as_images_come_and_go() -> None:
    """Named by their first feature, a track has the same id in a window with and without a later image."""
    points = [np.arange(10.0).reshape(5, 2) + 100 * i for i in range(3)]
    matches = {(0, 1): [(0, 0), (1, 1)], (1, 2): [(0, 3), (2, 2)]}
    first = build_tracks(points[:2], {(0, 1): matches[(0, 1)]}, image_ids=[7, 8])
    both = build_tracks(points, matches, image_ids=[7, 8, 9])
    assert set(first[0]) == {7 * FEATURE_ID_SPAN, 7 * FEATURE_ID_SPAN + 1}
    assert set(both[0]) == set(first[0]) and set(both[2]) == {7 * FEATURE_ID_SPAN, 8 * FEATURE_ID_SPAN + 2}
    dropped = build_tracks(points[1:], {(0, 1): matches[(1, 2)]}, image_ids=[8, 9])  # image 7 left the window
    assert set(dropped[1]) == {8 * FEATURE_ID_SPAN, 8 * FEATURE_ID_SPAN + 2}
