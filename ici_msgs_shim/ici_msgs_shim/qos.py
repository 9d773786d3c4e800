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


class SubscriptionHealth:
    """What DDS says about a subscription: samples lost on the way, publishers whose QoS cannot match.

    A best-effort sample larger than about 0.5 MB travels in fragments, and one
    lost fragment loses the sample (VGA rgb8 between processes: 1 of 10 arrive);
    Fast DDS reports the gap as a lost message. A reliable subscription does not
    match a best-effort publisher at all; that is reported as incompatible QoS.
    Both would otherwise be silent: the nodes put these counts in diagnostics.
    """

    def __init__(self) -> None:
        self.lost = 0
        self.incompatible = 0
        self.incompatible_policy = ''
        self.skipped = 0  # published but never taken: gaps in the publisher's sequence numbers
        self.first_sequence: int | None = None  # of the first message taken (earlier ones: before we joined, or lost)
        self._last_sequence: int | None = None

    def saw(self, info: Any) -> None:
        """Account for one taken message (rclpy's MessageInfo): a sequence gap is messages dropped on
        the way or by the subscription queue under load (newest win). One publisher is assumed; a
        sequence number going back (a restart, another publisher) starts the count afresh."""
        sequence = info.get('publication_sequence_number') if info else None
        if not sequence:
            return
        if self._last_sequence is not None and sequence > self._last_sequence + 1:
            self.skipped += sequence - self._last_sequence - 1
        if self.first_sequence is None:
            self.first_sequence = sequence
        self._last_sequence = sequence

    def event_callbacks(self) -> Any:
        from rclpy.event_handler import SubscriptionEventCallbacks

        return SubscriptionEventCallbacks(message_lost=self._on_lost, incompatible_qos=self._on_incompatible)

    def _on_lost(self, info: Any) -> None:
        self.lost = int(info.total_count)

    def _on_incompatible(self, info: Any) -> None:
        from rclpy.qos import qos_policy_name_from_kind

        self.incompatible = int(info.total_count)
        self.incompatible_policy = qos_policy_name_from_kind(info.last_policy_kind)

    def problem(self, topic: str) -> str | None:
        """A diagnostics message for an incompatible publisher, or None."""
        if self.incompatible:
            return (f'{self.incompatible} publisher(s) on {topic} offer QoS this subscription cannot match '
                    f'({self.incompatible_policy}): no message of theirs arrives')
        return None


def overridable() -> Any:
    """QoSOverridingOptions for a node's topics: the standard ``qos_overrides./<topic>.<publisher|subscription>.
    <history|depth|reliability>`` parameters (read-only, set at start-up with ``-p`` or a params file) replace
    the profile the node chose, as in every rclcpp and rclpy node that opts in."""
    from rclpy.qos_overriding_options import QoSOverridingOptions

    return QoSOverridingOptions.with_default_policies()
