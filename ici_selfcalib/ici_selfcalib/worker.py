"""A background thread for slow jobs with a bounded queue: when it is full the oldest waiting job is dropped.

The node's subscriptions must return at once (so reset, diagnostics and the
next message are never held up by a 10 s feature extraction or a
calibration); each slow job goes to one of these. Up to ``capacity`` jobs
wait; a newer one pushes out the oldest, and ``dropped`` counts those that
never ran (newest input wins under overload, as with sensor-data QoS).
"""

from __future__ import annotations

import sys
import threading
import traceback
from collections import deque
from collections.abc import Callable
from typing import Any


class LatestWorker:
    """``handler(payload)`` on its own thread for each submitted payload, oldest first, at most ``capacity`` waiting."""

    def __init__(self, handler: Callable[[Any], None], name: str, capacity: int = 1) -> None:
        self._handler = handler
        self._condition = threading.Condition()
        self._queue: deque[Any] = deque()
        self._capacity = max(int(capacity), 1)
        self._running = self._stopped = False
        self.dropped = 0  # requests replaced by a newer one before they ran
        self.failures = 0  # handler calls that raised (a bug: logged with the traceback)
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        with self._condition:
            return bool(self._queue) or self._running

    def submit(self, payload: Any = None) -> bool:
        """Queue ``payload``; True if the queue was full and its oldest job was dropped for it."""
        with self._condition:
            self._queue.append(payload)
            dropped = len(self._queue) > self._capacity
            if dropped:
                self._queue.popleft()
                self.dropped += 1
            self._condition.notify()
            return dropped

    def request(self) -> None:
        """A job without payload: requests while one waits coalesce into that one (not counted dropped)."""
        with self._condition:
            if not self._queue:
                self._queue.append(None)
            self._condition.notify()

    def wait_idle(self, timeout_s: float) -> bool:
        with self._condition:
            return self._condition.wait_for(lambda: not self._queue and not self._running, timeout_s)

    def stop(self, timeout_s: float = 2.0) -> None:
        """No new jobs; wait up to ``timeout_s`` for the running one (a daemon thread: a calibration
        still running after that ends with the process instead of holding up its shutdown)."""
        with self._condition:
            self._stopped = True
            self._queue.clear()
            self._condition.notify_all()
        self._thread.join(timeout=timeout_s)

    def _loop(self) -> None:
        while True:
            with self._condition:
                self._condition.wait_for(lambda: self._queue or self._stopped)
                if self._stopped:
                    return
                payload, self._running = self._queue.popleft(), True
            try:
                self._handler(payload)
            except Exception:  # noqa: BLE001 - a bug must not kill the worker silently
                self.failures += 1
                print(f'{self._thread.name}: internal error:\n{traceback.format_exc()}', file=sys.stderr)
            finally:
                with self._condition:
                    self._running = False
                    self._condition.notify_all()
