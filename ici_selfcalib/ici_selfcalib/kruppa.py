"""Self-calibration from the simplified Kruppa equations (Lourakis & Deriche, Sec. 5-6).

For F = U diag(r, s, 0) V^T and K = A A^T, Eq. 29 says

    r^2 v1'K v1 / u2'K u2  =  r s v1'K v2 / (-u2'K u1)  =  s^2 v2'K v2 / u1'K u1,

three ratios rho_i / phi_i of which two are independent. The fit (Eq. 33)
minimises, over the intrinsics, the sum over fundamental matrices of the
squared differences pi_12, pi_13, pi_23 of those ratios, optionally divided by
their first-order variances (Eqs. 31-32) propagated from the 9x9 covariance of
F through the SVD derivatives of Appendix B.

Everything runs in a centred, scaled image frame (pixel p -> (p - c) / scale,
c the image centre): in raw pixels the ratios of one pair can be hundreds of
times those of another, and F's entries span orders of magnitude. Each F is
normalised to unit Frobenius norm there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ici_selfcalib.svd_derivatives import svd_jacobian


@dataclass(frozen=True)
class ImageFrame:
    """The normalising similarity T: x_n = T x for homogeneous pixels x."""

    center: tuple[float, float]
    scale: float

    @classmethod
    def for_image(cls, image_size: tuple[int, int]) -> ImageFrame:
        width, height = image_size
        return cls(((width - 1) / 2.0, (height - 1) / 2.0), float(max(width, height)))

    @property
    def T(self) -> NDArray[np.float64]:  # noqa: N802
        cx, cy = self.center
        return np.array([[1 / self.scale, 0, -cx / self.scale], [0, 1 / self.scale, -cy / self.scale], [0, 0, 1.0]])

    def fundamental(self, F: NDArray[np.float64], covariance: NDArray[np.float64] | None = None):  # noqa: N803
        """F_n = T^-T F T^-1 / |.| and its covariance (row-major vec), for x2n^T F_n x1n = 0."""
        T_inv = np.linalg.inv(self.T)
        G = T_inv.T @ F @ T_inv
        norm = np.linalg.norm(G)
        Fn = G / norm
        if covariance is None:
            return Fn, None
        linear = np.kron(T_inv.T, T_inv.T)  # vec_r(T^-T F T^-1) = (T^-T kron T^-T) vec_r(F)
        f = Fn.ravel()
        normalise = (np.eye(9) - np.outer(f, f)) / norm
        J = normalise @ linear
        return Fn, J @ covariance @ J.T

    def to_pixels(self, A_n: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N803
        """A in pixels from A in the normalised frame (A_n = T A)."""
        A = np.linalg.solve(self.T, A_n)
        return A / A[2, 2]


def intrinsic_matrix(params: NDArray[np.float64]) -> NDArray[np.float64]:
    """A from (alpha_u, alpha_v, u0, v0[, theta]) with the paper's skew form (Sec. 2)."""
    au, av, u0, v0 = params[:4]
    if len(params) == 5:
        theta = params[4]
        return np.array([[au, -au / math.tan(theta), u0], [0, av / math.sin(theta), v0], [0, 0, 1.0]])
    return np.array([[au, 0, u0], [0, av, v0], [0, 0, 1.0]])


def intrinsic_matrix_jacobian(params: NDArray[np.float64]) -> NDArray[np.float64]:
    """dA/dparams, (3, 3, p)."""
    p = len(params)
    dA = np.zeros((3, 3, p))
    dA[0, 2, 2] = dA[1, 2, 3] = 1.0
    if p == 5:
        au, av, theta = params[0], params[1], params[4]
        dA[0, 0, 0], dA[0, 1, 0] = 1.0, -1.0 / math.tan(theta)
        dA[1, 1, 1] = 1.0 / math.sin(theta)
        dA[0, 1, 4] = au / math.sin(theta) ** 2
        dA[1, 1, 4] = -av * math.cos(theta) / math.sin(theta) ** 2
    else:
        dA[0, 0, 0] = dA[1, 1, 1] = 1.0
    return dA


def intrinsics_from_K(K: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N802, N803
    """A (upper triangular, A[2, 2] = 1) with A A^T = K, by Cholesky of K^-1 (Sec. 6.2, last paragraph)."""
    K = np.asarray(K, float) / K[2, 2]
    try:
        L = np.linalg.cholesky(np.linalg.inv(K))  # K^-1 = L L^T = A^-T A^-1 with A^-T = L
    except np.linalg.LinAlgError:
        raise ValueError('K is not positive definite') from None
    A = np.linalg.inv(L.T)
    return A / A[2, 2]


@dataclass(frozen=True, eq=False)
class KruppaPair:
    """One fundamental matrix in SVD form, with its 9x9 covariance (normalised frame)."""

    RESIDUALS = 3  # pi_12, pi_13, pi_23

    r: float
    s: float
    U: NDArray[np.float64]
    V: NDArray[np.float64]
    covariance: NDArray[np.float64] | None

    @classmethod
    def from_fundamental(cls, F: NDArray[np.float64], covariance: NDArray[np.float64] | None = None) -> KruppaPair:  # noqa: N803
        U, d, Vt = np.linalg.svd(F)
        if d[1] < 1e-9 * d[0]:
            raise ValueError('F has rank below 2')
        return cls(float(d[0]), float(d[1]), U, Vt.T, covariance)

    @cached_property
    def svd_jacobian(self):
        return svd_jacobian(self.U, np.array([self.r, self.s, 0.0]), self.V)

    def ratios(self, K: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """rho (3,) and phi (3,) of Eq. 29."""
        u1, u2 = self.U[:, 0], self.U[:, 1]
        v1, v2 = self.V[:, 0], self.V[:, 1]
        rho = np.array([self.r**2 * v1 @ K @ v1, self.r * self.s * v1 @ K @ v2, self.s**2 * v2 @ K @ v2])
        phi = np.array([u2 @ K @ u2, -(u2 @ K @ u1), u1 @ K @ u1])
        return rho, phi

    def residuals(self, K: NDArray[np.float64]) -> NDArray[np.float64]:
        """pi_12, pi_13, pi_23 (Sec. 6.2)."""
        rho, phi = self.ratios(K)
        q = rho / phi
        return np.array([q[0] - q[1], q[0] - q[2], q[1] - q[2]])

    def residual_jacobian_K(self, K: NDArray[np.float64]) -> NDArray[np.float64]:
        """d(pi)/d(vec_r K), (3, 9), for symmetric K."""
        u1, u2 = self.U[:, 0], self.U[:, 1]
        v1, v2 = self.V[:, 0], self.V[:, 1]
        rho, phi = self.ratios(K)
        d_rho = np.array([self.r**2 * np.outer(v1, v1).ravel(), self.r * self.s * np.outer(v1, v2).ravel(),
                          self.s**2 * np.outer(v2, v2).ravel()])
        d_phi = np.array([np.outer(u2, u2).ravel(), -np.outer(u2, u1).ravel(), np.outer(u1, u1).ravel()])
        d_q = (d_rho * phi[:, None] - rho[:, None] * d_phi) / phi[:, None] ** 2
        return np.array([d_q[0] - d_q[1], d_q[0] - d_q[2], d_q[1] - d_q[2]])

    def residual_variances(self, K: NDArray[np.float64]) -> NDArray[np.float64]:
        """sigma^2 of pi_12, pi_13, pi_23: Eqs. 31-32 with the analytic SVD Jacobian (App. B)."""
        if self.covariance is None:
            raise ValueError('no covariance of F')
        U, V = self.U, self.V
        dd, dU, dV = self.svd_jacobian  # depends on F only: computed once per pair
        u1, u2, v1, v2 = U[:, 0], U[:, 1], V[:, 0], V[:, 1]
        du1, du2, dv1, dv2 = dU[:, 0, :], dU[:, 1, :], dV[:, 0, :], dV[:, 1, :]  # (3, 9)
        dr, ds = dd[0], dd[1]
        r, s = self.r, self.s
        Kv1, Kv2, Ku1, Ku2 = K @ v1, K @ v2, K @ u1, K @ u2
        rho = np.array([r**2 * v1 @ Kv1, r * s * v1 @ Kv2, s**2 * v2 @ Kv2])
        phi = np.array([u2 @ Ku2, -(u2 @ Ku1), u1 @ Ku1])
        # derivatives of rho, phi with respect to the 9 entries of F, through (r, s, U, V)
        d_rho = np.array([
            2 * r * (v1 @ Kv1) * dr + r**2 * 2 * Kv1 @ dv1,
            (s * dr + r * ds) * (v1 @ Kv2) + r * s * (Kv2 @ dv1 + Kv1 @ dv2),
            2 * s * (v2 @ Kv2) * ds + s**2 * 2 * Kv2 @ dv2,
        ])
        d_phi = np.array([2 * Ku2 @ du2, -(Ku1 @ du2 + Ku2 @ du1), 2 * Ku1 @ du1])
        d_q = (d_rho * phi[:, None] - rho[:, None] * d_phi) / phi[:, None] ** 2
        g = np.array([d_q[0] - d_q[1], d_q[0] - d_q[2], d_q[1] - d_q[2]])  # (3, 9)
        return np.einsum('ij,jk,ik->i', g, self.covariance, g)


def closed_form_focals(pairs: list[KruppaPair], max_aspect: float = 2.0) -> tuple[float, float]:
    """Sec. 6.1: principal point at the centre, zero skew, K = diag(k1, k2, 1) in the normalised frame.

    Each pair gives two conics in (k1, k2) (Eq. 30): rho1 phi2 - phi1 rho2 = 0 and
    rho1 phi3 - phi1 rho3 = 0, where every rho, phi is linear in (k1, k2, 1). Their
    real positive intersections with a sane aspect ratio are candidates; the
    median over all pairs' candidates is returned as (alpha_u, alpha_v).
    """
    candidates = []
    for pair in pairs:
        u1, u2, v1, v2 = pair.U[:, 0], pair.U[:, 1], pair.V[:, 0], pair.V[:, 1]
        rho = [pair.r**2 * v1 * v1, pair.r * pair.s * v1 * v2, pair.s**2 * v2 * v2]  # coefficient 3-vectors
        phi = [u2 * u2, -u2 * u1, u1 * u1]
        conics = []
        for i in (1, 2):
            Q = np.outer(rho[0], phi[i]) - np.outer(phi[0], rho[i])
            conics.append((Q + Q.T) / 2)
        for k1, k2 in _conic_intersections(*conics):
            if k1 > 0 and k2 > 0 and 1 / max_aspect**2 < k2 / k1 < max_aspect**2:
                candidates.append((math.sqrt(k1), math.sqrt(k2)))
    if not candidates:
        raise ValueError('the closed-form start found no positive-definite solution with a sane aspect ratio')
    focal = np.median(np.array(candidates), axis=0)
    return float(focal[0]), float(focal[1])


def _conic_intersections(Q1: NDArray[np.float64], Q2: NDArray[np.float64]) -> list[tuple[float, float]]:  # noqa: N803
    """Real (x, y) with [x, y, 1] Q [x, y, 1]^T = 0 for both conics, via the resultant in y."""
    def as_quadratic_in_x(Q):
        # a x^2 + (b y + d) x + (c y^2 + e y + f)
        a, b, d = Q[0, 0], 2 * Q[0, 1], 2 * Q[0, 2]
        c, e, f = Q[1, 1], 2 * Q[1, 2], Q[2, 2]
        return np.array([a]), np.array([b, d]), np.array([c, e, f])  # numpy.polynomial: highest first via poly1d
    A1, B1, C1 = as_quadratic_in_x(Q1)
    A2, B2, C2 = as_quadratic_in_x(Q2)
    p = np.polynomial.polynomial
    # highest-first arrays -> ascending for numpy.polynomial.polynomial
    A1, B1, C1, A2, B2, C2 = (x[::-1] for x in (A1, B1, C1, A2, B2, C2))
    m = p.polysub(p.polymul(A1, C2), p.polymul(A2, C1))  # A1 C2 - A2 C1
    n = p.polysub(p.polymul(A1, B2), p.polymul(A2, B1))  # A1 B2 - A2 B1
    o = p.polysub(p.polymul(B1, C2), p.polymul(B2, C1))  # B1 C2 - B2 C1
    resultant = p.polysub(p.polymul(m, m), p.polymul(n, o))
    if np.allclose(resultant, 0):
        return []
    solutions = []
    for y in p.polyroots(resultant):
        if abs(y.imag) > 1e-8 * max(1.0, abs(y)):
            continue
        y = float(y.real)
        n_y = p.polyval(y, n)
        if abs(n_y) < 1e-14:
            continue
        x = -p.polyval(y, m) / n_y  # the common root of the two quadratics in x
        solutions.append((float(x), y))
    return solutions
