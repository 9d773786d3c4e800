"""Sec. 6.2 grown over a bag (ici_localizer.incremental_map): tracks that come and go, a zoom, lost tracks.

Tolerances: a landmark's error against its own covariance, d^2 = e^T C^-1 e, is chi^2(3) when the
covariance is honest; every d^2 must stay under the chi^2(3) quantile of a 0.1 % false alarm over all
landmarks (1 - 1e-3 / n). The map is up to a similarity (no known distance), so the errors are taken
after the best similarity to the truth, which can only shrink them: the test is conservative.
"""

from __future__ import annotations

import numpy as np
import pytest
from structure_scenes import orbit_sequence, similarity_alignment, structure_scene

from ici_geometry.least_squares import chi_square_quantile
from ici_localizer.incremental_map import grow_reconstruction, scaled_to_distance
from ici_localizer.intrinsics_priors import IntrinsicsPriors
from ici_localizer.map_from_bag import map_from_tracks
from ici_localizer.pose_and_structure import refine_metric
from ici_localizer.structure import _flatten
from ici_msgs_shim import Observations


@pytest.fixture(scope='module')
def scan():
    """150 frames around a box of 300 landmarks (each seen only from the side it faces, a 600 -> 900 px zoom),
    mapped as ici-map-from-bag maps it: (sequence, MapFromTracks)."""
    sequence = orbit_sequence(n_frames=150, n_points=300)
    return sequence, map_from_tracks(sequence.frames, sigma_px=0.5, priors=IntrinsicsPriors((640, 480)))


def test_an_object_scan_is_mapped_with_every_frame_posed(scan) -> None:
    """The bootstrap sees a quarter of the landmarks; the growth must map the rest and pose every frame."""
    sequence, result = scan
    landmarks = result.landmark_map
    seen = {int(i) for frame in sequence.frames for i in frame.ids}
    assert len(result.trajectory) == len(sequence.frames)
    assert len(landmarks) >= 0.95 * len(seen) and len(landmarks) > 2 * len(result.bootstrap.landmarks)
    scale, rotation, errors = similarity_alignment(np.asarray(landmarks.points), sequence.points[landmarks.ids.astype(int)])
    d2 = np.array([e @ np.linalg.solve(scale**2 * rotation @ c @ rotation.T, e) for e, c in zip(errors, landmarks.covariances)])
    assert d2.max() < chi_square_quantile(1 - 1e-3 / len(d2), 3), f'worst d2 {d2.max():.1f}'
    assert result.grown.counts['registered'] >= 10 and result.grown.counts['adjustments'] >= 2


def test_a_lost_track_is_counted_and_the_map_so_far_kept(scan) -> None:
    """After 100 frames the camera sees only landmarks nobody has seen: those frames cannot be registered
    (counted, with the reason), and the map of the first 100 stands."""
    sequence, result = scan
    frames = sequence.frames[:100] + [Observations(f.stamp_ns, f.frame_id, f.ids + 10_000, f.pixels)
                                      for f in sequence.frames[100:]]
    grown = grow_reconstruction(frames, result.bootstrap, result.bootstrap_frames, priors=IntrinsicsPriors((640, 480)),
                                sigma_px=0.5)
    assert max(grown.keyframes) < 100 and grown.counts['unregistered_too_few_landmarks'] >= 50 // 8
    assert all(pid < 10_000 for pid in grown.landmarks) and len(grown.landmarks) > len(result.bootstrap.landmarks)


def test_scaled_to_distance_is_the_dense_first_order_propagation() -> None:
    """The S-transform to a known distance, and the cross-covariances it needs, against the dense
    sigma^2 (J^T J)^-1 of a 10-view, 10-point problem pushed through the rescaling's Jacobian. Equal to
    the rounding of the inverses: the (column-scaled) normal matrix's condition number times the machine
    epsilon, of the largest entry (about 5e-7 of it here; the agreement is 2e-8)."""
    rng = np.random.default_rng(3)
    scene = structure_scene(rng, n_views=10, n_points=10, sigma=0.5, general=True)
    ids, obs = _flatten(scene.observations, 10, {})
    k = np.array([[c.fx, c.fy, c.u0, c.v0, 0.0] for c in scene.intrinsics])
    Rs, ts = [R for R, _ in scene.poses], [t for _, t in scene.poses]
    fit, problem = refine_metric(Rs, ts, k, np.array([scene.points[i] for i in ids]), obs)
    residuals, _, j_c, j_x = problem.jacobians(fit.state)
    m, q, n = len(obs.view), j_c.shape[2], obs.n_points
    jacobian = np.zeros((2 * m, q + 3 * n))
    jacobian[:, :q] = j_c.reshape(2 * m, q)
    for o in range(m):
        jacobian[2 * o:2 * o + 2, q + 3 * obs.point[o]:q + 3 * obs.point[o] + 3] = j_x[o]
    sigma = 0.5
    normal = jacobian.T @ jacobian
    dense = sigma**2 * np.linalg.inv(normal)
    points_cov = dense[q:, q:]
    block = lambda i, j: points_cov[3 * i:3 * i + 3, 3 * j:3 * j + 3]  # noqa: E731
    column = np.sqrt(np.diag(normal))
    tolerance = np.linalg.cond(normal / np.outer(column, column)) * np.finfo(float).eps * np.abs(points_cov).max()
    cross = fit.linearization.cross_covariances(sigma, 4)
    assert np.abs(cross - np.array([block(i, 4) for i in range(n)])).max() < tolerance

    points, a, b, metres = fit.state.points, 2, 7, 3.0
    factor, scaled = scaled_to_distance(points, fit.linearization, sigma, a, b, metres)
    length = np.linalg.norm(points[a] - points[b])
    u = (points[a] - points[b]) / length
    assert abs(factor * length - metres) < 1e-12 * metres
    transform = np.zeros((3 * n, 3 * n))
    for i in range(n):
        B = -np.outer(points[i], u) / length  # noqa: N806
        transform[3 * i:3 * i + 3, 3 * i:3 * i + 3] += factor * np.eye(3)
        transform[3 * i:3 * i + 3, 3 * a:3 * a + 3] += factor * B
        transform[3 * i:3 * i + 3, 3 * b:3 * b + 3] -= factor * B
    expected = transform @ points_cov @ transform.T
    assert np.abs(scaled - np.array([expected[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(n)])).max() \
        < factor**2 * tolerance
    # the known distance is exact: the two points' difference has no variance along it
    difference = expected[3 * a:3 * a + 3, 3 * a:3 * a + 3] - 2 * expected[3 * a:3 * a + 3, 3 * b:3 * b + 3] \
        + expected[3 * b:3 * b + 3, 3 * b:3 * b + 3]
    assert abs(u @ difference @ u) < factor**2 * tolerance
