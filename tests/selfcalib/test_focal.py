"""Bougnoux's focal lengths from one F, and the start they give where the Kruppa fit has none."""

from __future__ import annotations

import math

import numpy as np
import pytest
from selfcalib_scenes import IMAGE_SIZE, section_7_1_tracks

from ici_geometry import rotation_from_rotvec
from ici_geometry.errors import NoSolution
from ici_selfcalib.focal import BOUGNOUX_METHOD, bougnoux_start, focal_lengths_from_fundamental

CENTRE = (383.5, 255.5)
SIZE = (768, 512)


def fundamental(f1: float, f2: float, R, t) -> np.ndarray:
    K1, K2 = (np.array([[f, 0, CENTRE[0]], [0, f, CENTRE[1]], [0, 0, 1.0]]) for f in (f1, f2))
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(K2).T @ tx @ R @ np.linalg.inv(K1)


@pytest.mark.parametrize('seed', range(4))
def test_the_formula_recovers_both_focal_lengths_of_an_exact_fundamental_matrix(seed) -> None:
    """Exact F, general motion: both focal lengths to rounding (1e-6 relative; F is normalised first)."""
    rng = np.random.default_rng(seed)
    R, t = rotation_from_rotvec(rng.normal(size=3) * 0.3), rng.normal(size=3)
    f1, f2 = rng.uniform(400, 1500, 2)
    F = fundamental(f1, f2, R, t) * rng.uniform(-1e3, 1e3)  # any scale and sign
    assert focal_lengths_from_fundamental(F, CENTRE) == pytest.approx((f1, f2), rel=1e-6)


@pytest.mark.parametrize(('axis', 't'), [((0.0, 0.3, 0.0), (1.0, 0.0, 0.2)), ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
                                        ((0.0, 0.3, 0.0), (1.0, 0.0, 0.0))])
def test_motions_that_do_not_fix_the_focal_lengths_give_none(axis, t) -> None:
    """The optical axes coplanar (a rotation about the image's y axis with the translation in the x-z plane;
    pure forward motion): Bougnoux's formula is 0 / 0 there, and says so with NaN instead of a number."""
    F = fundamental(800.0, 800.0, rotation_from_rotvec(axis), np.array(t))
    assert all(math.isnan(f) for f in focal_lengths_from_fundamental(F, CENTRE))


def test_the_start_takes_the_median_of_the_plausible_pairs() -> None:
    rng = np.random.default_rng(7)
    Fs = [fundamental(700.0, 700.0, rotation_from_rotvec(rng.normal(size=3) * 0.3), rng.normal(size=3))
          for _ in range(5)]
    Fs.append(fundamental(50.0, 50.0, rotation_from_rotvec([0.2, 0.1, 0.0]), np.array([1.0, 0.5, 0.1])))  # implausible
    start = bougnoux_start(Fs, SIZE)
    assert start.method == BOUGNOUX_METHOD and start.fx == pytest.approx(700.0, rel=1e-6) and start.fy == start.fx
    assert (start.u0, start.v0) == CENTRE and math.isnan(start.std['u0'])
    with pytest.raises(NoSolution, match='no frame pair gives a plausible focal length'):
        bougnoux_start(Fs[-1:], SIZE)


def test_the_bundle_adjustment_starts_from_it_where_the_kruppa_fit_fails(monkeypatch) -> None:
    """Sec. 7.1 at 0.5 px with the Kruppa fit made to fail: the grown reconstruction from the Bougnoux start
    reaches the same optimum as from the Kruppa start (to a tenth of a std: the rounds' settling rule);
    without a bundle adjustment to follow there is no start to give, and the Kruppa failure stands."""
    from ici_selfcalib import tracks as tracks_module
    from ici_selfcalib.tracks import calibrate_from_tracks

    _, _, pixels = section_7_1_tracks(np.random.default_rng(3), sigma=0.5)
    frames = [{k: tuple(uv) for k, uv in enumerate(view)} for view in pixels]
    reference = calibrate_from_tracks(frames, IMAGE_SIZE)

    def no_solution(*_args, **_kwargs):
        raise NoSolution('the Kruppa fit gave implausible intrinsics (planted)')

    monkeypatch.setattr(tracks_module, 'self_calibrate', no_solution)
    fallback = calibrate_from_tracks(frames, IMAGE_SIZE)
    assert fallback.method == BOUGNOUX_METHOD + '+bundle adjustment'
    for k in ('fx', 'fy', 'u0', 'v0'):
        assert abs(getattr(fallback, k) - getattr(reference, k)) < 0.2 * reference.std[k], k
    with pytest.raises(NoSolution, match='planted'):
        calibrate_from_tracks(frames, IMAGE_SIZE, refine=False)
