"""Seeded synthetic scenes: a camera moving through a landmark field while it zooms.

Everything here is deterministic given the seed, so a bag written from a scene
can be regenerated with the same meaning, and a test can rebuild the truth.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ici_geometry.camera import Camera, Intrinsics, project
from ici_geometry.distortion import Distortion
from ici_geometry.errors import InvalidInput
from ici_geometry.rotations import look_at


@dataclass(frozen=True)
class SceneFrame:
    """One image: the true pose and intrinsics, and what a tracker reports."""

    stamp_ns: int
    R: NDArray[np.float64]  # world to camera
    t: NDArray[np.float64]
    intrinsics: Intrinsics
    ids: NDArray[np.uint32]  # landmarks in view, ascending
    pixels: NDArray[np.float64]  # (len(ids), 2), noisy
    true_pixels: NDArray[np.float64]  # (len(ids), 2), noise-free
    distortion: Distortion | None = None  # the lens the pixels were seen through (None: an ideal pinhole)

    @property
    def camera_center(self) -> NDArray[np.float64]:
        return -self.R.T @ self.t


@dataclass(frozen=True)
class SyntheticSequence:
    landmark_ids: NDArray[np.uint32]
    landmarks: NDArray[np.float64]  # (n, 3) in the map frame, metres
    frames: tuple[SceneFrame, ...]
    image_size: tuple[int, int]  # (width, height)
    noise_px: float
    seed: int


def visible_observations(
    intrinsics: Intrinsics,
    R: NDArray[np.float64],  # noqa: N803
    t: NDArray[np.float64],
    points: NDArray[np.float64],
    image_size: tuple[int, int],
    min_depth: float = 0.1,
    distortion: Distortion | None = None,
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Mask of points in front of the camera and inside the image, and all their pixels.

    The image spans [-0.5, w - 0.5) x [-0.5, h - 0.5): pixel centres are integers. Through a
    lens (``distortion``) a point is seen only within the lens model's valid radius.
    """
    points_camera = np.asarray(points, float).reshape(-1, 3) @ np.asarray(R, float).T + np.reshape(t, (1, 3))
    depth = points_camera[:, 2]
    valid = depth > min_depth
    if distortion is None or distortion.is_identity:
        pixels, _ = project(intrinsics.K, R, t, points)
    else:
        with np.errstate(divide='ignore', invalid='ignore'):
            pixels = Camera(intrinsics, distortion).project(points_camera)
            valid &= np.hypot(points_camera[:, 0], points_camera[:, 1]) / depth < distortion.max_radius()
    width, height = image_size
    inside = (
        valid
        & (pixels[:, 0] >= -0.5)
        & (pixels[:, 0] < width - 0.5)
        & (pixels[:, 1] >= -0.5)
        & (pixels[:, 1] < height - 0.5)
    )
    return inside, pixels


def zoom_sequence(
    *,
    seed: int = 0,
    n_frames: int = 60,
    n_landmarks: int = 300,
    noise_px: float = 0.5,
    rate_hz: float = 10.0,
    image_size: tuple[int, int] = (640, 480),
    focal_range: tuple[float, float] = (600.0, 1100.0),
    aspect: float = 1.03,
    focus_jitter: float = 0.004,
    principal_drift_px: float = 6.0,
    start_ns: int = 1_700_000_000_000_000_000,
    lens: Distortion | Callable[[float], Distortion] | None = None,
    principal_jitter_px: float = 0.5,
    focal_profile: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
) -> SyntheticSequence:
    """A camera orbiting a landmark field while zooming, with focus breathing.

    * Landmarks: uniform in an 8 x 6 x 4 m box centred 10 m ahead of the start
      (map frame per REP 103: x forward, y left, z up), with sorted random
      32-bit ids, as a tracker would assign them.
    * Motion: the camera sweeps 50 degrees of arc around the field at 9-12 m,
      rising 1.5 m, looking at a point that wanders around the field centre.
    * Intrinsics, new every frame, zero skew: a geometric zoom ramp over
      ``focal_range``, multiplied by 1 + N(0, focus_jitter) (focus breathing);
      fy = aspect * fx; the principal point drifts linearly by
      ``principal_drift_px`` along the zoom and jitters by ``principal_jitter_px``
      (with the jitters, drift and zoom at zero the intrinsics are constant); ``focal_profile`` maps the
      sequence's progress s in [0, 1] to fx instead (e.g. hold, zoom, hold).
    * Observations: landmarks in view, with i.i.d. Gaussian pixel noise of
      ``noise_px`` on u and v, through ``lens`` if given: a fixed distortion, or one
      of the frame's focal length (:func:`zoom_lens`: a zoom lens).
    """
    if n_frames < 1 or n_landmarks < 1:
        raise InvalidInput('need at least one frame and one landmark')
    if noise_px < 0 or rate_hz <= 0:
        raise InvalidInput('noise_px must be >= 0 and rate_hz > 0')
    rng = np.random.default_rng(seed)
    width, height = image_size

    centre = np.array([10.0, 0.0, 1.0])
    landmarks = centre + rng.uniform([-4.0, -3.0, -2.0], [4.0, 3.0, 2.0], size=(n_landmarks, 3))
    landmark_ids = np.sort(rng.choice(2**32, size=n_landmarks, replace=False)).astype(np.uint32)

    s = np.linspace(0.0, 1.0, n_frames)
    azimuth = np.radians(-25.0 + 50.0 * s)
    radius = 12.0 - 3.0 * s
    focal = focal_range[0] * (focal_range[1] / focal_range[0]) ** s if focal_profile is None else focal_profile(s)
    frames = []
    for k in range(n_frames):
        position = centre + np.array(
            [-radius[k] * np.cos(azimuth[k]), radius[k] * np.sin(azimuth[k]), 0.5 + 1.5 * s[k]],
        )
        target = centre + rng.normal(0.0, 0.3, size=3)
        R = look_at(position, target)
        t = -R @ position
        fx = focal[k] * (1.0 + rng.normal(0.0, focus_jitter))
        intrinsics = Intrinsics(
            fx=float(fx),
            fy=float(aspect * fx),
            u0=float((width - 1) / 2.0 + principal_drift_px * s[k] + rng.normal(0.0, principal_jitter_px)),
            v0=float((height - 1) / 2.0 - 0.5 * principal_drift_px * s[k] + rng.normal(0.0, principal_jitter_px)),
        )
        distortion = lens(intrinsics.fx) if callable(lens) else lens
        frames.append(observed_frame(start_ns + round(k * 1e9 / rate_hz), R, t, intrinsics, landmark_ids, landmarks,
                                     image_size, noise_px, rng, distortion=distortion))
    return SyntheticSequence(
        landmark_ids=landmark_ids,
        landmarks=landmarks,
        frames=tuple(frames),
        image_size=(width, height),
        noise_px=noise_px,
        seed=seed,
    )


def observed_frame(stamp_ns: int, R: NDArray[np.float64], t: NDArray[np.float64], intrinsics: Intrinsics,  # noqa: N803
                   landmark_ids: NDArray[np.uint32], landmarks: NDArray[np.float64], image_size: tuple[int, int],
                   noise_px: float, rng: np.random.Generator, keep: NDArray[np.bool_] | None = None,
                   distortion: Distortion | None = None) -> SceneFrame:
    """What a tracker reports of ``landmarks`` (those in view, and ``keep``), with Gaussian pixel noise,
    through the lens ``distortion`` if given."""
    inside, pixels = visible_observations(intrinsics, R, t, landmarks, image_size, distortion=distortion)
    if keep is not None:
        inside &= keep
    true_pixels = pixels[inside]
    return SceneFrame(stamp_ns=stamp_ns, R=R, t=t, intrinsics=intrinsics, ids=landmark_ids[inside],
                      pixels=true_pixels + rng.normal(0.0, noise_px, size=true_pixels.shape), true_pixels=true_pixels,
                      distortion=distortion)


def hold_zoom_hold(focal_range: tuple[float, float], hold_fraction: float = 1.0 / 3.0):
    """A ``focal_profile`` for :func:`zoom_sequence`: fx holds at ``focal_range[0]`` for the first
    ``hold_fraction`` of the sequence, zooms geometrically to ``focal_range[1]``, and holds there for the
    last ``hold_fraction`` (600 to 1100 px over the middle 30 of 90 frames: 2 % a frame)."""
    if not 0.0 < hold_fraction < 0.5:
        raise InvalidInput(f'hold_fraction must be in (0, 0.5), got {hold_fraction}')
    low, high = focal_range

    def profile(s: NDArray[np.float64]) -> NDArray[np.float64]:
        k = np.arange(len(s))
        first, last = round(hold_fraction * len(s)), len(s) - 1 - round(hold_fraction * len(s))
        progress = np.clip((k - first + 1) / max(last - first + 1, 1), 0.0, 1.0)
        return low * (high / low) ** progress

    return profile


def zoom_lens(focal_px: float, focal_range: tuple[float, float], k1_range: tuple[float, float] = (-0.25, -0.02),
              k2_per_k1_squared: float = 1.1) -> Distortion:
    """A zoom lens's distortion at ``focal_px``: barrel at the wide end, nearly none at the long end.

    k1 goes linearly in log focal length over ``k1_range`` (a zoom lens's radial distortion falls as
    it zooms in, typically from -0.2..-0.3 to near zero), and k2 = ``k2_per_k1_squared`` k1^2, as real
    lenses pair them: a positive k2 tempering a negative k1 (chessboard_right: -0.28 with +0.10,
    EuRoC: -0.28 with +0.07, ratios 1.3 and 0.9).
    """
    s = float(np.clip(np.log(focal_px / focal_range[0]) / np.log(focal_range[1] / focal_range[0]), 0.0, 1.0))
    k1 = k1_range[0] + s * (k1_range[1] - k1_range[0])
    return Distortion('plumb_bob', (k1, k2_per_k1_squared * k1 * k1))


@dataclass(frozen=True)
class WalkSequence(SyntheticSequence):
    """A walk whose map covers only its start: ``mapped`` marks the landmarks a survey gave."""

    mapped: NDArray[np.bool_] = None  # type: ignore[assignment]


def walk_sequence(
    *,
    seed: int = 0,
    n_frames: int = 300,
    n_landmarks: int = 900,
    noise_px: float = 0.5,
    rate_hz: float = 10.0,
    image_size: tuple[int, int] = (640, 480),
    focal_range: tuple[float, float] = (450.0, 700.0),
    length_m: float = 30.0,
    mapped_until_m: float = 10.0,
    max_depth_m: float = 20.0,
    start_ns: int = 1_700_000_000_000_000_000,
    focus_breathing: float = 0.004,
    principal_jitter_px: float = 0.5,
) -> WalkSequence:
    """A camera carried down a street, looking at its left facade while it zooms; the map covers the start.

    * Landmarks: on a facade along x from -5 to ``length_m`` + 15 m (map frame per REP 103: x
      forward, y left, z up), 6 m to the left of the walk with 2 m of relief, 0-6 m high; sorted
      random 32-bit ids. ``mapped``: those with x < ``mapped_until_m`` - a survey of the start only.
    * Motion: the camera walks ``length_m`` along x at 1.5 m height (0.1 m per frame at the
      defaults), weaving 0.5 m towards the facade and back, and looks at it, panning +-30 deg
      about the facade's normal and tilting a little.
    * Intrinsics, new every frame, zero skew: a zoom ramp over ``focal_range`` with ``focus_breathing``
      (0.4 %), fy = 1.02 fx, the principal point jittering by ``principal_jitter_px`` (0.5 px). A still
      lens: one focal length in ``focal_range`` and both zero.
    * Observations: landmarks in view closer than ``max_depth_m``, with Gaussian pixel noise
      ``noise_px``.
    """
    if n_frames < 2 or n_landmarks < 10:
        raise InvalidInput('need at least two frames and ten landmarks')
    if noise_px < 0 or rate_hz <= 0:
        raise InvalidInput('noise_px must be >= 0 and rate_hz > 0')
    rng = np.random.default_rng(seed)
    width, height = image_size
    landmarks = np.column_stack([
        rng.uniform(-5.0, length_m + 15.0, n_landmarks),
        6.0 + rng.uniform(0.0, 2.0, n_landmarks),
        rng.uniform(0.0, 6.0, n_landmarks),
    ])
    landmark_ids = np.sort(rng.choice(2**32, size=n_landmarks, replace=False)).astype(np.uint32)
    s = np.linspace(0.0, 1.0, n_frames)
    focal = focal_range[0] * (focal_range[1] / focal_range[0]) ** s
    frames = []
    for k in range(n_frames):
        position = np.array([length_m * s[k], 0.5 * np.sin(2 * np.pi * 3 * s[k]), 1.5])
        pan = np.radians(30.0) * np.sin(2 * np.pi * 4 * s[k] + 0.5)
        target = position + np.array([8.0 * np.sin(pan), 8.0 * np.cos(pan), 0.8 * np.sin(2 * np.pi * 5 * s[k])])
        R = look_at(position, target)
        t = -R @ position
        fx = focal[k] * (1.0 + rng.normal(0.0, 1.0) * focus_breathing)  # draws kept in order: the bags stay as they are
        intrinsics = Intrinsics(float(fx), float(1.02 * fx), float((width - 1) / 2.0 + rng.normal(0.0, 1.0) * principal_jitter_px),
                                float((height - 1) / 2.0 + rng.normal(0.0, 1.0) * principal_jitter_px))
        # a tracker loses features beyond max_depth_m
        frames.append(observed_frame(start_ns + round(k * 1e9 / rate_hz), R, t, intrinsics, landmark_ids, landmarks,
                                     image_size, noise_px, rng, keep=(landmarks - position) @ R[2] < max_depth_m))
    return WalkSequence(landmark_ids=landmark_ids, landmarks=landmarks, frames=tuple(frames), image_size=(width, height),
                        noise_px=noise_px, seed=seed, mapped=landmarks[:, 0] < mapped_until_m)


# Lourakis & Deriche, Sec. 7.1: the simulated camera and the three motions of Table 1,
# and Sec. 7.1.3: the two x-translations of Table 2 (singular for classical Kruppa).
KRUPPA_INTRINSICS = Intrinsics(840.0, 770.0, 310.0, 270.0)
KRUPPA_IMAGE_SIZE = (640, 480)
KRUPPA_TABLE_1 = (((320, -215, 170), (0.554, -0.832, 0.028), 8.0),
                  ((550, 755, 125), (0.707, 0.707, 0.035), 9.0),
                  ((650, 655, 150), (-0.667, -0.333, -0.667), 7.5))
KRUPPA_TABLE_2 = (((600, 0, 0), (0.409, 0.818, 0.409), 7.0), ((700, 0, 0), (0.802, 0.267, 0.534), 6.0))


def displacement_sequence(motions, *, chained: bool = True) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """World-to-camera (R, t) of a reference view and of each view after a rigid displacement.

    A displacement (t, axis, angle in degrees) maps the previous camera frame to
    the next, x' = R x + t, so the next view is P' = A [R | t] relative to the
    previous one (the papers' Eq. 4). That is the paper's reading: Sec. 7.1.3
    names its third motion "motion1 followed by motion2". With ``chained=False``
    every displacement starts from the reference view instead (the other
    reading of Table 1, reported beside it in bench/selfcalib.md).
    """
    from ici_geometry.rotations import rotation_from_rotvec

    cameras = [(np.eye(3), np.zeros(3))]
    for t, axis, angle in motions:
        axis = np.asarray(axis, float) / np.linalg.norm(axis)
        R = rotation_from_rotvec(axis * np.radians(angle))
        R_prev, t_prev = cameras[-1] if chained else cameras[0]
        cameras.append((R @ R_prev, R @ t_prev + np.asarray(t, float)))
    return cameras


def kruppa_sequence(
    *,
    seed: int = 0,
    noise_px: float = 1.0,
    n_points: int = 300,
    motions=KRUPPA_TABLE_1,
    intrinsics: Intrinsics = KRUPPA_INTRINSICS,
    image_size: tuple[int, int] = KRUPPA_IMAGE_SIZE,
    rate_hz: float = 1.0,
    start_ns: int = 1_700_000_000_000_000_000,
    chained: bool = True,
    lens: Distortion | None = None,
) -> SyntheticSequence:
    """Sec. 7.1: n random points seen by all views of a displaced camera with constant intrinsics.

    Depths are uniform in [20, 100] focal lengths (the translations of Table 1
    are in the same units, 840 per focal length), the points spread over the
    reference image and kept only if every view sees them (through ``lens``, if given,
    which then bends every pixel: the scene of a real camera).
    """
    rng = np.random.default_rng(seed)
    cameras = displacement_sequence(motions, chained=chained)
    K = intrinsics.K
    world = []
    while len(world) < n_points:
        pixel = rng.uniform([0, 0], image_size)
        X = np.linalg.solve(K, np.array([pixel[0], pixel[1], 1.0])) * rng.uniform(20, 100) * intrinsics.fx
        inside = [visible_observations(intrinsics, R, t, X[None, :], image_size, distortion=lens)[0][0] for R, t in cameras]
        if all(inside):
            world.append(X)
    landmarks = np.array(world)
    ids = np.arange(n_points, dtype=np.uint32)
    frames = []
    for k, (R, t) in enumerate(cameras):
        _, true_pixels = visible_observations(intrinsics, R, t, landmarks, image_size, distortion=lens)
        frames.append(SceneFrame(
            stamp_ns=start_ns + round(k * 1e9 / rate_hz), R=R, t=t, intrinsics=intrinsics, ids=ids,
            pixels=true_pixels + rng.normal(0.0, noise_px, true_pixels.shape), true_pixels=true_pixels, distortion=lens,
        ))
    return SyntheticSequence(ids, landmarks, tuple(frames), image_size, noise_px, seed)
