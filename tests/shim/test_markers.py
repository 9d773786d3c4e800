"""RViz markers: the landmark map by state and the camera frustum (rclpy messages, no graph needed)."""

from __future__ import annotations

import numpy as np
import pytest

from ici_geometry import Camera, Distortion, Intrinsics, look_at, project
from ici_msgs_shim import LandmarkMap
from ici_msgs_shim.markers import LEARNED_RGBA, SURVEYED_RGBA, frustum_corners, frustum_marker, landmark_markers


def test_landmarks_are_split_by_state_and_sized_by_the_map() -> None:
    covariances = np.zeros((4, 3, 3))
    covariances[2:] = np.eye(3) * 1e-4  # two learned landmarks
    landmark_map = LandmarkMap.create('site', [1, 2, 3, 4], [[0, 0, 0], [10, 0, 0], [0, 5, 0], [1, 1, 1]], covariances)
    surveyed, learned = landmark_markers(7, landmark_map).markers
    assert (surveyed.ns, learned.ns) == ('surveyed', 'learned') and surveyed.header.frame_id == 'site'
    assert [(p.x, p.y, p.z) for p in surveyed.points] == [(0, 0, 0), (10, 0, 0)]
    assert [(p.x, p.y, p.z) for p in learned.points] == [(0, 5, 0), (1, 1, 1)]
    assert surveyed.scale.x == pytest.approx(0.1)  # 1 % of the 10 m extent
    assert (surveyed.color.b, learned.color.r) == pytest.approx((SURVEYED_RGBA[2], LEARNED_RGBA[0]))
    exact = LandmarkMap.create('map', [1, 2], [[0, 0, 0], [1, 0, 0]])
    assert len(landmark_markers(0, exact).markers[1].points) == 0


def test_frustum_corners_project_onto_the_image_corners() -> None:
    k = Intrinsics(600.0, 620.0, 300.0, 250.0)
    R = look_at([1.0, 2.0, 0.5], [5.0, 3.0, 1.0])
    t = -R @ np.array([1.0, 2.0, 0.5])
    corners = frustum_corners(R, t, k, (640, 480), 3.0)
    pixels, depth = project(k.K, R, t, corners)
    np.testing.assert_allclose(pixels, [[0, 0], [639, 0], [639, 479], [0, 479]], atol=1e-9)
    np.testing.assert_allclose(depth, 3.0, rtol=1e-12)
    marker = frustum_marker(1, 'map', R, t, k, (640, 480), 3.0)
    assert marker.type == 5 and len(marker.points) == 16  # 4 rays and 4 edges, two points each
    assert (marker.points[0].x, marker.points[0].y, marker.points[0].z) == pytest.approx((1.0, 2.0, 0.5))


def test_a_lens_frustum_reaches_the_image_corners_through_the_lens() -> None:
    """Through a barrel lens the corners see wider than K alone says; the frustum projects through the
    lens onto them (to the undistortion's tolerance), and a corner past the model's fold is clipped."""
    k = Intrinsics(500.0, 500.0, 319.5, 239.5)
    R, t = np.eye(3), np.zeros(3)
    webcam = Camera(k, Distortion('plumb_bob', (-0.28, 0.10)))
    corners = frustum_corners(R, t, webcam, (640, 480), 2.0)
    np.testing.assert_allclose(webcam.project(corners), [[0, 0], [639, 0], [639, 479], [0, 479]], atol=1e-6)
    assert np.all(np.abs(corners[:, :2]) > np.abs(frustum_corners(R, t, k, (640, 480), 2.0)[:, :2]))
    folding = Camera(k, Distortion('plumb_bob', (-0.9,)))  # folds back at r = 1/sqrt(2.7), inside the corners
    clipped = frustum_corners(R, t, folding, (640, 480), 1.0)
    np.testing.assert_allclose(np.linalg.norm(clipped[:, :2], axis=1), folding.distortion.max_radius(), rtol=1e-9)
