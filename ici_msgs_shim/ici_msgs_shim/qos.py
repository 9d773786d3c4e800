"""QoS profiles described once, converted for rosbags metadata and for rclpy."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class QosSpec:
    """The three QoS settings that matter for ici topics (history is always keep-last)."""

    reliable: bool
    transient_local: bool
    depth: int


RELIABLE = QosSpec(reliable=True, transient_local=False, depth=10)
LATCHED = QosSpec(reliable=True, transient_local=True, depth=1)
SENSOR_DATA = QosSpec(reliable=False, transient_local=False, depth=5)  # rclpy's qos_profile_sensor_data


def to_rosbags(spec: QosSpec) -> Any:
    """The rosbags ``Qos`` record written into a bag's offered_qos_profiles."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    infinite = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)  # rosbag2's "infinite" duration
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=spec.depth,
        reliability=QosReliability.RELIABLE if spec.reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if spec.transient_local else QosDurability.VOLATILE,
        deadline=infinite,
        lifespan=infinite,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=infinite,
        avoid_ros_namespace_conventions=False,
    )


def from_rosbags(profiles: list[Any], default: QosSpec = RELIABLE) -> QosSpec:
    """Collapse a topic's recorded offered profiles into one a replayer can offer.

    Offer reliable only if every recorded publisher was reliable, and
    transient-local only if every one was, as ``ros2 bag play`` does.
    """
    from rosbags.interfaces import QosDurability, QosReliability

    if not profiles:
        return default
    reliable = all(p.reliability == QosReliability.RELIABLE for p in profiles)
    latched = all(p.durability == QosDurability.TRANSIENT_LOCAL for p in profiles)
    depth = max([p.depth for p in profiles if p.depth > 0] or [default.depth])
    return QosSpec(reliable=reliable, transient_local=latched, depth=depth)


def to_rclpy(spec: QosSpec) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local else DurabilityPolicy.VOLATILE,
    )
