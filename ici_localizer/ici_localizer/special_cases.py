"""Closed-form poses for the paper's constrained motions (Sec. 4.2 and 4.3).

Both need landmarks at special places in the world frame; where they are not
there, :func:`closed_form_start` returns None and the general starts are used.

Special case 1 (Sec. 4.2): x_c = Rz(theta) X + t. With three or more
landmarks on the plane Z = 0 (a ceiling) the rotation follows from Eq. 23; each
triplet (i, j, k) on the plane gives, from J and K, the two linear equations

    c (J X_ik - X_ij) - s (J Y_ik - Y_ij) = 0,   s (K X_ik - X_ij) + c (K Y_ik - Y_ij) = 0

in (c, s) = (cos theta, sin theta), solved together in least squares. Each
landmark l off the plane then gives two equations linear in (tx, ty, tz) -
Eqs. 24-26 multiplied out - so two or more off-plane landmarks fix t.

Special case 2 (Sec. 4.3): x_c = Ry(theta) X + t, with two landmarks on the Y
axis (i, j), two on the plane Z = 0 (k, l), one on the plane X = 0 (m) and one
anywhere else (n): Eq. 30 makes T_s = tz / sin(theta) affine in ty for k and for
l, so ty is where the two lines cross; Eq. 31 gives T_c = tz / cos(theta) from m,
tan(theta) = T_c / T_s, tz = T_s sin(theta); tx is then linear (Eq. 32, here in
least squares over every remaining landmark).
"""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Intrinsics
from ici_geometry.errors import Degenerate, NoSolution
from ici_localizer.minimal import CameraSolution

ON_PLANE = 1e-9  # relative to the landmark spread


def _tolerance(world: NDArray[np.float64]) -> float:
    return ON_PLANE * max(float(np.ptp(world, axis=0).max()), 1.0)


def _ratio(values: NDArray[np.float64], i: int, j: int, k: int) -> float:
    return float((values[i] - values[j]) / (values[i] - values[k]))


def _solution(R: NDArray[np.float64], t: NDArray[np.float64], world, pixels) -> CameraSolution | None:  # noqa: N803
    """Attach linear intrinsics (Sec. 4.1) and check that every landmark is in front."""
    xc = world @ R.T + t
    if np.any(xc[:, 2] <= 0):
        return None
    a, b = xc[:, 0] / xc[:, 2], xc[:, 1] / xc[:, 2]
    (fx, u0), *_ = np.linalg.lstsq(np.column_stack([a, np.ones_like(a)]), pixels[:, 0], rcond=None)
    (fy, v0), *_ = np.linalg.lstsq(np.column_stack([b, np.ones_like(b)]), pixels[:, 1], rcond=None)
    if fx <= 0 or fy <= 0:
        return None
    return CameraSolution(R, t, Intrinsics(float(fx), float(fy), float(u0), float(v0)))


def rotation_z_pose(world: NDArray[np.float64], pixels: NDArray[np.float64]) -> CameraSolution:
    """Special case 1 (Eqs. 22-26): needs >= 3 landmarks on Z = 0 and >= 2 off it."""
    tol = _tolerance(world)
    plane = np.flatnonzero(np.abs(world[:, 2]) <= tol)
    off = np.flatnonzero(np.abs(world[:, 2]) > tol)
    if len(plane) < 3 or len(off) < 2:
        raise Degenerate(
            f'rotation_z closed form needs >= 3 landmarks on the plane Z = 0 and >= 2 off it '
            f'(Sec. 4.2); got {len(plane)} on and {len(off)} off',
        )
    u, v = pixels[:, 0], pixels[:, 1]
    X, Y = world[:, 0], world[:, 1]
    rows = []
    for i, j, k in combinations(plane.tolist(), 3):
        J, K = _ratio(u, i, j, k), _ratio(v, i, j, k)
        rows.append([J * (X[i] - X[k]) - (X[i] - X[j]), -(J * (Y[i] - Y[k]) - (Y[i] - Y[j]))])
        rows.append([K * (Y[i] - Y[k]) - (Y[i] - Y[j]), K * (X[i] - X[k]) - (X[i] - X[j])])
    _, _, vt = np.linalg.svd(np.array(rows))
    c, s = vt[-1] / np.linalg.norm(vt[-1])
    i, j = max(combinations(plane.tolist(), 2), key=lambda p: float(np.linalg.norm(world[p[0]] - world[p[1]])))
    best = None
    for sign in (1.0, -1.0):  # theta and theta + pi fit the ratios alike; cheirality decides
        cs, sn = sign * c, sign * s
        a_p = X * cs - Y * sn  # Eq. 24's a_p, b_p: rotated plane coordinates
        b_p = X * sn + Y * cs
        system, rhs = [], []
        for l in off.tolist():
            Z = world[l, 2]
            J, K = _ratio(u, i, j, l), _ratio(v, i, j, l)
            # J [(a_i + tx)(Z + tz) - (a_l + tx) tz] = (a_i - a_j)(Z + tz), linear in (tx, tz); same in v
            system.append([J * Z, 0.0, J * (a_p[i] - a_p[l]) - (a_p[i] - a_p[j])])
            rhs.append((a_p[i] - a_p[j]) * Z - J * a_p[i] * Z)
            system.append([0.0, K * Z, K * (b_p[i] - b_p[l]) - (b_p[i] - b_p[j])])
            rhs.append((b_p[i] - b_p[j]) * Z - K * b_p[i] * Z)
        t, *_ = np.linalg.lstsq(np.array(system), np.array(rhs), rcond=None)
        R = np.array([[cs, -sn, 0.0], [sn, cs, 0.0], [0.0, 0.0, 1.0]])
        candidate = _solution(R, t, world, pixels)
        if candidate is not None:
            best = candidate
            break
    if best is None:
        raise NoSolution('rotation_z closed form: no solution puts the landmarks in front of the camera')
    return best


def rotation_y_pose(world: NDArray[np.float64], pixels: NDArray[np.float64]) -> CameraSolution:
    """Special case 2 (Eqs. 27-32): two landmarks on the Y axis, two on Z = 0, one on X = 0, one general."""
    tol = _tolerance(world)
    X, Y, Z = world.T
    on_x0, on_z0 = np.abs(X) <= tol, np.abs(Z) <= tol
    axis = np.flatnonzero(on_x0 & on_z0)
    xy_plane = np.flatnonzero(on_z0 & ~on_x0)
    yz_plane = np.flatnonzero(on_x0 & ~on_z0)
    general = np.flatnonzero(~on_x0 & ~on_z0)
    if len(axis) < 2 or len(xy_plane) < 2 or len(yz_plane) < 1 or len(general) < 1:
        raise Degenerate(
            'rotation_y closed form needs 2 landmarks on the Y axis, 2 on the plane Z = 0, 1 on the plane '
            f'X = 0 and 1 elsewhere (Sec. 4.3); got {len(axis)}, {len(xy_plane)}, {len(yz_plane)}, {len(general)}',
        )
    v, u = pixels[:, 1], pixels[:, 0]
    i, j = int(axis[0]), int(axis[np.argmax(np.abs(Y[axis] - Y[axis[0]]))])
    k, l = int(xy_plane[0]), int(xy_plane[1])

    def affine_in_ty(p: int, coordinate: float) -> tuple[float, float]:
        """Eq. 30/31: T = coordinate ((1 - K) Y_i - Y_j - K ty) / (Y_i - Y_j + K (Y_p - Y_i)) = alpha + beta ty."""
        K = _ratio(v, i, j, p)
        denominator = Y[i] - Y[j] + K * (Y[p] - Y[i])
        return coordinate * ((1 - K) * Y[i] - Y[j]) / denominator, -coordinate * K / denominator

    alpha_k, beta_k = affine_in_ty(k, X[k])
    alpha_l, beta_l = affine_in_ty(l, X[l])
    if abs(beta_k - beta_l) < 1e-12 * max(abs(beta_k), abs(beta_l), 1e-300):
        raise Degenerate('rotation_y closed form: the two landmarks on Z = 0 do not fix ty (Eq. 30)')
    ty = (alpha_l - alpha_k) / (beta_k - beta_l)
    t_s = alpha_k + beta_k * ty  # tz / sin(theta)
    m = int(yz_plane[0])
    alpha_m, beta_m = affine_in_ty(m, -Z[m])
    t_c = alpha_m + beta_m * ty  # tz / cos(theta), Eq. 31
    theta = math.atan2(t_c, t_s)  # tan(theta) = T_c / T_s, with tz > 0 choosing the branch
    tz = t_s * math.sin(theta) if abs(math.sin(theta)) > abs(math.cos(theta)) else t_c * math.cos(theta)
    if tz < 0:
        theta += math.pi
        tz = -tz
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    depth = -X * s + Z * c + tz
    g = X * c + Z * s  # x_c = g + tx
    # Eq. 32 in least squares: J_klp (a_k - a_p) = a_k - a_l with a = (g + tx) / depth, linear in tx
    rows, rhs = [], []
    for p in np.flatnonzero(~np.isin(np.arange(len(world)), [k, l])).tolist():
        J = _ratio(u, k, l, p)
        coefficient = (J - 1.0) / depth[k] - J / depth[p] + 1.0 / depth[l]
        rows.append(coefficient)
        rhs.append(-((J - 1.0) * g[k] / depth[k] - J * g[p] / depth[p] + g[l] / depth[l]))
    rows_array = np.array(rows)
    tx = float(rows_array @ np.array(rhs) / (rows_array @ rows_array))
    solution = _solution(R, np.array([tx, ty, tz]), world, pixels)
    if solution is None:
        raise NoSolution('rotation_y closed form: no solution puts the landmarks in front of the camera')
    return solution


def closed_form_start(model, world: NDArray[np.float64], pixels: NDArray[np.float64]) -> CameraSolution | None:
    """The paper's closed form for ``model`` if the landmarks allow it, else None."""
    solver = {'rotation_z': rotation_z_pose, 'rotation_y': rotation_y_pose, 'planar': rotation_y_pose}.get(model.name)
    if solver is None:
        return None
    try:
        return solver(world, pixels)
    except (Degenerate, NoSolution):  # the landmarks do not suit the closed form: search instead
        return None
