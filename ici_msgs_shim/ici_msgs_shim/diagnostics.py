"""diagnostic_msgs/DiagnosticArray from plain dictionaries."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ici_msgs_shim.backends import MessageBackend
from ici_msgs_shim.stamps import header

OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels


def diagnostic_array(
    backend: MessageBackend,
    stamp_ns: int,
    name: str,
    level: int,
    message: str,
    values: Mapping[str, object],
    hardware_id: str = '',
) -> Any:
    """One DiagnosticStatus in a DiagnosticArray; values are written with str()."""
    status = backend.new(
        'diagnostic_msgs/msg/DiagnosticStatus',
        level=backend.byte(level),
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[backend.new('diagnostic_msgs/msg/KeyValue', key=str(k), value=str(v)) for k, v in values.items()],
    )
    return backend.new('diagnostic_msgs/msg/DiagnosticArray', header=header(backend, stamp_ns, ''), status=[status])

