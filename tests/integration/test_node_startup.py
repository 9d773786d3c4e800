"""Starting the programs as a user would: a bad parameter is one line and exit status 2, never a traceback.

Each case runs the installed console script with ``--ros-args`` and must end
within seconds (a zero diagnostics period used to spin one core forever).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
WADHAM_MAP = str(REPO / 'bags' / 'wadham_map.yaml')
pytestmark = pytest.mark.ros

# (program, its arguments, what the one error line must name)
BAD_STARTS = [
    ('ici_localizer', ['-p', 'diagnostic_updater.period:=0.0'], 'diagnostic_updater.period'),
    ('ici_localizer', ['-p', 'diagnostic_updater.period:=-1.0'], 'diagnostic_updater.period'),
    ('ici_localizer', ['-p', 'ransac_threshold_px:=3'], "expecting type 'DOUBLE'"),
    ('ici_localizer', ['-p', 'image_width:=640.0'], "expecting type 'INTEGER'"),
    ('ici_localizer', ['-p', 'image_width:=-640'], 'image_width out of range'),
    ('ici_localizer', ['-p', 'min_landmarks:=3'], 'min_landmarks 3 is below the 5'),
    ('ici_localizer', ['-p', 'motion:=teleport'], 'motion must be one of'),
    ('ici_localizer', ['-p', 'map_file:=/no/such/map.yaml'], 'cannot read landmark map'),
    ('ici_localizer', ['-p', 'unknown_intrinsics:=f'], "unknown_intrinsics 'f' needs principal_point"),
    ('ici_localizer', ['-p', 'unknown_intrinsics:=f', '-p', 'principal_point:=[.nan, 240.0]'], 'principal_point must be two finite'),
    ('ici_localizer', ['-p', 'pixel_noise_px:=0.0'], 'pixel_noise_px out of range'),
    ('ici_localizer', ['-p', 'min_inlier_ratio:=1.5'], 'min_inlier_ratio out of range'),
    ('ici_localizer', ['-p', 'ransac_seed:=-1'], 'ransac_seed out of range'),
    ('ici_localizer', ['-p', 'no_value_given'], 'Failed to parse ROS arguments'),
    ('ici_selfcalib', ['-p', 'image_width:=640', '-p', 'image_height:=480', '-p', 'diagnostic_updater.period:=0.0'],
     'diagnostic_updater.period'),
    ('ici_selfcalib', ['-p', 'image_width:=640', '-p', 'image_height:=480', '-p', 'max_relative_std:=-1.0'],
     'max_relative_std out of range'),
    ('ici_selfcalib', [], 'image_width and image_height must be set'),
    ('ici_selfcalib', ['-p', 'source:=video'], "source must be 'landmarks' or 'image'"),
    # the managed variants declare at start-up and validate the rest at configure (tests/integration/test_lifecycle.py)
    ('ici_localizer_managed', ['-p', 'diagnostic_updater.period:=0.0'], 'diagnostic_updater.period'),
    ('ici_selfcalib_managed', ['-p', 'image_width:=-640'], 'image_width out of range'),
]


@pytest.mark.parametrize(('program', 'ros_args', 'reason'), BAD_STARTS, ids=[' '.join(c[1]) or c[0] for c in BAD_STARTS])
def test_a_bad_parameter_is_refused_at_start_up_in_one_line(program: str, ros_args: list[str], reason: str) -> None:
    result = subprocess.run([str(BIN / program), '--ros-args', *ros_args], capture_output=True, text=True, timeout=60)
    errors = [line for line in result.stderr.splitlines() if line.startswith(f'{program}: error: ')]
    assert result.returncode == 2, result.stderr
    assert len(errors) == 1 and reason in errors[0], result.stderr
    assert 'Traceback' not in result.stderr


def test_bringup_refuses_a_bad_parameter_of_either_node_in_one_line(tmp_path: Path) -> None:
    params = tmp_path / 'ici.yaml'
    params.write_text('ici_localizer:\n  ros__parameters:\n    diagnostic_updater:\n      period: 0.0\n')
    result = subprocess.run([str(BIN / 'ici-bringup'), str(params)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and 'Traceback' not in result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith('ici_localizer: error: ')]
    assert len(errors) == 1 and 'diagnostic_updater.period' in errors[0], result.stderr
    params.write_text('ici_camera:\n  ros__parameters:\n    x: 1\n')
    result = subprocess.run([str(BIN / 'ici-bringup'), str(params)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "ici-bringup: error: " in result.stderr and "unknown nodes ['ici_camera']" in result.stderr


def test_arguments_that_are_not_ros_arguments_are_refused() -> None:
    result = subprocess.run([str(BIN / 'ici_localizer'), 'map.yaml'], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "ici_localizer: error: unexpected arguments ['map.yaml']; set parameters with --ros-args" in result.stderr


def test_a_good_start_runs_until_interrupted() -> None:
    """The counterpart: valid parameters start the node; SIGINT ends it cleanly with status 0."""
    import signal
    import time

    node = subprocess.Popen(
        [str(BIN / 'ici_localizer'), '--ros-args', '-p', f'map_file:={WADHAM_MAP}', '-p', 'diagnostic_updater.period:=0.5'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    deadline = time.monotonic() + 60
    started = ''
    # the last start-up step logs (compiling or loading the numba kernels can take seconds on a fresh
    # clone; a SIGINT before it ends interrupts the start, status 130, which is not what this tests)
    while time.monotonic() < deadline and not ('kernels ready' in started or 'the Python path' in started):
        started += node.stderr.readline()
    time.sleep(0.5)
    assert node.poll() is None, started
    node.send_signal(signal.SIGINT)
    _, err = node.communicate(timeout=30)
    assert node.returncode == 0, started + err
    assert 'Traceback' not in err


def test_a_start_interrupted_by_ctrl_c_ends_quietly_with_status_130(capsys) -> None:
    """rclpy's SIGINT handler shuts the context down, and a native callback (llvmlite's, while the localizer
    loads its kernels) may swallow the KeyboardInterrupt: the start then fails on the dead context, or ends."""
    import rclpy

    from ici_msgs_shim.runner import run_nodes

    def failing_on_the_dead_context():
        rclpy.shutdown()  # what the signal handler did
        raise RuntimeError("publisher's context is invalid")

    def built_on_the_dead_context():
        node = rclpy.create_node('interrupted_start')
        rclpy.shutdown()
        return node

    for factory in (failing_on_the_dead_context, built_on_the_dead_context):
        assert run_nodes('ici_test', [factory], ros_argv=['ici_test']) == 130
        assert 'error' not in capsys.readouterr().err


@pytest.mark.parametrize('program', ['ici_localizer', 'ici_selfcalib', 'ici-pose-report', 'ici-replay', 'ici-listen',
                                     'ici-bringup', 'ici_localizer_managed', 'ici_selfcalib_managed'])
def test_help_prints_usage_and_exits_without_starting_anything(program: str) -> None:
    result = subprocess.run([str(BIN / program), '--help'], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and 'usage:' in result.stdout and 'Traceback' not in result.stderr, result.stderr
    assert '[INFO]' not in result.stderr  # no node was created
