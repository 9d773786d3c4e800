"""The localizer's TF and base pose on a live graph, against the synthetic zoom bag's ground truth.

Three set-ups, as a robot stack runs it: no base (TF map -> camera), a base with the mounting
as a parameter (TF map -> base, and ``base_pose_with_covariance``), and a base with odometry on
/tf and the mounting as robot_state_publisher gives it on /tf_static (TF map -> odom, REP 105).

Tolerances: the truth is in the model class (zero skew, Gaussian noise), so each error is
judged by the node's own covariance. d^2 of a 3-vector (a position, or a rotation) is chi^2(3):
its 0.1 % point is 16.3, so with 60 frames we require every d^2 below 25 and the mean below 4.5
(the covariance at most ~20 % optimistic in sigma; the mean of chi^2(3) is 3).
"""

from __future__ import annotations

import importlib.util
import time

import numpy as np
import pytest
from graph_helpers import Collector, replay_through, spinning
from test_localizer_node import BAGS, REPO, ground_truth, start_localizer

from ici_geometry import rotation_from_rotvec, rotvec_from_rotation
from ici_geometry.transforms import Rigid, carried_pose_covariance
from ici_msgs_shim.stamps import stamp_ns_of

pytestmark = pytest.mark.ros
BAG = BAGS / 'synthetic_zoom'
# a camera looking forward from 1.2 m up a robot, 0.3 m ahead of its base (REP 103 base axes: x
# forward, y left, z up; optical: z forward, x right, y down), tilted 5 degrees down
OPTICAL_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
CAMERA_IN_BASE = Rigid(rotation_from_rotvec([0.0, np.radians(5.0), 0.0]) @ OPTICAL_IN_BODY, np.array([0.3, 0.0, 1.2]))


@pytest.fixture(scope='module')
def tf_message_type():
    """tf2_msgs' TFMessage; ``make setup`` builds it wherever cmake and a C compiler exist, so only there may it be missing."""
    from ici_msgs_shim.tf import tf_message_class

    if (message := tf_message_class()) is not None:
        return message
    spec = importlib.util.spec_from_file_location('build_interfaces', REPO / 'scripts' / 'build_interfaces.py')
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    if (missing := script.missing_build_tools()) is None:
        pytest.fail('tf2_msgs is not installed although it can be built here: `make setup` builds it')
    pytest.skip(f'tf2_msgs cannot be built here ({missing}), so there is no /tf')


def camera_truth() -> dict[int, Rigid]:
    poses, _ = ground_truth(BAG)
    return {stamp: Rigid.camera_in_world(R, t) for stamp, (R, t) in poses.items()}


def d2(error: np.ndarray, covariance: np.ndarray) -> float:
    return float(error @ np.linalg.solve(covariance, error))


def pose_error(estimate: Rigid, truth: Rigid) -> np.ndarray:
    """(position error, rotation error about the fixed axes), as PoseWithCovariance's covariance describes."""
    return np.concatenate([estimate.t - truth.t, rotvec_from_rotation(estimate.R @ truth.R.T)])


def rigid_of(transform) -> Rigid:
    from ici_msgs_shim.tf import transforms_from_tf_message

    class One:
        transforms = (transform,)

    (item,), _ = transforms_from_tf_message(One)
    return item.transform


def run(make_node, rclpy_context, tf_type, before_replay=None, **parameters):
    """Replay the bag through a localizer; the /tf transforms, covariances and base poses it published."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    localizer = start_localizer(rclpy_context, map_file=str(BAG) + '_map.yaml', landmarks_reliable=True,
                                landmarks_queue_depth=1000, **{'diagnostic_updater.period': 0.1}, **parameters)
    probe = make_node('tf_probe')
    outputs = Collector(probe, {'/tf': tf_type, '/pose_with_covariance': PoseWithCovarianceStamped,
                                '/base_pose_with_covariance': PoseWithCovarianceStamped})
    frames = len(camera_truth())
    try:
        with spinning(rclpy_context, localizer, probe):
            if before_replay is not None:
                before_replay(probe)
            replay_through(make_node('tf_replay'), BAG, rate=3.0, topics=['/landmarks'])
            outputs.wait_for('/pose_with_covariance', frames)
            if parameters.get('base_frame'):
                outputs.wait_for('/base_pose_with_covariance', frames)
            deadline = time.monotonic() + 20
            while localizer.transforms.counts['tf_published'] + localizer.transforms.counts['tf_withheld'] < frames \
                    and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)  # the last /tf messages in flight
    finally:
        diagnostics = localizer.transforms.diagnostics()
        localizer.destroy_node()
    ours = [tf for msg in outputs.messages['/tf'] for tf in msg.transforms if tf.header.frame_id == 'map']
    covariances = {stamp_ns_of(m.header): np.reshape(m.pose.covariance, (6, 6))
                   for m in outputs.messages['/pose_with_covariance']}
    return ours, covariances, outputs.messages['/base_pose_with_covariance'], diagnostics


def assert_within(errors_and_covariances) -> None:
    position = [d2(e[:3], c[:3, :3]) for e, c in errors_and_covariances]
    rotation = [d2(e[3:], c[3:, 3:]) for e, c in errors_and_covariances]
    for name, values in (('position', position), ('rotation', rotation)):
        assert np.max(values) < 25.0 and np.mean(values) < 4.5, f'{name} d2: mean {np.mean(values):.1f}, max {np.max(values):.1f}'


def test_without_a_base_frame_the_tf_is_map_to_the_camera_optical_frame(make_node, rclpy_context, tf_message_type) -> None:
    truth = camera_truth()
    transforms, covariances, base_poses, diagnostics = run(make_node, rclpy_context, tf_message_type)
    assert diagnostics['tf'] == 'map -> camera' and diagnostics['tf_published'] == len(truth) == 60
    assert base_poses == []
    assert sorted(stamp_ns_of(tf.header) for tf in transforms) == sorted(truth)  # stamped with the image times
    assert {tf.child_frame_id for tf in transforms} == {'camera_optical_frame'}  # the landmarks' frame_id
    assert_within([(pose_error(rigid_of(tf), truth[s]), covariances[s]) for tf in transforms for s in [stamp_ns_of(tf.header)]])


def test_with_a_base_frame_the_base_pose_carries_the_covariance_through_the_mounting(make_node, rclpy_context,
                                                                                   tf_message_type) -> None:
    from test_localizer_node import _as_pose_stamped

    from ici_msgs_shim import pose_from_pose_stamped

    truth = {stamp: camera @ ~CAMERA_IN_BASE for stamp, camera in camera_truth().items()}
    transforms, covariances, base_poses, diagnostics = run(
        make_node, rclpy_context, tf_message_type, base_frame='base_link',
        camera_in_base=[float(v) for v in CAMERA_IN_BASE.xyz_quaternion()])
    assert diagnostics['tf'] == 'map -> base' and diagnostics['base_poses'] == 60
    assert {tf.child_frame_id for tf in transforms} == {'base_link'} and len(transforms) == 60
    checked = []
    for msg in base_poses:
        stamp, frame, R, t = pose_from_pose_stamped(_as_pose_stamped(msg))
        assert frame == 'map'
        base = Rigid.camera_in_world(R, t)
        covariance = np.reshape(msg.pose.covariance, (6, 6))
        # the published covariance is the camera's carried through the offset, not a copy of it
        camera = base @ CAMERA_IN_BASE
        np.testing.assert_allclose(covariance, carried_pose_covariance(camera, ~CAMERA_IN_BASE, covariances[stamp]),
                                   rtol=1e-9, atol=1e-15)
        checked.append((pose_error(base, truth[stamp]), covariance))
    assert_within(checked)
    published = {stamp_ns_of(m.header): m.pose.pose.position for m in base_poses}
    for tf in transforms:  # TF and the base pose are the same estimate (float64 on both wires)
        p = published[stamp_ns_of(tf.header)]
        np.testing.assert_allclose(rigid_of(tf).t, [p.x, p.y, p.z], rtol=0, atol=1e-9)


def test_with_odometry_the_tf_is_map_to_odom_and_the_mounting_comes_from_tf_static(make_node, rclpy_context,
                                                                                  tf_message_type) -> None:
    from geometry_msgs.msg import TransformStamped

    from ici_msgs_shim import RclpyBackend
    from ici_msgs_shim.qos import to_rclpy
    from ici_msgs_shim.tf import TF_QOS, TF_STATIC_BROADCAST_QOS, tf_message, transform_stamped

    backend = RclpyBackend()
    base_truth = {stamp: camera @ ~CAMERA_IN_BASE for stamp, camera in camera_truth().items()}
    odom_in_map = Rigid(rotation_from_rotvec([0.0, 0.0, 0.4]), np.array([2.0, -1.0, 0.0]))  # odometry's drift so far
    # the mounting as robot_state_publisher gives it: base_link -> camera_link (body axes) -> optical frame
    link_in_base = Rigid(rotation_from_rotvec([0.0, np.radians(5.0), 0.0]), CAMERA_IN_BASE.t)
    optical_in_link = Rigid(OPTICAL_IN_BODY, np.zeros(3))
    np.testing.assert_allclose((link_in_base @ optical_in_link).R, CAMERA_IN_BASE.R, atol=1e-12)

    def publish_tf_inputs(probe) -> None:
        static = probe.create_publisher(tf_message_type, '/tf_static', to_rclpy(TF_STATIC_BROADCAST_QOS))
        dynamic = probe.create_publisher(tf_message_type, '/tf', to_rclpy(TF_QOS))
        static.publish(tf_message(backend, [transform_stamped(backend, 0, 'base_link', 'camera_link', link_in_base),
                                            transform_stamped(backend, 0, 'camera_link', 'camera_optical_frame',
                                                              optical_in_link)]))
        deadline = time.monotonic() + 10
        while dynamic.get_subscription_count() < 2 and time.monotonic() < deadline:  # the localizer and the probe
            time.sleep(0.02)
        garbage = transform_stamped(backend, 1, 'odom', 'odom', Rigid.identity())  # refused, counted in the log
        odometry = [transform_stamped(backend, stamp, 'odom', 'base_link', ~odom_in_map @ base)
                    for stamp, base in sorted(base_truth.items())]
        dynamic.publish(tf_message(backend, [garbage, *odometry]))  # all at once: the buffer keeps 10 s, the bag is 6 s
        time.sleep(0.5)
        assert isinstance(odometry[0], TransformStamped)

    transforms, covariances, base_poses, diagnostics = run(
        make_node, rclpy_context, tf_message_type, before_replay=publish_tf_inputs, base_frame='base_link',
        odom_frame='odom')
    assert diagnostics['tf'] == 'map -> odom', diagnostics
    assert diagnostics['tf_published'] == 60 and diagnostics['tf_withheld'] == 0
    assert {(tf.header.frame_id, tf.child_frame_id) for tf in transforms} == {('map', 'odom')}
    checked = []
    for tf in transforms:
        stamp = stamp_ns_of(tf.header)
        # map -> odom = base_in_map @ inv(base_in_odom): its error is the base pose's error moved by a fixed odom
        estimated_base = rigid_of(tf) @ ~odom_in_map @ base_truth[stamp]
        camera = estimated_base @ CAMERA_IN_BASE
        checked.append((pose_error(estimated_base, base_truth[stamp]),
                        carried_pose_covariance(camera, ~CAMERA_IN_BASE, covariances[stamp])))
    assert_within(checked)
    assert len(base_poses) == 60


def test_without_tf2_msgs_the_node_runs_says_so_and_still_poses(make_node, rclpy_context, monkeypatch) -> None:
    from geometry_msgs.msg import PoseStamped

    import ici_msgs_shim.tf_broadcast as broadcast

    monkeypatch.setattr(broadcast, 'tf_message_class', lambda: None)
    localizer = start_localizer(rclpy_context, map_file=str(BAG) + '_map.yaml', landmarks_reliable=True,
                                landmarks_queue_depth=1000, base_frame='base_link',
                                camera_in_base=[float(v) for v in CAMERA_IN_BASE.xyz_quaternion()])
    probe = make_node('no_tf_probe')
    outputs = Collector(probe, {'/pose': PoseStamped})
    try:
        with spinning(rclpy_context, localizer, probe):
            replay_through(make_node('no_tf_replay'), BAG, rate=5.0, topics=['/landmarks'])
            outputs.wait_for('/pose', 60)
        diagnostics = localizer.transforms.diagnostics()
    finally:
        localizer.destroy_node()
    assert len(outputs.messages['/pose']) == 60
    assert diagnostics['tf'] == 'off: tf2_msgs is not installed' and diagnostics['tf_published'] == 0
    assert diagnostics['base_poses'] == 60  # the base pose needs no tf2_msgs


@pytest.mark.parametrize(('parameters', 'reason'), [
    ({'camera_in_base': [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]}, 'base_frame is not'),
    ({'odom_frame': 'odom'}, 'odom_frame needs base_frame'),
    ({'base_frame': 'base_link', 'camera_in_base': [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}, 'quaternion'),
    ({'base_frame': 'base_link', 'camera_in_base': [1.0, 2.0]}, '7 finite numbers'),
    ({'base_frame': 'odom', 'odom_frame': 'odom'}, 'must differ'),
])
def test_contradictory_frame_parameters_fail_at_start_up_with_the_reason(rclpy_context, parameters, reason) -> None:
    from ici_geometry.errors import InvalidInput

    with pytest.raises(InvalidInput, match=reason):
        start_localizer(rclpy_context, map_file=str(BAG) + '_map.yaml', **parameters).destroy_node()


def test_a_bug_in_the_tf_output_is_counted_and_never_costs_the_pose(rclpy_context, monkeypatch) -> None:
    from test_node_parameters import WADHAM_MAP, serialized_cloud, wadham_frame

    localizer = start_localizer(rclpy_context, map_file=WADHAM_MAP)
    try:
        def broken(*args, **kwargs):
            raise RuntimeError('a bug')

        monkeypatch.setattr(localizer.transforms, 'publish', broken)
        localizer._on_landmarks(serialized_cloud(wadham_frame()))
        assert localizer.stats.poses == 1 and localizer.transforms.counts['tf_errors'] == 1
    finally:
        localizer.destroy_node()
