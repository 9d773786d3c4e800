"""Pose and focal length from 4 landmarks off a plane, principal point known (P4Pf).

The camera is P ~ diag(1, 1, w) [R | t] with w = 1/f in pixel coordinates centred
on the principal point (x, y). Its rows p1 = [r1 t1], p2 = [r2 t2], p3 = w [r3 t3]:

1. *Radial constraint.* x p2.X - y p1.X = 0 holds whatever f and the third row
   are (the image direction from the principal point does not depend on them):
   4 linear equations on the 8 entries of p1, p2, a 4-D null space, so
   (p1, p2) = (N1 a, N2 a) for a in P^3.
2. *Third row, linear.* x p3.X = p1.X and y p3.X = p2.X give, for 4 landmarks
   off a plane, p3 = N3 a (one 4 x 4 solve): all of P is linear in a.
3. *Rotation.* With m1, m2, m3 the left 3-vectors of the rows, R is a rotation
   iff m1.m2 = 0, |m1|^2 = |m2|^2, m1.m3 = 0 and m2.m3 = 0: four quadrics in a,
   one more than a minimal problem needs (P4Pf is over-determined by one: 8
   measurements, 7 unknowns). The first three define the solver (Bezout: at most
   8 solutions in P^3); the fourth orders them.
4. *Three quadrics in P^3* by the null space of their Macaulay matrix in degree 4
   (30 x 35, null space of dimension 8 = the Hilbert function of the complete
   intersection from degree 3 on) and the shift by a linear form: the roots are
   the eigenvectors of S1^-1 S2 (Stetter; Dreesen, Batselier and De Moor 2012).

Formulation after Larsson, Kukelova and Oskarsson (ICCV 2017); the Macaulay-null-space
solve is generic and needs no elimination template. Coplanar landmarks go through
the homography (:mod:`ici_localizer.planar`), which this solver refuses.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dgeqp3, dorgqr

from ici_geometry import Intrinsics
from ici_geometry.errors import Degenerate, InvalidInput
from ici_localizer.minimal import CameraSolution

RANK_TOLERANCE = 1e-10  # relative singular value below which a linear system has lost rank
MAX_SOLUTIONS = 8


def _monomials(degree: int) -> list[tuple[int, ...]]:
    """Exponents of the degree-``degree`` monomials in 4 variables."""
    return [e for e in itertools.product(range(degree + 1), repeat=4) if sum(e) == degree]


_DEGREE2, _DEGREE3, _DEGREE4 = _monomials(2), _monomials(3), _monomials(4)
_INDEX4 = {e: i for i, e in enumerate(_DEGREE4)}
_UNIT = [tuple(int(i == j) for i in range(4)) for j in range(4)]
# column of (multiplier monomial m) x (quadric monomial q) in the degree-4 Macaulay matrix: 10 x 10
_MACAULAY_COLUMNS = np.array([[_INDEX4[tuple(a + b for a, b in zip(m, q))] for q in _DEGREE2] for m in _DEGREE2])
# row of (degree-3 monomial) x (variable j) among the degree-4 monomials: 20 x 4
_SHIFTS = np.array([[_INDEX4[tuple(a + b for a, b in zip(m, _UNIT[j]))] for j in range(4)] for m in _DEGREE3])
_QUADRIC_I, _QUADRIC_J = (np.array(v) for v in zip(*[tuple(i for i in range(4) for _ in range(e[i])) for e in _DEGREE2]))
# fixed generic linear forms for the shift and the dehomogenisation (any generic choice works)
_SHIFT_FORM = np.array([0.5377, 1.8339, -2.2588, 0.8622])
_DIVISOR_FORM = np.array([0.3188, -1.3077, -0.4336, 0.3426])


def _quadric_coefficients(S: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N803
    """Coefficients of a^T S a (S symmetric 4 x 4) on the degree-2 monomials."""
    return np.where(_QUADRIC_I == _QUADRIC_J, 1.0, 2.0) * S[_QUADRIC_I, _QUADRIC_J]


def intersect_three_quadrics(quadrics: list[NDArray[np.float64]]) -> list[NDArray[np.float64]]:
    """Real points a in P^3 (unit norm) with a^T S_k a = 0 for three symmetric 4 x 4 S_k.

    Raises Degenerate when the intersection is not 8 isolated points (the Macaulay
    matrix's null space in degree 4 is not 8-dimensional).
    """
    macaulay = np.zeros((30, 35))
    for k, S in enumerate(quadrics):
        coefficients = _quadric_coefficients(0.5 * (S + S.T))
        rows = 10 * k + np.arange(10)
        macaulay[rows[:, None], _MACAULAY_COLUMNS] = coefficients[None, :]
    # null space by a rank-revealing QR of the transpose (a fifth of an SVD's time at this size):
    # rank 27, from three Koszul syzygies S_i S_j = S_j S_i among the 30 rows
    factored, _, tau, _, _ = dgeqp3(macaulay.T)
    diagonal = np.abs(np.diag(factored))
    if diagonal[26] < RANK_TOLERANCE * diagonal[0]:
        raise Degenerate('the three quadrics do not meet in isolated points (Macaulay rank below 27)')
    padded = np.zeros((35, 35))
    padded[:, :30] = factored
    orthogonal, _, _ = dorgqr(padded, tau)
    null = orthogonal[:, 27:]  # 35 x 8, orthogonal to every row of the Macaulay matrix
    shifted = null[_SHIFTS]  # 20 x 4 x 8: (degree-3 monomial) x (variable j) rows
    divisor = np.einsum('j,mjk->mk', _DIVISOR_FORM, shifted)
    # the 8 best-conditioned degree-3 rows, by QR with column pivoting
    triangular, pivots, _, _, _ = dgeqp3(divisor.T)
    if abs(triangular[MAX_SOLUTIONS - 1, MAX_SOLUTIONS - 1]) < RANK_TOLERANCE * abs(triangular[0, 0]):
        raise Degenerate('the quadrics have a root on the dehomogenising plane or a multiple root')
    rows = pivots[:MAX_SOLUTIONS] - 1  # LAPACK's pivots count from 1
    base = divisor[rows]
    multiplier = np.linalg.solve(base, np.einsum('j,mjk->mk', _SHIFT_FORM, shifted[rows]))
    values, vectors = np.linalg.eig(multiplier)
    roots = []
    for index in range(MAX_SOLUTIONS):
        if abs(values[index].imag) > 1e-8 * max(1.0, abs(values[index])):
            continue
        v = vectors[:, index].real
        image = base @ v
        # a_j / h(a) at this root, read from each variable's shift
        coordinates = np.array([image @ (shifted[rows, j] @ v) for j in range(4)]) / (image @ image)
        norm = np.linalg.norm(coordinates)
        if norm > 0 and np.all(np.isfinite(coordinates)):
            roots.append(coordinates / norm)
    return roots


def solve_p4pf(world: NDArray[np.float64], pixels: NDArray[np.float64],
               principal_point: tuple[float, float]) -> list[CameraSolution]:
    """Every (R, t, f) with fx = fy = f and the given principal point that fits 4 landmarks off a plane.

    Returns physically valid solutions (f > 0, every landmark in front), best first by
    the residual of the constraint not used to solve (m2.m3 = 0, see the module's doc).
    Raises InvalidInput for wrong shapes and Degenerate for coplanar landmarks, a
    landmark imaged at the principal point, or a rank-deficient radial system.
    """
    world = np.asarray(world, float)
    pixels = np.asarray(pixels, float)
    if world.shape != (4, 3) or pixels.shape != (4, 2):
        raise InvalidInput('the P4Pf solver takes exactly 4 landmarks')
    if not (np.all(np.isfinite(world)) and np.all(np.isfinite(pixels)) and np.all(np.isfinite(principal_point))):
        raise InvalidInput('the P4Pf solver takes finite landmarks, pixels and principal point')
    # normalise: world centred and scaled to unit RMS, image centred on the principal point, unit RMS radius
    centroid = world.mean(axis=0)
    world_scale = float(np.sqrt(np.mean(np.sum((world - centroid) ** 2, axis=1))))
    image = pixels - np.asarray(principal_point, float)
    image_scale = float(np.sqrt(np.mean(np.sum(image**2, axis=1))))
    if world_scale == 0.0 or image_scale == 0.0:
        raise Degenerate('P4Pf needs distinct landmarks away from the principal point')
    homogeneous = np.hstack([(world - centroid) / world_scale, np.ones((4, 1))])
    x, y = (image / image_scale).T
    radius2 = x * x + y * y
    if np.min(radius2) < 1e-12:
        raise Degenerate('a landmark is imaged at the principal point: its image direction is undefined')

    radial = np.hstack([-y[:, None] * homogeneous, x[:, None] * homogeneous])  # on [p1, p2]
    _, singular, vt = np.linalg.svd(radial, full_matrices=True)
    if singular[-1] < RANK_TOLERANCE * singular[0]:
        raise Degenerate('the radial constraints of the 4 landmarks are dependent (collinear image directions)')
    null = vt[4:].T  # 8 x 4
    N1, N2 = null[:4], null[4:]  # noqa: N806
    # the tetrahedron's volume against its edges' (Hadamard's ratio): zero for coplanar landmarks
    edges = homogeneous[1:, :3] - homogeneous[0, :3]
    if abs(np.linalg.det(edges)) <= 1e-9 * np.prod(np.linalg.norm(edges, axis=1)):  # <=: a repeated landmark gives 0 <= 0
        raise Degenerate('the 4 landmarks are (nearly) coplanar: use the homography solver')
    # depth-like p3.X_i = (x p1.X_i + y p2.X_i) / r_i^2 (exact when the radial constraint holds)
    N3 = np.linalg.solve(homogeneous,  # noqa: N806
                         ((x[:, None] * (homogeneous @ N1)) + (y[:, None] * (homogeneous @ N2))) / radius2[:, None])

    A1, A2, A3 = N1[:3], N2[:3], N3[:3]  # noqa: N806  m_i = A_i a
    quadrics = [A1.T @ A2, A1.T @ A1 - A2.T @ A2, A1.T @ A3]
    solutions = []
    for a in intersect_three_quadrics(quadrics):
        solution = _camera(a, N1, N2, N3, world_scale, image_scale, centroid, principal_point)
        if solution is None or not np.all(world @ solution.R[2] + solution.t[2] > 0):
            continue
        m2, m3 = A2 @ a, A3 @ a
        unused = abs(m2 @ m3) / max(np.linalg.norm(m2) * np.linalg.norm(m3), 1e-300)
        solutions.append((unused, solution))
    solutions.sort(key=lambda item: item[0])
    return [solution for _, solution in solutions]


def _camera(a, N1, N2, N3, world_scale, image_scale, centroid, principal_point) -> CameraSolution | None:  # noqa: N803
    """The camera of root a, its sign chosen for f > 0, mapped back to the caller's units."""
    p1, p2, p3 = N1 @ a, N2 @ a, N3 @ a
    n1, n2 = float(np.sqrt(p1[:3] @ p1[:3])), float(np.sqrt(p2[:3] @ p2[:3]))
    if n1 == 0.0 or n2 == 0.0:
        return None
    scale = 0.5 * (n1 + n2)
    r1 = p1[:3] / n1
    r2 = p2[:3] - (p2[:3] @ r1) * r1  # Gram-Schmidt: exact data are orthogonal already
    r2 /= np.sqrt(r2 @ r2)
    r3 = np.array([r1[1] * r2[2] - r1[2] * r2[1], r1[2] * r2[0] - r1[0] * r2[2], r1[0] * r2[1] - r1[1] * r2[0]])
    w = float(p3[:3] @ r3) / scale  # p3 = scale w [r3, t3]; r3 is unchanged when a changes sign
    if w == 0.0:
        return None
    if w < 0:  # the other sign of a (the same point of P^3): p1, p2, p3, r1, r2 and w flip
        p1, p2, p3, r1, r2, w = -p1, -p2, -p3, -r1, -r2, -w
    R = np.array([r1, r2, r3])  # noqa: N806
    t_normalised = np.array([p1[3] / scale, p2[3] / scale, p3[3] / (scale * w)])
    t = world_scale * t_normalised - R @ centroid
    focal = image_scale / w
    u0, v0 = (float(c) for c in principal_point)
    return CameraSolution(R, t, Intrinsics(focal, focal, u0, v0))
