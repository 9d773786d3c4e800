"""The synthetic zoom sequence is deterministic and internally consistent."""

import numpy as np
import pytest

from ici_geometry import project
from ici_geometry.scene import zoom_sequence


def test_same_seed_same_sequence_other_seed_other_sequence() -> None:
    # a and b run the same code on the same machine in one process, so they agree bit for bit;
    # across machines only "the same meaning" holds (tests/bags: the committed bags regenerate)
    a, b, c = zoom_sequence(seed=3, n_frames=5), zoom_sequence(seed=3, n_frames=5), zoom_sequence(seed=4, n_frames=5)
    for fa, fb in zip(a.frames, b.frames):
        np.testing.assert_array_equal(fa.pixels, fb.pixels)
        assert fa.intrinsics == fb.intrinsics
    assert not np.array_equal(a.landmarks, c.landmarks)


def test_observations_are_the_true_projections_plus_the_stated_noise() -> None:
    noise = 0.8
    seq = zoom_sequence(seed=0, noise_px=noise)
    residuals = []
    for frame in seq.frames:
        known = np.searchsorted(seq.landmark_ids, frame.ids)
        pixels, depth = project(frame.intrinsics.K, frame.R, frame.t, seq.landmarks[known])
        np.testing.assert_allclose(pixels, frame.true_pixels, atol=1e-9)
        assert np.all(depth > 0)
        assert np.all((frame.true_pixels >= -0.5) & (frame.true_pixels < np.array(seq.image_size) - 0.5))
        residuals.append(frame.pixels - frame.true_pixels)
    r = np.concatenate(residuals).ravel()
    # sample std of N ~ 34k Gaussian samples: relative standard error 1/sqrt(2N) ~ 0.4%; allow 3%
    assert np.std(r) == pytest.approx(noise, rel=0.03)
    assert abs(np.mean(r)) < 5 * noise / np.sqrt(r.size)


def test_intrinsics_change_every_frame_along_a_zoom_ramp_with_zero_skew() -> None:
    seq = zoom_sequence(seed=0, focal_range=(600.0, 1100.0))
    fx = np.array([f.intrinsics.fx for f in seq.frames])
    assert np.all(np.diff(fx) != 0)
    assert fx[0] == pytest.approx(600, rel=0.02) and fx[-1] == pytest.approx(1100, rel=0.02)
    assert all(f.intrinsics.skew == 0 for f in seq.frames)
    assert min(len(f.ids) for f in seq.frames) > 100  # enough landmarks in view at full zoom


def test_invalid_parameters_are_rejected() -> None:
    with pytest.raises(ValueError):
        zoom_sequence(n_frames=0)
    with pytest.raises(ValueError):
        zoom_sequence(noise_px=-1)
