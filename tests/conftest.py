"""Test set-up: a private ROS 2 domain per run, and paths to the bundled and shared data.

The ROS environment is fixed here, before anything imports rclpy, so that
parallel test runs on one machine never see each other's topics: each run
claims a free domain id with an exclusive lock file and keeps discovery on
localhost.
"""

from __future__ import annotations

import fcntl
import os
import random
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / 'bags'
SHARED_DATA = REPO.parent / 'shared' / 'data'
sys.path.insert(0, str(Path(__file__).parent / 'helpers'))  # tests' shared helper modules
_DOMAIN_LOCK = None  # kept open for the life of the run


def _claim_ros_domain() -> int:
    """A ROS domain id in 1-100 that no other test run on this machine holds."""
    global _DOMAIN_LOCK  # noqa: PLW0603 - the lock must outlive this function
    start = random.SystemRandom().randrange(100)
    for offset in range(100):
        domain = (start + offset) % 100 + 1
        handle = open(f'/tmp/ici-ros-domain-{domain}.lock', 'w')  # noqa: SIM115 - held open on purpose
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _DOMAIN_LOCK = handle
        return domain
    raise RuntimeError('every ROS domain 1-100 is held by another test run')


os.environ['ROS_DOMAIN_ID'] = str(_claim_ros_domain())
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


@pytest.fixture(scope='session')
def shared_data() -> Path:
    """``../shared/data``; CI sets ICI_REQUIRE_SHARED_DATA=1 so that its absence fails, not skips."""
    if not SHARED_DATA.is_dir():
        if os.environ.get('ICI_REQUIRE_SHARED_DATA') == '1':
            pytest.fail(f'shared data not found at {SHARED_DATA}')
        pytest.skip(f'shared data not found at {SHARED_DATA} (it sits beside the clone in CI)')
    return SHARED_DATA


@pytest.fixture(scope='session')
def rclpy_context() -> Iterator[object]:
    """One rclpy context for the session, shut down at the end."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def make_node(rclpy_context: object) -> Iterator[object]:
    """Factory for nodes in the session context; all are destroyed after the test."""
    import rclpy

    nodes = []

    def factory(name: str) -> object:
        node = rclpy.create_node(name, context=rclpy_context)
        nodes.append(node)
        return node

    yield factory
    for node in nodes:
        node.destroy_node()


# --- which tests the compiled-kernel switch can change -------------------------------------------
# `make test` runs the localizer's tests twice: with the numba kernels, then on the Python path
# (ICI_COMPILED=0), the kernels' oracle. A test that never asks the switch runs the same code both
# times, so the first run records the tests that asked it (in ICI_SWITCH_RECORD, a directory: a file
# per pytest process) and the second runs those. A read in a fixture is the reading test's (tests/localizer
# has function-scoped fixtures only: a module-scoped one would be recorded for its first test alone).
_SWITCH_RECORD = os.environ.get('ICI_SWITCH_RECORD')
_switch_readers: set[str] = set()
_current_test: list[str] = ['']


def _record_switch_reads() -> None:
    import ici_localizer.compiled as compiled

    original = compiled.compiled_path_enabled

    def recording(requested: bool | None = None) -> bool:
        if _current_test[0]:
            _switch_readers.add(_current_test[0])
        return original(requested)

    compiled.compiled_path_enabled = recording
    for module in list(sys.modules.values()):  # modules that imported the name before this ran
        if getattr(module, 'compiled_path_enabled', None) is original:
            module.compiled_path_enabled = recording


if _SWITCH_RECORD:
    _record_switch_reads()

    @pytest.hookimpl(tryfirst=True)
    def pytest_runtest_setup(item: pytest.Item) -> None:
        _current_test[0] = item.nodeid

    def pytest_sessionfinish(session: pytest.Session) -> None:
        directory = Path(_SWITCH_RECORD)
        directory.mkdir(parents=True, exist_ok=True)
        worker = os.environ.get('PYTEST_XDIST_WORKER', 'main')
        (directory / f'{worker}.txt').write_text(''.join(f'{name}\n' for name in sorted(_switch_readers)))
