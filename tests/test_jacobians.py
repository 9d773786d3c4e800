"""Every analytic Jacobian against central finite differences (as PoseLib's verify_jacobian does).

The bundle adjustment's, the SVD's and the rank-2 F refinement's have their
own tests beside their code (tests/selfcalib); these are the rest: the motion
models' camera points and normalized coordinates, the whitened invariants,
the reprojection residuals of every intrinsics option, the Sampson distance,
the Kruppa constraints (simplified and ZF) and the Kruppa fit's residuals over
(alpha_u, alpha_v, u0, v0[, theta]).

Steps are ~1e-6 of the quantity's scale; central differences are then good to
~1e-9 relative on these smooth functions, and the tolerances (1e-6 relative)
leave a wide margin while a wrong term (a sign, a missing factor) is off by
order one.
"""

from __future__ import annotations

import numpy as np
import pytest
from finite_differences import numeric
from localizer_problems import random_problem

from ici_localizer.intrinsics import OPTIONS, intrinsics_model
from ici_localizer.invariants import InvariantSystem
from ici_localizer.motion import motion_model
from ici_localizer.residuals import invariant_residuals, reprojection_residuals


def close(analytic: np.ndarray, numerical: np.ndarray, rtol: float = 1e-6) -> bool:
    scale = max(float(np.max(np.abs(analytic))), 1e-12)
    return bool(np.max(np.abs(analytic - numerical)) <= rtol * scale)


def state_for(motion: str, rng):
    """A state of ``motion`` near a random problem's camera, and the problem."""
    problem = random_problem(rng, 12)
    model = motion_model(motion, planar_height=0.3)
    return model, model.state_from_pose(problem.R, problem.t), problem


@pytest.mark.parametrize('motion', ['general', 'rotation_z', 'rotation_y', 'planar'])
def test_camera_points_and_normalized_coordinates(motion: str) -> None:
    model, state, problem = state_for(motion, np.random.default_rng(1))
    xc, jac = model.camera_points(state, problem.world)
    numerical = numeric(lambda d: model.camera_points(model.retract(state, d), problem.world)[0], model.dof, 1e-6)
    assert close(jac.transpose(1, 0, 2), numerical)  # (n, 3, p) either way
    c, dc = model.normalized_coordinates(state, problem.world)
    numerical = numeric(lambda d: model.normalized_coordinates(model.retract(state, d), problem.world)[0], model.dof, 1e-6)
    assert close(dc, numerical)


@pytest.mark.parametrize('motion', ['general', 'rotation_z', 'planar'])
def test_whitened_invariant_residuals(motion: str) -> None:
    model, state, problem = state_for(motion, np.random.default_rng(2))
    system = InvariantSystem.from_pixels(problem.pixels + np.random.default_rng(3).normal(0, 1.0, problem.pixels.shape))
    r, J = invariant_residuals(model, state, problem.world, system)
    numerical = numeric(lambda d: invariant_residuals(model, model.retract(state, d), problem.world, system)[0], model.dof, 1e-6)
    assert close(J, numerical)


@pytest.mark.parametrize('option', OPTIONS)
def test_reprojection_residuals_over_pose_and_each_intrinsics_option(option: str) -> None:
    model, state, problem = state_for('general', np.random.default_rng(4))
    k_true = problem.intrinsics
    intrinsics = intrinsics_model(option, (k_true.u0, k_true.v0) if option == 'f' else None,
                                  k_true if option == 'none' else None)
    k = intrinsics.initial(k_true) * 1.01  # off the optimum: every term of the Jacobian matters

    def residuals(d):
        moved = (model.retract(state, d[: model.dof]), k + d[model.dof:])
        return reprojection_residuals(model, intrinsics, moved, problem.world, problem.pixels)[0]

    _, J = reprojection_residuals(model, intrinsics, (state, k), problem.world, problem.pixels)
    assert close(J, numeric(residuals, model.dof + intrinsics.count, 1e-5))


@pytest.mark.parametrize(('lens', 'free'), [
    (('plumb_bob', (-0.28, 0.1, 0.001, -0.002, -0.02)), (0, 1)),  # k1, k2 estimated, the rest held
    (('plumb_bob', (-0.1, 0.0, 0.0, 0.0, 0.0)), (0, 1, 2, 3, 4)),
    (('rational_polynomial', (-0.2, 0.05, 0.001, 0.001, 0.0, 0.1, 0.02, 0.001)), (0, 5)),
    (('equidistant', (0.05, -0.01, 0.002, -0.0005)), (0, 1, 2, 3)),
])
@pytest.mark.parametrize('option', ['fx fy u0 v0', 'f'])
def test_lens_reprojection_residuals_over_pose_intrinsics_and_coefficients(lens, free, option: str) -> None:
    from ici_geometry import Distortion
    from ici_localizer.residuals import lens_reprojection_residuals

    model, state, problem = state_for('general', np.random.default_rng(7))
    k_true, distortion = problem.intrinsics, Distortion(*lens)
    intrinsics = intrinsics_model(option, (k_true.u0, k_true.v0) if option == 'f' else None)
    k = intrinsics.initial(k_true) * 1.01
    d = np.array([distortion.coefficients[i] for i in free]) * 1.1 + 0.001

    def residuals(delta):
        p, m = model.dof, model.dof + intrinsics.count
        moved = (model.retract(state, delta[:p]), k + delta[p:m], d + delta[m:])
        return lens_reprojection_residuals(model, intrinsics, distortion, free, moved, problem.world, problem.pixels)[0]

    _, J = lens_reprojection_residuals(model, intrinsics, distortion, free, (state, k, d), problem.world, problem.pixels)
    assert close(J, numeric(residuals, model.dof + intrinsics.count + len(free), 1e-6))


def test_sampson_distance_derivative() -> None:
    from ici_selfcalib.fundamental import sampson_residuals

    rng = np.random.default_rng(5)
    F = rng.normal(size=(3, 3))
    x1 = np.column_stack([rng.normal(size=(20, 2)), np.ones(20)])
    x2 = np.column_stack([rng.normal(size=(20, 2)), np.ones(20)])
    _, dr = sampson_residuals(F, x1, x2)
    numerical = numeric(lambda d: sampson_residuals(F + d.reshape(3, 3), x1, x2)[0], 9, 1e-7)
    assert close(dr, numerical)


@pytest.mark.parametrize('method', ['svd', 'zf'])
def test_kruppa_constraints_over_k(method: str) -> None:
    from selfcalib_scenes import A_TRUE, IMAGE_SIZE, TABLE_1, camera_sequence

    from ici_geometry.rotations import hat
    from ici_selfcalib.kruppa import ImageFrame, SimplifiedKruppa
    from ici_selfcalib.zf import classical_kruppa

    cameras = camera_sequence(TABLE_1)
    frame = ImageFrame.for_image(IMAGE_SIZE)
    A_inv = np.linalg.inv(A_TRUE)
    Fs = []
    for (Ri, ti), (Rj, tj) in zip(cameras, cameras[1:]):
        R = Rj @ Ri.T
        Fs.append(frame.fundamental(A_inv.T @ hat(tj - R @ ti) @ R @ A_inv)[0])
    pairs = SimplifiedKruppa.from_fundamentals(Fs) if method == 'svd' else classical_kruppa(Fs)
    A_n = frame.T @ A_TRUE
    K = A_n @ A_n.T * 1.02 + 0.01 * np.eye(3)  # off the solution

    def residuals(d):
        sym = d.reshape(3, 3)
        return pairs.residuals(K + (sym + sym.T) / 2)

    numerical = numeric(residuals, 9, 1e-7)  # (N, R, 9): symmetric perturbations, as the fit makes them
    analytic = pairs.jacobian(K)
    # the analytic derivative is for symmetric K: compare along symmetric directions
    symmetrize = np.array([[(np.eye(9)[3 * i + j] + np.eye(9)[3 * j + i]) / 2 for j in range(3)] for i in range(3)]).reshape(9, 9)
    assert close(analytic @ symmetrize.T, numerical)


@pytest.mark.parametrize('skew', [False, True])
def test_kruppa_fit_residuals_over_the_intrinsic_parameters(skew: bool) -> None:
    import math

    from selfcalib_scenes import IMAGE_SIZE, section_7_1_tracks

    from ici_selfcalib.calibration import _evaluate, _residual_scales
    from ici_selfcalib.fundamental import estimate_fundamental
    from ici_selfcalib.kruppa import ImageFrame, SimplifiedKruppa

    _, _, tracks = section_7_1_tracks(np.random.default_rng(6), sigma=1.0)
    frame = ImageFrame.for_image(IMAGE_SIZE)
    estimates = [estimate_fundamental(tracks[i], tracks[j]) for i, j in ((0, 1), (0, 2), (1, 3))]
    normalised = [frame.fundamental(e.F, e.covariance) for e in estimates]
    pairs = SimplifiedKruppa.from_fundamentals([f for f, _ in normalised], [c for _, c in normalised])
    params = np.array([1.3, 1.2, -0.02, 0.05] + ([math.radians(88.0)] if skew else []))
    weights = np.array([1.0, 0.7, 0.4])
    scales = _residual_scales(pairs, params, True, pairs.defined())
    _, J = _evaluate(pairs, params, weights, scales)
    numerical = numeric(lambda d: _evaluate(pairs, params + d, weights, scales)[0], len(params), 1e-7)
    assert close(J, numerical)


def test_landmark_whitened_costs_use_the_projection_jacobian() -> None:
    """r^T (sigma^2 I + J C J^T)^-1 r with J = d pixel / d X taken by central differences."""
    from ici_geometry import Intrinsics, project, rotation_from_rotvec
    from ici_localizer.residuals import landmark_whitened_costs

    rng = np.random.default_rng(4)
    R, t = rotation_from_rotvec(rng.normal(0, 0.2, 3)), np.array([0.1, -0.2, 6.0])
    k = Intrinsics(700.0, 720.0, 320.0, 240.0)
    world = rng.uniform(-2, 2, (6, 3))
    pixels = project(k.K, R, t, world)[0] + rng.normal(0, 1.0, (6, 2))
    covariances = np.array([np.diag(rng.uniform(1e-4, 1e-2, 3)) for _ in range(6)])
    costs, inflation = landmark_whitened_costs(R, t, k, world, pixels, covariances, 0.7)
    for i in range(6):
        J = numeric(lambda d, i=i: project(k.K, R, t, world[i:i + 1] + d)[0][0], 3, 1e-6)
        total = 0.49 * np.eye(2) + J @ covariances[i] @ J.T
        r = project(k.K, R, t, world[i:i + 1])[0][0] - pixels[i]
        assert costs[i] == pytest.approx(r @ np.linalg.solve(total, r), rel=1e-6)
        assert inflation[i] == pytest.approx(np.trace(total) / (2 * 0.49), rel=1e-6)
