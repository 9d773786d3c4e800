"""Soft priors every real camera satisfies, for reconstructions whose intrinsics are unknown per view.

Zero skew alone leaves the metric upgrade of Sec. 6.2 ill-posed on the motions people record
(an orbit whose optical axes all meet near one point is critical for it). Every practical
self-calibrating reconstruction adds weak knowledge: the aspect ratio is near 1, the principal
point is near the image centre, the focal length lies in a plausible range (Pollefeys, Koch and
Van Gool, "Self-calibration and metric reconstruction in spite of varying and unknown internal
camera parameters", IJCV 1999, and the weighted linear form of Pollefeys et al., IJCV 2004;
COLMAP's focal-length ranges). Here each is one whitened residual per view, so that a fit
minimises  sum (pixel residual / sigma)^2 + sum prior residual^2:

    aspect          log(fy / fx) / aspect_sigma
    principal point (u0 - cx) / principal_point_sigma_px, (v0 - cy) / principal_point_sigma_px
    focal length    log(sqrt(fx fy) / f_mid) / focal_log_sigma,   f_mid = sqrt(lo hi),
                    focal_log_sigma = log(hi / lo) / 4  (the range is +- 2 sigma)

with (cx, cy) = ((width - 1) / 2, (height - 1) / 2), the centre in ROS pixel coordinates.
How much of each estimate came from the priors is the prior's share of its information,
diag(Cov Lambda_prior) (0: the data alone; 1: the prior alone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import InvalidInput

PRIOR_ROWS = 4  # per view: aspect, u0, v0, focal length


@dataclass(frozen=True)
class IntrinsicsPriors:
    """Weak Gaussian knowledge of every view's (fx, fy, u0, v0), from the image size.

    Defaults: aspect 1 within 2 %, the principal point within 5 % of the image diagonal of its
    centre, the focal length between 0.25 and 4 image widths (fields of view of about 14-127 deg);
    each one sigma, as weak as any ordinary camera allows.
    """

    image_size: tuple[int, int]  # (width, height) px
    aspect_sigma: float = 0.02
    principal_point_sigma_px: float | None = None  # default 5 % of the diagonal
    focal_range_px: tuple[float, float] | None = None  # default (0.25, 4) x the larger image side

    def __post_init__(self) -> None:
        width, height = self.image_size
        if not (width > 0 and height > 0 and math.isfinite(width) and math.isfinite(height)):
            raise InvalidInput(f'priors need a positive image size (width, height), got {self.image_size}')
        if self.principal_point_sigma_px is None:
            object.__setattr__(self, 'principal_point_sigma_px', 0.05 * math.hypot(width, height))
        if self.focal_range_px is None:
            object.__setattr__(self, 'focal_range_px', (0.25 * max(width, height), 4.0 * max(width, height)))
        low, high = self.focal_range_px
        if not (0 < low < high and math.isfinite(high)):
            raise InvalidInput(f'a focal-length range needs 0 < low < high, got {self.focal_range_px}')
        if not (self.aspect_sigma > 0 and self.principal_point_sigma_px > 0):
            raise InvalidInput('prior sigmas must be positive')

    @property
    def centre(self) -> NDArray[np.float64]:
        width, height = self.image_size
        return np.array([(width - 1) / 2.0, (height - 1) / 2.0])

    @property
    def focal_mid(self) -> float:
        return math.sqrt(self.focal_range_px[0] * self.focal_range_px[1])

    @property
    def focal_log_sigma(self) -> float:
        return math.log(self.focal_range_px[1] / self.focal_range_px[0]) / 4.0

    def residuals(self, k: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Whitened residuals (N, 4) of per-view intrinsics k (N, >= 4: fx, fy, u0, v0) and their Jacobian (N, 4, 4).

        Rows: aspect, u0, v0, focal; the Jacobian's columns are d / d(fx, fy, u0, v0) of the same view.
        """
        k = np.asarray(k, dtype=float)
        fx, fy, u0, v0 = k[:, 0], k[:, 1], k[:, 2], k[:, 3]
        if np.any(fx <= 0) or np.any(fy <= 0):
            raise InvalidInput('intrinsics priors need positive focal lengths')
        cx, cy = self.centre
        sa, sp, sf = self.aspect_sigma, self.principal_point_sigma_px, self.focal_log_sigma
        r = np.column_stack([np.log(fy / fx) / sa, (u0 - cx) / sp, (v0 - cy) / sp,
                             0.5 * np.log(fx * fy / self.focal_mid**2) / sf])
        jac = np.zeros((len(k), PRIOR_ROWS, 4))
        jac[:, 0, 0], jac[:, 0, 1] = -1.0 / (fx * sa), 1.0 / (fy * sa)
        jac[:, 1, 2] = jac[:, 2, 3] = 1.0 / sp
        jac[:, 3, 0], jac[:, 3, 1] = 0.5 / (fx * sf), 0.5 / (fy * sf)
        return r, jac


def prior_share(covariance: NDArray[np.float64], prior_information: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per unknown, the prior's share of its information: diag(Cov Lambda_prior), in [0, 1].

    ``covariance``: the posterior covariance (data and prior); ``prior_information``: the prior's
    information matrix over the same unknowns, in the same units (both inverse-variance scaled alike).
    For one unknown this is lambda_prior / (lambda_data + lambda_prior).
    """
    return np.clip(np.einsum('ij,ji->i', covariance, prior_information), 0.0, 1.0)
