"""A running self-calibration: keyframes from a stream of tracked frames, recalibrated as they come.

ROS-free; the node feeds it. A frame becomes a keyframe when it shares enough
tracks with the last keyframe and they have moved far enough (parallax); the
last ``window`` keyframes are kept. After each new keyframe the camera is
recalibrated from them; the result is published only if it is well
conditioned (every relative standard deviation below ``max_relative_std``),
otherwise the reason is kept for diagnostics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ici_selfcalib.calibration import Calibration
from ici_selfcalib.tracks import calibrate_from_tracks


@dataclass(frozen=True)
class SessionSettings:
    image_size: tuple[int, int]
    min_common_tracks: int = 30
    keyframe_parallax_px: float = 20.0
    window: int = 12
    max_relative_std: float = 0.05
    refine: bool = True
    skew: bool = False


@dataclass
class TrackSession:
    settings: SessionSettings
    keyframes: list[dict[int, tuple[float, float]]] = field(default_factory=list)
    stamps: list[int] = field(default_factory=list)
    frames_seen: int = 0
    calibrations: int = 0
    last: Calibration | None = None
    last_reason: str = 'no keyframes yet'

    def reset(self) -> None:
        self.keyframes.clear()
        self.stamps.clear()
        self.last, self.last_reason = None, 'reset: no keyframes yet'

    def add_frame(self, stamp_ns: int, ids: np.ndarray, pixels: np.ndarray) -> bool:
        """True if the frame became a keyframe."""
        self.frames_seen += 1
        finite = np.all(np.isfinite(pixels), axis=1)
        frame = {int(i): (float(u), float(v)) for i, (u, v) in zip(ids[finite], pixels[finite])}
        if len(frame) < self.settings.min_common_tracks:
            return False
        if self.keyframes:
            previous = self.keyframes[-1]
            common = [k for k in frame if k in previous]
            if len(common) < self.settings.min_common_tracks:
                return False
            motion = np.median([np.hypot(frame[k][0] - previous[k][0], frame[k][1] - previous[k][1]) for k in common])
            if motion < self.settings.keyframe_parallax_px:
                return False
        self.keyframes.append(frame)
        self.stamps.append(int(stamp_ns))
        del self.keyframes[: -self.settings.window]
        del self.stamps[: -self.settings.window]
        return True

    def calibrate(self) -> Calibration | None:
        """Recalibrate from the keyframes; None (and ``last_reason``) if the result is not trustworthy."""
        if len(self.keyframes) < 3:
            self.last_reason = f'{len(self.keyframes)} keyframes; self-calibration needs 3'
            return None
        try:
            calibration = calibrate_from_tracks(
                self.keyframes, self.settings.image_size, refine=self.settings.refine, skew=self.settings.skew,
            )
        except ValueError as exc:
            self.last_reason = str(exc)
            return None
        self.calibrations += 1
        relative = {k: calibration.std[k] / max(abs(getattr(calibration, k)), 1.0) for k in ('fx', 'fy')}
        relative.update({k: calibration.std[k] / max(self.settings.image_size) for k in ('u0', 'v0')})
        worst = max(relative, key=relative.get)
        if not relative[worst] <= self.settings.max_relative_std:
            self.last_reason = (f'ill-conditioned: std of {worst} is {100 * relative[worst]:.1f}% '
                                f'(limit {100 * self.settings.max_relative_std:.0f}%)')
            return None
        self.last, self.last_reason = calibration, ''
        return calibration
