"""Memory of self-calibration against tracks per frame: peak and retained RSS, time, with and without the cap.

Each case runs in a fresh process (so its peak RSS is its own, from wait4):
the Sec. 7.1 scene (4 views, constant K) with N tracks in every view, fed
through a TrackSession and calibrated once (Kruppa and bundle adjustment).
Prints a table and writes bench/memory.md.

    python bench/memory.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
CASES = [(1000, None), (4000, None), (4000, 2000), (20000, None), (20000, 2000)]

CHILD = r'''
import json, sys, time
import numpy as np
from ici_geometry.scene import kruppa_sequence
from ici_selfcalib.session import SessionSettings, TrackSession

def rss_mb():
    for line in open('/proc/self/status'):
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024

tracks, cap = int(sys.argv[1]), int(sys.argv[2])
sequence = kruppa_sequence(seed=0, noise_px=1.0, n_points=tracks)
session = TrackSession(SessionSettings(image_size=sequence.image_size, keyframe_parallax_px=5.0, max_tracks_per_frame=cap))
for frame in sequence.frames:
    session.add_frame(frame.stamp_ns, frame.ids, frame.pixels)
before = rss_mb()
start = time.perf_counter()
calibration = session.calibrate()
seconds = time.perf_counter() - start
import gc; gc.collect()
print(json.dumps({'seconds': seconds, 'before_mb': before, 'after_mb': rss_mb(), 'fx': calibration.fx if calibration else None,
                  'std_fx': calibration.std['fx'] if calibration else None, 'reason': session.last_reason,
                  'kept': len(session.keyframes[0])}))
'''


def run_case(tracks: int, cap: int | None) -> dict:
    child = subprocess.Popen([sys.executable, '-c', CHILD, str(tracks), str(cap or 10**9)], stdout=subprocess.PIPE, text=True)
    out = child.stdout.read()
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    result = json.loads(out.strip().splitlines()[-1])
    result['peak_mb'] = usage.ru_maxrss / 1024
    return result


def main() -> int:
    rows = ['| tracks per frame | cap | tracks used | peak RSS | RSS after | calibration time | fx (truth 840) |',
            '|---|---|---|---|---|---|---|']
    for tracks, cap in CASES:
        r = run_case(tracks, cap)
        fx = f'{r["fx"]:.1f} +- {r["std_fx"]:.1f}' if r['fx'] else f'withheld: {r["reason"]}'
        rows.append(f'| {tracks} | {cap or "none"} | {r["kept"]} | {r["peak_mb"]:.0f} MB | {r["after_mb"]:.0f} MB '
                    f'| {r["seconds"]:.2f} s | {fx} |')
        print(rows[-1], flush=True)
    text = '\n'.join([
        '# Memory of self-calibration',
        '',
        f'`python bench/memory.py` on {time.strftime("%Y-%m-%d")}: the Sec. 7.1 scene (4 views, sigma = 1 px) with N tracks '
        'in every view, one calibration (Kruppa + bundle adjustment) in a fresh process; peak RSS from wait4 (the '
        'interpreter with numpy, scipy and OpenCV loaded: ~85 MB), RSS after it returns.',
        '',
        *rows,
        '',
        'Before the thin SVD of the eight-point system and the camera-by-camera normal equations, 4000 tracks '
        'took 334 MB and 20000 tracks 6.45 GB (issue 9). The cap (`max_tracks_per_frame`, default 2000) keeps '
        'the same tracks in every frame.',
        '',
    ])
    (HERE / 'memory.md').write_text(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
