"""Coplanar landmarks (the homography of Sec. 2 of Zhang 2000) and calibrated cameras ('none').

Noise-free scenes must be recovered to rounding: the tolerances (1e-8 rad, 1e-8
relative) allow for the conditioning of the homography and of the fit (cond
< 1e6 here) times machine epsilon. With noise, the fits are the maximum-
likelihood reprojection fits, compared with the truth at a few sigma.
"""

from __future__ import annotations

import numpy as np
import pytest

from ici_geometry import Degenerate, Intrinsics, InvalidInput, project, rotation_angle_deg, rotation_from_rotvec
from ici_localizer import estimate_pose, required_landmarks
from ici_localizer.planar import planar_pose
from tests.helpers.localizer_problems import random_problem


def planar_scene(rng, n=30, sigma=0.0, tilt=0.4):
    """Landmarks on a 6 m wall (an arbitrary plane in the world) seen from 8 m, tilted by ``tilt`` rad."""
    K = Intrinsics(rng.uniform(500, 1200), 0.0, 319.5 + rng.uniform(-40, 40), 239.5 + rng.uniform(-40, 40))
    K = Intrinsics(K.fx, K.fx, K.u0, K.v0)
    wall = rotation_from_rotvec(rng.normal(size=3))  # the plane's axes in the world
    origin = rng.normal(size=3)
    local = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), np.zeros(n)])
    world = local @ wall.T + origin
    # the camera looks at the wall's centre from 8 m, its optical axis tilted from the wall's normal
    tilt_axis = rotation_from_rotvec([tilt * np.cos(rng.uniform(0, 2 * np.pi)), tilt * np.sin(rng.uniform(0, 2 * np.pi)), 0.0])
    R_wall_camera = tilt_axis @ rotation_from_rotvec([0, 0, rng.uniform(-np.pi, np.pi)])
    R = R_wall_camera.T @ wall.T  # world -> camera
    centre = origin + wall @ (R_wall_camera @ np.array([0.0, 0.0, -8.0]))
    t = -R @ centre
    pixels, depth = project(K.K, R, t, world)
    assert np.all(depth > 0)
    return K, R, t, world, pixels + rng.normal(0, sigma, pixels.shape)


def test_required_landmarks_of_a_calibrated_camera() -> None:
    assert required_landmarks('general', 'none') == 3
    assert required_landmarks('planar', 'none') == 2


@pytest.mark.parametrize('seed', range(5))
def test_planar_f_and_none_are_exact_on_noise_free_walls(seed) -> None:
    rng = np.random.default_rng(seed)
    K, R, t, world, pixels = planar_scene(rng)
    for option, kwargs in (('f', {'principal_point': (K.u0, K.v0)}), ('none', {'known_intrinsics': K})):
        e = estimate_pose(world, pixels, unknown_intrinsics=option, **kwargs)
        assert rotation_angle_deg(e.R, R) < 1e-6
        np.testing.assert_allclose(e.camera_center, -R.T @ t, atol=1e-8 * 8)
        assert abs(e.fx / K.fx - 1) < 1e-8
        # the minimal solver alone, on four of the landmarks
        solution = planar_pose(world[:4], pixels[:4], principal_point=(K.u0, K.v0) if option == 'f' else None,
                               intrinsics=K if option == 'none' else None)
        assert rotation_angle_deg(solution.R, R) < 1e-6 and abs(solution.intrinsics.fx / K.fx - 1) < 1e-8


def test_planar_fits_with_noise_and_outliers_are_as_good_as_their_covariance_says() -> None:
    """RANSAC removes the outliers; the pose error is consistent with the reported covariance.

    d^2 = e^T C^-1 e for the 6-vector error (centre, rotation about the world axes) is chi-square
    with 6 dof if the covariance is right; its median over 15 fits is near 5.35 (the chi-square
    median), and [2, 12] fails a covariance off by a factor 2 either way. The median, not the mean:
    with f free, one view of a plane is weak along focal length against distance, and in a few
    scenes (2 of 15 here) the maximum-likelihood error leaves the linearised ellipsoid there (the
    likelihood is curved, not Gaussian, in that direction), which a mean would be dominated by.
    """
    from ici_geometry import rotvec_from_rotation

    rng = np.random.default_rng(7)
    squared = {'f': [], 'none': []}
    for _ in range(15):
        K, R, t, world, pixels = planar_scene(rng, n=40, sigma=1.0)
        pixels[:10] = rng.uniform(0, 640, (10, 2))  # 25 % outliers
        for option, kwargs in (('f', {'principal_point': (K.u0, K.v0)}), ('none', {'known_intrinsics': K})):
            e = estimate_pose(world, pixels, unknown_intrinsics=option, ransac_threshold_px=3.0, rng=0, **kwargs)
            assert not e.inliers[:10].any() and e.inliers[10:].mean() > 0.9
            assert e.ransac.iterations > 0
            error = np.concatenate([e.camera_center - (-R.T @ t), rotvec_from_rotation(e.R.T @ R)])
            squared[option].append(float(error @ np.linalg.solve(e.covariance, error)))
    for option, values in squared.items():
        assert 2.0 < np.median(values) < 12.0, (option, np.median(values))
    assert np.mean(squared['none']) < 12.0  # with K known the pose is well conditioned: the mean holds too


def test_a_plane_parallel_to_the_image_does_not_fix_f() -> None:
    rng = np.random.default_rng(3)
    K, R, t, world, pixels = planar_scene(rng, tilt=0.0)
    with pytest.raises(Degenerate, match='parallel to the image'):
        estimate_pose(world, pixels, unknown_intrinsics='f', principal_point=(K.u0, K.v0))
    e = estimate_pose(world, pixels, unknown_intrinsics='none', known_intrinsics=K)  # with K it is fine
    assert rotation_angle_deg(e.R, R) < 1e-6


@pytest.mark.parametrize(('option', 'count'), [('f u0 v0', 3), ('fx fy u0 v0', 4)])
def test_more_unknown_intrinsics_than_a_plane_fixes_are_refused_with_the_count(option, count) -> None:
    rng = np.random.default_rng(1)
    _, _, _, world, pixels = planar_scene(rng)
    with pytest.raises(Degenerate, match=rf'homography, 8 constraints.*{count} intrinsics \({6 + count} unknowns\)'):
        estimate_pose(world, pixels, unknown_intrinsics=option)


def test_calibrated_camera_off_a_plane_matches_the_truth_and_opencv() -> None:
    import cv2

    rng = np.random.default_rng(2)
    for _ in range(10):
        p = random_problem(rng, 12, sigma=0.5)
        e = estimate_pose(p.world, p.pixels, unknown_intrinsics='none', known_intrinsics=p.intrinsics)
        assert e.unknown_intrinsics == 'none' and (e.fx, e.fy, e.u0, e.v0) == (
            p.intrinsics.fx, p.intrinsics.fy, p.intrinsics.u0, p.intrinsics.v0)
        assert e.dof == 2 * 12 - 6
        _, rvec, tvec = cv2.solvePnP(p.world, p.pixels, p.intrinsics.K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        # both are the maximum-likelihood pose (Levenberg-Marquardt on the reprojection error)
        assert rotation_angle_deg(e.R, cv2.Rodrigues(rvec)[0]) < 1e-4


def test_three_landmarks_give_the_ambiguous_p3p_solutions() -> None:
    rng = np.random.default_rng(4)
    p = random_problem(rng, 3)
    e = estimate_pose(p.world, p.pixels, unknown_intrinsics='none', known_intrinsics=p.intrinsics)
    assert e.solutions >= 1 and e.rms_px < 1e-6  # one of up to four exact solutions: more than one is ambiguous


def test_calibrated_option_validates_its_intrinsics() -> None:
    p = random_problem(np.random.default_rng(0), 8)
    with pytest.raises(InvalidInput, match="'none' needs the camera's intrinsics"):
        estimate_pose(p.world, p.pixels, unknown_intrinsics='none')
    with pytest.raises(InvalidInput, match='positive focal lengths'):
        estimate_pose(p.world, p.pixels, unknown_intrinsics='none', known_intrinsics=Intrinsics(-5.0, 5.0, 0.0, 0.0))
    with pytest.raises(InvalidInput, match="use 'none'"):
        estimate_pose(p.world, p.pixels, known_intrinsics=p.intrinsics)
