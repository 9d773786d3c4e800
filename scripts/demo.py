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
import threading
import time
from pathlib import Path

import yaml

from ici_msgs_shim.bagio import BagError, bag_info
from ici_msgs_shim.recording import map_yaml_path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
START_TIMEOUT_S = 120  # the nodes' start (kernels from the cache: seconds; on a loaded machine, more)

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
    # and every pose to the report: reliable with a history as deep as the bag (10 would drop a burst's oldest)
    outputs = {f'qos_overrides./{topic}.publisher.depth': 1000 for topic in ('pose', 'estimated_camera_info')}
    parameters = {'ici_localizer': {'ros__parameters': {
        'map_file': str(map_yaml_path(bag)), 'image_width': width, 'image_height': height,
        **common, **outputs, **LOCALIZER_PARAMETERS.get(bag.name, {}),
    }}}
    # on the zoom bags too: self-calibration must refuse them (the intrinsics are not constant)
    parameters['ici_selfcalib'] = {'ros__parameters': {
        'image_width': width, 'image_height': height, 'keyframe_parallax_px': 5.0, **common,
    }}
    return parameters


def bundled_bags() -> list[Path]:
    return sorted(p.parent for p in (REPO / 'bags').glob('*/metadata.yaml'))


def run_bag(bag: Path) -> bool:
    """One bag on a fresh graph; True if every frame reached the nodes and every pose the report.

    Start-up order is not left to discovery: the report says 'ready' once it hears the localizer's
    publishers, and the replay waits until each of its topics has every subscriber it is meant to
    reach (both nodes on the landmarks), so the first frame of even a 0.3 s bag is seen by all.
    """
    start = time.monotonic()
    info = bag_info(bag)
    topics = {t.name: t for t in info.topics}
    images = '/image' in topics
    frames = topics['/image' if images else '/landmarks'].count
    rate = max(1.0, info.duration_s / 3.0)  # about three seconds per bag
    map_file = map_yaml_path(bag)
    width, height = (int(x) for x in info.custom_data.get('ici.image_size', '0x0').split('x'))
    params = Path(tempfile.mkdtemp()) / f'{bag.name}.yaml'
    params.write_text(yaml.safe_dump(bringup_parameters(bag, width, height, images)))
    nodes = subprocess.Popen(
        [str(BIN / 'ici-bringup'), str(params), '--ros-args', '--log-level', 'warn'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    report_args = (['--calibration-only', '--timeout', '240'] if images
                   else ['--map-file', str(map_file), '--timeout', '90', '--expect-frames', str(frames)])
    report = subprocess.Popen(
        [str(BIN / 'ici-pose-report'), *report_args, '--idle-timeout', '1', '--wait-for-publishers', str(START_TIMEOUT_S)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    subscribers = ['/image=1'] if images else ['/landmarks=2']  # ici_selfcalib; and ici_localizer on landmarks
    replay = None
    try:
        if wait_for_line(report, 'ready', START_TIMEOUT_S + 5):
            replay = subprocess.run(
                [str(BIN / 'ici-replay'), str(bag), '--rate', f'{rate:g}', '--wait-for-subscribers', str(START_TIMEOUT_S),
                 '--min-subscribers', *subscribers, '--depth', '1000'],
                capture_output=True, text=True, timeout=START_TIMEOUT_S + 120,
            )
        result, _ = report.communicate(timeout=300)
    finally:
        if report.poll() is None:
            report.kill()
        nodes.terminate()
        nodes_output, _ = nodes.communicate(timeout=30)
    if replay is None:
        replay_line, replay_ok = 'not replayed: the report never heard the nodes', False
    else:
        replay_line = replay.stdout.splitlines()[0] if replay.stdout else replay.stderr.strip()
        replay_ok = replay.returncode == 0 and 'playing anyway' not in replay.stderr
    print(f'\n=== {bag.name}: {info.custom_data.get("ici.source", "?")} ({time.monotonic() - start:.1f} s)\n'
          f'  {replay_line}\n  {result.strip()}')
    ok = replay_ok and report.returncode == 0
    if not ok:
        print(f'  replay: {replay.stderr.strip() if replay else ""}\n  nodes: {nodes_output.strip()[-800:]}')
    return ok


def wait_for_line(process: subprocess.Popen, line: str, timeout_s: float) -> bool:
    """Read ``process``'s stdout until ``line`` (True) or its end or the timeout (False); the rest stays unread."""
    seen = threading.Event()

    def read() -> None:
        for text in process.stdout:
            if text.strip() == line:
                seen.set()
                return

    threading.Thread(target=read, daemon=True).start()
    return seen.wait(timeout_s)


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
