"""Running nodes, replays and probes together on the private test domain."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ici_msgs_shim.replay import BagReplayer


@contextmanager
def spinning(context, *nodes) -> Iterator[None]:
    """Spin ``nodes`` in a background executor until the block ends."""
    from rclpy.executors import MultiThreadedExecutor

    from rclpy._rclpy_pybind11 import InvalidHandle

    executor = MultiThreadedExecutor(num_threads=2, context=context)
    for node in nodes:
        executor.add_node(node)
    stopping = threading.Event()

    def spin() -> None:
        try:
            executor.spin()
        except InvalidHandle:  # rclpy: shutdown destroys the guard condition a last spin_once may still trigger
            if not stopping.is_set():
                raise

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stopping.set()
        executor.shutdown()
        thread.join(timeout=5)


class Collector:
    """Subscriptions that keep every decoded message, per topic."""

    def __init__(self, node, topics: dict[str, type], qos: Any = 100) -> None:
        self.messages: dict[str, list[Any]] = defaultdict(list)
        for topic, msg_type in topics.items():
            node.create_subscription(msg_type, topic, lambda m, t=topic: self.messages[t].append(m), qos)

    def wait_for(self, topic: str, count: int, timeout_s: float = 20.0) -> list[Any]:
        deadline = time.monotonic() + timeout_s
        while len(self.messages[topic]) < count and time.monotonic() < deadline:
            time.sleep(0.02)
        return self.messages[topic]


def replay_through(replayer_node, bag: Path, *, rate: float, subscribers: int = 1, topics=None) -> Any:
    replayer = BagReplayer(replayer_node, bag, rate=rate, topics=topics)
    if not replayer.wait_for_subscribers(20.0, subscribers):
        raise AssertionError(f'replay of {bag} found no subscriber on {replayer.unmatched_topics(subscribers)}')
    return replayer.play()
