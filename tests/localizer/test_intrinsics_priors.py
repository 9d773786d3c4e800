"""Soft intrinsics priors (aspect, principal point, focal range) and the weighted linear absolute quadric.

The linear quadric is checked where its equations hold exactly (every camera is the expected one:
aspect 1, principal point at the centre, zero skew, the expected focal length): the homogeneous
solution is then the true Q*, to rounding times the conditioning of a 10-unknown SVD (1e-7 of
the upgrade is a wide margin), in any projective frame, including one whose plane at infinity is
thousands of units from the affine one.
"""

from __future__ import annotations

import numpy as np
import pytest

from ici_geometry import InvalidInput, look_at
from ici_localizer.absolute_quadric import linear_absolute_quadric, upgrade_from_quadric
from ici_localizer.intrinsics_priors import IntrinsicsPriors, prior_share
from ici_localizer.pose_and_structure import _canonical, _upgrade_matrix, upgrade_residuals, view_intrinsics


def test_prior_jacobian_against_finite_differences() -> None:
    priors = IntrinsicsPriors((640, 480), focal_range_px=(300.0, 3000.0))
    k = np.array([[800.0, 812.0, 330.0, 230.0], [650.0, 640.0, 300.0, 250.0]])
    _, jac = priors.residuals(k)
    step = 1e-4
    for column in range(4):
        delta = np.zeros_like(k)
        delta[:, column] = step
        numeric = (priors.residuals(k + delta)[0] - priors.residuals(k - delta)[0]) / (2 * step)
        # central differences of smooth logs at 1e-4 px: truncation ~1e-12 of the slope
        np.testing.assert_allclose(numeric, jac[:, :, column], rtol=1e-6, atol=1e-12)


def test_priors_are_zero_at_their_means_and_validate_their_input() -> None:
    priors = IntrinsicsPriors((640, 480), focal_range_px=(200.0, 3200.0))
    r, _ = priors.residuals(np.array([[800.0, 800.0, 319.5, 239.5]]))
    np.testing.assert_allclose(r, 0.0, atol=1e-12)
    assert priors.focal_log_sigma == pytest.approx(np.log(16.0) / 4)
    assert priors.principal_point_sigma_px == pytest.approx(40.0)  # 5 % of the 800 px diagonal
    with pytest.raises(InvalidInput):
        IntrinsicsPriors((0, 480))
    with pytest.raises(InvalidInput):
        IntrinsicsPriors((640, 480), focal_range_px=(900.0, 300.0))
    with pytest.raises(InvalidInput):
        priors.residuals(np.array([[-800.0, 800.0, 319.5, 239.5]]))


def test_prior_share_is_the_priors_fraction_of_the_information() -> None:
    data, prior = np.diag([3.0, 1.0]), np.diag([1.0, 3.0])
    share = prior_share(np.linalg.inv(data + prior), prior)
    np.testing.assert_allclose(share, [0.25, 0.75], rtol=1e-12)


def _expected_cameras(rng: np.random.Generator, views: int, focal: float, centre: np.ndarray):
    K = np.array([[focal, 0, centre[0]], [0, focal, centre[1]], [0, 0, 1.0]])  # noqa: N806
    cameras = []
    for _ in range(views):
        position = rng.normal(0, 1, 3)
        position = 7.0 * position / np.linalg.norm(position)
        R = look_at(position, rng.normal(0, 1.0, 3), up=(0.0, -1.0, 0.0))  # noqa: N806
        cameras.append(K @ np.column_stack([R, -R @ position]))
    return np.array(cameras), K


def test_linear_quadric_is_exact_when_every_camera_is_the_expected_one_in_any_frame() -> None:
    rng = np.random.default_rng(0)
    centre, focal = np.array([319.5, 239.5]), 800.0
    metric, K = _expected_cameras(rng, 10, focal, centre)  # noqa: N806
    points = np.vstack([rng.uniform(-1, 1, (3, 20)), np.ones((1, 20))])
    for plane_scale in (1.0, 4000.0):  # the second: a plane at infinity far from the affine one
        H = rng.normal(size=(4, 4))  # noqa: N806  a projective frame
        H[3] *= plane_scale
        cameras, projective_points = _canonical(np.einsum('vij,jk->vik', metric, H), np.linalg.solve(H, points))
        q = upgrade_from_quadric(linear_absolute_quadric(cameras, centre, focal))
        np.testing.assert_allclose(q[:4], [focal, focal, *centre], rtol=1e-7)
        np.testing.assert_allclose(view_intrinsics(q, cameras), np.tile([focal, focal, *centre], (10, 1)), rtol=1e-7)
        assert np.max(np.abs(upgrade_residuals(q, cameras, None))) < 1e-7
        # the upgraded frame is metric: every camera's M M^T is K K^T up to scale
        upgraded = np.einsum('vij,jk->vik', cameras, _upgrade_matrix(q))[:, :, :3]
        for M in upgraded:  # noqa: N806
            omega = M @ M.T
            np.testing.assert_allclose(omega / omega[2, 2], K @ K.T / (K @ K.T)[2, 2], rtol=1e-6, atol=1e-9)
        assert projective_points.shape == (4, 20)
