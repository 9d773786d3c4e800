"""localize_frame: every way a frame can fail ends as a counted category with the reason; bugs surface."""

from __future__ import annotations

import numpy as np
import pytest
from localizer_problems import random_problem

from ici_geometry import project
from ici_localizer.frames import LocalizerSettings, localize_frame
from ici_msgs_shim import LandmarkMap


def frame_of(problem):
    ids = np.arange(len(problem.world), dtype=np.uint32)
    return ids, LandmarkMap.create('map', ids, problem.world)


def test_a_good_frame_gives_a_pose() -> None:
    p = random_problem(np.random.default_rng(0), 20, sigma=0.5)
    ids, landmark_map = frame_of(p)
    outcome = localize_frame(ids, p.pixels, landmark_map, LocalizerSettings())
    assert outcome.category == 'pose' and outcome.estimate is not None and outcome.known == 20


def test_the_solvers_verdicts_are_counted_by_kind() -> None:
    rng = np.random.default_rng(1)
    p = random_problem(rng, 20, sigma=0.5)
    ids, landmark_map = frame_of(p)
    settings = LocalizerSettings()

    twin = p.pixels.copy()
    twin[7] = twin[3]  # two landmarks on one pixel: malformed input
    outcome = localize_frame(ids, twin, landmark_map, settings)
    assert outcome.category == 'invalid_input' and 'duplicate landmarks' in outcome.reason

    flat_world = p.world.copy()
    flat_world[:, 2] = p.world[0, 2]  # a plane seen once cannot fix a pose and four intrinsics
    flat_pixels, _ = project(p.intrinsics.K, p.R, p.t, flat_world)
    outcome = localize_frame(ids, flat_pixels, LandmarkMap.create('map', ids, flat_world), settings)
    assert outcome.category == 'degenerate' and 'coplanar' in outcome.reason

    # pixels that belong to no camera, with a threshold nothing but a minimal sample meets
    garbage = rng.uniform([0, 0], [640, 480], size=p.pixels.shape)
    outcome = localize_frame(ids, garbage, landmark_map, LocalizerSettings(ransac_threshold_px=1e-3), rng)
    assert outcome.category == 'no_solution' and 'RANSAC found no consistent set' in outcome.reason


def test_a_bug_in_the_solver_propagates_instead_of_being_counted(monkeypatch) -> None:
    import ici_localizer.frames as frames

    def broken(*_args, **_kwargs):
        raise ValueError('operands could not be broadcast together')

    p = random_problem(np.random.default_rng(2), 20, sigma=0.5)
    ids, landmark_map = frame_of(p)
    monkeypatch.setattr(frames, 'estimate_pose', broken)
    with pytest.raises(ValueError, match='operands could not be broadcast'):
        localize_frame(ids, p.pixels, landmark_map, LocalizerSettings())
