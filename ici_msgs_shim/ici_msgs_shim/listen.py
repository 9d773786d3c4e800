"""``ici-listen``: subscribe to topics on the live graph and print what arrived.

A headless ``ros2 topic echo`` for this stack: it waits for each topic's
publishers, subscribes with a QoS compatible with what they offer, and when
the topics go quiet prints message counts, rates and a content summary decoded
through the shim (landmarks per frame, map size, trajectory length, focal range).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ici_geometry.errors import IciError, InvalidInput
from ici_msgs_shim.backends import rclpy_message_class
from ici_msgs_shim.landmark_map import landmark_map_from_cloud
from ici_msgs_shim.observations import observations_from_cloud
from ici_msgs_shim.poses import intrinsics_from_camera_info, pose_from_pose_stamped
from ici_msgs_shim.qos import QosSpec, to_rclpy
from ici_msgs_shim.runner import parse_command_line, ros_graph
from ici_msgs_shim.topics import CAMERA_INFO, POINT_CLOUD2, POSE_STAMPED


@dataclass
class TopicStats:
    msgtype: str
    arrivals: list[float] = field(default_factory=list)
    sizes: list[int] = field(default_factory=list)  # points per cloud
    positions: list[np.ndarray] = field(default_factory=list)
    focals: list[tuple[float, float]] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)
    kind: str = ''

    def add(self, msg: Any) -> None:
        self.arrivals.append(time.monotonic())
        try:
            if self.msgtype == POINT_CLOUD2:
                names = {f.name for f in msg.fields}
                if {'u', 'v'} <= names:
                    self.kind = 'observations'
                    self.sizes.append(len(observations_from_cloud(msg)))
                else:
                    self.kind = 'map'
                    self.sizes.append(len(landmark_map_from_cloud(msg)))
            elif self.msgtype == POSE_STAMPED:
                _, _, R, t = pose_from_pose_stamped(msg)
                self.positions.append(-R.T @ t)
            elif self.msgtype == CAMERA_INFO:
                _, _, intrinsics, _ = intrinsics_from_camera_info(msg)
                self.focals.append((intrinsics.fx, intrinsics.fy))
        except IciError as exc:  # LayoutError included
            reason = str(exc)
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def describe(self) -> str:
        parts = []
        if self.sizes and self.kind == 'observations':
            s = np.array(self.sizes)
            parts.append(f'landmarks/frame {s.mean():.1f} (min {s.min()}, max {s.max()})')
        elif self.sizes:
            parts.append(f'{self.sizes[-1]} landmarks')
        if len(self.positions) > 1:
            steps = np.linalg.norm(np.diff(np.array(self.positions), axis=0), axis=1)
            parts.append(f'camera path {steps.sum():.2f} (map units)')
        if self.focals:
            f = np.array(self.focals)
            parts.append(f'fx {f[:, 0].min():.0f}-{f[:, 0].max():.0f} px, fy {f[:, 1].min():.0f}-{f[:, 1].max():.0f} px')
        parts += [f'rejected {n}: {why}' for why, n in self.rejected.items()]
        return '; '.join(parts)


def publisher_compatible_qos(node: Any, topic: str) -> QosSpec | None:
    """Reliable / transient-local only if every publisher offers it (so all of them match)."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    infos = node.get_publishers_info_by_topic(topic)
    if not infos:
        return None
    return QosSpec(
        reliable=all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos),
        transient_local=all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos),
        depth=100,
    )


def listen(node: Any, topics: list[str], *, idle_timeout: float, timeout: float) -> dict[str, TopicStats]:
    """Subscribe as publishers appear; return when every topic went quiet, or at ``timeout``."""
    import rclpy

    stats: dict[str, TopicStats] = {}
    subscriptions = []
    # the graph is queried by the name each topic resolves to (namespace, --ros-args -r remapping);
    # subscribing by the given name resolves it the same way
    resolved = {topic: node.resolve_topic_name(topic) for topic in topics}
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for topic in topics:
            if topic in stats:
                continue
            types = dict(node.get_topic_names_and_types()).get(resolved[topic])
            qos = publisher_compatible_qos(node, resolved[topic])
            if not types or qos is None:
                continue
            try:
                msg_class = rclpy_message_class(types[0])
            except InvalidInput:  # a type this installation does not have
                continue
            stats[topic] = TopicStats(types[0])
            subscriptions.append(node.create_subscription(msg_class, topic, stats[topic].add, to_rclpy(qos)))
        rclpy.spin_once(node, timeout_sec=0.05)
        arrivals = [s.arrivals[-1] for s in stats.values() if s.arrivals]
        if len(stats) == len(topics) and arrivals and time.monotonic() - max(arrivals) > idle_timeout:
            break
    return stats


def format_stats(stats: dict[str, TopicStats], topics: list[str]) -> str:
    width = max(len(t) for t in topics)
    lines = []
    for topic in topics:
        s = stats.get(topic)
        if s is None:
            lines.append(f'  {topic:<{width}}       - (no publisher seen)')
            continue
        n = len(s.arrivals)
        span = s.arrivals[-1] - s.arrivals[0] if n > 1 else 0.0
        rate = f'{(n - 1) / span:6.1f} Hz' if span > 0 else '       -'
        lines.append(f'  {topic:<{width}}  {n:5d} msgs {rate}  {s.describe()}')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='ici-listen', description=__doc__.splitlines()[0])
    parser.add_argument('topics', nargs='+')
    parser.add_argument('--idle-timeout', type=float, default=2.0, help='stop after this long without messages')
    parser.add_argument('--timeout', type=float, default=120.0, help='stop after this long in any case')
    args, ros_argv = parse_command_line(parser, argv)
    import rclpy

    try:
        with ros_graph(ros_argv):
            node = rclpy.create_node('ici_listen')
            stats = listen(node, args.topics, idle_timeout=args.idle_timeout, timeout=args.timeout)
            total = sum(len(s.arrivals) for s in stats.values())
            print(f'ici-listen: received {total} messages on {len(stats)}/{len(args.topics)} topics')
            print(format_stats(stats, args.topics))
            return 0 if total else 1
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
