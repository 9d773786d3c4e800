"""Central differences: the numeric side of every analytic-Jacobian test."""

from __future__ import annotations

import numpy as np


def numeric(f, dim: int, step: float) -> np.ndarray:
    """d f / d delta at delta = 0 by central differences, one column per coordinate (the last axis)."""
    columns = []
    for k in range(dim):
        e = np.zeros(dim)
        e[k] = step
        columns.append((np.asarray(f(e)) - np.asarray(f(-e))) / (2 * step))
    return np.stack(columns, axis=-1)
