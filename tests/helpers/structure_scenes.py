"""Scenes for structure from known motion: cameras around a box of points, intrinsics varying per view."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ici_geometry import Intrinsics, look_at, project


@dataclass(frozen=True)
class StructureScene:
    points: dict[int, np.ndarray]  # id -> world point
    poses: list[tuple[np.ndarray, np.ndarray]]  # (R, t), x_cam = R X + t
    intrinsics: list[Intrinsics]
    observations: list[dict[int, np.ndarray]]  # per view: id -> pixel (noisy if sigma > 0)


def structure_scene(rng: np.random.Generator, n_views: int = 4, n_points: int = 12, sigma: float = 0.0,
                    arc_deg: float = 60.0, distance: float = 8.0) -> StructureScene:
    """Points in a 4 m box at the origin; cameras on an arc of ``arc_deg`` at ``distance`` m, looking at it.

    Intrinsics per view as the localizer's benchmark draws them (fx 500-1200, aspect 0.9-1.1, principal
    point within 40 px of the centre of a 640 x 480 image); every point is seen in every view.
    """
    world = rng.uniform(-2.0, 2.0, (n_points, 3))
    poses, intrinsics, observations = [], [], []
    for angle in np.radians(np.linspace(-arc_deg / 2, arc_deg / 2, n_views)) + rng.normal(0, 0.02, n_views):
        centre = distance * np.array([np.sin(angle), 0.3 * rng.normal(), -np.cos(angle)])
        R = look_at(centre, rng.normal(0, 0.3, 3), up=(0.0, -1.0, 0.0))
        t = -R @ centre
        fx = rng.uniform(500, 1200)
        K = Intrinsics(fx, fx * rng.uniform(0.9, 1.1), 319.5 + rng.uniform(-40, 40), 239.5 + rng.uniform(-40, 40))
        pixels, depth = project(K.K, R, t, world)
        assert np.all(depth > 0)
        pixels = pixels + rng.normal(0, sigma, pixels.shape) if sigma else pixels
        poses.append((R, t))
        intrinsics.append(K)
        observations.append({i: pixels[i] for i in range(n_points)})
    return StructureScene({i: world[i] for i in range(n_points)}, poses, intrinsics, observations)
