"""Bundle adjustment with constant intrinsics: the refinement after the Kruppa stage.

1. Metric reconstruction: the best pair's motion from E = A^T F A (Kruppa A),
   triangulation, the other views by PnP (OpenCV, RANSAC), then every track
   seen by two or more registered views triangulated linearly.
2. Levenberg-Marquardt over (fx, fy, u0, v0), the camera poses and the points,
   on the reprojection error with a Cauchy loss (iteratively reweighted). The
   points are eliminated by the Schur complement: each point's 3x3 block is
   inverted and the reduced camera system (4 + 6 views - 7 unknowns) is solved.
   The gauge (a similarity) is fixed by holding the first camera and the
   largest translation component of the second.
3. Standard deviations of fx, fy, u0, v0 from the reduced system at the optimum.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace

import cv2
import numpy as np
from numpy.typing import NDArray

from ici_geometry import rotation_from_rotvec
from ici_selfcalib.calibration import Calibration
from ici_selfcalib.essential import motion_from_fundamental

BEHIND_RESIDUAL_PX = 1e3  # residual given to an observation whose point is behind the camera


def triangulate_views(projections: list[NDArray[np.float64]], pixels: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Linear triangulation of one point from two or more views (pixels, full P)."""
    rows = []
    for P, (u, v) in zip(projections, pixels):
        rows += [u * P[2] - P[0], v * P[2] - P[1]]
    _, _, vt = np.linalg.svd(np.array(rows))
    X = vt[-1]
    return X[:3] / X[3]


class Reconstruction:
    """Cameras (R, t) by frame index and points by track id, with the observations that tie them."""

    def __init__(self, K: NDArray[np.float64]) -> None:  # noqa: N803
        self.K = K
        self.cameras: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        self.points: dict[int, NDArray[np.float64]] = {}

    def projection(self, frame: int) -> NDArray[np.float64]:
        R, t = self.cameras[frame]
        return self.K @ np.hstack([R, t[:, None]])

    def triangulate_tracks(self, tracks, max_error_px: float = 8.0) -> None:
        ids = set().union(*(tracks[f].keys() for f in self.cameras))
        for track in ids:
            frames = [f for f in self.cameras if track in tracks[f]]
            if len(frames) < 2 or track in self.points:
                continue
            X = triangulate_views([self.projection(f) for f in frames], [tracks[f][track] for f in frames])
            errors = []
            for f in frames:
                R, t = self.cameras[f]
                xc = R @ X + t
                if xc[2] <= 0:
                    errors.append(np.inf)
                    break
                p = self.K @ xc
                errors.append(np.hypot(*(p[:2] / p[2] - tracks[f][track])))
            if max(errors) < max_error_px:
                self.points[track] = X


def initial_reconstruction(result, tracks, K=None) -> Reconstruction:
    K = result.calibration.K if K is None else K
    used = [p for p in result.pairs if p.estimate is not None and not p.reason]
    best = max(used, key=lambda p: int(p.estimate.inliers.sum()))
    i, j = best.frames
    inl = best.estimate.inliers
    motion = motion_from_fundamental(best.estimate.F, K, best.pts1[inl], best.pts2[inl])
    reconstruction = Reconstruction(K)
    reconstruction.cameras[i] = (np.eye(3), np.zeros(3))
    reconstruction.cameras[j] = (motion.R, motion.t)
    reconstruction.triangulate_tracks(tracks)
    remaining = [f for f in range(len(tracks)) if f not in reconstruction.cameras]
    while remaining:
        def seen(f):
            return [k for k in tracks[f] if k in reconstruction.points]
        frame = max(remaining, key=lambda f: len(seen(f)))
        ids = seen(frame)
        remaining.remove(frame)
        if len(ids) < 6:
            continue
        object_points = np.array([reconstruction.points[k] for k in ids])
        image_points = np.array([tracks[frame][k] for k in ids], float)
        ok, rvec, tvec, _ = cv2.solvePnPRansac(object_points, image_points, K, None, reprojectionError=4.0,
                                               iterationsCount=500, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            continue
        reconstruction.cameras[frame] = (cv2.Rodrigues(rvec)[0], tvec.ravel())
        reconstruction.triangulate_tracks(tracks)
    return reconstruction


def _observations(reconstruction: Reconstruction, tracks):
    frames = sorted(reconstruction.cameras)
    point_ids = sorted(reconstruction.points)
    frame_index = {f: k for k, f in enumerate(frames)}
    point_index = {p: k for k, p in enumerate(point_ids)}
    cam, pt, uv = [], [], []
    for f in frames:
        for track, pixel in tracks[f].items():
            if track in point_index:
                cam.append(frame_index[f])
                pt.append(point_index[track])
                uv.append(pixel)
    return frames, point_ids, np.array(cam), np.array(pt), np.array(uv, float)


def bundle_adjust(reconstruction: Reconstruction, tracks, iterations: int = 30):
    """Refine in place; returns (intrinsics (4,), their 4x4 covariance, pixel sigma, inlier fraction)."""
    frames, point_ids, cam, pt, uv = _observations(reconstruction, tracks)
    n_cams, n_pts = len(frames), len(point_ids)
    K = reconstruction.K
    intr = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    Rs = np.array([reconstruction.cameras[f][0] for f in frames])
    ts = np.array([reconstruction.cameras[f][1] for f in frames])
    X = np.array([reconstruction.points[p] for p in point_ids])
    # gauge: camera 0 fixed; the largest translation component of camera 1 fixed (scale)
    scale_axis = int(np.argmax(np.abs(ts[1])))
    free = [(c, k) for c in range(1, n_cams) for k in range(6) if not (c == 1 and k == 3 + scale_axis)]
    column_of = {key: 4 + n for n, key in enumerate(free)}
    n_c = 4 + len(free)

    def residuals_and_jacobians(intr, Rs, ts, X):
        xc = np.einsum('nij,nj->ni', Rs[cam], X[pt]) + ts[cam]
        # an observation whose point is (nearly) behind its camera cannot veto a step: it gets a
        # fixed residual far out in the Cauchy tail and no gradient
        behind = xc[:, 2] <= 1e-6 * np.maximum(np.linalg.norm(xc, axis=1), 1e-12)
        z = np.where(behind, 1.0, xc[:, 2])
        a, b = xc[:, 0] / z, xc[:, 1] / z
        r = np.column_stack([intr[0] * a + intr[2] - uv[:, 0], intr[1] * b + intr[3] - uv[:, 1]])
        r[behind] = BEHIND_RESIDUAL_PX
        m = len(cam)
        d_proj = np.zeros((m, 2, 3))  # d(u, v)/d(x_c)
        d_proj[:, 0, 0], d_proj[:, 0, 2] = intr[0] / z, -intr[0] * a / z
        d_proj[:, 1, 1], d_proj[:, 1, 2] = intr[1] / z, -intr[1] * b / z
        Jc = np.zeros((m, 2, n_c))
        Jc[:, 0, 0], Jc[:, 0, 2], Jc[:, 1, 1], Jc[:, 1, 3] = a, 1.0, b, 1.0
        RX = xc - ts[cam]
        skew = np.zeros((m, 3, 3))  # -[R X]x: d x_c / d w for R <- exp([w]x) R
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = RX[:, 2], -RX[:, 1], RX[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = -RX[:, 2], RX[:, 1], -RX[:, 0]
        d_pose = np.concatenate([np.einsum('mij,mjk->mik', d_proj, skew), d_proj], axis=2)  # (m, 2, 6): w, t
        for (c, k), column in column_of.items():
            rows = cam == c
            Jc[rows, :, column] = d_pose[rows, :, k]
        Jp = np.einsum('mij,mjk->mik', d_proj, Rs[cam])
        Jc[behind], Jp[behind] = 0.0, 0.0
        return r, Jc, Jp, z

    r, Jc, Jp, z = residuals_and_jacobians(intr, Rs, ts, X)
    sigma = 1.4826 * float(np.median(np.linalg.norm(r, axis=1))) / math.sqrt(2) + 1e-6
    c_scale = 3.0 * sigma  # Cauchy scale
    damping = 1e-3

    def robust_cost(r):
        return float(np.sum(c_scale**2 * np.log1p(np.sum(r**2, axis=1) / c_scale**2)))

    cost = robust_cost(r)
    for _ in range(iterations):
        w = 1.0 / (1.0 + np.sum(r**2, axis=1) / c_scale**2)  # IRLS weights of the Cauchy loss
        sw = np.sqrt(w)[:, None, None]
        Jc_w, Jp_w, r_w = Jc * sw, Jp * sw, r * np.sqrt(w)[:, None]
        U = np.einsum('mki,mkj->ij', Jc_w, Jc_w)
        g_c = np.einsum('mki,mk->i', Jc_w, r_w)
        V = np.zeros((n_pts, 3, 3))
        np.add.at(V, pt, np.einsum('mki,mkj->mij', Jp_w, Jp_w))
        W = np.zeros((n_pts, n_c, 3))
        np.add.at(W, pt, np.einsum('mki,mkj->mij', Jc_w, Jp_w))
        g_p = np.zeros((n_pts, 3))
        np.add.at(g_p, pt, np.einsum('mki,mk->mi', Jp_w, r_w))
        improved = False
        while damping < 1e10:
            U_d = U + damping * np.diag(np.maximum(np.diag(U), 1e-9))
            V_d = V + damping * np.maximum(np.einsum('nii->ni', V), 1e-9)[:, :, None] * np.eye(3)
            V_inv = np.linalg.inv(V_d)
            WV = np.einsum('nci,nij->ncj', W, V_inv)
            S = U_d - np.einsum('nci,ndi->cd', WV, W)  # Schur complement: the reduced camera system
            rhs = -g_c + np.einsum('nci,ni->c', WV, g_p)
            try:
                d_c = np.linalg.solve(S, rhs)
            except np.linalg.LinAlgError:
                damping *= 10
                continue
            d_p = -np.einsum('nij,nj->ni', V_inv, g_p + np.einsum('nci,c->ni', W, d_c))
            intr_new = intr + d_c[:4]
            Rs_new, ts_new = Rs.copy(), ts.copy()
            for (c, k), column in column_of.items():
                if k < 3:
                    continue
                ts_new[c, k - 3] += d_c[column]
            for c in range(1, n_cams):
                w_vec = np.array([d_c[column_of[(c, k)]] for k in range(3)])
                Rs_new[c] = rotation_from_rotvec(w_vec) @ Rs[c]
            X_new = X + d_p
            r_new, Jc_new, Jp_new, z_new = residuals_and_jacobians(intr_new, Rs_new, ts_new, X_new)
            if (new_cost := robust_cost(r_new)) < cost:
                converged = cost - new_cost < 1e-10 * cost
                intr, Rs, ts, X, r, Jc, Jp, cost = intr_new, Rs_new, ts_new, X_new, r_new, Jc_new, Jp_new, new_cost
                damping = max(damping / 10, 1e-12)
                improved = True
                break
            damping *= 10
        if not improved or converged:
            break

    # covariance of the intrinsics: sigma^2 (S^-1)[:4, :4] of the undamped reduced system
    w = 1.0 / (1.0 + np.sum(r**2, axis=1) / c_scale**2)
    sw = np.sqrt(w)[:, None, None]
    Jc_w, Jp_w = Jc * sw, Jp * sw
    U = np.einsum('mki,mkj->ij', Jc_w, Jc_w)
    V = np.zeros((n_pts, 3, 3))
    np.add.at(V, pt, np.einsum('mki,mkj->mij', Jp_w, Jp_w))
    W = np.zeros((n_pts, n_c, 3))
    np.add.at(W, pt, np.einsum('mki,mkj->mij', Jc_w, Jp_w))
    # a point seen only from behind has a zero block: a tiny ridge keeps the elimination defined
    ridge = 1e-9 * max(float(np.max(np.einsum('nii->n', V))), 1e-12)
    S = U - np.einsum('nci,nij,ndj->cd', W, np.linalg.inv(V + ridge * np.eye(3)), W)
    inliers = np.linalg.norm(r, axis=1) < 3 * c_scale
    dof = max(2 * int(inliers.sum()) - (n_c + 3 * n_pts), 1)
    sigma_px = math.sqrt(float(np.sum(r[inliers] ** 2)) / dof)
    covariance = sigma_px**2 * np.linalg.pinv(S)[:4, :4]
    for k, f in enumerate(frames):
        reconstruction.cameras[f] = (Rs[k], ts[k])
    for k, p in enumerate(point_ids):
        reconstruction.points[p] = X[k]
    reconstruction.K = np.array([[intr[0], 0, intr[2]], [0, intr[1], intr[3]], [0, 0, 1.0]])
    return intr, covariance, sigma_px, float(inliers.mean())


FOCAL_RETRIES = (1.4, 0.7, 2.0)  # focal scalings tried when the Kruppa start lands in a wrong minimum


def refine_calibration(result, tracks: Sequence[Mapping[int, tuple[float, float]]]) -> Calibration:
    """The Kruppa calibration refined by bundle adjustment over the tracks.

    A right metric reconstruction fits the tracks to the pixel noise that the
    fundamental-matrix fits measured. Near critical motions the Kruppa K can be
    far enough off for the bundle adjustment to settle in a wrong minimum
    that fits much worse; then it is restarted from the Kruppa intrinsics
    with the focal lengths scaled by ``FOCAL_RETRIES`` and the best fit kept.
    """
    noise = float(np.median([p.estimate.sigma_px for p in result.pairs if p.estimate is not None and not p.reason]))
    kruppa_K = result.calibration.K
    best = None
    for scale in (1.0, *FOCAL_RETRIES):
        K = kruppa_K.copy()
        K[0, 0] *= scale
        K[1, 1] *= scale
        K[0, 1] = 0.0
        reconstruction = initial_reconstruction(result, tracks, K)
        if len(reconstruction.cameras) < 2 or len(reconstruction.points) < 10:
            continue
        fit = bundle_adjust(reconstruction, tracks)
        if best is None or fit[2] < best[1][2]:
            best = (reconstruction, fit)
        if fit[2] <= 1.5 * max(noise, 0.1):  # fits the tracks as well as the noise allows: done
            break
    if best is None:
        raise ValueError('bundle adjustment: too little of the scene could be reconstructed')
    reconstruction, (intr, covariance, sigma_px, _) = best
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    kruppa = result.calibration
    return replace(
        kruppa, fx=float(intr[0]), fy=float(intr[1]), u0=float(intr[2]), v0=float(intr[3]),
        K=reconstruction.K.copy(), std={'fx': std[0], 'fy': std[1], 'u0': std[2], 'v0': std[3]},
        residual=sigma_px, method=kruppa.method + '+bundle adjustment',
    )
