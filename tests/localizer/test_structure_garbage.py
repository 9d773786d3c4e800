"""Garbage in, no structure out: random pixels never give landmarks, poses or a ceiling from Sec. 5-6.

Each function either refuses with one of ici's own errors (InvalidInput, Degenerate, NoSolution,
Refuted) or, where the data are consistent, answers; random pixels in every view are consistent
with no scene, so every trial must refuse - and never with another exception (a crash).
"""

from __future__ import annotations

import numpy as np
import pytest
from structure_scenes import structure_scene

from ici_geometry import IciError
from ici_localizer import (
    interpolate_invariants,
    interpolate_pose,
    planar_motion_and_structure,
    pose_and_structure,
    triangulate_known_motion,
)


def _random_views(rng, views: int, ids) -> list[dict]:
    return [{i: rng.uniform([0, 0], [640, 480]) for i in ids} for _ in range(views)]


CASES = {
    'triangulate, K unknown': lambda scene, rng: triangulate_known_motion(scene.poses, _random_views(rng, 5, range(12))),
    'triangulate, K given': lambda scene, rng: triangulate_known_motion(scene.poses, _random_views(rng, 5, range(12)),
                                                                       intrinsics=[K.K for K in scene.intrinsics]),
    'interpolate_pose': lambda scene, rng: interpolate_pose(scene.poses[:4] + [None], _random_views(rng, 5, range(12))),
    'interpolate_invariants': lambda scene, rng: interpolate_invariants(scene.poses, _random_views(rng, 5, range(12)), 0),
    'planar_motion_and_structure': lambda scene, rng: planar_motion_and_structure(_random_views(rng, 3, range(8))),
}


@pytest.mark.parametrize('case', sorted(CASES))
def test_random_pixels_are_refused(case: str) -> None:
    rng = np.random.default_rng(0)
    scene = structure_scene(rng, n_views=5, n_points=12)
    for _ in range(8):
        with pytest.raises(IciError):
            CASES[case](scene, rng)


def test_random_tracks_give_no_reconstruction() -> None:
    rng = np.random.default_rng(1)
    for _ in range(2):
        with pytest.raises(IciError):
            pose_and_structure(_random_views(rng, 10, range(8)), starts=10)


@pytest.mark.parametrize('method', ['joint', 'two_stage'])
def test_a_garbage_station_among_good_ones_gives_no_pose(method: str) -> None:
    """Four good stations triangulate the landmarks; random pixels at the fifth must not become its pose."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        scene = structure_scene(rng, n_views=5, n_points=15, sigma=1.0)
        observations = [dict(view) for view in scene.observations[:4]] + _random_views(rng, 1, range(15))
        with pytest.raises(IciError):
            interpolate_pose(scene.poses[:4] + [None], observations, method=method)
