"""Poses and structure from tracks alone, every intrinsic unknown and varying (Sec. 6.2, the Sec. 7.8 experiment).

Noise-free reconstructions are compared with the truth after a similarity alignment (the result
is up to scale in the first camera's frame): 1e-8 of the scene, rounding times the conditioning
of the projective fit and the upgrade with a wide margin. Nothing starts from the truth.
"""

from __future__ import annotations

import numpy as np
import pytest
from structure_scenes import similarity_error, structure_scene

from ici_geometry import Degenerate, InvalidInput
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


def test_eight_views_the_minimum_are_refused_unless_asked_and_never_wrong_when_unique() -> None:
    """At N = 8 several metric upgrades fit exactly; by default that is refused with the reason.

    With allow_minimal a trial either refuses (ambiguous) or returns; those returned are counted,
    and the wrong ones among them are the price stated in the docstring (here: at most 1 of 6).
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
    assert returned >= 2 and wrong <= 1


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
