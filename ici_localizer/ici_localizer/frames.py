"""One tracked frame in, a pose or a counted, explained rejection out (no ROS here).

The node calls :func:`localize_frame` for every landmark message; everything
that can go wrong with real input ends as a :class:`FrameOutcome` with a
category (for counters) and a human-readable reason (for diagnostics).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import IciError, InvalidInput
from ici_localizer.intrinsics import OPTIONS
from ici_localizer.motion import MOTION_DOF
from ici_localizer.pose import PoseEstimate, estimate_pose, required_landmarks


@dataclass(frozen=True)
class LocalizerSettings:
    motion: str = 'general'
    unknown_intrinsics: str = 'fx fy u0 v0'
    principal_point: tuple[float, float] | None = None
    ransac_threshold_px: float | None = None
    min_landmarks: int = 6
    planar_height: float = 0.0

    def validate(self) -> LocalizerSettings:
        """Raise ValueError naming the first inconsistent setting."""
        if self.motion not in MOTION_DOF:
            raise InvalidInput(f'motion must be one of {sorted(MOTION_DOF)}, got {self.motion!r}')
        if self.unknown_intrinsics not in OPTIONS:
            raise InvalidInput(f'unknown_intrinsics must be one of {list(OPTIONS)}, got {self.unknown_intrinsics!r}')
        if (self.unknown_intrinsics == 'f') != (self.principal_point is not None):
            raise InvalidInput("principal_point is required exactly when unknown_intrinsics is 'f'")
        if self.ransac_threshold_px is not None and not self.ransac_threshold_px > 0:
            raise InvalidInput('ransac_threshold_px must be positive (or unset)')
        needed = required_landmarks(self.motion, self.unknown_intrinsics)
        if self.min_landmarks < needed:
            raise InvalidInput(
                f'min_landmarks {self.min_landmarks} is below the {needed} that motion {self.motion!r} with '
                f'unknown intrinsics {self.unknown_intrinsics!r} needs',
            )
        return self


@dataclass(frozen=True)
class FrameOutcome:
    estimate: PoseEstimate | None
    # 'pose' or why not: 'layout', 'no_map', 'duplicate_ids', 'too_few_landmarks', or the solver's
    # verdict by exception type: 'invalid_input', 'degenerate', 'no_solution'
    category: str
    reason: str
    known: int = 0
    unknown: int = 0
    dropped_non_finite: int = 0


@dataclass
class LocalizerStats:
    frames: int = 0
    poses: int = 0
    unknown_ids: int = 0
    non_finite_pixels: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    last_reason: str = ''

    def record(self, outcome: FrameOutcome) -> None:
        self.frames += 1
        self.unknown_ids += outcome.unknown
        self.non_finite_pixels += outcome.dropped_non_finite
        if outcome.estimate is not None:
            self.poses += 1
        else:
            self.rejected[outcome.category] += 1
            self.last_reason = outcome.reason


def rejected(category: str, reason: str, **counts: int) -> FrameOutcome:
    return FrameOutcome(None, category, reason, **counts)


def localize_frame(
    ids: NDArray[np.uint32],
    pixels: NDArray[np.float64],
    landmark_map,
    settings: LocalizerSettings,
    rng: np.random.Generator | None = None,
) -> FrameOutcome:
    """Pose of one frame of observations against a :class:`~ici_msgs_shim.LandmarkMap`."""
    if landmark_map is None:
        return rejected('no_map', 'no landmark map yet')
    unique, counts = np.unique(ids, return_counts=True)
    if np.any(counts > 1):
        return rejected('duplicate_ids', f'duplicate landmark ids in one frame: {unique[counts > 1][:10].tolist()}')
    finite = np.all(np.isfinite(pixels), axis=1)
    ids, pixels = ids[finite], pixels[finite]
    dropped = int((~finite).sum())
    known, points = landmark_map.lookup(ids)
    n_known, n_unknown = int(known.sum()), int((~known).sum())
    if n_known < settings.min_landmarks:
        return rejected(
            'too_few_landmarks', f'{n_known} known landmarks, need {settings.min_landmarks}',
            known=n_known, unknown=n_unknown, dropped_non_finite=dropped,
        )
    try:
        estimate = estimate_pose(
            points, pixels[known],
            motion=settings.motion, unknown_intrinsics=settings.unknown_intrinsics,
            principal_point=settings.principal_point, ransac_threshold_px=settings.ransac_threshold_px,
            rng=rng, planar_height=settings.planar_height,
        )
    except IciError as exc:  # only the solver's own verdicts; any other exception is a bug and propagates
        return rejected(exc.kind, str(exc), known=n_known, unknown=n_unknown, dropped_non_finite=dropped)
    return FrameOutcome(estimate, 'pose', '', known=n_known, unknown=n_unknown, dropped_non_finite=dropped)
