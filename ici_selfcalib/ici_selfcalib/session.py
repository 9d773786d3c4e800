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

Constant intrinsics are tested twice. Within a window, the bundle adjustment
frees each keyframe's focal length (:func:`ici_selfcalib.bundle.focal_variation`).
Across the session, ``record`` compares each accepted calibration with those
accepted before it (:class:`SessionConstancy`): a window of a slowly zooming
camera can pass the first test, its calibration fitting the window's average
focal length, yet disagree with an earlier window's. Then the intrinsics are
not constant over the session, the served calibration is withdrawn, and a new
one is served only after ``reset`` or once calibrations from four disjoint
windows of keyframes agree again: a lens that changed and then held still. A
zoom drifts instead, and over four windows it drifts beyond the test (the
walk bag: about 1.7 % a window). A window that cannot calibrate the camera
(a critical motion, say) is still tested against the calibration being served
(:mod:`ici_selfcalib.verify`), so a served calibration does not outlive the
camera it describes because later motions happen to be critical.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ici_geometry.errors import IciError, InvalidInput, Refuted
from ici_geometry.least_squares import chi_square_quantile
from ici_selfcalib.bundle import CONSTANCY_SIGNIFICANCE
from ici_selfcalib.calibration import Calibration
from ici_selfcalib.images import build_tracks, detect, gray_image, match
from ici_selfcalib.incremental import StartUnusable, WarmStart, extend_calibration
from ici_selfcalib.tracks import SelfCalibrationOptions, calibrate_from_tracks
from ici_selfcalib.verify import served_evidence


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


INTRINSICS = ('fx', 'fy', 'u0', 'v0')
CONSTANCY_LIMIT = chi_square_quantile(1.0 - CONSTANCY_SIGNIFICANCE, len(INTRINSICS))


@dataclass(frozen=True)
class WindowCalibration:
    """An accepted calibration and the stamps of the first and last keyframe behind it."""

    calibration: Calibration
    first_ns: int
    last_ns: int

    def describe(self) -> str:
        c = self.calibration
        return f'fx {c.fx:.1f} +- {c.std["fx"]:.1f}, fy {c.fy:.1f} +- {c.std["fy"]:.1f} px (keyframes {self.first_ns}-{self.last_ns} ns)'


def disagreement(a: Calibration, b: Calibration, max_focal_variation: float) -> float | None:
    """The chi-square (4 dof) of two calibrations' difference if it refutes one camera, else None.

    Refuted when it exceeds its 1 - CONSTANCY_SIGNIFICANCE quantile and a focal length differs by
    more than ``max_focal_variation`` (relative): the stds of real calibrations are somewhat
    optimistic, so a difference must be both improbable and large, as in the window's own test. The
    variances are summed as if the two were independent; overlapping windows share data and
    correlate positively, so the true variance is smaller and the test errs towards accepting.
    """
    chi_square = sum((getattr(a, k) - getattr(b, k)) ** 2 / max(a.std[k] ** 2 + b.std[k] ** 2, 1e-24) for k in INTRINSICS)
    relative = max(abs(a.fx / b.fx - 1.0), abs(a.fy / b.fy - 1.0))
    return chi_square if chi_square > CONSTANCY_LIMIT and relative > max_focal_variation else None


@dataclass
class SessionConstancy:
    """Whether the calibrations accepted over a session describe one camera (module docstring).

    Each accepted calibration is compared with two since the start or the last change: the
    first (``anchor``: a slow drift builds up against it) and the latest of the chain of
    windows that follow one another without sharing a keyframe (``chain``: a step shows at
    once). Two tests per window keep the false-alarm rate of a constant camera near twice
    CONSTANCY_SIGNIFICANCE per window. ``settled``: the calibrations may be served (before
    any change, or once the chain after one is ``CONFIRMING_WINDOWS`` long).
    """

    anchor: WindowCalibration | None = None
    chain: WindowCalibration | None = None
    disjoint: int = 0  # windows in the chain
    settled: bool = True
    changes: int = 0
    CONFIRMING_WINDOWS = 4

    def summary(self) -> str:
        """Why nothing is served while unsettled."""
        return (f'intrinsics not constant over the session ({self.changes} change(s): a zoom, a focus or a lens change); '
                f'no calibration until {self.CONFIRMING_WINDOWS} disjoint windows of keyframes agree (or ~/reset)')

    def refuted(self) -> None:
        """A window's own test refuted constant intrinsics: what agreed before no longer stands."""
        self.anchor, self.chain, self.disjoint = None, None, 0
        self.settled, self.changes = False, self.changes + 1

    def admit(self, window: WindowCalibration, max_focal_variation: float | None) -> str:
        """'' if ``window`` may be served; otherwise why not (None: no limit on the variation). Updates the state."""
        for earlier in (self.anchor, self.chain):
            if earlier is None:
                continue
            chi_square = disagreement(window.calibration, earlier.calibration, max_focal_variation or math.inf)
            if chi_square is not None:
                self.refuted()  # the next window starts the chain: this one may be the outlier
                return (f'intrinsics not constant over the session: {earlier.describe()}, then {window.describe()} '
                        f'(chi-square {chi_square:.0f} > {CONSTANCY_LIMIT:.0f}): a zoom, a focus or a lens change; no '
                        f'calibration until {self.CONFIRMING_WINDOWS} disjoint windows of keyframes agree again (or ~/reset)')
        self._add(window)
        if not self.settled and self.disjoint >= self.CONFIRMING_WINDOWS:
            self.settled = True
        if self.settled:
            return ''
        return (f'the intrinsics changed {self.changes} time(s) in this session; {window.describe()} is window '
                f'{self.disjoint} of the {self.CONFIRMING_WINDOWS} disjoint ones that agree to confirm a new lens')

    def _add(self, window: WindowCalibration) -> None:
        if self.anchor is None:
            self.anchor = window
        if self.chain is None or window.first_ns > self.chain.last_ns:
            self.chain, self.disjoint = window, self.disjoint + 1


@dataclass(frozen=True)
class Assessment:
    """A window's calibration if trustworthy, else why not (``refuted``: its data refute constant intrinsics).

    ``solve``: how it was computed ('incremental': from the last reconstruction; 'full', with why when an
    incremental one was tried first); ``seconds``: how long it took.
    """

    calibration: Calibration | None
    reason: str
    refuted: bool = False
    solve: str = ''
    seconds: float = 0.0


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
    calibrated_until_ns: int = 0  # stamp of the last keyframe behind ``last``
    # windows since ``last`` that could neither calibrate nor refute it: its support is that old (a planar
    # robot's windows are all like that, a zoom's are too once its motion turns near-critical)
    unconfirmed_windows: int = 0
    generation: int = 0
    constancy: SessionConstancy = field(default_factory=SessionConstancy)
    warm: WarmStart | None = None  # the served calibration's reconstruction, for the next window to extend
    solves: dict[str, int] = field(default_factory=lambda: {'full': 0, 'incremental': 0})
    last_solve: str = ''  # how the latest window was solved, and why a full solve if one was needed
    last_solve_s: float = 0.0

    def reset(self) -> None:
        self.keyframes.clear()
        self.stamps.clear()
        self.last, self.last_reason, self.calibrated_keyframes = None, 'reset: no keyframes yet', 0
        self.constancy = SessionConstancy()
        self.warm = None
        self.generation += 1

    def update_settings(self, **changes: Any) -> None:
        """New limits for the next assessment; a new ``max_focal_variation`` also starts the session's
        constancy test afresh (its verdicts were by the old limit)."""
        if 'max_focal_variation' in changes and changes['max_focal_variation'] != self.settings.max_focal_variation:
            self.constancy = SessionConstancy()
        self.settings = replace(self.settings, **changes)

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
        frames, stamps = list(self.keyframes), list(self.stamps)
        return self.record(frames, self.assess(frames, self.last, warm=self.warm, stamps=stamps), stamps=stamps)

    def assess(self, frames: list[dict[int, tuple[float, float]]], served: Calibration | None = None, *,
               warm: WarmStart | None = None, stamps: Sequence[int] | None = None) -> Assessment:
        """Calibrate from ``frames``: the calibration if trustworthy, else why not. No state changes.

        ``served``: the calibration being served (``last``, snapshotted with the frames). A window that
        cannot calibrate the camera itself is still tested against it (:mod:`ici_selfcalib.verify`):
        data that refute it withdraw it, as a refuting window does. ``warm`` (``warm`` of the session)
        and the frames' ``stamps``: the window is first solved by extending the served calibration's
        reconstruction (:mod:`ici_selfcalib.incremental`), and fully only where that cannot be done.
        """
        if len(frames) < 3:
            return Assessment(None, f'{len(frames)} keyframes; self-calibration needs 3')
        began = time.perf_counter()
        assessment, solve = self._solve(frames, served, warm, stamps)
        return replace(assessment, solve=solve, seconds=time.perf_counter() - began)

    def _solve(self, frames, served: Calibration | None, warm: WarmStart | None,
               stamps: Sequence[int] | None) -> tuple[Assessment, str]:
        """:meth:`assess`'s outcome and how the window was solved ('incremental', or 'full' and why)."""
        options = SelfCalibrationOptions(refine=self.settings.refine, skew=self.settings.skew,
                                         max_focal_variation=self.settings.max_focal_variation)
        solve = 'full'
        try:
            calibration = None
            if warm is not None and stamps is not None and options.refine:
                try:
                    calibration = extend_calibration(warm, frames, stamps, self.settings.image_size,
                                                     max_focal_variation=options.max_focal_variation)
                    solve = 'incremental'
                except StartUnusable as exc:
                    solve = f'full ({exc})'
            if calibration is None:
                calibration = calibrate_from_tracks(frames, self.settings.image_size, options=options)
        except Refuted as exc:
            return Assessment(None, str(exc), refuted=True), solve
        except IciError as exc:  # refused with a reason (degenerate, too little data, ...)
            return self._against_served(Assessment(None, str(exc)), served, frames, options), solve
        relative = {k: calibration.std[k] / max(abs(getattr(calibration, k)), 1.0) for k in ('fx', 'fy')}
        relative.update({k: calibration.std[k] / max(self.settings.image_size) for k in ('u0', 'v0')})
        worst = max(relative, key=relative.get)
        if not relative[worst] <= self.settings.max_relative_std:
            return self._against_served(Assessment(None, f'ill-conditioned: std of {worst} is {100 * relative[worst]:.1f}% '
                                                         f'(limit {100 * self.settings.max_relative_std:.0f}%)'),
                                        served, frames, options), solve
        return Assessment(calibration, ''), solve

    def _against_served(self, assessment: Assessment, served: Calibration | None, frames, options) -> Assessment:
        """``assessment`` (a window with no calibration to serve), refuted if its data refute ``served``."""
        if served is None:
            return assessment
        evidence = served_evidence(served, frames, self.settings.max_focal_variation, options)
        if evidence is None or not evidence.refutes:
            return assessment
        return Assessment(None, f'intrinsics not constant over the session: the served fx {served.fx:.1f} fy {served.fy:.1f} '
                                f'px, then a window that cannot calibrate the camera itself ({assessment.reason}) but '
                                f'refutes it: {evidence.describe()}: a zoom, a focus or a lens change', refuted=True)

    def record(self, frames, assessment: Assessment, *, stamps: list[int]) -> Calibration | None:
        """Take the outcome of :meth:`assess` on ``frames`` (keyframes stamped ``stamps``); the calibration
        to serve, or None: ``last_reason`` says why, and ``last`` is None if the served one is withdrawn."""
        if len(frames) >= 3:
            self.calibrations += 1
        if assessment.solve:
            self.solves['incremental' if assessment.solve == 'incremental' else 'full'] += 1
            self.last_solve, self.last_solve_s = assessment.solve, assessment.seconds
        calibration = assessment.calibration
        # only a served calibration starts the next window: anything else is solved afresh
        self.warm = None if calibration is None else WarmStart.after(
            calibration, stamps, self.warm if assessment.solve == 'incremental' else None)
        if assessment.refuted:  # a window that is not one camera: the session is not either
            self.constancy.refuted()
            self.last, self.last_reason, self.calibrated_keyframes = None, assessment.reason, 0
            return None
        if calibration is None:
            self.unconfirmed_windows += self.last is not None and len(frames) >= 3
            self.last_reason = assessment.reason if self.constancy.settled else \
                f'{self.constancy.summary()}; latest window: {assessment.reason}'
            return None
        refusal = self.constancy.admit(WindowCalibration(calibration, stamps[0], stamps[-1]), self.settings.max_focal_variation)
        if refusal:
            self.last, self.last_reason, self.calibrated_keyframes, self.warm = None, refusal, 0, None
            return None
        self.last, self.last_reason, self.calibrated_keyframes = calibration, '', len(frames)
        self.calibrated_until_ns, self.unconfirmed_windows = int(stamps[-1]), 0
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
        # tracks named by their first feature, so that a point keeps its id as keyframes come and go (the
        # incremental solve finds it again by its id)
        self.keyframes[:] = build_tracks([f[0] for f in self._features],
                                         {(kept[a], kept[b]): m for (a, b), m in self._matches.items()},
                                         image_ids=[f[2] for f in self._features])
        self.stamps.append(int(stamp_ns))
        del self.stamps[: -self.settings.window]
        return True
