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

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import Degenerate, InvalidInput, NoSolution
from ici_selfcalib.svd_derivatives import svd_jacobians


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
        cx, cy = self.center
        T_inv = np.array([[self.scale, 0, cx], [0, self.scale, cy], [0, 0, 1.0]])
        G = T_inv.T @ F @ T_inv
        norm = np.linalg.norm(G)
        Fn = G / norm
        if covariance is None:
            return Fn, None
        # vec_r(T^-T F T^-1) = (T^-T kron T^-T) vec_r(F), the Kronecker product written out (np.kron is slow)
        linear = (T_inv.T[:, None, :, None] * T_inv.T[None, :, None, :]).reshape(9, 9)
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
        raise InvalidInput('K is not positive definite') from None
    A = np.linalg.inv(L.T)
    return A / A[2, 2]


def bilinear_form(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-major vec of a b^T for stacks of 3-vectors, (N, 9): the linear form x -> a^T K b on vec_r(K)."""
    return np.einsum('ni,nj->nij', a, b).reshape(len(a), 9)


@dataclass(frozen=True, eq=False)
class RatioConstraints:
    """Per pair of views, ratios n_k(K) / d_k(K) that must all be equal, every n_k, d_k linear in vec_r(K).

    Stacked over N pairs so one call evaluates all of them; the residuals are
    the differences ``differences @ q`` of the ratios q. Both the simplified
    (Eq. 29) and the classical (Eq. 21) Kruppa equations take this form.
    """

    numerators: NDArray[np.float64]  # (N, 3, 9)
    denominators: NDArray[np.float64]  # (N, 3, 9)
    differences: NDArray[np.float64]  # (R, 3)

    def __len__(self) -> int:
        return len(self.numerators)

    @property
    def residual_count(self) -> int:
        return len(self.differences)

    def ratios(self, K: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:  # noqa: N803
        k = np.asarray(K, float).ravel()
        return self.numerators @ k, self.denominators @ k

    def residuals(self, K: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N803
        """(N, R): for the simplified equations pi_12, pi_13, pi_23 of Sec. 6.2."""
        n, d = self.ratios(K)
        return (n / d) @ self.differences.T

    def jacobian(self, K: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N803
        """d(residuals)/d(vec_r K), (N, R, 9), for symmetric K."""
        n, d = self.ratios(K)
        dq = (self.numerators * d[..., None] - n[..., None] * self.denominators) / d[..., None] ** 2
        return self.differences @ dq

    def defined(self, tolerance: float = 1e-8) -> NDArray[np.bool_]:
        """(N, R): residuals that are not 0 / 0 for every K.

        A ratio is undefined when its numerator and denominator forms both
        vanish (below ``tolerance`` times the pair's largest form): ZF's
        top-row constraints when a translation lies along the x axis (Table 2).
        A residual is undefined if it involves an undefined ratio. With F of
        unit norm every form of a well-posed pair has a norm of order one.
        """
        n_norm, d_norm = np.linalg.norm(self.numerators, axis=2), np.linalg.norm(self.denominators, axis=2)
        scale = np.maximum(n_norm.max(axis=1), d_norm.max(axis=1))[:, None]
        undefined_ratio = (n_norm <= tolerance * scale) & (d_norm <= tolerance * scale)  # (N, 3)
        return ~((undefined_ratio.astype(float) @ (self.differences != 0).T) > 0)


PI_DIFFERENCES = np.array([[1.0, -1.0, 0.0], [1.0, 0.0, -1.0], [0.0, 1.0, -1.0]])  # pi_12, pi_13, pi_23


@dataclass(frozen=True, eq=False)
class SimplifiedKruppa(RatioConstraints):
    """Eq. 29 for N fundamental matrices F = U diag(r, s, 0) V^T (normalised frame), with their covariances.

    rho = (r^2 v1'K v1, r s v1'K v2, s^2 v2'K v2), phi = (u2'K u2, -u2'K u1, u1'K u1).
    """

    covariances: NDArray[np.float64] | None  # (N, 9, 9) of row-major vec(F)
    # d(coefficients)/dF through r, s, U, V (App. B): (N, 3, 9 entries of F, 9 entries of K)
    numerator_gradients: NDArray[np.float64] | None
    denominator_gradients: NDArray[np.float64] | None

    @classmethod
    def from_fundamentals(cls, fundamentals, covariances=None) -> SimplifiedKruppa:
        U, d, Vt = np.linalg.svd(np.asarray(fundamentals, float).reshape(-1, 3, 3))
        if np.any(d[:, 1] < 1e-9 * d[:, 0]):
            raise Degenerate('F has rank below 2')
        V = Vt.transpose(0, 2, 1)
        r, s = d[:, 0], d[:, 1]
        u1, u2, v1, v2 = U[:, :, 0], U[:, :, 1], V[:, :, 0], V[:, :, 1]
        numerators = np.stack([(r**2)[:, None] * bilinear_form(v1, v1), (r * s)[:, None] * bilinear_form(v1, v2),
                               (s**2)[:, None] * bilinear_form(v2, v2)], axis=1)
        denominators = np.stack([bilinear_form(u2, u2), -bilinear_form(u2, u1), bilinear_form(u1, u1)], axis=1)
        if covariances is None:
            return cls(numerators, denominators, PI_DIFFERENCES, None, None, None)
        dd, dU, dV = svd_jacobians(U, np.column_stack([r, s, np.zeros_like(r)]), V)  # (N, 3, 9), (N, 3, 3, 9)
        dr, ds_ = dd[:, 0], dd[:, 1]  # (N, 9)
        du1, du2, dv1, dv2 = dU[:, :, 0], dU[:, :, 1], dV[:, :, 0], dV[:, :, 1]  # (N, 3, 9)

        def d_outer(a, da, b, db):  # d vec(a b^T) / dF, (N, 9 of F, 9 of K)
            return (np.einsum('nif,nj->nfij', da, b) + np.einsum('ni,njf->nfij', a, db)).reshape(len(a), 9, 9)

        def times(scalar, d_scalar, a, da, b, db):  # d (scalar a b^T) / dF
            return (np.einsum('nf,nq->nfq', d_scalar, bilinear_form(a, b)) + scalar[:, None, None] * d_outer(a, da, b, db))

        numerator_gradients = np.stack([
            times(r**2, 2 * r[:, None] * dr, v1, dv1, v1, dv1),
            times(r * s, s[:, None] * dr + r[:, None] * ds_, v1, dv1, v2, dv2),
            times(s**2, 2 * s[:, None] * ds_, v2, dv2, v2, dv2),
        ], axis=1)
        denominator_gradients = np.stack([d_outer(u2, du2, u2, du2), -d_outer(u2, du2, u1, du1),
                                          d_outer(u1, du1, u1, du1)], axis=1)
        return cls(numerators, denominators, PI_DIFFERENCES, np.asarray(covariances, float),
                   numerator_gradients, denominator_gradients)

    def residual_variances(self, K: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N803
        """sigma^2 of pi_12, pi_13, pi_23 per pair, (N, 3): Eqs. 31-32 with the SVD Jacobian of App. B."""
        if self.covariances is None:
            raise InvalidInput('no covariance of F')
        k = np.asarray(K, float).ravel()
        n, d = self.ratios(K)
        dn, dd = self.numerator_gradients @ k, self.denominator_gradients @ k  # (N, 3, 9 of F)
        dq = (dn * d[..., None] - n[..., None] * dd) / d[..., None] ** 2
        g = self.differences @ dq  # (N, R, 9 of F)
        return np.sum((g @ self.covariances) * g, axis=2)


def closed_form_focals(pairs: SimplifiedKruppa, max_aspect: float = 2.0) -> tuple[float, float]:
    """Sec. 6.1: principal point at the centre, zero skew, K = diag(k1, k2, 1) in the normalised frame.

    Each pair gives two conics in (k1, k2) (Eq. 30): rho1 phi2 - phi1 rho2 = 0 and
    rho1 phi3 - phi1 rho3 = 0, where every rho, phi is linear in (k1, k2, 1). Their
    real positive intersections with a sane aspect ratio are candidates; the
    median over all pairs' candidates is returned as (alpha_u, alpha_v).
    """
    diagonal = [0, 4, 8]  # K11, K22, K33 in vec_r(K)
    rho, phi = pairs.numerators[:, :, diagonal], pairs.denominators[:, :, diagonal]  # (N, 3, 3): forms in (k1, k2, 1)
    conics = []
    for i in (1, 2):
        Q = np.einsum('ni,nj->nij', rho[:, 0], phi[:, i]) - np.einsum('ni,nj->nij', phi[:, 0], rho[:, i])
        conics.append((Q + Q.transpose(0, 2, 1)) / 2)
    k1, k2 = conic_intersections(*conics)
    sane = (k1 > 0) & (k2 > 0) & (k2 > k1 / max_aspect**2) & (k2 < k1 * max_aspect**2)
    if not sane.any():
        raise NoSolution('the closed-form start found no positive-definite solution with a sane aspect ratio')
    focal = np.median(np.sqrt(np.column_stack([k1[sane], k2[sane]])), axis=0)
    return float(focal[0]), float(focal[1])


def _polynomial_product(p: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row by row, the product of polynomials with ascending coefficients: (N, a) x (N, b) -> (N, a + b - 1)."""
    out = np.zeros((len(p), p.shape[1] + q.shape[1] - 1))
    for i in range(p.shape[1]):
        out[:, i:i + q.shape[1]] += p[:, i:i + 1] * q
    return out


def _ascending_values(coefficients: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row by row, polynomials with ascending coefficients (N, a) at points y (N, r), by Horner."""
    value = np.zeros_like(y) + coefficients[:, -1:]
    for column in range(coefficients.shape[1] - 2, -1, -1):
        value = value * y + coefficients[:, column:column + 1]
    return value


def conic_intersections(Q1: NDArray[np.float64], Q2: NDArray[np.float64]) -> tuple[NDArray, NDArray]:  # noqa: N803
    """Real (x, y) with [x, y, 1] Q [x, y, 1]^T = 0 for both conics of each of N pairs (N, 3, 3), via the
    resultant in y (a quartic, solved as its companion matrix's eigenvalues, all pairs at once): (x, y), flat."""
    def as_quadratic_in_x(Q):  # a x^2 + (b y + d) x + (c y^2 + e y + f): coefficients in y, ascending powers
        return Q[:, :1, 0], 2 * Q[:, 0, [2, 1]], np.column_stack([Q[:, 2, 2], 2 * Q[:, 1, 2], Q[:, 1, 1]])

    (A1, B1, C1), (A2, B2, C2) = as_quadratic_in_x(Q1), as_quadratic_in_x(Q2)
    m = A1 * C2 - A2 * C1  # A1 C2 - A2 C1, degree 2
    n = A1 * B2 - A2 * B1  # degree 1
    o = _polynomial_product(B1, C2) - _polynomial_product(B2, C1)  # degree 3
    resultant = _polynomial_product(m, m) - _polynomial_product(n, o)  # Sylvester resultant in y, degree 4
    size = np.abs(resultant).max(axis=1)
    # the conics share a component when the resultant vanishes (unit-norm F: O(1) coefficients)
    quartic = (size >= 1e-14) & (np.abs(resultant[:, 4]) > 1e-12 * size)
    roots = np.full((len(resultant), 4), np.nan + 0j)
    if quartic.any():
        companion = np.zeros((int(quartic.sum()), 4, 4))
        companion[:, 0, :] = -resultant[quartic, 3::-1] / resultant[quartic, 4:5]
        companion[:, [1, 2, 3], [0, 1, 2]] = 1.0
        roots[quartic] = np.linalg.eigvals(companion)
    for row in np.flatnonzero(~quartic & (size >= 1e-14)):  # a lower degree: numpy's roots trims it
        nonzero = np.flatnonzero(np.abs(resultant[row]) > 0)
        found = np.roots(resultant[row, : nonzero[-1] + 1][::-1])
        roots[row, :len(found)] = found
    real = np.isfinite(roots) & (np.abs(roots.imag) <= 1e-8 * np.maximum(1.0, np.abs(roots)))
    y = np.where(real, roots.real, 0.0)
    n_y = _ascending_values(n, y)
    real &= np.abs(n_y) >= 1e-14
    with np.errstate(divide='ignore', invalid='ignore'):
        x = -_ascending_values(m, y) / n_y  # the common root of the two quadratics in x
    return x[real], y[real]


