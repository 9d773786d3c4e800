"""Structure from known motion (Sec. 5.1) and pose / image interpolation (Sec. 5.2, 5.3).

Noise-free scenes are recovered to rounding: the fits converge to a zero cost, and
1e-8 (metres, in a 4 m box seen from 8 m; pixels) is the conditioning of these
problems (the reduced normal matrices' condition numbers stay below ~1e6 here)
times machine epsilon with a wide margin. With noise, the covariance is checked
against the spread of Monte Carlo trials.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from structure_scenes import structure_scene

from ici_geometry import Camera, Degenerate, Intrinsics, InvalidInput, Refuted, look_at, project, rotation_angle_deg
from ici_geometry.least_squares import explained_by_noise
from ici_localizer.interpolation import interpolate_invariants, interpolate_pose
from ici_localizer.motion import GeneralMotion
from ici_localizer.structure import (
    StructureProblem,
    StructureState,
    _flatten,
    fit_noise,
    fit_structure,
    triangulate_known_motion,
)

EXACT_M = 1e-8


def _max_error(triangulation, scene) -> float:
    return max(float(np.linalg.norm(triangulation[i].position - scene.points[i])) for i in triangulation)


@pytest.mark.parametrize(('views', 'points'), [(3, 10), (3, 4), (5, 6), (8, 20)])
def test_unknown_varying_intrinsics_noise_free_is_exact(views, points) -> None:
    """2N(n - 2) >= 3n: (3, 4) is the smallest case; each view has its own fx, fy, u0, v0."""
    for seed in range(3):
        scene = structure_scene(np.random.default_rng(seed), n_views=views, n_points=points)
        result = triangulate_known_motion(scene.poses, scene.observations)
        assert set(result) == set(scene.points) and not result.rejected
        assert _max_error(result, scene) < EXACT_M
        for fitted, true in zip(result.intrinsics, scene.intrinsics):
            assert abs(fitted.fx / true.fx - 1) < 1e-8 and abs(fitted.u0 - true.u0) < 1e-6


def test_given_intrinsics_need_two_views_and_are_exact() -> None:
    scene = structure_scene(np.random.default_rng(4), n_views=2, n_points=6)
    result = triangulate_known_motion(scene.poses, scene.observations, intrinsics=[K.K for K in scene.intrinsics])
    assert _max_error(result, scene) < EXACT_M
    with pytest.raises(InvalidInput, match='at least 3 views'):
        triangulate_known_motion(scene.poses, scene.observations)


def test_counting_condition_is_checked() -> None:
    """3 views of 3 points: 18 measurements for 12 + 9 unknowns."""
    scene = structure_scene(np.random.default_rng(0), n_views=3, n_points=3)
    with pytest.raises(InvalidInput, match=r'2N\(n - 2\) >= 3n'):
        triangulate_known_motion(scene.poses, scene.observations)


def test_points_without_support_are_left_out_and_reported() -> None:
    rng = np.random.default_rng(5)
    scene = structure_scene(rng, n_views=4, n_points=12, sigma=0.3)
    observations = [dict(view) for view in scene.observations]
    for view in observations[2:]:
        del view[0]  # point 0: seen from two stations only
    observations[1][1] = observations[1][1] + np.array([40.0, -35.0])  # point 1: a mismatch in one view
    # point 99: 2 km away along the cameras' common direction: its rays are parallel
    far = scene.points[2] + 2000.0 * np.array([0.0, 0.0, 1.0])
    for view, (R, t), K in zip(observations, scene.poses, scene.intrinsics):
        view[99], _ = project(K.K, R, t, far[None])
        view[99] = view[99][0]
    result = triangulate_known_motion(scene.poses, observations)
    assert 'seen in 2 view(s)' in result.rejected[0]
    assert 'does not fit' in result.rejected[1]
    assert 'parallax' in result.rejected[99]
    assert set(result) == set(range(2, 12))
    # what is kept is as good as its covariance says (0.3 px noise): within 5 sigma of the truth
    for i in result:
        d = result[i].position - scene.points[i]
        assert d @ np.linalg.solve(result[i].covariance, d) < 25.0


def test_degenerate_motions_are_refused_with_a_reason() -> None:
    scene = structure_scene(np.random.default_rng(6), n_views=4, n_points=10)
    R, t = scene.poses[0]
    centre = -R.T @ t
    rotations = [(look_at(centre, target, up=(0.0, -1.0, 0.0)), None) for target in ([0, 0, 0], [0.5, 0, 0], [0, 0.5, 0.2])]
    poses = [(Rv, -Rv @ centre) for Rv, _ in rotations]
    observations = [{i: project(K.K, Rv, tv, X[None])[0][0] for i, X in scene.points.items()}
                    for (Rv, tv), K in zip(poses, scene.intrinsics)]
    with pytest.raises(Degenerate, match='pure rotation'):
        triangulate_known_motion(poses, observations)
    # a robot driving straight at the scene: collinear stations looking along their line. Scaling the
    # scene across the line and every focal length by the inverse changes no image: intrinsics not fixed
    direction = np.array([0.0, 0.0, 1.0])
    R0 = look_at([0, 0, -12.0], [0, 0, 0], up=(0.0, -1.0, 0.0))
    forward = [(R0, -R0 @ (np.array([0, 0, -12.0]) + s * direction)) for s in (0.0, 1.0, 2.0, 3.0)]
    observations = [{i: project(K.K, Rv, tv, X[None])[0][0] for i, X in scene.points.items()}
                    for (Rv, tv), K in zip(forward, scene.intrinsics)]
    with pytest.raises(Degenerate, match='cannot fix'):
        triangulate_known_motion(forward, observations)
    # with the intrinsics given the same drive triangulates (off the line of travel)
    result = triangulate_known_motion(forward, observations, intrinsics=[K.K for K in scene.intrinsics])
    assert _max_error(result, scene) < 1e-6


def test_bad_input_is_refused() -> None:
    scene = structure_scene(np.random.default_rng(7), n_views=3, n_points=6)
    with pytest.raises(InvalidInput, match='not a rotation'):
        triangulate_known_motion([(2 * np.eye(3), np.zeros(3))] + scene.poses[1:], scene.observations)
    with pytest.raises(InvalidInput, match='one dict per view'):
        triangulate_known_motion(scene.poses, scene.observations[:2])
    bad = [dict(view) for view in scene.observations]
    bad[1][3] = np.array([np.nan, 2.0])
    with pytest.raises(InvalidInput, match='finite'):
        triangulate_known_motion(scene.poses, bad)
    with pytest.raises(InvalidInput, match='upper-triangular'):
        triangulate_known_motion(scene.poses, scene.observations, intrinsics=[np.eye(3) * -1] * 3)


@pytest.mark.parametrize('given', [False, True])
def test_covariance_matches_monte_carlo(given: bool) -> None:
    """The predicted 3 x 3 covariance against the spread of 300 noisy trials of one scene.

    300 trials estimate a variance to ~8 % (sqrt(2/300)); the first-order covariance is also
    off by the problem's curvature, a few percent at 0.5 px. The trace ratio must be within 0.75-1.33.
    The outlier test leaves out a good point in about 1 % of the trials, and the whole fit's test
    refuses good data one time in a thousand; those trials are set aside, and must stay rare.
    """
    scene = structure_scene(np.random.default_rng(8), n_views=5, n_points=12)
    rng = np.random.default_rng(9)
    errors, predicted, incomplete = [], [], 0
    for _ in range(300):
        noisy = [{i: uv + rng.normal(0, 0.5, 2) for i, uv in view.items()} for view in scene.observations]
        try:
            result = triangulate_known_motion(scene.poses, noisy, intrinsics=[K.K for K in scene.intrinsics] if given else None,
                                              sigma_px=0.5)
        except Refuted:  # the fit test (p = 1e-3) refuses good data one time in a thousand
            incomplete += 1
            continue
        if len(result) < 12:
            incomplete += 1
            continue
        errors.append([result[i].position - scene.points[i] for i in range(12)])
        predicted.append([result[i].covariance for i in range(12)])
    assert incomplete <= 9
    errors, predicted = np.array(errors), np.array(predicted)
    for i in range(12):
        empirical = np.cov(errors[:, i].T)
        ratio = np.trace(empirical) / np.trace(predicted[:, i].mean(axis=0))
        assert 0.75 < ratio < 1.33, (i, ratio)


@pytest.mark.parametrize('intrinsics_of_view', [None, (0, 1, 1, 0)])
def test_structure_jacobians_against_finite_differences(intrinsics_of_view) -> None:
    """d r / d (intrinsics, station pose) and d r / d points, central differences (1e-6 relative); each view
    its own intrinsics, or two sets shared by two views each."""
    scene = structure_scene(np.random.default_rng(10), n_views=4, n_points=7, sigma=0.5)
    rejected: dict = {}
    ids, obs = _flatten(scene.observations, 3, rejected)
    Rs, ts = [R for R, _ in scene.poses], [t for _, t in scene.poses]
    problem = StructureProblem(Rs, ts, obs, estimate_k=True, station_views=(2,), intrinsics_of_view=intrinsics_of_view)
    k = problem.shared(np.array([[K.fx, K.fy, K.u0, K.v0, 2.0] for K in scene.intrinsics]) * 1.01)  # a given skew, too
    state = StructureState(np.array([scene.points[i] for i in ids]) + 0.01, k, (GeneralMotion().state_from_pose(*scene.poses[2]),))
    residuals, _, j_c, j_x = problem.jacobians(state)
    q = problem.camera_unknowns
    for column in range(q):
        step = np.zeros(q)
        step[column] = 1e-6 * (max(1.0, np.abs(k).max()) if column < 4 * problem.intrinsics_sets else 1.0)
        plus = problem.jacobians(problem.retract(state, (np.zeros_like(state.points), step)))[0]
        minus = problem.jacobians(problem.retract(state, (np.zeros_like(state.points), -step)))[0]
        numeric = (plus - minus) / (2 * step[column])
        assert np.max(np.abs(numeric - j_c[:, :, column])) <= 1e-6 * max(np.abs(j_c[:, :, column]).max(), 1e-9)
    for axis in range(3):
        d = np.zeros_like(state.points)
        d[:, axis] = 1e-6
        plus = problem.jacobians(problem.retract(state, (d, np.zeros(q))))[0]
        minus = problem.jacobians(problem.retract(state, (-d, np.zeros(q))))[0]
        numeric = (plus - minus) / 2e-6
        assert np.max(np.abs(numeric - j_x[:, :, axis])) <= 1e-6 * np.abs(j_x[:, :, axis]).max()
    assert np.all(np.isfinite(residuals))


def test_shared_intrinsics_fit_one_still_lens_and_refuse_a_zoom() -> None:
    """Views that share one lens fit it with 4 unknowns instead of 4 per view: exact without noise, their
    points better determined than with per-view intrinsics (the same data, fewer unknowns: every point
    covariance's trace smaller), and a set spanning a 10 % zoom does not fit (its chi-square fails)."""
    lens = Camera(Intrinsics(800.0, 808.0, 322.0, 236.0))
    for zoom, sigma in ((1.0, 0.0), (1.0, 0.5), (1.1, 0.5)):
        scene = structure_scene(np.random.default_rng(21), n_views=6, n_points=20, sigma=sigma, camera=lens)
        observations = list(scene.observations)
        if zoom != 1.0:  # the last three views through a lens zoomed about its principal point
            centre = np.array([lens.intrinsics.u0, lens.intrinsics.v0])
            observations[3:] = [{i: centre + zoom * (np.asarray(uv) - centre) for i, uv in view.items()}
                                for view in observations[3:]]
        ids, obs = _flatten(observations, 3, {})
        Rs, ts = [R for R, _ in scene.poses], [t for _, t in scene.poses]
        truth_k = np.tile([800.0, 808.0, 322.0, 236.0, 0.0], (6, 1))
        start = StructureState(np.array([scene.points[i] for i in ids]) + 0.02, truth_k * 1.02)
        shared = StructureProblem(Rs, ts, obs, estimate_k=True, intrinsics_of_view=np.zeros(6, dtype=np.intp))
        fit = fit_structure(shared, start)
        _, dof = fit_noise(fit, shared, 0.5)
        assert dof == 2 * len(obs.view) - 3 * obs.n_points - 4
        if zoom != 1.0:
            assert not explained_by_noise(fit.cost, dof, 0.5)
            continue
        assert np.ptp(fit.state.k, axis=0).max() == pytest.approx(0.0, abs=1e-9)  # one lens, every view
        if sigma == 0.0:
            assert np.abs(fit.state.k[0, :4] - truth_k[0, :4]).max() < 1e-6
            continue
        assert explained_by_noise(fit.cost, dof, 0.5)
        own = StructureProblem(Rs, ts, obs, estimate_k=True)
        own_fit = fit_structure(own, start)
        shared_cov, _ = fit.linearization.covariances(0.5)
        own_cov, _ = own_fit.linearization.covariances(0.5)
        assert np.all(np.trace(shared_cov, axis1=1, axis2=2) < np.trace(own_cov, axis1=1, axis2=2))
    with pytest.raises(InvalidInput, match='without gaps'):
        StructureProblem(Rs, ts, obs, estimate_k=True, intrinsics_of_view=np.array([0, 0, 2, 2, 2, 2]))


@pytest.mark.parametrize('method', ['joint', 'two_stage'])
def test_pose_interpolation_is_exact_without_noise(method: str) -> None:
    """Sec. 5.2: N = 4 stations, n = 5 and more landmarks of unknown structure, intrinsics all unknown."""
    for seed, points in ((0, 5), (1, 8), (2, 20)):
        scene = structure_scene(np.random.default_rng(seed), n_views=4, n_points=points)
        poses = list(scene.poses)
        poses[1] = None
        estimate = interpolate_pose(poses, scene.observations, method=method)
        R, t = scene.poses[1]
        assert rotation_angle_deg(estimate.R, R) < 1e-7
        assert np.linalg.norm(estimate.camera_center + R.T @ t) < EXACT_M * 10
        assert abs(estimate.fx / scene.intrinsics[1].fx - 1) < 1e-8


def test_pose_interpolation_refuses_what_it_cannot_do() -> None:
    scene = structure_scene(np.random.default_rng(3), n_views=4, n_points=8)
    with pytest.raises(InvalidInput, match='exactly one pose'):
        interpolate_pose(scene.poses, scene.observations)
    with pytest.raises(InvalidInput, match='N >= 4'):
        interpolate_pose([None] + scene.poses[1:3], scene.observations[:3])
    few = [{i: uv for i, uv in view.items() if i < 4} for view in scene.observations]
    with pytest.raises(InvalidInput, match='n >= 5'):
        interpolate_pose([None] + scene.poses[1:], few)


def test_joint_interpolation_covariance_is_honest_two_stage_is_not() -> None:
    """With 1 px noise, the joint fit's covariance includes the structure's uncertainty.

    Over 60 noisy trials the normalised squared centre error of the joint fit averages
    near 3 (chi-square, 3 degrees; between 1.5 and 6 allows for 60 trials and the
    nonlinearity); the two-stage pose treats the triangulated landmarks as exact and
    reports a smaller covariance than its error (documented, and why 'joint' is the default).
    """
    scene = structure_scene(np.random.default_rng(11), n_views=5, n_points=15)
    rng = np.random.default_rng(12)
    R, t = scene.poses[4]
    truth = -R.T @ t
    nees = {'joint': [], 'two_stage': []}
    for _ in range(60):
        noisy = [{i: uv + rng.normal(0, 1.0, 2) for i, uv in view.items()} for view in scene.observations]
        for method in nees:
            estimate = interpolate_pose(scene.poses[:4] + [None], noisy, method=method)
            d = estimate.camera_center - truth
            nees[method].append(d @ np.linalg.solve(estimate.covariance[:3, :3], d))  # noqa: PLC0206
    assert 1.5 < np.mean(nees['joint']) < 6.0
    assert np.mean(nees['two_stage']) > np.mean(nees['joint'])


def test_image_interpolation_predicts_the_station() -> None:
    """Sec. 5.3: N = 4 with n = 4, and N = 6 with n = 3; invariants need no intrinsics, pixels do."""
    for views, points in ((4, 4), (6, 3), (5, 12)):
        scene = structure_scene(np.random.default_rng(views + points), n_views=views, n_points=points)
        predicted = interpolate_invariants(scene.poses, scene.observations, 0, intrinsics=scene.intrinsics[0])
        true = np.array([scene.observations[0][i] for i in predicted.ids])
        assert np.max(np.abs(predicted.pixels - true)) < 1e-6
        u = scene.observations[0]
        assert abs(predicted.J(0, 1, 2) - (u[0][0] - u[1][0]) / (u[0][0] - u[2][0])) < 1e-9
        assert abs(predicted.K(0, 1, 2) - (u[0][1] - u[1][1]) / (u[0][1] - u[2][1])) < 1e-9
        without = interpolate_invariants(scene.poses, scene.observations[:0] + [None] + scene.observations[1:], 0)
        assert without.pixels is None and np.allclose(without.normalized, predicted.normalized, atol=1e-12)


@pytest.mark.parametrize('name', ['model_house', 'merton1', 'wadham'])
def test_real_views_against_the_published_points(shared_data, name: str) -> None:
    """The VGG sets' own cameras as known poses; their 3-D points as the reference.

    With the given K the published points are the known-camera triangulation of these corners:
    they agree to 1e-3 of the scene (the corners' noise moves the ML point less than that only
    because the published points were made the same way). With the intrinsics unknown, 3 views
    (merton1) and 5 (wadham) are weakly conditioned but the errors are as large as the
    covariances say (median squared Mahalanobis error below 4; chi-square(3) has median 2.37).
    model_house's cameras carry a 1-2 px skew, which the zero-skew model cannot take, and its
    centres lie near a line, which makes the structure sensitive to exactly that: even its exact
    projections are fitted to 0.01 px with the points 3 % off. So there the bound is on the error
    (15 % of the scene), and that is a model error the covariance does not cover.
    """
    from ici_msgs_shim.vgg import load_vgg_set, vgg_frames

    data = load_vgg_set(shared_data / name)
    frames = vgg_frames(data)
    poses = [(f.R, f.t) for f in frames]
    observations = [{int(i): p for i, p in zip(f.ids, f.pixels)} for f in frames]
    size = float(np.linalg.norm(data.points - data.points.mean(axis=0), axis=1).max())
    known = triangulate_known_motion(poses, observations, intrinsics=[f.intrinsics for f in frames])
    assert len(known) > 0.9 * len(data.points)
    assert np.median([np.linalg.norm(known[i].position - data.points[i]) for i in known]) < 1e-3 * size
    unknown = triangulate_known_motion(poses, observations)
    errors = np.array([unknown[i].position - data.points[i] for i in unknown])
    nees = [d @ np.linalg.solve(unknown[i].covariance, d) for i, d in zip(unknown, errors)]
    assert len(unknown) > 100
    if name == 'model_house':
        assert np.median(np.linalg.norm(errors, axis=1)) < 0.15 * size
    else:
        assert np.median(nees) < 4.0
        assert np.median(np.linalg.norm(errors, axis=1)) < 0.1 * size


def test_the_response_to_held_parameters_matches_refitting() -> None:
    """d X / d h of the fit's free points when a held point moves (the implicit function theorem, as the
    learning window propagates what it holds): against moving the held point by 1e-4 m and refitting, on
    noise-free data (the Gauss-Newton Hessian is then the exact one), to 1e-3 of the largest response
    (what the 1e-4 m step's second-order term leaves)."""
    scene = structure_scene(np.random.default_rng(12), n_views=5, n_points=12, sigma=0.0)
    ids, obs = _flatten(scene.observations, 3, {})
    Rs, ts = [R for R, _ in scene.poses], [t for _, t in scene.poses]
    held = np.zeros(obs.n_points, dtype=bool)
    held[:5] = True
    points = np.array([scene.points[i] for i in ids])
    k = np.array([[K.fx, K.fy, K.u0, K.v0, 0.0] for K in scene.intrinsics])
    problem = StructureProblem(Rs, ts, obs, estimate_k=True, station_views=(1, 3), held_points=held)
    stations = tuple(GeneralMotion().state_from_pose(*scene.poses[v]) for v in (1, 3))
    fit = fit_structure(problem, StructureState(points, k, stations))
    _, _, j_c, j_x = problem.jacobians(fit.state)
    _, _, _, j_x_all = replace(problem, held_points=None).jacobians(fit.state)
    j_held = np.where((obs.point == 2)[:, None, None], j_x_all, 0.0)  # held point 2's three coordinates
    response = fit.linearization.response(j_c, j_x, j_held)
    for axis in range(3):
        moved = fit.state.points.copy()
        moved[2, axis] += 1e-4
        refit = fit_structure(problem, replace(fit.state, points=moved))
        numeric = (refit.state.points - fit.state.points) / 1e-4
        numeric[2, axis] = 0.0  # the held point itself is not an unknown
        assert np.abs(numeric[~held] - response[~held, :, axis]).max() <= 1e-3 * np.abs(response[~held, :, axis]).max()
        assert np.abs(response[~held, :, axis]).max() > 1e-3  # the held point does anchor the others


def test_camera_blocks_equal_the_dense_products(monkeypatch) -> None:
    """The per-view sums of U, g_c and W against the dense J^T J they replace: a 6-view problem with two
    stations, shared intrinsics and a held coordinate (columns of several views overlap), and a point
    observed twice in one view. Equal to rounding: 1e-12 of the largest entry."""
    from ici_localizer import structure
    from ici_localizer.structure import _Observations, camera_blocks

    monkeypatch.setattr(structure, 'DENSE_CAMERA_UNKNOWNS', 0)  # the per-view sums even for this small problem
    rng = np.random.default_rng(0)
    views, n = 6, 9
    view = np.repeat(np.arange(views), n)
    point = np.tile(np.arange(n), views)
    view, point = np.append(view, 2), np.append(point, 4)  # point 4 twice in view 2
    m, q = len(view), 4 * 3 + 6 * 2 - 1
    owned = {v: rng.choice(q, size=7, replace=False) for v in range(views)}
    j_c = np.zeros((m, 2, q))
    for o, v in enumerate(view):
        j_c[o][:, owned[v]] = rng.normal(size=(2, 7))
    j_x, residuals = rng.normal(size=(m, 2, 3)), rng.normal(size=(m, 2))
    obs = _Observations(view, point, np.zeros((m, 2)), views, n)
    U, g_c, W = camera_blocks(residuals, j_c, j_x, obs)  # noqa: N806
    flat = j_c.reshape(-1, q)
    dense_W = np.zeros((n, q, 3))  # noqa: N806
    np.add.at(dense_W, point, np.matmul(j_c.transpose(0, 2, 1), j_x))
    scale = np.abs(flat).max() ** 2
    np.testing.assert_allclose(U, flat.T @ flat, atol=1e-12 * scale * m)
    np.testing.assert_allclose(g_c, -flat.T @ residuals.ravel(), atol=1e-12 * scale * m)
    np.testing.assert_allclose(W, dense_W, atol=1e-12 * scale * m)
