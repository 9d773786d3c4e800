"""Focal lengths from single fundamental matrices (Bougnoux 1998): a start where the Kruppa fit has none.

For two views of one camera with zero skew, unit aspect and a known principal point p (homogeneous,
the same in both images), the fundamental matrix F (x2^T F x1 = 0) fixes both focal lengths in
closed form. With e2 the epipole in the second image (F^T e2 = 0), e1 the first's (F e1 = 0) and
I~ = diag(1, 1, 0) (Hartley and Zisserman, 2nd ed., Sec. 19.3 / Bougnoux's formula):

    f1^2 = - (p^T [e2]x I~ F p) (p^T F^T p) / (p^T [e2]x I~ F I~ F^T p)
    f2^2 = - (p^T [e1]x I~ F^T p) (p^T F p) / (p^T [e1]x I~ F^T I~ F p)

A pair whose F is near a degenerate configuration (the optical axes coplanar, e.g. a pure rotation
about the vertical or a motion along the axis) gives f^2 <= 0 or wild values; over many pairs the
median of the plausible ones is a robust start. It is only a start: the principal point is taken at
the image centre and the aspect at one, and the bundle adjustment frees all four
(:func:`ici_selfcalib.bundle.refine_calibration`, which retries focal scalings if the start is off).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry.errors import NoSolution
from ici_selfcalib.calibration import Calibration
from ici_selfcalib.kruppa import ImageFrame

# a focal length outside this range of the image's larger side is no real camera's (a 170 deg fisheye
# to a 6 deg telephoto): such values come from pairs near a degenerate configuration
PLAUSIBLE_FOCAL = (0.2, 10.0)
BOUGNOUX_METHOD = 'bougnoux'


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


DEGENERATE = 1e-9  # |numerator| or |denominator| below this (F of unit norm, unit-scale coordinates): 0 / 0


def focal_lengths_from_fundamental(F: ArrayLike, principal_point: Sequence[float],  # noqa: N803
                                   scale: float | None = None) -> tuple[float, float]:
    """(f1, f2) in pixels of the first and second view from F; NaN where the formula is 0 / 0 (a degenerate
    motion) or f^2 is not positive (module docstring).

    Evaluated in coordinates centred on the principal point and divided by ``scale`` (default: twice its
    largest coordinate, about the image size), where F has unit norm and p = (0, 0, 1): every term is of
    order one, so "zero" has a meaning (DEGENERATE) that does not depend on the pixel units.
    """
    scale = float(scale or 2.0 * max(abs(principal_point[0]), abs(principal_point[1]), 1.0))
    F, _ = ImageFrame((float(principal_point[0]), float(principal_point[1])), scale).fundamental(
        np.asarray(F, dtype=np.float64))
    p = np.array([0.0, 0.0, 1.0])
    U, _, Vt = np.linalg.svd(F)
    e1, e2 = Vt[-1], U[:, -1]
    II = np.diag([1.0, 1.0, 0.0])

    def squared(G, e):  # f^2 of the view G's columns act on (G = F: the first view, with e = e2)
        numerator = -(p @ _skew(e) @ II @ G @ p) * (p @ G.T @ p)
        denominator = p @ _skew(e) @ II @ G @ II @ G.T @ p
        if abs(numerator) < DEGENERATE or abs(denominator) < DEGENERATE:
            return math.nan
        return numerator / denominator

    return tuple(math.sqrt(s) * scale if s > 0 else math.nan for s in (squared(F, e2), squared(F.T, e1)))


def bougnoux_start(fundamentals: Sequence[ArrayLike], image_size: tuple[int, int]) -> Calibration:
    """A square-pixel K at the image centre with the median plausible focal length over the pairs' F.

    Its std of fx and fy is the focal lengths' robust spread (1.4826 MAD); the principal point's is
    unknown (NaN): this is a start, not an estimate. NoSolution if no pair gives a plausible focal length.
    """
    center = ImageFrame.for_image(image_size).center
    side = float(max(image_size))
    focals = np.array([f for F in fundamentals for f in focal_lengths_from_fundamental(F, center)])
    plausible = focals[np.isfinite(focals) & (focals > PLAUSIBLE_FOCAL[0] * side) & (focals < PLAUSIBLE_FOCAL[1] * side)]
    if not len(plausible):
        raise NoSolution(f'no frame pair gives a plausible focal length by Bougnoux\'s formula ({len(fundamentals)} pairs)')
    f = float(np.median(plausible))
    spread = 1.4826 * float(np.median(np.abs(plausible - f)))
    K = np.array([[f, 0.0, center[0]], [0.0, f, center[1]], [0.0, 0.0, 1.0]])
    return Calibration(fx=f, fy=f, u0=center[0], v0=center[1], skew_angle=math.pi / 2, K=K,
                       std={'fx': spread, 'fy': spread, 'u0': math.nan, 'v0': math.nan}, residual=math.nan,
                       pair_weights=np.ones(len(fundamentals)), method=BOUGNOUX_METHOD, iterations=0)


__all__ = ['BOUGNOUX_METHOD', 'bougnoux_start', 'focal_lengths_from_fundamental']
