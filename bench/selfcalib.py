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
refinement of calibrate_from_tracks; and two references: calibration with
the true 3D points (maximum likelihood K and poses of all four views, scipy
least_squares from the truth: the upper bound on what any method gets from
these pixels) and
the Cramer-Rao bound of the self-calibration bundle adjustment (expected mean
|error| = sqrt(2/pi) std, from its Jacobian at the true scene). For
single-focal methods the one focal is compared with alpha_u and with alpha_v.
Reported: mean and standard deviation of the relative errors (%), failures,
and median time per call; time per stage of the self-calibration pipeline;
Table 3's angle and length-ratio errors (views 0 and 3, weighted SVD 4p K,
R from E; in parentheses the true A and R, the paper's lower bound); the
other reading of Table 1 (every motion from the reference view) at sigma = 1;
and real data: wadham (tracks), fountain_p11 (images, 4x downscaled),
model_house and merton1 (must be refused as critical motions).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from ici_geometry.scene import KRUPPA_IMAGE_SIZE, KRUPPA_INTRINSICS, kruppa_sequence
from ici_selfcalib import bundle, estimate_fundamental, self_calibrate
from ici_selfcalib.essential import motion_from_fundamental
from ici_selfcalib.focal import focal_lengths_from_fundamental
from ici_selfcalib.metric import TwoViewMetric
from ici_selfcalib.tracks import calibrate_from_tracks, calibrate_tracks

REPO = Path(__file__).resolve().parents[1]
TRUTH = np.array([KRUPPA_INTRINSICS.fx, KRUPPA_INTRINSICS.fy, KRUPPA_INTRINSICS.u0, KRUPPA_INTRINSICS.v0])
PP = np.array([KRUPPA_INTRINSICS.u0, KRUPPA_INTRINSICS.v0, 1.0])


def single_focal(estimates):
    """Bougnoux's focal length of both views of every F (ici_selfcalib.focal, the true principal point), their median."""
    focals = [f for F in estimates for f in focal_lengths_from_fundamental(F, PP[:2]) if np.isfinite(f)]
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


def true_3d_calibration(sequence) -> np.ndarray:
    """Maximum likelihood K (and the four poses) with the 3D points known: the upper bound.

    A reference, not a competitor: scipy least_squares on the reprojection
    error, started at the true K and poses (OpenCV's calibrateCamera, tried
    first, diverges in some trials at sigma >= 3 even from the true K: its
    per-view PnP initialisation is ill-conditioned on this narrow, deep scene).
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    X = sequence.landmarks
    observed = np.array([f.pixels for f in sequence.frames])

    def residuals(params):
        fx, fy, u0, v0 = params[:4]
        poses = params[4:].reshape(-1, 6)
        out = []
        for (rotvec, t), uv in zip(((p[:3], p[3:]) for p in poses), observed):
            xc = Rotation.from_rotvec(rotvec).apply(X) + t
            out.append(np.column_stack([fx * xc[:, 0] / xc[:, 2] + u0, fy * xc[:, 1] / xc[:, 2] + v0]) - uv)
        return np.concatenate(out).ravel()

    start = [*TRUTH] + [v for f in sequence.frames for v in (*Rotation.from_matrix(f.R).as_rotvec(), *f.t)]
    return least_squares(residuals, np.array(start), x_scale='jac', method='lm').x[:4]


def cramer_rao_mean_error(sequence, sigma: float) -> np.ndarray:
    """Expected mean |error| of an efficient estimator: sqrt(2/pi) x the CRB std, at the true scene."""
    reconstruction = bundle.Reconstruction(KRUPPA_INTRINSICS.K)
    for k, frame in enumerate(sequence.frames):
        reconstruction.cameras[k] = (frame.R, frame.t)
    reconstruction.points = dict(enumerate(sequence.landmarks))
    tracks = [dict(enumerate(map(tuple, f.true_pixels))) for f in sequence.frames]
    std = np.sqrt(np.diag(bundle.intrinsics_covariance(reconstruction, tracks, max(sigma, 1e-12))))
    return np.sqrt(2 / np.pi) * std


def timed(function):
    start = time.perf_counter()
    value = function()
    return value, time.perf_counter() - start


def run_trial(seed: int, sigma: float, chained: bool = True):
    sequence = kruppa_sequence(seed=seed, noise_px=sigma, chained=chained)
    pixels = [f.pixels for f in sequence.frames]
    estimates, f_seconds = timed(lambda: [estimate_fundamental(pixels[i], pixels[j]) for i in range(4) for j in range(i + 1, 4)])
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
        'true 3D points (ML K and poses; upper bound)': lambda: true_3d_calibration(sequence),
    }
    if not chained:
        methods = {k: v for k, v in methods.items() if k in READING_METHODS}
    results = {}
    for name, method in methods.items():
        try:
            value, seconds = timed(method)
            results[name] = (100 * np.abs(value - TRUTH) / TRUTH, seconds)
        except ValueError:
            results[name] = (None, 0.0)
    results['Cramer-Rao bound of the bundle adjustment (expected)'] = (
        100 * cramer_rao_mean_error(sequence, sigma) / TRUTH, 0.0)
    stages = {'6 fundamental matrices': f_seconds}
    try:
        kruppa, stages['F + Kruppa (calibrate_tracks)'] = timed(lambda: calibrate_tracks(tracks, KRUPPA_IMAGE_SIZE))
        reconstruction, stages['metric reconstruction (E, PnP, triangulation)'] = timed(
            lambda: bundle.initial_reconstruction(kruppa.pairs, tracks, kruppa.calibration.K))
        _, stages['one bundle adjustment (from the Kruppa K)'] = timed(lambda: bundle.bundle_adjust(reconstruction, tracks))
        _, stages['refinement (all rounds and starts)'] = timed(
            lambda: bundle.refine_calibration(kruppa, tracks, KRUPPA_IMAGE_SIZE))
    except ValueError:
        pass
    metric = metric_errors(sequence, estimates, Fs, covariances) if chained and sigma <= 1.5 else None
    return results, stages, metric


READING_METHODS = ('SVD 4p, weighted', 'ZF 4p (classical Kruppa)', 'SVD 4p weighted + bundle adjustment',
                   'true 3D points (ML K and poses; upper bound)')


def metric_errors(sequence, estimates, Fs, covariances, count: int = 100, seed: int = 0):
    """Table 3: relative errors (%) of 100 angles and 100 length ratios from two views (App. A, Eqs. 34, 37).

    Views 0 and 3, the widest baseline of the sequence (the paper does not say
    which pair it used); K from the weighted SVD 4p fit, R from E = A^T F A.
    Returns, per quantity, the errors with the estimated (A, R) and with the true ones.
    """
    rng = np.random.default_rng(seed)
    try:
        K = self_calibrate(Fs, KRUPPA_IMAGE_SIZE, covariances=covariances).K
    except ValueError:
        return None
    first, second = sequence.frames[0], sequence.frames[3]
    e = estimates[2]  # the pairs run (0, 1), (0, 2), (0, 3), ...
    R = motion_from_fundamental(e.F, K, first.pixels[e.inliers], second.pixels[e.inliers]).R
    estimated = TwoViewMetric(K, R)
    lower_bound = TwoViewMetric(KRUPPA_INTRINSICS.K, second.R @ first.R.T)
    X, p1, p2 = sequence.landmarks, first.pixels, second.pixels
    out = {'angle': ([], []), 'length ratio': ([], [])}
    for _ in range(count):
        a, b, c, d = rng.choice(len(X), 4, replace=False)
        u, v = X[b] - X[a], X[d] - X[c]
        true_angle = np.arccos(min(abs(u @ v) / np.linalg.norm(u) / np.linalg.norm(v), 1.0))
        true_ratio = np.linalg.norm(u) / np.linalg.norm(v)
        segments = (((p1[a], p1[b]), (p2[a], p2[b])), ((p1[c], p1[d]), (p2[c], p2[d])))
        points_1 = {'a': p1[a], 'b': p1[b], 'c': p1[c], 'd': p1[d]}
        points_2 = {'a': p2[a], 'b': p2[b], 'c': p2[c], 'd': p2[d]}
        for k, m in enumerate((estimated, lower_bound)):
            out['angle'][k].append(100 * abs(m.angle(*segments) - true_angle) / true_angle)
            out['length ratio'][k].append(100 * abs(m.length_ratio(points_1, points_2) - true_ratio) / true_ratio)
    return out


def metric_cells(metrics) -> list[str]:
    cells = []
    for key in ('angle', 'length ratio'):
        estimated = np.concatenate([m[key][0] for m in metrics])
        true = np.concatenate([m[key][1] for m in metrics])
        cells.append(f'{np.mean(estimated):.2f} / {np.median(estimated):.2f} ({np.mean(true):.2f} / {np.median(true):.2f})')
    return cells


def error_table(per_method) -> list[str]:
    lines = ['| method | alpha_u | alpha_v | u0 | v0 | failures | ms/call |', '|---|---|---|---|---|---|---|']
    for name, rows in per_method.items():
        ok = np.array([e for e, _ in rows if e is not None])
        failures = sum(e is None for e, _ in rows)
        cells = ['-' if not len(ok) or np.all(np.isnan(ok[:, k])) else f'{np.nanmean(ok[:, k]):.2f} +- {np.nanstd(ok[:, k]):.2f}'
                 for k in range(4)]
        seconds = [s for e, s in rows if e is not None and s > 0]
        timing = f'{1000 * np.median(seconds):.1f}' if seconds else '-'
        lines.append(f'| {name} | ' + ' | '.join(cells) + f' | {failures} | {timing} |')
    return lines


def real_data(shared: Path) -> list[str]:
    """wadham (tracks), fountain_p11 (images), and the critical sets that must be refused."""
    from ici_geometry import Intrinsics
    from ici_msgs_shim.vgg import load_vgg_set, vgg_frames
    from ici_selfcalib.images import tracks_from_images

    lines = ['\n## Real data\n', 'Errors against the data\'s ground truth: focal lengths in %, principal point in % of the '
             'image width (u0) and height (v0); "-" where the truth gives no single value.\n',
             '| data | stage | fx | fy | u0 | v0 | error fx / fy | error u0 / v0 | time |', '|---|---|---|---|---|---|---|---|---|']

    def rows(name, tracks, image_size, truth, front_seconds=0.0):
        kruppa, t_kruppa = timed(lambda: calibrate_tracks(tracks, image_size))
        refined, t_refine = timed(lambda: bundle.refine_calibration(kruppa, tracks, image_size))
        out = []
        for stage, c, seconds in (('Kruppa (SVD 4p weighted, robust)', kruppa.calibration, front_seconds + t_kruppa),
                                  ('+ bundle adjustment', refined, t_refine)):
            f_err = f'{100 * (c.fx / truth[0] - 1):+.2f} / {100 * (c.fy / truth[1] - 1):+.2f} %'
            pp_err = ('-' if truth[2] is None else
                      f'{100 * (c.u0 - truth[2]) / image_size[0]:+.2f} / {100 * (c.v0 - truth[3]) / image_size[1]:+.2f} %')
            out.append(f'| {name} | {stage} | {c.fx:.1f} | {c.fy:.1f} | {c.u0:.1f} | {c.v0:.1f} | {f_err} | {pp_err} | {seconds:.2f} s |')
        return out

    data = load_vgg_set(shared / 'wadham')
    frames = vgg_frames(data)
    tracks = [dict(zip(f.ids.tolist(), map(tuple, f.pixels))) for f in frames]
    truth = np.mean([[f.intrinsics.fx, f.intrinsics.fy] for f in frames], axis=0)
    lines += rows('wadham (5 views, tracks; truth: mean of the per-view K)', tracks, data.image_size, (*truth, None, None))

    import cv2
    folder = shared / 'fountain_p11' / 'images'
    images = [cv2.resize(cv2.imread(str(p)), None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
              for p in sorted(folder.glob('*.jpg'))]
    (tracks, size), t_front = timed(lambda: tracks_from_images(images))
    k = Intrinsics.from_matrix(np.loadtxt(folder / 'K.txt')[:3]).scaled(0.25)
    lines += rows('fountain_p11 (11 images, 768x512; SIFT, all pairs)', tracks, size, (k.fx, k.fy, k.u0, k.v0), t_front)
    lines.append(f'\nfountain_p11 front end (SIFT on 11 images, 55 pairs matched, tracks): {t_front:.1f} s, '
                 'included in its Kruppa row.\n')
    lines += ['| data | result |', '|---|---|']
    for name in ('model_house', 'merton1'):
        data = load_vgg_set(shared / name)
        tracks = [dict(zip(f.ids.tolist(), map(tuple, f.pixels))) for f in vgg_frames(data)]
        try:
            c = calibrate_from_tracks(tracks, data.image_size)
            lines.append(f'| {name} | NOT refused: fx {c.fx:.1f}, fy {c.fy:.1f} |')
        except ValueError as exc:
            lines.append(f'| {name} | refused: {exc} |')
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--trials', type=int, default=100)
    parser.add_argument('--sigmas', type=float, nargs='+', default=[0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0])
    parser.add_argument('--out', type=Path, default=REPO / 'bench' / 'selfcalib.md')
    parser.add_argument('--shared', type=Path, default=REPO.parent / 'shared' / 'data', help='real data (skipped if absent)')
    args = parser.parse_args()
    start = time.time()
    out = [f'# Self-calibration benchmark (Sec. 7.1 scenario)\n\nMade by `bench/selfcalib.py --trials {args.trials}` on '
           f'{platform.node() or "?"} ({os.cpu_count()} CPUs, Python {platform.python_version()}); relative errors in %, '
           'mean +- std over trials; see the docstring for the methods.\n']
    stage_rows, metric_rows = [], []
    for sigma in args.sigmas:
        per_method: dict[str, list] = {}
        stages: dict[str, list] = {}
        metrics = []
        for trial in range(args.trials):
            results, trial_stages, metric = run_trial(1000 + trial, sigma)
            for name, value in results.items():
                per_method.setdefault(name, []).append(value)
            for name, seconds in trial_stages.items():
                stages.setdefault(name, []).append(seconds)
            if metric is not None:
                metrics.append(metric)
        out.append(f'\n## sigma = {sigma} px\n')
        out += error_table(per_method)
        stage_rows.append(f'| {sigma} | ' + ' | '.join(f'{1000 * np.median(v):.1f}' for v in stages.values()) + ' |')
        stage_names = list(stages)
        if metrics:
            metric_rows.append(f'| {sigma} | ' + ' | '.join(metric_cells(metrics)) + ' |')
        print(f'sigma {sigma} done ({time.time() - start:.0f} s)', file=sys.stderr)
        args.out.write_text('\n'.join(out) + '\n\n(in progress)\n')  # partial tables survive an interrupted run
    out += ['\n## Time per stage (median ms per trial)\n', '| sigma | ' + ' | '.join(stage_names) + ' |',
            '|---' * (len(stage_names) + 1) + '|', *stage_rows]
    out += ['\n## Table 3: metric measurements from views 0 and 3 (relative error %, mean / median over all trials '
            'and 100 angles or ratios each; in parentheses with the true A and R, the paper\'s lower bound)\n',
            'The paper reports (as fractions) at sigma = 1: angles 0.097 (0.100), length ratios 0.129 (0.134). Its lower '
            'bound is below ours because the baseline-to-depth ratio of its scene is not given (only the epipoles fix the '
            'translation directions; here translations are in the units of the depths, 840 per focal length, so the '
            'baselines are ~1 % of the depths). What the table shows is the paper\'s point: the self-calibrated A adds '
            'little to the error the pixel noise causes with the true A.\n',
            '| sigma | angles | length ratios |', '|---|---|---|', *metric_rows]
    per_method = {}
    for trial in range(args.trials):
        results, _, _ = run_trial(1000 + trial, 1.0, chained=False)
        for name, value in results.items():
            per_method.setdefault(name, []).append(value)
    out.append('\n## The other reading of Table 1 (every motion from the reference view), sigma = 1 px\n')
    out += error_table(per_method)
    if args.shared.is_dir():
        out += real_data(args.shared)
    text = '\n'.join(out) + f'\n\nTotal run time {time.time() - start:.0f} s.\n'
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
