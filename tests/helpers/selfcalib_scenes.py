"""The synthetic scenes of Lourakis & Deriche Sec. 7.1 (Table 1) and 7.1.3 (Table 2), from ici_geometry."""

from __future__ import annotations

import numpy as np

from ici_geometry.scene import KRUPPA_IMAGE_SIZE as IMAGE_SIZE
from ici_geometry.scene import (
    KRUPPA_INTRINSICS,
    kruppa_sequence,
)
from ici_geometry.scene import KRUPPA_TABLE_1 as TABLE_1
from ici_geometry.scene import KRUPPA_TABLE_2 as TABLE_2
from ici_geometry.scene import displacement_sequence as camera_sequence

A_TRUE = KRUPPA_INTRINSICS.K

__all__ = ['A_TRUE', 'IMAGE_SIZE', 'TABLE_1', 'TABLE_2', 'camera_sequence', 'section_7_1_tracks']


def section_7_1_tracks(rng: np.random.Generator, sigma: float, n_points: int = 300, lens=None):
    """(world points, cameras, noisy pixels per view) of one random Sec. 7.1 trial (through ``lens`` if given)."""
    sequence = kruppa_sequence(seed=int(rng.integers(2**31)), noise_px=sigma, n_points=n_points, lens=lens)
    cameras = [(f.R, f.t) for f in sequence.frames]
    return sequence.landmarks, cameras, [f.pixels for f in sequence.frames]
