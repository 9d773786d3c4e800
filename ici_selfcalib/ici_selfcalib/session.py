"""A running self-calibration: keyframes from a stream of frames, recalibrated as they come.

ROS-free; the node feeds it. :class:`TrackSession` takes tracked points
(id -> pixel), :class:`ImageSession` takes images and tracks features itself
(SIFT or ORB, matched with a ratio test between keyframes and chained into
tracks). A frame becomes a keyframe when it shares enough tracks (matches)
with the last keyframe and they have moved far enough (parallax); the last
``window`` keyframes are kept. After each new keyframe the camera can be
recalibrated from them; the result is accepted only if it is well
conditioned (every relative standard deviation below ``max_relative_std``),
otherwise the reason is kept for diagnostics.

``assess`` is pure (it reads a snapshot of keyframes), so a node can run it
off the executor thread and ``record`` the outcome afterwards; ``generation``
changes on ``reset`` so that a calibration of the old lens is discarded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ici_geometry.errors import IciError, InvalidInput
from ici_selfcalib.calibration import Calibration
from ici_selfcalib.images import build_tracks, detect, gray_image, match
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
    max_focal_variation: float | None = 0.02  # constant intrinsics refuted beyond this (see bundle.focal_variation)
    max_tracks_per_frame: int = 2000  # more are subsampled (the same tracks in every frame): memory stays bounded


def track_hash(ids: np.ndarray) -> np.ndarray:
    """A fixed pseudo-random rank of track ids (Knuth's multiplicative hash, 32 bits).

    Keeping the tracks of smallest hash keeps the same tracks in every frame
    that has them, so a subsample still links the keyframes, and spreads the
    kept ones over the image however a tracker numbers its tracks.
    """
    return (np.asarray(ids, dtype=np.uint64) * np.uint64(2654435761)) & np.uint64(0xFFFFFFFF)


@dataclass
class TrackSession:
    settings: SessionSettings
    keyframes: list[dict[int, tuple[float, float]]] = field(default_factory=list)
    stamps: list[int] = field(default_factory=list)
    frames_seen: int = 0
    calibrations: int = 0
    last: Calibration | None = None
    last_reason: str = 'no keyframes yet'
    calibrated_keyframes: int = 0  # keyframes behind ``last``
    generation: int = 0

    def reset(self) -> None:
        self.keyframes.clear()
        self.stamps.clear()
        self.last, self.last_reason, self.calibrated_keyframes = None, 'reset: no keyframes yet', 0
        self.generation += 1

    def add_frame(self, stamp_ns: int, ids: np.ndarray, pixels: np.ndarray) -> bool:
        """True if the frame became a keyframe."""
        self.frames_seen += 1
        finite = np.all(np.isfinite(pixels), axis=1)
        ids, pixels = np.asarray(ids)[finite], np.asarray(pixels)[finite]
        if len(ids) > self.settings.max_tracks_per_frame:
            keep = np.argsort(track_hash(ids), kind='stable')[: self.settings.max_tracks_per_frame]
            ids, pixels = ids[keep], pixels[keep]
        frame = {int(i): (float(u), float(v)) for i, (u, v) in zip(ids, pixels)}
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
        frames = list(self.keyframes)
        return self.record(frames, *self.assess(frames))

    def assess(self, frames: list[dict[int, tuple[float, float]]]) -> tuple[Calibration | None, str]:
        """Calibrate from ``frames``: (calibration, '') if trustworthy, else (None, why not). No state changes."""
        if len(frames) < 3:
            return None, f'{len(frames)} keyframes; self-calibration needs 3'
        try:
            calibration = calibrate_from_tracks(
                frames, self.settings.image_size, refine=self.settings.refine, skew=self.settings.skew,
                max_focal_variation=self.settings.max_focal_variation,
            )
        except IciError as exc:  # refused with a reason (degenerate, too little data, ...)
            return None, str(exc)
        relative = {k: calibration.std[k] / max(abs(getattr(calibration, k)), 1.0) for k in ('fx', 'fy')}
        relative.update({k: calibration.std[k] / max(self.settings.image_size) for k in ('u0', 'v0')})
        worst = max(relative, key=relative.get)
        if not relative[worst] <= self.settings.max_relative_std:
            return None, (f'ill-conditioned: std of {worst} is {100 * relative[worst]:.1f}% '
                          f'(limit {100 * self.settings.max_relative_std:.0f}%)')
        return calibration, ''

    def record(self, frames, calibration: Calibration | None, reason: str) -> Calibration | None:
        if len(frames) >= 3:
            self.calibrations += 1
        if calibration is None:
            self.last_reason = reason
            return None
        self.last, self.last_reason, self.calibrated_keyframes = calibration, '', len(frames)
        return calibration


@dataclass
class ImageSession(TrackSession):
    """Keyframes from images: features detected per image, matched to the last keyframe to decide.

    On a new keyframe its features are matched with every keyframe in the
    window (mutual nearest neighbours passing Lowe's ratio test) and the
    window's matches are chained into tracks, so ``keyframes`` holds the same
    id -> pixel frames as a :class:`TrackSession`.
    """

    features: str = 'sift'
    max_features: int = 4000
    ratio: float = 0.8
    _features: list = field(default_factory=list)  # (points, descriptors, serial) per keyframe
    _matches: dict = field(default_factory=dict)  # (serial_i, serial_j) -> [(feature_i, feature_j)]
    _serial: int = 0

    def reset(self) -> None:
        super().reset()
        self._features.clear()
        self._matches.clear()

    def add_image(self, stamp_ns: int, pixels: np.ndarray) -> bool:
        """True if the image became a keyframe. ``pixels``: (H, W) grey or (H, W, 3) BGR uint8."""
        return self.add_features(stamp_ns, *self.detect_features(pixels))

    def detect_features(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Features of one image (the slow part: reads only settings, so it can run off any lock)."""
        gray = gray_image(pixels)
        if gray.shape[::-1] != tuple(self.settings.image_size):
            raise InvalidInput(f'image is {gray.shape[1]}x{gray.shape[0]}, the session is for '
                               f'{self.settings.image_size[0]}x{self.settings.image_size[1]}')
        return detect(gray, self.features, self.max_features)

    def add_features(self, stamp_ns: int, points: np.ndarray, descriptors: np.ndarray) -> bool:
        """True if the image with these features became a keyframe (matched to the window)."""
        self.frames_seen += 1
        if len(points) < self.settings.min_common_tracks:
            self.last_reason = f'{len(points)} features in the latest image (< {self.settings.min_common_tracks})'
            return False
        if self._features:
            last_points, last_descriptors, _ = self._features[-1]
            pairs = match(last_descriptors, descriptors, self.features, self.ratio)
            if len(pairs) < self.settings.min_common_tracks:
                return False
            i, j = np.array(pairs).T
            if np.median(np.linalg.norm(points[j] - last_points[i], axis=1)) < self.settings.keyframe_parallax_px:
                return False
        serial, self._serial = self._serial, self._serial + 1
        for other_points, other_descriptors, other in self._features:
            self._matches[(other, serial)] = match(other_descriptors, descriptors, self.features, self.ratio)
        self._features.append((points, descriptors, serial))
        del self._features[: -self.settings.window]
        kept = {f[2]: position for position, f in enumerate(self._features)}
        self._matches = {pair: m for pair, m in self._matches.items() if pair[0] in kept and pair[1] in kept}
        self.keyframes[:] = build_tracks([f[0] for f in self._features],
                                         {(kept[a], kept[b]): m for (a, b), m in self._matches.items()})
        self.stamps.append(int(stamp_ns))
        del self.stamps[: -self.settings.window]
        return True
