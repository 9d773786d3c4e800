"""The ici_localizer node on a live graph: bags in, poses out, compared with ground truth.

Tolerances:
* synthetic_zoom: the truth is in the model class (zero skew, Gaussian noise),
  so each pose error is judged by the node's own covariance: the Mahalanobis
  distance d^2 is chi^2(6), mean 6. We require the mean over the 60 frames below
  9 (the covariance at most ~20% optimistic in sigma) and every d^2 below 40.
* merton1, wadham: ground truth from VGG's P, which reprojects the same corners
  at 0.17-0.19 px RMS; with hundreds of points per view both it and our
  estimate are good to ~0.01 deg, so we require 0.05 deg and 0.05% of distance.
* model_house: its ground-truth K has skew (up to 2 px) that a zero-skew model
  cannot represent and a handful of tracks are off by 5-12 px (data README);
  with RANSAC at 3 px (and pixel_noise_px 1.5: the last views' corners fit to
  1.2 px) we require the median view within 0.3 deg and 2% of distance, and
  every view within 5 deg.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from graph_helpers import Collector, replay_through, spinning

from ici_geometry import rotation_angle_deg, rotvec_from_rotation
from ici_msgs_shim import intrinsics_from_camera_info, pose_from_pose_stamped
from ici_msgs_shim.bagio import read_messages

REPO = Path(__file__).resolve().parents[2]
BAGS = REPO / 'bags'
pytestmark = pytest.mark.ros


def start_localizer(rclpy_context, **parameters):
    from rclpy.parameter import Parameter

    from ici_localizer.node import LocalizerNode

    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    return LocalizerNode(context=rclpy_context, parameter_overrides=overrides)


def output_collector(node):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from sensor_msgs.msg import CameraInfo

    return Collector(node, {
        '/pose': PoseStamped, '/pose_with_covariance': PoseWithCovarianceStamped,
        '/estimated_camera_info': CameraInfo, '/diagnostics': DiagnosticArray,
    })


def ground_truth(bag: Path):
    poses = {s: (R, t) for _, _, m in read_messages(bag, ['/ground_truth/pose']) for s, _, R, t in [pose_from_pose_stamped(m)]}
    intrinsics = {s: k for _, _, m in read_messages(bag, ['/ground_truth/camera_info']) for s, _, k, _ in [intrinsics_from_camera_info(m)]}
    return poses, intrinsics


def run_bag(make_node, rclpy_context, bag: Path, rate: float, **parameters):
    # reliable, deep queue: every frame is processed however loaded the machine (sensor-data QoS would drop)
    localizer = start_localizer(rclpy_context, map_file=str(bag) + '_map.yaml', **{'diagnostic_updater.period': 0.1},
                                landmarks_reliable=True, landmarks_queue_depth=1000, **parameters)
    probe = make_node('localizer_probe')
    outputs = output_collector(probe)
    poses, _ = ground_truth(bag)
    try:
        with spinning(rclpy_context, localizer, probe):
            replay_through(make_node('localizer_replay'), bag, rate=rate, topics=['/landmarks'])
            outputs.wait_for('/pose', len(poses))
            outputs.wait_for('/estimated_camera_info', len(poses))
            time.sleep(0.3)  # one more diagnostics period
    finally:
        stats = localizer.stats
        localizer.destroy_node()
    return outputs, stats


def pose_errors(outputs, poses, bag: Path):
    """Rotation error (deg) and camera-centre error relative to the distance to the scene's centroid."""
    from ici_msgs_shim import load_landmark_map

    scene = load_landmark_map(str(bag) + '_map.yaml').points.mean(axis=0)
    rotation, center = [], []
    for msg in outputs.messages['/pose']:
        stamp, frame, R, t = pose_from_pose_stamped(msg)
        assert frame == 'map'
        R_true, t_true = poses[stamp]
        rotation.append(rotation_angle_deg(R, R_true))
        c, c_true = -R.T @ t, -R_true.T @ t_true
        center.append(np.linalg.norm(c - c_true) / np.linalg.norm(c_true - scene))
    return np.array(rotation), np.array(center)


def test_synthetic_zoom_bag_poses_match_ground_truth_within_their_covariance(make_node, rclpy_context) -> None:
    bag = BAGS / 'synthetic_zoom'
    poses, intrinsics = ground_truth(bag)
    outputs, stats = run_bag(make_node, rclpy_context, bag, rate=3.0, image_width=640, image_height=480)
    assert stats.poses == stats.frames == len(poses) == 60
    stamps = [pose_from_pose_stamped(m)[0] for m in outputs.messages['/pose']]
    assert sorted(stamps) == sorted(poses)  # stamped with the image time, one per image
    d2 = []
    for msg in outputs.messages['/pose_with_covariance']:
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        R_true, t_true = poses[stamp]
        _, _, R, t = pose_from_pose_stamped(_as_pose_stamped(msg))
        covariance = np.reshape(msg.pose.covariance, (6, 6))
        d = np.concatenate([-R.T @ t - (-R_true.T @ t_true), rotvec_from_rotation(R.T @ R_true)])
        d2.append(d @ np.linalg.solve(covariance, d))
    assert np.mean(d2) < 9.0 and np.max(d2) < 40.0, f'mean d2 {np.mean(d2):.1f}, max {np.max(d2):.1f}'
    for msg in outputs.messages['/estimated_camera_info']:
        stamp, frame, k, size = intrinsics_from_camera_info(msg)
        assert frame == 'camera_optical_frame' and size == (640, 480)
        assert k.fx == pytest.approx(intrinsics[stamp].fx, rel=0.02)  # the zoom is tracked frame by frame
    status = outputs.messages['/diagnostics'][-1].status[0]
    values = {v.key: v.value for v in status.values}
    assert status.level == b'\x00' and values['poses'] == '60' and float(values['last_rms_px']) < 1.0


def _as_pose_stamped(msg):
    from geometry_msgs.msg import PoseStamped

    return PoseStamped(header=msg.header, pose=msg.pose.pose)


@pytest.mark.parametrize('name', ['merton1', 'wadham'])
def test_real_vgg_bags_give_the_ground_truth_pose(make_node, rclpy_context, name) -> None:
    bag = BAGS / name
    poses, _ = ground_truth(bag)
    outputs, stats = run_bag(make_node, rclpy_context, bag, rate=5.0)
    assert stats.poses == len(poses)
    rotation, center = pose_errors(outputs, poses, bag)
    assert rotation.max() < 0.05 and center.max() < 5e-4


def test_model_house_bag_with_ransac(make_node, rclpy_context) -> None:
    bag = BAGS / 'model_house'
    poses, _ = ground_truth(bag)
    # its hand-matched corners are noisier than 1 px in the last views (the fit estimates 1.2 px there)
    outputs, stats = run_bag(make_node, rclpy_context, bag, rate=5.0, ransac_threshold_px=3.0, pixel_noise_px=1.5)
    assert stats.poses == len(poses) == 10
    rotation, center = pose_errors(outputs, poses, bag)
    assert np.median(rotation) < 0.3 and np.median(center) < 0.02 and rotation.max() < 5.0


def test_node_survives_bad_input_and_says_why(make_node, rclpy_context) -> None:
    """Garbage, broken layouts, unknown and duplicate ids, NaN and too few landmarks: counted, no pose, still alive."""
    from sensor_msgs.msg import PointCloud2, PointField

    from ici_msgs_shim import Observations, RclpyBackend, load_landmark_map, observations_to_cloud

    bag = BAGS / 'wadham'
    landmark_map = load_landmark_map(str(bag) + '_map.yaml')
    localizer = start_localizer(rclpy_context, map_file=str(bag) + '_map.yaml', **{'diagnostic_updater.period': 0.1})
    probe = make_node('bad_input_probe')
    outputs = output_collector(probe)
    publisher = probe.create_publisher(PointCloud2, '/landmarks', 10)
    backend = RclpyBackend()
    frames, _ = zip(*[(m, 0) for _, _, m in read_messages(bag, ['/landmarks'])])
    from ici_msgs_shim import observations_from_cloud

    good = observations_from_cloud(frames[0])
    ids, pixels = good.ids, good.pixels

    def cloud(i, p):
        return observations_to_cloud(backend, Observations.create(good.stamp_ns, 'camera', i, p))

    wrong_layout = cloud(ids, pixels)
    wrong_layout.fields = [PointField(name='id', offset=0, datatype=PointField.UINT32, count=1)]
    nan_pixels = pixels.copy()
    nan_pixels[:] = np.nan
    bad_messages = [
        wrong_layout,
        cloud(np.arange(4_000_000, 4_000_020), pixels[:20]),  # ids the map does not know
        cloud(np.concatenate([ids[:10], ids[:10]]), np.vstack([pixels[:10], pixels[:10] + 1])),  # duplicates
        cloud(ids, nan_pixels),  # every pixel NaN
        cloud(ids[:4], pixels[:4]),  # too few
    ]
    try:
        with spinning(rclpy_context, localizer, probe):
            deadline = time.monotonic() + 10
            while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.02)
            undecodable = b'\x00\x01\x00\x00garbage that is no PointCloud2'  # published raw
            # one at a time: the node subscribes best-effort (sensor data), which may drop a burst
            for count, msg in enumerate([*bad_messages, undecodable, cloud(ids, pixels)], start=1):
                publisher.publish(msg)
                deadline = time.monotonic() + 10
                while localizer.stats.frames < count and time.monotonic() < deadline:
                    time.sleep(0.01)
            outputs.wait_for('/pose', 1, timeout_s=10)
            # two diagnostics published after the last frame (every 0.1 s; discovery may lag under load)
            outputs.wait_for('/diagnostics', len(outputs.messages['/diagnostics']) + 2, timeout_s=10)
    finally:
        stats = localizer.stats
        localizer.destroy_node()
    assert stats.frames == len(bad_messages) + 2
    assert stats.poses == 1 and len(outputs.messages['/pose']) == 1
    assert stats.rejected == {'layout': 2, 'too_few_landmarks': 3, 'duplicate_ids': 1}
    assert stats.unknown_ids >= 20 and stats.non_finite_pixels == len(ids)
    assert len(landmark_map) == 1331
    status = outputs.messages['/diagnostics'][-1].status[0]
    values = {v.key: v.value for v in status.values}
    assert status.level == b'\x01' and values['rejected_layout'] == '2' and values['rejected_duplicate_ids'] == '1'


def test_parameters_are_validated_on_change(rclpy_context) -> None:
    from rclpy.parameter import Parameter

    localizer = start_localizer(rclpy_context, map_file=str(BAGS / 'wadham_map.yaml'))
    try:
        rejected = localizer.set_parameters([Parameter('motion', value='teleport')])[0]
        assert not rejected.successful and 'motion must be one of' in rejected.reason
        # one at a time, as ros2 param set does: 'f' first is accepted, and frames say what is missing
        assert localizer.set_parameters([Parameter('unknown_intrinsics', value='f')])[0].successful
        assert localizer.settings.incomplete() == "unknown_intrinsics 'f' needs principal_point [u0, v0]"
        rejected = localizer.set_parameters([Parameter('principal_point', value=[float('nan'), 383.5])])[0]
        assert not rejected.successful and 'principal_point must be two finite numbers' in rejected.reason
        assert localizer.set_parameters([Parameter('principal_point', value=[511.5, 383.5])])[0].successful
        assert localizer.settings.incomplete() is None
        assert localizer.set_parameters([Parameter('unknown_intrinsics', value='fx fy u0 v0')])[0].successful
        assert 'principal_point is ignored' in localizer.settings.ignored()
        rejected = localizer.set_parameters([Parameter('map_file', value='/no/such/map.yaml')])[0]
        assert not rejected.successful and 'cannot read landmark map' in rejected.reason
        accepted = localizer.set_parameters_atomically([
            Parameter('unknown_intrinsics', value='f'), Parameter('principal_point', value=[511.5, 383.5]),
        ])
        assert accepted.successful
        assert localizer.settings.unknown_intrinsics == 'f' and localizer.settings.principal_point == (511.5, 383.5)
    finally:
        localizer.destroy_node()
