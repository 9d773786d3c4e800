"""Benchmark: a map from tracks alone on recorded motions (Werman et al. Sec. 6.2), with and without priors.

    make bench-mapping     # or: .venv/bin/python bench/mapping.py [--trials N] [--out bench/mapping.md]

Scenes (tests/helpers/structure_scenes.py, ``orbit_scene``): 12 views of 80 points of a 3 m
object from 6.5-7.5 m, every point in every view, every intrinsic varying per view as a real
zoom camera's (fx 700-1000 px, aspect within 2 %, principal point within 20 px of the centre of
640 x 480). Motions: general (within 60 deg of one side, rolled up to 30 deg), a 200 deg orbit
whose axis tilts up to 35 deg, a 100 deg tilted arc, and a 200 deg turntable orbit (no tilt).

Methods, on the same pixels, nothing started from the truth:

* ``pose_and_structure`` with zero skew alone (``priors=None``);
* ``pose_and_structure`` with the default priors of a 640 x 480 image (aspect 1 +- 2 %,
  principal point +- 40 px, focal 160-2560 px);
* reference: the same joint adjustment (every pose, every view's intrinsics, the points, and
  the priors where the row has them) started at the truth: what the model gives with an oracle start.

Metric: the median point error after a similarity alignment, relative to the scene's extent,
over all points of all trials; recovered = within 5 % of the scene (beyond that a returned
result counts as wrong when some point's error is outside its own covariance, d^2 above the
chi^2(3) quantile of a 0.1 % family-wise false alarm; within it, the result said it was uncertain);
with ``known_distance`` between two landmarks, the scale error. Seconds per call.

A sweep of noise-free general motion over 10-30 views and 20-200 points (zero skew alone). Then an object scan (``orbit_sequence``: a box circled 324 deg, tracks turning over, a zoom) at 300
and 1000 frames through ``map_from_tracks``, as ``ici-map-from-bag`` runs it: frames posed, landmarks
mapped, their errors against their own covariances, and the time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests' / 'helpers'))

from structure_scenes import orbit_scene, orbit_sequence, similarity_alignment  # noqa: E402

from ici_geometry.errors import IciError  # noqa: E402
from ici_geometry.least_squares import chi_square_quantile  # noqa: E402
from ici_localizer.intrinsics_priors import IntrinsicsPriors  # noqa: E402
from ici_localizer.map_from_bag import map_from_tracks  # noqa: E402
from ici_localizer.pose_and_structure import pose_and_structure, refine_metric  # noqa: E402
from ici_localizer.structure import _flatten  # noqa: E402

MOTIONS = {
    'general': dict(general=True),
    '200 deg orbit, tilt 35 deg': dict(arc_deg=200.0, max_tilt_deg=35.0),
    '100 deg arc, tilt 35 deg': dict(arc_deg=100.0, max_tilt_deg=35.0),
    '200 deg turntable (no tilt)': dict(arc_deg=200.0, max_tilt_deg=0.0),
}
WRONG = 0.05  # of the scene's extent


def aligned_errors(estimated: np.ndarray, true: np.ndarray, with_scale: bool = False):
    """Per-point error after the best similarity, relative to the scene's extent (and that similarity's scale)."""
    scale, _, errors = similarity_alignment(estimated, true)
    relative = np.linalg.norm(errors, axis=1) / np.abs(true - true.mean(axis=0)).max()
    return (relative, scale) if with_scale else relative


def covered(result, ids, estimated, scene) -> bool:
    """Whether every point's aligned error is within its own covariance (d^2 below the chi^2(3) quantile of
    a 0.1 % family-wise false alarm). The covariances carry the reconstruction's gauge (first camera, one
    coordinate of the second), which the alignment takes out: d^2 errs towards 'covered'."""
    scale, rotation, errors = similarity_alignment(estimated, np.array([scene.points[i] for i in ids]))
    limit = chi_square_quantile(1 - 1e-3 / len(ids), 3)
    for error, i in zip(errors, ids):
        covariance = scale**2 * rotation @ result.landmarks[i].covariance @ rotation.T
        if error @ np.linalg.solve(covariance, error) > limit:
            return False
    return True


def reference(scene, priors, sigma):
    """The joint adjustment started at the truth (first camera's frame); median aligned error or None."""
    views = len(scene.poses)
    ids, obs = _flatten(scene.observations, views, {})
    R0, t0 = scene.poses[0]  # noqa: N806
    Rs = [R @ R0.T for R, _ in scene.poses]  # noqa: N806
    ts = [t - R @ t0 for (_, t), R in zip(scene.poses, Rs)]
    points = np.array([R0 @ scene.points[i] + t0 for i in ids])
    k = np.array([[K.fx, K.fy, K.u0, K.v0, 0.0] for K in scene.intrinsics])
    fitted = refine_metric(Rs, ts, k, points, obs, priors, max(sigma, 0.5))
    if fitted is None:
        return None
    fit, _ = fitted
    world = (fit.state.points - t0) @ R0  # back to the world frame (rigid: the alignment removes it anyway)
    return aligned_errors(world, np.array([scene.points[i] for i in ids]))


def run(trials: int, out: list[str]) -> dict:
    results = {}
    out.append('| motion | sigma (px) | method | recovered (within 5 %) | refused | wrong (> 5 % and outside its covariance) | '
               'returned > 5 %, within its covariance | median error (% of scene) | vs reference | scale error, known distance (%) | s / call |')
    out.append('|---|---|---|---|---|---|---|---|---|---|---|')
    priors = IntrinsicsPriors((640, 480))
    for motion, options in MOTIONS.items():
        for sigma in (0.0, 0.5, 1.0):
            scenes = [orbit_scene(np.random.default_rng(7000 + trial), sigma=sigma, **options) for trial in range(trials)]
            for label, prior in (('zero skew alone', None), ('with priors', priors)):
                recovered = refused = wrong = uncertain = 0
                errors, reference_errors, scale_errors, times, reasons = [], [], [], [], {}
                for trial, scene in enumerate(scenes):
                    distance = float(np.linalg.norm(scene.points[0] - scene.points[1]))
                    start = time.perf_counter()
                    try:
                        result = pose_and_structure(scene.observations, rng=trial, sigma_px=max(sigma, 0.5), priors=prior,
                                                    known_distance=(0, 1, distance))
                    except IciError as exc:
                        refused += 1
                        kind = type(exc).__name__
                        reasons[kind] = reasons.get(kind, 0) + 1
                        continue
                    finally:
                        times.append(time.perf_counter() - start)
                    ids = sorted(scene.points)
                    estimated = np.array([result.landmarks[i].position for i in ids])
                    point_errors, scale = aligned_errors(estimated, np.array([scene.points[i] for i in ids]), with_scale=True)
                    if point_errors.max() <= WRONG:
                        recovered += 1
                    elif covered(result, ids, estimated, scene):
                        uncertain += 1
                    else:
                        wrong += 1
                    errors.extend(point_errors)
                    scale_errors.append(abs(1.0 / scale - 1))  # the map's scale against the truth's, from the alignment
                    ref = reference(scene, prior, sigma)
                    if ref is not None:
                        reference_errors.extend(ref)
                median = float(np.median(errors)) if errors else float('nan')
                ref_median = float(np.median(reference_errors)) if reference_errors else float('nan')
                ratio = median / ref_median if sigma > 0 and errors and reference_errors else float('nan')
                results[(motion, sigma, label)] = dict(recovered=recovered, trials=trials, wrong=wrong, ratio=ratio,
                                                       median=median, scale=max(scale_errors) if scale_errors else float('nan'))
                why = ', '.join(f'{n} {k}' for k, n in sorted(reasons.items()))
                out.append(f'| {motion} | {sigma} | {label} | {recovered} of {trials} | {refused}{f" ({why})" if why else ""} | '
                           f'{wrong} | {uncertain} | {100 * median:.2g} | {ratio:.2f}x | '
                           f'{100 * max(scale_errors) if scale_errors else float("nan"):.2g} (largest) | {np.median(times):.1f} |')
                print(out[-1], flush=True)
    return results


SIZES = ((10, 20), (10, 200), (30, 20), (30, 200))  # (views, points) of the noise-free general-motion sweep


def exact_sweep(trials: int, out: list[str]) -> dict:
    """Noise-free general motion over the issue's range of views and points, zero skew alone: recovered to 1e-6."""
    out.append('\n## Noise-free general motion, 10-30 views, 20-200 points, zero skew alone\n')
    out.append('| views | points | recovered to 1e-6 of the scene | refused | largest error (% of scene) | s / call |\n|---|---|---|---|---|---|')
    rows = {}
    for views, points in SIZES:
        recovered, refused, worst, times = 0, 0, 0.0, []
        for trial in range(trials):
            scene = orbit_scene(np.random.default_rng(9000 + trial), n_views=views, n_points=points, general=True)
            start = time.perf_counter()
            try:
                result = pose_and_structure(scene.observations, rng=trial, sigma_px=0.5)
            except IciError:
                refused += 1
                continue
            finally:
                times.append(time.perf_counter() - start)
            ids = sorted(scene.points)
            errors = aligned_errors(np.array([result.landmarks[i].position for i in ids]), np.array([scene.points[i] for i in ids]))
            worst = max(worst, float(errors.max()))
            recovered += int(errors.max() <= 1e-6)
        rows[(views, points)] = dict(recovered=recovered, trials=trials)
        out.append(f'| {views} | {points} | {recovered} of {trials} | {refused} | {100 * worst:.1g} | {np.median(times):.1f} |')
        print(out[-1], flush=True)
    return rows


SCAN_FRAMES = (300, 1000)  # the same scan recorded at two frame rates


def object_scan(out: list[str]) -> list[dict]:
    """The object scan (``orbit_sequence``) through ``map_from_tracks`` with the priors, as ``ici-map-from-bag``
    runs it, at SCAN_FRAMES frames: time, coverage, and every landmark against its own covariance."""
    out.append('\n## An object scan through map_from_tracks (ici-map-from-bag), with priors\n')
    out.append('tests/helpers/structure_scenes.py `orbit_sequence`: 600 landmarks on a 4 x 4 x 3 m box, each seen from the side it '
               'faces (about 230 per frame), 324 deg around it at 7-9 m, zooming 600 -> 900 px, 0.5 px; the same path at '
               f'{" and ".join(str(n) for n in SCAN_FRAMES)} frames. Errors after a '
               'similarity alignment; d^2 with the map\'s own covariances (which carry the bootstrap\'s gauge). The map grows '
               'over the bag (ici_localizer.incremental_map: keyframes registered, landmarks triangulated, joint '
               'adjustments); every frame is then localized against it.\n')
    out.append('| frames posed | keyframes | landmarks mapped | median error (m) | largest (m) | median largest sigma (m) | '
               'largest d^2 | 0.1 % family-wise limit | outside it | s |\n|---|---|---|---|---|---|---|---|---|---|')
    rows = []
    for n_frames in SCAN_FRAMES:
        sequence = orbit_sequence(n_frames=n_frames)
        start = time.perf_counter()
        result = map_from_tracks(sequence.frames, sigma_px=0.5, priors=IntrinsicsPriors((640, 480)))
        elapsed = time.perf_counter() - start
        landmark_map = result.landmark_map
        scale, rotation, errors = similarity_alignment(np.asarray(landmark_map.points),
                                                       sequence.points[landmark_map.ids.astype(int)])
        d2 = np.array([e @ np.linalg.solve(scale**2 * rotation @ c @ rotation.T, e)
                       for e, c in zip(errors, landmark_map.covariances)])
        limit = chi_square_quantile(1 - 1e-3 / len(d2), 3)
        sigmas = np.sqrt(np.linalg.eigvalsh(np.asarray(landmark_map.covariances) * scale**2)[:, -1])
        error = np.linalg.norm(errors, axis=1)
        out.append(f'| {len(result.trajectory)} of {result.frames} | {len(result.grown.keyframes)} | {len(landmark_map)} of '
                   f'{len(sequence.points)} | {np.median(error):.3f} | {error.max():.3f} | {np.median(sigmas):.3f} | '
                   f'{d2.max():.2f} | {limit:.1f} | {int(np.sum(d2 > limit))} | {elapsed:.0f} |')
        print(out[-1], flush=True)
        rows.append(dict(posed=len(result.trajectory), frames=result.frames, outside=int(np.sum(d2 > limit)),
                         seconds=elapsed, landmarks=len(landmark_map)))
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--trials', type=int, default=20)
    parser.add_argument('--out', type=Path, default=REPO / 'bench' / 'mapping.md')
    args = parser.parse_args()
    start = time.time()
    body: list[str] = []
    results = run(args.trials, body)
    sweep = exact_sweep(args.trials, body)
    scan = object_scan(body)
    summary = ['## Summary against the targets (issue 24)\n', '| target | measured |', '|---|---|']
    exact = results[('general', 0.0, 'zero skew alone')]
    summary.append(f"| noise-free general motion, zero skew alone: 100 % recovered | {exact['recovered']} of "
                   f"{exact['trials']}, median error {100 * exact['median']:.1g} % |")
    summary.append('| noise-free general motion, 10-30 views, 20-200 points: 100 % recovered to 1e-6 | '
                   + ', '.join(f"{v} views x {p} points {r['recovered']} of {r['trials']}" for (v, p), r in sweep.items()) + ' |')
    for sigma in (0.5, 1.0):
        rows = [results[(m, sigma, 'with priors')] for m in MOTIONS]
        recovered = sum(r['recovered'] for r in rows)
        total = sum(r['trials'] for r in rows)
        wrong = sum(r['wrong'] for r in rows)
        ratios = ', '.join(f"{r['ratio']:.2f}x" for r in rows)
        scales = ', '.join(f"{100 * r['scale']:.2g} %" for r in rows)
        summary.append(f'| {sigma} px, every motion, with priors: >= 95 % recovered, none wrong | {recovered} of {total} '
                       f'({100 * recovered / total:.0f} %), {wrong} wrong |')
        summary.append(f'| {sigma} px, with priors: median error within 1.2x the reference adjustment | {ratios} '
                       f'({", ".join(MOTIONS)}) |')
        summary.append(f'| {sigma} px, with priors and a known distance: scale within 2 % | largest {scales} |')
    for row in scan:
        summary.append(f"| a {row['frames']}-frame bag, tracks coming and going: mapped in under 5 min, every landmark "
                       f"within its covariance (0.1 % family-wise) | {row['seconds']:.0f} s, {row['outside']} of "
                       f"{row['landmarks']} outside; {row['posed']} of {row['frames']} frames posed |")
    header = [f'# Mapping benchmark (Sec. 6.2 on recorded motions)\n\nMade by `bench/mapping.py --trials {args.trials}`; '
              'see its docstring for the scenes and methods. Errors: the median over all points of all returned trials '
              'after a similarity alignment, relative to the scene. The reference is the same model started at the truth.\n']
    text = '\n'.join(header + summary + ['', '## Every row\n'] + body) + \
        f'\n\nTotal run time {time.time() - start:.0f} s on {__import__("os").cpu_count()} cores.\n'
    args.out.write_text(text)
    print('\n'.join(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
