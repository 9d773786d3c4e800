"""The README's main job: replay every bundled bag onto a live ROS 2 graph and summarise it.

For each bag, ``ici-listen`` (one process) subscribes to the bag's topics and
``ici-replay`` (another process) publishes them with the recorded timing, sped
up; the listener's summary is what arrived over DDS. Later stages add the
localizer and self-calibration nodes to this graph.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from ici_msgs_shim.bagio import BagError, bag_info

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def bundled_bags() -> list[Path]:
    return sorted(p.parent for p in (REPO / 'bags').glob('*/metadata.yaml'))


def run_bag(bag: Path) -> bool:
    info = bag_info(bag)
    topics = [t.name for t in info.topics]
    rate = max(1.0, info.duration_s / 2.0)  # about two seconds per bag
    print(f'\n=== {bag.relative_to(REPO)}: {info.custom_data.get("ici.source", "?")}')
    listener = subprocess.Popen(
        [str(BIN / 'ici-listen'), *topics, '--idle-timeout', '1.5', '--timeout', '60'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    replay = subprocess.run(
        [str(BIN / 'ici-replay'), str(bag), '--rate', f'{rate:g}', '--wait-for-subscribers', '30'],
        capture_output=True, text=True,
    )
    heard, _ = listener.communicate(timeout=90)
    print(replay.stdout.rstrip())
    if replay.returncode:
        print(replay.stderr.rstrip())
    print(heard.rstrip())
    return replay.returncode == 0 and listener.returncode == 0


def main() -> int:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')  # keep the demo off the LAN
    print(
        f'ici demo: ROS 2 Jazzy rclpy on Fast DDS, ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")}, '
        f'discovery {os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]}',
    )
    start = time.monotonic()
    try:
        results = {bag.name: run_bag(bag) for bag in bundled_bags()}
    except BagError as exc:
        print(f'demo: error: {exc}', file=sys.stderr)
        return 1
    failed = [name for name, ok in results.items() if not ok]
    print(f'\n{len(results) - len(failed)}/{len(results)} bags replayed and received in {time.monotonic() - start:.1f} s')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
