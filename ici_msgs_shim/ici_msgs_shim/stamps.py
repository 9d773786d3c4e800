"""Headers and stamps: nanoseconds since the epoch <-> builtin_interfaces/Time."""

from __future__ import annotations

from typing import Any

from ici_geometry.errors import InvalidInput
from ici_msgs_shim.backends import MessageBackend

_MAX_STAMP_NS = (2**31) * 10**9  # builtin_interfaces/Time.sec is int32


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    stamp_ns = int(stamp_ns)
    if not 0 <= stamp_ns < _MAX_STAMP_NS:
        raise InvalidInput(f'stamp {stamp_ns} ns is outside builtin_interfaces/Time')
    return stamp_ns // 10**9, stamp_ns % 10**9


def header(backend: MessageBackend, stamp_ns: int, frame_id: str) -> Any:
    sec, nanosec = split_stamp(stamp_ns)
    stamp = backend.new('builtin_interfaces/msg/Time', sec=sec, nanosec=nanosec)
    return backend.new('std_msgs/msg/Header', stamp=stamp, frame_id=frame_id)


def stamp_ns_of(msg_header: Any) -> int:
    return int(msg_header.stamp.sec) * 10**9 + int(msg_header.stamp.nanosec)
