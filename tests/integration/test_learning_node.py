"""The localizer learning landmarks on a live graph: the walk bag, whose map covers only the street's first 10 m.

The camera walks 30 m; after about x = 12 m no surveyed landmark is in view, so every later
pose rests on landmarks the node learned. What must hold:

* it keeps localizing: at least 80 % of the frames get a pose (measured 85 %; with the full map, all 300),
  and at least 90 past x = 15 m (measured 105);
* it is never confidently wrong: each pose's camera-centre error, judged by the node's own
  position covariance, d^2 = e^T C^-1 e, is chi^2(3) if the covariance is honest. We require
  every d^2 below 28.2, the chi^2(3) quantile for a 0.1 % false alarm over the 300 frames
  (1 - 1e-3 / 300). The covariance grows as the walk leaves the map; drift along the
  street is what the learned map cannot avoid (bench/learning.md measures it);
* the learned map is published on ``~/landmark_map``, saved by ``~/save_map`` and at
  shutdown, and the saved YAML loads back with the learned landmarks and their covariances.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from graph_helpers import Collector, replay_through, spinning
from test_localizer_node import ground_truth, start_localizer

from ici_geometry.least_squares import chi_square_quantile
from ici_msgs_shim import landmark_map_from_cloud, load_landmark_map
from ici_msgs_shim.qos import LATCHED, to_rclpy

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / 'bags' / 'walk'
pytestmark = pytest.mark.ros


def test_walk_beyond_the_map_learns_landmarks_and_stays_honest(make_node, rclpy_context, tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import PointCloud2
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import Marker, MarkerArray

    saved = tmp_path / 'learned.yaml'
    localizer = start_localizer(
        rclpy_context, map_file=str(BAG) + '_map.yaml', **{'diagnostic_updater.period': 0.1}, landmarks_reliable=True,
        landmarks_queue_depth=1000, pixel_noise_px=0.5, ransac_threshold_px=3.0, learn_landmarks=True,
        map_save_path=str(saved),
    )
    probe = make_node('learning_probe')
    outputs = Collector(probe, {'/pose_with_covariance': PoseWithCovarianceStamped, '/diagnostics': DiagnosticArray})
    maps = Collector(probe, {'/ici_localizer/landmark_map': PointCloud2, '/ici_localizer/landmark_markers': MarkerArray},
                     qos=to_rclpy(LATCHED))
    frustums = Collector(probe, {'/ici_localizer/camera_marker': Marker})
    client = probe.create_client(Trigger, '/ici_localizer/save_map')
    poses, _ = ground_truth(BAG)
    try:
        with spinning(rclpy_context, localizer, probe):
            replay_through(make_node('learning_replay'), BAG, rate=3.0, topics=['/landmarks'])
            deadline = time.monotonic() + 120.0
            while localizer.stats.frames < len(poses) and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)  # the last diagnostics and map messages
            assert client.wait_for_service(timeout_sec=5.0)
            future = client.call_async(Trigger.Request())
            deadline = time.monotonic() + 10.0
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.02)
            response = future.result()
        stats, learned = localizer.stats, dict(localizer.learner.learned)
    finally:
        saved.unlink(missing_ok=True)  # what shutdown writes must come from destroy_node, not the service
        localizer.destroy_node()

    assert stats.frames == len(poses) == 300
    assert stats.poses >= 0.8 * len(poses), f'{stats.poses} poses: {dict(stats.rejected)}'
    limit = chi_square_quantile(1.0 - 1e-3 / len(poses), 3)
    d2, beyond = [], []
    for msg in outputs.messages['/pose_with_covariance']:
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        R_true, t_true = poses[stamp]
        p = msg.pose.pose.position
        error = np.array([p.x, p.y, p.z]) - (-R_true.T @ t_true)
        covariance = np.reshape(msg.pose.covariance, (6, 6))[:3, :3]
        d2.append(float(error @ np.linalg.solve(covariance, error)))
        beyond.append(-(R_true.T @ t_true)[0] > 15.0)
    d2 = np.array(d2)
    assert np.max(d2) < limit, f'worst d2 {np.max(d2):.1f} (limit {limit:.1f}); median {np.median(d2):.2f}'
    assert np.sum(beyond) >= 90  # measured 105: the test covers the part of the walk only learned landmarks explain

    assert len(learned) >= 150
    assert response.success, response.message
    status = outputs.messages['/diagnostics'][-1].status[0]
    values = {v.key: v.value for v in status.values}
    assert int(values['learned_landmarks']) == len(learned) and int(values['mapped_landmarks']) == 251
    assert 'candidate_landmarks' in values
    published = landmark_map_from_cloud(maps.messages['/ici_localizer/landmark_map'][-1])
    assert len(published) == 251 + len(learned)
    surveyed_markers, learned_markers = maps.messages['/ici_localizer/landmark_markers'][-1].markers  # for RViz
    assert len(surveyed_markers.points) == 251 and len(learned_markers.points) == len(learned)
    assert len(frustums.messages['/ici_localizer/camera_marker']) == stats.poses

    reloaded = load_landmark_map(saved)  # written at shutdown
    assert len(reloaded) == 251 + len(learned) and reloaded.covariances is not None
    ids = np.array(sorted(learned), dtype=np.uint32)
    known, points = reloaded.lookup(ids)
    assert known.all()
    # written with repr: the positions load back to the last bit; the covariance adds the shared part
    np.testing.assert_allclose(points, [learned[int(i)].position for i in ids], rtol=0, atol=1e-12)
    own = np.array([learned[int(i)].covariance for i in ids])
    assert np.all(np.linalg.eigvalsh(reloaded.lookup_covariances(ids) - own)[:, 0] >= -1e-12)


def test_learning_node_refuses_garbage_and_a_save_without_a_path(rclpy_context, tmp_path: Path) -> None:
    """Bad input never reaches the learner; save_map without map_save_path says so; a bad path is an error."""
    from rclpy.serialization import serialize_message
    from std_srvs.srv import Trigger

    from ici_msgs_shim import Observations, RclpyBackend, observations_to_cloud

    localizer = start_localizer(rclpy_context, map_file=str(BAG) + '_map.yaml', learn_landmarks=True)
    try:
        response = localizer._on_save_map(Trigger.Request(), Trigger.Response())
        assert not response.success and 'map_save_path is not set' in response.message
        localizer._on_landmarks(b'\x00garbage')
        known = load_landmark_map(str(BAG) + '_map.yaml')
        nan_frame = Observations(1, 'cam', known.ids[:20], np.full((20, 2), np.nan))
        duplicate = Observations(2, 'cam', np.repeat(known.ids[:10], 2), np.zeros((20, 2)))
        for frame in (nan_frame, duplicate):
            localizer._on_landmarks(serialize_message(observations_to_cloud(RclpyBackend(), frame)))
        assert localizer.stats.poses == 0 and localizer.stats.rejected['internal_error'] == 0
        assert localizer.stats.rejected['layout'] == 1 and localizer.stats.rejected['duplicate_ids'] == 1
        assert localizer.learner is not None and not localizer.learner.learned and localizer.learner.counts['keyframes'] == 0
    finally:
        localizer.destroy_node()
    bad = start_localizer(rclpy_context, map_file=str(BAG) + '_map.yaml', learn_landmarks=True,
                          map_save_path=str(tmp_path / 'no' / 'such' / 'dir' / 'map.yaml'))
    try:
        response = bad._on_save_map(Trigger.Request(), Trigger.Response())
        assert not response.success and 'cannot write' in response.message
    finally:
        bad.destroy_node()  # the save at shutdown fails the same way: logged, not raised


def test_learning_in_background_reaches_the_map_and_its_saved_file(rclpy_context, tmp_path: Path) -> None:
    """learn_in_background: the window adjustments run on the node's worker thread and their landmarks reach
    the map it localizes against and the saved file. The walk's frames go straight into the callback, each
    after the worker has finished (the timing of a live camera would make the result vary: how late results
    arrive is tested repeatably in tests/localizer/test_learning.py)."""
    from rclpy.serialization import serialize_message

    from ici_msgs_shim import RclpyBackend, observations_from_cloud, observations_to_cloud
    from ici_msgs_shim.bagio import read_messages

    saved = tmp_path / 'learned.yaml'
    localizer = start_localizer(rclpy_context, map_file=str(BAG) + '_map.yaml', pixel_noise_px=0.5,
                                ransac_threshold_px=3.0, learn_landmarks=True, learn_in_background=True,
                                map_save_path=str(saved))
    try:
        assert localizer._learning_worker is not None
        for _, _, message in read_messages(BAG, ['/landmarks']):
            cloud = observations_to_cloud(RclpyBackend(), observations_from_cloud(message))
            localizer._on_landmarks(serialize_message(cloud))
            if localizer.learner is not None:
                localizer.learner.collect(wait=True)  # taken in now; the map in use is rebuilt with the next frame
        used = len(localizer._learned_map)
        success, reason = localizer._save_map()  # takes in the adjustment still running, if one is
        counts, learned = localizer.learner.counts, dict(localizer.learner.learned)
    finally:
        localizer.destroy_node()
    assert success, reason
    assert counts['adjustments'] >= 1 and learned and localizer.stats.learning_errors == 0
    assert used > 251 + 0.5 * len(learned)  # the learned landmarks were localized against (up to the last window's)
    reloaded = load_landmark_map(saved)
    assert len(reloaded) == 251 + len(learned) and reloaded.lookup(np.array(sorted(learned), dtype=np.uint32))[0].all()
