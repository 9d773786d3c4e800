"""Scenes for structure from known motion: cameras around a box of points, intrinsics varying per view."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ici_geometry import Camera, Intrinsics, look_at, project


@dataclass(frozen=True)
class StructureScene:
    points: dict[int, np.ndarray]  # id -> world point
    poses: list[tuple[np.ndarray, np.ndarray]]  # (R, t), x_cam = R X + t
    intrinsics: list[Intrinsics]
    observations: list[dict[int, np.ndarray]]  # per view: id -> pixel (noisy if sigma > 0)


def structure_scene(rng: np.random.Generator, n_views: int = 4, n_points: int = 12, sigma: float = 0.0,
                    arc_deg: float = 60.0, distance: float = 8.0, general: bool = False,
                    camera: Camera | None = None) -> StructureScene:
    """Points in a 4 m box at the origin; cameras on an arc of ``arc_deg`` at ``distance`` m, looking at it.

    ``general``: cameras instead anywhere within 60 deg of the -z axis at 7-11 m, each looking at a
    point within 1 m of the origin and rolled by up to 30 deg (the paper's Sec. 7.8 "different points
    of view"; an arc of cameras all looking at one centre is close to critical for Sec. 6.2).

    Intrinsics per view as the localizer's benchmark draws them (fx 500-1200, aspect 0.9-1.1, principal
    point within 40 px of the centre of a 640 x 480 image); every point is seen in every view.
    ``camera``: one camera for every view instead, its lens distortion included.
    """
    world = rng.uniform(-2.0, 2.0, (n_points, 3))
    poses, intrinsics, observations = [], [], []
    for angle in np.radians(np.linspace(-arc_deg / 2, arc_deg / 2, n_views)) + rng.normal(0, 0.02, n_views):
        if general:
            polar, azimuth = np.radians(rng.uniform(0, 60)), rng.uniform(0, 2 * np.pi)
            direction = np.array([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), -np.cos(polar)])
            centre = rng.uniform(7.0, 11.0) * direction
            roll = np.radians(rng.uniform(-30, 30))
            R = look_at(centre, rng.normal(0, 0.5, 3), up=(np.sin(roll), -np.cos(roll), 0.0))
        else:
            centre = distance * np.array([np.sin(angle), 0.3 * rng.normal(), -np.cos(angle)])
            R = look_at(centre, rng.normal(0, 0.3, 3), up=(0.0, -1.0, 0.0))
        t = -R @ centre
        fx = rng.uniform(500, 1200)
        K = Intrinsics(fx, fx * rng.uniform(0.9, 1.1), 319.5 + rng.uniform(-40, 40), 239.5 + rng.uniform(-40, 40))
        pixels, depth = project(K.K, R, t, world)
        assert np.all(depth > 0)
        if camera is not None:
            K, pixels = camera.intrinsics, camera.project(world @ R.T + t)
        pixels = pixels + rng.normal(0, sigma, pixels.shape) if sigma else pixels
        poses.append((R, t))
        intrinsics.append(K)
        observations.append({i: pixels[i] for i in range(n_points)})
    return StructureScene({i: world[i] for i in range(n_points)}, poses, intrinsics, observations)


def similarity_alignment(estimated: np.ndarray, true: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The best similarity from ``estimated`` to ``true`` points (Umeyama): (scale, rotation, per-point error vectors),
    each about the centroids: scale * R (estimated - mean) - (true - mean)."""
    e, t = estimated - estimated.mean(axis=0), true - true.mean(axis=0)
    u, s, vt = np.linalg.svd(t.T @ e)
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = u @ d @ vt
    scale = float(np.trace(np.diag(s) @ d) / np.sum(e**2))
    return scale, rotation, scale * e @ rotation.T - t


def similarity_error(estimated: np.ndarray, true: np.ndarray) -> float:
    """Largest point error after the best similarity (Umeyama), relative to the scene's extent."""
    _, _, errors = similarity_alignment(estimated, true)
    return float(np.abs(errors).max() / np.abs(true - true.mean(axis=0)).max())


def orbit_scene(rng: np.random.Generator, n_views: int = 12, n_points: int = 80, sigma: float = 0.0,
                arc_deg: float = 200.0, max_tilt_deg: float = 35.0, general: bool = False) -> StructureScene:
    """Issue 24's recorded motions: cameras 6.5-7.5 m from a 3 m object, on an orbit of ``arc_deg`` whose axis
    tilts by up to ``max_tilt_deg`` from view to view (0: a turntable), each looking within 0.3 m of the
    object's centre. ``general``: instead anywhere within 60 deg of one side, each looking within 1 m of
    the centre and rolled by up to 30 deg. Intrinsics vary per view as a real zoom camera's do: fx
    700-1000 px, aspect within 2 %, the principal point within 20 px of the centre of a 640 x 480 image.
    Every point in every view."""
    world = rng.uniform(-1.5, 1.5, (n_points, 3))
    poses, intrinsics, observations = [], [], []
    for angle in np.radians(np.linspace(-arc_deg / 2, arc_deg / 2, n_views)):
        if general:
            polar, azimuth = np.radians(rng.uniform(0, 60)), rng.uniform(0, 2 * np.pi)
            direction = np.array([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), -np.cos(polar)])
            roll, aim = np.radians(rng.uniform(-30, 30)), 1.0
        else:
            tilt = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg))
            direction = np.array([np.sin(angle) * np.cos(tilt), np.sin(tilt), -np.cos(angle) * np.cos(tilt)])
            roll, aim = 0.0, 0.3
        centre = rng.uniform(6.5, 7.5) * direction
        target = rng.normal(0, aim / np.sqrt(3), 3)
        R = look_at(centre, target, up=(np.sin(roll), -np.cos(roll), 0.0))
        t = -R @ centre
        fx = rng.uniform(700, 1000)
        K = Intrinsics(fx, fx * rng.uniform(0.98, 1.02), 319.5 + rng.uniform(-20, 20), 239.5 + rng.uniform(-20, 20))
        pixels, depth = project(K.K, R, t, world)
        assert np.all(depth > 0)
        pixels = pixels + rng.normal(0, sigma, pixels.shape) if sigma else pixels
        poses.append((R, t))
        intrinsics.append(K)
        observations.append({i: pixels[i] for i in range(n_points)})
    return StructureScene({i: world[i] for i in range(n_points)}, poses, intrinsics, observations)


@dataclass(frozen=True)
class OrbitSequence:
    points: np.ndarray  # (n, 3) world points, id = row
    frames: list  # ici_msgs_shim.Observations per frame, the landmarks in view with pixel noise
    intrinsics: list[np.ndarray]  # K per frame


def orbit_sequence(seed: int = 0, n_frames: int = 300, n_points: int = 600, sigma: float = 0.5) -> OrbitSequence:
    """A recorded object scan: 300 frames around a 4 x 4 x 3 m box, tracks coming and going.

    Landmarks on the box's sides and top (0.1 m of relief), each seen only from the side it faces and
    inside the 640 x 480 image. The camera circles 324 deg at 7-9 m, its elevation swinging 15 +- 20 deg,
    looking within 0.5 m of the centre; it zooms fx 600 -> 900 px, fy = 1.01 fx, the principal point
    wandering 3 px. About 230 landmarks per frame."""
    from ici_msgs_shim import Observations

    rng = np.random.default_rng(seed)
    half = np.array([2.0, 2.0, 1.5])
    faces = rng.integers(0, 5, n_points)  # +x, -x, +y, -y, top
    points = rng.uniform(-1, 1, (n_points, 3)) * half
    normals = np.zeros((n_points, 3))
    for face, (axis, sign) in enumerate([(0, 1), (0, -1), (1, 1), (1, -1), (2, 1)]):
        on = faces == face
        points[on, axis] = sign * half[axis]
        normals[on, axis] = sign
    points += rng.normal(0, 0.1, points.shape)
    ids = np.arange(n_points, dtype=np.uint32)
    frames, intrinsics = [], []
    for k, s in enumerate(np.linspace(0, 1, n_frames)):
        azimuth, elevation = 2 * np.pi * 0.9 * s, np.radians(15 + 20 * np.sin(4 * np.pi * s))
        distance = 8.0 + np.sin(6 * np.pi * s)
        centre = distance * np.array([np.cos(azimuth) * np.cos(elevation), np.sin(azimuth) * np.cos(elevation), np.sin(elevation)])
        target = np.array([0.5 * np.sin(10 * np.pi * s), 0.5 * np.cos(8 * np.pi * s), 0.3 * np.sin(6 * np.pi * s)])
        R = look_at(centre, target)
        fx = 600 * 1.5**s
        K = np.array([[fx, 0, 319.5 + 3 * np.sin(7 * s)], [0, 1.01 * fx, 239.5 + 3 * np.cos(5 * s)], [0, 0, 1]])
        pixels, depth = project(K, R, -R @ centre, points)
        seen = (np.einsum('ij,ij->i', normals, centre - points) > 0) & (depth > 0) \
            & (pixels[:, 0] >= 0) & (pixels[:, 0] < 640) & (pixels[:, 1] >= 0) & (pixels[:, 1] < 480)
        frames.append(Observations(10**18 + k * 10**8, 'camera', ids[seen], pixels[seen] + rng.normal(0, sigma, (int(seen.sum()), 2))))
        intrinsics.append(K)
    return OrbitSequence(points, frames, intrinsics)
