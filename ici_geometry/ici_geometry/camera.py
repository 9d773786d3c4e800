"""The camera model: pinhole intrinsics, lens distortion, projection and decomposition of P = K [R | t].

:class:`Camera` is the one camera every ici path uses: :class:`Intrinsics`
(fx, fy, u0, v0), a :class:`~ici_geometry.distortion.Distortion` (the models
``CameraInfo`` names) and the image size. :class:`CameraKnowledge` says, for
each of its parameters, whether a solver is to take it as known, estimate it
(free), or estimate it under a Gaussian prior, as COLMAP's cameras carry refine
flags and PoseLib's ``Camera`` travels with its ``BundleOptions``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry.distortion import Distortion
from ici_geometry.errors import Degenerate, InvalidInput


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
            raise InvalidInput(f'K must be a finite 3x3 matrix, got shape {K.shape}')
        if abs(K[2, 2]) < 1e-12 or np.any(np.abs(K[[1, 2, 2], [0, 0, 1]]) > 1e-9 * abs(K[2, 2])):
            raise InvalidInput('K must be upper triangular with K[2, 2] != 0')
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


INTRINSIC_NAMES = ('fx', 'fy', 'u0', 'v0')


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics, lens distortion and the image size (``None``: unknown)."""

    intrinsics: Intrinsics
    distortion: Distortion = field(default_factory=Distortion.none)
    image_size: tuple[int, int] | None = None

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return INTRINSIC_NAMES + self.distortion.names

    @property
    def parameters(self) -> NDArray[np.float64]:
        k = self.intrinsics
        return np.array([k.fx, k.fy, k.u0, k.v0, *self.distortion.coefficients])

    def with_parameters(self, values: ArrayLike) -> Camera:
        """The same model with these values, in :attr:`parameter_names` order."""
        v = [float(x) for x in np.asarray(values, dtype=np.float64).ravel()]
        if len(v) != len(self.parameter_names):
            raise InvalidInput(f'{len(self.parameter_names)} camera parameters {self.parameter_names}, got {len(v)}')
        return replace(self, intrinsics=Intrinsics(*v[:4], self.intrinsics.skew),
                       distortion=Distortion(self.distortion.model, tuple(v[4:])))

    def project(self, points_camera: ArrayLike) -> NDArray[np.float64]:
        """Pixels (n, 2) of points (n, 3) in the camera frame (NaN behind the camera)."""
        return self.projection(points_camera)[0]

    def projection(self, points_camera: ArrayLike):
        """(pixels (n, 2), d pixels / d point (n, 2, 3), d pixels / d parameters (n, 2, 4 + m)).

        Points at or behind the camera (Z <= 0) give NaN pixels and Jacobians.
        """
        X = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
        with np.errstate(divide='ignore', invalid='ignore'):
            z = np.where(X[:, 2] > 0, X[:, 2], np.nan)
            xy = X[:, :2] / z[:, None]
        distorted, d_xy, d_coefficients = self.distortion.jacobians(xy)
        k = self.intrinsics
        pixels = np.stack([k.fx * distorted[:, 0] + k.skew * distorted[:, 1] + k.u0, k.fy * distorted[:, 1] + k.v0], axis=1)
        scale = np.array([[k.fx, k.skew], [0.0, k.fy]])
        d_pixels_d_xy = scale @ d_xy  # (n, 2, 2)
        d_xy_d_point = np.zeros((len(X), 2, 3))
        d_xy_d_point[:, 0, 0] = d_xy_d_point[:, 1, 1] = 1.0 / z
        d_xy_d_point[:, :, 2] = -xy / z[:, None]
        d_parameters = np.zeros((len(X), 2, 4 + len(self.distortion.names)))
        d_parameters[:, 0, 0], d_parameters[:, 1, 1] = distorted[:, 0], distorted[:, 1]
        d_parameters[:, 0, 2] = d_parameters[:, 1, 3] = 1.0
        d_parameters[:, :, 4:] = scale @ d_coefficients
        return pixels, d_pixels_d_xy @ d_xy_d_point, d_parameters

    def normalized(self, pixels: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Ideal normalised coordinates (x, y) = (X / Z, Y / Z) of pixels, and which are valid (undistortion converged
        inside the model's valid radius); invalid ones are NaN."""
        uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        k = self.intrinsics
        y = (uv[:, 1] - k.v0) / k.fy
        x = (uv[:, 0] - k.u0 - k.skew * y) / k.fx
        return self.distortion.undistort(np.stack([x, y], axis=1))

    def undistort_pixels(self, pixels: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Where an ideal pinhole with the same K would see the points of these pixels (and which are valid)."""
        xy, valid = self.normalized(pixels)
        k = self.intrinsics
        return np.stack([k.fx * xy[:, 0] + k.skew * xy[:, 1] + k.u0, k.fy * xy[:, 1] + k.v0], axis=1), valid

    def max_image_radius_px(self) -> float:
        """How far from the principal point the model is valid, in pixels along the shorter focal length."""
        return self.distortion.max_radius() * min(self.intrinsics.fx, self.intrinsics.fy)


@dataclass(frozen=True)
class CameraKnowledge:
    """What a solver is told about a camera: the values, and which of them it is to estimate.

    ``camera`` holds every parameter's value: the known ones, and the start of the others.
    ``free``: the names (:attr:`Camera.parameter_names`, and ``f`` for fx = fy estimated as one)
    a solver estimates; every other parameter is known. ``prior``: for some free parameters a
    Gaussian prior, (names, mean, covariance), that the estimate is a MAP fit under.
    ``known_std``: for some known parameters, how far their values may be off (one standard
    deviation): a principal point assumed at the image centre, coefficients from a calibration.
    They stay held, and their uncertainty enters the estimate's covariance (first order, as
    "consider" parameters), so that a value known only roughly does not make it overconfident.
    """

    camera: Camera
    free: frozenset[str] = frozenset(INTRINSIC_NAMES)
    prior: tuple[tuple[str, ...], NDArray[np.float64], NDArray[np.float64]] | None = None
    known_std: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        free = frozenset(self.free)
        allowed = set(self.camera.parameter_names) | {'f'}
        if not free <= allowed:
            raise InvalidInput(f'cannot estimate {sorted(free - allowed)} of a {self.camera.distortion.model} camera '
                               f'(it has {self.camera.parameter_names})')
        if 'f' in free and free & {'fx', 'fy'}:
            raise InvalidInput("free 'f' (fx = fy) excludes free 'fx' or 'fy'")
        object.__setattr__(self, 'free', free)
        if self.prior is not None:
            names, mean, covariance = self.prior
            mean, covariance = np.asarray(mean, dtype=np.float64), np.asarray(covariance, dtype=np.float64)
            if mean.shape != (len(names),) or covariance.shape != (len(names), len(names)) or not set(names) <= free:
                raise InvalidInput(f'a prior needs a mean and covariance over free parameters, got {names}')
            object.__setattr__(self, 'prior', (tuple(names), mean, covariance))
        known_std = {str(name): float(std) for name, std in dict(self.known_std).items() if float(std) != 0.0}
        unknown = set(known_std) - set(self.camera.parameter_names)
        estimated = free | ({'fx', 'fy'} if 'f' in free else set())
        if unknown or set(known_std) & estimated or not all(math.isfinite(v) and v > 0 for v in known_std.values()):
            raise InvalidInput(f'known_std needs positive, finite stds of known parameters of the camera '
                               f'{self.camera.parameter_names} (free: {sorted(free)}), got {dict(self.known_std)}')
        object.__setattr__(self, 'known_std', known_std)

    @property
    def free_distortion(self) -> tuple[str, ...]:
        """The distortion coefficients to estimate, in the model's order."""
        return tuple(n for n in self.camera.distortion.names if n in self.free)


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
    and t such that P ~ K [R | t] with positive scale. The left 3x3 block M is
    split M = K R by Gram-Schmidt on its rows from the bottom up (which is
    the RQ decomposition), after choosing the sign of P so that det(M) > 0,
    which puts points in front of the camera at positive depth.
    """
    P = np.asarray(P, dtype=float)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise InvalidInput(f'P must be a finite 3x4 matrix, got shape {P.shape}')
    # plain floats: for 3-vectors they are several times faster than numpy calls
    (a, b, c, p), (d, e, f, q), (g, h, i, r) = P.tolist()
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    norm = math.sqrt(a * a + b * b + c * c + d * d + e * e + f * f + g * g + h * h + i * i)
    if abs(det) < 1e-12 * norm**3:
        raise Degenerate('P has a singular left 3x3 block (camera at infinity)')
    if det < 0:
        a, b, c, p, d, e, f, q, g, h, i, r = (-v for v in (a, b, c, p, d, e, f, q, g, h, i, r))
    k33 = math.sqrt(g * g + h * h + i * i)
    r3 = (g / k33, h / k33, i / k33)
    k23 = d * r3[0] + e * r3[1] + f * r3[2]
    w2 = (d - k23 * r3[0], e - k23 * r3[1], f - k23 * r3[2])
    k22 = math.sqrt(w2[0] ** 2 + w2[1] ** 2 + w2[2] ** 2)
    r2 = (w2[0] / k22, w2[1] / k22, w2[2] / k22)
    k13 = a * r3[0] + b * r3[1] + c * r3[2]
    k12 = a * r2[0] + b * r2[1] + c * r2[2]
    w1 = (a - k13 * r3[0] - k12 * r2[0], b - k13 * r3[1] - k12 * r2[1], c - k13 * r3[2] - k12 * r2[2])
    k11 = math.sqrt(w1[0] ** 2 + w1[1] ** 2 + w1[2] ** 2)
    R = np.array([[w1[0] / k11, w1[1] / k11, w1[2] / k11], r2, r3])
    tz = r / k33  # back substitution in K t = P[:, 3]
    ty = (q - k23 * tz) / k22
    tx = (p - k12 * ty - k13 * tz) / k11
    K = np.array([[k11 / k33, k12 / k33, k13 / k33], [0.0, k22 / k33, k23 / k33], [0.0, 0.0, 1.0]])
    return K, R, np.array([tx, ty, tz])


def implausibility(intrinsics, image_size: tuple[int, int] | None = None) -> str | None:
    """Why these intrinsics (anything with fx, fy, u0, v0) cannot be a real camera's, or None.

    Always: positive focal lengths with an aspect ratio within 2. With the
    image size also: focal lengths from 0.2 to 20 image sizes (fields of view
    from ~3 to ~140 degrees) and the principal point at most half an image
    outside it. Fits to garbage (random pixels, a wrong match set) and near-
    critical self-calibrations land outside these.
    """
    fx, fy = intrinsics.fx, intrinsics.fy
    if not (math.isfinite(fx) and math.isfinite(fy) and fx > 0 and fy > 0):
        return f'focal lengths {fx:.3g}, {fy:.3g} px'
    if image_size is not None:
        width, height = image_size
        size = max(width, height)
        if not (0.2 * size < fx < 20 * size and 0.2 * size < fy < 20 * size):
            return f'focal lengths {fx:.0f}, {fy:.0f} px for a {width}x{height} image'
    if not 0.5 < fy / fx < 2.0:
        return f'aspect ratio {fy / fx:.2f}'
    if image_size is None:
        return None
    if not (-0.5 * width < intrinsics.u0 < 1.5 * width and -0.5 * height < intrinsics.v0 < 1.5 * height):
        return f'principal point ({intrinsics.u0:.0f}, {intrinsics.v0:.0f}) far outside the image'
    return None
