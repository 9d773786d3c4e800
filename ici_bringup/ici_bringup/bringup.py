"""``ici-bringup [PARAMS.yaml] [--namespace NS] [--use-sim-time] [--managed] [--ros-args ...]``: run both ici nodes.

Each node runs in its own process.

What ``ros2 launch ici_bringup ici.launch.py`` does, where launch is not
installed. PARAMS.yaml is an ordinary ROS 2 parameters file, handed to each
node as ``--params-file`` so rcl reads it as for any node: ``/**:`` wildcards,
namespaced keys (``/robot1/ici_localizer:`` or nested) and ``ros__parameters``.
The nodes the file names run (both if it has only wildcard sections, or
with no file, each with its defaults). ROS arguments after ``--ros-args`` reach both
nodes after the file, so they override it (``-p use_sim_time:=true`` for
both, ``-p ici_localizer:map_file:=M`` for one - rcl matches that rule only
without a namespace - and ``-r __ns:=/robot1``). ``--namespace`` and
``--use-sim-time`` are those two, as the launch file's ``namespace`` and
``use_sim_time`` arguments (and ``PARAMS.yaml`` its ``params_file``).

Separate processes, not one executor: a self-calibration keeps its process's
GIL for seconds, which in one process left localization 34-41 % of frames at
30 Hz (p99 1.2 s). Ctrl-C or SIGTERM stops both; when either node exits the
other is stopped too, and the exit status is the first failure's (2 for a bad
parameter, whose one-line reason the node prints).

``--managed`` runs the managed variants (``ici_localizer_managed``,
``ici_selfcalib_managed``) and drives them as a lifecycle manager does
(:mod:`ici_bringup.managed`): configure both, then activate both, through each
node's ``change_state`` service (waiting up to ``--timeout`` seconds for the
services and for each transition); a refusal is one line, ``ici-bringup:
error: NODE: configure failed: REASON``, and exit status 2, the other node
stopped. Ctrl-C or SIGTERM deactivates, cleans up and shuts down the nodes,
then signals them as above.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from ici_bringup.managed import MANAGED_NODES, LifecycleDriver, TransitionFailed
from ici_geometry.errors import InvalidInput

NODES = {'ici_localizer': 'ici_localizer.node', 'ici_selfcalib': 'ici_selfcalib.node'}
WILDCARDS = {'*', '**'}
STOP_TIMEOUT_S = 10.0  # per transition of the managed stop, before the signal takes over
EXIT_TIMEOUT_S = 10.0  # after SIGINT, before a node is killed


def node_paths(document: Any, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """The key paths that hold ``ros__parameters`` ('/a/b' keys split, nested mappings followed)."""
    if not isinstance(document, dict):
        return []
    paths = []
    for key, value in document.items():
        path = prefix + tuple(part for part in str(key).split('/') if part)
        if key == 'ros__parameters':
            paths.append(prefix)
        elif isinstance(value, dict):
            paths.extend(node_paths(value, path))
    return paths


def nodes_to_run(path: Path | None) -> list[str]:
    """The ici nodes a parameters file names (all of them for no file); InvalidInput if it names none."""
    if path is None:
        return list(NODES)
    try:
        document = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InvalidInput(f'{path}: cannot read parameters: {exc}') from None
    paths = node_paths(document)
    if not paths:
        raise InvalidInput(f'{path}: no "ros__parameters" section; not a ROS 2 parameters file')
    names = {p[-1] if p else '**' for p in paths}
    unknown = sorted(names - set(NODES) - WILDCARDS)
    if unknown:
        raise InvalidInput(f'{path}: unknown nodes {unknown} (ici-bringup runs {sorted(NODES)})')
    named = [name for name in NODES if name in names]
    return named or list(NODES)  # only wildcard sections: both nodes, as the launch file runs them


def _child_setup() -> None:
    """In each node's process: its own process group (Ctrl-C reaches bringup, which stops the nodes in
    order), and on Linux death with bringup (no orphaned node if bringup is killed with -9)."""
    import ctypes
    import os

    os.setpgrp()
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def node_environment() -> dict[str, str]:
    """The nodes' environment: one OpenBLAS thread unless the user chose otherwise.

    The nodes' matrices are small (at most a few hundred rows); OpenBLAS's threads only
    contend with the other node and the callbacks (a threaded LAPACK call under load took
    up to 13 ms once per solve).
    """
    import os

    environment = dict(os.environ)
    environment.setdefault('OPENBLAS_NUM_THREADS', '1')
    return environment


def ros_arguments(argv: list[str]) -> tuple[list[str], list[str]]:
    """(bringup's own arguments, everything from the first --ros-args on, verbatim for the nodes)."""
    if '--ros-args' in argv:
        split = argv.index('--ros-args')
        return argv[:split], argv[split:]
    return argv, []


def node_arguments(params: Path | None, namespace: str = '', use_sim_time: bool = False,
                   ros_args: list[str] | None = None) -> list[str]:
    """The ROS arguments each node gets: the file, then the flags, then the user's own (which win)."""
    arguments = ['--ros-args']
    if params is not None:
        arguments += ['--params-file', str(params)]
    if namespace:
        arguments += ['-r', f'__ns:={namespace if namespace.startswith("/") else "/" + namespace}']
    if use_sim_time:
        arguments += ['-p', 'use_sim_time:=true']
    extra = list(ros_args or [])
    return arguments + (extra[1:] if extra[:1] == ['--ros-args'] else extra)


def main(argv: list[str] | None = None) -> int:
    from ici_msgs_shim.runner import report_failure

    own, ros_args = ros_arguments(list(sys.argv[1:] if argv is None else argv))
    parser = argparse.ArgumentParser(prog='ici-bringup', description=__doc__.splitlines()[0])
    parser.add_argument('params', type=Path, nargs='?', help='ROS 2 parameters YAML (default: each node its defaults)')
    parser.add_argument('--namespace', default='', help='the nodes\' namespace (as -r __ns:=NS)')
    parser.add_argument('--use-sim-time', action='store_true', help='follow /clock (as -p use_sim_time:=true)')
    parser.add_argument('--managed', action='store_true',
                        help='run the managed (lifecycle) nodes and take them through configure and activate')
    parser.add_argument('--timeout', type=float, default=120.0, metavar='SECONDS',
                        help="with --managed: how long to wait for each node's lifecycle services and each transition")
    args = parser.parse_args(own)
    try:
        names = nodes_to_run(args.params)
    except InvalidInput as exc:
        return report_failure('ici-bringup', exc)
    arguments = node_arguments(args.params, args.namespace, args.use_sim_time, ros_args)
    driver = None
    if args.managed:  # before the nodes start: malformed ROS arguments are one line, bringup's
        try:
            driver = LifecycleDriver(['ici-bringup', *arguments], names)
        except Exception as exc:  # noqa: BLE001 - rcl's argument and initialisation errors
            return report_failure('ici-bringup', exc)
    modules = MANAGED_NODES if args.managed else NODES
    children = [
        subprocess.Popen([sys.executable, '-m', modules[name], *arguments],  # noqa: S603
                         preexec_fn=_child_setup, env=node_environment())  # noqa: PLW1509 - setpgrp and prctl only
        for name in names
    ]
    stop = []

    def on_signal(signum, _frame):
        stop.append(signum)

    def stopping() -> bool:  # asked to stop, or a node exited
        return bool(stop) or any(child.poll() is not None for child in children)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = 0
    try:
        if driver is not None:
            try:
                driver.bring_up(args.timeout, stopping)
            except TransitionFailed as exc:
                status = report_failure('ici-bringup', exc)
        while not status and not stopping():
            time.sleep(0.1)
    finally:
        if driver is not None:  # the lifecycle's way down first; a second Ctrl-C skips to the signal
            running = [name for name, child in zip(names, children, strict=True) if child.poll() is None]
            driver.stop(running, STOP_TIMEOUT_S, lambda: len(stop) > 1)
            driver.close()
        for child in children:
            if child.poll() is None:
                child.send_signal(signal.SIGINT)  # the nodes shut down as on Ctrl-C
        deadline = time.monotonic() + EXIT_TIMEOUT_S
        for name, child in zip(names, children, strict=True):
            try:
                child.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:  # a hang: its threads' stacks to stderr (runner's faulthandler), then kill
                print(f'ici-bringup: {name} (pid {child.pid}) did not exit within {EXIT_TIMEOUT_S:g} s of SIGINT; '
                      'its threads follow, then it is killed', file=sys.stderr, flush=True)
                child.send_signal(signal.SIGUSR1)
                time.sleep(1.0)
                child.kill()
                child.wait()
        for s, handler in previous.items():
            signal.signal(s, handler)
    # stopped as asked: a clean exit, killed by the SIGINT, or interrupted during its start-up (runner: 130)
    stopped = (0, -signal.SIGINT, 128 + signal.SIGINT)
    failures = [child.returncode for child in children if child.returncode not in stopped]
    return status or (failures[0] if failures else 0)


if __name__ == '__main__':
    sys.exit(main())
