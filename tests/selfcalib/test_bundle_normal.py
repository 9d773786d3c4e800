"""The bundle adjustment's sparse Schur complement against the dense normal equations of the whole Jacobian."""

from __future__ import annotations

import numpy as np
import pytest

from ici_selfcalib.bundle import _NormalEquations


def random_problem(rng, n_cams=5, n_pts=40, q=6, c=7):
    """Observations of points by random subsets of cameras (every point by 2..n_cams), random Jacobians."""
    cam, pt = [], []
    for p in range(n_pts):
        seen = rng.choice(n_cams, size=int(rng.integers(2, n_cams + 1)), replace=False)
        cam += sorted(seen.tolist())
        pt += [p] * len(seen)
    cam, pt = np.array(cam), np.array(pt)
    order = np.argsort(cam, kind='stable')  # the bundle lists observations camera by camera
    cam, pt = cam[order], pt[order]
    m = len(cam)
    return (rng.normal(size=(m, 2)), rng.normal(size=(m, 2, q + c)), rng.normal(size=(m, 2, 3)),
            rng.uniform(0.2, 1.0, m), cam, pt, n_cams, n_pts, q, c)


def dense_step(r, J_cam, J_point, weights, cam, pt, n_cams, n_pts, q, c, keep, damping):
    """The damped Gauss-Newton step of the full system (cameras' kept columns and every point), solved whole."""
    m, n_cp = len(cam), q + c * n_cams
    J = np.zeros((2 * m, n_cp + 3 * n_pts))
    for o in range(m):
        rows = slice(2 * o, 2 * o + 2)
        J[rows, :q] = J_cam[o, :, :q]
        J[rows, q + c * cam[o]:q + c * (cam[o] + 1)] = J_cam[o, :, q:]
        J[rows, n_cp + 3 * pt[o]:n_cp + 3 * pt[o] + 3] = J_point[o]
    w = np.repeat(weights, 2)
    H = J.T @ (w[:, None] * J)
    g = J.T @ (w * r.ravel())
    diagonal = np.diag(H).copy()
    damped = H + damping * np.diag(np.maximum(diagonal, 1e-9))
    ridge = 1e-9 * max(diagonal[n_cp:].max(), 1e-12)
    damped[n_cp:, n_cp:] += ridge * np.eye(3 * n_pts)
    columns = np.r_[keep, n_cp:n_cp + 3 * n_pts]
    d = np.zeros(n_cp + 3 * n_pts)
    d[columns] = -np.linalg.solve(damped[np.ix_(columns, columns)], g[columns])
    return d[:n_cp], d[n_cp:].reshape(n_pts, 3)


@pytest.mark.parametrize(('seed', 'q', 'c', 'damping'), [(0, 4, 6, 0.0), (1, 6, 6, 1e-3), (2, 5, 7, 0.1), (3, 4, 7, 10.0)])
def test_the_sparse_schur_step_is_the_dense_systems_step(seed, q, c, damping) -> None:
    """Both solve one linear system; they differ by rounding only. The system is well conditioned here (random
    Jacobians, a damping or a ridge on every point), so 1e-8 relative to the step is far above that."""
    rng = np.random.default_rng(seed)
    r, J_cam, J_point, weights, cam, pt, n_cams, n_pts, q, c = random_problem(rng, q=q, c=c)
    gauge = {*range(q, q + c), q + c + 3}
    keep = np.array([k for k in range(q + c * n_cams) if k not in gauge])
    normal = _NormalEquations(r, J_cam, J_point, weights, cam, pt, n_cams, n_pts, keep, q)
    d_c, d_p = normal.step(damping)
    want_c, want_p = dense_step(r, J_cam, J_point, weights, cam, pt, n_cams, n_pts, q, c, keep, damping)
    scale = max(np.abs(want_c).max(), np.abs(want_p).max())
    assert np.abs(d_c - want_c).max() < 1e-8 * scale
    assert np.abs(d_p - want_p).max() < 1e-8 * scale


@pytest.mark.parametrize(('seed', 'q', 'c'), [(4, 4, 6), (5, 6, 6), (6, 5, 7)])
def test_the_projected_information_is_the_schur_complement(seed, q, c) -> None:
    """reduced_information (each point's rows projected off its own Jacobian) against the dense system's Schur
    complement H_cc - H_cp H_pp^-1 H_pc over the kept columns, with weights 0 on some observations (a point left
    with one weighted observation drops out of both). Well conditioned, so rounding is far below 1e-8."""
    from ici_selfcalib.bundle import reduced_information

    rng = np.random.default_rng(seed)
    r, J_cam, J_point, weights, cam, pt, n_cams, n_pts, q, c = random_problem(rng, q=q, c=c)
    weights[rng.random(len(weights)) < 0.2] = 0.0
    given = weights.copy()
    gauge = {*range(q, q + c), q + c + 3}
    keep = np.array([k for k in range(q + c * n_cams) if k not in gauge])
    n_cp = q + c * n_cams
    J = np.zeros((2 * len(cam), n_cp + 3 * n_pts))
    for o in range(len(cam)):
        rows = slice(2 * o, 2 * o + 2)
        J[rows, :q] = J_cam[o, :, :q]
        J[rows, q + c * cam[o]:q + c * (cam[o] + 1)] = J_cam[o, :, q:]
        J[rows, n_cp + 3 * pt[o]:n_cp + 3 * pt[o] + 3] = J_point[o]
    # a point with fewer than two weighted observations is unconstrained: eliminating it takes all they say
    seen = np.bincount(pt[weights > 0], minlength=n_pts) >= 2
    weights = np.where(seen[pt], weights, 0.0)
    H = J.T @ (np.repeat(weights, 2)[:, None] * J)
    points = (n_cp + 3 * np.flatnonzero(seen)[:, None] + np.arange(3)).ravel()
    H_cc, H_cp, H_pp = H[np.ix_(keep, keep)], H[np.ix_(keep, points)], H[np.ix_(points, points)]
    want = H_cc - H_cp @ np.linalg.solve(H_pp, H_cp.T)
    got = reduced_information(J_cam, J_point, given, cam, pt, n_cams, keep, q)
    assert not seen.all()  # the case is there
    assert np.abs(got - want).max() < 1e-8 * np.abs(want).max()


def test_the_robust_covariance_follows_noise_that_is_not_what_the_model_says() -> None:
    """Sec. 7.1, 300 points in 4 views, the noise growing towards the image border (0.1 px at the centre, 1.5 px
    at the corners: a lens's blur, a detector's). The model pools it into one sigma, yet the border points are
    the ones that fix the focal length. The truth, to first order: S^-1 (sum_p sigma_p^2 A_p^T A_p) S^-1 with
    each point's own sigma (reduced_information weighted by sigma_p^2: a point's sigma is the same in all its
    views). The robust stds must match it within the sandwich's sampling error (with this spread of sigmas its
    variances scatter by ~20 %; 20 % allowed on the std), and lie above the model's; with independent 0.5 px
    noise instead, they must stay within that sampling error of the model's (30 %)."""
    from selfcalib_scenes import IMAGE_SIZE, section_7_1_tracks

    from ici_selfcalib import bundle
    from ici_selfcalib.tracks import SelfCalibrationOptions, calibrate_from_tracks

    rng = np.random.default_rng(11)
    _, _, exact = section_7_1_tracks(rng, sigma=0.0)
    centre = np.array(IMAGE_SIZE) / 2.0
    border = np.linalg.norm((exact[0] - centre) / centre, axis=1) / np.sqrt(2.0)  # 0 at the centre, 1 at a corner
    sigma_of_point = 0.1 + 1.4 * border**2
    for views, sigmas in (([v + rng.normal(0.0, 0.5, v.shape) for v in exact], None),
                          ([v + rng.normal(0.0, 1.0, v.shape) * sigma_of_point[:, None] for v in exact], sigma_of_point)):
        tracks = [{k: tuple(uv) for k, uv in enumerate(v)} for v in views]
        calibration = calibrate_from_tracks(tracks, IMAGE_SIZE, options=SelfCalibrationOptions(radial_terms=0))
        reconstruction, fit = bundle.adjust_rounds(calibration.reconstruction.copy(), tracks)
        robust = np.sqrt(np.diag(bundle.robust_intrinsics_covariance(reconstruction, tracks, fit)))
        model = np.sqrt(np.diag(fit.covariance))
        assert np.all(robust >= model * (1 - 1e-9))  # never below the model's
        if sigmas is None:
            assert np.all(robust[:4] < 1.3 * model[:4]), (robust, model)
            continue
        frames, ids, cam, pt, uv, intr, Rs, ts, X, keep, scales = bundle._unpack(reconstruction, tracks)
        r, xc, z, behind = bundle._project(intr, Rs, ts, X, cam, pt, uv)
        J_cam, J_point = bundle._jacobians(intr, Rs, ts, X, cam, pt, xc, z, behind)
        ones = np.ones(len(cam))
        S_inv = np.linalg.inv(bundle.reduced_information(J_cam, J_point, ones, cam, pt, len(frames), keep, 4))
        meat = bundle.reduced_information(J_cam, J_point, sigmas[np.array(ids)][pt] ** 2, cam, pt, len(frames), keep, 4)
        truth = np.sqrt(np.diag(S_inv @ meat @ S_inv)[:4])
        assert np.all(np.abs(robust[:4] / truth - 1) < 0.2), (robust[:4], truth, model[:4])
        assert np.all(model[:2] < 0.9 * truth[:2]), (model[:2], truth[:2])  # the model's focal stds were too small
