"""The camera model: distortion as OpenCV defines it, undistortion that refuses, analytic Jacobians.

Tolerances: projections agree with OpenCV's to 1e-9 px (both evaluate the same polynomial in double
precision at ~1000 px magnitudes: rounding is ~1e-13 px); undistortion inverts to its own tolerance
(1e-12 normalised, ~1e-9 px); finite differences (central, step 1e-6) agree with the analytic
Jacobians to 1e-6 relative (truncation ~step^2, rounding ~1e-16 / step).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from finite_differences import numeric

from ici_geometry import Camera, CameraKnowledge, Distortion, Intrinsics
from ici_geometry.errors import InvalidInput

K = Intrinsics(500.0, 505.0, 320.0, 240.0)
LENSES = {
    'plumb_bob': Distortion('plumb_bob', (-0.28, 0.1, 0.001, -0.002, -0.02)),  # a webcam (chessboard_right's)
    'rational_polynomial': Distortion('rational_polynomial', (-0.2, 0.05, 0.001, 0.001, 0.0, 0.1, 0.02, 0.001)),
    'equidistant': Distortion('equidistant', (0.05, -0.01, 0.002, -0.0005)),  # a fisheye
}


def points_in_view(rng, n: int = 60) -> np.ndarray:
    return np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(3, 6, n)])


@pytest.mark.parametrize('model', sorted(LENSES))
def test_projection_is_opencvs(model: str) -> None:
    import cv2

    X = points_in_view(np.random.default_rng(0))
    camera = Camera(K, LENSES[model])
    D = np.array(LENSES[model].coefficients)
    if model == 'equidistant':
        theirs, _ = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K.K, D)
    else:
        theirs, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K.K, D)
    np.testing.assert_allclose(camera.project(X), theirs.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize('model', sorted(LENSES))
def test_undistortion_inverts_the_projection(model: str) -> None:
    X = points_in_view(np.random.default_rng(1))
    camera = Camera(K, LENSES[model])
    xy, valid = camera.normalized(camera.project(X))
    assert valid.all()
    np.testing.assert_allclose(xy, X[:, :2] / X[:, 2:], atol=1e-10)
    pinhole, valid = camera.undistort_pixels(camera.project(X))
    np.testing.assert_allclose(pinhole, Camera(K).project(X), atol=1e-7)


def test_undistortion_refuses_beyond_the_fold_and_garbage() -> None:
    """k1 = -0.35 alone folds at r = 1 / sqrt(3 * 0.35) = 0.976, where the distorted radius peaks at 0.651:
    a pixel further out has no preimage, and one beyond the peak's image is refused, not mapped to a wrong radius."""
    lens = Distortion('plumb_bob', (-0.35,))
    assert lens.max_radius() == pytest.approx(1 / math.sqrt(3 * 0.35), rel=1e-9)
    camera = Camera(K, lens)
    pixels = np.array([[320 + 500 * 0.5, 240], [320 + 500 * 0.64, 240], [320 + 500 * 0.7, 240], [np.nan, 240]])
    xy, valid = camera.normalized(pixels)
    assert valid.tolist() == [True, True, False, False] and np.isnan(xy[2:]).all()
    assert lens.distort(xy[:2])[:, 0] == pytest.approx([0.5, 0.64], abs=1e-12)
    assert np.hypot(*xy[1]) < lens.max_radius()  # the branch inside the fold
    assert Distortion('plumb_bob', (0.1, 0.01)).max_radius() == math.inf  # pincushion never folds


@pytest.mark.parametrize('model', sorted(LENSES))
def test_distortion_jacobians_match_finite_differences(model: str) -> None:
    lens, step = LENSES[model], 1e-6
    xy = points_in_view(np.random.default_rng(2), 20)
    xy = xy[:, :2] / xy[:, 2:]
    _, d_xy, d_k = lens.jacobians(xy)
    np.testing.assert_allclose(d_xy, numeric(lambda e: lens.distort(xy + e), 2, step), rtol=1e-6, atol=1e-8)
    values = np.array([lens.get(name) for name in lens.names])
    moved = numeric(lambda e: lens.with_values(**dict(zip(lens.names, values + e))).distort(xy), len(values), step)
    np.testing.assert_allclose(d_k, moved, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize('model', sorted(LENSES))
def test_camera_projection_jacobians_match_finite_differences(model: str) -> None:
    camera, step = Camera(K, LENSES[model]), 1e-6
    X = points_in_view(np.random.default_rng(3), 20)
    _, d_point, d_parameters = camera.projection(X)
    np.testing.assert_allclose(d_point, numeric(lambda e: camera.project(X + e), 3, step), rtol=1e-6, atol=1e-6)
    moved = numeric(lambda e: camera.with_parameters(camera.parameters + e).project(X), len(camera.parameter_names), step)
    np.testing.assert_allclose(d_parameters, moved, rtol=1e-6, atol=1e-6)


def test_an_equidistant_point_on_the_axis_is_regular() -> None:
    """r -> 0: the fisheye scale theta_d / r -> 1 and its Jacobian stays finite (no 0 / 0)."""
    lens = LENSES['equidistant']
    distorted, d_xy, d_k = lens.jacobians(np.zeros((1, 2)))
    assert np.all(np.isfinite(d_xy)) and np.all(np.isfinite(d_k))
    np.testing.assert_allclose(distorted, 0.0)
    np.testing.assert_allclose(d_xy[0], np.eye(2))


def test_coefficients_are_validated_and_padded() -> None:
    assert Distortion('plumb_bob', (-0.1,)).coefficients == (-0.1, 0.0, 0.0, 0.0, 0.0)
    assert Distortion('equidistant', (0.1, 0.0, 0.0, 0.0, 0.0)).coefficients == (0.1, 0.0, 0.0, 0.0)  # trailing zero
    assert Distortion.none().is_identity and not LENSES['plumb_bob'].is_identity
    for model, values in (('fisheye', ()), ('equidistant', (0.1, 0, 0, 0, 0.2)), ('plumb_bob', (np.nan,))):
        with pytest.raises(InvalidInput):
            Distortion(model, values)
    with pytest.raises(InvalidInput, match='no coefficient'):
        LENSES['equidistant'].with_values(p1=0.1)


def test_camera_knowledge_names_what_a_solver_estimates() -> None:
    camera = Camera(K, LENSES['plumb_bob'], (640, 480))
    knowledge = CameraKnowledge(camera, frozenset({'f', 'u0', 'v0', 'k2', 'k1'}))
    assert knowledge.free_distortion == ('k1', 'k2')
    with pytest.raises(InvalidInput, match='cannot estimate'):
        CameraKnowledge(camera, frozenset({'k4'}))
    with pytest.raises(InvalidInput, match="excludes"):
        CameraKnowledge(camera, frozenset({'f', 'fx'}))
    with pytest.raises(InvalidInput, match='prior'):
        CameraKnowledge(camera, frozenset({'fx'}), prior=(('fy',), np.zeros(1), np.eye(1)))
    # known_std: stds of held parameters only, positive and finite (a zero is 'exact' and dropped)
    rough = CameraKnowledge(camera, frozenset({'f'}), known_std={'u0': 12.8, 'v0': 12.8, 'k3': 0.0})
    assert rough.known_std == {'u0': 12.8, 'v0': 12.8}
    for bad in ({'fx': 1.0}, {'k1': 0.01, 'k9': 1.0}, {'u0': float('nan')}, {'u0': -1.0}):
        with pytest.raises(InvalidInput, match='known_std'):
            CameraKnowledge(camera, frozenset({'f', 'k1'}), known_std=bad)
