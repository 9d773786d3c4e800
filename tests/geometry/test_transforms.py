"""Rigid transforms, the transform buffer and the covariance carried through a fixed offset.

Every comparison is of float64 arithmetic on O(1) numbers a few operations deep: 1e-12 is
hundreds of ulps, far below any error a wrong formula would give (>= 1e-3 here).
"""

from __future__ import annotations

import numpy as np
import pytest

from ici_geometry import rotation_from_rotvec, rotvec_from_rotation
from ici_geometry.errors import InvalidInput
from ici_geometry.transforms import (
    Rigid,
    TransformBuffer,
    TransformUnavailable,
    carried_pose_covariance,
    carried_pose_jacobian,
    interpolate,
)

TIGHT = 1e-12


def random_rigid(rng: np.random.Generator, scale: float = 2.0) -> Rigid:
    return Rigid(rotation_from_rotvec(rng.normal(size=3)), scale * rng.normal(size=3))


def assert_same(a: Rigid, b: Rigid, tol: float = TIGHT) -> None:
    np.testing.assert_allclose(a.R, b.R, atol=tol)
    np.testing.assert_allclose(a.t, b.t, atol=tol)


def test_a_transform_round_trips_through_xyz_quaternion_and_composes_with_its_inverse_to_identity():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = random_rigid(rng)
        assert_same(Rigid.from_xyz_quaternion(a.xyz_quaternion()), a)
        assert_same(a @ ~a, Rigid.identity())
        b, c = random_rigid(rng), random_rigid(rng)
        assert_same((a @ b) @ c, a @ (b @ c))
        points = rng.normal(size=(5, 3))
        np.testing.assert_allclose((a @ b).apply(points), a.apply(b.apply(points)), atol=TIGHT)


def test_camera_in_world_is_the_inverse_of_the_world_to_camera_pose():
    rng = np.random.default_rng(1)
    R, t = rotation_from_rotvec(rng.normal(size=3)), rng.normal(size=3)  # noqa: N806
    camera = Rigid.camera_in_world(R, t)
    np.testing.assert_allclose(camera.t, -R.T @ t, atol=TIGHT)  # the camera centre
    world_point = rng.normal(size=3)
    np.testing.assert_allclose(camera.apply(R @ world_point + t), world_point, atol=TIGHT)


@pytest.mark.parametrize('values', [[0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0], [np.nan, 0, 0, 0, 0, 0, 1], 'abc'])
def test_an_unusable_transform_is_refused(values):
    with pytest.raises(InvalidInput):
        Rigid.from_xyz_quaternion(values)


def test_interpolation_is_linear_in_translation_and_geodesic_in_rotation():
    a = Rigid(np.eye(3), np.zeros(3))
    b = Rigid(rotation_from_rotvec([0, 0, 1.2]), np.array([2.0, -4.0, 6.0]))
    assert_same(interpolate(a, b, 0.0), a)
    assert_same(interpolate(a, b, 1.0), b)
    quarter = interpolate(a, b, 0.25)
    np.testing.assert_allclose(rotvec_from_rotation(quarter.R), [0, 0, 0.3], atol=TIGHT)
    np.testing.assert_allclose(quarter.t, [0.5, -1.0, 1.5], atol=TIGHT)


def test_the_carried_covariance_jacobian_matches_finite_differences():
    """Perturb the camera's pose as REP 103 defines it, p + dp and exp([d]x) R, and see the base move."""
    rng = np.random.default_rng(2)
    camera, offset = random_rigid(rng), random_rigid(rng, scale=0.5)
    base = camera @ offset

    def base_error(delta: np.ndarray) -> np.ndarray:
        moved = Rigid(rotation_from_rotvec(delta[3:]) @ camera.R, camera.t + delta[:3]) @ offset
        return np.concatenate([moved.t - base.t, rotvec_from_rotation(moved.R @ base.R.T)])

    h = 1e-6  # central differences: truncation O(h^2 |a|) ~ 1e-12, rounding ~ 1e-16 / h = 1e-10
    numeric = np.column_stack([(base_error(h * e) - base_error(-h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(carried_pose_jacobian(camera, offset), numeric, atol=1e-8)


def test_the_carried_covariance_adds_the_lever_arm_of_the_rotation_error():
    camera = Rigid.identity()
    offset = Rigid(np.eye(3), np.array([0.0, 0.0, -2.0]))  # the base 2 m behind the camera (along its z)
    covariance = np.diag([1e-4, 1e-4, 1e-4, 1e-2, 0.0, 0.0])  # 0.1 rad about x: the base swings in y by 0.2 m
    carried = carried_pose_covariance(camera, offset, covariance)
    np.testing.assert_allclose(np.diag(carried)[:3], [1e-4, 1e-4 + 4 * 1e-2, 1e-4], atol=TIGHT)
    np.testing.assert_allclose(carried[3:, 3:], covariance[3:, 3:], atol=TIGHT)
    assert np.all(np.linalg.eigvalsh(carried) >= -TIGHT)
    with pytest.raises(InvalidInput):
        carried_pose_covariance(camera, offset, np.eye(3))


def test_the_buffer_looks_up_through_the_common_ancestor_and_interpolates_dynamic_edges():
    rng = np.random.default_rng(3)
    buffer = TransformBuffer()
    base_to_camera_link, link_to_optical = random_rigid(rng, 0.3), random_rigid(rng, 0.1)
    buffer.set_transform('base_link', 'camera_link', base_to_camera_link, 0, static=True)
    buffer.set_transform('camera_link', 'camera_optical', link_to_optical, 0, static=True)
    odom_at_1, odom_at_2 = random_rigid(rng), random_rigid(rng)
    buffer.set_transform('odom', 'base_link', odom_at_1, 1_000_000_000)
    buffer.set_transform('odom', 'base_link', odom_at_2, 2_000_000_000)
    assert buffer.frames() == {'odom', 'base_link', 'camera_link', 'camera_optical'}

    assert_same(buffer.lookup('base_link', 'camera_optical'), base_to_camera_link @ link_to_optical)
    assert_same(buffer.lookup('camera_optical', 'base_link'), ~(base_to_camera_link @ link_to_optical))
    middle = interpolate(odom_at_1, odom_at_2, 0.5)
    assert_same(buffer.lookup('odom', 'camera_optical', 1_500_000_000), middle @ base_to_camera_link @ link_to_optical)
    assert_same(buffer.lookup('odom', 'base_link', None), odom_at_2)  # None: the latest

    assert_same(buffer.lookup('odom', 'base_link', 2_050_000_000, tolerance_s=0.1), odom_at_2)
    with pytest.raises(TransformUnavailable, match='after the latest'):
        buffer.lookup('odom', 'base_link', 2_500_000_000, tolerance_s=0.1)
    with pytest.raises(TransformUnavailable, match='before the first'):
        buffer.lookup('odom', 'base_link', 0)
    with pytest.raises(TransformUnavailable, match='not connected'):
        buffer.lookup('map', 'base_link', None)


def test_the_buffer_bounds_its_history_refuses_bad_edges_and_detects_loops():
    buffer = TransformBuffer(cache_s=1.0)
    for k in range(50):
        buffer.set_transform('odom', 'base', Rigid(np.eye(3), np.array([k, 0.0, 0.0])), k * 100_000_000)
    with pytest.raises(TransformUnavailable):  # 4.9 s is the latest: 3.8 s fell out of the 1 s history
        buffer.lookup('odom', 'base', 3_800_000_000)
    np.testing.assert_allclose(buffer.lookup('odom', 'base', 4_450_000_000).t, [44.5, 0, 0], atol=1e-9)
    for parent, child in (('a', 'a'), ('', 'b')):
        with pytest.raises(InvalidInput):
            buffer.set_transform(parent, child, Rigid.identity(), 0)
    with pytest.raises(InvalidInput, match='not finite'):
        buffer.set_transform('a', 'b', Rigid(np.eye(3), np.array([np.nan, 0, 0])), 0)
    buffer.set_transform('x', 'y', Rigid.identity(), 0, static=True)
    buffer.set_transform('y', 'x', Rigid.identity(), 0, static=True)
    with pytest.raises(TransformUnavailable, match='loop'):
        buffer.lookup('odom', 'x')
