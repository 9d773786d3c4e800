"""diagnostic_msgs/DiagnosticArray from plain dictionaries, with diagnostic_updater's conventions.

diagnostic_updater is not on PyPI; its conventions are followed here: each status is named
``<fully qualified node name>: <task>`` and carries a ``hardware_id``, and the input topic gets a
frequency status (:class:`FrequencyStatus`, diagnostic_updater's FrequencyStatus with the same keys
and messages) that goes STALE when the input stops.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ici_msgs_shim.backends import MessageBackend
from ici_msgs_shim.stamps import header

OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels


def diagnostic_status(backend: MessageBackend, name: str, level: int, message: str, values: Mapping[str, object],
                      hardware_id: str = '') -> Any:
    """One DiagnosticStatus; values are written with str()."""
    return backend.new(
        'diagnostic_msgs/msg/DiagnosticStatus',
        level=backend.byte(level),
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[backend.new('diagnostic_msgs/msg/KeyValue', key=str(k), value=str(v)) for k, v in values.items()],
    )


def diagnostic_statuses(backend: MessageBackend, stamp_ns: int, statuses: Sequence[Any]) -> Any:
    """A DiagnosticArray of the given DiagnosticStatus messages."""
    return backend.new('diagnostic_msgs/msg/DiagnosticArray', header=header(backend, stamp_ns, ''), status=list(statuses))


@dataclass
class FrequencyStatus:
    """The rate of an input over the last ``window_s`` against [``min_hz``, ``max_hz``] (0: unbounded).

    As diagnostic_updater's FrequencyStatus: OK "Desired frequency met", WARN "Frequency too low." /
    "Frequency too high." beyond the bounds widened by ``tolerance``; and, for a node whose input
    stops, STALE once nothing arrived in the window (before the first message: WARN).
    """

    min_hz: float = 0.0
    max_hz: float = 0.0
    tolerance: float = 0.1
    window_s: float = 5.0
    total: int = 0
    _times: deque[float] = field(default_factory=deque)
    _first_s: float | None = None

    def tick(self, now_s: float | None = None) -> None:
        now = time.monotonic() if now_s is None else now_s
        self._times.append(now)
        self.total += 1
        if self._first_s is None:
            self._first_s = now
        self._prune(now)

    def _prune(self, now: float) -> None:
        while self._times and self._times[0] < now - self.window_s:
            self._times.popleft()

    def report(self, now_s: float | None = None) -> tuple[int, str, dict[str, object]]:
        """(level, message, values) now."""
        now = time.monotonic() if now_s is None else now_s
        self._prune(now)
        span = min(self.window_s, now - self._first_s) if self._first_s is not None else 0.0
        rate = len(self._times) / span if span > 0 else 0.0
        values: dict[str, object] = {
            'Events in window': len(self._times), 'Events since startup': self.total,
            'Duration of window (s)': f'{span:.2f}', 'Actual frequency (Hz)': f'{rate:.2f}',
            'Minimum acceptable frequency (Hz)': f'{self.min_hz * (1 - self.tolerance):.2f}' if self.min_hz else 'none',
            'Maximum acceptable frequency (Hz)': f'{self.max_hz * (1 + self.tolerance):.2f}' if self.max_hz else 'none',
        }
        if self.total == 0:
            return WARN, 'No events recorded.', values
        if not self._times:
            return STALE, f'no message in the last {self.window_s:g} s: the input stopped', values
        if self.min_hz and rate < self.min_hz * (1 - self.tolerance):
            return WARN, 'Frequency too low.', values
        if self.max_hz and rate > self.max_hz * (1 + self.tolerance):
            return WARN, 'Frequency too high.', values
        return OK, 'Desired frequency met', values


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
    return diagnostic_statuses(backend, stamp_ns, [diagnostic_status(backend, name, level, message, values, hardware_id)])

