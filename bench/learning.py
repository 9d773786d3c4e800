"""Benchmark: localizing beyond the map by learning landmarks (ici_localizer.learning, Werman et al. Sec. 5).

    make bench-learning     # or: .venv/bin/python bench/learning.py [--seeds 0 1 2] [--out bench/learning.md]

Scenes: ``walk_sequence`` (the ``bags/walk`` scene at seed 0): 300 frames at 10 Hz, a camera
walking 30 m along a facade 6-8 m away while it zooms (fx 450 -> 700 px, every intrinsic new
per frame), sigma = 0.5 px; the survey covers the first 10 m. And the same walk through a still
lens (fx 600 px, fy 612, no breathing or principal-point jitter): the case where the running estimate
of the camera and the learning window's shared intrinsics (issue 22) should pay. The loop is the
node's (:func:`ici_localizer.map_from_bag.localize_and_learn`: RANSAC at 3 px, tracking on), per frame
or with the node's default ``intrinsics_mode: adaptive``, against:

* full map: every landmark surveyed (the reference the issue names: "within 2x of it");
* survey only: the first 10 m, no learning (where the robot is lost today);
* survey + learning: the first 10 m, ``learn_landmarks`` with the default options.

Per segment of the walk (camera x in metres): frames posed, median and 95th-percentile camera
centre error, and the median and largest d^2 = e^T C^-1 e of the centre error against the
published position covariance (chi^2(3) if the covariance is honest: median 2.37, and the
0.1 %-per-run limit over 300 poses is 28.2). Then per run: ms per frame, the learned landmarks,
the windows adjusted, and how many of them shared a segment's intrinsics or were split by the
window's likelihood-ratio test.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

from ici_geometry.scene import walk_sequence
from ici_localizer.adaptive import AdaptiveOptions, IntrinsicsTracker
from ici_localizer.frames import LocalizerSettings
from ici_localizer.learning import LandmarkLearner, LearningOptions
from ici_localizer.map_from_bag import localize_and_learn
from ici_msgs_shim import LandmarkMap

REPO = Path(__file__).resolve().parents[1]
SEGMENTS = ((0.0, 10.0), (10.0, 20.0), (20.0, 30.1))


def run(seq, mode: str, intrinsics_mode: str):
    surveyed = np.ones(len(seq.landmark_ids), bool) if mode == 'full map' else seq.mapped
    survey = LandmarkMap.create('map', seq.landmark_ids[surveyed], seq.landmarks[surveyed])
    settings = LocalizerSettings(ransac_threshold_px=3.0, pixel_noise_px=seq.noise_px)
    learner = LandmarkLearner(LearningOptions(pixel_noise_px=seq.noise_px)) if mode == 'survey + learning' else None
    tracker = IntrinsicsTracker(AdaptiveOptions(mode=intrinsics_mode))
    rows = []
    start = time.perf_counter()
    for frame, outcome in localize_and_learn(seq.frames, survey, learner, settings, np.random.default_rng(0),
                                             tracker if intrinsics_mode != 'per_frame' else None):
        estimate = outcome.estimate
        x = frame.camera_center[0]
        if estimate is None:
            rows.append((x, np.nan, np.nan))
            continue
        error = estimate.camera_center - frame.camera_center
        rows.append((x, float(np.linalg.norm(error)), float(error @ np.linalg.solve(estimate.covariance[:3, :3], error))))
    total_s = time.perf_counter() - start
    counts = learner.counts if learner is not None else {}
    return np.array(rows), total_s, counts, (len(learner.learned) if learner is not None else 0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2])
    parser.add_argument('--lenses', nargs='+', default=['zooming', 'still'], choices=['zooming', 'still'])
    parser.add_argument('--intrinsics-modes', nargs='+', default=['per_frame', 'adaptive'], choices=['per_frame', 'adaptive'])
    parser.add_argument('--out', type=Path, default=REPO / 'bench' / 'learning.md')
    args = parser.parse_args(argv)
    lines = [
        '# Localizing beyond the map: learning landmarks (Werman et al. Sec. 5)', '',
        (f'`{" ".join(["bench/learning.py", *sys.argv[1:]])}` on {platform.machine()}, {platform.python_version()}; '
         f'seeds {args.seeds} of `walk_sequence` (seed 0 is `bags/walk`). Errors are camera-centre errors in metres; '
         'd2 is the centre error against the published position covariance (chi2(3): median 2.37; the 0.1 % limit '
         'over 300 poses is 28.2).'), '',
        '| seed | lens | intrinsics | mode | segment x (m) | posed | median error | p95 error | median d2 | max d2 |',
        '|---|---|---|---|---|---|---|---|---|---|',
    ]
    timing = ['', '| seed | lens | intrinsics | mode | ms per frame | learned landmarks | window adjustments | shared | split |',
              '|---|---|---|---|---|---|---|---|---|']
    for seed in args.seeds:
        for lens in args.lenses:
            seq = walk_sequence(seed=seed) if lens == 'zooming' else walk_sequence(
                seed=seed, focal_range=(600.0, 600.0), focus_breathing=0.0, principal_jitter_px=0.0)
            for intrinsics_mode in args.intrinsics_modes:
                for mode in ('full map', 'survey only', 'survey + learning'):
                    rows, total_s, counts, learned = run(seq, mode, intrinsics_mode)
                    for low, high in SEGMENTS:
                        part = rows[(rows[:, 0] >= low) & (rows[:, 0] < high)]
                        posed = part[np.isfinite(part[:, 1])]
                        if len(posed):
                            cells = (f'{np.median(posed[:, 1]):.3f}', f'{np.percentile(posed[:, 1], 95):.3f}',
                                     f'{np.median(posed[:, 2]):.2f}', f'{np.max(posed[:, 2]):.1f}')
                        else:
                            cells = ('-', '-', '-', '-')
                        lines.append(f'| {seed} | {lens} | {intrinsics_mode} | {mode} | {low:.0f}-{min(high, 30):.0f} | '
                                     f'{len(posed)}/{len(part)} | ' + ' | '.join(cells) + ' |')
                    timing.append(f'| {seed} | {lens} | {intrinsics_mode} | {mode} | {1e3 * total_s / len(rows):.1f} | {learned} | '
                                  f'{counts.get("adjustments", 0)} | {counts.get("windows_shared", 0)} | {counts.get("windows_split", 0)} |')
                    print(*lines[-3:], timing[-1], sep='\n', flush=True)
    text = '\n'.join(lines + timing) + '\n'
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
