"""Parameter scaffolding shared by the ici nodes: descriptors and the diagnostics timer.

Ranges and read-only flags live in the descriptors, so rclpy enforces them at
start-up (an out-of-range ``-p`` override fails to declare, which
:func:`~ici_msgs_shim.runner.run_node` reports in one line) and on every
later change, and ``ros2 param describe`` shows them. A parameter that a node
reads only at start-up is declared read-only: a change it would ignore is
refused, never accepted and then dropped.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

if TYPE_CHECKING:
    from ici_msgs_shim.lifecycle import Activity

DIAGNOSTICS_PERIOD_PARAMETER = 'diagnostic_updater.period'  # diagnostic_updater's name
# a zero period would make the timer fire continuously (one core at 100 %); an hour is plenty slow
DIAGNOSTICS_PERIOD_RANGE = FloatingPointRange(from_value=0.01, to_value=3600.0)


def descriptor(
    description: str,
    kind: int,
    *,
    read_only: bool = False,
    floating: tuple[float, float] | None = None,
    integer: tuple[int, int] | None = None,
) -> ParameterDescriptor:
    """A ParameterDescriptor with an optional inclusive range (``floating`` or ``integer``)."""
    extra: dict[str, Any] = {}
    if floating is not None:
        extra['floating_point_range'] = [FloatingPointRange(from_value=float(floating[0]), to_value=float(floating[1]))]
    if integer is not None:
        extra['integer_range'] = [IntegerRange(from_value=int(integer[0]), to_value=int(integer[1]))]
    return ParameterDescriptor(description=description, type=kind, read_only=read_only, **extra)


NO_HARDWARE_ID = 'none'  # diagnostic_updater's hardware_id when none is set


class DiagnosticsTimer:
    """The diagnostics of a node, as diagnostic_updater publishes them, and the timer that sends them.

    Parameters: ``diagnostic_updater.period`` (seconds, as diagnostic_updater names it); ``hardware_id`` (empty: the
    camera frame, i.e. the frame_id of the latest input message, or the one the node was given; before either,
    ``none``, as diagnostic_updater sends when no id is set: every status carries one); ``input_min_rate_hz`` and ``input_max_rate_hz`` (0: unbounded), the
    expected rate of the input topic. Each message holds the node's task status, named
    ``<fully qualified node name>: <task>``, and ``<fully qualified node name>: <input topic> topic
    status``, the input's :class:`~ici_msgs_shim.diagnostics.FrequencyStatus` (STALE when it stops).
    A change of any of them takes effect at once.
    """

    @staticmethod
    def declare_parameters(node: Any, default_s: float = 1.0) -> None:
        """Declare the diagnostics parameters (in the node's constructor, before the timer is made)."""
        from rcl_interfaces.msg import ParameterType

        node.declare_parameter(
            DIAGNOSTICS_PERIOD_PARAMETER, default_s,
            ParameterDescriptor(description='seconds between /diagnostics messages', type=ParameterType.PARAMETER_DOUBLE,
                                floating_point_range=[DIAGNOSTICS_PERIOD_RANGE]),
        )
        node.declare_parameter('hardware_id', '', descriptor(
            "hardware_id of the diagnostics (empty: the camera frame, the input's frame_id; 'none' until it is known)", ParameterType.PARAMETER_STRING))
        for name, bound in (('input_min_rate_hz', 'lowest'), ('input_max_rate_hz', 'highest')):
            node.declare_parameter(name, 0.0, descriptor(
                f'{bound} expected rate of the input topic for its frequency status (0: unbounded)',
                ParameterType.PARAMETER_DOUBLE, floating=(0.0, 1e6)))

    def __init__(self, node: Any, callback: Any, input_topic: str = '', activity: Activity | None = None,
                 camera_frame: str = '') -> None:
        """The timer, from the parameters :meth:`declare_parameters` declared; ``activity`` (the node's)
        turns the task's status into 'inactive' while a managed node is inactive; ``camera_frame``: the
        hardware_id until an input message names its frame."""
        from ici_msgs_shim.diagnostics import FrequencyStatus

        self.node, self.input_topic, self.camera_frame, self.activity = node, input_topic, camera_frame, activity
        self.input = FrequencyStatus(node.get_parameter('input_min_rate_hz').value, node.get_parameter('input_max_rate_hz').value)
        self.timer = node.create_timer(node.get_parameter(DIAGNOSTICS_PERIOD_PARAMETER).value, callback)

    @property
    def period_s(self) -> float:
        return self.timer.timer_period_ns / 1e9

    def saw_input(self, frame_id: str = '') -> None:
        """One input message arrived (decodable or not: the frequency is the topic's)."""
        self.input.tick()
        if frame_id:
            self.camera_frame = frame_id

    def array(self, backend: Any, stamp_ns: int, task: str, level: int, message: str, values: Any) -> Any:
        """The DiagnosticArray: the task's status and the input topic's frequency status."""
        from ici_msgs_shim.diagnostics import diagnostic_status, diagnostic_statuses

        name = self.node.get_fully_qualified_name()
        hardware_id = self.node.get_parameter('hardware_id').value or self.camera_frame or NO_HARDWARE_ID
        topic = self.node.resolve_topic_name(self.input_topic) if self.input_topic else 'input'
        if self.activity is not None:  # a managed node's state, and what it dropped while inactive
            level, message = self.activity.status(level, message, topic)
            values = {**values, **self.activity.values()}
        return diagnostic_statuses(backend, stamp_ns, [
            diagnostic_status(backend, f'{name}: {task}', level, message, values, hardware_id),
            diagnostic_status(backend, f'{name}: {topic} topic status', *self.input.report(), hardware_id),
        ])

    def apply(self, parameters: list[Any]) -> None:
        """Post-set callback part: re-time the timer if the period changed (rclpy checked the range)."""
        for parameter in parameters:
            if parameter.name == DIAGNOSTICS_PERIOD_PARAMETER:
                self.timer.timer_period_ns = round(parameter.value * 1e9)
                self.timer.reset()  # rcl keeps the old deadline otherwise: an hour-long period would linger
            elif parameter.name == 'input_min_rate_hz':
                self.input.min_hz = parameter.value
            elif parameter.name == 'input_max_rate_hz':
                self.input.max_hz = parameter.value
