"""A background thread for slow jobs with a bounded queue: when it is full the oldest waiting job is dropped.

The node's subscriptions must return at once (so reset, diagnostics and the
next message are never held up by a 10 s feature extraction or a
calibration); each slow job goes to one of these. Up to ``capacity`` jobs
wait; a newer one pushes out the oldest, and ``dropped`` counts those that
never ran (newest input wins under overload, as with sensor-data QoS).
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
import time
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
        still running after that ends with the process instead of holding up its shutdown, see
        :func:`_end_abandoned_jobs_at_exit`)."""
        with self._condition:
            self._stopped = True
            self._queue.clear()
            self._condition.notify_all()
        self._thread.join(timeout=timeout_s)
        if self._thread.is_alive():
            _ABANDONED.append(self._thread)
            if len(_ABANDONED) == 1:
                atexit.register(_end_abandoned_jobs_at_exit)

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


_ABANDONED: list[threading.Thread] = []  # worker threads still in a job after their stop
ABANDON_WAIT_S = 20.0  # how long the exit waits for them


def _end_abandoned_jobs_at_exit() -> None:
    """At interpreter exit (atexit runs before CPython ends daemon threads): wait a while for a job that
    outlived its stop, and if it is still running leave with os._exit.

    Otherwise finalization ends the daemon thread by a forced unwind of its stack, and a C++ ``catch (...)``
    on it (OpenCV's Python wrappers have one) turns that into an abort: 'FATAL: exception not rethrown' and
    exit code 250 after a clean shutdown, seen once in tests/integration/test_lifecycle.py. The node has shut
    down by then, so the exit code is 0: the abandoned job would have published nothing.
    """
    end = time.monotonic() + ABANDON_WAIT_S
    for thread in _ABANDONED:
        thread.join(timeout=max(end - time.monotonic(), 0.0))
    if any(thread.is_alive() for thread in _ABANDONED):
        print(f'{", ".join(t.name for t in _ABANDONED if t.is_alive())}: a job still running at exit is abandoned',
              file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
