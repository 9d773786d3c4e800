"""TF on the wire: tf2_msgs/TFMessage on /tf and /tf_static, as tf2_ros broadcasts and listens.

A transform is an :class:`ici_geometry.transforms.Rigid` ``T`` with ``x_parent = T.R @ x_child +
T.t``, on the wire a ``geometry_msgs/TransformStamped`` with ``header.frame_id`` the parent and
``child_frame_id`` the child (REP 103).

The rclpy ``tf2_msgs`` package is not among the PyPI wheels; ``make setup`` builds it from its
message definition where cmake and a C compiler exist (``scripts/build_interfaces.py``).
:func:`tf_message_class` says whether it is there; without it, the nodes publish no TF and say
so once. rosbags' Jazzy typestore always knows the type, so bags can carry /tf either way.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from ici_geometry import rotation_from_quaternion_xyzw
from ici_geometry.errors import InvalidInput
from ici_geometry.transforms import Rigid
from ici_msgs_shim.backends import MessageBackend
from ici_msgs_shim.qos import QosSpec
from ici_msgs_shim.stamps import header, stamp_ns_of

TF_TOPIC, TF_STATIC_TOPIC = '/tf', '/tf_static'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'
# tf2_ros's DynamicBroadcasterQoS / DynamicListenerQoS (depth 100), StaticBroadcasterQoS (depth 1),
# StaticListenerQoS (depth 100): reliable, /tf_static transient-local so late joiners get it
TF_QOS = QosSpec(reliable=True, transient_local=False, depth=100)
TF_STATIC_BROADCAST_QOS = QosSpec(reliable=True, transient_local=True, depth=1)
TF_STATIC_LISTEN_QOS = QosSpec(reliable=True, transient_local=True, depth=100)


def tf_message_class() -> type | None:
    """rclpy's ``tf2_msgs.msg.TFMessage``, or None where the package is not built."""
    try:
        return importlib.import_module('tf2_msgs.msg').TFMessage
    except (ImportError, AttributeError):
        return None


NO_TF2_MSGS = ('tf2_msgs is not installed (it is built by `make setup` where cmake and a C compiler exist): '
               'no transforms are published on /tf or read from /tf and /tf_static')


def transform_stamped(backend: MessageBackend, stamp_ns: int, parent: str, child: str, transform: Rigid) -> Any:
    """TransformStamped of ``child`` in ``parent``."""
    x, y, z, qx, qy, qz, qw = (float(v) for v in transform.xyz_quaternion())
    return backend.new(
        'geometry_msgs/msg/TransformStamped',
        header=header(backend, stamp_ns, parent),
        child_frame_id=child,
        transform=backend.new(
            'geometry_msgs/msg/Transform',
            translation=backend.new('geometry_msgs/msg/Vector3', x=x, y=y, z=z),
            rotation=backend.new('geometry_msgs/msg/Quaternion', x=qx, y=qy, z=qz, w=qw),
        ),
    )


def tf_message(backend: MessageBackend, transforms: list[Any]) -> Any:
    """TFMessage of TransformStamped messages (rclpy needs the built tf2_msgs)."""
    return backend.new(TF_MESSAGE, transforms=list(transforms))


def rigid_from_transform(transform: Any) -> Rigid:
    """A geometry_msgs/Transform as a Rigid; InvalidInput if it is not finite or its quaternion is zero."""
    r, q = transform.translation, transform.rotation
    t = np.array([r.x, r.y, r.z], dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise InvalidInput('translation is not finite')
    return Rigid(rotation_from_quaternion_xyzw([q.x, q.y, q.z, q.w]), t)


@dataclass(frozen=True)
class StampedTransform:
    parent: str
    child: str
    stamp_ns: int
    transform: Rigid


def transforms_from_tf_message(msg: Any) -> tuple[list[StampedTransform], list[str]]:
    """(the usable transforms of a TFMessage, a reason for each one refused: empty or equal frames, NaN)."""
    usable, refused = [], []
    for item in msg.transforms:
        parent, child = str(item.header.frame_id).lstrip('/'), str(item.child_frame_id).lstrip('/')  # tf2 strips '/'
        try:
            if not parent or not child or parent == child:
                raise InvalidInput(f'frames {parent!r} -> {child!r} must be two different, non-empty names')
            transform = rigid_from_transform(item.transform)
        except InvalidInput as exc:
            refused.append(f'{parent!r} -> {child!r}: {exc}')
            continue
        usable.append(StampedTransform(parent, child, stamp_ns_of(item.header), transform))
    return usable, refused
