"""Parameter scaffolding shared by the ici nodes: descriptors and the diagnostics timer.

Ranges and read-only flags live in the descriptors, so rclpy enforces them at
start-up (an out-of-range ``-p`` override fails to declare, which
:func:`~ici_msgs_shim.runner.run_node` reports in one line) and on every
later change, and ``ros2 param describe`` shows them. A parameter that a node
reads only at start-up is declared read-only: a change it would ignore is
refused, never accepted and then dropped.
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

DIAGNOSTICS_PERIOD_PARAMETER = 'diagnostics_period_s'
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


class DiagnosticsTimer:
    """The ``diagnostics_period_s`` parameter and the timer it drives; a change takes effect at once."""

    def __init__(self, node: Any, callback: Any, default_s: float = 1.0) -> None:
        from rcl_interfaces.msg import ParameterType

        node.declare_parameter(
            DIAGNOSTICS_PERIOD_PARAMETER, default_s,
            ParameterDescriptor(description='seconds between /diagnostics messages', type=ParameterType.PARAMETER_DOUBLE,
                                floating_point_range=[DIAGNOSTICS_PERIOD_RANGE]),
        )
        self.timer = node.create_timer(node.get_parameter(DIAGNOSTICS_PERIOD_PARAMETER).value, callback)

    @property
    def period_s(self) -> float:
        return self.timer.timer_period_ns / 1e9

    def apply(self, parameters: list[Any]) -> None:
        """Post-set callback part: re-time the timer if the period changed (rclpy checked the range)."""
        for parameter in parameters:
            if parameter.name == DIAGNOSTICS_PERIOD_PARAMETER:
                self.timer.timer_period_ns = round(parameter.value * 1e9)
                self.timer.reset()  # rcl keeps the old deadline otherwise: an hour-long period would linger
