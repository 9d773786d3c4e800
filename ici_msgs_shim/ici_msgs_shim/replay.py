"""``ici-replay``: publish a bag's messages on the live graph with the recorded timing.

Messages are republished as the recorded CDR bytes (no decode, so payloads
are identical), each topic offered with the QoS it was recorded with. A
missing, corrupt or half-written bag is a one-line error and exit status 2
(1 if it breaks part-way through a replay), never a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ici_geometry.errors import InvalidInput
from ici_msgs_shim.backends import rclpy_message_class
from ici_msgs_shim.bagio import BagError, BagInfo, bag_info, iter_raw
from ici_msgs_shim.qos import QosSpec, from_rosbags, to_rclpy
from ici_msgs_shim.runner import parse_command_line, report_failure, ros_graph


@dataclass
class ReplayReport:
    published: Counter[str] = field(default_factory=Counter)
    skipped_topics: dict[str, str] = field(default_factory=dict)
    loops: int = 0
    bag_seconds: float = 0.0
    wall_seconds: float = 0.0
    error: str | None = None
    interrupted: bool = False

    @property
    def total(self) -> int:
        return sum(self.published.values())


class BagReplayer:
    """Publishers for a bag's topics on ``node``, and a clock-paced playback loop."""

    def __init__(
        self,
        node: Any,
        bag: str | Path,
        *,
        rate: float = 1.0,
        topics: Sequence[str] | None = None,
        clock: bool = False,
        min_depth: int = 0,
    ) -> None:
        """``min_depth``: each publisher's history is at least this deep (else as recorded): a reliable
        publisher with a keep-last history drops its oldest message, acknowledged or not, when a replay
        runs ahead of a slow subscriber by more than the depth."""
        if not (rate > 0 and math.isfinite(rate)):
            raise InvalidInput(f'rate must be a positive number, got {rate}')
        if min_depth < 0:
            raise InvalidInput(f'depth must be at least 0, got {min_depth}')
        self.bag = Path(bag)
        self.info: BagInfo = bag_info(self.bag)
        self.rate = rate
        self.node = node
        self.report = ReplayReport()
        by_topic = {t.name: t for t in self.info.topics}
        if topics:
            missing = sorted(set(topics) - set(by_topic))
            if missing:
                raise BagError(f'{self.bag}: no topic {", ".join(missing)} (has {", ".join(sorted(by_topic))})')
        self.publishers: dict[str, Any] = {}
        self.qos: dict[str, QosSpec] = {}
        for topic in topics or sorted(by_topic):
            summary = by_topic[topic]
            try:
                msg_class = rclpy_message_class(summary.msgtype)
            except InvalidInput as exc:  # a message type this installation does not have
                self.report.skipped_topics[topic] = str(exc)
                continue
            recorded = from_rosbags(summary.offered_qos)
            self.qos[topic] = dataclasses.replace(recorded, depth=max(recorded.depth, min_depth))
            self.publishers[topic] = node.create_publisher(msg_class, topic, to_rclpy(self.qos[topic]))
        self.clock_publisher = None
        if clock:
            self.clock_publisher = node.create_publisher(rclpy_message_class('rosgraph_msgs/msg/Clock'), '/clock', 10)

    def wait_for_subscribers(self, timeout_s: float, count: int | Mapping[str, int] = 1) -> bool:
        """Wait until every topic has ``count`` matched subscribers (per topic, from a mapping; topics
        it leaves out need 1); False on timeout.

        Discovery of an existing subscriber takes from milliseconds to about
        two seconds with Fast DDS, and nodes subscribe when they are ready (the
        localizer after loading its kernels), so a replay that must reach several
        known subscribers says how many: the first match is not the last.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.unmatched_topics(count) == []:
                return True
            time.sleep(0.02)
        return False

    def unmatched_topics(self, count: int | Mapping[str, int] = 1) -> list[str]:
        wanted = count if isinstance(count, Mapping) else dict.fromkeys(self.publishers, count)
        return [t for t, p in self.publishers.items() if p.get_subscription_count() < wanted.get(t, 1)]

    def play(self, *, loop: bool = False, progress: Callable[[int, float], None] | None = None) -> ReplayReport:
        """Publish every message at ``t0 + (stamp - first) / rate``; BagError text lands in report.error."""
        report = self.report
        wall_start = time.monotonic()
        try:
            while True:
                self._play_once(progress)
                report.loops += 1
                if not loop:
                    break
        except BagError as exc:
            report.error = str(exc)
        except KeyboardInterrupt:
            report.interrupted = True
        finally:
            report.wall_seconds = time.monotonic() - wall_start
            self._flush()
        return report

    def _play_once(self, progress: Callable[[int, float], None] | None) -> None:
        first_stamp: int | None = None
        start = time.monotonic()
        for connection, stamp, rawdata in iter_raw(self.bag, list(self.publishers)):
            if first_stamp is None:
                first_stamp = stamp
            bag_elapsed = (stamp - first_stamp) / 1e9
            delay = start + bag_elapsed / self.rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if self.clock_publisher is not None:
                self._publish_clock(stamp)
            self.publishers[connection.topic].publish(rawdata)
            self.report.published[connection.topic] += 1
            self.report.bag_seconds = max(self.report.bag_seconds, bag_elapsed)
            if progress is not None:
                progress(self.report.total, bag_elapsed)

    def _publish_clock(self, stamp_ns: int) -> None:
        clock = self.clock_publisher.msg_type()
        clock.clock.sec, clock.clock.nanosec = divmod(stamp_ns, 10**9)
        self.clock_publisher.publish(clock)

    def _flush(self) -> None:
        """Give reliable subscribers time to acknowledge the tail of the replay."""
        from rclpy.duration import Duration

        for topic, publisher in self.publishers.items():
            if self.qos[topic].reliable:
                publisher.wait_for_all_acked(Duration(seconds=2))


class ProgressLine:
    """One updating line on a terminal; a line every 10 s otherwise. Silent for short bags."""

    def __init__(self, total_messages: int, duration_s: float, rate: float) -> None:
        self.total = total_messages
        self.duration = duration_s
        self.enabled = duration_s / rate > 5.0
        self.tty = sys.stderr.isatty()
        self.last = 0.0

    def __call__(self, count: int, bag_elapsed: float) -> None:
        now = time.monotonic()
        if not self.enabled or now - self.last < (0.5 if self.tty else 10.0):
            return
        self.last = now
        text = f'[ici-replay] {bag_elapsed:7.1f}/{self.duration:.1f} s  {count}/{self.total} messages'
        print('\r' + text if self.tty else text, end='' if self.tty else '\n', file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled and self.tty:
            print(file=sys.stderr)


def format_summary(replayer: BagReplayer) -> str:
    report, info = replayer.report, replayer.info
    lines = [
        f'replayed {replayer.bag} ({info.storage}, {info.duration_s:.2f} s of bag time) '
        f'at rate {replayer.rate:g}: {report.total} messages in {report.wall_seconds:.2f} s, '
        f'{report.loops} pass(es)',
    ]
    width = max([len(t) for t in replayer.publishers] + [5])
    for topic in replayer.publishers:
        summary = next(t for t in info.topics if t.name == topic)
        qos = replayer.qos[topic]
        qos_text = ('reliable' if qos.reliable else 'best-effort') + (', transient-local' if qos.transient_local else '')
        lines.append(f'  {topic:<{width}}  {report.published[topic]:6d} msgs  {summary.msgtype}  [{qos_text}]')
    lines += [f'  skipped {topic}: {why}' for topic, why in report.skipped_topics.items()]
    if report.interrupted:
        lines.append('  interrupted')
    return '\n'.join(lines)


def subscriber_counts(specs: Sequence[str], topics: Sequence[str]) -> dict[str, int]:
    """``--min-subscribers`` as a count per topic: ``N`` for every topic, ``TOPIC=N`` for one (the bag's name).

    InvalidInput for a malformed entry, a negative count or a topic the replay does not publish.
    """
    default, named = 1, {}
    for spec in specs:
        topic, _, number = spec.rpartition('=')
        try:
            value = int(number)
        except ValueError:
            value = -1
        if value < 0:
            raise InvalidInput(f'--min-subscribers: {spec!r} is neither N nor TOPIC=N with N >= 0')
        if topic and topic not in topics:
            raise InvalidInput(f'--min-subscribers: the replay publishes no {topic} (it has {", ".join(topics)})')
        if topic:
            named[topic] = value
        else:
            default = value
    return {topic: named.get(topic, default) for topic in topics}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='ici-replay', description=__doc__.splitlines()[0])
    parser.add_argument('bag', type=Path, help='rosbag2 directory (MCAP or sqlite3)')
    parser.add_argument('--rate', type=float, default=1.0, help='playback speed factor (default 1)')
    parser.add_argument('--loop', action='store_true', help='replay until interrupted')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC', help='only these topics')
    parser.add_argument('--clock', action='store_true', help='publish bag time on /clock')
    parser.add_argument(
        '--wait-for-subscribers', type=float, default=5.0, metavar='SECONDS',
        help='before playing, wait up to SECONDS (default 5) for every topic to have --min-subscribers subscribers, '
        'so that the first messages reach them; 0: play at once',
    )
    parser.add_argument('--min-subscribers', nargs='+', default=[], metavar='N|TOPIC=N',
                        help='subscribers to wait for: N on every topic, TOPIC=N on one (the bag\'s topic name; default 1)')
    parser.add_argument('--delay', type=float, default=0.0, metavar='SECONDS', help='sleep before playing')
    parser.add_argument('--depth', type=int, default=0, metavar='N',
                        help='history depth of every publisher, if deeper than recorded: a replay faster than its reliable '
                        'subscribers then loses nothing (default: as recorded)')
    args, ros_argv = parse_command_line(parser, argv)

    try:
        info = bag_info(args.bag)
    except BagError as exc:
        return report_failure('ici-replay', str(exc))
    import rclpy

    with ros_graph(ros_argv):
        node = rclpy.create_node('ici_replay')
        try:
            replayer = BagReplayer(node, args.bag, rate=args.rate, topics=args.topics, clock=args.clock, min_depth=args.depth)
        except (BagError, InvalidInput) as exc:
            return report_failure('ici-replay', str(exc))
        try:
            counts = subscriber_counts(args.min_subscribers, list(replayer.publishers))
        except InvalidInput as exc:
            return report_failure('ici-replay', str(exc))
        wait = args.wait_for_subscribers
        if wait > 0 and not replayer.wait_for_subscribers(wait, counts):
            waiting = ', '.join(f'{t} ({counts[t]})' for t in replayer.unmatched_topics(counts))
            print(f'ici-replay: fewer subscribers than asked on {waiting}; playing anyway', file=sys.stderr)
        time.sleep(max(args.delay, 0.0))
        progress = ProgressLine(info.message_count, info.duration_s, args.rate)
        report = replayer.play(loop=args.loop, progress=progress)
        progress.close()
        print(format_summary(replayer))
        if report.error:
            print(f'ici-replay: error: {report.error}', file=sys.stderr)
            return 1
        return 130 if report.interrupted else 0


if __name__ == '__main__':
    sys.exit(main())
