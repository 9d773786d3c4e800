"""``ici-bringup --managed``: the managed nodes, driven through their lifecycle as a lifecycle manager does.

A small rclpy node of bringup's own (``ici_bringup``, in the nodes' namespace:
it is initialised with the same ROS arguments, so ``--namespace`` and
``-r __ns:=`` resolve alike) calls each node's ``<node>/change_state``
(lifecycle_msgs/srv/ChangeState): configure every node, then activate every
node. A node that refuses (``success: false``) logs why as ``configure failed:
REASON``; bringup reads that line from ``/rosout`` and reports it. Stopping
goes the other way: deactivate, cleanup, shutdown, each node from the state it
reached, before bringup signals the processes as it does for plain nodes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from ici_geometry.errors import IciError

MANAGED_NODES = {'ici_localizer': 'ici_localizer.managed', 'ici_selfcalib': 'ici_selfcalib.managed'}
# transition label (as rcl_lifecycle names it; the node looks it up from its current state) -> the state it leads to
TRANSITIONS = {'configure': 'inactive', 'activate': 'active', 'deactivate': 'inactive', 'cleanup': 'unconfigured',
               'shutdown': 'finalized'}
BRING_UP = ('configure', 'activate')
# the stop sequence, and the states each step applies to (shutdown: from wherever an earlier step left a node)
STOP = (('deactivate', {'active'}), ('cleanup', {'inactive'}), ('shutdown', {'unconfigured', 'inactive', 'active'}))
REASON_WAIT_S = 2.0  # how long a refusal's log line may trail the service's answer (another topic)
ANSWER_S = 5.0  # a change_state answer not back by then may have been lost: get_state tells (see _Request)


class TransitionFailed(IciError):
    """A node refused a lifecycle transition, or did not answer in time."""

    kind = 'transition_failed'


class _Request:
    """One node's transition in flight: the change_state call, and get_state calls in case its answer is lost.

    Fast DDS drops a service's answer when the server's reply writer has not yet
    matched the client's reader (loaded machines, the first call after
    discovery): a change_state answer not back after ``ANSWER_S`` is looked for
    in the node's state instead (get_state is idempotent, so it is asked again
    until one answer comes back).
    """

    def __init__(self, driver: LifecycleDriver, name: str, label: str) -> None:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        self.driver, self.name, self.label, self.start = driver, name, label, driver.states[name]
        self.sent = time.monotonic()
        self.answer = driver.clients[name].call_async(ChangeState.Request(transition=Transition(label=label)))
        self.query: Any = None
        self.queried = 0.0
        self.succeeded: bool | None = None  # None while undecided

    def poll(self) -> bool:
        """Whether the outcome is known (``succeeded``)."""
        from lifecycle_msgs.srv import GetState

        if self.succeeded is not None:
            return True
        if self.answer.done():
            self.succeeded = self.answer.result().success
        elif self.query is not None and self.query.done():
            state, self.query = self.query.result().current_state.label, None
            if state == TRANSITIONS[self.label]:
                self.succeeded = True
            elif state == self.start and self.driver.logged(self.name, self.label) is not None:
                self.succeeded = False  # refused: back where it was, and it said why
        elif time.monotonic() - max(self.sent, self.queried) > ANSWER_S:  # no answer yet: ask (again)
            self.query, self.queried = self.driver.state_clients[self.name].call_async(GetState.Request()), time.monotonic()
        return self.succeeded is not None


class LifecycleDriver:
    """Calls the nodes' ``change_state`` services and keeps the state each one reached."""

    def __init__(self, ros_argv: Sequence[str], names: Sequence[str]) -> None:
        import rclpy
        from lifecycle_msgs.srv import ChangeState, GetState
        from rcl_interfaces.msg import Log
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        # bringup handles SIGINT / SIGTERM itself: rclpy's handler would shut this context down mid-stop
        rclpy.init(args=list(ros_argv), context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('ici_bringup', context=self.context, enable_rosout=False,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.clients = {name: self.node.create_client(ChangeState, f'{name}/change_state') for name in names}
        self.state_clients = {name: self.node.create_client(GetState, f'{name}/get_state') for name in names}
        self.states = dict.fromkeys(names, 'unconfigured')
        # each node's rosout logger name ('/robot1/ici_localizer' logs as 'robot1.ici_localizer')
        self._loggers = {self.node.resolve_service_name(name).lstrip('/').replace('/', '.'): name for name in names}
        self.errors: dict[str, list[str]] = {name: [] for name in names}  # the first line of each error a node logged
        self._error_level = Log.ERROR
        rosout_qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(Log, '/rosout', self._on_log, rosout_qos)

    def _on_log(self, msg: Any) -> None:
        name = self._loggers.get(msg.name)
        if name is not None and msg.level >= self._error_level:
            self.errors[name].append(msg.msg.splitlines()[0] if msg.msg else '')

    def logged(self, name: str, label: str) -> str | None:
        """The line the node logged for refusing ``label`` (``configure failed: REASON``), if it did."""
        return next((line for line in reversed(self.errors[name]) if line.startswith(f'{label} failed')), None)

    def _spin_until(self, done: Callable[[], bool], timeout_s: float, abort: Callable[[], bool]) -> bool:
        """Spin until ``done()``; False if ``abort()`` or the timeout came first."""
        deadline = time.monotonic() + timeout_s
        while not done():
            if abort() or time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def change(self, label: str, names: Sequence[str], timeout_s: float, abort: Callable[[], bool]) -> bool:
        """Take each node in ``names`` through the transition ``label``, all at once.

        True when every one made it; False if ``abort()`` (a stop, a node's exit)
        came first; TransitionFailed, naming the node and its reason, if one
        refused or did not answer within ``timeout_s``.
        """
        if not names:
            return True
        def ready(name: str) -> bool:
            return self.clients[name].service_is_ready() and self.state_clients[name].service_is_ready()

        if not self._spin_until(lambda: all(ready(n) for n in names), timeout_s, abort):
            if abort():
                return False
            missing = next(n for n in names if not ready(n))
            raise TransitionFailed(f'{missing}: no lifecycle services ({self.clients[missing].srv_name}) '
                                   f'after {timeout_s:g} s')
        for name in names:
            self.errors[name].clear()
        requests = [_Request(self, name, label) for name in names]
        decided = self._spin_until(lambda: all([r.poll() for r in requests]), timeout_s, abort)
        for request in requests:
            if request.succeeded is None:
                self.states[request.name] = 'unknown'  # mid-transition: left to the signal
            elif request.succeeded:
                self.states[request.name] = TRANSITIONS[label]
        if not decided:
            if abort():
                return False
            late = next(r.name for r in requests if r.succeeded is None)
            raise TransitionFailed(f'{late}: no answer to {label} within {timeout_s:g} s')
        refused = next((r.name for r in requests if not r.succeeded), None)
        if refused is not None:
            raise TransitionFailed(f'{refused}: {self._reason(refused, label, abort)}')
        return True

    def _reason(self, name: str, label: str, abort: Callable[[], bool]) -> str:
        """The line the node logged for its refusal (it may arrive after the answer), or where to look."""
        self._spin_until(lambda: self.logged(name, label) is not None, REASON_WAIT_S, abort)
        return self.logged(name, label) or f'{label} failed (the node logged no reason; see its output)'

    def bring_up(self, timeout_s: float, abort: Callable[[], bool]) -> bool:
        """Configure, then activate, every node; False if aborted, TransitionFailed if one refused."""
        return all(self.change(label, list(self.clients), timeout_s, abort) for label in BRING_UP)

    def stop(self, names: Sequence[str], timeout_s: float, abort: Callable[[], bool]) -> None:
        """Deactivate, clean up and shut down each of ``names`` (nodes still running) from the state it is in.

        Best effort: a node that refuses or does not answer is left to the
        signal that follows (its own shutdown releases it as well).
        """
        for label, states in STOP:
            if abort():
                return
            try:
                self.change(label, [n for n in names if self.states[n] in states], timeout_s, abort)
            except TransitionFailed:
                continue

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
