"""Replaying bags onto a live graph (private ROS domain) delivers every message intact.

A probe node subscribes raw (no decode) to every topic of a bag; the replay
publishes the recorded CDR. Per topic, the probe must receive every message,
in recorded order, byte for byte. (DDS orders messages per topic, not across
topics, so that is the order that can be asserted.) Between processes, RTPS
pads a serialized payload with zeros to a multiple of 4 bytes; within one
process the buffer is handed over as is. Either way, the recorded bytes must
arrive unchanged.
"""

from __future__ import annotations

import subprocess
import time
from collections import defaultdict
from pathlib import Path

import pytest
from bag_helpers import BIN
from graph_helpers import spinning

from ici_msgs_shim.backends import rclpy_message_class
from ici_msgs_shim.bagio import bag_info, iter_raw
from ici_msgs_shim.qos import QosSpec, from_rosbags, to_rclpy
from ici_msgs_shim.replay import BagReplayer

REPO = Path(__file__).resolve().parents[2]
BAGS = REPO / 'bags'

pytestmark = pytest.mark.ros


def recorded_payloads(bag: Path) -> dict[str, list[bytes]]:
    payloads: dict[str, list[bytes]] = defaultdict(list)
    for connection, _, raw in iter_raw(bag):
        payloads[connection.topic].append(raw)
    return payloads


def same_payloads(recorded: list[bytes], received: list[bytes]) -> bool:
    """Equal message by message, allowing only RTPS's zero padding to a 4-byte multiple."""
    def same(a: bytes, b: bytes) -> bool:
        tail = b[len(a):]
        return b[: len(a)] == a and len(tail) < 4 and tail == bytes(len(tail)) and (not tail or len(b) % 4 == 0)

    return len(recorded) == len(received) and all(map(same, recorded, received))


class Probe:
    """Raw subscriptions to every topic of a bag, with QoS that matches what the bag offers."""

    def __init__(self, node, bag: Path) -> None:
        self.received: dict[str, list[bytes]] = defaultdict(list)
        for topic in bag_info(bag).topics:
            offered = from_rosbags(topic.offered_qos)
            qos = QosSpec(reliable=offered.reliable, transient_local=offered.transient_local, depth=1000)
            node.create_subscription(
                rclpy_message_class(topic.msgtype),
                topic.name,
                lambda raw, name=topic.name: self.received[name].append(raw),
                to_rclpy(qos),
                raw=True,
            )

    def wait_for(self, total: int, timeout_s: float = 15.0) -> None:
        deadline = time.monotonic() + timeout_s
        while sum(map(len, self.received.values())) < total and time.monotonic() < deadline:
            time.sleep(0.02)


@pytest.mark.parametrize('bag_name', ['synthetic_zoom', 'synthetic_zoom_sqlite3', 'model_house', 'wadham'])
def test_replay_delivers_every_message_in_order_with_identical_payloads(make_node, rclpy_context, bag_name) -> None:
    bag = BAGS / bag_name
    expected = recorded_payloads(bag)
    probe_node = make_node('probe')
    probe = Probe(probe_node, bag)
    replayer = BagReplayer(make_node('replayer'), bag, rate=10.0)
    with spinning(rclpy_context, probe_node):
        assert replayer.wait_for_subscribers(15.0), 'the probe was discovered'
        report = replayer.play()
        probe.wait_for(sum(map(len, expected.values())))
    assert report.error is None and report.loops == 1
    assert dict(report.published) == {topic: len(p) for topic, p in expected.items()}
    assert set(probe.received) == set(expected)
    for topic, payloads in expected.items():
        assert same_payloads(payloads, probe.received[topic]), topic


def test_replay_keeps_the_recorded_timing_scaled_by_rate(make_node) -> None:
    bag = BAGS / 'synthetic_zoom'  # 5.9 s of bag time
    replayer = BagReplayer(make_node('timed_replayer'), bag, rate=4.0)
    report = replayer.play()
    assert report.bag_seconds == pytest.approx(5.9)
    # 5.9 s / 4 = 1.475 s of pacing; sleeping only ever adds, and the tail flush is short here
    assert 1.47 <= report.wall_seconds < 1.475 + 1.5


def test_replay_filters_topics(make_node) -> None:
    report = BagReplayer(make_node('filtered'), BAGS / 'merton1', rate=100.0, topics=['/landmarks']).play()
    assert dict(report.published) == {'/landmarks': 3}


def test_payload_comparison_accepts_only_alignment_padding() -> None:
    assert same_payloads([b'abcde'], [b'abcde\0\0\0'])
    assert same_payloads([b'abcd'], [b'abcd'])
    assert not same_payloads([b'abcde'], [b'abcdf\0\0\0'])  # content changed
    assert not same_payloads([b'abcde'], [b'abcde\0\0\0\0\0\0\0'])  # more than padding
    assert not same_payloads([b'abcde'], [b'abcde\0\1\0'])  # non-zero tail
    assert not same_payloads([b'ab', b'cd'], [b'ab'])  # a message lost


def test_replay_rejects_a_non_positive_rate(make_node) -> None:
    with pytest.raises(ValueError, match='rate'):
        BagReplayer(make_node('bad_rate'), BAGS / 'merton1', rate=0.0)


def test_subscriber_counts_per_topic_and_a_history_deeper_than_recorded(make_node) -> None:
    """--min-subscribers N (every topic) and TOPIC=N (one), checked against the bag; --depth deepens each
    publisher's history (a reliable keep-last writer drops its oldest message when a subscriber lags)."""
    from ici_geometry.errors import InvalidInput
    from ici_msgs_shim.replay import subscriber_counts

    topics = ['/landmarks', '/ground_truth/pose']
    assert subscriber_counts([], topics) == {'/landmarks': 1, '/ground_truth/pose': 1}
    assert subscriber_counts(['/landmarks=2'], topics) == {'/landmarks': 2, '/ground_truth/pose': 1}
    assert subscriber_counts(['/landmarks=3', '0'], topics) == {'/landmarks': 3, '/ground_truth/pose': 0}
    for bad in (['/image=1'], ['-1'], ['/landmarks=two'], ['=']):
        with pytest.raises(InvalidInput, match='--min-subscribers'):
            subscriber_counts(bad, topics)
    replayer = BagReplayer(make_node('deep'), BAGS / 'merton1', rate=100.0, min_depth=500)
    assert {q.depth for q in replayer.qos.values()} == {500}
    assert replayer.unmatched_topics({'/landmarks': 0}) == sorted(set(replayer.publishers) - {'/landmarks'})


def test_replay_cli_and_listener_cli_talk_over_the_graph(make_node, rclpy_context) -> None:
    """Two processes: ici-listen subscribes, ici-replay publishes; a probe here sees it too."""
    bag = BAGS / 'synthetic_zoom'
    expected = recorded_payloads(bag)
    listener = subprocess.Popen(
        [str(BIN / 'ici-listen'), *sorted(expected), '--idle-timeout', '1.5', '--timeout', '60'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    probe_node = make_node('cli_probe')
    probe = Probe(probe_node, bag)
    with spinning(rclpy_context, probe_node):
        replay = subprocess.run(
            [str(BIN / 'ici-replay'), str(bag), '--rate', '5', '--wait-for-subscribers', '30', '--min-subscribers', '2'],
            capture_output=True, text=True, timeout=90,
        )
        probe.wait_for(sum(map(len, expected.values())))
    out, err = listener.communicate(timeout=90)
    assert replay.returncode == 0, replay.stderr
    assert 'playing anyway' not in replay.stderr  # both subscribers were matched first
    assert '181 messages' in replay.stdout
    for topic, payloads in expected.items():
        assert same_payloads(payloads, probe.received[topic]), topic
    assert listener.returncode == 0, err
    assert 'received 181 messages on 4/4 topics' in out
    assert '300 landmarks' in out  # the latched map reached a subscriber that joined first
    lines = {line.split()[0]: line for line in out.splitlines()[1:]}
    assert ' 60 msgs' in lines['/landmarks'] and 'fx 599-1103 px' in lines['/ground_truth/camera_info']


def test_listener_without_publishers_says_so_and_fails() -> None:
    result = subprocess.run(
        [str(BIN / 'ici-listen'), '/nobody_publishes_this', '--timeout', '1'],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 1
    assert 'no publisher seen' in result.stdout


def test_replay_publishes_bag_time_on_clock(make_node, rclpy_context) -> None:
    from rosgraph_msgs.msg import Clock

    bag = BAGS / 'merton1'
    stamps = [stamp for _, stamp, _ in iter_raw(bag)]
    probe_node = make_node('clock_probe')
    ticks: list[int] = []
    probe_node.create_subscription(Clock, '/clock', lambda m: ticks.append(m.clock.sec * 10**9 + m.clock.nanosec), 100)
    replayer = BagReplayer(make_node('clock_replayer'), bag, rate=20.0, clock=True)
    with spinning(rclpy_context, probe_node):
        deadline = time.monotonic() + 15
        while replayer.clock_publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        replayer.play()
        deadline = time.monotonic() + 5
        while len(ticks) < len(stamps) and time.monotonic() < deadline:
            time.sleep(0.02)
    assert ticks == stamps  # one tick per message, at its recorded time


def test_the_tools_take_ros_arguments_remapping_and_namespace(make_node, rclpy_context) -> None:
    """ici-replay remaps a topic and ici-listen runs in a namespace, both from --ros-args as ROS tools do."""
    from sensor_msgs.msg import PointCloud2

    probe_node = make_node('remap_probe')
    received = []
    probe_node.create_subscription(PointCloud2, '/robot1/landmarks', received.append, 100)
    listener = subprocess.Popen(
        [str(BIN / 'ici-listen'), 'landmarks', '--idle-timeout', '1.5', '--timeout', '60', '--ros-args', '-r', '__ns:=/robot1'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    with spinning(rclpy_context, probe_node):
        replay = subprocess.run(
            [str(BIN / 'ici-replay'), str(BAGS / 'merton1'), '--topics', '/landmarks', '--wait-for-subscribers', '30',
             '--min-subscribers', '2', '--ros-args', '-r', '/landmarks:=/robot1/landmarks'],
            capture_output=True, text=True, timeout=90,
        )
        deadline = time.monotonic() + 20
        while len(received) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
    out, err = listener.communicate(timeout=90)
    assert replay.returncode == 0 and 'playing anyway' not in replay.stderr, replay.stderr
    assert len(received) == 3  # the remapped topic carried the bag's three frames
    assert listener.returncode == 0 and 'received 3 messages on 1/1 topics' in out, out + err
