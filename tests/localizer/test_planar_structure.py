"""Rotation about Z and ceiling structure (Sec. 6.1): exact without noise, honest refusals, and its Jacobian.

Noise-free: the angles and the structure come out to rounding (1e-9 rad, 1e-9 m over a 6 m
ceiling, the equations' conditioning times machine epsilon with a wide margin). With 0.5 px of
noise on 12 points seen from 2.5 m at f ~ 600 px, a pixel is ~4 mm on the ceiling; the structure
must be within 5 cm and the angles within 0.5 deg (about ten times the first-order spread).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ici_geometry import Degenerate, Intrinsics, InvalidInput, project
from ici_localizer.planar_structure import equation_rows, invariant_equations, planar_motion_and_structure


def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def ceiling_views(rng, n: int, angles, sigma: float = 0.0):
    """A camera looking up at n ceiling points (Z = 0) from 2-3 m below, turned by each angle, zooming."""
    points = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), np.zeros(n)])
    views = []
    for angle in angles:
        K = Intrinsics(rng.uniform(450, 800), rng.uniform(450, 800), 320 + rng.normal(0, 20), 240 + rng.normal(0, 20))
        t = np.array([rng.normal(0, 0.5), rng.normal(0, 0.5), rng.uniform(2.0, 3.0)])
        pixels, depth = project(K.K, _rz(angle), t, points)
        assert np.all(depth > 0)
        pixels = pixels + rng.normal(0, sigma, pixels.shape) if sigma else pixels
        views.append({i: pixels[i] for i in range(n)})
    return points, views


def _wrapped(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize(('n', 'views'), [(4, 2), (6, 3), (10, 5)])
def test_noise_free_angles_and_structure_are_exact(n, views) -> None:
    """(4, 2) is the paper's minimal case: 4 ceiling points, a reference view and one more."""
    for seed in range(5):
        rng = np.random.default_rng(seed)
        angles = np.concatenate([[0.3], rng.uniform(-np.pi, np.pi, views - 1)])
        points, observations = ceiling_views(rng, n, angles)
        result = planar_motion_and_structure(observations, reference_angle=0.3,
                                             known_length=(0, 1, float(np.linalg.norm(points[0] - points[1]))))
        assert np.max(np.abs(_wrapped(result.angles - angles))) < 1e-9
        relative = points[:, :2] - points[0, :2]
        assert max(np.linalg.norm(result.points[i] - relative[i]) for i in range(n)) < 1e-9
        assert result.scale_known and result.origin == 0


def test_without_a_known_length_the_scale_is_the_first_pair() -> None:
    rng = np.random.default_rng(7)
    points, observations = ceiling_views(rng, 8, [0.0, 1.0, -2.0])
    result = planar_motion_and_structure(observations)
    assert not result.scale_known
    assert np.linalg.norm(result.points[1] - result.points[0]) == pytest.approx(1.0, abs=1e-12)
    scale = np.linalg.norm(points[1, :2] - points[0, :2])
    assert np.linalg.norm(result.points[5] * scale - (points[5, :2] - points[0, :2])) < 1e-9


def test_noisy_views_are_close() -> None:
    rng = np.random.default_rng(8)
    angles = [0.0, 0.8, -1.4, 2.5]
    points, observations = ceiling_views(rng, 12, angles, sigma=0.5)
    result = planar_motion_and_structure(observations, known_length=(0, 1, float(np.linalg.norm(points[0] - points[1]))))
    assert np.max(np.abs(_wrapped(result.angles - angles))) < math.radians(0.5)
    relative = points[:, :2] - points[0, :2]
    assert max(np.linalg.norm(result.points[i] - relative[i]) for i in range(12)) < 0.05


def test_refusals() -> None:
    rng = np.random.default_rng(9)
    _, observations = ceiling_views(rng, 6, [0.0, 0.0, 0.0])  # translation only: X and Y scales not separable
    with pytest.raises(Degenerate, match='turned'):
        planar_motion_and_structure(observations)
    _, observations = ceiling_views(rng, 3, [0.0, 1.0])
    with pytest.raises(InvalidInput, match='at least 4'):
        planar_motion_and_structure(observations)
    with pytest.raises(InvalidInput, match='2 views'):
        planar_motion_and_structure(observations[:1])
    line = [{i: np.array([100.0 + 10 * i, 50.0 + 5 * i]) for i in range(5)}, {i: np.array([30.0 + 7 * i, 90.0 - 3 * i]) for i in range(5)}]
    with pytest.raises(Degenerate, match='collinear'):
        planar_motion_and_structure(line)


def test_equation_jacobian_against_finite_differences() -> None:
    rng = np.random.default_rng(10)
    _, observations = ceiling_views(rng, 6, [0.0, 0.9, -1.7], sigma=0.3)
    blocks = []
    for view in observations:
        d = np.array([view[i] - view[0] for i in range(6)])
        blocks.append(equation_rows(d[:, 0], d[:, 1], int(np.argmax(np.abs(d[:, 0]))), int(np.argmax(np.abs(d[:, 1]))), 6))
    z = rng.normal(size=10)
    z /= np.linalg.norm(z)
    basis = np.linalg.svd(z[None, :])[2][1:].T
    free = np.array([0.8, -1.6])
    _, jac = invariant_equations(blocks, 0.0, free, z, basis)
    step = 1e-6
    for k in range(jac.shape[1]):
        delta = np.zeros(jac.shape[1])
        delta[k] = step
        plus = invariant_equations(blocks, 0.0, free + delta[:2], z + basis @ delta[2:], basis)[0]
        minus = invariant_equations(blocks, 0.0, free - delta[:2], z - basis @ delta[2:], basis)[0]
        numeric = (plus - minus) / (2 * step)
        assert np.max(np.abs(numeric - jac[:, k])) <= 1e-6 * max(np.abs(jac).max(), 1e-12)
