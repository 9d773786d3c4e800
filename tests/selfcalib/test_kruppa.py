"""Simplified Kruppa equations, classical ZF, SVD derivatives and fundamental matrices."""

from __future__ import annotations

import math

import numpy as np
import pytest
from selfcalib_scenes import A_TRUE, IMAGE_SIZE, TABLE_1, TABLE_2, camera_sequence, section_7_1_tracks

from ici_geometry import Degenerate, InvalidInput, NoSolution, project, rotation_from_rotvec
from ici_geometry.rotations import hat
from ici_selfcalib.calibration import self_calibrate
from ici_selfcalib.fundamental import estimate_fundamental
from ici_selfcalib.kruppa import ImageFrame, SimplifiedKruppa, closed_form_focals, intrinsic_matrix, intrinsics_from_K
from ici_selfcalib.svd_derivatives import svd_jacobian

TRUTH = np.array([840.0, 770.0, 310.0, 270.0])


def exact_fundamentals(cameras, A=A_TRUE):
    A_inv = np.linalg.inv(A)
    Fs = []
    for i in range(len(cameras)):
        for j in range(i + 1, len(cameras)):
            (Ri, ti), (Rj, tj) = cameras[i], cameras[j]
            R = Rj @ Ri.T
            F = A_inv.T @ hat(tj - R @ ti) @ R @ A_inv
            Fs.append(F / np.linalg.norm(F))
    return Fs


def calibrated(c) -> np.ndarray:
    return np.array([c.fx, c.fy, c.u0, c.v0])


def test_svd_derivatives_match_finite_differences() -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        U, d, Vt = np.linalg.svd(rng.normal(size=(3, 3)))
        F = U @ np.diag([d[0], d[1], 0.0]) @ Vt
        U, d, Vt = np.linalg.svd(F)
        V = Vt.T
        dd, dU, dV = svd_jacobian(U, np.array([d[0], d[1], 0.0]), V)
        eps = 1e-7
        for e in range(9):
            bumped = F.ravel().copy()
            bumped[e] += eps
            U2, d2, Vt2 = np.linalg.svd(bumped.reshape(3, 3))
            V2 = Vt2.T
            for k in range(2):  # fix the sign freedom of each singular pair
                sign = np.sign(U2[:, k] @ U[:, k])
                U2[:, k] *= sign
                V2[:, k] *= sign
            # central-difference accuracy here ~ eps * |second derivative| ~ 1e-7
            assert np.allclose((d2[:2] - d[:2]) / eps, dd[:2, e], atol=1e-5)
            assert np.allclose((U2[:, :2] - U[:, :2]) / eps, dU[:, :2, e], atol=1e-5)
            assert np.allclose((V2[:, :2] - V[:, :2]) / eps, dV[:, :2, e], atol=1e-5)


def test_residual_variances_match_monte_carlo_propagation_of_the_f_covariance() -> None:
    """Eqs. 31-32 with the App. B derivatives against sampling F from its own covariance.

    The covariance is shrunk 1e4 times so that first-order propagation holds;
    50000 draws estimate a variance to 0.6 % (sqrt(2 / 50000)), so 3 % is ~5 sigma,
    and dropping any one term of the derivatives by 20 % moves a variance by 3-35 %.
    """
    rng = np.random.default_rng(8)
    _, _, tracks = section_7_1_tracks(rng, sigma=1.0)
    frame = ImageFrame.for_image(IMAGE_SIZE)
    estimate = estimate_fundamental(tracks[0], tracks[2])
    Fn, covariance = frame.fundamental(estimate.F, estimate.covariance)
    covariance = covariance * 1e-4
    pairs = SimplifiedKruppa.from_fundamentals([Fn], [covariance])
    A_n = frame.T @ A_TRUE
    K = A_n @ A_n.T
    predicted = pairs.residual_variances(K)[0]
    values, vectors = np.linalg.eigh(covariance)
    root = vectors * np.sqrt(np.maximum(values, 0.0))
    perturbed = Fn + (rng.normal(size=(50000, 9)) @ root.T).reshape(-1, 3, 3)
    samples = SimplifiedKruppa.from_fundamentals(perturbed).residuals(K)
    assert np.allclose(np.var(samples, axis=0), predicted, rtol=0.03)


@pytest.mark.parametrize('skew', [False, True])
@pytest.mark.parametrize('method', ['svd', 'zf'])
def test_exact_fundamental_matrices_give_the_exact_intrinsics(method, skew) -> None:
    calibration = self_calibrate(exact_fundamentals(camera_sequence(TABLE_1)), IMAGE_SIZE, method=method, skew=skew)
    assert np.allclose(calibrated(calibration), TRUTH, rtol=1e-8)
    assert calibration.skew_angle == pytest.approx(math.pi / 2, abs=1e-9)
    assert calibration.dropped_pairs == []


def test_table_2_motions_are_singular_for_zf_but_not_for_svd() -> None:
    """Translations along x make F's first row zero: ZF's top-row constraints are 0 / 0 (Sec. 7.1.3)."""
    cameras = camera_sequence(TABLE_2)  # views 0, 1, 2: motion 1, motion 2 and their composition
    Fs = exact_fundamentals(cameras)
    assert np.allclose(Fs[0][0], 0, atol=1e-12) and np.allclose(Fs[2][0], 0, atol=1e-12)
    assert np.allclose(calibrated(self_calibrate(Fs, IMAGE_SIZE)), TRUTH, rtol=1e-6)
    # pairs 0 and 2 lose both ZF constraints; pair 1's two cannot fix four unknowns
    with pytest.raises(Degenerate, match=r'4 of 6 constraints are 0 / 0 for every K \(pairs \[0, 2\]\), 2 remain'):
        self_calibrate(Fs, IMAGE_SIZE, method='zf')


def test_zf_fits_the_constraints_that_remain_defined() -> None:
    """Table 2's pairs beside Table 1's: the 0 / 0 constraints are left out, the rest fix K exactly."""
    Fs = exact_fundamentals(camera_sequence(TABLE_2)) + exact_fundamentals(camera_sequence(TABLE_1))
    assert np.allclose(calibrated(self_calibrate(Fs, IMAGE_SIZE, method='zf')), TRUTH, rtol=1e-6)


@pytest.mark.parametrize('method', ['svd', 'zf'])
def test_pure_translation_leaves_the_intrinsics_unconstrained(method) -> None:
    """F = A^-T [t]x A^-1 satisfies the Kruppa equations for every K: a critical motion (rank check)."""
    A_inv = np.linalg.inv(A_TRUE)
    Fs = [A_inv.T @ hat(np.array(t)) @ A_inv for t in ([0.0, 0.0, 1.0], [0.3, 0.1, 1.0], [-0.2, 0.4, 1.0])]
    with pytest.raises(Degenerate, match=r'do not constrain every intrinsic parameter \(Jacobian rank'):
        self_calibrate([F / np.linalg.norm(F) for F in Fs], IMAGE_SIZE, method=method)


def test_a_fit_no_camera_could_give_is_refused() -> None:
    """Exact F of a 60 px focal length (a 158 degree field of view) give exactly that: implausible."""
    A = np.array([[60.0, 0, 310.0], [0, 60.0, 270.0], [0, 0, 1.0]])
    with pytest.raises(NoSolution, match=r'implausible intrinsics \(focal lengths 60, 60 px'):
        self_calibrate(exact_fundamentals(camera_sequence(TABLE_1), A), IMAGE_SIZE)


def test_no_valid_start_is_refused_with_the_reason(monkeypatch) -> None:
    """When the closed form fails and the fit is undefined at every fallback start."""
    import ici_selfcalib.calibration as calibration

    def undefined(*_args, **_kwargs):
        raise NoSolution('undefined at this start')

    monkeypatch.setattr(calibration, 'closed_form_focals', undefined)
    monkeypatch.setattr(calibration, '_levenberg_marquardt', undefined)
    with pytest.raises(NoSolution, match='no start led to a valid calibration'):
        self_calibrate(exact_fundamentals(camera_sequence(TABLE_1)), IMAGE_SIZE)


def test_closed_form_start_is_exact_when_its_assumptions_hold() -> None:
    """Sec. 6.1 assumes the principal point at the image centre and zero skew: then it is exact."""
    A = np.array([[840.0, 0, 319.5], [0, 770.0, 239.5], [0, 0, 1.0]])
    frame = ImageFrame.for_image(IMAGE_SIZE)
    pairs = SimplifiedKruppa.from_fundamentals([frame.fundamental(F)[0] for F in exact_fundamentals(camera_sequence(TABLE_1), A)])
    au, av = closed_form_focals(pairs)
    assert (au * frame.scale, av * frame.scale) == (pytest.approx(840.0), pytest.approx(770.0))


def test_intrinsics_follow_from_k_by_cholesky() -> None:
    A = intrinsic_matrix(np.array([840.0, 770.0, 310.0, 270.0, math.radians(89.0)]))
    assert np.allclose(intrinsics_from_K(A @ A.T), A)
    with pytest.raises(ValueError, match='positive definite'):
        intrinsics_from_K(np.diag([1.0, -1.0, 1.0]))


def test_weighted_svd_beats_zf_on_the_principal_point_with_noise() -> None:
    rng = np.random.default_rng(11)
    errors = {'svd': [], 'zf': []}
    for _ in range(4):
        _, _, tracks = section_7_1_tracks(rng, sigma=1.0)
        estimates = [estimate_fundamental(tracks[i], tracks[j]) for i in range(4) for j in range(i + 1, 4)]
        Fs, covariances = [e.F for e in estimates], [e.covariance for e in estimates]
        errors['svd'].append(calibrated(self_calibrate(Fs, IMAGE_SIZE, covariances=covariances)))
        errors['zf'].append(calibrated(self_calibrate(Fs, IMAGE_SIZE, method='zf')))
    svd = np.mean(np.abs(np.array(errors['svd']) - TRUTH) / TRUTH, axis=0)
    zf = np.mean(np.abs(np.array(errors['zf']) - TRUTH) / TRUTH, axis=0)
    assert np.all(svd < 0.05)  # a few % at sigma = 1 px (the paper's Figs. 4-5: about 1-2 %)
    assert svd[2] < zf[2] and svd[3] < zf[3]


def test_intrinsics_no_camera_has_are_named() -> None:
    from types import SimpleNamespace

    from ici_geometry import implausibility

    def camera(fx, fy, u0, v0):
        return SimpleNamespace(fx=fx, fy=fy, u0=u0, v0=v0)

    assert implausibility(camera(840, 770, 310, 270), IMAGE_SIZE) is None
    assert 'focal lengths' in implausibility(camera(3e7, 770, 310, 270), IMAGE_SIZE)  # the sigma = 4 blow-up
    assert 'aspect ratio' in implausibility(camera(840, 300, 310, 270), IMAGE_SIZE)
    assert 'principal point' in implausibility(camera(840, 770, 2000, 270), IMAGE_SIZE)


def test_invalid_input_is_rejected() -> None:
    Fs = exact_fundamentals(camera_sequence(TABLE_1))
    with pytest.raises(InvalidInput, match="method must be 'svd' or 'zf'"):
        self_calibrate(Fs, IMAGE_SIZE, method='kruppa')
    with pytest.raises(InvalidInput, match='need at least 3 fundamental matrices'):
        self_calibrate(Fs[:2], IMAGE_SIZE, skew=True)
    with pytest.raises(InvalidInput, match='finite 3x3'):
        self_calibrate([np.full((3, 3), np.nan)] * 3, IMAGE_SIZE)


def scene_pair(rng, sigma, planar=False, rotation_only=False, n=200):
    R = rotation_from_rotvec(np.array([0.1, -0.2, 0.05]))
    t = np.zeros(3) if rotation_only else np.array([0.8, -0.3, 0.2])
    depth = np.full((n, 1), 8.0) if planar else rng.uniform(4, 12, (n, 1))
    X = np.column_stack([rng.uniform(-0.4, 0.4, n), rng.uniform(-0.3, 0.3, n), np.ones(n)]) * depth
    x1, _ = project(A_TRUE, np.eye(3), np.zeros(3), X)
    x2, _ = project(A_TRUE, R, t, X)
    F = np.linalg.inv(A_TRUE).T @ hat(t) @ R @ np.linalg.inv(A_TRUE)
    return x1 + rng.normal(0, sigma, x1.shape), x2 + rng.normal(0, sigma, x2.shape), F / max(np.linalg.norm(F), 1e-300)


def test_fundamental_estimate_is_exact_without_noise_and_honest_with_it() -> None:
    rng = np.random.default_rng(5)
    x1, x2, F_true = scene_pair(rng, 0.0)
    estimate = estimate_fundamental(x1, x2)
    assert estimate.usable and estimate.inliers.all()
    assert np.allclose(estimate.F * np.sign(np.vdot(estimate.F, F_true)), F_true, atol=1e-12)
    d2 = []
    for _ in range(30):
        x1, x2, F_true = scene_pair(rng, 1.0)
        estimate = estimate_fundamental(x1, x2)
        assert estimate.sigma_px == pytest.approx(1.0, rel=0.2)  # Sampson residuals estimate the pixel noise
        d = (estimate.F * np.sign(np.vdot(estimate.F, F_true)) - F_true).ravel()
        d2.append(d @ np.linalg.pinv(estimate.covariance, rcond=1e-9) @ d)
    # F has 7 degrees of freedom: d^2 ~ chi^2(7), mean 7; allow first-order optimism of 50 %
    assert 3.5 < np.mean(d2) < 10.5


def test_rank2_jacobian_matches_finite_differences_and_refinement_descends() -> None:
    from ici_selfcalib.fundamental import _rank2_jacobian, eight_point, refine_fundamental, sampson_residuals

    rng = np.random.default_rng(11)
    U = rotation_from_rotvec(rng.normal(size=3))
    V = rotation_from_rotvec(rng.normal(size=3))
    s, h = 0.4, 1e-6

    def F_of(theta):
        return rotation_from_rotvec(theta[:3]) @ U @ np.diag([1.0, s + theta[6], 0.0]) @ V.T @ rotation_from_rotvec(theta[3:6]).T

    numeric = np.column_stack([(F_of(h * e) - F_of(-h * e)).ravel() / (2 * h) for e in np.eye(7)])
    assert np.allclose(_rank2_jacobian(U, s, V), numeric, atol=1e-8)
    # Sampson refinement must lower the cost below the linear 8-point start on noisy data
    x1, x2, _ = scene_pair(rng, 1.0)
    h1, h2 = np.column_stack([x1, np.ones(len(x1))]), np.column_stack([x2, np.ones(len(x2))])
    T = np.array([[1 / 320, 0, -1], [0, 1 / 320, -0.75], [0, 0, 1]])
    h1, h2 = h1 @ T.T, h2 @ T.T
    F0 = eight_point(h1, h2)
    cost0 = np.sum(sampson_residuals(F0, h1, h2)[0] ** 2)
    F1, *_ = refine_fundamental(F0, h1, h2)
    cost1 = np.sum(sampson_residuals(F1, h1, h2)[0] ** 2)
    assert cost1 < cost0 * (1 - 1e-4)


def test_fundamental_flags_planar_scenes_and_pure_rotation() -> None:
    rng = np.random.default_rng(6)
    for kind in ('planar', 'rotation_only'):
        x1, x2, _ = scene_pair(rng, 0.5, **{kind: True})
        estimate = estimate_fundamental(x1, x2)
        assert not estimate.usable
        assert any('homography' in flag or 'parallax' in flag for flag in estimate.flags)


def test_fundamental_input_errors() -> None:
    with pytest.raises(ValueError, match='at least 8 correspondences'):
        estimate_fundamental(np.zeros((5, 2)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match=r'must both be \(n, 2\)'):
        estimate_fundamental(np.zeros((10, 2)), np.zeros((9, 2)))
    bad = np.ones((10, 2))
    bad[3] = np.nan
    with pytest.raises(ValueError, match='non-finite'):
        estimate_fundamental(bad, np.ones((10, 2)))


def test_eight_point_memory_is_linear_in_the_points() -> None:
    """A full SVD of the n x 9 system builds an n x n U: 200 MB at n = 5000 (6 GB at 20000 tracks).

    The thin SVD needs the system itself (n x 9 doubles, 0.36 MB here) and a
    few copies; 20 MB leaves room for numpy's and LAPACK's temporaries. With 8
    points the null vector still comes out (the system is padded to 9 rows).
    """
    import tracemalloc

    from ici_selfcalib.fundamental import eight_point

    rng = np.random.default_rng(4)
    x1, x2, F = scene_pair(rng, 0.0, n=5000)
    h1, h2 = np.column_stack([x1, np.ones(len(x1))]), np.column_stack([x2, np.ones(len(x2))])
    tracemalloc.start()
    try:
        estimate = eight_point(h1, h2)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 20e6
    estimate /= np.linalg.norm(estimate) * np.sign(estimate.ravel() @ F.ravel())
    assert np.allclose(estimate, F, atol=1e-6)  # unnormalised pixels: conditioning costs a few digits
    few = eight_point(h1[:8], h2[:8])
    assert np.max(np.abs(np.einsum('ni,ij,nj->n', h2[:8], few, h1[:8]))) < 1e-6 * np.linalg.norm(few) * 640**2


def test_triangulation_ignores_what_unseen_views_hold_and_refuses_non_finite_rows() -> None:
    """An unseen view's pixel may be NaN (a lens that could not undistort it): the point comes from the
    views that see it (exactly, noise-free: to 1e-9 of its scale); a point whose seen rows are not finite is
    NaN, not a LinAlgError (seen as 4 internal errors in 10 demos on synthetic_zoom_lens)."""
    from ici_selfcalib.essential import triangulate_views

    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    cameras = [np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([np.eye(3), [[-1.0], [0], [0]]]),
               np.hstack([np.eye(3), [[0.0], [-1], [0]]])]
    P = np.array([K @ c for c in cameras])
    X = np.array([[0.3, -0.2, 6.0], [-0.5, 0.4, 8.0]])
    pixels = np.stack([(P[v] @ np.append(x, 1.0))[:2] / (P[v] @ np.append(x, 1.0))[2] for x in X for v in range(3)]).reshape(2, 3, 2)
    pixels[0, 2] = np.nan  # point 0 is not seen by view 2
    seen = np.array([[True, True, False], [True, True, True]])
    np.testing.assert_allclose(triangulate_views(P, pixels, seen), X, atol=1e-9 * 8.0)
    pixels[1, 0] = np.nan  # a seen view with a non-finite pixel
    result = triangulate_views(P, pixels, seen)
    assert np.all(np.isfinite(result[0])) and np.all(np.isnan(result[1]))
