"""The synthetic scenes of Lourakis & Deriche Sec. 7.1 (Table 1) and 7.1.3 (Table 2)."""

from __future__ import annotations

import math

import numpy as np

from ici_geometry import project, rotation_from_rotvec

A_TRUE = np.array([[840.0, 0.0, 310.0], [0.0, 770.0, 270.0], [0.0, 0.0, 1.0]])
IMAGE_SIZE = (640, 480)
TABLE_1 = [((320, -215, 170), (0.554, -0.832, 0.028), 8.0),
           ((550, 755, 125), (0.707, 0.707, 0.035), 9.0),
           ((650, 655, 150), (-0.667, -0.333, -0.667), 7.5)]
TABLE_2 = [((600, 0, 0), (0.409, 0.818, 0.409), 7.0), ((700, 0, 0), (0.802, 0.267, 0.534), 6.0)]


def motion(t, axis, angle_deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return rotation_from_rotvec(axis * math.radians(angle_deg)), np.asarray(t, float)


def camera_sequence(motions):
    """World-to-camera (R, t) of the reference view and of each view after a displacement.

    A displacement (R, t) maps the previous camera frame to the next: x' = R x + t,
    so P' = A [R | t] relative to the previous view, as in the paper's Eq. 4.
    """
    cameras = [(np.eye(3), np.zeros(3))]
    for t, axis, angle in motions:
        R, t = motion(t, axis, angle)
        R_prev, t_prev = cameras[-1]
        cameras.append((R @ R_prev, R @ t_prev + t))
    return cameras


def section_7_1_tracks(rng: np.random.Generator, sigma: float, n_points: int = 300, A=A_TRUE, motions=TABLE_1):
    """Noisy pixel tracks of n random points seen by all four views.

    Depths uniform in [20, 100] focal lengths (840 length units per focal
    length: the translations of Table 1 are in the same units), the points
    spread over the reference image.
    """
    cameras = camera_sequence(motions)
    focal = A[0, 0]
    world = []
    while len(world) < n_points:
        pixel = rng.uniform([0, 0], IMAGE_SIZE)
        depth = rng.uniform(20, 100) * focal
        X = np.linalg.solve(A, np.array([pixel[0], pixel[1], 1.0])) * depth
        inside = True
        for R, t in cameras:
            p, z = project(A, R, t, X[None, :])
            inside &= bool(z[0] > 0 and np.all((p[0] >= 0) & (p[0] < IMAGE_SIZE)))
        if inside:
            world.append(X)
    world = np.array(world)
    tracks = []
    for R, t in cameras:
        p, _ = project(A, R, t, world)
        tracks.append(p + rng.normal(0, sigma, p.shape))
    return world, cameras, tracks
