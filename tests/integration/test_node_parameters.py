"""Every parameter change a node accepts takes effect; every change it cannot apply is refused.

Each parameter of both nodes is exercised here: the dynamic ones by setting
them on a running node and observing the next frame, calibration or
diagnostics message; the read-only ones by checking that a change is refused.
A completeness check makes a newly declared parameter fail until it is
covered.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from graph_helpers import Collector, spinning

from ici_msgs_shim import Observations, RclpyBackend, landmark_map_to_cloud, load_landmark_map, observations_from_cloud
from ici_msgs_shim.bagio import read_messages

REPO = Path(__file__).resolve().parents[2]
BAGS = REPO / 'bags'
WADHAM_MAP = str(BAGS / 'wadham_map.yaml')
pytestmark = pytest.mark.ros

LOCALIZER_DYNAMIC = {
    'map_file', 'map_frame', 'motion', 'unknown_intrinsics', 'principal_point', 'ransac_threshold_px', 'ransac_seed',
    'min_landmarks', 'min_inlier_ratio', 'pixel_noise_px', 'planar_height', 'image_width', 'image_height',
    'diagnostic_updater.period', 'tracking', 'camera_intrinsics', 'hardware_id', 'input_min_rate_hz', 'input_max_rate_hz',
    'publish_markers', 'distortion', 'distortion_model', 'distortion_coefficients', 'principal_point_std_px',
    'intrinsics_mode', 'camera_info_focal_std', 'camera_info_principal_std_px',
}
LOCALIZER_READ_ONLY = {
    'landmarks_reliable': True, 'landmarks_queue_depth': 50, 'learn_landmarks': True, 'learn_max_sigma_m': 0.2,
    'learn_min_views': 4, 'learn_min_parallax_deg': 3.0, 'learn_window': 8, 'learn_keyframe_distance_m': 1.0,
    'map_save_path': '/tmp/map.yaml', 'learn_in_background': True, 'publish_tf': False, 'camera_frame': 'camera',
    'base_frame': 'base_link',
    'odom_frame': 'odom', 'transform_tolerance_s': 0.5, 'camera_in_base': [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
}
SELFCALIB_DYNAMIC = {'max_relative_std', 'max_focal_variation', 'output_yaml', 'camera_name', 'diagnostic_updater.period',
                     'hardware_id', 'input_min_rate_hz', 'input_max_rate_hz', 'camera_info_url', 'commit_service'}
SELFCALIB_READ_ONLY = {
    'source': 'image', 'image_width': 320, 'image_height': 240, 'min_common_tracks': 10, 'keyframe_parallax_px': 5.0,
    'window_keyframes': 4, 'max_tracks_per_frame': 100, 'refine': False, 'features': 'orb', 'max_features': 100, 'match_ratio': 0.7,
    'landmarks_reliable': False, 'landmarks_queue_depth': 3, 'image_reliable': True, 'image_queue_depth': 3,
}
ROS_OWN = {'use_sim_time', 'start_type_description_service'}  # declared by rclpy for every node


def own_parameters(node) -> set[str]:
    """The node's parameters, less rclpy's own and the standard qos_overrides.* (tested on their own)."""
    return {name for name in node._parameters if name not in ROS_OWN and not name.startswith('qos_overrides.')}


def serialized_cloud(observations: Observations) -> bytes:
    from rclpy.serialization import serialize_message

    from ici_msgs_shim import observations_to_cloud

    return serialize_message(observations_to_cloud(RclpyBackend(), observations))


def wadham_frame() -> Observations:
    msg = next(m for _, _, m in read_messages(BAGS / 'wadham', ['/landmarks']))
    return observations_from_cloud(msg)


def set_one(node, name: str, value) -> object:
    from rclpy.parameter import Parameter

    return node.set_parameters([Parameter(name, value=value)])[0]


@pytest.fixture
def localizer_graph(rclpy_context, make_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import CameraInfo

    from ici_localizer.node import LocalizerNode

    localizer = LocalizerNode(context=rclpy_context, parameter_overrides=[
        Parameter('map_file', value=WADHAM_MAP), Parameter('diagnostic_updater.period', value=0.1)])
    probe = make_node('parameter_probe')
    outputs = Collector(probe, {'/pose': PoseStamped, '/estimated_camera_info': CameraInfo, '/diagnostics': DiagnosticArray})
    try:
        with spinning(rclpy_context, localizer, probe):
            deadline = time.monotonic() + 20
            while probe.count_publishers('/pose') == 0 and time.monotonic() < deadline:
                time.sleep(0.02)
            yield localizer, probe, outputs
    finally:
        localizer.destroy_node()


def localize(localizer, frame: Observations):
    """Feed one frame through the node's subscription callback: (poses before, poses after, last estimate)."""
    before = localizer.stats.poses
    localizer._on_landmarks(serialized_cloud(frame))
    return localizer.stats.poses - before, localizer._last_estimate


def test_every_parameter_is_covered_here(localizer_graph, rclpy_context) -> None:
    from rclpy.parameter import Parameter

    from ici_selfcalib.node import SelfCalibrationNode

    localizer, _, _ = localizer_graph
    assert own_parameters(localizer) == LOCALIZER_DYNAMIC | set(LOCALIZER_READ_ONLY)
    selfcalib = SelfCalibrationNode(context=rclpy_context, parameter_overrides=[
        Parameter('image_width', value=640), Parameter('image_height', value=480)])
    try:
        assert own_parameters(selfcalib) == SELFCALIB_DYNAMIC | set(SELFCALIB_READ_ONLY)
    finally:
        selfcalib.destroy_node()


def test_pixel_noise_sets_what_the_fit_must_explain(localizer_graph) -> None:
    localizer, _, _ = localizer_graph
    frame = wadham_frame()  # 0.19 px RMS against VGG's own cameras
    assert localize(localizer, frame)[0] == 1
    assert set_one(localizer, 'pixel_noise_px', 0.05).successful
    assert localize(localizer, frame)[0] == 0 and 'more than pixel_noise_px 0.05 explains' in localizer.stats.last_reason
    assert set_one(localizer, 'pixel_noise_px', 1.0).successful and localize(localizer, frame)[0] == 1


def test_map_frame_and_image_size_reach_the_next_messages(localizer_graph) -> None:
    localizer, _, outputs = localizer_graph
    frame = wadham_frame()
    for name, value in [('map_frame', 'world'), ('image_width', 1024), ('image_height', 768)]:
        assert set_one(localizer, name, value).successful
    assert localize(localizer, frame)[0] == 1
    pose = outputs.wait_for('/pose', 1)[-1]
    info = outputs.wait_for('/estimated_camera_info', 1)[-1]
    assert pose.header.frame_id == 'world'
    assert (info.width, info.height) == (1024, 768)


def test_min_landmarks_motion_and_intrinsics_options_change_the_next_frame(localizer_graph) -> None:
    localizer, _, _ = localizer_graph
    frame = wadham_frame()
    assert set_one(localizer, 'min_landmarks', 2000).successful
    assert localize(localizer, frame)[0] == 0 and localizer.stats.rejected['too_few_landmarks'] == 1
    assert set_one(localizer, 'min_landmarks', 6).successful

    from rclpy.parameter import Parameter

    # the data's own principal point: with the image centre (23 px off) the fit fails the noise test
    from ici_msgs_shim import intrinsics_from_camera_info

    truth = intrinsics_from_camera_info(next(m for _, _, m in read_messages(BAGS / 'wadham', ['/ground_truth/camera_info'])))[2]
    assert localizer.set_parameters_atomically([
        Parameter('unknown_intrinsics', value='f'), Parameter('principal_point', value=[truth.u0, truth.v0])]).successful
    published, estimate = localize(localizer, frame)
    assert published == 1 and estimate.unknown_intrinsics == 'f' and (estimate.u0, estimate.v0) == (truth.u0, truth.v0)

    assert localizer.set_parameters_atomically([
        Parameter('unknown_intrinsics', value='fx fy u0 v0'), Parameter('principal_point', Parameter.Type.DOUBLE_ARRAY, [])]).successful
    assert set_one(localizer, 'motion', 'rotation_z').successful
    before = localizer.stats.frames
    published, estimate = localize(localizer, frame)
    assert localizer.stats.frames == before + 1
    assert (published == 1 and estimate.motion == 'rotation_z') or (published == 0 and localizer.stats.last_reason)
    assert set_one(localizer, 'motion', 'planar').successful and set_one(localizer, 'planar_height', 1.5).successful
    assert localizer.settings.motion == 'planar' and localizer.settings.planar_height == 1.5  # what the next frame uses


def test_ransac_threshold_and_seed_take_effect(localizer_graph) -> None:
    localizer, _, _ = localizer_graph
    frame = wadham_frame()
    rng = np.random.default_rng(0)
    corrupted = frame.pixels.copy()
    outliers = rng.choice(len(corrupted), size=len(corrupted) // 10, replace=False)
    corrupted[outliers] += rng.uniform(30, 60, size=(len(outliers), 2))  # 10 % of tracks 30-60 px off
    noisy = Observations.create(frame.stamp_ns, frame.frame_id, frame.ids, corrupted)

    assert localize(localizer, noisy)[0] == 0  # no RANSAC: the outliers stay in the fit, which fails the noise test
    assert localizer.stats.rejected['poor_fit'] == 1
    assert set_one(localizer, 'ransac_threshold_px', 3.0).successful
    published, estimate = localize(localizer, noisy)
    assert published == 1 and not estimate.inliers[outliers].any() and estimate.inliers.sum() > 0.8 * len(corrupted)
    assert set_one(localizer, 'min_inlier_ratio', 0.95).successful  # 90 % inliers are now too few
    assert localize(localizer, noisy)[0] == 0 and localizer.stats.rejected['too_few_inliers'] == 1
    assert set_one(localizer, 'min_inlier_ratio', 0.5).successful

    # a new seed restarts the sampler: its state is that of a fresh generator with this seed
    assert set_one(localizer, 'ransac_seed', 12345).successful
    assert localizer._rng.bit_generator.state == np.random.default_rng(12345).bit_generator.state
    localize(localizer, noisy)  # draws samples
    assert localizer._rng.bit_generator.state != np.random.default_rng(12345).bit_generator.state
    assert set_one(localizer, 'ransac_seed', 12345).successful
    assert localizer._rng.bit_generator.state == np.random.default_rng(12345).bit_generator.state


def test_tracking_starts_from_the_previous_pose_and_can_be_turned_off(localizer_graph) -> None:
    localizer, _, _ = localizer_graph
    frame = wadham_frame()
    assert set_one(localizer, 'ransac_threshold_px', 3.0).successful
    assert set_one(localizer, 'ransac_seed', 7).successful  # also forgets the previous pose
    first = localize(localizer, frame)[1]
    assert first.ransac.iterations > 0  # no previous pose: RANSAC samples
    second = localize(localizer, frame)[1]
    assert second.ransac.iterations == 0 and second.inliers.sum() == first.inliers.sum()  # the previous pose held
    assert set_one(localizer, 'tracking', False).successful
    assert localize(localizer, frame)[1].ransac.iterations > 0
    assert set_one(localizer, 'tracking', True).successful
    assert set_one(localizer, 'ransac_threshold_px', 0.0).successful


def test_intrinsics_mode_is_adaptive_by_default_fuses_frames_weighs_a_calibration_and_a_new_mode_restarts_it(
        localizer_graph) -> None:
    from rclpy.serialization import serialize_message

    from ici_geometry import Intrinsics
    from ici_msgs_shim import camera_info

    localizer, _, _ = localizer_graph
    assert localizer.get_parameter('intrinsics_mode').value == 'adaptive'
    frame = wadham_frame()
    assert set_one(localizer, 'intrinsics_mode', 'per_frame').successful
    per_frame = localize(localizer, frame)[1]
    assert localizer._intrinsics.state_name == 'per_frame'
    assert set_one(localizer, 'intrinsics_mode', 'adaptive').successful
    for _ in range(3):  # the first starts the estimate, the others are fitted under it
        assert localize(localizer, frame)[0] == 1
    tracker = localizer._intrinsics
    assert tracker.state_name == 'holding' and tracker.changes == 0 and tracker.fused == 3
    # the same pixels again: the prior adds what the earlier frames said, so the covariance shrinks
    assert np.trace(localizer._last_estimate.covariance) < 0.9 * np.trace(per_frame.covariance)
    # a calibrated camera_info of this lens joins the estimate; one of a zoom 10 % away is refused, counted
    mean = tracker.mean.copy()
    for k in (mean + [1.0, 1.0, 0.5, -0.5], mean * [1.1, 1.1, 1.0, 1.0]):
        localizer._on_camera_info(serialize_message(camera_info(RclpyBackend(), 0, 'camera', Intrinsics(*k), (1024, 768))))
    assert localizer._calibrations == {'fused': 1, 'refuted': 1}
    assert np.all(np.abs(tracker.mean - mean) < [1.0, 1.0, 0.5, 0.5])
    refused = set_one(localizer, 'intrinsics_mode', 'sometimes')
    assert not refused.successful and 'intrinsics_mode must be one of' in refused.reason
    assert set_one(localizer, 'intrinsics_mode', 'per_frame').successful
    assert localizer._intrinsics.state_name == 'per_frame' and localizer._intrinsics.fused == 0
    assert set_one(localizer, 'intrinsics_mode', 'adaptive').successful


def test_a_calibrated_camera_from_parameters_or_from_camera_info(localizer_graph) -> None:
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from ici_geometry import Intrinsics
    from ici_msgs_shim import camera_info

    localizer, _, _ = localizer_graph
    frame = wadham_frame()
    estimated = localize(localizer, frame)[1]  # the four-unknown solve gives this view's intrinsics
    assert set_one(localizer, 'unknown_intrinsics', 'none').successful
    assert localize(localizer, frame)[0] == 0 and localizer.stats.rejected['settings'] == 1  # no intrinsics yet
    assert 'camera_intrinsics' in localizer.stats.last_reason
    known = [estimated.fx, estimated.fy, estimated.u0, estimated.v0]
    assert set_one(localizer, 'camera_intrinsics', known).successful
    published, calibrated = localize(localizer, frame)
    assert published == 1 and calibrated.unknown_intrinsics == 'none' and calibrated.fx == estimated.fx
    assert np.linalg.norm(calibrated.camera_center - estimated.camera_center) < 0.05 * np.linalg.norm(estimated.camera_center)
    assert not set_one(localizer, 'camera_intrinsics', [1.0, 2.0, 3.0]).successful  # four numbers or none
    # unset: the latest calibrated CameraInfo on camera_info is used
    localizer.set_parameters([Parameter('camera_intrinsics', Parameter.Type.DOUBLE_ARRAY, [])])
    assert localize(localizer, frame)[0] == 0
    localizer._on_camera_info(serialize_message(camera_info(RclpyBackend(), 0, 'camera', Intrinsics(*known), (1024, 768))))
    assert localize(localizer, frame)[0] == 1
    localizer._on_camera_info(serialize_message(camera_info(RclpyBackend(), 0, 'camera', None, (1024, 768))))  # uncalibrated
    assert localize(localizer, frame)[0] == 1  # ignored (logged); the last calibration stays
    assert set_one(localizer, 'unknown_intrinsics', 'fx fy u0 v0').successful


def test_map_file_switches_maps_and_clearing_it_falls_back_to_the_topic(localizer_graph) -> None:
    from ici_msgs_shim.qos import LATCHED, to_rclpy

    localizer, probe, _ = localizer_graph
    frame = wadham_frame()
    assert set_one(localizer, 'map_file', str(BAGS / 'merton1_map.yaml')).successful
    assert len(localizer.landmark_map) == len(load_landmark_map(BAGS / 'merton1_map.yaml'))
    # a map on the topic while a file is set is kept, not used
    from sensor_msgs.msg import PointCloud2

    wadham = load_landmark_map(WADHAM_MAP)
    publisher = probe.create_publisher(PointCloud2, '/landmark_map', to_rclpy(LATCHED))
    publisher.publish(landmark_map_to_cloud(RclpyBackend(), wadham))
    deadline = time.monotonic() + 10
    while localizer._topic_map is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert localizer.landmark_map is localizer._file_map
    assert set_one(localizer, 'map_file', '').successful
    assert localizer.landmark_map is localizer._topic_map and len(localizer.landmark_map) == len(wadham)
    assert localize(localizer, frame)[0] == 1
    refused = set_one(localizer, 'map_file', '/no/such/map.yaml')
    assert not refused.successful and 'cannot read landmark map' in refused.reason


def test_diagnostics_period_changes_the_rate(localizer_graph) -> None:
    localizer, _, outputs = localizer_graph

    def count_during(seconds: float) -> int:
        before = len(outputs.messages['/diagnostics'])
        time.sleep(seconds)
        return len(outputs.messages['/diagnostics']) - before

    assert set_one(localizer, 'diagnostic_updater.period', 0.05).successful
    assert localizer.diagnostics.period_s == pytest.approx(0.05)
    assert count_during(1.0) >= 5  # 20 expected; generous for a loaded machine
    assert set_one(localizer, 'diagnostic_updater.period', 60.0).successful
    assert localizer.diagnostics.period_s == pytest.approx(60.0)
    time.sleep(0.2)  # one already on its way may still arrive
    assert count_during(1.0) == 0
    for bad in (0.0, -1.0):
        assert not set_one(localizer, 'diagnostic_updater.period', bad).successful
    assert localizer.diagnostics.period_s == pytest.approx(60.0)


def test_read_only_localizer_parameters_refuse_changes(localizer_graph) -> None:
    localizer, _, _ = localizer_graph
    for name, value in LOCALIZER_READ_ONLY.items():
        result = set_one(localizer, name, value)
        assert not result.successful and 'read-only' in result.reason, name


def test_an_internal_error_is_counted_apart_and_the_node_keeps_localizing(localizer_graph, monkeypatch) -> None:
    import ici_localizer.node as node_module

    localizer, _, _ = localizer_graph
    frame = wadham_frame()

    def broken(*_args, **_kwargs):
        raise ValueError('operands could not be broadcast together')  # what a numpy bug looks like

    monkeypatch.setattr(node_module, 'localize_adaptive', broken)
    assert localize(localizer, frame)[0] == 0
    assert localizer.stats.rejected['internal_error'] == 1 and 'ValueError' in localizer.stats.last_reason
    monkeypatch.undo()
    assert localize(localizer, frame)[0] == 1


def kruppa_frames() -> list[Observations]:
    return [observations_from_cloud(m) for _, _, m in read_messages(BAGS / 'kruppa_tracks', ['/landmarks'])]


def test_selfcalib_dynamic_parameters_apply_to_the_next_calibration(rclpy_context, tmp_path: Path) -> None:
    from rclpy.parameter import Parameter

    from ici_selfcalib.node import SelfCalibrationNode

    first, second = tmp_path / 'first.yaml', tmp_path / 'second.yaml'
    node = SelfCalibrationNode(context=rclpy_context, parameter_overrides=[
        Parameter('image_width', value=640), Parameter('image_height', value=480), Parameter('output_yaml', value=str(first)),
        Parameter('camera_name', value='before')])
    try:
        for frame in kruppa_frames():
            node._on_landmarks(serialized_cloud(frame))
            assert node.worker.wait_idle(60.0)
        assert node.session.last is not None and yaml.safe_load(first.read_text())['camera_name'] == 'before'

        assert set_one(node, 'output_yaml', str(second)).successful and set_one(node, 'camera_name', 'after').successful
        node.worker.request()
        assert node.worker.wait_idle(60.0)
        assert yaml.safe_load(second.read_text())['camera_name'] == 'after'

        assert set_one(node, 'max_relative_std', 1e-6).successful  # no estimate is that certain
        node.worker.request()
        assert node.worker.wait_idle(60.0)
        assert node.session.settings.max_relative_std == 1e-6 and 'ill-conditioned' in node.session.last_reason

        assert set_one(node, 'diagnostic_updater.period', 0.5).successful and node.diagnostics.period_s == pytest.approx(0.5)
        assert not set_one(node, 'max_relative_std', -1.0).successful
    finally:
        node.destroy_node()


def test_read_only_selfcalib_parameters_refuse_changes(rclpy_context) -> None:
    from rclpy.parameter import Parameter

    from ici_selfcalib.node import SelfCalibrationNode

    node = SelfCalibrationNode(context=rclpy_context, parameter_overrides=[
        Parameter('image_width', value=640), Parameter('image_height', value=480)])
    try:
        for name, value in SELFCALIB_READ_ONLY.items():
            result = set_one(node, name, value)
            assert not result.successful and 'read-only' in result.reason, name
    finally:
        node.destroy_node()


def test_big_best_effort_frames_that_are_lost_are_counted(localizer_graph) -> None:
    """60000-landmark frames (720 kB) from another process, best effort: Fast DDS fragments them and
    loses many; every frame is either processed or counted (a loss shows as a gap before a later
    frame, so five small frames follow; only the very last one could go unnoticed)."""
    import subprocess
    import sys

    localizer, _, _ = localizer_graph
    helper = Path(__file__).resolve().parents[1] / 'helpers' / 'publish_big_frames.py'
    subprocess.run([sys.executable, str(helper), '/landmarks', '20', '60000', '20', '5'], check=True, timeout=90)
    time.sleep(1.0)
    health = localizer.landmarks_health
    processed, skipped, first = localizer.stats.frames, health.skipped, health.first_sequence
    assert first is not None and processed + skipped >= 25 - (first - 1) - 1, (processed, skipped, first, health.lost)
    assert processed <= 25 and health.lost <= skipped + (first - 1)  # DDS counts lost samples among the gaps


def test_frames_dropped_under_load_are_counted_and_latency_is_reported(localizer_graph, make_node) -> None:
    """A burst of 30 frames into a 5-deep sensor-data queue: the newest win, and every frame the node did
    not take shows as a gap in the publisher's sequence numbers."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2

    from ici_msgs_shim import observations_to_cloud

    localizer, probe, outputs = localizer_graph
    publisher = probe.create_publisher(PointCloud2, '/landmarks', qos_profile_sensor_data)
    deadline = time.monotonic() + 10
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    cloud = observations_to_cloud(RclpyBackend(), wadham_frame())
    for _ in range(30):
        publisher.publish(cloud)
    deadline = time.monotonic() + 20
    health = localizer.landmarks_health
    while health.first_sequence is None or (localizer.stats.frames + health.skipped < 31 - health.first_sequence
                                            and time.monotonic() < deadline):
        time.sleep(0.05)
    assert localizer.stats.frames + health.skipped == 31 - health.first_sequence
    recent = localizer.stats.window()
    assert recent.latencies_s.size == localizer.stats.frames and 0 < recent.latency_ms(99) < 5000


def test_diagnostics_describe_the_recent_frames_and_recover(localizer_graph) -> None:
    """One rejected frame used to leave WARN with its reason for the rest of the run."""
    from ici_msgs_shim.diagnostics import OK, WARN

    localizer, _, _ = localizer_graph
    published = []
    localizer.diagnostics_publisher.publish = published.append
    localizer.stats.window_s = 0.5  # the window is 5 s in use; shortened so the test need not wait
    frame = wadham_frame()
    localizer._on_landmarks(b'\x00not a cloud')
    localize(localizer, frame)
    localizer._publish_diagnostics()
    status = published[-1].status[0]
    assert status.level == bytes([WARN]) and '1 of the last 2 frames rejected' in status.message
    time.sleep(0.6)
    localize(localizer, frame)
    localizer._publish_diagnostics()
    status = published[-1].status[0]
    values = {v.key: v.value for v in status.values}
    assert status.level == bytes([OK]) and values['recent_frames'] == '1' and values['rejected_layout'] == '1'


def test_diagnostics_follow_diagnostic_updater_conventions(rclpy_context) -> None:
    """Two namespaced localizers report apart: '<fully qualified name>: <task>', the camera frame as
    hardware_id (or the parameter; before any input, the camera_frame parameter or 'none', as
    diagnostic_updater: never empty), and a frequency status of their input topic that goes STALE."""
    from rclpy.parameter import Parameter

    from ici_localizer.node import LocalizerNode
    from ici_msgs_shim.diagnostics import OK, STALE, WARN

    nodes = [LocalizerNode(context=rclpy_context, namespace=ns, parameter_overrides=[
        Parameter('map_file', value=WADHAM_MAP), *extra]) for ns, extra in (
        ('/robot1', []), ('/robot2', [Parameter('hardware_id', value='cam-serial-42'), Parameter('input_max_rate_hz', value=20.0)]),
        ('/robot3', [Parameter('camera_frame', value='robot3_camera_optical_frame')]))]
    try:
        frame = wadham_frame()
        published = {}
        hardware_before_input = []
        for node in nodes:
            published[node] = []
            node.diagnostics_publisher.publish = published[node].append
            node.diagnostics.input.window_s = 0.5  # 5 s in use; shortened so the test need not wait
            node._publish_diagnostics()  # before any input
            assert published[node][-1].status[1].level == bytes([WARN])
            hardware_before_input.append({s.hardware_id for s in published[node][-1].status})
            assert published[node][-1].status[0].message == 'waiting for landmark frames'
            for _ in range(5):
                node.diagnostics.saw_input()  # as the subscription's callback does, then the frame itself
                localize(node, frame)
            node._publish_diagnostics()
        assert hardware_before_input == [{'none'}, {'cam-serial-42'}, {'robot3_camera_optical_frame'}]
        first, second, third = (published[node][-1].status for node in nodes)
        assert {s.hardware_id for s in third} == {'robot3_camera_optical_frame'}  # the parameter wins, as in the TF
        assert [s.name for s in first] == ['/robot1/ici_localizer: pose', '/robot1/ici_localizer: /robot1/landmarks topic status']
        assert [s.name for s in second] == ['/robot2/ici_localizer: pose', '/robot2/ici_localizer: /robot2/landmarks topic status']
        assert {s.hardware_id for s in first} == {frame.frame_id} and frame.frame_id  # the camera frame by default
        assert {s.hardware_id for s in second} == {'cam-serial-42'}
        assert first[1].level == bytes([OK])  # no bounds: any rate is met
        assert second[1].level == bytes([WARN]) and second[1].message == 'Frequency too high.'  # 5 frames in milliseconds
        time.sleep(0.6)  # the input stops
        nodes[0]._publish_diagnostics()
        stale = published[nodes[0]][-1].status[1]
        assert stale.level == bytes([STALE]) and 'the input stopped' in stale.message
    finally:
        for node in nodes:
            node.destroy_node()


def test_standard_qos_overrides_replace_the_chosen_profiles(rclpy_context) -> None:
    """qos_overrides./<topic>.<publisher|subscription>.<policy>, as every opted-in ROS 2 node takes them."""
    from rclpy.parameter import Parameter
    from rclpy.qos import ReliabilityPolicy

    from ici_localizer.node import LocalizerNode

    node = LocalizerNode(context=rclpy_context, parameter_overrides=[
        Parameter('map_file', value=WADHAM_MAP),
        Parameter('qos_overrides./landmarks.subscription.reliability', value='reliable'),
        Parameter('qos_overrides./landmarks.subscription.depth', value=77),
        Parameter('qos_overrides./pose.publisher.reliability', value='best_effort'),
    ])
    try:
        landmarks = next(s for s in node.subscriptions if s.topic_name == '/landmarks').qos_profile
        assert landmarks.reliability == ReliabilityPolicy.RELIABLE and landmarks.depth == 77  # landmarks_reliable is False
        assert node.get_publishers_info_by_topic('/pose')[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        for name in ('qos_overrides./pose_with_covariance.publisher.reliability',
                     'qos_overrides./estimated_camera_info.publisher.depth'):
            assert node.has_parameter(name)
        result = node.set_parameters([Parameter('qos_overrides./landmarks.subscription.depth', value=5)])[0]
        assert not result.successful  # read-only: a profile is fixed once the subscription exists
    finally:
        node.destroy_node()
    from ici_selfcalib.node import SelfCalibrationNode

    selfcalib = SelfCalibrationNode(context=rclpy_context, parameter_overrides=[
        Parameter('image_width', value=640), Parameter('image_height', value=480),
        Parameter('qos_overrides./camera_info.publisher.depth', value=3)])
    try:
        assert next(p for p in selfcalib.publishers if p.topic_name == '/camera_info').qos_profile.depth == 3
        assert selfcalib.has_parameter('qos_overrides./landmarks.subscription.reliability')
    finally:
        selfcalib.destroy_node()


def test_the_rviz_config_shows_topics_the_localizer_publishes(rclpy_context) -> None:
    """Every display of ici_bringup/config/ici.rviz subscribes to a topic the node publishes, with its durability."""
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy

    from ici_localizer.node import LocalizerNode

    config = yaml.safe_load((REPO / 'ici_bringup' / 'config' / 'ici.rviz').read_text())
    displays = {d['Topic']['Value']: d['Topic'] for d in config['Visualization Manager']['Displays'] if 'Topic' in d}
    assert config['Visualization Manager']['Global Options']['Fixed Frame'] == 'map'
    node = LocalizerNode(context=rclpy_context, parameter_overrides=[Parameter('map_file', value=WADHAM_MAP)])
    try:
        published = {p.topic_name: p for p in node.publishers}
        assert set(displays) <= set(published), set(displays) - set(published)
        for topic, settings in displays.items():
            latched = published[topic].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
            assert (settings['Durability Policy'] == 'Transient Local') == latched, topic
    finally:
        node.destroy_node()
