"""Compiled P4Pf (numba): :func:`ici_localizer.p4pf.solve_p4pf`, step for step, as loops.

The Python solver is the reference; this kernel takes its steps in the same
order (normalisation, radial null space, third row, three quadrics, their
degree-4 Macaulay null space, Stetter's shift, one camera per real root,
ordered by the unused rotation constraint) with two substitutions numba needs:

* null spaces by Gaussian elimination with complete pivoting (:func:`ici_localizer.kernels.null_space`), then
  orthonormalised (LAPACK's pivoted QR, which the Python solver calls, is not
  reachable from cached numba code). Any basis of a null space gives the same
  roots: the shift's eigenvalues do not depend on it.
* the real eigenvalues of the 8 x 8 shift by Francis's double-shift QR written
  out (numba's real ``eig`` refuses complex eigenvalues, and LAPACK's complex one
  took 32 of the kernel's 85 us), each eigenvector as the null vector of the
  shifted matrix.

Where the Python solver would test a rank against ``RANK_TOLERANCE``, the kernel
gives up (returns -1) far earlier, at ``FALLBACK_TOLERANCE``: the caller then runs
the Python solver, whose answer (or Degenerate) stands. So the kernel changes
how fast a sample is solved, never whether it is.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ici_localizer import p4pf
from ici_localizer.kernels import null_space

MAX_SOLUTIONS = p4pf.MAX_SOLUTIONS
# 1000x the Python solver's rank tolerance: a pivot this small sends the sample to the Python solver
# (over 500 scenes at 1 px, the Macaulay matrix's 27th pivot was at least 2e-5 of the first)
FALLBACK_TOLERANCE = 1e3 * p4pf.RANK_TOLERANCE
# two eigenvalues of the shift closer than this (relative) go to the Python solver: it calls a pair with an
# imaginary part below 1e-8 real, and the kernel's eigenvector of a near-double root would be ill-conditioned
EIGENVALUE_SEPARATION = 1e-6
_MACAULAY_COLUMNS = np.ascontiguousarray(p4pf._MACAULAY_COLUMNS, dtype=np.int64)
_SHIFTS = np.ascontiguousarray(p4pf._SHIFTS, dtype=np.int64)
_QUADRIC_I = np.ascontiguousarray(p4pf._QUADRIC_I, dtype=np.int64)
_QUADRIC_J = np.ascontiguousarray(p4pf._QUADRIC_J, dtype=np.int64)
_SHIFT_FORM = np.ascontiguousarray(p4pf._SHIFT_FORM)
_DIVISOR_FORM = np.ascontiguousarray(p4pf._DIVISOR_FORM)


@njit(cache=True)
def _best_rows(M, count, tolerance):
    """(ok, rows): ``count`` rows of M (r x c, c = count) chosen greedily by largest remaining norm.

    Gram-Schmidt with pivoting on M's rows, the row selection of LAPACK's pivoted QR of M^T;
    not ok when the last chosen row's remaining norm is below ``tolerance`` times the first's.
    """
    r, c = M.shape
    W = M.copy()
    used = np.zeros(r, dtype=np.bool_)
    rows = np.empty(count, dtype=np.int64)
    first = 0.0
    for k in range(count):
        best, chosen = -1.0, -1
        for i in range(r):
            if used[i]:
                continue
            norm = 0.0
            for j in range(c):
                norm += W[i, j] * W[i, j]
            if norm > best:
                best, chosen = norm, i
        best = math.sqrt(best)
        if k == 0:
            first = best
        if not best > tolerance * first or best == 0.0:
            return False, rows
        used[chosen] = True
        rows[k] = chosen
        for i in range(r):  # remove the chosen direction from the rows still free
            if used[i]:
                continue
            dot = 0.0
            for j in range(c):
                dot += W[i, j] * W[chosen, j]
            dot /= best * best
            for j in range(c):
                W[i, j] -= dot * W[chosen, j]
    return True, rows


@njit(cache=True)
def _hessenberg(A):
    """An upper Hessenberg matrix similar to A (Householder reflections from both sides)."""
    n = A.shape[0]
    H = A.copy()
    u = np.empty(n)
    for k in range(n - 2):
        norm = 0.0
        for i in range(k + 1, n):
            norm += H[i, k] * H[i, k]
        norm = math.sqrt(norm)
        if norm == 0.0:
            continue
        alpha = -norm if H[k + 1, k] >= 0.0 else norm
        for i in range(k + 1, n):
            u[i] = H[i, k]
        u[k + 1] -= alpha
        scale = 0.0
        for i in range(k + 1, n):
            scale += u[i] * u[i]
        if scale == 0.0:
            continue
        scale = 2.0 / scale
        for j in range(k, n):  # H <- (I - scale u u^T) H
            dot = 0.0
            for i in range(k + 1, n):
                dot += u[i] * H[i, j]
            dot *= scale
            for i in range(k + 1, n):
                H[i, j] -= dot * u[i]
        for i in range(n):  # H <- H (I - scale u u^T)
            dot = 0.0
            for j in range(k + 1, n):
                dot += H[i, j] * u[j]
            dot *= scale
            for j in range(k + 1, n):
                H[i, j] -= dot * u[j]
        for i in range(k + 2, n):
            H[i, k] = 0.0
    return H


@njit(cache=True)
def _reflect_rows(H, v, count, row, first, last):
    """Rows row..row+count-1 of H, columns first..last, times the reflector I - 2 v v^T / v^T v.

    On H.T the same columns of H times the (symmetric) reflector from the right."""
    vv = 0.0
    for a in range(count):
        vv += v[a] * v[a]
    if vv == 0.0:
        return
    for j in range(first, last + 1):
        dot = 0.0
        for a in range(count):
            dot += v[a] * H[row + a, j]
        dot *= 2.0 / vv
        for a in range(count):
            H[row + a, j] -= dot * v[a]


@njit(cache=True)
def _householder_vector(x, y, z, v):
    """v with (I - 2 v v^T / v^T v) (x, y, z) along the first axis."""
    norm = math.sqrt(x * x + y * y + z * z)
    v[0] = x + (norm if x >= 0.0 else -norm)
    v[1], v[2] = y, z


@njit(cache=True)
def _real_eigenvalues(M, values, separation):
    """The real eigenvalues of M into ``values``; their count, or -1 where the kernel does not decide.

    Francis's implicit double-shift QR on the Hessenberg form (Golub and Van Loan, Alg. 7.5.1-7.5.2),
    eigenvalues only, so each sweep touches just the active block. -1 when the iteration does not
    converge, and when a 2 x 2 block's eigenvalues are nearly equal (a real pair or a complex pair
    within ``separation`` of each other, relative): LAPACK may call such a pair either way, and the
    Python solver then decides.
    """
    H = _hessenberg(M)
    n = H.shape[0]
    v = np.empty(3)
    count = 0
    high = n - 1
    iterations = 0
    while high >= 0:
        low = high
        while low > 0:  # the active block: up to the first negligible subdiagonal entry
            if abs(H[low, low - 1]) <= 2.2e-16 * (abs(H[low - 1, low - 1]) + abs(H[low, low])):
                H[low, low - 1] = 0.0
                break
            low -= 1
        if low == high:
            values[count] = H[high, high]
            count += 1
            high -= 1
            iterations = 0
            continue
        if low == high - 1:
            a, b, c, d = H[low, low], H[low, high], H[high, low], H[high, high]
            p = 0.5 * (a - d)
            q = p * p + b * c
            gap = math.sqrt(abs(q))
            if gap <= separation * max(1.0, abs(d + p)):
                return -1
            if q >= 0.0:
                z = p + (gap if p >= 0.0 else -gap)
                values[count] = d + z
                values[count + 1] = d - b * c / z
                count += 2
            high -= 2
            iterations = 0
            continue
        iterations += 1
        if iterations > 60:
            return -1
        # the shifts: the trailing 2 x 2 block's eigenvalues (their sum and product), or an exceptional pair
        if iterations % 11 == 10:
            s = 1.5 * (abs(H[high, high - 1]) + abs(H[high - 1, high - 2]))
            t = s * s / 2.25
        else:
            s = H[high - 1, high - 1] + H[high, high]
            t = H[high - 1, high - 1] * H[high, high] - H[high - 1, high] * H[high, high - 1]
        x = H[low, low] * H[low, low] + H[low, low + 1] * H[low + 1, low] - s * H[low, low] + t
        y = H[low + 1, low] * (H[low, low] + H[low + 1, low + 1] - s)
        z = H[low + 1, low] * H[low + 2, low + 1]
        for k in range(low, high - 1):  # chase the bulge down the active block
            _householder_vector(x, y, z, v)
            _reflect_rows(H, v, 3, k, max(low, k - 1), high)
            _reflect_rows(H.T, v, 3, k, low, min(k + 3, high))
            x = H[k + 1, k]
            y = H[k + 2, k]
            if k < high - 2:
                z = H[k + 3, k]
        _householder_vector(x, y, 0.0, v)
        _reflect_rows(H, v, 2, high - 1, high - 2, high)
        _reflect_rows(H.T, v, 2, high - 1, low, high)
    return count


@njit(cache=True)
def _quadric_roots(S1, S2, S3, roots):
    """p4pf.intersect_three_quadrics into ``roots`` (8 x 4, unit rows); the count, or -1 (use Python)."""
    macaulay = np.zeros((30, 35))
    for k in range(3):
        S = S1 if k == 0 else (S2 if k == 1 else S3)
        for q in range(10):
            i, j = _QUADRIC_I[q], _QUADRIC_J[q]
            coefficient = 0.5 * (S[i, j] + S[j, i]) * (1.0 if i == j else 2.0)
            for multiplier in range(10):
                macaulay[10 * k + multiplier, _MACAULAY_COLUMNS[multiplier, q]] = coefficient
    ok, null = null_space(macaulay, 27, FALLBACK_TOLERANCE)
    if not ok:
        return -1
    shifted = np.empty((20, 4, MAX_SOLUTIONS))
    for m in range(20):
        for j in range(4):
            shifted[m, j] = null[_SHIFTS[m, j]]
    divisor = np.zeros((20, MAX_SOLUTIONS))
    for m in range(20):
        for j in range(4):
            divisor[m] += _DIVISOR_FORM[j] * shifted[m, j]
    ok, rows = _best_rows(divisor, MAX_SOLUTIONS, FALLBACK_TOLERANCE)
    if not ok:
        return -1
    base = np.empty((MAX_SOLUTIONS, MAX_SOLUTIONS))
    target = np.zeros((MAX_SOLUTIONS, MAX_SOLUTIONS))
    for a in range(MAX_SOLUTIONS):
        base[a] = divisor[rows[a]]
        for j in range(4):
            target[a] += _SHIFT_FORM[j] * shifted[rows[a], j]
    multiplier = np.linalg.solve(base, target)
    values = np.empty(MAX_SOLUTIONS)
    real = _real_eigenvalues(multiplier, values, EIGENVALUE_SEPARATION)
    if real < 0:
        return -1
    count = 0
    coordinates = np.empty(4)
    shifted_matrix = multiplier.copy()
    for index in range(real):
        for i in range(MAX_SOLUTIONS):
            shifted_matrix[i, i] = multiplier[i, i] - values[index]
        ok, vector = null_space(shifted_matrix, MAX_SOLUTIONS - 1, FALLBACK_TOLERANCE)  # the eigenvector
        if not ok:
            return -1  # a (nearly) double eigenvalue: the Python solver decides
        v = vector[:, 0].copy()
        image = base @ v
        energy = image @ image
        if not energy > 0.0:  # (numba raises on a float division by zero; the Python solver's inf is dropped too)
            continue
        for j in range(4):
            coordinates[j] = image @ (shifted[rows, j] @ v) / energy
        norm = math.sqrt(coordinates @ coordinates)
        if norm > 0.0 and np.all(np.isfinite(coordinates)):
            roots[count] = coordinates / norm
            count += 1
    return count


@njit(cache=True)
def solve_p4pf_kernel(world, pixels, u0, v0, Rs, ts, focals):
    """p4pf.solve_p4pf into (Rs 8x3x3, ts 8x3, focals 8), best first; the count, or -1 (use the Python solver).

    -1 covers every case the Python solver refuses (it then raises with its message) and the
    rank tests the kernel decides more cautiously (see the module's doc).
    """
    centroid = np.zeros(3)
    for i in range(4):
        centroid += world[i]
    centroid /= 4.0
    world_scale = 0.0
    image = np.empty((4, 2))
    image_scale = 0.0
    for i in range(4):
        for a in range(3):
            world_scale += (world[i, a] - centroid[a]) ** 2
        image[i, 0], image[i, 1] = pixels[i, 0] - u0, pixels[i, 1] - v0
        image_scale += image[i, 0] ** 2 + image[i, 1] ** 2
    world_scale, image_scale = math.sqrt(world_scale / 4.0), math.sqrt(image_scale / 4.0)
    if world_scale == 0.0 or image_scale == 0.0 or not (np.isfinite(world_scale) and np.isfinite(image_scale)):
        return -1
    homogeneous = np.ones((4, 4))
    x, y, radius2 = np.empty(4), np.empty(4), np.empty(4)
    for i in range(4):
        for a in range(3):
            homogeneous[i, a] = (world[i, a] - centroid[a]) / world_scale
        x[i], y[i] = image[i, 0] / image_scale, image[i, 1] / image_scale
        radius2[i] = x[i] * x[i] + y[i] * y[i]
        if radius2[i] < 1e-12:
            return -1
    radial = np.empty((4, 8))
    for i in range(4):
        for a in range(4):
            radial[i, a], radial[i, 4 + a] = -y[i] * homogeneous[i, a], x[i] * homogeneous[i, a]
    ok, null = null_space(radial, 4, FALLBACK_TOLERANCE)
    if not ok:
        return -1
    N1, N2 = null[:4].copy(), null[4:].copy()
    edges = homogeneous[1:, :3] - homogeneous[0, :3]
    lengths = 1.0
    for i in range(3):
        lengths *= math.sqrt(edges[i] @ edges[i])
    if abs(np.linalg.det(edges)) <= 1e-9 * lengths:
        return -1
    H1, H2 = homogeneous @ N1, homogeneous @ N2
    rhs = np.empty((4, 4))
    for i in range(4):
        rhs[i] = (x[i] * H1[i] + y[i] * H2[i]) / radius2[i]
    N3 = np.linalg.solve(homogeneous, rhs)
    A1, A2, A3 = N1[:3].copy(), N2[:3].copy(), N3[:3].copy()
    roots = np.empty((MAX_SOLUTIONS, 4))
    count = _quadric_roots(A1.T @ A2, A1.T @ A1 - A2.T @ A2, A1.T @ A3, roots)
    if count < 0:
        return -1
    unused_of = np.empty(MAX_SOLUTIONS)
    solutions = 0
    R = np.empty((3, 3))
    t = np.empty(3)
    for r in range(count):
        a = roots[r]
        p1, p2, p3 = N1 @ a, N2 @ a, N3 @ a
        n1, n2 = math.sqrt(p1[:3] @ p1[:3]), math.sqrt(p2[:3] @ p2[:3])
        if n1 == 0.0 or n2 == 0.0:
            continue
        scale = 0.5 * (n1 + n2)
        r1 = p1[:3] / n1
        r2 = p2[:3] - (p2[:3] @ r1) * r1
        r2 /= math.sqrt(r2 @ r2)
        r3 = np.array([r1[1] * r2[2] - r1[2] * r2[1], r1[2] * r2[0] - r1[0] * r2[2], r1[0] * r2[1] - r1[1] * r2[0]])
        w = (p3[:3] @ r3) / scale
        if w == 0.0:
            continue
        sign = 1.0
        if w < 0:  # the other sign of a: p1, p2, p3, r1, r2 and w flip
            sign, w = -1.0, -w
        for a_ in range(3):
            R[0, a_], R[1, a_], R[2, a_] = sign * r1[a_], sign * r2[a_], r3[a_]
        normalised = np.array([sign * p1[3] / scale, sign * p2[3] / scale, sign * p3[3] / (scale * w)])
        for a_ in range(3):
            t[a_] = world_scale * normalised[a_] - (R[a_, 0] * centroid[0] + R[a_, 1] * centroid[1] + R[a_, 2] * centroid[2])
        in_front = True
        for i in range(4):
            if not world[i, 0] * R[2, 0] + world[i, 1] * R[2, 1] + world[i, 2] * R[2, 2] + t[2] > 0:
                in_front = False
                break
        if not in_front:
            continue
        m2, m3 = A2 @ a, A3 @ a
        unused = abs(m2 @ m3) / max(math.sqrt(m2 @ m2) * math.sqrt(m3 @ m3), 1e-300)
        position = solutions  # insertion by the unused constraint's residual, as the Python solver sorts
        while position > 0 and unused_of[position - 1] > unused:
            Rs[position], ts[position] = Rs[position - 1], ts[position - 1]
            focals[position], unused_of[position] = focals[position - 1], unused_of[position - 1]
            position -= 1
        Rs[position] = R
        ts[position] = t
        focals[position] = image_scale / w
        unused_of[position] = unused
        solutions += 1
    return solutions


def warm_up() -> float:
    """Compile (or load from the cache) the kernel on one scene; seconds."""
    import time

    started = time.perf_counter()
    world = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 6.0], [0.0, 1.0, 5.5], [1.0, 1.0, 7.0]])
    pixels = 500.0 * world[:, :2] / world[:, 2:] + np.array([310.0, 250.0])
    solve_p4pf_kernel(world, pixels, 320.0, 240.0, np.empty((MAX_SOLUTIONS, 3, 3)), np.empty((MAX_SOLUTIONS, 3)),
                      np.empty(MAX_SOLUTIONS))
    return time.perf_counter() - started
