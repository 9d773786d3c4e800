"""The README's main job: localize the camera in every bundled bag, live, against ground truth.

For each bag three processes share a ROS 2 graph: the ``ici_localizer`` node
(map from the bag's YAML), ``ici-pose-report`` (compares the node's poses and
intrinsics with the bag's ground truth by stamp) and ``ici-replay`` (publishes
the bag with its recorded timing, sped up). Nothing but DDS connects them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from ici_msgs_shim.bagio import BagError, bag_info
from ici_msgs_shim.recording import map_yaml_path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

# model_house has a handful of tracks 5-12 px off (see bags/README.md): localize it with RANSAC
LOCALIZER_PARAMETERS = {'model_house': ['-p', 'ransac_threshold_px:=3.0']}


def bundled_bags() -> list[Path]:
    return sorted(p.parent for p in (REPO / 'bags').glob('*/metadata.yaml'))


def run_bag(bag: Path) -> bool:
    info = bag_info(bag)
    rate = max(1.0, info.duration_s / 3.0)  # about three seconds per bag
    map_file = map_yaml_path(bag)
    width, height = info.custom_data.get('ici.image_size', '0x0').split('x')
    localizer = subprocess.Popen(
        [str(BIN / 'ici_localizer'), '--ros-args', '-p', f'map_file:={map_file}', '-p', f'image_width:={width}',
         '-p', f'image_height:={height}', '-p', 'landmarks_reliable:=true', '-p', 'landmarks_queue_depth:=1000',
         '--log-level', 'warn', *LOCALIZER_PARAMETERS.get(bag.name, [])],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    report = subprocess.Popen(
        [str(BIN / 'ici-pose-report'), '--map-file', str(map_file), '--idle-timeout', '2', '--timeout', '90'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        replay = subprocess.run(
            [str(BIN / 'ici-replay'), str(bag), '--rate', f'{rate:g}', '--wait-for-subscribers', '30'],
            capture_output=True, text=True, timeout=120,
        )
        result, _ = report.communicate(timeout=120)
    finally:
        localizer.terminate()
        localizer_output, _ = localizer.communicate(timeout=30)
    first_line = replay.stdout.splitlines()[0] if replay.stdout else replay.stderr.strip()
    print(f'\n=== {bag.name}: {info.custom_data.get("ici.source", "?")}\n  {first_line}\n  {result.strip()}')
    if replay.returncode or report.returncode:
        print(f'  replay: {replay.stderr.strip()}\n  localizer: {localizer_output.strip()[-500:]}')
    return replay.returncode == 0 and report.returncode == 0


def main() -> int:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')  # keep the demo off the LAN
    print(
        f'ici demo: ROS 2 Jazzy rclpy on Fast DDS, ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")}, '
        f'discovery {os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]}\n'
        'ici_localizer estimates the pose and the intrinsics of every frame with nothing known about the camera',
    )
    start = time.monotonic()
    try:
        results = {bag.name: run_bag(bag) for bag in bundled_bags()}
    except (BagError, subprocess.TimeoutExpired) as exc:
        print(f'demo: error: {exc}', file=sys.stderr)
        return 1
    failed = [name for name, ok in results.items() if not ok]
    print(f'\n{len(results) - len(failed)}/{len(results)} bags localized in {time.monotonic() - start:.1f} s')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
