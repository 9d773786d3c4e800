"""The two ways an ici node runs: always active (:class:`ConfiguredNode`) or managed (:class:`ManagedNode`).

A node is written once, as three steps, and both variants run them:

* ``_declare_parameters()``: every parameter, in the constructor (so ``-p``,
  params files and ``ros2 param`` see them before anything else happens);
* ``_configure()``: validation, maps, publishers, subscriptions, services,
  timers, parameter callbacks (:meth:`ConfiguredNode.add_parameter_callbacks`)
  and, last, anything that is not a ROS entity (threads): a failure part-way
  then leaves nothing behind but ROS entities, which are tracked here;
* ``_release()``: stop what ``_configure()`` started that is not a ROS entity
  (threads) and keep what must outlive the node (the localizer saves its
  learned map); ROS entities and parameter callbacks made during
  ``_configure()`` are destroyed here, after it;
* ``_forget()``: drop the data the configuration held (maps, sessions), when
  a managed node is cleaned up or shut down; a destroyed node keeps it, for
  whoever still holds the object.

Outputs are made with :meth:`ConfiguredNode.create_output_publisher`, and input
callbacks ask :attr:`ConfiguredNode.activity` whether to process a message. The
plain variant (``LocalizerNode``, ``SelfCalibrationNode``) declares and
configures in its constructor and is active until destroyed. The managed one
(``class ManagedX(ManagedNode, X)``) is an ``rclpy.lifecycle`` node:

* configure runs ``_configure()``; a refusal (an ici error, a parameter error) is
  logged as one line ``configure failed: REASON`` and the node stays
  unconfigured, to be configured again once its parameters are fixed;
* activate enables the outputs (lifecycle publishers) and the processing of input;
* deactivate disables both: input that arrives is dropped and counted, and
  diagnostics (a plain publisher) keep going and say the node is inactive;
* cleanup and shutdown (and error processing) run the release and forget.

Parameters a plain node reads only at start-up are read-only; in the managed
variant they are read at configure, so they can be set while the node is
unconfigured and are refused while it is configured.
"""

from __future__ import annotations

import copy
import traceback
from collections.abc import Callable, Iterator
from typing import Any, ClassVar

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleNodeMixin, LifecyclePublisher, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node

from ici_geometry.errors import IciError
from ici_msgs_shim.diagnostics import WARN
from ici_msgs_shim.runner import describe_failure


class Activity:
    """Whether a node processes its input now, and how many input messages it dropped while it did not."""

    def __init__(self, *, managed: bool) -> None:
        self.managed = managed
        self.active = not managed  # a managed node starts unconfigured, a plain one is active from the start
        self.dropped = 0

    def admit(self) -> bool:
        """True if an input message is to be processed; otherwise it is counted as dropped."""
        if not self.active:
            self.dropped += 1
        return self.active

    def status(self, level: int, message: str, input_topic: str) -> tuple[int, str]:
        """The diagnostics' (level, message): the node's own while active, 'inactive' otherwise."""
        if self.active:
            return level, message
        return WARN, f'inactive: {input_topic} messages are dropped ({self.dropped} so far) until the node is activated'

    def values(self) -> dict[str, object]:
        """Diagnostics values of the managed variant (none for the plain one, whose diagnostics stay as they were)."""
        if not self.managed:
            return {}
        return {'lifecycle_state': 'active' if self.active else 'inactive', 'dropped_while_inactive': self.dropped}


class ConfiguredNode(Node):
    """The plain variant: declared and configured in the constructor, active until destroyed.

    Subclasses set ``NODE_NAME`` and implement the three steps (module docstring).
    """

    NODE_NAME: ClassVar[str]

    def __init__(self, **node_options: Any) -> None:
        super().__init__(self.NODE_NAME, **node_options)
        self.activity = Activity(managed=False)
        self._configured = False
        self._retired = RetiredEventHandlers(self)
        self._declare_parameters()
        self._configure_tracked()

    # --- the node's three steps ----------------------------------------------------
    def _declare_parameters(self) -> None:
        """Declare every parameter (constructor, both variants)."""
        raise NotImplementedError

    def _configure(self) -> None:
        """Validate, load and create everything the node runs with; raise an ici error to refuse."""
        raise NotImplementedError

    def _release(self) -> None:
        """Stop what a completed ``_configure()`` started that is not a ROS entity (threads); save results."""

    def _forget(self) -> None:
        """Drop the data of the configuration (maps, sessions): the managed node's cleanup and shutdown."""

    def _activated(self) -> None:
        """Managed variant, after activation: publish what was withheld while inactive (latched outputs)."""

    # --- what the steps use -----------------------------------------------------------
    def create_output_publisher(self, msg_type: Any, topic: str, qos: Any, **kwargs: Any) -> Any:
        """A publisher of the node's results (a lifecycle publisher, silent while inactive, when managed)."""
        return self.create_publisher(msg_type, topic, qos, **kwargs)

    def add_parameter_callbacks(self, validate: Callable[[list[Any]], SetParametersResult],
                                apply: Callable[[list[Any]], None]) -> None:
        """The node's on-set (validate) and post-set (apply) parameter callbacks, removed at release."""
        self.add_on_set_parameters_callback(validate)
        self.add_post_set_parameters_callback(apply)
        self._parameter_callbacks.append((validate, apply))

    # --- configure and release, with the ROS entities they make --------------------
    def _entities(self) -> Iterator[Any]:
        yield from self.publishers
        yield from self.subscriptions
        yield from self.services
        yield from self.clients
        yield from self.timers

    def _configure_tracked(self) -> None:
        """``_configure()``, remembering what it creates; on failure that is destroyed and the error raised."""
        self._before_configure = list(self._entities())
        self._parameter_callbacks: list[tuple[Any, Any]] = []
        try:
            self._configure()
        except BaseException:
            self._destroy_configured_entities()
            raise
        self._configured = True

    def _unconfigure(self, *, forget: bool) -> None:
        """Release a configured node: the node's own resources, then the ROS entities configure made."""
        if not self._configured:
            return
        self._configured = False
        self.activity.active = False
        try:
            self._release()
        finally:
            self._destroy_configured_entities()
        if forget:
            self._forget()

    def _destroy_configured_entities(self) -> None:
        for validate, apply in self._parameter_callbacks:
            self.remove_on_set_parameters_callback(validate)
            self.remove_post_set_parameters_callback(apply)
        self._parameter_callbacks = []
        before = {id(entity) for entity in self._before_configure}
        for entity in [e for e in self._entities() if id(e) not in before]:
            self._retired.take_from(entity)  # its QoS event handlers outlive it by an executor round
            self._destroy_entity(entity)

    def _destroy_entity(self, entity: Any) -> None:
        if isinstance(entity, LifecyclePublisher):
            self.destroy_lifecycle_publisher(entity)  # type: ignore[attr-defined] - the managed variant's
        elif entity in self.publishers:
            self.destroy_publisher(entity)
        elif entity in self.subscriptions:
            self.destroy_subscription(entity)
        elif entity in self.services:
            self.destroy_service(entity)
        elif entity in self.clients:
            self.destroy_client(entity)
        else:
            self.destroy_timer(entity)

    def destroy_node(self) -> None:
        self._unconfigure(forget=False)
        self._retired.destroy_all()
        super().destroy_node()


class RetiredEventHandlers:
    """QoS event handlers of destroyed publishers and subscriptions, destroyed one executor round later.

    rclpy (Jazzy) builds a wait set in the executor's thread while a callback may
    run in another (a MultiThreadedExecutor, a component container): if the
    callback destroys a subscription, whose QoS event handlers the wait set has
    already taken in, the executor's thread next re-enters a handler whose
    destruction was requested and dies with ``InvalidHandle`` (ros2/rclpy#1284,
    #1206; fixed upstream in ros2/rclpy#1590, not in Jazzy's wheels). A managed
    node's ``cleanup`` is such a callback (the change_state service).

    So a destroyed entity's handlers are first taken off the node (no wait set
    built afterwards contains them) and a guard condition is triggered; its
    callback runs only after the executor has woken from, and released, every
    wait set built before (rclpy yields a guard's callback after the wait set's
    scope), and only then are the handlers destroyed. A handler whose event was
    taken in but not yet processed waits one more round. The entities themselves
    are destroyed at once (each handler holds its rcl parent until it goes, so
    the topic leaves the graph a round later).
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self._handlers: list[Any] = []
        self._guard = node.create_guard_condition(self._destroy_idle)

    def take_from(self, entity: Any) -> None:
        """Detach ``entity``'s event handlers from it and from the node, before the entity is destroyed."""
        handlers = list(getattr(entity, 'event_handlers', None) or ())
        if not handlers:
            return
        entity.event_handlers = []  # rclpy's destroy_* would destroy them with the entity
        for handler in handlers:
            self._node.remove_waitable(handler)
        self._handlers.extend(handlers)
        self._guard.trigger()

    def _destroy_idle(self) -> None:
        busy = []
        for handler in self._handlers:
            if handler._executor_event:  # noqa: SLF001 - taken in a wait set, its callback still to run
                busy.append(handler)
            else:
                handler.destroy()
        self._handlers = busy
        if busy:
            self._guard.trigger()

    def destroy_all(self) -> None:
        """At the node's destruction (no executor spins it any more): every handler, now."""
        for handler in self._handlers:
            handler.destroy()
        self._handlers = []


SUCCESS, FAILURE, ERROR = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE, TransitionCallbackReturn.ERROR


class ManagedNode(LifecycleNodeMixin):
    """The managed variant of a :class:`ConfiguredNode` subclass X: ``class ManagedX(ManagedNode, X)``.

    The constructor only declares the parameters; the transitions do the rest
    (module docstring). Destroying the node releases it as shutdown does.
    """

    NODE_NAME: ClassVar[str]
    activity: Activity
    _configured: bool

    def __init__(self, **node_options: Any) -> None:
        Node.__init__(self, self.NODE_NAME, **node_options)  # not X's constructor: it would configure
        self.activity = Activity(managed=True)
        self._configured = False
        self._retired = RetiredEventHandlers(self)
        self._read_at_configure: set[str] = set()  # start-up parameters: settable while unconfigured
        self._declare_parameters()  # type: ignore[attr-defined]
        self.add_on_set_parameters_callback(self._refuse_while_configured)
        LifecycleNodeMixin.__init__(self)

    def declare_parameter(self, name: str, value: Any = None, descriptor: ParameterDescriptor | None = None,
                          ignore_override: bool = False) -> Any:
        """As rclpy's, but a read-only parameter is read at configure: writable until then (and after cleanup)."""
        if descriptor is not None and descriptor.read_only and hasattr(self, '_read_at_configure'):
            descriptor = copy.deepcopy(descriptor)
            descriptor.read_only = False
            descriptor.description += ' (managed node: read at configure; refused while configured)'
            self._read_at_configure.add(name)
        return Node.declare_parameter(self, name, value, descriptor, ignore_override)

    def _refuse_while_configured(self, parameters: list[Any]) -> SetParametersResult:
        if self._configured:
            for parameter in parameters:
                if parameter.name in self._read_at_configure:
                    return SetParametersResult(successful=False, reason=(
                        f'{parameter.name} is read at configure: clean the node up to change it'))
        return SetParametersResult(successful=True)

    def create_output_publisher(self, msg_type: Any, topic: str, qos: Any, **kwargs: Any) -> Any:
        return self.create_lifecycle_publisher(msg_type, topic, qos, **kwargs)

    # --- transitions ------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure_tracked()  # type: ignore[attr-defined]
        except Exception as exc:  # noqa: BLE001 - a refusal is one line; anything else is logged with its traceback
            if not self.context.ok():
                return FAILURE  # interrupted (Ctrl-C during the configuration): nothing to report
            if isinstance(exc, (IciError, ParameterException)):
                self.get_logger().error(f'configure failed: {describe_failure(exc)}')
                return FAILURE
            self.get_logger().error(f'configure failed: {describe_failure(exc)}\n{traceback.format_exc()}')
            return ERROR
        self.get_logger().info('configured (inactive)')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)  # enables the lifecycle publishers
        self.activity.active = True
        self._activated()  # type: ignore[attr-defined]
        self.get_logger().info('activated')
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.activity.active = False
        self.get_logger().info('deactivated: input is dropped until activated')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._unconfigure(forget=True)  # type: ignore[attr-defined]
        self.get_logger().info('cleaned up (unconfigured)')
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._unconfigure(forget=True)  # type: ignore[attr-defined]
        self.get_logger().info('shut down (finalized)')
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._unconfigure(forget=True)  # type: ignore[attr-defined]
        return super().on_error(state)  # SUCCESS: back to unconfigured, as after a cleanup

    @property
    def lifecycle_state(self) -> str:
        """The state's label: unconfigured, inactive, active, finalized (or a transition's)."""
        return self._state_machine.current_state[1]

    def destroy_node(self) -> None:
        """Shut down first (the release; through the state machine while the context is alive)."""
        if self.lifecycle_state != 'finalized' and self.context.ok():
            try:
                self.trigger_shutdown()
            except Exception:  # noqa: BLE001 - e.g. mid-transition: the release below still runs
                self.get_logger().debug(f'shutdown transition not possible:\n{traceback.format_exc()}')
        super().destroy_node()  # type: ignore[misc] - ConfiguredNode's: releases if still configured
        # rclpy leaves the state machine (which holds the node and its lifecycle services) to the garbage
        # collector: until then the node stays on the graph with services nobody answers. Once the context is
        # shut down (Ctrl-C, the process ending) nobody can call them, and destroying it then was seen to block
        # for over 10 s on a loaded machine (2 of 45 exits under ici-bringup): the context's end takes it along.
        if self.context.ok():
            self._state_machine.destroy_when_not_in_use()
