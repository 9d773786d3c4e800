"""Motion models: how a parameter vector theta places the camera, with analytic Jacobians.

Each model maps its parameters to camera-frame points x_c = R X + t and gives
dx_c/dtheta, which is all the invariant and reprojection fits need.

* ``general`` (Sec. 4.1): 6 DOF. The state is the camera in the world, R_wc and
  its centre C; an update (dC, dw) moves C by dC and rotates R_wc by exp([dw]x)
  on the left, i.e. about the world axes, so the parameter covariance is
  already the REP 103 (x, y, z, rotation about X, Y, Z) pose covariance.
* ``rotation_z`` (Sec. 4.2, special case 1): x_c = Rz(theta) X + t, 4 DOF
  (a camera looking up at a ceiling, turning about the vertical).
* ``rotation_y`` (Sec. 4.3, special case 2): x_c = Ry(theta) X + t, 4 DOF
  (a horizontal camera turning about the vertical world Y axis).
* ``planar``: x_c = Ry(theta) (X - C) with C = (Cx, h, Cz) at a known height h,
  3 DOF: rotation about one axis, translation in a plane (Sec. 4.1, last paragraph).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry import rotation_from_rotvec, rotvec_from_rotation
from ici_geometry.errors import InvalidInput
from ici_geometry.rotations import cross

MIN_DEPTH = 1e-9
MOTION_DOF = {'general': 6, 'rotation_z': 4, 'rotation_y': 4, 'planar': 3}


@dataclass(frozen=True)
class CameraState:
    """A camera pose in a model's own parameters, convertible to (R, t) world to camera."""

    R: NDArray[np.float64]
    t: NDArray[np.float64]
    params: NDArray[np.float64]  # theta (for 'general': the centre C; rotation kept in R)


def _rot_z(angle: float) -> NDArray[np.float64]:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(angle: float) -> NDArray[np.float64]:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _d_rot_z(angle: float) -> NDArray[np.float64]:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])


def _d_rot_y(angle: float) -> NDArray[np.float64]:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[-s, 0.0, c], [0.0, 0.0, 0.0], [-c, 0.0, -s]])


class MotionModel:
    """Parameters -> camera; subclasses implement one constrained family each."""

    name: str
    dof: int

    def state_from_pose(self, R: NDArray[np.float64], t: NDArray[np.float64]) -> CameraState:  # noqa: N803
        """The nearest state of this model to an unconstrained pose (for initialisation)."""
        raise NotImplementedError

    def camera_points(self, state: CameraState, X: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:  # noqa: N803
        """x_c (n, 3) and dx_c/dtheta (3, n, p): one (n, p) block per camera axis."""
        raise NotImplementedError

    def retract(self, state: CameraState, delta: NDArray[np.float64]) -> CameraState:
        raise NotImplementedError

    def state_at_heading(self, angle: float, target: NDArray[np.float64], distance: float) -> CameraState:
        """The model's camera at rotation ``angle``, ``distance`` behind ``target`` along its optical axis."""
        raise NotImplementedError(f'{self.name} has no single heading angle')

    def normalized_coordinates(self, state: CameraState, X: NDArray[np.float64]):  # noqa: N803
        """c = [a; b] (2n) with a = x/z, b = y/z, and dc/dtheta (2n, p); None if a point is not in front."""
        xc, jac = self.camera_points(state, X)
        z = xc[:, 2]
        if z.min() <= MIN_DEPTH:
            return None
        a, b = xc[:, 0] / z, xc[:, 1] / z
        da = (jac[0] - a[:, None] * jac[2]) / z[:, None]
        db = (jac[1] - b[:, None] * jac[2]) / z[:, None]
        return np.concatenate([a, b]), np.vstack([da, db])

    def world_pose_jacobian(self, state: CameraState) -> NDArray[np.float64]:
        """d(C, w)/dtheta (6, p), w the rotation of R_wc about the world axes (for covariances)."""
        eps = 1e-7
        base_center, base_rotation = -state.R.T @ state.t, state.R.T
        columns = []
        for k in range(self.dof):
            step = np.zeros(self.dof)
            step[k] = eps
            moved = self.retract(state, step)
            d_center = (-moved.R.T @ moved.t - base_center) / eps
            d_rotation = rotvec_from_rotation(moved.R.T @ base_rotation.T) / eps
            columns.append(np.concatenate([d_center, d_rotation]))
        return np.array(columns).T


class GeneralMotion(MotionModel):
    name, dof = 'general', 6

    def state_from_pose(self, R, t):  # noqa: N803
        return CameraState(np.asarray(R, float), np.asarray(t, float), -np.asarray(R).T @ t)

    def camera_points(self, state, X):  # noqa: N803
        d = X - state.params  # X - C
        xc = d @ state.R.T
        rows = state.R  # rows of R = R_wc^T
        jac = np.empty((3, len(X), 6))
        for axis in range(3):
            jac[axis, :, :3] = -rows[axis]
            jac[axis, :, 3:] = cross(rows[axis][None, :], d)  # d/dw of rho . (d x w)... = rho x d
        return xc, jac

    def normalized_coordinates(self, state, X):  # noqa: N803
        """Closed-form image Jacobians (one stacked product instead of the chain rule).

        With x_c = R (X - C) and the update R_wc <- exp([dw]x) R_wc, the
        classic results are, in camera axes, da/dC_c = (-1, 0, a)/z,
        db/dC_c = (0, -1, b)/z, da/dw_c = (ab, -(1 + a^2), b) and
        db/dw_c = (1 + b^2, -ab, -a); right-multiplying by R turns
        camera-axis derivatives into world-axis ones.
        """
        xc = (X - state.params) @ state.R.T
        z = xc[:, 2]
        if z.min() <= MIN_DEPTH:
            return None
        inv_z = 1.0 / z
        c = np.concatenate([xc[:, 0], xc[:, 1]]) * np.concatenate([inv_z, inv_z])
        n = len(z)
        a, b = c[:n], c[n:]
        ab, zeros = a * b, np.zeros(n)
        coefficients = np.array([
            [-inv_z, zeros, a * inv_z], [zeros, -inv_z, b * inv_z],  # d(a, b)/dC
            [ab, -1.0 - a * a, b], [1.0 + b * b, -ab, -a],  # d(a, b)/dw
        ])  # (4, 3, n)
        world_axes = (coefficients.transpose(0, 2, 1) @ state.R).reshape(2, 2 * n, 3)
        return c, np.concatenate([world_axes[0], world_axes[1]], axis=1)

    def retract(self, state, delta):
        R_wc = rotation_from_rotvec(delta[3:]) @ state.R.T
        center = state.params + delta[:3]
        R = R_wc.T
        return CameraState(R, -R @ center, center)

    def world_pose_jacobian(self, state):
        return np.eye(6)


class AxisRotationMotion(MotionModel):
    """x_c = R_axis(theta) X + t with t free: the paper's special cases 1 (Z) and 2 (Y)."""

    dof = 4

    def __init__(self, axis: str) -> None:
        self.name = f'rotation_{axis}'
        self.axis = axis
        self._rot, self._d_rot = (_rot_z, _d_rot_z) if axis == 'z' else (_rot_y, _d_rot_y)

    def _angle_of(self, R: NDArray[np.float64]) -> float:  # noqa: N803
        if self.axis == 'z':
            return float(np.arctan2(R[1, 0] - R[0, 1], R[0, 0] + R[1, 1]))
        return float(np.arctan2(R[0, 2] - R[2, 0], R[0, 0] + R[2, 2]))

    def state_from_pose(self, R, t):  # noqa: N803
        angle = self._angle_of(np.asarray(R))
        return self._state(np.array([angle, *np.asarray(t, float)]))

    def _state(self, params):
        return CameraState(self._rot(params[0]), params[1:].copy(), params)

    def camera_points(self, state, X):  # noqa: N803
        xc = X @ state.R.T + state.t
        d_rotated = X @ self._d_rot(state.params[0]).T
        jac = np.zeros((3, len(X), 4))
        for axis in range(3):
            jac[axis, :, 0] = d_rotated[:, axis]
            jac[axis, :, 1 + axis] = 1.0
        return xc, jac

    def retract(self, state, delta):
        return self._state(state.params + delta)

    def state_at_heading(self, angle, target, distance):
        R = self._rot(angle)
        center = target - distance * R[2]  # R[2] is the optical axis in world coordinates
        return self._state(np.array([angle, *(-R @ center)]))


class PlanarMotion(MotionModel):
    """x_c = Ry(theta) (X - C), C = (Cx, height, Cz): rotation about Y, translation in a plane."""

    name, dof = 'planar', 3

    def __init__(self, height: float = 0.0) -> None:
        self.height = float(height)

    def _state(self, params):
        R = _rot_y(params[0])
        center = np.array([params[1], self.height, params[2]])
        return CameraState(R, -R @ center, params)

    def state_from_pose(self, R, t):  # noqa: N803
        center = -np.asarray(R).T @ np.asarray(t)
        angle = float(np.arctan2(R[0, 2] - R[2, 0], R[0, 0] + R[2, 2]))
        return self._state(np.array([angle, center[0], center[2]]))

    def camera_points(self, state, X):  # noqa: N803
        theta = state.params[0]
        d = X - np.array([state.params[1], self.height, state.params[2]])
        xc = d @ state.R.T
        d_rotated = d @ _d_rot_y(theta).T
        jac = np.zeros((3, len(X), 3))
        for axis in range(3):
            jac[axis, :, 0] = d_rotated[:, axis]
            jac[axis, :, 1] = -state.R[axis, 0]
            jac[axis, :, 2] = -state.R[axis, 2]
        return xc, jac

    def retract(self, state, delta):
        return self._state(state.params + delta)

    def state_at_heading(self, angle, target, distance):
        axis = _rot_y(angle)[2]
        center = target - distance * axis
        return self._state(np.array([angle, center[0], center[2]]))


def motion_model(motion: str, planar_height: float = 0.0) -> MotionModel:
    if motion == 'general':
        return GeneralMotion()
    if motion in {'rotation_z', 'rotation_y'}:
        return AxisRotationMotion(motion[-1])
    if motion == 'planar':
        return PlanarMotion(planar_height)
    raise InvalidInput(f'motion must be one of {sorted(MOTION_DOF)}, got {motion!r}')
