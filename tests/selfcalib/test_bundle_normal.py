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
