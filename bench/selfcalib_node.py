"""Benchmark: self-calibration from images through the node, against the library on the same images (issue 23).

    .venv/bin/python bench/selfcalib_node.py [--rates 3.333 1] [--output bench/selfcalib_node.md]

For each replay rate, ``ici-bringup`` runs ``ici_selfcalib`` alone (``source: image``, the demo's
parameters) and ``ici-replay`` publishes ``bags/fountain_p11_images`` (11 mono8 images, 768x512) at
that rate (3.33: the demo's 3 s; 1: the recorded 1 Hz). The node logs every solve: how it was solved
(full or incremental, from the last served reconstruction), its keyframes, its duration, and for a
served calibration the time since the node's first frame. The table lists every solve (withheld or
served); a solve that starts while keyframes arrive takes them all at once, so some keyframe counts are
skipped. At 1x the images themselves take 10 s to arrive, so there the time after the last image is
the one to read. Beside it, in the
same run, ``calibrate_from_images`` on the same 11 images (decoded from the bag): the library's time
for the whole set, features included. The targets: the CameraInfo from the images within 1.5x the
library's time, each later keyframe solved in under 2 s.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
BAG = REPO / 'bags' / 'fountain_p11_images'
PARAMETERS = """ici_selfcalib:
  ros__parameters:
    source: image
    image_reliable: true
    image_queue_depth: 100
    keyframe_parallax_px: 10.0
"""
SOLVE = re.compile(r'(calibrated|calibration withheld) \((?P<solve>.+?) solve of (?P<keyframes>\d+) keyframes in '
                   r'(?P<seconds>[\d.]+) s(?:; (?P<since>[\d.]+) s after the first frame\): fx (?P<fx>[\d.]+) fy (?P<fy>[\d.]+))?')


def library_time() -> tuple[float, str]:
    from ici_msgs_shim.bagio import read_messages
    from ici_msgs_shim.images import image_from_msg
    from ici_selfcalib.images import calibrate_from_images

    images = [image_from_msg(m).pixels for topic, _, m in read_messages(BAG, ['/image'])]
    start = time.perf_counter()
    calibration = calibrate_from_images(images)
    return time.perf_counter() - start, f'fx {calibration.fx:.1f} fy {calibration.fy:.1f} ({len(images)} images)'


def node_run(rate: float, settle_s: float = 30.0) -> list[dict]:
    """Every solve the node logged while the bag was replayed at ``rate`` (and until it went quiet)."""
    parameters = Path(tempfile.mkdtemp()) / 'selfcalib.yaml'
    parameters.write_text(PARAMETERS)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    log = Path(tempfile.mkdtemp()) / 'nodes.log'
    with log.open('w') as sink:
        nodes = subprocess.Popen([str(BIN / 'ici-bringup'), str(parameters), '--ros-args', '--log-level', 'info'],
                                 stdout=sink, stderr=subprocess.STDOUT, env=env)
        try:
            subprocess.run([str(BIN / 'ici-replay'), str(BAG), '--rate', f'{rate:g}', '--wait-for-subscribers', '60',
                            '--min-subscribers', '/image=1', '--depth', '1000'], check=True, capture_output=True, env=env)
            quiet_since, seen = time.monotonic(), 0
            while time.monotonic() - quiet_since < 5.0 and time.monotonic() - quiet_since < settle_s:
                time.sleep(0.5)
                count = log.read_text().count(' solve of ')
                if count != seen:
                    seen, quiet_since = count, time.monotonic()
        finally:
            nodes.terminate()
            nodes.wait(timeout=30)
    return [m.groupdict() for m in map(SOLVE.search, log.read_text().splitlines()) if m]


def table(rate: float, solves: list[dict], library_s: float) -> list[str]:
    lines = [f'Replay at {rate:g}x ({11 / rate:.1f} s for the 11 images):', '',
             '| keyframes | solve | solve time s | served s after the first frame | / library time | fx | fy |',
             '|---|---|---|---|---|---|---|']
    for s in solves:
        served, ratio = 'withheld', '-'
        if s['since'] is not None:
            served, ratio = s['since'], f"{float(s['since']) / library_s:.2f}x"
        lines.append(f"| {s['keyframes']} | {s['solve']} | {float(s['seconds']):.2f} | {served} | {ratio} | "
                     f"{s['fx'] or '-'} | {s['fy'] or '-'} |")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rates', type=float, nargs='+', default=[10 / 3, 1.0])
    parser.add_argument('--output', type=Path, default=REPO / 'bench' / 'selfcalib_node.md')
    args = parser.parse_args()
    began = time.monotonic()
    load_before = os.getloadavg()
    library_s, library_result = library_time()
    sections = []
    summary = []
    for rate in args.rates:
        solves = node_run(rate)
        sections += table(rate, solves, library_s) + ['']
        served = [s for s in solves if s['since'] is not None]
        later = [float(s['seconds']) for s in solves[1:] if s['solve'] == 'incremental']
        if served:
            last = served[-1]
            summary.append(f"at {rate:g}x the first CameraInfo {float(served[0]['since']):.1f} s after the first frame "
                           f"({served[0]['keyframes']} keyframes), the one from {last['keyframes']} keyframes "
                           f"{float(last['since']):.1f} s ({float(last['since']) / library_s:.2f}x the library's "
                           f"{library_s:.1f} s; {float(last['since']) - 10 / rate:.1f} s after the last image was "
                           f"published); incremental solves {min(later, default=0):.2f}-{max(later, default=0):.2f} s")
    header = [
        '# Self-calibration from images through the node (fountain_p11_images)', '',
        f'`.venv/bin/python bench/selfcalib_node.py` on {platform.platform()}, {os.cpu_count()} cores, '
        f'{time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}; load average {load_before[0]:.2f} before the run; '
        f'{time.monotonic() - began:.0f} s.', '',
        (__doc__ or '').split('\n\n', 2)[2].strip(), '',
        f'Library: `calibrate_from_images` on the same 11 images: {library_s:.1f} s, {library_result}.', '',
    ]
    text = '\n'.join(header + sections + ['; '.join(summary) + '.', ''])
    print(text)
    args.output.write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
