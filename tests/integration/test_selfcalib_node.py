"""The ici_selfcalib node on a live graph: a track bag in, CameraInfo and a calibration YAML out.

Tolerance on kruppa_tracks (sigma = 1 px, 4 views, 300 points): the bundle
adjustment's own standard deviations (about 1 % of the focal lengths, 3 px on
the principal point here): every parameter within 4 of them.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import yaml
from graph_helpers import Collector, replay_through, spinning

from ici_geometry.scene import KRUPPA_INTRINSICS
from ici_msgs_shim import intrinsics_from_camera_info

REPO = Path(__file__).resolve().parents[2]
BAGS = REPO / 'bags'
pytestmark = pytest.mark.ros


def start_selfcalib(rclpy_context, **parameters):
    from rclpy.parameter import Parameter

    from ici_selfcalib.node import SelfCalibrationNode

    parameters.setdefault('landmarks_reliable', True)
    parameters.setdefault('landmarks_queue_depth', 100)
    parameters.setdefault('diagnostic_updater.period', 0.1)
    return SelfCalibrationNode(context=rclpy_context, parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])


def outputs(node):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import CameraInfo

    from ici_msgs_shim.qos import LATCHED, to_rclpy

    collector = Collector(node, {'/diagnostics': DiagnosticArray})
    collector_latched = Collector(node, {'/camera_info': CameraInfo}, qos=to_rclpy(LATCHED))
    collector.messages = collector_latched.messages | collector.messages
    return collector, collector_latched


@contextmanager
def replayed(make_node, rclpy_context, node, bag: str, topic: str, rate: float) -> Iterator[tuple]:
    """Spin ``node`` with a probe, replay ``topic`` of ``bag`` into it; yields the probe's
    (diagnostics, camera_info) collectors while the graph still spins; destroys ``node`` after."""
    probe = make_node(f'{bag}_probe')
    collectors = outputs(probe)
    try:
        with spinning(rclpy_context, node, probe):
            replay_through(make_node(f'{bag}_replay'), BAGS / bag, rate=rate, topics=[topic])
            yield collectors
    finally:
        node.destroy_node()


def diagnosed(collector, **expected) -> bool:
    """Whether the latest /diagnostics message carries these values."""
    messages = collector.messages['/diagnostics']
    if not messages:
        return False
    values = {v.key: v.value for v in messages[-1].status[0].values}
    return all(values.get(k) == v for k, v in expected.items())


def test_kruppa_bag_gives_camera_info_and_yaml_within_the_stated_uncertainty(make_node, rclpy_context, tmp_path) -> None:
    output = tmp_path / 'camera.yaml'
    node = start_selfcalib(rclpy_context, image_width=640, image_height=480, output_yaml=str(output), camera_name='sim')
    with replayed(make_node, rclpy_context, node, 'kruppa_tracks', '/landmarks', rate=4.0) as (diagnostics, infos):
        # the last calibration uses all 4 keyframes (the 3-keyframe one may be folded into it)
        deadline = time.monotonic() + 60
        while not diagnosed(diagnostics, keyframes='4', calibrated_keyframes='4', calibrating='False') \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        infos.wait_for('/camera_info', 1, timeout_s=10)
    calibration = node.session.last
    assert calibration is not None, node.session.last_reason
    _, frame, intrinsics, size = intrinsics_from_camera_info(infos.messages['/camera_info'][-1])
    assert frame == 'camera_optical_frame' and size == (640, 480)
    truth = KRUPPA_INTRINSICS
    for name in ('fx', 'fy', 'u0', 'v0'):
        error = abs(getattr(intrinsics, name) - getattr(truth, name))
        assert error < 4 * calibration.std[name], f'{name}: off by {error:.2f} px, std {calibration.std[name]:.2f}'
    saved = yaml.safe_load(output.read_text())
    assert saved['camera_name'] == 'sim' and (saved['image_width'], saved['image_height']) == (640, 480)
    assert np.allclose(np.reshape(saved['camera_matrix']['data'], (3, 3)), intrinsics.K)
    assert saved['distortion_model'] == 'plumb_bob' and saved['distortion_coefficients']['data'] == [0.0] * 5
    status = diagnostics.messages['/diagnostics'][-1].status[0]
    values = {v.key: v.value for v in status.values}
    assert status.level == b'\x00' and values['keyframes'] == '4' and 'std_fx' in values


def test_planar_motion_bag_is_withheld_with_the_reason(make_node, rclpy_context) -> None:
    node = start_selfcalib(rclpy_context, image_width=768, image_height=576, keyframe_parallax_px=5.0, refine=False)
    with replayed(make_node, rclpy_context, node, 'model_house', '/landmarks', rate=10.0) as (diagnostics, infos):
        deadline = time.monotonic() + 60
        while node.session.frames_seen < 10 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert node.worker.wait_idle(timeout_s=60)
    reason, keyframes = node.session.last_reason, len(node.session.keyframes)
    assert keyframes >= 3
    assert infos.messages['/camera_info'] == []
    assert 'degenerate' in reason
    status = diagnostics.messages['/diagnostics'][-1].status[0]
    assert status.level == b'\x02' and 'degenerate' in status.message


def test_reset_starts_over_and_missing_image_size_is_an_error(rclpy_context) -> None:
    from std_srvs.srv import Trigger

    with pytest.raises(ValueError, match='image_width and image_height'):
        start_selfcalib(rclpy_context)
    node = start_selfcalib(rclpy_context, image_width=640, image_height=480)
    try:
        node.session.keyframes.append({1: (0.0, 0.0)})
        assert '/ici_selfcalib/reset' in dict(node.get_service_names_and_types())  # private to the node
        response = node._on_reset(Trigger.Request(), Trigger.Response())
        assert response.success and node.session.keyframes == []
    finally:
        node.destroy_node()


@pytest.mark.slow
def test_fountain_image_bag_gives_camera_info_within_two_percent_focal_five_percent_principal_point(
        make_node, rclpy_context) -> None:
    """source: image on fountain_p11_images (11 mono8 images, 768x512): SIFT keyframes, tracks, Kruppa, BA.

    The issue's real-data tolerances (focal 2 %, principal point 5 % of the image
    size) against the bag's own ground-truth CameraInfo; measured offline from
    the same images: 0.1-0.3 % focal, < 0.5 px principal point.
    """
    from ici_msgs_shim.bagio import read_messages

    truth = next(intrinsics_from_camera_info(m)[2] for topic, _, m in read_messages(BAGS / 'fountain_p11_images')
                 if topic == '/ground_truth/camera_info')
    node = start_selfcalib(rclpy_context, source='image', image_reliable=True, image_queue_depth=20,
                           keyframe_parallax_px=10.0)
    with replayed(make_node, rclpy_context, node, 'fountain_p11_images', '/image', rate=4.0) as (_, infos):
        deadline = time.monotonic() + 120
        while (node.session is None or node.session.frames_seen < 11) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert node.worker.wait_idle(timeout_s=240)
        infos.wait_for('/camera_info', 1, timeout_s=10)
    session = node.session
    assert session.last is not None, session.last_reason
    assert session.calibrated_keyframes == len(session.keyframes) >= 8
    _, frame, intrinsics, size = intrinsics_from_camera_info(infos.messages['/camera_info'][-1])
    assert frame == 'camera_optical_frame' and size == (768, 512)
    assert abs(intrinsics.fx / truth.fx - 1) < 0.02 and abs(intrinsics.fy / truth.fy - 1) < 0.02
    assert abs(intrinsics.u0 - truth.u0) < 0.05 * 768 and abs(intrinsics.v0 - truth.v0) < 0.05 * 512


def test_bad_images_are_counted_and_the_node_keeps_going(rclpy_context) -> None:
    from rclpy.serialization import serialize_message

    from ici_msgs_shim import RclpyBackend
    from ici_msgs_shim.images import image_to_msg

    node = start_selfcalib(rclpy_context, source='image')
    try:
        blank = image_to_msg(RclpyBackend(), 5, 'cam', np.zeros((48, 64), np.uint8), 'mono8')
        node._on_image(serialize_message(blank))  # the first image fixes the size; no features, no keyframe
        assert node.tracker.wait_idle(10.0)  # features are tracked off the executor
        assert node.image_size == (64, 48) and node.session.frames_seen == 1 and node.rejected_messages == 0
        wrong_size = image_to_msg(RclpyBackend(), 6, 'cam', np.zeros((10, 10), np.uint8), 'mono8')
        node._on_image(serialize_message(wrong_size))
        wrong_encoding = image_to_msg(RclpyBackend(), 7, 'cam', np.zeros((48, 64), np.uint8), 'mono8')
        wrong_encoding.encoding = '16UC1'
        node._on_image(serialize_message(wrong_encoding))
        node._on_image(b'\x00\x01garbage')
        assert node.tracker.wait_idle(10.0)
        assert node.rejected_messages == 3 and node.session.frames_seen == 1
        assert 'rejected message' in node.session.last_reason
    finally:
        node.destroy_node()
    with pytest.raises(ValueError, match="source must be 'landmarks' or 'image'"):
        start_selfcalib(rclpy_context, source='video')


def test_a_zooming_camera_is_refused_with_the_reason_not_calibrated(rclpy_context) -> None:
    """synthetic_zoom: the focal length goes 600 -> 1100 px. A constant K from it (it used to publish
    fx 1288 px with 0.7 % std) is refused; diagnostics name the zoom and the localizer's per-frame answer."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from ici_msgs_shim import RclpyBackend, observations_from_cloud, observations_to_cloud
    from ici_msgs_shim.bagio import read_messages

    node = start_selfcalib(rclpy_context, image_width=640, image_height=480)
    try:
        for _, _, msg in read_messages(BAGS / 'synthetic_zoom', ['/landmarks']):  # requests coalesce meanwhile
            node._on_landmarks(serialize_message(observations_to_cloud(RclpyBackend(), observations_from_cloud(msg))))
        assert node.worker.wait_idle(120.0)
        node.worker.request()  # the last run sees every keyframe
        assert node.worker.wait_idle(60.0)
        session = node.session
        assert len(session.keyframes) >= 8 and session.calibrations >= 2
        assert session.last is None and session.last_reason.startswith('intrinsics not constant')
        assert "ici_localizer's per-frame intrinsics" in session.last_reason
        # the tolerance is a parameter, and allowing 100 % variation turns the constancy test off; the
        # average K of a 600 -> 1100 px zoom is still not published, because its covariance says what it is
        # worth: the views' jackknife sees the zoom as the spread between view groups (std of fy 8 %
        # against the 5 % limit here; the zoom spans 60 %, so no machine's rounding brings it under)
        assert node.set_parameters([Parameter('max_focal_variation', value=1.0)])[0].successful
        node.worker.request()
        assert node.worker.wait_idle(60.0) and session.last is None
        assert session.last_reason.startswith('ill-conditioned'), session.last_reason
        # ... and with that limit raised as well the meaningless average is published, with its large std
        assert node.set_parameters([Parameter('max_relative_std', value=1.0)])[0].successful
        node.worker.request()
        assert node.worker.wait_idle(60.0) and session.last is not None
        assert session.last.std['fy'] > 0.05 * session.last.fy
    finally:
        node.destroy_node()


def test_a_calibration_the_session_refutes_later_is_withdrawn(rclpy_context, monkeypatch) -> None:
    """kruppa_tracks is calibrated and served; then a window refutes constant intrinsics (a zoom): the
    served camera_info is replaced by an uncalibrated one (K = 0, latched) and diagnostics say why,
    instead of the old K standing while the lens moves."""
    from rclpy.serialization import serialize_message

    from ici_msgs_shim import RclpyBackend, observations_from_cloud, observations_to_cloud
    from ici_msgs_shim.bagio import read_messages
    from ici_msgs_shim.poses import is_uncalibrated
    from ici_selfcalib.session import Assessment

    node = start_selfcalib(rclpy_context, image_width=640, image_height=480)
    published = []
    monkeypatch.setattr(node.camera_info_publisher, 'publish', published.append)
    try:
        for _, _, msg in read_messages(BAGS / 'kruppa_tracks', ['/landmarks']):
            node._on_landmarks(serialize_message(observations_to_cloud(RclpyBackend(), observations_from_cloud(msg))))
        assert node.worker.wait_idle(120.0)
        node.worker.request()
        assert node.worker.wait_idle(60.0) and published and not is_uncalibrated(published[-1])
        assert node.served[0].startswith('calibrated from')
        refuted = Assessment(None, 'intrinsics not constant: planted', refuted=True)
        monkeypatch.setattr(node.session, 'assess', lambda frames, served=None, **_: refuted)
        node.worker.request()
        assert node.worker.wait_idle(60.0)
        assert is_uncalibrated(published[-1]) and node.served is None and node.session.last is None
        statuses = []
        monkeypatch.setattr(node.diagnostics_publisher, 'publish', statuses.append)
        node._publish_diagnostics()
        status = statuses[-1].status[0]
        assert status.message == 'no calibration: intrinsics not constant: planted'
        assert {v.key: v.value for v in status.values}['serving'] == 'uncalibrated'
    finally:
        node.destroy_node()


def test_a_slow_image_does_not_block_reset_or_diagnostics(rclpy_context, monkeypatch) -> None:
    """Feature extraction runs on the tracker thread: while it works, reset answers at once; images
    arriving meanwhile wait, image_queue_depth of them (here 1), the older ones dropped and counted."""
    import threading

    from rclpy.serialization import serialize_message
    from std_srvs.srv import Trigger

    from ici_msgs_shim import RclpyBackend
    from ici_msgs_shim.images import image_to_msg
    from ici_selfcalib.session import ImageSession

    release = threading.Event()
    original = ImageSession.detect_features

    def slow(self, pixels):
        release.wait(30)  # a 12 MP SIFT
        return original(self, pixels)

    monkeypatch.setattr(ImageSession, 'detect_features', slow)
    node = start_selfcalib(rclpy_context, source='image', image_queue_depth=1)
    try:
        image = serialize_message(image_to_msg(RclpyBackend(), 5, 'cam', np.zeros((48, 64), np.uint8), 'mono8'))
        node._on_image(image)
        time.sleep(0.2)  # the tracker took the first; the next three queue and replace each other
        for _ in range(3):
            node._on_image(image)
        started = time.monotonic()
        response = node._on_reset(Trigger.Request(), Trigger.Response())
        node._publish_diagnostics()
        assert response.success and time.monotonic() - started < 1.0 and node.tracker.busy
        assert node.tracker.dropped == 2
        release.set()
        assert node.tracker.wait_idle(30.0)
        assert node.session is None or node.session.frames_seen <= 1  # what the reset left behind is discarded
    finally:
        release.set()
        node.destroy_node()


def _kruppa_calibrated(node) -> None:
    from rclpy.serialization import serialize_message

    from ici_msgs_shim import RclpyBackend, observations_from_cloud, observations_to_cloud
    from ici_msgs_shim.bagio import read_messages

    for _, _, msg in read_messages(BAGS / 'kruppa_tracks', ['/landmarks']):
        node._on_landmarks(serialize_message(observations_to_cloud(RclpyBackend(), observations_from_cloud(msg))))
    assert node.worker.wait_idle(60.0)
    node.worker.request()
    assert node.worker.wait_idle(60.0) and node.session.last is not None


def test_reset_replaces_the_latched_calibration_with_an_uncalibrated_camera_info(make_node, rclpy_context) -> None:
    """Late joiners must not get the old lens's K after a reset: the latched message becomes K = 0."""
    from sensor_msgs.msg import CameraInfo
    from std_srvs.srv import Trigger

    from ici_msgs_shim.poses import is_uncalibrated
    from ici_msgs_shim.qos import LATCHED, to_rclpy

    node = start_selfcalib(rclpy_context, image_width=640, image_height=480)
    try:
        _kruppa_calibrated(node)
        node._on_reset(Trigger.Request(), Trigger.Response())
        late = make_node('late_joiner')
        infos = Collector(late, {'/camera_info': CameraInfo}, qos=to_rclpy(LATCHED))
        with spinning(rclpy_context, node, late):
            received = infos.wait_for('/camera_info', 1, timeout_s=20)
        assert len(received) == 1 and is_uncalibrated(received[0]) and (received[0].width, received[0].height) == (640, 480)
        assert node.session.last is None and node.served is None
    finally:
        node.destroy_node()


def test_an_unwritable_output_yaml_is_an_error_in_diagnostics(rclpy_context, tmp_path: Path) -> None:
    from ici_msgs_shim.diagnostics import ERROR

    node = start_selfcalib(rclpy_context, image_width=640, image_height=480, output_yaml=str(tmp_path / 'no' / 'dir' / 'c.yaml'))
    published = []
    node.diagnostics_publisher.publish = published.append  # what the timer would send
    try:
        _kruppa_calibrated(node)
        node._publish_diagnostics()
        status = published[-1].status[0]
        assert status.level == bytes([ERROR]) and 'cannot write output_yaml' in status.message
    finally:
        node.destroy_node()


def test_the_saved_calibration_is_served_again_after_a_restart(make_node, rclpy_context, tmp_path: Path) -> None:
    from sensor_msgs.msg import CameraInfo

    from ici_msgs_shim.qos import LATCHED, to_rclpy

    output = tmp_path / 'camera.yaml'
    node = start_selfcalib(rclpy_context, image_width=640, image_height=480, output_yaml=str(output))
    try:
        _kruppa_calibrated(node)
        saved = node.session.last
    finally:
        node.destroy_node()
    restarted = start_selfcalib(rclpy_context, image_width=640, image_height=480, output_yaml=str(output))
    other_size = start_selfcalib(rclpy_context, image_width=800, image_height=600, output_yaml=str(output))
    try:
        late = make_node('restart_listener')
        infos = Collector(late, {'/camera_info': CameraInfo}, qos=to_rclpy(LATCHED))
        with spinning(rclpy_context, restarted, other_size, late):
            received = infos.wait_for('/camera_info', 1, timeout_s=20)
            time.sleep(0.5)
        assert len(infos.messages['/camera_info']) == 1  # the 800x600 node did not serve a 640x480 calibration
        _, _, intrinsics, size = intrinsics_from_camera_info(received[0])
        assert size == (640, 480) and abs(intrinsics.fx - saved.fx) < 1e-6 * saved.fx
        assert restarted.served[0].startswith('saved in') and other_size.served is None
    finally:
        restarted.destroy_node()
        other_size.destroy_node()


def test_a_publisher_whose_qos_cannot_match_is_reported_not_silent(make_node, rclpy_context) -> None:
    """Images are subscribed reliably by default (big ones are lost best effort); a best-effort camera
    driver then never reaches the node, and diagnostics must say why."""
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from ici_msgs_shim.diagnostics import ERROR

    node = start_selfcalib(rclpy_context, source='image', image_reliable=True)
    camera = make_node('best_effort_camera')
    camera.create_publisher(Image, '/image', qos_profile_sensor_data)
    published = []
    node.diagnostics_publisher.publish = published.append
    try:
        with spinning(rclpy_context, node, camera):
            deadline = time.monotonic() + 20
            while node.input_health.incompatible == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
        node._publish_diagnostics()
        status = published[-1].status[0]
        assert status.level == bytes([ERROR]) and 'cannot match (RELIABILITY)' in status.message
    finally:
        node.destroy_node()


def test_set_camera_info_is_served_and_stored_at_the_camera_info_url(rclpy_context, tmp_path: Path) -> None:
    """As camera_info_manager: ~/set_camera_info serves the calibration and writes it to camera_info_url."""
    from sensor_msgs.srv import SetCameraInfo

    from ici_geometry import Intrinsics
    from ici_msgs_shim import RclpyBackend, camera_info
    from ici_msgs_shim.camera_yaml import read_camera_yaml

    node = start_selfcalib(rclpy_context, image_width=640, image_height=480, camera_name='front',
                           camera_info_url=f'file://{tmp_path}/calib/${{NAME}}.yaml')
    published = []
    node.camera_info_publisher.publish = published.append
    try:
        given = Intrinsics(812.5, 805.0, 321.0, 238.5)
        request = SetCameraInfo.Request()
        request.camera_info = camera_info(RclpyBackend(), 5, 'front_optical', given, (640, 480))
        response = node._on_set_camera_info(request, SetCameraInfo.Response())
        assert response.success, response.status_message
        name, stored, size = read_camera_yaml(tmp_path / 'calib' / 'front.yaml')  # the directory is created
        assert (name, size) == ('front', (640, 480))
        assert (stored.fx, stored.fy, stored.u0, stored.v0) == pytest.approx((812.5, 805.0, 321.0, 238.5))
        assert intrinsics_from_camera_info(published[-1])[2].fx == pytest.approx(812.5)
        assert node.served[0] == 'set by set_camera_info'
        request.camera_info = camera_info(RclpyBackend(), 6, 'front_optical', given, (320, 240))
        refused = node._on_set_camera_info(request, SetCameraInfo.Response())
        assert not refused.success and 'images are 640x480' in refused.status_message
        request.camera_info = camera_info(RclpyBackend(), 7, 'front_optical', None, (640, 480))
        assert not node._on_set_camera_info(request, SetCameraInfo.Response()).success  # uncalibrated
        for garbage in ([-812.5, 0, 321, 0, 805, 238.5, 0, 0, 1], [1e300, 0, 321, 0, 1e300, 238.5, 0, 0, 1],
                        [812.5, 0, 5e4, 0, 805, 238.5, 0, 0, 1], [float('nan')] * 9):
            request.camera_info = camera_info(RclpyBackend(), 8, 'front_optical', given, (640, 480))
            request.camera_info.k = [float(v) for v in garbage]
            refused = node._on_set_camera_info(request, SetCameraInfo.Response())
            assert not refused.success and refused.status_message.startswith('not set'), garbage
        assert len(published) == 1
        from rclpy.parameter import Parameter

        assert not node.set_parameters([Parameter('camera_info_url', value='package://x/cam.yaml')])[0].successful
    finally:
        node.destroy_node()


def test_an_accepted_calibration_is_committed_to_the_driver(rclpy_context, make_node) -> None:
    """commit_service: the driver's set_camera_info receives the calibration, as camera_calibration sends it."""
    from sensor_msgs.srv import SetCameraInfo

    from ici_geometry import Camera, Distortion, Intrinsics

    CAMERA = Camera(Intrinsics(800.0, 790.0, 320.0, 240.0), Distortion('plumb_bob', (-0.1, 0.01)), (640, 480))  # noqa: N806
    received = []

    def driver_set_camera_info(request, response):
        received.append(request.camera_info)
        response.success, response.status_message = True, 'stored'
        return response

    driver = make_node('fake_camera')
    driver.create_service(SetCameraInfo, '/fake_camera/set_camera_info', driver_set_camera_info)
    node = start_selfcalib(rclpy_context, image_width=640, image_height=480, commit_service='/fake_camera/set_camera_info')
    absent = start_selfcalib(rclpy_context, image_width=640, image_height=480, commit_service='/nobody/set_camera_info')
    try:
        with spinning(rclpy_context, node, driver, absent):
            deadline = time.monotonic() + 10
            client = node._commit_clients.get('/fake_camera/set_camera_info')
            while (client is None or not client.service_is_ready()) and time.monotonic() < deadline:
                node._commit(CAMERA, 1, 'cam')  # creates the client, retries
                client = node._commit_clients['/fake_camera/set_camera_info']
                time.sleep(0.05)
            while not received and time.monotonic() < deadline:
                time.sleep(0.02)
            while node.commit_status.startswith('pending') and time.monotonic() < deadline:
                time.sleep(0.02)
            absent._commit(CAMERA, 1, 'cam')
        assert received and intrinsics_from_camera_info(received[-1])[2].fx == pytest.approx(800.0)
        assert list(received[-1].d) == [-0.1, 0.01, 0.0, 0.0, 0.0]  # the lens is committed with K
        assert received[-1].width == 640 and received[-1].height == 480
        assert node.commit_status == 'committed to /fake_camera/set_camera_info'
        assert 'is not available' in absent.commit_status
    finally:
        node.destroy_node()
        absent.destroy_node()
