"""Camera model, rotations and P decomposition."""

import numpy as np
import pytest

from ici_geometry import (
    Intrinsics,
    decompose_projection,
    look_at,
    project,
    projection_matrix,
    quaternion_xyzw_from_rotation,
    rotation_angle_deg,
    rotation_from_quaternion_xyzw,
    rotation_from_rotvec,
)


def random_camera(rng: np.random.Generator, skew: float = 0.0):
    intrinsics = Intrinsics(rng.uniform(400, 1500), rng.uniform(400, 1500), rng.uniform(200, 500), rng.uniform(150, 400), skew)
    R = rotation_from_rotvec(rng.normal(size=3))
    t = rng.normal(size=3) * 3
    return intrinsics, R, t


@pytest.mark.parametrize('seed', range(20))
@pytest.mark.parametrize('skew', [0.0, -1.9])
def test_decompose_projection_recovers_k_r_t_for_any_scale_and_sign(seed: int, skew: float) -> None:
    rng = np.random.default_rng(seed)
    intrinsics, R, t = random_camera(rng, skew)
    scale = rng.choice([-1, 1]) * rng.uniform(1e-3, 1e3)  # VGG P files have arbitrary scale and sign
    K, R_est, t_est = decompose_projection(scale * projection_matrix(intrinsics.K, R, t))
    # float64 RQ on a well-conditioned 3x3: errors at the 1e-12 relative level
    np.testing.assert_allclose(K, intrinsics.K, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-9)
    assert np.linalg.det(R_est) == pytest.approx(1.0)


def test_decompose_projection_rejects_a_camera_at_infinity() -> None:
    P = np.hstack([np.ones((3, 3)), np.ones((3, 1))])
    with pytest.raises(ValueError, match='singular'):
        decompose_projection(P)


def test_project_puts_the_principal_point_on_the_optical_axis() -> None:
    intrinsics = Intrinsics(800, 820, 321.5, 242.25)
    pixels, depth = project(intrinsics.K, np.eye(3), np.zeros(3), [[0, 0, 5.0], [1.0, -2.0, 4.0]])
    np.testing.assert_allclose(pixels[0], [321.5, 242.25])
    np.testing.assert_allclose(pixels[1], [321.5 + 800 / 4, 242.25 - 2 * 820 / 4])
    np.testing.assert_allclose(depth, [5.0, 4.0])


def test_intrinsics_from_matrix_normalises_and_validates() -> None:
    K = 2.0 * Intrinsics(700, 710, 300, 200, 0.5).K
    normalised = Intrinsics.from_matrix(K)
    expected = Intrinsics(700, 710, 300, 200, 0.5)
    # one division per entry: within an ulp of the expected values
    assert np.allclose([normalised.fx, normalised.fy, normalised.u0, normalised.v0, normalised.skew],
                       [expected.fx, expected.fy, expected.u0, expected.v0, expected.skew], rtol=1e-15, atol=0)
    with pytest.raises(ValueError, match='upper triangular'):
        Intrinsics.from_matrix(np.ones((3, 3)))
    with pytest.raises(ValueError, match='finite'):
        Intrinsics.from_matrix(np.full((3, 3), np.nan))


def test_scaled_intrinsics_follow_the_pixel_centre_convention() -> None:
    # a 2x2 block of pixels whose centres are 0 and 1 becomes one pixel with centre 0
    half = Intrinsics(1000, 1000, 0.5, 0.5).scaled(0.5)
    assert np.allclose([half.fx, half.u0, half.v0], [500.0, 0.0, 0.0], rtol=1e-15, atol=1e-12)


def test_look_at_points_the_optical_axis_at_the_target_with_y_down() -> None:
    center, target = np.array([1.0, 2.0, 1.5]), np.array([10.0, -1.0, 0.5])
    R = look_at(center, target)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    in_camera = R @ (target - center)
    np.testing.assert_allclose(in_camera[:2], 0.0, atol=1e-12)
    assert in_camera[2] > 0
    assert (R @ np.array([0, 0, 1.0]))[1] < 0  # world up is image up (negative y)
    with pytest.raises(ValueError, match='parallel'):
        look_at(center, center + [0, 0, 3])


@pytest.mark.parametrize('seed', range(10))
def test_quaternions_are_ros_ordered_canonical_and_invert_exactly(seed: int) -> None:
    R = rotation_from_rotvec(np.random.default_rng(seed).normal(size=3) * 2)
    q = quaternion_xyzw_from_rotation(R)
    assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
    assert rotation_angle_deg(rotation_from_quaternion_xyzw(q), R) < 1e-12
    np.testing.assert_allclose(rotation_from_quaternion_xyzw(q), R, atol=1e-14)


def test_rotation_from_quaternion_rejects_garbage() -> None:
    with pytest.raises(ValueError, match='quaternion'):
        rotation_from_quaternion_xyzw([0, 0, 0, 0])
    with pytest.raises(ValueError, match='quaternion'):
        rotation_from_quaternion_xyzw([np.nan, 0, 0, 1])


def test_quaternion_from_rotation_agrees_with_scipy_in_every_branch() -> None:
    """Shepperd's four branches (trace, or the largest diagonal entry, dominates) against scipy."""
    from scipy.spatial.transform import Rotation

    from ici_geometry import quaternion_xyzw_from_rotation, rotation_from_quaternion_xyzw

    rng = np.random.default_rng(12)
    rotations = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    rotations += list(Rotation.random(200, random_state=rng).as_matrix())
    for R in rotations:
        q = quaternion_xyzw_from_rotation(R)
        expected = Rotation.from_matrix(R).as_quat()
        expected = -expected if expected[3] < 0 else expected
        # w = 0 (a half turn) leaves the sign free: compare the rotations there
        assert np.allclose(q, expected, atol=1e-12) or (abs(q[3]) < 1e-12 and np.allclose(rotation_from_quaternion_xyzw(q), R, atol=1e-12))
        assert q[3] >= 0 and abs(np.linalg.norm(q) - 1.0) < 1e-15
