"""Lens distortion: the models ``sensor_msgs/CameraInfo`` names, on normalised image coordinates.

A point in the camera frame (X, Y, Z) has normalised coordinates x = X / Z,
y = Y / Z; the lens moves them to (x', y'), and the pixel is K @ (x', y', 1).
The models and their coefficient order are OpenCV's (so ``CameraInfo.D`` reads
as it does in ``image_proc``, ``camera_calibration`` and ``cv2``):

* ``plumb_bob`` (Brown-Conrady), D = (k1, k2, p1, p2, k3), with s = x^2 + y^2:
  x' = x (1 + k1 s + k2 s^2 + k3 s^3) + 2 p1 x y + p2 (s + 2 x^2),
  y' = y (1 + k1 s + k2 s^2 + k3 s^3) + p1 (s + 2 y^2) + 2 p2 x y;
* ``rational_polynomial``, D = (k1, k2, p1, p2, k3, k4, k5, k6): the radial
  factor is (1 + k1 s + k2 s^2 + k3 s^3) / (1 + k4 s + k5 s^2 + k6 s^3);
* ``equidistant`` (OpenCV's fisheye), D = (k1, k2, k3, k4): with r = sqrt(s)
  and theta = atan(r), x' = x theta_d / r, theta_d = theta (1 + k1 theta^2
  + k2 theta^4 + k3 theta^6 + k4 theta^8).

Each model is valid only where its radial mapping increases with the radius
(beyond, two radii distort to one and undistortion is ambiguous):
:meth:`Distortion.max_radius` is that radius, and :meth:`Distortion.undistort`
refuses points beyond it, and points whose Newton iteration does not converge,
instead of returning a wrong one. Jacobians are analytic, with respect to the
point and to the coefficients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry.errors import InvalidInput

COEFFICIENTS = {
    'plumb_bob': ('k1', 'k2', 'p1', 'p2', 'k3'),
    'rational_polynomial': ('k1', 'k2', 'p1', 'p2', 'k3', 'k4', 'k5', 'k6'),
    'equidistant': ('k1', 'k2', 'k3', 'k4'),
}
UNDISTORT_TOLERANCE = 1e-12  # normalised units: about 1e-9 px at 1000 px focal length
UNDISTORT_ITERATIONS = 30
SEARCH_RADIUS = 10.0  # normalised radius (84 deg off axis) up to which max_radius looks for a fold


@dataclass(frozen=True)
class Distortion:
    """A distortion model and its coefficients in ``CameraInfo.D`` order (missing ones are zero)."""

    model: str = 'plumb_bob'
    coefficients: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.model not in COEFFICIENTS:
            raise InvalidInput(f'distortion model {self.model!r} is not one of {sorted(COEFFICIENTS)}')
        names = COEFFICIENTS[self.model]
        values = tuple(float(v) for v in self.coefficients)
        if len(values) > len(names):  # CameraInfo may carry trailing zeros (a 5-vector for a 4-term model)
            if any(v != 0.0 for v in values[len(names):]):
                raise InvalidInput(f'{self.model} has {len(names)} coefficients {names}, got {len(values)}: {values}')
            values = values[:len(names)]
        if not all(math.isfinite(v) for v in values):
            raise InvalidInput(f'distortion coefficients must be finite, got {values}')
        object.__setattr__(self, 'coefficients', values + (0.0,) * (len(names) - len(values)))

    @classmethod
    def none(cls) -> Distortion:
        return cls('plumb_bob', ())

    @property
    def names(self) -> tuple[str, ...]:
        return COEFFICIENTS[self.model]

    @property
    def is_identity(self) -> bool:
        return self.model != 'equidistant' and not any(self.coefficients)

    def get(self, name: str) -> float:
        return self.coefficients[self.names.index(name)]

    def with_values(self, **values: float) -> Distortion:
        """These coefficients replaced (by name), the others kept."""
        unknown = set(values) - set(self.names)
        if unknown:
            raise InvalidInput(f'{self.model} has no coefficient {sorted(unknown)} (it has {self.names})')
        return Distortion(self.model, tuple(values.get(n, v) for n, v in zip(self.names, self.coefficients)))

    # --- the mapping ---------------------------------------------------------------------------
    def distort(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Distorted normalised coordinates (n, 2) of ideal ones (n, 2)."""
        return self._evaluate(_points(xy), jacobians=False)[0]

    def jacobians(self, xy: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(distorted (n, 2), d distorted / d xy (n, 2, 2), d distorted / d coefficients (n, 2, m))."""
        return self._evaluate(_points(xy), jacobians=True)

    def _evaluate(self, xy: NDArray[np.float64], jacobians: bool):
        if self.model == 'equidistant':
            return _equidistant(xy, self.coefficients, jacobians)
        return _polynomial(xy, self.model, self.coefficients, jacobians)

    def undistort(self, distorted: ArrayLike, *, tolerance: float = UNDISTORT_TOLERANCE,
                  max_iterations: int = UNDISTORT_ITERATIONS) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Ideal normalised coordinates of distorted ones, by Newton's method on :meth:`distort`.

        Returns (xy (n, 2), valid (n,)): a point is valid when the iteration converged (the
        distorted point is matched to ``tolerance``) at a radius within :meth:`max_radius`;
        invalid points are NaN.
        """
        target = _points(distorted)
        xy = target.copy()
        if self.is_identity:
            return xy, np.all(np.isfinite(xy), axis=1)
        limit = self.max_radius()
        if self.model == 'equidistant':  # theta_d = |x'| inverts in one dimension: a good start
            xy = _equidistant_start(target, self.coefficients)
        converged = np.zeros(len(xy), dtype=bool)
        for _ in range(max_iterations):
            value, d_xy, _ = self._evaluate(xy, jacobians=True)
            error = value - target
            converged = np.sum(error**2, axis=1) <= tolerance**2
            if converged.all():
                break
            determinant = d_xy[:, 0, 0] * d_xy[:, 1, 1] - d_xy[:, 0, 1] * d_xy[:, 1, 0]
            with np.errstate(divide='ignore', invalid='ignore'):
                step = np.stack([d_xy[:, 1, 1] * error[:, 0] - d_xy[:, 0, 1] * error[:, 1],
                                 -d_xy[:, 1, 0] * error[:, 0] + d_xy[:, 0, 0] * error[:, 1]], axis=1) / determinant[:, None]
            step[converged] = 0.0
            xy = xy - step
            # a step past the fold would converge to the wrong branch: pull it back inside
            radius = np.hypot(xy[:, 0], xy[:, 1])
            outside = radius > limit
            xy[outside] *= (0.99 * limit / radius[outside])[:, None]
        valid = converged & np.all(np.isfinite(xy), axis=1) & (np.hypot(xy[:, 0], xy[:, 1]) <= limit)
        xy[~valid] = np.nan
        return xy, valid

    def max_radius(self) -> float:
        """The normalised radius up to which the radial mapping increases (``inf`` if it always does).

        Tangential terms are left out: they are small where a lens is used at all.
        """
        k = self.coefficients
        if self.model == 'plumb_bob':  # d/dr [r (1 + k1 s + k2 s^2 + k3 s^3)] = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3
            return _first_fold(lambda s: 1 + 3 * k[0] * s + 5 * k[1] * s**2 + 7 * k[4] * s**3)
        if self.model == 'rational_polynomial':
            def slope(s):
                n, d = 1 + k[0] * s + k[1] * s**2 + k[4] * s**3, 1 + k[5] * s + k[6] * s**2 + k[7] * s**3
                dn, dd = k[0] + 2 * k[1] * s + 3 * k[4] * s**2, k[5] + 2 * k[6] * s + 3 * k[7] * s**2
                return np.where(d > 0, (n * d + 2 * s * (dn * d - n * dd)) / np.where(d > 0, d, 1.0)**2, -1.0)
            return _first_fold(slope)
        # equidistant: theta_d increases with theta on [0, pi/2) unless its derivative turns
        def slope_theta(s):
            theta = np.arctan(np.sqrt(s))
            t2 = theta**2
            return 1 + 3 * k[0] * t2 + 5 * k[1] * t2**2 + 7 * k[2] * t2**3 + 9 * k[3] * t2**4
        return _first_fold(slope_theta)


def _points(xy: ArrayLike) -> NDArray[np.float64]:
    points = np.asarray(xy, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise InvalidInput(f'points must be (n, 2), got shape {points.shape}')
    return points


def _first_fold(slope, s_max: float = SEARCH_RADIUS**2, samples: int = 4000) -> float:
    """The smallest radius whose squared value s makes ``slope(s)`` <= 0 (bisected), or inf."""
    s = np.linspace(0.0, s_max, samples)
    values = slope(s)
    bad = np.flatnonzero(values <= 0)
    if len(bad) == 0:
        return math.inf
    low, high = s[bad[0] - 1], s[bad[0]]
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if slope(np.array([middle]))[0] > 0 else (low, middle)
    return math.sqrt(low)


def _polynomial(xy, model: str, k: tuple[float, ...], jacobians: bool):
    """plumb_bob and rational_polynomial: a radial factor and the two tangential terms."""
    x, y = xy[:, 0], xy[:, 1]
    s = x * x + y * y
    p1, p2 = k[2], k[3]
    numerator = 1 + k[0] * s + k[1] * s**2 + k[4] * s**3
    if model == 'rational_polynomial':
        denominator = 1 + k[5] * s + k[6] * s**2 + k[7] * s**3
    else:
        denominator = np.ones_like(s)
    radial = numerator / denominator
    distorted = np.stack([x * radial + 2 * p1 * x * y + p2 * (s + 2 * x * x),
                          y * radial + p1 * (s + 2 * y * y) + 2 * p2 * x * y], axis=1)
    if not jacobians:
        return distorted, None, None
    d_numerator = k[0] + 2 * k[1] * s + 3 * k[4] * s**2
    d_denominator = (k[5] + 2 * k[6] * s + 3 * k[7] * s**2) if model == 'rational_polynomial' else np.zeros_like(s)
    d_radial = (d_numerator * denominator - numerator * d_denominator) / denominator**2  # d radial / d s
    d_xy = np.empty((len(x), 2, 2))
    d_xy[:, 0, 0] = radial + 2 * x * x * d_radial + 2 * p1 * y + 6 * p2 * x
    d_xy[:, 0, 1] = 2 * x * y * d_radial + 2 * p1 * x + 2 * p2 * y
    d_xy[:, 1, 0] = 2 * x * y * d_radial + 2 * p1 * x + 2 * p2 * y
    d_xy[:, 1, 1] = radial + 2 * y * y * d_radial + 6 * p1 * y + 2 * p2 * x
    d_k = np.zeros((len(x), 2, len(k)))
    for index, power in ((0, 1), (1, 2), (4, 3)):  # k1, k2, k3 in the numerator
        d_k[:, 0, index], d_k[:, 1, index] = x * s**power / denominator, y * s**power / denominator
    d_k[:, 0, 2], d_k[:, 1, 2] = 2 * x * y, s + 2 * y * y  # p1
    d_k[:, 0, 3], d_k[:, 1, 3] = s + 2 * x * x, 2 * x * y  # p2
    if model == 'rational_polynomial':
        for index, power in ((5, 1), (6, 2), (7, 3)):  # k4, k5, k6 in the denominator
            factor = -numerator * s**power / denominator**2
            d_k[:, 0, index], d_k[:, 1, index] = x * factor, y * factor
    return distorted, d_xy, d_k


def _equidistant(xy, k: tuple[float, ...], jacobians: bool):
    """OpenCV's fisheye model: x' = x theta_d(theta) / r with theta = atan(r)."""
    x, y = xy[:, 0], xy[:, 1]
    r = np.hypot(x, y)
    theta = np.arctan(r)
    t2 = theta * theta
    theta_d = theta * (1 + k[0] * t2 + k[1] * t2**2 + k[2] * t2**3 + k[3] * t2**4)
    small = r < 1e-8  # scale -> 1 and its derivative / r -> 2 (k1 - 1/3) as r -> 0
    safe_r = np.where(small, 1.0, r)
    scale = np.where(small, 1.0, theta_d / safe_r)
    distorted = np.stack([x * scale, y * scale], axis=1)
    if not jacobians:
        return distorted, None, None
    d_theta_d = 1 + 3 * k[0] * t2 + 5 * k[1] * t2**2 + 7 * k[2] * t2**3 + 9 * k[3] * t2**4
    d_scale_over_r = np.where(small, 2 * (k[0] - 1.0 / 3.0),
                              (d_theta_d / (1 + safe_r**2) * safe_r - theta_d) / safe_r**3)  # (d scale / d r) / r
    d_xy = np.empty((len(x), 2, 2))
    d_xy[:, 0, 0] = scale + x * x * d_scale_over_r
    d_xy[:, 0, 1] = d_xy[:, 1, 0] = x * y * d_scale_over_r
    d_xy[:, 1, 1] = scale + y * y * d_scale_over_r
    d_k = np.zeros((len(x), 2, 4))
    for index in range(4):
        factor = np.where(small, 0.0, theta * t2 ** (index + 1) / safe_r)
        d_k[:, 0, index], d_k[:, 1, index] = x * factor, y * factor
    return distorted, d_xy, d_k


def _equidistant_start(target: NDArray[np.float64], k: tuple[float, ...]) -> NDArray[np.float64]:
    """Undistortion's start for the fisheye model: theta from theta_d by a few 1-D Newton steps."""
    theta_d = np.hypot(target[:, 0], target[:, 1])
    theta = theta_d.copy()
    for _ in range(10):
        t2 = theta * theta
        value = theta * (1 + k[0] * t2 + k[1] * t2**2 + k[2] * t2**3 + k[3] * t2**4) - theta_d
        slope = 1 + 3 * k[0] * t2 + 5 * k[1] * t2**2 + 7 * k[2] * t2**3 + 9 * k[3] * t2**4
        theta = np.clip(theta - value / np.where(slope > 1e-6, slope, 1e-6), 0.0, 0.5 * math.pi - 1e-6)
    with np.errstate(divide='ignore', invalid='ignore'):
        factor = np.where(theta_d > 1e-12, np.tan(theta) / theta_d, 1.0)
    return target * factor[:, None]
