"""Running ici programs on a ROS 2 graph: the command line, rclpy's life cycle, start-up errors.

Every ici program that joins the graph (the two nodes, ``ici-bringup``,
``ici-replay``, ``ici-listen``, ``ici-pose-report``) starts and stops here, so
all of them take ROS arguments the same way, after their own options::

    ici-listen /pose --ros-args -r __ns:=/robot1 -p use_sim_time:=true

and all of them turn a failure to start (a bad parameter, an unreadable map,
malformed ROS arguments) into one line ``PROGRAM: error: REASON`` and exit
status 2 instead of a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

STARTUP_FAILURE = 2  # exit status of a program that could not start, as for a bad command-line option
INTERRUPTED = 130  # exit status of a program stopped by Ctrl-C (SIGINT) before it ran, as shells report it


def split_command_line(argv: Sequence[str] | None = None) -> tuple[list[str], list[str]]:
    """(the program's own arguments, for argparse; the whole command line, for ``rclpy.init``).

    ``argv`` excludes the program name, as argparse takes it; None means ``sys.argv[1:]``.
    """
    from rclpy.utilities import remove_ros_args

    full = [sys.argv[0], *(sys.argv[1:] if argv is None else argv)]
    return remove_ros_args(full)[1:], full


def parse_command_line(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> tuple[argparse.Namespace, list[str]]:
    """The program's options (``--ros-args ...`` removed) and the whole command line for :func:`ros_graph`."""
    own, full = split_command_line(argv)
    return parser.parse_args(own), full


def describe_failure(exc: BaseException) -> str:
    """One line for a start-up failure: the reason, prefixed by its type unless it is a plain refusal.

    ici's own errors and rclpy's parameter errors say what is wrong in their
    message; anything else (an rcl error, a bug) also names its type, so the
    line is still enough to search for.
    """
    from rclpy.exceptions import ParameterException

    from ici_geometry.errors import IciError

    message = ' '.join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, (IciError, ParameterException)):
        return message
    return f'{type(exc).__name__}: {message}'


def report_failure(program: str, exc: BaseException | str) -> int:
    reason = exc if isinstance(exc, str) else describe_failure(exc)
    print(f'{program}: error: {reason}', file=sys.stderr)
    return STARTUP_FAILURE


@contextmanager
def ros_graph(ros_argv: Sequence[str]) -> Iterator[None]:
    """rclpy initialised with the whole command line (remappings, ``-p``, ``--params-file``); shut down after."""
    import rclpy

    rclpy.init(args=list(ros_argv))
    try:
        yield
    finally:
        rclpy.try_shutdown()


SPIN_WAKE_S = 0.5  # the executor's longest wait, so that Ctrl-C is seen within it


def spin_until_shutdown(nodes: Sequence[Any], *, threads: int = 1) -> None:
    """Spin ``nodes`` until Ctrl-C or an external shutdown, then destroy them."""
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor

    executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
    for node in nodes:
        executor.add_node(node)
    context = nodes[0].context
    try:
        # not executor.spin(): its wait has no timeout, and a managed node cleaned up has no timer left to end
        # it; rclpy's SIGINT guard condition was seen not to wake it (2 of 26 exits under ici-bringup on a
        # loaded machine, 10 s in the wait). Each wait ending within SPIN_WAKE_S lets the interpreter raise
        # the pending KeyboardInterrupt whatever the guard condition does.
        while context.ok():
            executor.spin_once(timeout_sec=SPIN_WAKE_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # a callback that was running when Ctrl-C shut the context down (e.g. a managed node's
        # configure) fails on the dead context: that is the shutdown, not an error of its own
        if all(node.context.ok() for node in nodes):
            raise
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()


def run_nodes(
    program: str,
    factories: Sequence[Callable[[], Any]],
    argv: Sequence[str] | None = None,
    *,
    threads: int = 1,
    ros_argv: Sequence[str] | None = None,
    description: str = '',
) -> int:
    """Start the nodes ``factories`` build and spin them; any start-up failure is one line and exit 2.

    ``ros_argv`` (the whole command line) is given by programs that parsed
    their own options first; otherwise ``argv`` must hold ROS arguments only,
    or ``-h`` / ``--help``, which prints ``description`` and exits.
    """
    _dump_stacks_on_sigusr1()
    try:
        if ros_argv is None:
            own, ros_argv = split_command_line(argv)
            if own and set(own) <= {'-h', '--help'}:
                print(f'usage: {program} [--ros-args -p NAME:=VALUE --params-file FILE -r FROM:=TO ...]\n\n{description}')
                return 0
            if own:
                return report_failure(program, f'unexpected arguments {own}; set parameters with --ros-args -p NAME:=VALUE')
        with ros_graph(ros_argv):
            nodes = []
            try:
                for factory in factories:
                    nodes.append(factory())
            except Exception as exc:  # noqa: BLE001 - any start-up failure is reported in one line, never a traceback
                if _interrupted():
                    return _destroy_quietly(nodes)
                for node in nodes:
                    node.destroy_node()
                return report_failure(program, exc)
            if _interrupted():
                return _destroy_quietly(nodes)
            spin_until_shutdown(nodes, threads=threads)
    except KeyboardInterrupt:
        return INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - malformed --ros-args and rcl initialisation errors
        return report_failure(program, exc)
    return 0


def _dump_stacks_on_sigusr1() -> None:
    """SIGUSR1 prints every thread's stack to stderr (ici-bringup sends it to a node that hangs on exit)."""
    import faulthandler
    import signal

    if not hasattr(signal, 'SIGUSR1'):
        return
    try:
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    except (AttributeError, OSError, ValueError):  # stderr is not a file (a test capturing it): nothing to dump to
        return


def _interrupted() -> bool:
    """Whether Ctrl-C shut the context down during the start-up.

    rclpy's SIGINT handler shuts the context down and then raises
    KeyboardInterrupt, which a native callback can swallow (llvmlite's, while the
    localizer loads its numba kernels): the constructor then goes on and fails on
    the dead context, or ends with a node that can never spin. Either way the
    start was interrupted, not refused.
    """
    import rclpy

    return not rclpy.ok()


def _destroy_quietly(nodes: Sequence[Any]) -> int:
    """Destroy the nodes of an interrupted start-up (the context is gone: errors are its echo); status 130."""
    for node in nodes:
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001, S112 - nothing to report: the user stopped the program
            continue
    return INTERRUPTED


def run_node(factory: Callable[[], Any], program: str, argv: Sequence[str] | None = None, description: str = '') -> int:
    """One node as a program: ``PROGRAM --ros-args ...`` (``--help`` prints ``description``)."""
    return run_nodes(program, [factory], argv, description=description)
