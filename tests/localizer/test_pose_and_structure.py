"""Poses and structure from tracks alone, every intrinsic unknown and varying (Sec. 6.2, the Sec. 7.8 experiment).

Noise-free reconstructions are compared with the truth after a similarity alignment (the result
is up to scale in the first camera's frame): 1e-8 of the scene, rounding times the conditioning
of the projective fit and the upgrade with a wide margin. Nothing starts from the truth.
"""

from __future__ import annotations

import numpy as np
import pytest
from structure_scenes import orbit_scene, similarity_error, structure_scene

from ici_geometry import Degenerate, InvalidInput, Refuted
from ici_localizer.intrinsics_priors import IntrinsicsPriors
from ici_localizer.pose_and_structure import pose_and_structure, projective_residuals


def test_ten_views_of_six_points_are_recovered_exactly_from_nothing() -> None:
    """Sec. 7.8 with two more views than the minimum: every trial exact, no start near the truth."""
    for seed in range(4):
        scene = structure_scene(np.random.default_rng(seed), n_views=10, n_points=6, general=True)
        result = pose_and_structure(scene.observations, rng=seed)
        ids = sorted(result.landmarks)
        estimated = np.array([result.landmarks[i].position for i in ids])
        assert similarity_error(estimated, np.array([scene.points[i] for i in ids])) < 1e-8
        for fitted, true in zip(result.intrinsics, scene.intrinsics):
            assert abs(fitted.fx / true.fx - 1) < 1e-8 and abs(fitted.fy / true.fy - 1) < 1e-8
        np.testing.assert_allclose(result.poses[0][0], np.eye(3), atol=1e-9)
        assert not result.scale_known
        # the unit: the landmarks' median depth in the first camera
        assert np.median(estimated[:, 2]) == pytest.approx(1.0, rel=1e-12)


def test_eight_views_the_minimum_are_refused_unless_asked_and_never_wrong_when_unique() -> None:
    """At N = 8 several metric upgrades fit exactly; by default that is refused with the reason.

    With allow_minimal a trial either refuses (ambiguous) or returns; those returned are counted,
    and the wrong ones among them are the price stated in the docstring (here: at most 1 of 6). The linear
    absolute quadric finds more of the real roots than random starts alone: most trials are refused.
    """
    scene = structure_scene(np.random.default_rng(0), n_views=8, n_points=6, general=True)
    with pytest.raises(Degenerate, match='exactly 8 views'):
        pose_and_structure(scene.observations)
    returned = wrong = 0
    for seed in range(6):
        scene = structure_scene(np.random.default_rng(seed), n_views=8, n_points=6, general=True)
        try:
            result = pose_and_structure(scene.observations, rng=seed, allow_minimal=True)
        except Degenerate as exc:
            assert 'ambiguous' in str(exc)
            continue
        returned += 1
        ids = sorted(result.landmarks)
        estimated = np.array([result.landmarks[i].position for i in ids])
        wrong += similarity_error(estimated, np.array([scene.points[i] for i in ids])) > 1e-6
    assert returned >= 1 and wrong <= 1


def test_known_distance_makes_it_metric_and_noise_is_tolerated() -> None:
    scene = structure_scene(np.random.default_rng(3), n_views=12, n_points=10, sigma=0.5, general=True)
    distance = float(np.linalg.norm(scene.points[0] - scene.points[1]))
    result = pose_and_structure(scene.observations, known_distance=(0, 1, distance))
    assert result.scale_known
    ids = sorted(result.landmarks)
    estimated = np.array([result.landmarks[i].position for i in ids])
    true = np.array([scene.points[i] for i in ids])
    # 0.5 px on 10 points in 12 views with every intrinsic free: a few percent of the scene
    assert similarity_error(estimated, true) < 0.05
    assert np.linalg.norm(result.landmarks[0].position - result.landmarks[1].position) == pytest.approx(distance, rel=1e-9)
    assert 0.3 < result.sigma_px < 0.8


def test_counting_is_checked() -> None:
    scene = structure_scene(np.random.default_rng(4), n_views=7, n_points=8, general=True)
    with pytest.raises(InvalidInput, match='N >= 8'):
        pose_and_structure(scene.observations)
    scene = structure_scene(np.random.default_rng(4), n_views=9, n_points=5, general=True)
    with pytest.raises(InvalidInput, match='n >= 6'):
        pose_and_structure(scene.observations)


def test_projective_jacobian_against_finite_differences() -> None:
    rng = np.random.default_rng(5)
    cameras, points, pixels = rng.normal(size=(3, 3, 4)), rng.normal(size=(4, 5)), rng.normal(size=(3, 5, 2))
    cameras[:, 2, 3] += 10.0  # keep every point well in front
    _, jac = projective_residuals(cameras, points, pixels)
    x = np.concatenate([cameras.ravel(), points.T.ravel()])
    step = 1e-6
    for k in range(len(x)):
        delta = np.zeros(len(x))
        delta[k] = step
        plus = projective_residuals((x + delta)[:36].reshape(3, 3, 4), (x + delta)[36:].reshape(5, 4).T, pixels)[0]
        minus = projective_residuals((x - delta)[:36].reshape(3, 3, 4), (x - delta)[36:].reshape(5, 4).T, pixels)[0]
        numeric = (plus - minus) / (2 * step)
        assert np.max(np.abs(numeric - jac[:, k])) <= 1e-6 * max(np.abs(jac).max(), 1e-12)


def _scene_error(result, scene) -> float:
    ids = sorted(result.landmarks)
    return similarity_error(np.array([result.landmarks[i].position for i in ids]), np.array([scene.points[i] for i in ids]))


def test_a_wide_tilted_orbit_is_critical_for_zero_skew_alone_and_recovered_with_priors() -> None:
    """Issue 24's 200 deg orbit, noise-free, every intrinsic varying: the optical axes all pass within 0.3 m
    of one point, and zero skew alone leaves a family of exact reconstructions (refused, never returned).
    With the weak priors (aspect 1 +- 2 %, principal point +- 40 px, focal 160-2560 px) the upgrade is
    well posed: the priors pick one member of the family, whose distance from the truth is their pull on
    intrinsics that lie off their means (measured 0.05-0.34 % of the scene on four orbits; 2 % bounds it).
    """
    scene = orbit_scene(np.random.default_rng(1000))
    with pytest.raises(Degenerate):
        pose_and_structure(scene.observations, rng=0, sigma_px=0.5)
    result = pose_and_structure(scene.observations, rng=0, sigma_px=0.5, priors=IntrinsicsPriors((640, 480)))
    assert _scene_error(result, scene) < 0.02
    for fitted, true in zip(result.intrinsics, scene.intrinsics):
        assert abs(fitted.fx / true.fx - 1) < 0.02
    share = result.prior_share
    assert share.shape == (12, 4) and np.all((share >= 0) & (share <= 1))
    assert share.max() > 0.01  # on a critical motion the priors carry part of the information


def test_orbits_at_half_a_pixel_with_priors_are_recovered_within_their_noise() -> None:
    """0.5 px on a 100 deg tilted arc and on a turntable (no tilt), with the priors: within 5 % of the scene
    (the issue's line between recovered and wrong; measured 0.3-1.4 %)."""
    priors = IntrinsicsPriors((640, 480))
    for seed, arc, tilt in ((1001, 100.0, 35.0), (1002, 200.0, 0.0)):
        scene = orbit_scene(np.random.default_rng(seed), sigma=0.5, arc_deg=arc, max_tilt_deg=tilt)
        result = pose_and_structure(scene.observations, rng=seed, sigma_px=0.5, priors=priors)
        assert _scene_error(result, scene) < 0.05
        assert 0.3 < result.sigma_px < 0.8


def test_priors_that_contradict_the_tracks_are_refused_as_such() -> None:
    """Intrinsics drawn with aspect 0.9-1.1 against a prior of 1 +- 2 %: the pixels alone fit, the priors do not."""
    scene = structure_scene(np.random.default_rng(3), n_views=12, n_points=10, sigma=0.5, general=True)
    with pytest.raises(Refuted, match='priors contradict'):
        pose_and_structure(scene.observations, rng=0, sigma_px=0.5, priors=IntrinsicsPriors((640, 480)))


def test_a_near_critical_orbit_with_zero_skew_alone_is_refused_not_returned_wrong() -> None:
    """A 200 deg tilted orbit at 0.5 px, zero skew alone: the fit settles on a member of the near-critical
    family with fy/fx 0.64-0.72 and the principal point 280 px off, 33 % of the scene from the truth and
    outside its own covariance. No lens makes that camera: refused, with the way out (priors) named."""
    scene = orbit_scene(np.random.default_rng(7007), sigma=0.5)
    with pytest.raises(Refuted, match='no lens makes'):
        pose_and_structure(scene.observations, rng=7, sigma_px=0.5)
    result = pose_and_structure(scene.observations, rng=7, sigma_px=0.5, priors=IntrinsicsPriors((640, 480)))
    assert _scene_error(result, scene) < 0.05
