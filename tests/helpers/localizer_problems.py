"""Random pose problems with the benchmark's distribution, for the localizer tests."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ici_geometry import Intrinsics, project, rotation_from_rotvec


@dataclass(frozen=True)
class Problem:
    intrinsics: Intrinsics
    R: np.ndarray
    t: np.ndarray
    world: np.ndarray
    pixels: np.ndarray
    true_pixels: np.ndarray


def random_problem(rng: np.random.Generator, n: int, sigma: float = 0.0, square: bool = False) -> Problem:
    """The benchmark's distribution: fx 500-1200, aspect 0.9-1.1, principal point +-40 px, 640x480."""
    fx = rng.uniform(500, 1200)
    intrinsics = Intrinsics(fx, fx if square else fx * rng.uniform(0.9, 1.1), 319.5 + rng.uniform(-40, 40), 239.5 + rng.uniform(-40, 40))
    R = rotation_from_rotvec(rng.normal(size=3) * 0.5)
    center = rng.normal(size=3)
    t = -R @ center
    # landmarks in a 4 m box 6-10 m in front of the camera, inside the image
    world = []
    while len(world) < n:
        local = np.array([rng.uniform(-2, 2), rng.uniform(-1.5, 1.5), rng.uniform(6, 10)])
        X = R.T @ (local - t)
        pixel, _ = project(intrinsics.K, R, t, X)
        if np.all((pixel >= 0) & (pixel < [640, 480])):
            world.append(X)
    world = np.array(world)
    true_pixels, _ = project(intrinsics.K, R, t, world)
    return Problem(intrinsics, R, t, world, true_pixels + rng.normal(0, sigma, true_pixels.shape) if sigma else true_pixels, true_pixels)


@dataclass(frozen=True)
class LensProblem(Problem):
    distortion: object = None  # ici_geometry.Distortion


def lens_problem(rng: np.random.Generator, n: int, distortion, sigma: float = 0.0, focal: float = 500.0) -> LensProblem:
    """n landmarks 4-8 m ahead of a camera (f ~ ``focal``, 640x480) seen through ``distortion``, inside the image
    and within the lens model's valid radius (ici_geometry.scene.visible_observations)."""
    from ici_geometry.scene import visible_observations

    intrinsics = Intrinsics(focal, focal * rng.uniform(0.98, 1.02), 319.5 + rng.uniform(-10, 10), 239.5 + rng.uniform(-10, 10))
    R = rotation_from_rotvec(rng.normal(size=3) * 0.5)
    t = -R @ rng.normal(size=3)
    local = np.column_stack([rng.uniform(-4, 4, 8 * n), rng.uniform(-3, 3, 8 * n), rng.uniform(4, 8, 8 * n)])
    world = (local - t) @ R  # R^T (local - t), row-wise
    inside, pixels = visible_observations(intrinsics, R, t, world, (640, 480), distortion=distortion)
    world, true_pixels = world[inside][:n], pixels[inside][:n]
    assert len(world) == n, 'the lens left too few landmarks in view'
    noisy = true_pixels + rng.normal(0, sigma, true_pixels.shape) if sigma else true_pixels
    return LensProblem(intrinsics, R, t, world, noisy, true_pixels, distortion)
