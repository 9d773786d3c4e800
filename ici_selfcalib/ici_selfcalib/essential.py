"""Motion from the essential matrix E = A^T F A (Lourakis & Deriche Eq. 8), with cheirality.

E = [t]x R has four decompositions (R, +-t) x (R', +-t); the right one puts the
triangulated points in front of both cameras. The translation's length is not
observable from two views: ``t`` is a unit vector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class RelativeMotion:
    R: NDArray[np.float64]  # x2 = R x1 + t (camera frames)
    t: NDArray[np.float64]  # unit vector
    in_front: int  # correspondences in front of both cameras for this decomposition

    @property
    def rotation_angle(self) -> float:
        return float(np.arccos(np.clip((np.trace(self.R) - 1) / 2, -1.0, 1.0)))

    @property
    def rotation_axis(self) -> NDArray[np.float64]:
        w = np.array([self.R[2, 1] - self.R[1, 2], self.R[0, 2] - self.R[2, 0], self.R[1, 0] - self.R[0, 1]])
        norm = np.linalg.norm(w)
        return w / norm if norm > 1e-12 else np.array([0.0, 0.0, 1.0])


def essential_from_fundamental(F: ArrayLike, A: ArrayLike) -> NDArray[np.float64]:  # noqa: N803
    """E = A^T F A projected onto the essential manifold (two equal singular values, one zero)."""
    E = np.asarray(A, float).T @ np.asarray(F, float) @ np.asarray(A, float)
    U, d, Vt = np.linalg.svd(E)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def triangulate_views(
    projections: NDArray[np.float64], points: NDArray[np.float64], seen: NDArray[np.bool_] | None = None,
) -> NDArray[np.float64]:
    """Linear (DLT) triangulation of n points from V views at once; returns (n, 3).

    ``projections`` (V, 3, 4), ``points`` (n, V, 2) in the projections' image
    coordinates, ``seen`` (n, V) which views observe each point: an unseen view
    contributes zero rows, which leave the null vector unchanged (whatever its pixel holds: NaN
    for a pixel a lens could not undistort). A point with a non-finite row left is NaN.
    """
    P = np.asarray(projections, float)
    x = np.asarray(points, float)
    with np.errstate(invalid='ignore'):
        rows = np.concatenate([x[:, :, :1] * P[None, :, 2] - P[None, :, 0],
                               x[:, :, 1:2] * P[None, :, 2] - P[None, :, 1]], axis=1)  # (n, 2V, 4)
    if seen is not None:
        rows = np.where(np.concatenate([seen, seen], axis=1)[:, :, None], rows, 0.0)
    X = np.full((len(rows), 4), np.nan)
    finite = np.isfinite(rows).all(axis=(1, 2))
    if finite.any():
        X[finite] = np.linalg.svd(rows[finite])[2][:, -1, :]
    with np.errstate(divide='ignore', invalid='ignore'):
        return X[:, :3] / X[:, 3:4]


def triangulate(P1: NDArray[np.float64], P2: NDArray[np.float64], x1: NDArray[np.float64], x2: NDArray[np.float64]):  # noqa: N803
    """Two-view DLT triangulation; returns (n, 3)."""
    return triangulate_views(np.array([P1, P2]), np.stack([x1, x2], axis=1))


def motion_from_fundamental(F: ArrayLike, A: ArrayLike, pts1: ArrayLike, pts2: ArrayLike) -> RelativeMotion:  # noqa: N803
    """R and the direction of t between two views of a camera with intrinsics A."""
    A = np.asarray(A, float)
    E = essential_from_fundamental(F, A)
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    A_inv = np.linalg.inv(A)
    x1 = (np.column_stack([np.asarray(pts1, float), np.ones(len(pts1))]) @ A_inv.T)[:, :2]
    x2 = (np.column_stack([np.asarray(pts2, float), np.ones(len(pts2))]) @ A_inv.T)[:, :2]
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    best = None
    for R in (U @ W @ Vt, U @ W.T @ Vt):
        for t in (U[:, 2], -U[:, 2]):
            X = triangulate(P1, np.hstack([R, t[:, None]]), x1, x2)
            in_front = int(np.sum((X[:, 2] > 0) & ((X @ R.T + t)[:, 2] > 0)))
            if best is None or in_front > best.in_front:
                best = RelativeMotion(R, t / np.linalg.norm(t), in_front)
    return best
