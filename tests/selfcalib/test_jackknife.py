"""The views' delete-group jackknife in the reported intrinsics covariance (bundle.view_jackknife_covariance)."""

from __future__ import annotations

import numpy as np
import pytest

from ici_geometry.scene import zoom_sequence
from ici_selfcalib import bundle
from ici_selfcalib.tracks import calibrate_from_tracks


def focus_breathing_tracks(seed: int, jitter: float):
    """12 views of an orbit, one camera whose focal length breathes by N(0, jitter) from view to view."""
    sequence = zoom_sequence(seed=seed, n_frames=12, focal_range=(800.0, 800.0), aspect=1.0, focus_jitter=jitter,
                             principal_drift_px=0.0, principal_jitter_px=0.0, noise_px=0.5)
    tracks = [dict(zip(map(int, f.ids), map(tuple, f.pixels))) for f in sequence.frames]
    truth = np.mean([[f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.u0, f.intrinsics.v0] for f in sequence.frames],
                    axis=0)
    return tracks, truth


def pooled_rms_z(monkeypatch, jackknife: bool) -> float:
    if not jackknife:
        monkeypatch.setattr(bundle, 'view_jackknife_covariance', lambda *args, **kwargs: None)
    z = []
    for seed in range(4):
        tracks, truth = focus_breathing_tracks(seed, 0.005)
        c = calibrate_from_tracks(tracks, (640, 480), max_focal_variation=None)  # 0.5 %: below any zoom test
        z.extend((np.array([c.fx, c.fy, c.u0, c.v0]) - truth) / np.sqrt(np.diag(c.covariance))[:4])
    return float(np.sqrt(np.mean(np.square(z))))


def test_focus_breathing_between_views_is_in_the_reported_std(monkeypatch) -> None:
    """Focal lengths breathing by 0.5 % (4 px) from view to view: no per-observation model sees it, and the
    sandwich's stds come out 2-3x too small (fx and u0 errors of 3-5 of them). With the jackknife the errors
    over their stds are unit-scale. For honest stds the rms over these 16 values has its 99.9 % quantile
    at sqrt(chi2_16(0.999) / 16) = 1.57; measured: 1.1 with the jackknife, 2.3 without."""
    assert pooled_rms_z(monkeypatch, jackknife=True) < 1.7
    assert pooled_rms_z(monkeypatch, jackknife=False) > 1.7


def test_the_jackknife_needs_enough_views_and_is_positive_semidefinite() -> None:
    tracks, _ = focus_breathing_tracks(0, 0.005)
    c = calibrate_from_tracks(tracks, (640, 480), max_focal_variation=None)
    covariance = bundle.view_jackknife_covariance(c.reconstruction, tracks)
    assert covariance is not None and covariance.shape == c.covariance.shape
    assert np.linalg.eigvalsh(covariance).min() > -1e-9 * np.trace(covariance)
    # the reported covariance is at least the jackknife's in every direction
    assert np.linalg.eigvalsh(c.covariance - covariance).min() > -1e-9 * np.trace(c.covariance)
    fewer = c.reconstruction.copy()
    for frame in sorted(fewer.cameras)[bundle.JACKKNIFE_MIN_VIEWS - 1:]:
        del fewer.cameras[frame]
    assert bundle.view_jackknife_covariance(fewer, tracks) is None


def test_at_least_is_the_larger_covariance_in_every_direction() -> None:
    a = np.diag([4.0, 1.0])
    b = np.array([[1.0, 0.0], [0.0, 9.0]])
    c = bundle.at_least(a, b)
    assert np.allclose(c, np.diag([4.0, 9.0]))
    rng = np.random.default_rng(2)
    for _ in range(20):
        x, y = rng.normal(size=(2, 3, 3))
        a, b = x @ x.T, y @ y.T
        c = bundle.at_least(a, b)
        for d in rng.normal(size=(10, 3)):
            assert d @ c @ d >= max(d @ a @ d, d @ b @ d) - 1e-9 * np.trace(c)
    assert bundle.at_least(a, a) == pytest.approx(a)


def test_an_extended_calibration_keeps_the_full_solves_jackknife_as_its_floor() -> None:
    from ici_selfcalib.incremental import WarmStart, extend_calibration

    tracks, _ = focus_breathing_tracks(1, 0.005)
    stamps = list(range(100, 100 + len(tracks)))
    full = calibrate_from_tracks(tracks[:11], (640, 480), max_focal_variation=None)
    assert full.between_view_covariance is not None
    start = WarmStart.after(full, stamps[:11])
    extended = extend_calibration(start, tracks, stamps, (640, 480), max_focal_variation=None)
    assert np.allclose(extended.between_view_covariance, full.between_view_covariance)
    difference = extended.covariance - extended.between_view_covariance
    assert np.linalg.eigvalsh(difference).min() > -1e-9 * np.trace(extended.covariance)
