"""Adaptive intrinsics against the per-frame solve and a calibrated oracle, on still, stepping and zooming lenses.

``make bench-adaptive`` (or ``bench/adaptive.py [--seeds N]``) prints and records bench/adaptive.md.

Scenes (``ici_geometry.scene.zoom_sequence``, 640x480, 0.5 px, 90 frames at 10 Hz, the camera sweeping
50 deg around the field): a still lens (fx 700, fy 1.03 fx, no breathing or drift) with 300 and with
40 landmarks; a step (hold 30 frames, zoom 2 % a frame for 15, hold); a steady zoom (600 to 1100 px,
the principal point moving 6 px along it); and the demo bag's zoom (the same with 0.4 % focus breathing
and a 0.5 px principal-point jitter, new every frame). Per scene and method, over
``--seeds`` sequences: the median rotation and centre errors in three segments (frames 0-19, the
settling; 20 to the end, or for the step the zoom and the 20-44 frames after it), each method's ratio to
the oracle, the centre's d^2 mean and the count beyond the chi^2(3) 0.1 % limit (16.3), and the changes
the tracker declared. For the still lens, *ideal fusion*: each frame fitted (MAP, the same step as the
tracker's) under the exact information-weighted mean of every earlier frame's ML intrinsics, the best
any filter over those frames can do; a bound of the still lens's accuracy after k frames. Methods: ``localize_frame`` (per frame), ``localize_adaptive``
(the running estimate, :mod:`ici_localizer.adaptive`), and OpenCV ``solvePnP`` (SQPnP, then its LM) given
each frame's true K, the oracle no unknown-intrinsics method can beat.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
LIMIT = 16.27


def still(s):
    return np.full_like(s, 700.0)


STILL_PROFILE = still


def step(s):
    k = np.arange(len(s))
    return 700.0 * 1.02 ** np.clip(k - 30, 0, 15)


SCENES = {
    'still lens, 300 landmarks': dict(n_landmarks=300, focal_profile=still, focus_jitter=0.0, principal_drift_px=0.0,
                                      principal_jitter_px=0.0),
    'still lens, 40 landmarks': dict(n_landmarks=40, focal_profile=still, focus_jitter=0.0, principal_drift_px=0.0,
                                     principal_jitter_px=0.0),
    'hold, zoom 2 %/frame x 15, hold (300)': dict(n_landmarks=300, focal_profile=step, focus_jitter=0.0,
                                                  principal_drift_px=0.0, principal_jitter_px=0.0),
    'smooth zoom 600-1100 px (300)': dict(n_landmarks=300, focus_jitter=0.0, principal_jitter_px=0.0),
    'smooth zoom 600-1100 px, 0.4 % breathing (300)': dict(n_landmarks=300),
}
SEGMENTS = {'hold, zoom 2 %/frame x 15, hold (300)': (('before', 0, 31), ('zooming', 31, 46), ('after, 20-44 frames', 65, 90))}
DEFAULT_SEGMENTS = (('settling', 0, 20), ('settled', 20, 90))


def run_scene(parameters: dict, seed: int):
    import cv2

    from ici_geometry import rotation_angle_deg
    from ici_geometry.scene import zoom_sequence
    from ici_localizer.adaptive import AdaptiveOptions, IntrinsicsTracker, linearize_frame, localize_adaptive
    from ici_localizer.frames import LocalizerSettings, localize_frame
    from ici_msgs_shim import LandmarkMap

    seq = zoom_sequence(seed=seed, n_frames=90, noise_px=0.5, **parameters)
    landmark_map = LandmarkMap('map', seq.landmark_ids, seq.landmarks)
    settings = LocalizerSettings(pixel_noise_px=0.5, image_size=(640, 480))
    trackers = {m: IntrinsicsTracker(AdaptiveOptions(mode=m)) for m in ('per_frame', 'adaptive')}
    rows = {m: [] for m in ('per_frame', 'adaptive', 'oracle', 'ideal')}
    seconds = {m: 0.0 for m in trackers}
    still = parameters.get('focal_profile') is STILL_PROFILE
    information, weighted = np.zeros((4, 4)), np.zeros(4)  # every earlier frame's ML intrinsics, fused exactly
    for frame in seq.frames:
        centre = -frame.R.T @ frame.t
        if still:  # the ideal fusion of a still lens: the MAP fit under all earlier frames' intrinsics, exactly
            known, points = landmark_map.lookup(frame.ids)
            own = localize_frame(frame.ids, frame.pixels, landmark_map, settings).estimate
            linearized = linearize_frame(points, frame.pixels[known], own, settings)
            _, k, covariance = linearized.step()
            pose = linearized.step((np.linalg.solve(information, weighted), np.linalg.inv(information)))[0] \
                if information.any() else linearized.camera
            c = -pose.R.T @ pose.t
            rows['ideal'].append((rotation_angle_deg(pose.R, frame.R), float(np.linalg.norm(c - centre)), np.nan))
            W = np.linalg.inv(covariance[6:10, 6:10])
            information, weighted = information + W, weighted + W @ k
        else:
            rows['ideal'].append((np.nan, np.nan, np.nan))
        for mode, tracker in trackers.items():
            start = time.perf_counter()
            estimate = localize_adaptive(frame.ids, frame.pixels, landmark_map, settings, tracker,
                                         stamp_ns=frame.stamp_ns).estimate
            seconds[mode] += time.perf_counter() - start
            if estimate is None:
                rows[mode].append((np.nan, np.nan, np.nan))
                continue
            e = estimate.camera_center - centre
            rows[mode].append((rotation_angle_deg(estimate.R, frame.R), float(np.linalg.norm(e)),
                               float(e @ np.linalg.solve(estimate.covariance[:3, :3], e))))
        known, points = landmark_map.lookup(frame.ids)
        _, rvec, tvec = cv2.solvePnP(points, frame.pixels[known], frame.intrinsics.K, None, flags=cv2.SOLVEPNP_SQPNP)
        rvec, tvec = cv2.solvePnPRefineLM(points, frame.pixels[known], frame.intrinsics.K, None, rvec, tvec)
        R = cv2.Rodrigues(rvec)[0]
        rows['oracle'].append((rotation_angle_deg(R, frame.R), float(np.linalg.norm(-R.T @ tvec.ravel() - centre)), np.nan))
    return {m: np.array(r) for m, r in rows.items()}, trackers['adaptive'].changes, seconds


def table(seeds: int) -> list[str]:
    run_scene(SCENES['still lens, 40 landmarks'], seed=99)  # warm-up: kernels, caches, imports
    lines = ['| scene | segment | per frame: rotation (deg), centre (m) | adaptive | oracle (true K) | '
             'per frame / oracle | adaptive / oracle | ideal fusion / oracle | d^2 mean, beyond 16.3: per frame; adaptive | '
             'changes declared | ms/frame per frame, adaptive |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for name, parameters in SCENES.items():
        runs = [run_scene(parameters, seed) for seed in range(seeds)]
        changes = [c for _, c, _ in runs]
        ms = [1e3 * sum(s[m] for _, _, s in runs) / (90 * seeds) for m in ('per_frame', 'adaptive')]
        for segment, lo, hi in SEGMENTS.get(name, DEFAULT_SEGMENTS):
            stacked = {m: np.vstack([r[m][lo:hi] for r, _, _ in runs]) for m in ('per_frame', 'adaptive', 'oracle', 'ideal')}
            med = {m: (np.nanmedian(v[:, 0]), np.nanmedian(v[:, 1])) for m, v in stacked.items() if m != 'ideal'}
            d2, d2_per_frame = stacked['adaptive'][:, 2], stacked['per_frame'][:, 2]
            ratio = {m: (med[m][0] / med['oracle'][0], med[m][1] / med['oracle'][1]) for m in ('per_frame', 'adaptive')}
            ideal = stacked['ideal']
            bound = (f'{np.nanmedian(ideal[:, 0]) / med["oracle"][0]:.1f}x, {np.nanmedian(ideal[:, 1]) / med["oracle"][1]:.1f}x'
                     if np.isfinite(ideal).any() else '')
            lines.append(
                f'| {name} | {segment} ({lo}-{hi - 1}) | {med["per_frame"][0]:.4f}, {med["per_frame"][1]:.4f} | '
                f'{med["adaptive"][0]:.4f}, {med["adaptive"][1]:.4f} | {med["oracle"][0]:.4f}, {med["oracle"][1]:.4f} | '
                f'{ratio["per_frame"][0]:.1f}x, {ratio["per_frame"][1]:.1f}x | {ratio["adaptive"][0]:.1f}x, {ratio["adaptive"][1]:.1f}x | '
                f'{bound} | '
                f'{np.nanmean(d2_per_frame):.2f}, {int(np.sum(d2_per_frame > LIMIT))} of {int(np.sum(np.isfinite(d2_per_frame)))}; '
                f'{np.nanmean(d2):.2f}, {int(np.sum(d2 > LIMIT))} of {int(np.sum(np.isfinite(d2)))} | '
                f'{min(changes)}-{max(changes)} | {ms[0]:.1f}, {ms[1]:.1f} |')
            print(lines[-1], flush=True)
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, default=5, help='sequences per scene (default 5)')
    parser.add_argument('--output', type=Path, default=REPO / 'bench' / 'adaptive.md')
    args = parser.parse_args()
    start = time.monotonic()
    lines = table(args.seeds)
    text = '\n'.join([
        '# Adaptive intrinsics', '',
        f'`bench/adaptive.py --seeds {args.seeds}` on {platform.processor() or platform.machine()}, '
        f'{time.strftime("%Y-%m-%d")}, {time.monotonic() - start:.0f} s. {__doc__.split(chr(10), 2)[2].strip()}', '',
        'Each cell: the median rotation error (deg) and camera-centre error (m) over the segment\'s frames of all '
        'sequences; ratios to the oracle\'s medians; changes: the fewest and most one sequence declared.', '',
        *lines, '',
    ])
    args.output.write_text(text)
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
