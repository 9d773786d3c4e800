"""Two ways to build the same ROS 2 message: live rclpy objects, or rosbags typestore objects.

The conversions (:mod:`ici_msgs_shim.observations`, ``landmark_map``, ``poses``,
``images``, ``diagnostics``) are written once against the
small :class:`MessageBackend` protocol: both libraries expose the same field
names, so a message is built from keyword arguments, and only byte and float
arrays need a library-specific container. rclpy is imported lazily, so the
rosbags half of the shim (bag tools, generators) works without a ROS install.
"""

from __future__ import annotations

import importlib
from functools import cache
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from ici_geometry.errors import InvalidInput


class MessageBackend(Protocol):
    def new(self, typename: str, **fields: Any) -> Any:
        """Construct ``pkg/msg/Name`` from all its fields as keywords."""

    def uint8_array(self, data: bytes) -> Any:
        """A ``uint8[]`` field value."""

    def float64_array(self, values: ArrayLike) -> Any:
        """A ``float64[]`` or ``float64[N]`` field value."""

    def byte(self, value: int) -> Any:
        """A ROS ``byte`` field value."""


class RclpyBackend:
    """Messages as the rclpy-generated Python classes (``sensor_msgs.msg.PointCloud2``, ...)."""

    def new(self, typename: str, **fields: Any) -> Any:
        return rclpy_message_class(typename)(**fields)

    def uint8_array(self, data: bytes) -> Any:
        return data  # rclpy stores uint8[] as array.array('B'), built from bytes in C

    def float64_array(self, values: ArrayLike) -> Any:
        return np.asarray(values, dtype=np.float64)

    def byte(self, value: int) -> Any:
        return bytes([value])  # rclpy types a ROS byte as a length-1 bytes


class RosbagsBackend:
    """Messages as rosbags dataclasses from a typestore (default: ``Stores.ROS2_JAZZY``)."""

    def __init__(self, typestore: Any = None) -> None:
        self.typestore = typestore if typestore is not None else jazzy_typestore()

    def new(self, typename: str, **fields: Any) -> Any:
        return self.typestore.types[typename](**fields)

    def uint8_array(self, data: bytes) -> Any:
        return np.frombuffer(data, dtype=np.uint8).copy()

    def float64_array(self, values: ArrayLike) -> Any:
        return np.asarray(values, dtype=np.float64)

    def byte(self, value: int) -> Any:
        return int(value)


@cache
def jazzy_typestore() -> Any:
    """The rosbags typestore of ROS 2 Jazzy, named explicitly so bags match the live graph."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@cache
def rclpy_message_class(typename: str) -> type:
    """``'sensor_msgs/msg/PointCloud2'`` -> the rclpy class; ``ValueError`` if not installed."""
    parts = typename.split('/')
    if len(parts) != 3 or parts[1] not in {'msg', 'srv', 'action'}:
        raise InvalidInput(f'not a ROS 2 message type name: {typename!r}')
    package, kind, name = parts
    try:
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ImportError, AttributeError) as exc:
        raise InvalidInput(f'message type {typename} is not installed: {exc}') from None
