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
