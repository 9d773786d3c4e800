"""Which intrinsics are unknown, and fitting them linearly once the pose is known.

Given the normalised image coordinates a = x/z, b = y/z of the landmarks,
u = fx a + u0 and v = fy b + v0 are linear in the intrinsics (Sec. 4.1: "then
fx, u0 and fy, v0 by linear least squares"). Every option is written as
(fx, fy, u0, v0) = E k + offset for its unknown vector k; for 'none' (a
calibrated camera) k is empty and the offset holds the known intrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Intrinsics
from ici_geometry.errors import InvalidInput

OPTIONS = ('fx fy u0 v0', 'f u0 v0', 'f', 'none')


@dataclass(frozen=True)
class IntrinsicsModel:
    """(fx, fy, u0, v0) = expand @ k + offset."""

    name: str
    expand: NDArray[np.float64]  # (4, len(k))
    offset: NDArray[np.float64]  # (4,)

    @property
    def count(self) -> int:
        return self.expand.shape[1]

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """The names of k's entries, in order: each option's unknowns ('f' is fx and fy's common scale)."""
        return tuple(name for name in self.name.split() if name != 'none')

    @property
    def principal_point(self) -> tuple[float, float]:
        """(u0, v0) where the option holds them fixed ('f', 'none')."""
        return float(self.offset[2]), float(self.offset[3])

    def intrinsics(self, k: NDArray[np.float64]) -> Intrinsics:
        fx, fy, u0, v0 = self.expand @ k + self.offset
        return Intrinsics(float(fx), float(fy), float(u0), float(v0))

    def fit(self, a: NDArray[np.float64], b: NDArray[np.float64], pixels: NDArray[np.float64]) -> NDArray[np.float64]:
        """Least-squares k from u = fx a + u0, v = fy b + v0."""
        n = len(a)
        if self.count == 0:
            return np.zeros(0)
        design = np.zeros((2 * n, 4))
        design[:n, 0], design[:n, 2] = a, 1.0
        design[n:, 1], design[n:, 3] = b, 1.0
        target = np.concatenate([pixels[:, 0], pixels[:, 1]]) - design @ self.offset
        k, *_ = np.linalg.lstsq(design @ self.expand, target, rcond=None)
        return k

    def initial(self, intrinsics: Intrinsics) -> NDArray[np.float64]:
        """k closest to given intrinsics (e.g. from a DLT or the 5-point solver)."""
        if self.count == 0:
            return np.zeros(0)
        full = np.array([intrinsics.fx, intrinsics.fy, intrinsics.u0, intrinsics.v0]) - self.offset
        k, *_ = np.linalg.lstsq(self.expand, full, rcond=None)
        return k


def intrinsics_model(name: str, principal_point: tuple[float, float] | None,
                     known: Intrinsics | None = None) -> IntrinsicsModel:
    """The model of option ``name``: 'f' needs ``principal_point``, 'none' the ``known`` intrinsics."""
    if name not in OPTIONS:
        raise InvalidInput(f'unknown_intrinsics must be one of {OPTIONS}, got {name!r}')
    if known is not None and name != 'none':
        raise InvalidInput(f"known intrinsics are given but unknown_intrinsics={name!r} estimates them; use 'none'")
    if name == 'none':
        if known is None:
            raise InvalidInput("unknown_intrinsics='none' needs the camera's intrinsics (fx, fy, u0, v0)")
        values = np.array([known.fx, known.fy, known.u0, known.v0], dtype=float)
        if not (np.all(np.isfinite(values)) and values[0] > 0 and values[1] > 0):
            raise InvalidInput(f'known intrinsics must be finite with positive focal lengths, got {values.tolist()}')
        if principal_point is not None:
            raise InvalidInput("principal_point is given with unknown_intrinsics='none': it is part of the known intrinsics")
        return IntrinsicsModel(name, np.zeros((4, 0)), values)
    if name == 'f':
        if principal_point is None:
            raise InvalidInput("unknown_intrinsics='f' needs principal_point=(u0, v0)")
        u0, v0 = (float(c) for c in principal_point)
        if not (np.isfinite(u0) and np.isfinite(v0)):
            raise InvalidInput('principal_point must be finite')
        return IntrinsicsModel(name, np.array([[1.0], [1.0], [0.0], [0.0]]), np.array([0.0, 0.0, u0, v0]))
    if principal_point is not None:
        raise InvalidInput(f"principal_point is given but unknown_intrinsics={name!r} estimates it; use 'f'")
    if name == 'f u0 v0':
        return IntrinsicsModel(name, np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]), np.zeros(4))
    return IntrinsicsModel(name, np.eye(4), np.zeros(4))
