"""``ici-bringup``: the nodes in their own processes, configured as ROS configures any node."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from graph_helpers import Collector, spinning

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
BAGS = REPO / 'bags'
pytestmark = pytest.mark.ros


def test_wildcards_namespaces_and_command_line_overrides_reach_the_node(make_node, rclpy_context, tmp_path: Path) -> None:
    """A '/**' section, a namespaced key, and -p after --ros-args overriding the file (as for any ROS node)."""
    from geometry_msgs.msg import PoseStamped

    params = tmp_path / 'ici.yaml'
    params.write_text(
        '/**:\n  ros__parameters:\n    diagnostic_updater:\n      period: 0.2\n    map_frame: from_the_file\n'
        f'/robot1/ici_localizer:\n  ros__parameters:\n    map_file: {BAGS / "wadham_map.yaml"}\n'
        '    landmarks_reliable: true\n    landmarks_queue_depth: 100\n',
    )
    bringup = subprocess.Popen(
        [str(BIN / 'ici-bringup'), str(params), '--ros-args', '-r', '__ns:=/robot1', '-p', 'map_frame:=world'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    probe = make_node('bringup_probe')
    poses = Collector(probe, {'/robot1/pose': PoseStamped})
    try:
        with spinning(rclpy_context, probe):
            deadline = time.monotonic() + 30  # the probe must hear the node before the first pose goes out
            while probe.count_publishers('/robot1/pose') == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.5)  # and be matched by it, not only see it
            replay = subprocess.run(
                [str(BIN / 'ici-replay'), str(BAGS / 'wadham'), '--topics', '/landmarks', '--wait-for-subscribers', '30',
                 '--ros-args', '-r', '/landmarks:=/robot1/landmarks'],
                capture_output=True, text=True, timeout=90,
            )
            received = poses.wait_for('/robot1/pose', 5, timeout_s=30)
            names = dict(probe.get_node_names_and_namespaces())
    finally:
        bringup.send_signal(signal.SIGINT)
        _, err = bringup.communicate(timeout=30)
    assert replay.returncode == 0 and 'playing anyway' not in replay.stderr, replay.stderr
    assert len(received) == 5 and all(p.header.frame_id == 'world' for p in received)  # -p beat the file
    assert names.get('ici_localizer') == '/robot1' and 'ici_selfcalib' not in names  # the file names one node
    assert bringup.returncode == 0 and 'Traceback' not in err, err


def test_each_node_runs_in_its_own_process_and_stops_with_bringup(make_node, rclpy_context, tmp_path: Path) -> None:
    params = tmp_path / 'ici.yaml'
    params.write_text(f'ici_localizer:\n  ros__parameters:\n    map_file: {BAGS / "wadham_map.yaml"}\n'
                      'ici_selfcalib:\n  ros__parameters:\n    image_width: 640\n    image_height: 480\n')
    bringup = subprocess.Popen([str(BIN / 'ici-bringup'), str(params)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        children: list[str] = []
        while time.monotonic() < deadline and len(children) < 2:
            listing = subprocess.run(['ps', '-o', 'pid=,args=', '--ppid', str(bringup.pid)], capture_output=True, text=True)
            children = [line for line in listing.stdout.splitlines() if '.node' in line]
            time.sleep(0.2)
        assert sorted('ici_localizer' in c for c in children) == [False, True], children
        # stop them once they are running (on the graph), not while they still import numpy and numba
        probe = make_node('bringup_probe')
        with spinning(rclpy_context, probe):
            while time.monotonic() < deadline and not {'ici_localizer', 'ici_selfcalib'} <= set(probe.get_node_names()):
                time.sleep(0.1)
        assert {'ici_localizer', 'ici_selfcalib'} <= set(probe.get_node_names())
        # and after the localizer's last start-up step (the node is on the graph before its numba kernels are
        # loaded; a SIGINT before then interrupts its start, as test_node_startup explains)
        started = ''
        while time.monotonic() < deadline + 30 and not ('kernels ready' in started or 'the Python path' in started):
            line = bringup.stderr.readline()
            if not line:
                break
            started += line
        assert 'kernels ready' in started or 'the Python path' in started, started
        assert bringup.poll() is None
    finally:
        bringup.send_signal(signal.SIGINT)
        _, err = bringup.communicate(timeout=30)
    assert bringup.returncode == 0, err
    left = subprocess.run(['ps', '-o', 'pid=', '--ppid', str(bringup.pid)], capture_output=True, text=True).stdout.split()
    assert left == []


def test_namespace_and_sim_time_flags_become_ros_arguments_the_user_can_still_override() -> None:
    from ici_bringup.bringup import node_arguments

    assert node_arguments(None) == ['--ros-args']
    assert node_arguments(Path('p.yaml'), 'robot2', True, ['--ros-args', '-p', 'use_sim_time:=false']) == [
        '--ros-args', '--params-file', 'p.yaml', '-r', '__ns:=/robot2', '-p', 'use_sim_time:=true',
        '-p', 'use_sim_time:=false']  # rcl applies the last: the user's own argument wins


def test_namespace_flag_reaches_the_nodes(make_node, rclpy_context, tmp_path: Path) -> None:
    params = tmp_path / 'ici.yaml'
    params.write_text(f'ici_localizer:\n  ros__parameters:\n    map_file: {BAGS / "wadham_map.yaml"}\n')
    bringup = subprocess.Popen([str(BIN / 'ici-bringup'), str(params), '--namespace', 'robot2', '--use-sim-time'],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    probe = make_node('bringup_flags_probe')
    try:
        with spinning(rclpy_context, probe):
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and dict(probe.get_node_names_and_namespaces()).get('ici_localizer') != '/robot2':
                time.sleep(0.1)
            names = dict(probe.get_node_names_and_namespaces())
            # use_sim_time: the node subscribes to /clock, as rclpy does when the parameter is true
            while time.monotonic() < deadline and not probe.get_subscriptions_info_by_topic('/clock'):
                time.sleep(0.1)
            clock_subscribers = {i.node_name for i in probe.get_subscriptions_info_by_topic('/clock')}
    finally:
        bringup.send_signal(signal.SIGINT)
        _, err = bringup.communicate(timeout=30)
    assert names.get('ici_localizer') == '/robot2', names
    assert 'ici_localizer' in clock_subscribers, clock_subscribers
    assert bringup.returncode == 0, err
