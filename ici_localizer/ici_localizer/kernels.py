"""Compiled kernels (numba) of the pose solve for the paper's case: general motion, unknown fx, fy, u0, v0.

The Python modules (:mod:`ici_localizer.pose`, ``minimal``, ``dlt``,
``invariants``, ``motion``, ``least_squares``) are the reference; these
kernels are the same algorithm, step for step, written as loops numba
compiles: the 5-point zero-skew solver and the DLT start, the invariant fit
by Levenberg-Marquardt (Eqs. 38-39, whitened as in ``invariants``), the
linear intrinsics (Sec. 4.1), and RANSAC with MSAC, local optimisation, the
tracking prior and the threshold schedule of ``estimate_pose``. A solve costs
a few thousand flops; in Python it costs ~700 numpy calls, here one call.

Every kernel returns a status instead of raising. ``OK`` means the result
is the Python path's (to rounding, checked by the tests on the same scenes);
any other status sends the caller to the Python path, which then raises the
error with its message or, for a numerical corner the kernels do not cover,
solves it. So a kernel can make a solve faster but never change its outcome.

The general solve's kernels live in this one module, P4Pf's in
:mod:`ici_localizer.p4pf_kernel`; numba caches both on disk (``cache=True``,
under ``NUMBA_CACHE_DIR`` when set), and :func:`ici_localizer.compiled.warm_up`
compiles or loads them before a node subscribes.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

OK = 0
FALLBACK = 1  # invalid input, degenerate geometry, no solution, or a corner: let the Python path decide
NEED_MORE_SAMPLES = 2  # RANSAC used every uniform it was given before its stopping rule was met

MIN_DEPTH = 1e-9  # as motion.MIN_DEPTH
MAX_PIXEL = 1e6  # as pose.MAX_PIXEL
PLANARITY_TOLERANCE = 1e-6  # as pose.PLANARITY_TOLERANCE


# ---------------------------------------------------------------- small linear algebra


@njit(cache=True)
def _rotation_from_rotvec(x, y, z):
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-12:
        s, c = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = math.sqrt(theta2)
        s, c = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = 1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y
    R[1, 0], R[1, 1], R[1, 2] = c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x
    R[2, 0], R[2, 1], R[2, 2] = c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)
    return R


@njit(cache=True)
def _mm(A, B):
    """A @ B as loops: for these sizes (3x3 to 3x4) a BLAS call costs more than the arithmetic."""
    rows, inner, cols = A.shape[0], A.shape[1], B.shape[1]
    C = np.zeros((rows, cols))
    for i in range(rows):
        for k in range(inner):
            a = A[i, k]
            for j in range(cols):
                C[i, j] += a * B[k, j]
    return C


@njit(cache=True)
def _cholesky(A):
    """(ok, L) with L L^T = A."""
    p = A.shape[0]
    L = np.zeros((p, p))
    for j in range(p):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False, L
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, p):
            v = A[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    return True, L


@njit(cache=True)
def _cholesky_apply_inverse(L, b):
    p = L.shape[0]
    y = np.empty(p)
    for i in range(p):
        v = b[i]
        for k in range(i):
            v -= L[i, k] * y[k]
        y[i] = v / L[i, i]
    x = np.empty(p)
    for i in range(p - 1, -1, -1):
        v = y[i]
        for k in range(i + 1, p):
            v -= L[k, i] * x[k]
        x[i] = v / L[i, i]
    return x


@njit(cache=True)
def _cholesky_solve(A, b):
    """Solve A x = b for symmetric positive definite A; (ok, x). ok False if A is not positive definite."""
    ok, L = _cholesky(A)
    if not ok:
        return False, b
    return True, _cholesky_apply_inverse(L, b)


@njit(cache=True)
def _inverse_spd(A):
    """(ok, A^-1) by one Cholesky factorisation."""
    p = A.shape[0]
    inverse = np.empty((p, p))
    ok, L = _cholesky(A)
    if not ok:
        return False, inverse
    for j in range(p):
        e = np.zeros(p)
        e[j] = 1.0
        inverse[:, j] = _cholesky_apply_inverse(L, e)
    return True, 0.5 * (inverse + inverse.T)


# ---------------------------------------------------------------- validation (pose._validated, pose._check_geometry)


@njit(cache=True)
def _extreme_eigenvalues_3x3(A):
    """(smallest, largest) eigenvalue of a symmetric 3x3 matrix in closed form (Smith 1961).

    A tenth of LAPACK's time for the planarity check; absolute error ~1e-13 of the largest
    (measured on 2000 random matrices), which the caller's margin absorbs.
    """
    p1 = A[0, 1] ** 2 + A[0, 2] ** 2 + A[1, 2] ** 2
    q = (A[0, 0] + A[1, 1] + A[2, 2]) / 3.0
    if p1 == 0.0:
        values = (A[0, 0], A[1, 1], A[2, 2])
        return min(values), max(values)
    p2 = (A[0, 0] - q) ** 2 + (A[1, 1] - q) ** 2 + (A[2, 2] - q) ** 2 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    B = (A - q * np.eye(3)) / p
    r = 0.5 * (B[0, 0] * (B[1, 1] * B[2, 2] - B[1, 2] * B[2, 1]) - B[0, 1] * (B[1, 0] * B[2, 2] - B[1, 2] * B[2, 0])
               + B[0, 2] * (B[1, 0] * B[2, 1] - B[1, 1] * B[2, 0]))
    phi = math.acos(min(max(r, -1.0), 1.0)) / 3.0
    largest = q + 2.0 * p * math.cos(phi)
    smallest = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return smallest, largest


@njit(cache=True)
def _input_is_valid(world, pixels):
    n = world.shape[0]
    for i in range(n):
        for j in range(3):
            if not math.isfinite(world[i, j]):
                return False
        for j in range(2):
            if not math.isfinite(pixels[i, j]) or abs(pixels[i, j]) > MAX_PIXEL:
                return False
    # duplicates (exact, as pose._validated): all pairs for small n, else sorted by one coordinate
    if n <= 64:
        for i in range(n):
            for j in range(i + 1, n):
                if world[i, 0] == world[j, 0] and world[i, 1] == world[j, 1] and world[i, 2] == world[j, 2]:
                    return False
                if pixels[i, 0] == pixels[j, 0] and pixels[i, 1] == pixels[j, 1]:
                    return False
    for points, width in ((world, 3), (pixels, 2)):
        if n <= 64:
            break
        order = np.argsort(points[:, 0])
        for a in range(n - 1):
            i = order[a]
            for b in range(a + 1, n):
                j = order[b]
                if points[j, 0] != points[i, 0]:
                    break
                same = True
                for c in range(1, width):
                    if points[i, c] != points[j, c]:
                        same = False
                if same:
                    return False
    cx = cy = cz = 0.0
    for i in range(n):
        cx += world[i, 0]
        cy += world[i, 1]
        cz += world[i, 2]
    cx, cy, cz = cx / n, cy / n, cz / n
    scatter = np.zeros((3, 3))
    for i in range(n):
        d = (world[i, 0] - cx, world[i, 1] - cy, world[i, 2] - cz)
        for a in range(3):
            for b in range(3):
                scatter[a, b] += d[a] * d[b]
    smallest, largest = _extreme_eigenvalues_3x3(scatter)
    largest = math.sqrt(max(largest, 0.0))
    # not coplanar (nor collinear), with a margin: within a factor 2 of the threshold the Python path
    # (LAPACK's eigenvalues) decides, so the closed form's 1e-13 error never flips an outcome
    return math.sqrt(max(smallest, 0.0)) >= 2.0 * PLANARITY_TOLERANCE * largest


# ---------------------------------------------------------------- DLT, decomposition, 5-point solver


@njit(cache=True)
def _hartley(world, pixels):
    """(ok, world centre, pixel centre, world scale, pixel scale, T^-1, U): dlt.normalized_dlt's similarities."""
    n = world.shape[0]
    wc = np.zeros(3)
    pc = np.zeros(2)
    for i in range(n):
        for j in range(3):
            wc[j] += world[i, j]
        pc[0] += pixels[i, 0]
        pc[1] += pixels[i, 1]
    wc /= n
    pc /= n
    ws = 0.0
    ps = 0.0
    for i in range(n):
        for j in range(3):
            ws += (world[i, j] - wc[j]) ** 2
        ps += (pixels[i, 0] - pc[0]) ** 2 + (pixels[i, 1] - pc[1]) ** 2
    world_scale, pixel_scale = math.sqrt(ws / n), math.sqrt(ps / n)  # RMS distances to the centroids
    T_inv = np.zeros((3, 3))
    U = np.zeros((4, 4))
    if world_scale < 1e-12 or pixel_scale < 1e-12:
        return False, wc, pc, world_scale, pixel_scale, T_inv, U
    T_inv[0, 0], T_inv[0, 2] = pixel_scale, pc[0]
    T_inv[1, 1], T_inv[1, 2] = pixel_scale, pc[1]
    T_inv[2, 2] = 1.0
    for j in range(3):
        U[j, j] = 1.0 / world_scale
        U[j, 3] = -wc[j] / world_scale
    U[3, 3] = 1.0
    return True, wc, pc, world_scale, pixel_scale, T_inv, U


@njit(cache=True)
def _normalized_point(world, pixels, i, wc, pc, world_scale, pixel_scale, X):
    """Landmark i in the normalised frames: X[:3] in place (X[3] = 1), (u, v) returned."""
    for j in range(3):
        X[j] = (world[i, j] - wc[j]) / world_scale
    return (pixels[i, 0] - pc[0]) / pixel_scale, (pixels[i, 1] - pc[1]) / pixel_scale


@njit(cache=True)
def _normalized_dlt(world, pixels):
    """(ok, A (2n, 12), T^-1 (3x3), U (4x4)) as dlt.normalized_dlt."""
    n = world.shape[0]
    ok, wc, pc, world_scale, pixel_scale, T_inv, U = _hartley(world, pixels)
    A = np.zeros((2 * n, 12))
    if not ok:
        return False, A, T_inv, U
    X = np.ones(4)
    for i in range(n):
        u, v = _normalized_point(world, pixels, i, wc, pc, world_scale, pixel_scale, X)
        for j in range(4):
            A[2 * i, j] = X[j]
            A[2 * i + 1, 4 + j] = X[j]
            A[2 * i, 8 + j] = -u * X[j]
            A[2 * i + 1, 8 + j] = -v * X[j]
    return True, A, T_inv, U


@njit(cache=True)
def _decompose(P):
    """(ok, fx, fy, u0, v0, skew, R, t) as camera.decompose_projection (K divided by k33)."""
    R = np.empty((3, 3))
    t = np.empty(3)
    for i in range(3):
        for j in range(4):
            if not math.isfinite(P[i, j]):
                return False, 0.0, 0.0, 0.0, 0.0, 0.0, R, t
    a, b, c, p = P[0, 0], P[0, 1], P[0, 2], P[0, 3]
    d, e, f, q = P[1, 0], P[1, 1], P[1, 2], P[1, 3]
    g, h, i_, r = P[2, 0], P[2, 1], P[2, 2], P[2, 3]
    det = a * (e * i_ - f * h) - b * (d * i_ - f * g) + c * (d * h - e * g)
    norm = math.sqrt(a * a + b * b + c * c + d * d + e * e + f * f + g * g + h * h + i_ * i_)
    if abs(det) < 1e-12 * norm**3:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, R, t
    if det < 0:
        a, b, c, p, d, e, f, q, g, h, i_, r = -a, -b, -c, -p, -d, -e, -f, -q, -g, -h, -i_, -r
    k33 = math.sqrt(g * g + h * h + i_ * i_)
    r3 = (g / k33, h / k33, i_ / k33)
    k23 = d * r3[0] + e * r3[1] + f * r3[2]
    w2 = (d - k23 * r3[0], e - k23 * r3[1], f - k23 * r3[2])
    k22 = math.sqrt(w2[0] ** 2 + w2[1] ** 2 + w2[2] ** 2)
    r2 = (w2[0] / k22, w2[1] / k22, w2[2] / k22)
    k13 = a * r3[0] + b * r3[1] + c * r3[2]
    k12 = a * r2[0] + b * r2[1] + c * r2[2]
    w1 = (a - k13 * r3[0] - k12 * r2[0], b - k13 * r3[1] - k12 * r2[1], c - k13 * r3[2] - k12 * r2[2])
    k11 = math.sqrt(w1[0] ** 2 + w1[1] ** 2 + w1[2] ** 2)
    R[0, 0], R[0, 1], R[0, 2] = w1[0] / k11, w1[1] / k11, w1[2] / k11
    R[1, 0], R[1, 1], R[1, 2] = r2
    R[2, 0], R[2, 1], R[2, 2] = r3
    tz = r / k33
    ty = (q - k23 * tz) / k22
    tx = (p - k12 * ty - k13 * tz) / k11
    t[0], t[1], t[2] = tx, ty, tz
    return True, k11 / k33, k22 / k33, k13 / k33, k23 / k33, k12 / k33, R, t


@njit(cache=True)
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@njit(cache=True)
def _skew_quartic(P1, P2):
    """Coefficients, highest first, of (m1 x m3).(m2 x m3) on M = M1 + lambda M2 (minimal.skew_quartic)."""
    a1, a2, a3 = P1[0, :3], P1[1, :3], P1[2, :3]
    b1, b2, b3 = P2[0, :3], P2[1, :3], P2[2, :3]
    c13 = (_cross(a1, a3), _cross(a1, b3) + _cross(b1, a3), _cross(b1, b3))
    c23 = (_cross(a2, a3), _cross(a2, b3) + _cross(b2, a3), _cross(b2, b3))
    ascending = np.zeros(5)
    for p in range(3):
        for q in range(3):
            ascending[p + q] += np.dot(c13[p], c23[q])
    return ascending[::-1].copy()


@njit(cache=True)
def null_space(A, rank, tolerance):
    """(ok, N): orthonormal columns spanning the null space of A (m x n, rank ``rank``).

    Gaussian elimination with complete pivoting on the first ``rank`` pivots; not ok when
    the last of them is below ``tolerance`` times the first (the rank is lower).
    """
    m, n = A.shape
    U = A.copy()
    order = np.arange(n)
    # each row's largest entry among the columns not yet eliminated, kept up to date by the elimination
    # itself, so the complete pivot is found among m candidates instead of m x n entries
    row_best, row_column = np.zeros(m), np.zeros(m, dtype=np.int64)
    for i in range(m):
        for j in range(n):
            if abs(U[i, j]) > row_best[i]:
                row_best[i], row_column[i] = abs(U[i, j]), j
    first = 0.0
    for k in range(rank):
        best, pivot_row = -1.0, k
        for i in range(k, m):
            if row_best[i] > best:
                best, pivot_row = row_best[i], i
        pivot_column = row_column[pivot_row]
        if k == 0:
            first = best
        if not best > tolerance * first or best == 0.0:
            return False, np.zeros((n, n - rank))
        if pivot_row != k:
            for j in range(n):
                U[k, j], U[pivot_row, j] = U[pivot_row, j], U[k, j]
            row_best[k], row_best[pivot_row] = row_best[pivot_row], row_best[k]
            row_column[k], row_column[pivot_row] = row_column[pivot_row], row_column[k]
        if pivot_column != k:
            for i in range(m):
                U[i, k], U[i, pivot_column] = U[i, pivot_column], U[i, k]
            order[k], order[pivot_column] = order[pivot_column], order[k]
        for i in range(k + 1, m):
            factor = U[i, k] / U[k, k]
            largest, column = 0.0, k + 1
            for j in range(k + 1, n):
                value = U[i, j] - factor * U[k, j]
                U[i, j] = value
                if abs(value) > largest:
                    largest, column = abs(value), j
            row_best[i], row_column[i] = largest, column
            U[i, k] = 0.0
    free = n - rank
    N = np.zeros((n, free))
    x = np.empty(n)
    for f in range(free):
        for j in range(n):
            x[j] = 0.0
        x[rank + f] = 1.0
        for i in range(rank - 1, -1, -1):  # back substitution on the eliminated rows
            total = U[i, rank + f]
            for j in range(i + 1, rank):
                total += U[i, j] * x[j]
            x[i] = -total / U[i, i]
        for j in range(n):
            N[order[j], f] = x[j]
    # modified Gram-Schmidt, twice (the second pass restores orthogonality lost to cancellation)
    for _ in range(2):
        for f in range(free):
            for g in range(f):
                dot = 0.0
                for j in range(n):
                    dot += N[j, g] * N[j, f]
                for j in range(n):
                    N[j, f] -= dot * N[j, g]
            norm = 0.0
            for j in range(n):
                norm += N[j, f] * N[j, f]
            norm = math.sqrt(norm)
            for j in range(n):
                N[j, f] /= norm
    return True, N


@njit(cache=True)
def _null_space_10x12(A):
    """(status, P1, P2): an orthonormal basis of the 2-D null space of the 10 x 12 DLT system of five points.

    :func:`null_space` (a twentieth of an SVD's time). Where a pivot is small enough for the rank to
    be in question, the SVD decides as minimal.solve_p5_zero_skew does (rank below 10: status -1, a
    degenerate sample), with its basis.
    """
    ok, basis = null_space(A, 10, 1e-7)
    if not ok:  # the rank is in question: decide as the Python path does
        _, singular, vt = np.linalg.svd(A)
        if singular[-1] < 1e-9 * singular[0]:
            return -1, np.empty((3, 4)), np.empty((3, 4))
        return 0, vt[10].copy().reshape(3, 4), vt[11].copy().reshape(3, 4)
    return 0, basis[:, 0].copy().reshape(3, 4), basis[:, 1].copy().reshape(3, 4)


@njit(cache=True)
def _p5(world, pixels, Rs, ts, ks):
    """minimal.solve_p5_zero_skew into (Rs, ts, ks); returns the count, or -1 for a degenerate sample."""
    ok, A, T_inv, U = _normalized_dlt(world, pixels)
    if not ok:
        return -1
    status, P1, P2 = _null_space_10x12(A)
    if status < 0:
        return -1
    coefficients = _skew_quartic(P1, P2)
    leading = coefficients[0]
    candidates = np.empty((5, 3, 4))
    count = 0
    largest = np.max(np.abs(coefficients))
    if abs(leading) < 1e-12 * largest:
        candidates[0] = P2
        count = 1
        degree = 3
        lead = coefficients[1]
        start = 2
    else:
        degree = 4
        lead = leading
        start = 1
    if largest == 0.0:
        return -1  # no quartic at all: the Python path's companion matrix would be all NaN
    while degree > 0 and lead == 0.0:  # np.roots strips exact leading zeros (more roots at infinity)
        lead = coefficients[start]
        start += 1
        degree -= 1
    companion = np.zeros((degree, degree), dtype=np.complex128)
    for j in range(degree):
        companion[0, j] = -coefficients[start + j] / lead
    for j in range(1, degree):
        companion[j, j - 1] = 1.0
    roots = np.linalg.eigvals(companion)
    for root in roots:
        if abs(root.imag) < 1e-8 * max(1.0, abs(root)):
            candidates[count] = P1 + root.real * P2
            count += 1
    solutions = 0
    for m in range(count):
        P = _mm(_mm(T_inv, candidates[m]), U)
        ok, fx, fy, u0, v0, _, R, t = _decompose(P)
        if not ok or not (fx > 0 and fy > 0):
            continue
        in_front = True
        for i in range(world.shape[0]):
            if not world[i, 0] * R[2, 0] + world[i, 1] * R[2, 1] + world[i, 2] * R[2, 2] + t[2] > 0:
                in_front = False
                break
        if not in_front:
            continue
        position = solutions  # insertion in increasing fx, as minimal.solve_p5_zero_skew orders them
        while position > 0 and ks[position - 1, 0] > fx:
            Rs[position], ts[position], ks[position] = Rs[position - 1], ts[position - 1], ks[position - 1]
            position -= 1
        Rs[position] = R
        ts[position] = t
        ks[position, 0], ks[position, 1], ks[position, 2], ks[position, 3] = fx, fy, u0, v0
        solutions += 1
    return solutions


@njit(cache=True)
def _smallest_eigenvector(M):
    """(ok, v): the unit eigenvector of the smallest eigenvalue of the PSD matrix M by inverse iteration.

    dlt.dlt_projection takes it from a full eigendecomposition (LAPACK syevd, 13 us at 12x12 here);
    inverse iteration on one Cholesky factor costs a tenth. ok is False where the answer is not
    clear-cut - no convergence, or a second eigenvalue near zero (a null space of two or more, which
    the Python path refuses as degenerate) - and the caller then leaves the case to the Python path.
    """
    p = M.shape[0]
    trace = 0.0
    for i in range(p):
        trace += M[i, i]
    shifted = M.copy()
    for i in range(p):
        shifted[i, i] += 1e-13 * trace  # positive definite; the eigenvectors are M's
    ok, L = _cholesky(shifted)
    v = np.ones(p) / math.sqrt(p)
    if not ok:
        return False, v
    converged = False
    for _ in range(100):
        w = _cholesky_apply_inverse(L, v)
        w /= math.sqrt(np.dot(w, w))
        if np.dot(w, v) < 0:
            w = -w
        change = 0.0
        for i in range(p):
            change = max(change, abs(w[i] - v[i]))
        v = w
        if change < 1e-15:
            converged = True
            break
    if not converged:
        return False, v
    # the second smallest eigenvalue: a few deflated inverse iterations bound it from above
    u = np.empty(p)
    for i in range(p):
        u[i] = 1.0 if i % 2 == 0 else -1.0
    for _ in range(4):
        u -= np.dot(u, v) * v
        u = _cholesky_apply_inverse(L, u)
        u -= np.dot(u, v) * v
        u /= math.sqrt(np.dot(u, u))
    rayleigh = 0.0
    for i in range(p):
        for j in range(p):
            rayleigh += u[i] * M[i, j] * u[j]
    return rayleigh > 1e-12 * trace, v


@njit(cache=True)
def _dlt_normal_matrix(world, pixels):
    """(ok, A^T A (12x12), T^-1, U) of dlt.normalized_dlt without forming A.

    A's rows are [X, 0, -u X] and [0, X, -v X] (X homogeneous and normalised), so
    A^T A = [[S, 0, -S_u], [0, S, -S_v], [-S_u, -S_v, S_uv]] with S = sum X X^T,
    S_u = sum u X X^T, S_v = sum v X X^T and S_uv = sum (u^2 + v^2) X X^T: a quarter of the work.
    """
    n = world.shape[0]
    ok, wc, pc, world_scale, pixel_scale, T_inv, U = _hartley(world, pixels)
    M = np.zeros((12, 12))
    if not ok:
        return False, M, T_inv, U
    S = np.zeros((4, 4))
    Su = np.zeros((4, 4))
    Sv = np.zeros((4, 4))
    Suv = np.zeros((4, 4))
    X = np.ones(4)
    for i in range(n):
        u, v = _normalized_point(world, pixels, i, wc, pc, world_scale, pixel_scale, X)
        w = u * u + v * v
        for a in range(4):
            for b in range(a, 4):
                product = X[a] * X[b]
                S[a, b] += product
                Su[a, b] += u * product
                Sv[a, b] += v * product
                Suv[a, b] += w * product
    for a in range(4):
        for b in range(a, 4):
            for block in (S, Su, Sv, Suv):
                block[b, a] = block[a, b]
    for a in range(4):
        for b in range(4):
            M[a, b] = S[a, b]
            M[4 + a, 4 + b] = S[a, b]
            M[a, 8 + b] = M[8 + b, a] = -Su[a, b]
            M[4 + a, 8 + b] = M[8 + b, 4 + a] = -Sv[a, b]
            M[8 + a, 8 + b] = Suv[a, b]
    return True, M, T_inv, U


@njit(cache=True)
def _dlt_start(world, pixels):
    """(ok, R, t) of dlt.dlt_pose (the intrinsics of the DLT are not needed by the invariant fit)."""
    ok, M, T_inv, U = _dlt_normal_matrix(world, pixels)
    R = np.empty((3, 3))
    t = np.empty(3)
    if not ok:
        return False, R, t
    ok, vector = _smallest_eigenvector(M)
    if not ok:
        return False, R, t
    P = _mm(_mm(T_inv, vector.reshape(3, 4)), U)
    ok, _, _, _, _, _, R, t = _decompose(P)
    return ok, R, t


# ---------------------------------------------------------------- invariants (invariants.InvariantSystem)


@njit(cache=True)
def _invariant_set(values, offset, base_i, base_k, others, observed, scale, basis, shrink, row0, column0):
    """One coordinate's rows of the system, written in place; False if the coordinate is degenerate."""
    n = values.shape[0]
    bi, bk = int(np.argmin(values)), int(np.argmax(values))
    d = values[bi] - values[bk]
    if bi == bk or abs(d) < 1e-9:
        return False
    m = n - 2
    row = row0
    for j in range(n):
        if j == bi or j == bk:
            continue
        base_i[row], base_k[row], others[row] = offset + bi, offset + bk, offset + j
        observed[row] = (values[bi] - values[j]) / d
        scale[row] = d
        row += 1
    # (I + U U^T)^(-1/2) = I + V diag(shrink) V^T for U = [1 - J, J] (invariants._inverse_sqrt_identity_plus_gram)
    g11 = g12 = g22 = 0.0
    for r in range(row0, row0 + m):
        p_, q_ = 1.0 - observed[r], observed[r]
        g11 += p_ * p_
        g12 += p_ * q_
        g22 += q_ * q_
    half_trace, half_gap = (g11 + g22) / 2.0, math.hypot((g11 - g22) / 2.0, g12)
    eigenvalues = (half_trace + half_gap, half_trace - half_gap)
    for col in range(2):
        eigenvalue = eigenvalues[col]
        if abs(g12) > 1e-300:
            e1, e2 = eigenvalue - g22, g12
        elif (col == 0) == (g11 >= g22):
            e1, e2 = 1.0, 0.0
        else:
            e1, e2 = 0.0, 1.0
        if eigenvalue <= 1e-12 * max(eigenvalues[0], 1e-300):
            shrink[column0 + col] = 0.0
            continue
        norm = math.hypot(e1, e2) * math.sqrt(eigenvalue)
        for r in range(row0, row0 + m):
            basis[r, column0 + col] = (e1 * (1.0 - observed[r]) + e2 * observed[r]) / norm
        shrink[column0 + col] = 1.0 / math.sqrt(1.0 + eigenvalue) - 1.0
    return True


@njit(cache=True)
def _invariant_system(pixels):
    n = pixels.shape[0]
    rows = 2 * (n - 2)
    base_i = np.empty(rows, dtype=np.int64)
    base_k = np.empty(rows, dtype=np.int64)
    others = np.empty(rows, dtype=np.int64)
    observed = np.empty(rows)
    scale = np.empty(rows)
    basis = np.zeros((rows, 4))
    shrink = np.zeros(4)
    ok = _invariant_set(pixels[:, 0].copy(), 0, base_i, base_k, others, observed, scale, basis, shrink, 0, 0)
    ok = ok and _invariant_set(pixels[:, 1].copy(), n, base_i, base_k, others, observed, scale, basis, shrink, n - 2, 2)
    return ok, base_i, base_k, others, observed, scale, basis, shrink


@njit(cache=True)
def _whitened_normal_equations(R, centre, world, base_i, base_k, others, observed, scale, basis, shrink):
    """(ok, |r|^2, J^T J, -J^T r) of GeneralMotion.normalized_coordinates then InvariantSystem.whitened_residuals.

    The rows are the n - 2 J invariants, then the n - 2 K invariants; the whitening basis has
    nonzero entries in columns 0-1 for the first and 2-3 for the second (InvariantSystem.from_pixels).
    The LM needs only these sums, so the whitened rows are accumulated as they are made (in the
    order least_squares sums J^T J and J^T r) and never stored.
    """
    n = world.shape[0]
    c = np.empty(2 * n)
    dc = np.empty((2 * n, 6))
    rows = observed.shape[0]
    for i in range(n):
        dx, dy, dz = world[i, 0] - centre[0], world[i, 1] - centre[1], world[i, 2] - centre[2]
        x = R[0, 0] * dx + R[0, 1] * dy + R[0, 2] * dz
        y = R[1, 0] * dx + R[1, 1] * dy + R[1, 2] * dz
        z = R[2, 0] * dx + R[2, 1] * dy + R[2, 2] * dz
        if z <= MIN_DEPTH:
            return False, 0.0, np.empty((6, 6)), np.empty(6)
        inv_z = 1.0 / z
        a, b = x * inv_z, y * inv_z
        c[i], c[n + i] = a, b
        # camera-axis derivatives times R give world-axis ones (motion.GeneralMotion.normalized_coordinates)
        for k in range(3):
            dc[i, k] = -inv_z * R[0, k] + a * inv_z * R[2, k]
            dc[n + i, k] = -inv_z * R[1, k] + b * inv_z * R[2, k]
            dc[i, 3 + k] = a * b * R[0, k] - (1.0 + a * a) * R[1, k] + b * R[2, k]
            dc[n + i, 3 + k] = (1.0 + b * b) * R[0, k] - a * b * R[1, k] - a * R[2, k]
    stacked = np.empty((rows, 7))
    for r in range(rows):
        i, k, j = base_i[r], base_k[r], others[r]
        denominator = c[i] - c[k]
        value = (c[i] - c[j]) / denominator
        stacked[r, 0] = observed[r] - value
        for p in range(6):
            stacked[r, 1 + p] = -((dc[i, p] - dc[j, p]) - value * (dc[i, p] - dc[k, p])) / denominator
    # W S = D (S + V diag(shrink) V^T S), V with two columns per coordinate (rows of J, then of K)
    projected = np.zeros((4, 7))
    half = rows // 2
    for r in range(rows):
        q0 = 0 if r < half else 2
        for q in range(q0, q0 + 2):
            v = basis[r, q]
            for p in range(7):
                projected[q, p] += v * stacked[r, p]
    for q in range(4):
        for p in range(7):
            projected[q, p] *= shrink[q]
    cost = 0.0
    normal = np.zeros((6, 6))
    gradient = np.zeros(6)
    row = np.empty(6)
    for r in range(rows):
        q0 = 0 if r < half else 2
        b0, b1 = basis[r, q0], basis[r, q0 + 1]
        residual = scale[r] * (stacked[r, 0] + b0 * projected[q0, 0] + b1 * projected[q0 + 1, 0])
        for p in range(6):
            row[p] = scale[r] * (stacked[r, 1 + p] + b0 * projected[q0, 1 + p] + b1 * projected[q0 + 1, 1 + p])
        cost += residual * residual
        for a in range(6):
            gradient[a] -= row[a] * residual
            for b in range(a, 6):
                normal[a, b] += row[a] * row[b]
    for a in range(6):
        for b in range(a):
            normal[a, b] = normal[b, a]
    return True, cost, normal, gradient


# ---------------------------------------------------------------- the fit (pose._refine for 'fx fy u0 v0', general motion)


@njit(cache=True)
def _fit(R, t, world, pixels):
    """LM on the whitened invariants from (R, t), then the linear intrinsics.

    Returns (status, R, t, k (4), unit covariance (6x6), cost, residual count, iterations), the
    iterations negative when the iteration cap stopped the fit (least_squares.MAX_ITERATIONS).
    """
    n = world.shape[0]
    k = np.zeros(4)
    covariance = np.zeros((6, 6))
    ok, base_i, base_k, others, observed, scale, basis, shrink = _invariant_system(pixels)
    if not ok:
        return FALLBACK, R, t, k, covariance, 0.0, 0, 0
    centre = -_mm(R.T, t.reshape(3, 1))[:, 0]
    ok, cost, normal, gradient = _whitened_normal_equations(R, centre, world, base_i, base_k, others, observed, scale,
                                                            basis, shrink)
    if not ok:
        return FALLBACK, R, t, k, covariance, 0.0, 0, 0
    damping = 1e-4
    iteration = 0
    capped = True  # least_squares.MAX_ITERATIONS unless a break below
    for iteration in range(1, 51):  # least_squares.levenberg_marquardt, max_iterations 50
        diagonal = np.maximum(np.diag(normal).copy(), 1e-12)
        improved = False
        converged = False
        while damping < 1e12:
            damped = normal.copy()
            for p in range(6):
                damped[p, p] += damping * diagonal[p]
            solved, step = _cholesky_solve(damped, gradient)
            if not solved:
                damping *= 10.0
                continue
            R_wc = _mm(_rotation_from_rotvec(step[3], step[4], step[5]), R.T)
            candidate_centre = centre + step[:3]
            candidate_R = R_wc.T.copy()
            valid, trial_cost, trial_normal, trial_gradient = _whitened_normal_equations(
                candidate_R, candidate_centre, world, base_i, base_k, others, observed, scale, basis, shrink)
            if valid:
                if trial_cost < cost:
                    converged = cost - trial_cost <= 1e-6 * cost
                    R, centre, cost = candidate_R, candidate_centre, trial_cost
                    normal, gradient = trial_normal, trial_gradient
                    damping = max(damping / 10.0, 1e-12)
                    improved = True
                    break
                if trial_cost - cost <= 1e-6 * cost:
                    converged = True  # at the minimum to rounding (least_squares.levenberg_marquardt)
                    break
            damping *= 10.0
        if not improved or converged:
            capped = False
            break
    t = -_mm(R, centre.reshape(3, 1))[:, 0]
    # intrinsics: u = fx a + u0, v = fy b + v0 by least squares (Sec. 4.1; intrinsics.IntrinsicsModel.fit)
    for axis in range(2):
        s1 = s2 = sy = sxy = 0.0
        for i in range(n):
            dx, dy, dz = world[i, 0] - centre[0], world[i, 1] - centre[1], world[i, 2] - centre[2]
            z = R[2, 0] * dx + R[2, 1] * dy + R[2, 2] * dz
            value = (R[axis, 0] * dx + R[axis, 1] * dy + R[axis, 2] * dz) / z
            s1 += value
            s2 += value * value
            sy += pixels[i, axis]
            sxy += value * pixels[i, axis]
        determinant = n * s2 - s1 * s1
        if not abs(determinant) > 0.0:
            return FALLBACK, R, t, k, covariance, 0.0, 0, 0
        k[axis] = (n * sxy - s1 * sy) / determinant
        k[2 + axis] = (s2 * sy - s1 * sxy) / determinant
    ok, covariance = _inverse_spd(normal)
    if not ok:
        return FALLBACK, R, t, k, covariance, 0.0, 0, 0
    return OK, R, t, k, covariance, cost, observed.shape[0], -iteration if capped else iteration


@njit(cache=True)
def _reprojection_errors(R, t, k, world, pixels, errors):
    for i in range(world.shape[0]):
        x = R[0, 0] * world[i, 0] + R[0, 1] * world[i, 1] + R[0, 2] * world[i, 2] + t[0]
        y = R[1, 0] * world[i, 0] + R[1, 1] * world[i, 1] + R[1, 2] * world[i, 2] + t[1]
        z = R[2, 0] * world[i, 0] + R[2, 1] * world[i, 1] + R[2, 2] * world[i, 2] + t[2]
        if not z > 0:
            errors[i] = np.inf
            continue
        du = k[0] * x / z + k[2] - pixels[i, 0]
        dv = k[1] * y / z + k[3] - pixels[i, 1]
        errors[i] = math.sqrt(du * du + dv * dv)


@njit(cache=True)
def _aspect_gap(k):
    return abs(math.log(abs(k[1] / k[0]))) if k[0] != 0.0 and k[1] != 0.0 else np.inf


@njit(cache=True)
def _solve(world, pixels):
    """pose._solve: the start(s) (5-point solver at n = 5, DLT above), each refined, the best kept.

    Returns (status, R, t, k, covariance, cost, residual count, iterations, exact solutions).
    """
    n = world.shape[0]
    Rs = np.empty((4, 3, 3))
    ts = np.empty((4, 3))
    ks = np.empty((4, 4))
    if n == 5:
        count = _p5(world, pixels, Rs, ts, ks)
        if count <= 0:
            return FALLBACK, Rs[0], ts[0], ks[0], np.zeros((6, 6)), 0.0, 0, 0, 0
        solutions = count
    else:
        ok, R, t = _dlt_start(world, pixels)
        if not ok:
            return FALLBACK, Rs[0], ts[0], ks[0], np.zeros((6, 6)), 0.0, 0, 0, 0
        Rs[0], ts[0] = R, t
        count, solutions = 1, 0
    found = False
    best_R, best_t, best_k, best_cov = Rs[0], ts[0], ks[0], np.zeros((6, 6))
    best_cost, best_rows, best_iterations = np.inf, 0, 0
    for m in range(count):
        status, R, t, k, cov, cost, rows, iterations = _fit(Rs[m].copy(), ts[m].copy(), world, pixels)
        if status != OK:
            continue
        tolerance = 1e-12 * max(best_cost, 1.0)
        tie = abs(cost - best_cost) <= tolerance and _aspect_gap(k) < _aspect_gap(best_k)
        if not found or cost < best_cost - tolerance or tie:
            found = True
            best_R, best_t, best_k, best_cov, best_cost, best_rows, best_iterations = R, t, k, cov, cost, rows, iterations
    if not found:
        return FALLBACK, best_R, best_t, best_k, best_cov, 0.0, 0, 0, 0
    return OK, best_R, best_t, best_k, best_cov, best_cost, best_rows, best_iterations, solutions


@njit(cache=True)
def _summary(R, t, k, covariance, cost, rows, iterations, world, pixels, mask, prior_sigma):
    """pose._result's numbers: (covariance for the estimated noise, [fx, fy, u0, v0, rms px, sigma px,
    dof, iterations, converged]) - one array, so the caller unpacks Python floats in one call."""
    redundancy = rows - 6
    sigma = math.sqrt(cost / redundancy) if redundancy >= 3 else prior_sigma
    values = np.empty(9)
    values[0], values[1], values[2], values[3] = k[0], k[1], k[2], k[3]
    values[4] = inlier_rms(R, t, k, world, pixels, mask)
    values[5] = sigma
    values[6] = max(redundancy, 0)
    values[7] = abs(iterations)
    values[8] = 1.0 if iterations > 0 else 0.0  # negative iterations: stopped by the cap
    return sigma * sigma * covariance, values


@njit(cache=True)
def solve_general(world, pixels, prior_sigma):
    """estimate_pose without RANSAC for general motion and unknown fx, fy, u0, v0.

    Returns (status, R, t, covariance, values (see _summary), exact solutions, inlier mask).
    """
    mask = np.ones(world.shape[0], dtype=np.bool_)  # every landmark is used without RANSAC
    if world.shape[0] < 5 or not _input_is_valid(world, pixels):
        return FALLBACK, np.eye(3), np.zeros(3), np.zeros((6, 6)), np.zeros(9), 0, mask
    status, R, t, k, covariance, cost, rows, iterations, solutions = _solve(world, pixels)
    if status != OK:
        return FALLBACK, R, t, covariance, np.zeros(9), 0, mask
    scaled, values = _summary(R, t, k, covariance, cost, rows, iterations, world, pixels, mask, prior_sigma)
    return OK, R, t, scaled, values, solutions, mask


# ---------------------------------------------------------------- RANSAC (ici_geometry.ransac with pose.PoseRansacEstimator)


@njit(cache=True)
def _required_iterations(inliers, data, sample_size, confidence):
    if inliers >= data:
        return 1
    p = 1.0
    for i in range(sample_size):
        p *= max(inliers - i, 0) / (data - i)
    if p <= 0.0:
        return 2**31 - 1
    if p >= 1.0:
        return 1
    return max(1, int(math.ceil(math.log(1.0 - confidence) / math.log1p(-p))))


@njit(cache=True)
def _msac(errors, threshold):
    score = 0.0
    for e in errors:
        score += min(e, threshold) ** 2
    return score


@njit(cache=True)
def _subset(world, pixels, mask):
    count = 0
    for value in mask:
        count += value
    w = np.empty((count, 3))
    p = np.empty((count, 2))
    j = 0
    for i in range(mask.shape[0]):
        if mask[i]:
            w[j] = world[i]
            p[j] = pixels[i]
            j += 1
    return w, p


@njit(cache=True)
def ransac_general(world, pixels, uniforms, cap, threshold, confidence, min_iterations, min_inlier_ratio,
                   local_optimization, has_prior, prior_R, prior_t, prior_k, prior_min_inlier_ratio, prior_threshold_factor,
                   prior_sigma):
    """estimate_pose with RANSAC (and optionally a tracking prior) for general motion, fx fy u0 v0.

    Returns (status, R, t, covariance, values (see _summary), fitted mask,
    stats = [iterations, inliers, refinements, degenerate, hypotheses], score).
    """
    n, s = world.shape[0], 5
    stats = np.zeros(5, dtype=np.int64)
    fitted = np.zeros(n, dtype=np.bool_)
    errors = np.empty(n)
    empty = (np.eye(3), np.zeros(3), np.zeros(4), np.zeros((6, 6)))
    if n <= s or not _input_is_valid(world, pixels):
        return FALLBACK, empty[0], empty[1], empty[3], np.zeros(9), fitted, stats, 0.0
    have_fit = False
    R = np.eye(3)
    t = np.zeros(3)
    k = np.zeros(4)
    covariance = np.zeros((6, 6))
    cost, rows, iterations = 0.0, 0, 0
    score = np.nan
    if has_prior:  # pose._prior_hypothesis
        needed_ratio = max(min_inlier_ratio, prior_min_inlier_ratio)
        _reprojection_errors(prior_R, prior_t, prior_k, world, pixels, errors)
        near = errors < prior_threshold_factor * threshold
        count = near.sum()
        if count > s and count / n >= needed_ratio:
            w, p = _subset(world, pixels, near)
            status, R, t, k, covariance, cost, rows, iterations = _fit(prior_R.copy(), prior_t.copy(), w, p)
            if status == OK:
                _reprojection_errors(R, t, k, world, pixels, errors)
                held = (errors < threshold).sum()
                if held > s and held / n >= needed_ratio:
                    have_fit = True
                    fitted = near
                    stats[1], stats[2], stats[4] = held, 1, 1
    if not have_fit:
        Rs = np.empty((4, 3, 3))
        ts = np.empty((4, 3))
        ks = np.empty((4, 4))
        accept_ratio = max(min_inlier_ratio, 0.1)
        best_score = np.inf
        best_inliers = np.zeros(n, dtype=np.bool_)
        have_best = False
        best_refined = False
        refined_on = np.zeros(n, dtype=np.bool_)
        needed = cap
        iteration = refinements = degenerate = hypotheses = 0
        pool = np.empty(n, dtype=np.int64)
        sample_world = np.empty((s, 3))
        sample_pixels = np.empty((s, 2))
        while iteration < max(min(needed, cap), min_iterations):
            if iteration == uniforms.shape[0]:
                return NEED_MORE_SAMPLES, empty[0], empty[1], empty[3], np.zeros(9), fitted, stats, 0.0
            for i in range(n):
                pool[i] = i
            for j in range(s):  # ransac.sample_indices
                pick = j + min(int(uniforms[iteration, j] * (n - j)), n - j - 1)
                pool[j], pool[pick] = pool[pick], pool[j]
                sample_world[j] = world[pool[j]]
                sample_pixels[j] = pixels[pool[j]]
            iteration += 1
            count = _p5(sample_world, sample_pixels, Rs, ts, ks)
            if count < 0:
                degenerate += 1
                continue
            for m in range(count):
                hypotheses += 1
                _reprojection_errors(Rs[m], ts[m], ks[m], world, pixels, errors)
                hypothesis_score = _msac(errors, threshold)
                if hypothesis_score >= best_score:
                    continue
                best_score, best_inliers, have_best, best_refined = hypothesis_score, errors < threshold, True, False
                R, t, k = Rs[m].copy(), ts[m].copy(), ks[m].copy()
                inlier_count = best_inliers.sum()
                if local_optimization and inlier_count > s and inlier_count / n >= accept_ratio:
                    refinements += 1
                    w, p = _subset(world, pixels, best_inliers)
                    status, R2, t2, k2, cov2, cost2, rows2, iterations2 = _fit(R.copy(), t.copy(), w, p)
                    if status == OK:
                        _reprojection_errors(R2, t2, k2, world, pixels, errors)
                        refined_score = _msac(errors, threshold)
                        if refined_score < best_score:
                            refined_on = best_inliers
                            best_score, best_inliers = refined_score, errors < threshold
                            R, t, k, covariance, cost, rows, iterations = R2, t2, k2, cov2, cost2, rows2, iterations2
                            best_refined = True
                needed = _required_iterations(best_inliers.sum(), n, s, confidence)
        if not have_best or best_inliers.sum() <= s:
            return FALLBACK, empty[0], empty[1], empty[3], np.zeros(9), fitted, stats, 0.0
        stats[0], stats[1], stats[2], stats[3], stats[4] = iteration, best_inliers.sum(), refinements, degenerate, hypotheses
        score = best_score
        if best_refined:
            fitted = refined_on
        else:
            w, p = _subset(world, pixels, best_inliers)
            status, R, t, k, covariance, cost, rows, iterations, _ = _solve(w, p)
            if status != OK:
                return FALLBACK, empty[0], empty[1], empty[3], np.zeros(9), fitted, stats, 0.0
            fitted = best_inliers
    # the threshold schedule of estimate_pose (LO-RANSAC's re-classification)
    factors = (3.0, 2.0, 1.0, 1.0, 1.0)
    for f in range(5):
        factor = factors[f]
        _reprojection_errors(R, t, k, world, pixels, errors)
        new_inliers = errors < factor * threshold
        if new_inliers.sum() < 5:
            break
        same = True
        for i in range(n):
            if new_inliers[i] != fitted[i]:
                same = False
                break
        if same:
            if factor == 1.0:
                break
            continue
        fitted = new_inliers
        w, p = _subset(world, pixels, fitted)
        status, R, t, k, covariance, cost, rows, iterations = _fit(R.copy(), t.copy(), w, p)
        if status != OK:
            return FALLBACK, empty[0], empty[1], empty[3], np.zeros(9), fitted, stats, 0.0
    scaled, values = _summary(R, t, k, covariance, cost, rows, iterations, world, pixels, fitted, prior_sigma)
    return OK, R, t, scaled, values, fitted, stats, score


def warm_up() -> dict[str, float]:
    """Compile (or load from the cache) every kernel on a tiny problem; seconds per stage."""
    started = time.perf_counter()
    rng = np.random.default_rng(0)
    world = rng.uniform(-1.0, 1.0, (12, 3)) + np.array([0.0, 0.0, 6.0])
    pixels = 500.0 * world[:, :2] / world[:, 2:] + 320.0
    solve_general(world, pixels, 1.0)
    solve_general(world[:5].copy(), pixels[:5].copy(), 1.0)
    solved = time.perf_counter()
    ransac_general(world, pixels, rng.random((8, 5)), 8, 2.0, 0.999, 0, 0.0, True, False,
                   np.eye(3), np.zeros(3), np.zeros(4), 0.5, 3.0, 1.0)
    return {'solve_s': solved - started, 'ransac_s': time.perf_counter() - solved}


@njit(cache=True)
def inlier_rms(R, t, k, world, pixels, mask):
    """Reprojection RMS over the landmarks in ``mask`` (PoseEstimate.rms_px)."""
    errors = np.empty(world.shape[0])
    _reprojection_errors(R, t, k, world, pixels, errors)
    total, count = 0.0, 0
    for i in range(world.shape[0]):
        if mask[i]:
            total += errors[i] * errors[i]
            count += 1
    return math.sqrt(total / count)
