"""Running an ici node as a program: start-up errors as one line, clean shutdown on Ctrl-C."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any


def run_node(factory: Callable[[], Any], program: str, argv: list[str] | None = None) -> int:
    """rclpy.init, build the node (ValueError: bad parameters -> exit 2), spin until interrupted."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=argv if argv is not None else sys.argv)
    try:
        node = factory()
    except ValueError as exc:
        print(f'{program}: error: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
