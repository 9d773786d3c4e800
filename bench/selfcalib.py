"""Benchmark: self-calibration on the scenario of Lourakis & Deriche Sec. 7.1, side by side.

    make bench-selfcalib     # or: .venv/bin/python bench/selfcalib.py [--trials N] [--out bench/selfcalib.md]

Scene (ici_geometry.scene.kruppa_sequence): 640x480, alpha_u 840, alpha_v 770,
principal point (310, 270), zero skew; the three motions of Table 1 (four
views, six fundamental matrices), 300 points at depths of 20-100 focal
lengths; Gaussian pixel noise sigma. Every method gets the same six F (and
covariances) per trial, estimated by ici_selfcalib.estimate_fundamental.

Methods: the SVD method (simplified Kruppa) with 4 or 5 unknowns, unweighted
or weighted (Eqs. 31-32); classical Kruppa ZF (4 unknowns); Bougnoux's
closed-form focal length given the true principal point (median over the
pairs and both views); PoseLib's focals_from_fundamental (the same closed
form) and focals_from_fundamental_iterative; and the bundle-adjustment
refinement of calibrate_from_tracks. For single-focal methods the one focal
is compared with alpha_u and with alpha_v. Reported: mean and standard
deviation of the relative errors (%), failures, and median time per call.
Not yet here (issue #4): the true-3D upper bound and the Table 3 metric
measurements.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ici_geometry.rotations import hat
from ici_geometry.scene import KRUPPA_IMAGE_SIZE, KRUPPA_INTRINSICS, kruppa_sequence
from ici_selfcalib import estimate_fundamental, self_calibrate
from ici_selfcalib.tracks import calibrate_from_tracks

REPO = Path(__file__).resolve().parents[1]
TRUTH = np.array([KRUPPA_INTRINSICS.fx, KRUPPA_INTRINSICS.fy, KRUPPA_INTRINSICS.u0, KRUPPA_INTRINSICS.v0])
PP = np.array([KRUPPA_INTRINSICS.u0, KRUPPA_INTRINSICS.v0, 1.0])


def bougnoux_focal(F: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> float:
    """Bougnoux (1998): f1^2 = -(p2' [e2]x I~ F p1 p1' F' p2) / (p2' [e2]x I~ F I~ F' p2)."""
    U, _, _ = np.linalg.svd(F)
    e2 = U[:, 2]
    I_ = np.diag([1.0, 1.0, 0.0])
    numerator = p2 @ hat(e2) @ I_ @ F @ np.outer(p1, p1) @ F.T @ p2
    denominator = p2 @ hat(e2) @ I_ @ F @ I_ @ F.T @ p2
    f2 = -numerator / denominator
    if not f2 > 0:
        raise ValueError('no real focal length')
    return float(np.sqrt(f2))


def single_focal(estimates):
    focals = []
    for F in estimates:
        for G in (F, F.T):  # the first view's focal from F, the second's from F^T
            try:
                focals.append(bougnoux_focal(G, PP, PP))
            except ValueError:
                pass
    if not focals:
        raise ValueError('no pair gave a focal length')
    f = float(np.median(focals))
    return np.array([f, f, np.nan, np.nan])


def poselib_focal(estimates, iterative: bool):
    import poselib

    focals = []
    for F in estimates:
        try:
            if iterative:
                camera = {'model': 'SIMPLE_PINHOLE', 'width': 640, 'height': 480, 'params': [800.0, PP[0], PP[1]]}
                c1, c2, _ = poselib.focals_from_fundamental_iterative(F, camera, camera)
            else:
                c1, c2 = poselib.focals_from_fundamental(F, PP[:2], PP[:2])
            focals += [c1.focal(), c2.focal()]
        except (RuntimeError, ValueError):
            continue
    focals = [f for f in focals if np.isfinite(f) and f > 0]
    if not focals:
        raise ValueError('no focal')
    f = float(np.median(focals))
    return np.array([f, f, np.nan, np.nan])


def run_trial(seed: int, sigma: float):
    sequence = kruppa_sequence(seed=seed, noise_px=sigma)
    pixels = [f.pixels for f in sequence.frames]
    estimates = [estimate_fundamental(pixels[i], pixels[j]) for i in range(4) for j in range(i + 1, 4)]
    Fs, covariances = [e.F for e in estimates], [e.covariance for e in estimates]
    tracks = [dict(enumerate(map(tuple, p))) for p in pixels]

    def calibrated(c):
        return np.array([c.fx, c.fy, c.u0, c.v0])

    methods = {
        'SVD 4p, unweighted': lambda: calibrated(self_calibrate(Fs, KRUPPA_IMAGE_SIZE)),
        'SVD 4p, weighted': lambda: calibrated(self_calibrate(Fs, KRUPPA_IMAGE_SIZE, covariances=covariances)),
        'SVD 5p, unweighted': lambda: calibrated(self_calibrate(Fs, KRUPPA_IMAGE_SIZE, skew=True)),
        'SVD 5p, weighted': lambda: calibrated(self_calibrate(Fs, KRUPPA_IMAGE_SIZE, covariances=covariances, skew=True)),
        'ZF 4p (classical Kruppa)': lambda: calibrated(self_calibrate(Fs, KRUPPA_IMAGE_SIZE, method='zf')),
        'Bougnoux focal (true pp)': lambda: single_focal(Fs),
        'PoseLib focals_from_fundamental (true pp)': lambda: poselib_focal(Fs, False),
        'PoseLib focals_from_fundamental_iterative': lambda: poselib_focal(Fs, True),
        'SVD 4p weighted + bundle adjustment': lambda: calibrated(calibrate_from_tracks(tracks, KRUPPA_IMAGE_SIZE)),
    }
    results = {}
    for name, method in methods.items():
        start = time.perf_counter()
        try:
            value = method()
            results[name] = (100 * np.abs(value - TRUTH) / TRUTH, time.perf_counter() - start)
        except ValueError:
            results[name] = (None, time.perf_counter() - start)
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--trials', type=int, default=100)
    parser.add_argument('--sigmas', type=float, nargs='+', default=[0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0])
    parser.add_argument('--out', type=Path, default=REPO / 'bench' / 'selfcalib.md')
    args = parser.parse_args()
    start = time.time()
    out = [f'# Self-calibration benchmark (Sec. 7.1 scenario)\n\nMade by `bench/selfcalib.py --trials {args.trials}`; '
           'relative errors in %, mean +- std over trials; see the docstring for the methods.\n']
    for sigma in args.sigmas:
        per_method: dict[str, list] = {}
        for trial in range(args.trials):
            for name, (errors, seconds) in run_trial(1000 + trial, sigma).items():
                per_method.setdefault(name, []).append((errors, seconds))
        out.append(f'\n## sigma = {sigma} px\n\n| method | alpha_u | alpha_v | u0 | v0 | failures | ms/call |\n|---|---|---|---|---|---|---|')
        for name, rows in per_method.items():
            ok = np.array([e for e, _ in rows if e is not None])
            failures = sum(e is None for e, _ in rows)
            cells = ['-' if not len(ok) or np.all(np.isnan(ok[:, k])) else f'{np.nanmean(ok[:, k]):.2f} +- {np.nanstd(ok[:, k]):.2f}' for k in range(4)]
            out.append(f'| {name} | ' + ' | '.join(cells) + f' | {failures} | {1000 * np.median([s for _, s in rows]):.1f} |')
        print(f'sigma {sigma} done ({time.time() - start:.0f} s)', file=sys.stderr)
        args.out.write_text('\n'.join(out) + '\n\n(in progress)\n')  # partial tables survive an interrupted run
    text = '\n'.join(out) + f'\n\nTotal run time {time.time() - start:.0f} s.\n'
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
