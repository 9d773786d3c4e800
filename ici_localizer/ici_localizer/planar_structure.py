"""Rotation about Z and the structure of ceiling points, intrinsics unknown and varying (Werman et al., Sec. 6.1).

A camera looks up at points of the world XY plane (a ceiling, Z = 0) and turns about the
vertical by theta (Sec. 4.2, Eq. 21): a point's pixels are u = fx (a + t_x) / t_z + u0,
v = fy (b + t_y) / t_z + v0 with (a, b) = Rz(theta) (X, Y). Each view's image is therefore
an axis-wise affine image of the rotated ceiling, and the invariants (Eq. 22) say that the
pixel differences du_p = u_p - u_0 are proportional to a_p - a_0, dv_p to b_p - b_0. For a
base point q:

    du_q (a_p - a_0) - du_p (a_q - a_0) = 0,    dv_q (b_p - b_0) - dv_p (b_q - b_0) = 0,

two homogeneous equations per point p (the division-free form of Eq. 33), linear in the
ceiling coordinates relative to point 0 and in (cos theta, sin theta). Stacking views gives
C(theta, theta') X = 0 (Eq. 37): with the reference view's angle given, the other angles
are where C loses rank - the paper's det(C^T C) = 0 - found here as the minima of C's
smallest singular value over the circle, then refined by alternating the two linear
problems (X from C's null vector; each angle from a 2 x 2 eigenproblem). X is determined up
to scale (one known length fixes it), with point 0 at the origin (Sec. 6.1).

The equations are homogeneous, so they do not tell X from -X, theta from theta + pi, nor the
ceiling from its mirror image (X, -Y) with every angle reflected; the signs of each view's
affine scales do (fx / t_z > 0 and fy / t_z > 0: the ceiling is in front of the camera).
Counting: 2N(n - 2) invariants against 2n - 3 structure unknowns and N - 1 angles; with
the views at one angle the two axes' scales are not separable, which is refused.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry.errors import Degenerate, InvalidInput, Refuted
from ici_geometry.least_squares import explained_by_noise, levenberg_marquardt

ANGLE_SAMPLES = 720  # over [-pi/2, pi/2): 0.25 deg, then refined
REFINEMENT_ROUNDS = 20


@dataclass(frozen=True)
class PlanarMotionStructure:
    """Each view's rotation about Z and the ceiling points' (X, Y) (Z = 0), point ``origin`` at (0, 0).

    ``angles``: radians, the reference view's as given. ``points``: id -> (X, Y), in metres if
    ``scale_known`` (a known length was given), else scaled so that the first two points are 1 apart.
    ``residual``: RMS of the normalised invariant equations (0 for exact data).
    """

    angles: NDArray[np.float64]
    points: dict[Hashable, NDArray[np.float64]]
    origin: Hashable
    scale_known: bool
    residual: float


def equation_rows(du: NDArray[np.float64], dv: NDArray[np.float64], base_u: int, base_v: int, n: int):
    """The two blocks of rows of one view, as coefficients of (c, s) on Z = [X_1..X_n-1, Y_1..Y_n-1].

    a_p' = c X_p - s Y_p and b_p' = s X_p + c Y_p (relative to point 0), so each row is
    R_c * c + R_s * s with R_c, R_s (rows, 2(n - 1)).
    """
    m = n - 1
    rows_c, rows_s = [], []
    for base, d, is_u in ((base_u, du, True), (base_v, dv, False)):
        for p in range(1, n):
            if p == base:
                continue
            rc, rs = np.zeros(2 * m), np.zeros(2 * m)
            # d_base * coord_p - d_p * coord_base, coord = c X - s Y (u) or s X + c Y (v)
            for point, weight in ((p, d[base]), (base, -d[p])):
                x, y = point - 1, m + point - 1
                if is_u:
                    rc[x] += weight
                    rs[y] -= weight
                else:
                    rs[x] += weight
                    rc[y] += weight
            rows_c.append(rc)
            rows_s.append(rs)
    return np.array(rows_c), np.array(rows_s)


def planar_motion_and_structure(
    observations: Sequence[Mapping[Hashable, ArrayLike]],
    *,
    reference_angle: float = 0.0,
    known_length: tuple[Hashable, Hashable, float] | None = None,
    sigma_px: float = 1.0,
) -> PlanarMotionStructure:
    """Rotations about Z of every view and the ceiling's structure, from the points all views see.

    Args:
        observations: one dict per view, id -> (u, v); view 0 is the reference.
        reference_angle: the reference view's rotation (sets the world's axes).
        known_length: (id1, id2, metres) to fix the scale.
        sigma_px: the pixels' noise: each view's pixel differences must be explained, by the affine
            image of the rotated ceiling, to this level (chi-square, p < 1e-3), else Refuted.

    Raises:
        InvalidInput: fewer than 2 views or 4 common points, or a known length naming unknown ids;
        Degenerate: collinear points, or no view turned against the reference;
        Refuted: a view whose u and v scales have opposite signs (a mirror: not this model), or
            pixels that no rotation about Z of one ceiling explains to ``sigma_px``.
    """
    if len(observations) < 2:
        raise InvalidInput(f'planar motion and structure needs at least 2 views, got {len(observations)}')
    common = [pid for pid in observations[0] if all(pid in view for view in observations[1:])]
    n, views = len(common), len(observations)
    if n < 4:
        raise InvalidInput(f'{n} points are seen in every view; Sec. 6.1 needs at least 4')
    if 2 * views * (n - 2) < (2 * n - 3) + (views - 1):
        raise InvalidInput('the counting condition 2N(n - 2) >= (2n - 3) + (N - 1) is not met')
    pixels = np.array([[np.asarray(view[pid], dtype=float) for pid in common] for view in observations])  # (N, n, 2)
    if not np.all(np.isfinite(pixels)):
        raise InvalidInput('non-finite pixels')
    differences = pixels - pixels[:, :1]
    blocks = []
    for v in range(views):
        du, dv = differences[v, :, 0], differences[v, :, 1]
        scale = max(float(np.abs(differences[v]).max()), 1e-300)
        blocks.append(equation_rows(du / scale, dv / scale, int(np.argmax(np.abs(du))), int(np.argmax(np.abs(dv))), n))
    if min(np.linalg.svd(differences[0], compute_uv=False)) < 1e-9 * np.abs(differences[0]).max():
        raise Degenerate('the points are collinear in the reference view: the ceiling has no extent to recover')

    angles = np.full(views, float(reference_angle))
    for v in range(1, views):
        angles[v] = _pairwise_angle(blocks[0], blocks[v], reference_angle)
    structure = _structure(blocks, angles)
    for _ in range(REFINEMENT_ROUNDS):  # alternate: each angle given X, X given the angles (a start for the joint fit)
        for v in range(1, views):
            angles[v] = _best_angle(blocks[v], structure)
        structure = _structure(blocks, angles)
    angles, structure = _joint_fit(blocks, angles, structure)
    stacked = np.vstack([c * math.cos(a) + s * math.sin(a) for (c, s), a in zip(blocks, angles)])
    singular = np.linalg.svd(stacked, compute_uv=False)
    if singular[-2] < 1e-6 * singular[0]:
        raise Degenerate('no view turned against the reference (or the points are collinear): the ceiling\'s '
                         'X and Y scales are not separable')
    residual = float(np.linalg.norm(stacked @ structure) / math.sqrt(len(stacked)))
    m = n - 1
    xy = np.column_stack([structure[:m], structure[m:]])
    angles, xy = _resolve_signs(angles, xy, differences, reference_angle)
    _check_fit(angles, xy, differences, sigma_px)
    xy = np.vstack([np.zeros(2), xy])
    points = {pid: xy[i] for i, pid in enumerate(common)}
    if known_length is not None:
        first, second, metres = known_length
        if first not in points or second not in points:
            raise InvalidInput(f'known_length names {first!r} and {second!r}; both must be seen in every view')
        length = float(np.linalg.norm(points[first] - points[second]))
        if not (metres > 0 and length > 0):
            raise InvalidInput('known_length must be a positive distance between distinct points')
        factor = metres / length
    else:
        factor = 1.0 / float(np.linalg.norm(xy[1]))
    points = {pid: p * factor for pid, p in points.items()}
    wrapped = (angles + np.pi) % (2 * np.pi) - np.pi
    wrapped[0] = reference_angle
    return PlanarMotionStructure(wrapped, points, common[0], known_length is not None, residual)


def invariant_equations(blocks, reference_angle: float, free: NDArray[np.float64], z: NDArray[np.float64],
                        basis: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The stacked equations C(theta) X and their Jacobian on (the free angles, a step of X along ``basis``)."""
    all_angles = np.concatenate([[reference_angle], free])
    residuals, derivatives, stacked = [], [], []
    for (c, s), a in zip(blocks, all_angles):
        rows = c * math.cos(a) + s * math.sin(a)
        stacked.append(rows)
        residuals.append(rows @ z)
        derivatives.append((-c * math.sin(a) + s * math.cos(a)) @ z)
    r = np.concatenate(residuals)
    jac = np.zeros((len(r), len(free) + basis.shape[1]))
    offset = len(derivatives[0])
    for v, d in enumerate(derivatives[1:]):
        jac[offset:offset + len(d), v] = d
        offset += len(d)
    jac[:, len(free):] = np.vstack(stacked) @ basis
    return r, jac


def _joint_fit(blocks, angles, structure):
    """Gauss-Newton (the shared LM) on every equation over the free angles and X, |X| = 1 held by a tangent step."""
    basis = np.linalg.svd(structure[None, :])[2][1:].T  # the orthogonal complement of the start

    def retract(state, step):
        free, z = state
        z = z + basis @ step[len(free):]
        return free + step[:len(free)], z / np.linalg.norm(z)

    fit = levenberg_marquardt(lambda state: invariant_equations(blocks, angles[0], state[0], state[1], basis), retract,
                              (angles[1:].copy(), structure.copy()), max_iterations=100, relative_tolerance=1e-14)
    free, z = fit.state
    return np.concatenate([angles[:1], free]), z


def _structure(blocks, angles) -> NDArray[np.float64]:
    stacked = np.vstack([c * math.cos(a) + s * math.sin(a) for (c, s), a in zip(blocks, angles)])
    return np.linalg.svd(stacked)[2][-1]


def _pairwise_angle(reference, block, reference_angle: float) -> float:
    """The angle where [reference rows; this view's rows] loses rank: min of its smallest singular value."""
    fixed = reference[0] * math.cos(reference_angle) + reference[1] * math.sin(reference_angle)

    def smallest(angle: float) -> float:
        return float(np.linalg.svd(np.vstack([fixed, block[0] * math.cos(angle) + block[1] * math.sin(angle)]),
                                   compute_uv=False)[-1])

    grid = np.linspace(-np.pi / 2, np.pi / 2, ANGLE_SAMPLES, endpoint=False)
    values = np.array([smallest(a) for a in grid])
    best = float(grid[int(np.argmin(values))])
    step = np.pi / ANGLE_SAMPLES
    low, high = best - step, best + step
    golden = (math.sqrt(5) - 1) / 2
    for _ in range(60):  # golden-section search inside the best grid cell
        a, b = high - golden * (high - low), low + golden * (high - low)
        if smallest(a) < smallest(b):
            high = b
        else:
            low = a
    return 0.5 * (low + high)


def _best_angle(block, structure) -> float:
    """argmin over theta of |(R_c cos + R_s sin) X|^2: the smallest eigenvector of a 2 x 2 form."""
    columns = np.column_stack([block[0] @ structure, block[1] @ structure])
    _, vectors = np.linalg.eigh(columns.T @ columns)
    c, s = vectors[:, 0]
    return math.atan2(s, c)


def _check_fit(angles, xy, differences, sigma_px: float) -> None:
    """Refuted unless every view's pixel differences are the affine image of the rotated ceiling to ``sigma_px``.

    Per view, du = alpha a' and dv = beta b' are fitted by least squares. The differences to point 0
    share its noise, Cov = sigma^2 (I + 1 1^T), whose inverse is (I - 1 1^T / n) / sigma^2, so the
    whitened squared residuals over 2N(n - 1) differences, less 2N scales, 2n - 3 structure unknowns
    and N - 1 angles, are chi-square when the model holds.
    """
    views, n = differences.shape[:2]
    cost = 0.0
    for view, angle in enumerate(angles):
        c, s = math.cos(angle), math.sin(angle)
        for values, d in ((c * xy[:, 0] - s * xy[:, 1], differences[view, 1:, 0]), (s * xy[:, 0] + c * xy[:, 1], differences[view, 1:, 1])):
            r = d - float(d @ values / (values @ values)) * values
            cost += float(r @ r - r.sum() ** 2 / n)
    dof = 2 * views * (n - 1) - 2 * views - (2 * n - 3) - (views - 1)
    if not explained_by_noise(cost, dof, sigma_px):
        raise Refuted(f'no rotation about Z of one ceiling explains these pixels to sigma_px {sigma_px:g} '
                      f'({math.sqrt(cost / max(dof, 1)):.2f} px noise left, {dof} dof)')


def _resolve_signs(angles, xy, differences, reference_angle):
    """theta vs theta + pi and the sign of X, from the affine scales' signs (fx / t_z > 0)."""
    angles = angles.copy()

    def scales(angle: float, view: int) -> tuple[float, float]:
        c, s = math.cos(angle), math.sin(angle)
        a = c * xy[:, 0] - s * xy[:, 1]
        b = s * xy[:, 0] + c * xy[:, 1]
        du, dv = differences[view, 1:, 0], differences[view, 1:, 1]
        return float(du @ a / (a @ a)), float(dv @ b / (b @ b))

    alpha, beta = scales(reference_angle, 0)
    if alpha * beta < 0:  # the mirror image fits as well: X' = Rz(-2 theta_ref) diag(1, -1) X, theta' = 2 theta_ref - theta
        c, s = math.cos(2 * reference_angle), math.sin(2 * reference_angle)
        reflection = np.array([[c, s], [-s, c]]) @ np.diag([1.0, -1.0])
        xy = xy @ reflection.T
        angles = 2 * reference_angle - angles
        alpha, beta = scales(reference_angle, 0)
    if alpha < 0:  # the null vector's sign: X -> -X
        xy = -xy
    for view in range(1, len(angles)):
        alpha, beta = scales(angles[view], view)
        if alpha * beta < 0:
            raise Refuted(f'view {view}: its u and v scales have opposite signs: a mirrored image, not this camera model')
        if alpha < 0:
            angles[view] += np.pi
    return angles, xy
