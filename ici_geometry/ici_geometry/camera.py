"""The pinhole camera: intrinsics, projection and decomposition of P = K [R | t]."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; ``skew`` is K[0, 1] (zero for every ici camera model)."""

    fx: float
    fy: float
    u0: float
    v0: float
    skew: float = 0.0

    @property
    def K(self) -> NDArray[np.float64]:  # noqa: N802 - the standard symbol
        return np.array(
            [[self.fx, self.skew, self.u0], [0.0, self.fy, self.v0], [0.0, 0.0, 1.0]],
        )

    @classmethod
    def from_matrix(cls, K: ArrayLike) -> Intrinsics:  # noqa: N803
        """Read an upper-triangular K; it is normalised so that K[2, 2] = 1."""
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError(f'K must be a finite 3x3 matrix, got shape {K.shape}')
        if abs(K[2, 2]) < 1e-12 or np.any(np.abs(K[[1, 2, 2], [0, 0, 1]]) > 1e-9 * abs(K[2, 2])):
            raise ValueError('K must be upper triangular with K[2, 2] != 0')
        K = K / K[2, 2]
        return cls(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), float(K[0, 1]))

    def scaled(self, factor: float) -> Intrinsics:
        """Intrinsics of the same camera after resizing its images by ``factor``.

        With pixel centres at integer coordinates, a pixel centre u maps to
        ``(u + 0.5) * factor - 0.5``.
        """
        return Intrinsics(
            self.fx * factor,
            self.fy * factor,
            (self.u0 + 0.5) * factor - 0.5,
            (self.v0 + 0.5) * factor - 0.5,
            self.skew * factor,
        )


def projection_matrix(K: ArrayLike, R: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:  # noqa: N803
    """P = K [R | t]."""
    return np.asarray(K, float) @ np.hstack([np.asarray(R, float), np.reshape(t, (3, 1))])


def project(
    K: ArrayLike,  # noqa: N803
    R: ArrayLike,  # noqa: N803
    t: ArrayLike,
    points: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Project world points (n, 3); returns pixels (n, 2) and depths (n,) along the optical axis."""
    X = np.asarray(points, float).reshape(-1, 3)
    cam = X @ np.asarray(R, float).T + np.reshape(t, (1, 3))
    depth = cam[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        homogeneous = cam @ np.asarray(K, float).T
        pixels = homogeneous[:, :2] / homogeneous[:, 2:3]
    return pixels, depth


def decompose_projection(
    P: ArrayLike,  # noqa: N803
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Split a 3x4 projection matrix of arbitrary scale and sign into K, R, t.

    Returns K with K[2, 2] = 1 and a positive diagonal, R a rotation (det +1)
    and t such that P ~ K [R | t] with positive scale. RQ decomposition of the
    left 3x3 block; the sign of P is chosen so that det(R) = +1, which puts
    points in front of the camera at positive depth.
    """
    P = np.asarray(P, dtype=float)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise ValueError(f'P must be a finite 3x4 matrix, got shape {P.shape}')
    M = P[:, :3]
    det = np.linalg.det(M)
    if abs(det) < 1e-12 * np.linalg.norm(M) ** 3:
        raise ValueError('P has a singular left 3x3 block (camera at infinity)')
    if det < 0:
        P = -P
        M = -M
    K, R = scipy.linalg.rq(M)
    signs = np.diag(np.sign(np.diag(K)))  # make K's diagonal positive; signs @ signs = I
    K = K @ signs
    R = signs @ R
    scale = K[2, 2]
    t = np.linalg.solve(K, P[:, 3])
    return K / scale, R, t
