"""The managed (lifecycle) nodes on a live graph: every transition, through the nodes' own services.

Each node is taken through configure (refused with a bad parameter, then
accepted once it is fixed), activate (outputs appear), deactivate (input keeps
coming, nothing is processed or published, drops are counted and diagnostics
say so), activate again, cleanup (the node's topics leave the graph), configure
again and shutdown, calling ``<node>/change_state`` from a probe node as
``ros2 lifecycle set`` does. Then ``ici-bringup --managed``: both nodes reach
active and stop cleanly; a node that refuses to configure is one line and exit 2.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from graph_helpers import Collector, replay_through, spinning

from ici_msgs_shim.bagio import read_messages

REPO = Path(__file__).resolve().parents[2]
BAGS = REPO / 'bags'
BIN = Path(sys.executable).parent
WADHAM_MAP = str(BAGS / 'wadham_map.yaml')
pytestmark = pytest.mark.ros


def wait_until(condition: Callable[[], bool], timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.05)
    return condition()


class Lifecycle:
    """A probe's clients of one node's change_state and get_state, as ``ros2 lifecycle`` uses them."""

    def __init__(self, probe, node_name: str) -> None:
        from lifecycle_msgs.srv import ChangeState, GetState

        self.change_client = probe.create_client(ChangeState, f'{node_name}/change_state')
        self.state_client = probe.create_client(GetState, f'{node_name}/get_state')

    def _call(self, client, request):
        assert client.wait_for_service(timeout_sec=30.0), client.srv_name
        future = client.call_async(request)
        assert wait_until(future.done, 120.0), f'{client.srv_name}: no answer'  # configure loads the kernels
        return future.result()

    def change(self, label: str) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        return self._call(self.change_client, ChangeState.Request(transition=Transition(label=label))).success

    @property
    def state(self) -> str:
        """get_state, asked again while no answer comes (Fast DDS may drop the first ones, see ici_bringup.managed)."""
        from lifecycle_msgs.srv import GetState

        assert self.state_client.wait_for_service(timeout_sec=30.0), self.state_client.srv_name
        deadline = time.monotonic() + 120.0  # get_state waits while the node configures (the kernels)
        while time.monotonic() < deadline:
            future = self.state_client.call_async(GetState.Request())
            if wait_until(future.done, 5.0):
                return future.result().current_state.label
        raise AssertionError(f'{self.state_client.srv_name}: no answer')


@contextmanager
def feeding(probe, topic: str, messages: list, period_s: float = 0.1) -> Iterator[list[int]]:
    """Publish ``messages`` round and round (reliably) while the block runs; yields [messages published]."""
    from sensor_msgs.msg import PointCloud2

    publisher = probe.create_publisher(PointCloud2, topic, 100)
    sent, stop = [0], threading.Event()

    def run() -> None:
        while not stop.is_set():
            publisher.publish(messages[sent[0] % len(messages)])
            sent[0] += 1
            stop.wait(period_s)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield sent
    finally:
        stop.set()
        thread.join(timeout=5)
        # not destroyed here: the probe is being spun, and destroying an entity from another thread than the
        # executor's is the rclpy race the managed nodes guard against (ros2/rclpy#1284): it goes with the probe


def landmark_frames(bag: str) -> list:
    """The bag's landmark frames as rclpy PointCloud2 messages."""
    from ici_msgs_shim import RclpyBackend, observations_from_cloud, observations_to_cloud

    messages = read_messages(BAGS / bag, ['/landmarks'])
    return [observations_to_cloud(RclpyBackend(), observations_from_cloud(m)) for _, _, m in messages]


def latest_status(collector) -> tuple[int, str, dict[str, str]]:
    status = collector.messages['/diagnostics'][-1].status[0]
    return status.level[0], status.message, {v.key: v.value for v in status.values}


def diagnostics_after(collector, count: int, timeout_s: float = 20.0) -> tuple[int, str, dict[str, str]]:
    """The status of a diagnostics message published after the ``count`` already received."""
    assert wait_until(lambda: len(collector.messages['/diagnostics']) > count + 1, timeout_s)
    return latest_status(collector)


def topics_of(probe, node_name: str) -> set[str]:
    """The topics the node publishes or subscribes, as the graph sees them (lifecycle and ROS's own left out)."""
    names = {topic for topic, _ in probe.get_publisher_names_and_types_by_node(node_name, '/')}
    names |= {topic for topic, _ in probe.get_subscriber_names_and_types_by_node(node_name, '/')}
    return names - {'/rosout', '/parameter_events', f'/{node_name}/transition_event'}


def test_managed_localizer_through_every_transition(make_node, rclpy_context, tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import CameraInfo

    from ici_localizer.managed import ManagedLocalizerNode

    node = ManagedLocalizerNode(context=rclpy_context, parameter_overrides=[
        Parameter('map_file', value=str(tmp_path / 'missing_map.yaml')), Parameter('diagnostic_updater.period', value=0.1)])
    probe = make_node('lifecycle_localizer_probe')
    outputs = Collector(probe, {'/pose': PoseStamped, '/estimated_camera_info': CameraInfo, '/diagnostics': DiagnosticArray})
    lifecycle = Lifecycle(probe, 'ici_localizer')
    frames = landmark_frames('wadham')
    try:
        with spinning(rclpy_context, node, probe):
            # unconfigured: parameters are there, nothing else; a bad map_file is refused with its reason
            assert lifecycle.state == 'unconfigured' and node.get_parameter('landmarks_reliable').value is False
            assert not lifecycle.change('configure') and lifecycle.state == 'unconfigured'
            assert topics_of(probe, 'ici_localizer') == set()
            # start-up parameters can be set until configure, then no more
            assert node.set_parameters([Parameter('landmarks_reliable', value=True)])[0].successful
            assert node.set_parameters([Parameter('motion', value='teleport')])[0].successful  # checked at configure
            node.set_parameters([Parameter('map_file', value=WADHAM_MAP)])
            assert not lifecycle.change('configure')  # the map is fine now, the motion is not
            node.set_parameters([Parameter('motion', value='general')])
            assert lifecycle.change('configure') and lifecycle.state == 'inactive'
            assert wait_until(lambda: {'/pose', '/landmarks', '/diagnostics'} <= topics_of(probe, 'ici_localizer'))
            refused = node.set_parameters([Parameter('landmarks_reliable', value=False)])[0]
            assert not refused.successful and 'read at configure' in refused.reason
            assert not node.set_parameters([Parameter('motion', value='teleport')])[0].successful  # validated again
            # inactive: diagnostics say so
            level, message, values = diagnostics_after(outputs, len(outputs.messages['/diagnostics']))
            assert level == 1 and message.startswith('inactive') and values['lifecycle_state'] == 'inactive'

            assert lifecycle.change('activate') and lifecycle.state == 'active'
            with feeding(probe, '/landmarks', frames):
                assert wait_until(lambda: len(outputs.messages['/pose']) >= 5)
                assert wait_until(lambda: len(outputs.messages['/estimated_camera_info']) >= 5)
                level, message, values = diagnostics_after(outputs, len(outputs.messages['/diagnostics']))
                assert level == 0 and values['lifecycle_state'] == 'active', message

                # deactivated while frames keep coming: none is localized or published, each is counted
                assert lifecycle.change('deactivate') and lifecycle.state == 'inactive'
                time.sleep(0.5)  # frames in flight when it deactivated
                poses, frames_seen, dropped = len(outputs.messages['/pose']), node.stats.frames, node.activity.dropped
                assert wait_until(lambda: node.activity.dropped >= dropped + 10)
                assert len(outputs.messages['/pose']) == poses and node.stats.frames == frames_seen
                level, message, values = diagnostics_after(outputs, len(outputs.messages['/diagnostics']))
                assert level == 1 and 'dropped' in message and int(values['dropped_while_inactive']) >= dropped + 10

                assert lifecycle.change('activate')  # and again
                assert wait_until(lambda: len(outputs.messages['/pose']) >= poses + 5)
                assert lifecycle.change('deactivate')

            # cleanup: the node's topics leave the graph, its map is forgotten; then it configures again
            assert lifecycle.change('cleanup') and lifecycle.state == 'unconfigured'
            assert wait_until(lambda: topics_of(probe, 'ici_localizer') == set()), topics_of(probe, 'ici_localizer')
            assert node.landmark_map is None and list(node.timers) == []
            assert node.set_parameters([Parameter('landmarks_reliable', value=False)])[0].successful
            assert lifecycle.change('configure') and lifecycle.state == 'inactive'
            assert node.landmark_map is not None and len(node.landmark_map) == 1331
            assert wait_until(lambda: {'/pose', '/landmarks'} <= topics_of(probe, 'ici_localizer'))

            assert lifecycle.change('shutdown') and lifecycle.state == 'finalized'
            assert wait_until(lambda: topics_of(probe, 'ici_localizer') == set())
    finally:
        node.destroy_node()


def test_cleanup_while_an_executor_holds_a_wait_set_with_the_event_handlers(rclpy_context, make_node) -> None:
    """The race of a MultiThreadedExecutor (ros2/rclpy#1284), step by step: its thread has taken a QoS event
    handler of the landmarks subscription into a wait set when cleanup (the change_state callback, in another
    thread) destroys the subscription; the thread then adds the handler to the wait set. rclpy raised
    InvalidHandle there ("destruction was requested") and the executor died. The handlers now outlive their
    entity until the executor has released that wait set: adding them works, and the next round destroys them
    and takes the topic off the graph."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy  # as the executor builds its wait set

    from ici_localizer.managed import ManagedLocalizerNode

    node = ManagedLocalizerNode(context=rclpy_context, namespace='/race', parameter_overrides=[
        Parameter('map_file', value=WADHAM_MAP)])
    probe = make_node('race_probe')
    try:
        assert node.trigger_configure().to_label() == 'transition_success'
        landmarks = next(s for s in node.subscriptions if s.topic_name == '/race/landmarks')
        handlers = list(landmarks.event_handlers)
        assert handlers and all(h in node.waitables for h in handlers)
        for handler in handlers:  # the executor's thread: into its wait set's scope
            handler.__enter__()
        assert node.trigger_cleanup().to_label() == 'transition_success'  # the callback's thread
        assert not any(h in node.waitables for h in handlers)  # no later wait set takes them in
        wait_set = _rclpy.WaitSet(0, 0, 0, 0, 0, len(handlers), rclpy_context.handle)
        for handler in handlers:  # the executor's thread again
            handler.add_to_wait_set(wait_set)
            handler.__exit__(None, None, None)
        executor = SingleThreadedExecutor(context=rclpy_context)
        executor.add_node(node)
        executor.spin_once(timeout_sec=1.0)  # the guard's round: the handlers go, and the topic with them
        executor.shutdown()
        assert wait_until(lambda: '/race/landmarks' not in {
            t for t, _ in probe.get_subscriber_names_and_types_by_node('ici_localizer', '/race')}, 10.0)
    finally:
        node.destroy_node()


def test_managed_localizer_saves_its_learned_map_at_cleanup_and_shutdown(rclpy_context, tmp_path: Path) -> None:
    from rclpy.parameter import Parameter

    from ici_localizer.managed import ManagedLocalizerNode
    from ici_msgs_shim import load_landmark_map

    saved = tmp_path / 'learned.yaml'
    node = ManagedLocalizerNode(context=rclpy_context, parameter_overrides=[
        Parameter('map_file', value=WADHAM_MAP), Parameter('learn_landmarks', value=True),
        Parameter('map_save_path', value=str(saved))])
    try:
        assert node.trigger_configure().to_label() == 'transition_success'
        assert node.trigger_cleanup().to_label() == 'transition_success'
        assert len(load_landmark_map(saved)) == 1331  # no frame yet: the survey as it is
        saved.unlink()
        node.trigger_configure()
        node.trigger_shutdown()
        assert node.lifecycle_state == 'finalized' and saved.exists()
    finally:
        node.destroy_node()


def test_managed_selfcalib_through_every_transition(make_node, rclpy_context, tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import CameraInfo

    from ici_msgs_shim.qos import LATCHED, to_rclpy
    from ici_selfcalib.managed import ManagedSelfCalibrationNode

    output = tmp_path / 'camera.yaml'
    node = ManagedSelfCalibrationNode(context=rclpy_context, parameter_overrides=[
        Parameter('landmarks_reliable', value=True), Parameter('landmarks_queue_depth', value=100),
        Parameter('diagnostic_updater.period', value=0.1), Parameter('output_yaml', value=str(output))])
    probe = make_node('lifecycle_selfcalib_probe')
    diagnostics = Collector(probe, {'/diagnostics': DiagnosticArray})
    lifecycle = Lifecycle(probe, 'ici_selfcalib')
    frames = landmark_frames('kruppa_tracks')
    try:
        with spinning(rclpy_context, node, probe):
            # the landmarks source needs the image size: refused, then set (read at configure) and accepted
            assert not lifecycle.change('configure') and lifecycle.state == 'unconfigured'
            assert topics_of(probe, 'ici_selfcalib') == set()
            node.set_parameters([Parameter('image_width', value=640), Parameter('image_height', value=480)])
            assert lifecycle.change('configure') and lifecycle.state == 'inactive'
            assert wait_until(lambda: {'/camera_info', '/landmarks'} <= topics_of(probe, 'ici_selfcalib'))
            refused = node.set_parameters([Parameter('image_width', value=320)])[0]
            assert not refused.successful and 'read at configure' in refused.reason

            assert lifecycle.change('activate') and lifecycle.state == 'active'
            infos = Collector(probe, {'/camera_info': CameraInfo}, qos=to_rclpy(LATCHED))
            replay_through(make_node('lifecycle_kruppa_replay'), BAGS / 'kruppa_tracks', rate=4.0, topics=['/landmarks'])
            assert wait_until(lambda: node.session.frames_seen == 4)
            assert node.worker.wait_idle(120.0)
            node.worker.request()  # the last run sees every keyframe
            assert node.worker.wait_idle(120.0) and node.session.last is not None, node.session.last_reason
            assert wait_until(lambda: len(infos.messages['/camera_info']) >= 1) and output.exists()

            # deactivated while tracks keep coming: nothing is added or published, each message is counted
            assert lifecycle.change('deactivate') and lifecycle.state == 'inactive'
            published = len(infos.messages['/camera_info'])
            with feeding(probe, '/landmarks', frames):
                assert wait_until(lambda: node.activity.dropped >= 10)
            assert node.session.frames_seen == 4 and len(infos.messages['/camera_info']) == published
            level, message, values = diagnostics_after(diagnostics, len(diagnostics.messages['/diagnostics']))
            assert level == 1 and message.startswith('inactive') and int(values['dropped_while_inactive']) >= 10

            assert lifecycle.change('activate')  # and again: messages count once more
            calibrations = node.session.calibrations
            with feeding(probe, '/landmarks', frames[:1]):
                assert wait_until(lambda: node.session.frames_seen > 4)
            # the recalibration the new keyframe asks for (requested after the frame is counted: wait for it to
            # be done, not merely for an idle worker, or cleanup finds it running on a loaded machine)
            assert wait_until(lambda: node.session.calibrations > calibrations, 120.0) and node.worker.wait_idle(120.0)

            # cleanup: topics and services leave the graph, the workers stop, the session is forgotten
            assert lifecycle.change('deactivate') and lifecycle.change('cleanup') and lifecycle.state == 'unconfigured'
            assert wait_until(lambda: topics_of(probe, 'ici_selfcalib') == set()), topics_of(probe, 'ici_selfcalib')
            assert node.session is None and not node.worker._thread.is_alive() and not node.tracker._thread.is_alive()
            assert not any(name.endswith('/reset') for name, _ in probe.get_service_names_and_types_by_node('ici_selfcalib', '/'))

            # configured again, it takes up the calibration it saved, and publishes it only once active
            assert lifecycle.change('configure') and lifecycle.state == 'inactive'
            assert node.served is not None and node.served[0].startswith('saved in')
            late = Collector(probe, {'/camera_info': CameraInfo}, qos=to_rclpy(LATCHED))
            time.sleep(1.0)
            assert late.messages['/camera_info'] == []
            assert lifecycle.change('activate')
            assert wait_until(lambda: len(late.messages['/camera_info']) == 1)

            assert lifecycle.change('shutdown') and lifecycle.state == 'finalized'
            assert wait_until(lambda: topics_of(probe, 'ici_selfcalib') == set())
            assert not node.worker._thread.is_alive()
    finally:
        node.destroy_node()


def test_bringup_recovers_a_lost_change_state_answer(rclpy_context, monkeypatch, tmp_path: Path) -> None:
    """Fast DDS drops a service's answer when its reply writer has not matched the client yet (seen under
    load): bringup then reads the outcome from get_state, and a refusal's reason from /rosout."""
    from rclpy.parameter import Parameter
    from rclpy.task import Future

    from ici_bringup import managed
    from ici_bringup.managed import LifecycleDriver, TransitionFailed
    from ici_localizer.managed import ManagedLocalizerNode

    monkeypatch.setattr(managed, 'ANSWER_S', 0.5)
    node = ManagedLocalizerNode(context=rclpy_context, namespace='/lost_answers', parameter_overrides=[
        Parameter('map_file', value=str(tmp_path / 'missing_map.yaml'))])
    driver = LifecycleDriver(['ici-bringup', '--ros-args', '-r', '__ns:=/lost_answers'], ['ici_localizer'])
    client = driver.clients['ici_localizer']
    sent = client.call_async
    monkeypatch.setattr(client, 'call_async', lambda request: (sent(request), Future())[1])  # delivered, never answered
    never = lambda: False  # noqa: E731
    try:
        with spinning(rclpy_context, node):
            with pytest.raises(TransitionFailed, match=r'ici_localizer: configure failed: .*cannot read landmark map'):
                driver.change('configure', ['ici_localizer'], 60.0, never)
            assert driver.states['ici_localizer'] == 'unconfigured'
            node.set_parameters([Parameter('map_file', value=WADHAM_MAP)])
            assert driver.change('configure', ['ici_localizer'], 60.0, never) and node.lifecycle_state == 'inactive'
            assert driver.states['ici_localizer'] == 'inactive'
            driver.stop(['ici_localizer'], 30.0, never)
            assert node.lifecycle_state == 'finalized' and driver.states['ici_localizer'] == 'finalized'
    finally:
        driver.close()
        node.destroy_node()


def _bringup(params: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([str(BIN / 'ici-bringup'), str(params), '--managed', *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_bringup_managed_drives_both_nodes_to_active_and_down_again(make_node, rclpy_context, tmp_path: Path) -> None:
    from geometry_msgs.msg import PoseStamped

    params = tmp_path / 'ici.yaml'
    params.write_text(f'/**/ici_localizer:\n  ros__parameters:\n    map_file: {WADHAM_MAP}\n    landmarks_reliable: true\n'
                      '/**/ici_selfcalib:\n  ros__parameters:\n    image_width: 640\n    image_height: 480\n')
    bringup = _bringup(params, '--namespace', 'robot4')
    probe = make_node('lifecycle_bringup_probe')
    poses = Collector(probe, {'/robot4/pose': PoseStamped})
    lifecycles = {name: Lifecycle(probe, f'/robot4/{name}') for name in ('ici_localizer', 'ici_selfcalib')}
    try:
        with spinning(rclpy_context, probe):
            assert all(lc.state_client.wait_for_service(timeout_sec=120.0) for lc in lifecycles.values())
            assert wait_until(lambda: all(lc.state == 'active' for lc in lifecycles.values()), 180.0)
            frames = landmark_frames('wadham')
            with feeding(probe, '/robot4/landmarks', frames):
                assert wait_until(lambda: len(poses.messages['/robot4/pose']) >= 3, 60.0)
            children = subprocess.run(['ps', '-o', 'args=', '--ppid', str(bringup.pid)], capture_output=True, text=True)
            assert children.stdout.count('.managed') == 2, children.stdout
    finally:
        bringup.send_signal(signal.SIGINT)
        _, err = bringup.communicate(timeout=60)
    assert bringup.returncode == 0 and 'Traceback' not in err, err
    for name in ('ici_localizer', 'ici_selfcalib'):  # the way down was the lifecycle's, not only the signal
        for step in ('deactivated', 'cleaned up', 'shut down'):
            assert f'[robot4.{name}]: {step}' in err, err
    left = subprocess.run(['ps', '-o', 'pid=', '--ppid', str(bringup.pid)], capture_output=True, text=True).stdout.split()
    assert left == []


def test_bringup_managed_reports_a_refused_configure_in_one_line(tmp_path: Path) -> None:
    params = tmp_path / 'ici.yaml'
    params.write_text('ici_localizer:\n  ros__parameters:\n    map_file: /no/such/map.yaml\n'
                      'ici_selfcalib:\n  ros__parameters:\n    image_width: 640\n    image_height: 480\n')
    bringup = _bringup(params)
    _, err = bringup.communicate(timeout=180)
    errors = [line for line in err.splitlines() if line.startswith('ici-bringup: error: ')]
    assert bringup.returncode == 2 and 'Traceback' not in err, err
    assert errors == ['ici-bringup: error: ici_localizer: configure failed: /no/such/map.yaml: cannot read landmark map: '
                      "[Errno 2] No such file or directory: '/no/such/map.yaml'"], err
    left = subprocess.run(['ps', '-o', 'pid=', '--ppid', str(bringup.pid)], capture_output=True, text=True).stdout.split()
    assert left == []
