"""The README's main job: localize and self-calibrate the camera of every bundled bag, live.

For each bag three processes share a ROS 2 graph: ``ici-bringup`` (the
``ici_localizer`` node with the bag's map, and - for bags whose intrinsics are
constant - the ``ici_selfcalib`` node), ``ici-pose-report`` (compares poses,
per-frame focal lengths and the self-calibrated intrinsics with the bag's
ground truth) and ``ici-replay`` (publishes the bag with its recorded timing,
sped up). Nothing but DDS connects them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from ici_msgs_shim.bagio import BagError, bag_info
from ici_msgs_shim.recording import map_yaml_path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

# model_house has a handful of tracks 5-12 px off (see bags/README.md) and its last views' corners fit to
# 1.2 px: localize it with RANSAC and a tracker noise of 1.5 px
# walk: its map covers the first 10 m of 30; the localizer learns the rest (Werman et al. Sec. 5)
LOCALIZER_PARAMETERS = {
    'model_house': {'ransac_threshold_px': 3.0, 'pixel_noise_px': 1.5},
    'walk': {'learn_landmarks': True, 'ransac_threshold_px': 3.0, 'pixel_noise_px': 0.5},
}


def bringup_parameters(bag: Path, width: int, height: int, images: bool) -> dict:
    """``images``: an image bag (no landmarks, no map), for self-calibration from the images only."""
    if images:
        return {'ici_selfcalib': {'ros__parameters': {
            'source': 'image', 'image_reliable': True, 'image_queue_depth': 100, 'keyframe_parallax_px': 10.0,
        }}}
    common = {'landmarks_reliable': True, 'landmarks_queue_depth': 1000}  # every frame of the replay
    parameters = {'ici_localizer': {'ros__parameters': {
        'map_file': str(map_yaml_path(bag)), 'image_width': width, 'image_height': height,
        **common, **LOCALIZER_PARAMETERS.get(bag.name, {}),
    }}}
    # on the zoom bags too: self-calibration must refuse them (the intrinsics are not constant)
    parameters['ici_selfcalib'] = {'ros__parameters': {
        'image_width': width, 'image_height': height, 'keyframe_parallax_px': 5.0, **common,
    }}
    return parameters


def bundled_bags() -> list[Path]:
    return sorted(p.parent for p in (REPO / 'bags').glob('*/metadata.yaml'))


def run_bag(bag: Path) -> bool:
    info = bag_info(bag)
    images = '/image' in {t.name for t in info.topics}
    rate = max(1.0, info.duration_s / 3.0)  # about three seconds per bag
    map_file = map_yaml_path(bag)
    width, height = (int(x) for x in info.custom_data.get('ici.image_size', '0x0').split('x'))
    params = Path(tempfile.mkdtemp()) / f'{bag.name}.yaml'
    params.write_text(yaml.safe_dump(bringup_parameters(bag, width, height, images)))
    localizer = subprocess.Popen(
        [str(BIN / 'ici-bringup'), str(params), '--ros-args', '--log-level', 'warn'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    report_args = (['--calibration-only', '--timeout', '240'] if images
                   else ['--map-file', str(map_file), '--timeout', '90'])
    report = subprocess.Popen(
        [str(BIN / 'ici-pose-report'), *report_args, '--idle-timeout', '3'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        replay = subprocess.run(
            # the replay waits for its own subscribers; the delay lets the report's subscriptions to the
            # localizer's outputs match too (else the first pose can go out before they have)
            [str(BIN / 'ici-replay'), str(bag), '--rate', f'{rate:g}', '--wait-for-subscribers', '30', '--delay', '1.0'],
            capture_output=True, text=True, timeout=120,
        )
        result, _ = report.communicate(timeout=300)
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
        'ici_localizer estimates the pose and the intrinsics of every frame with nothing known about the camera;\n'
        'ici_selfcalib estimates constant intrinsics from the tracks alone, or says why it cannot',
    )
    start = time.monotonic()
    try:
        results = {bag.name: run_bag(bag) for bag in bundled_bags()}
    except (BagError, subprocess.TimeoutExpired) as exc:
        print(f'demo: error: {exc}', file=sys.stderr)
        return 1
    failed = [name for name, ok in results.items() if not ok]
    print(f'\n{len(results) - len(failed)}/{len(results)} bags done in {time.monotonic() - start:.1f} s')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
