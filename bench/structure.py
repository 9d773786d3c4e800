"""Benchmark: structure from known camera poses (Werman et al., Sec. 5.1), side by side with OpenCV.

    make bench-structure     # or: .venv/bin/python bench/structure.py [--trials N] [--out bench/structure.md]

Synthetic scenes (tests/helpers/structure_scenes.py): 12 points in a 4 m box seen
from N stations on a 60 degree arc at 8 m, each view with its own intrinsics
(fx 500-1200, aspect 0.9-1.1, principal point +-40 px), sigma px noise. Methods,
on the same noisy pixels:

* OpenCV triangulatePoints, true P (the oracle: it knows every K), on the first
  and last views (OpenCV triangulates from two);
* ici, K known: triangulate_known_motion with the true K of every view (N views);
* node case: every view's pose and K estimated by estimate_pose from 20 mapped
  landmarks of its own (same noise), then (a) DLT with those cameras and (b)
  triangulate_known_motion with those poses and K: what ici_localizer can do
  with the frames it has localized;
* ici, K unknown: triangulate_known_motion, poses known, intrinsics free per view;
* ML reference: scipy least_squares over every view's (fx, fy, u0, v0) and the
  points with the poses held fixed, started at the truth (an oracle start).

Metric: median point error (m) over all points of all trials, the share of trials
with every point within 0.5 m (12.5 % of the box), failures (an error raised), and
milliseconds per call. Real views: the VGG sets' own cameras as known poses,
against their published 3-D points (scene units).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests' / 'helpers'))

from structure_scenes import similarity_error, structure_scene  # noqa: E402

from ici_geometry import IciError, project  # noqa: E402
from ici_localizer import estimate_pose, triangulate_known_motion  # noqa: E402


def ml_reference(poses, observations, k0, X0) -> np.ndarray:  # noqa: N803
    """Joint least squares over per-view (fx, fy, u0, v0) and the points, poses fixed, from (k0, X0)."""
    ids = sorted(X0)
    index = {pid: i for i, pid in enumerate(ids)}
    rows = [(v, index[pid], np.asarray(uv, float)) for v, view in enumerate(observations) for pid, uv in view.items() if pid in index]
    views = np.array([r[0] for r in rows])
    points = np.array([r[1] for r in rows])
    pixels = np.array([r[2] for r in rows])
    Rs = np.array([R for R, _ in poses])  # noqa: N806
    ts = np.array([t for _, t in poses])
    n_views, n = len(poses), len(ids)

    def residuals(x):
        k = x[:4 * n_views].reshape(n_views, 4)
        X = x[4 * n_views:].reshape(n, 3)  # noqa: N806
        xc = np.einsum('oij,oj->oi', Rs[views], X[points]) + ts[views]
        a, b = xc[:, 0] / xc[:, 2], xc[:, 1] / xc[:, 2]
        kv = k[views]
        return np.concatenate([kv[:, 0] * a + kv[:, 2] - pixels[:, 0], kv[:, 1] * b + kv[:, 3] - pixels[:, 1]])

    sparsity = lil_matrix((2 * len(rows), 4 * n_views + 3 * n), dtype=int)
    for o, (v, i) in enumerate(zip(views, points)):
        for row in (o, o + len(rows)):
            sparsity[row, 4 * v:4 * v + 4] = 1
            sparsity[row, 4 * n_views + 3 * i:4 * n_views + 3 * i + 3] = 1
    x0 = np.concatenate([np.asarray(k0, float).ravel(), np.array([X0[pid] for pid in ids]).ravel()])
    if len(x0) <= 200:  # MINPACK's dense LM: fast on the synthetic scenes
        fit = least_squares(residuals, x0, method='lm', x_scale='jac', xtol=1e-10, ftol=1e-10)
    else:
        fit = least_squares(residuals, x0, jac_sparsity=sparsity, x_scale='jac', xtol=1e-10, ftol=1e-10)
    X = fit.x[4 * n_views:].reshape(n, 3)  # noqa: N806
    return {pid: X[index[pid]] for pid in ids}


def oracle_start_fit(poses, observations, frames, ids, points) -> dict:
    """The real sets' ML reference: ici's LM (equal to scipy's on the synthetic scenes) from the published points and K.

    scipy's least_squares, started there, stops in these sets' long flat valleys near its start
    (merton1: at 3 % from the published points, where the LM goes on to the minimum at 6.5 %,
    the same cost to 1e-12 as ici's from its own starts), so it is no reference here.
    """
    from ici_localizer.structure import StructureProblem, StructureState, _flatten, _validated_poses, fit_structure

    chosen = [{i: view[i] for i in ids if i in view} for view in observations]
    Rs, ts = _validated_poses(poses)  # noqa: N806
    order, obs = _flatten(chosen, 3, {})
    k = np.array([[f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.u0, f.intrinsics.v0, 0.0] for f in frames])
    fit = fit_structure(StructureProblem(Rs, ts, obs, estimate_k=True), StructureState(points[order], k))
    return {pid: fit.state.points[j] for j, pid in enumerate(order)}


def dlt(cameras, observations, ids) -> dict:
    """N-view homogeneous DLT with full projection matrices."""
    out = {}
    for pid in ids:
        rows = []
        for P, view in zip(cameras, observations):  # noqa: N806
            if pid in view:
                u, v = view[pid]
                rows += [u * P[2] - P[0], v * P[2] - P[1]]
        _, _, vt = np.linalg.svd(np.array(rows))
        out[pid] = vt[-1][:3] / vt[-1][3]
    return out


def localized_cameras(scene, rng, sigma):
    """Each view's (R, t, K) from estimate_pose on 20 landmarks of its own map (the node's frames)."""
    estimated = []
    for (R, t), K in zip(scene.poses, scene.intrinsics):  # noqa: N806
        centre = -R.T @ t
        world = []
        while len(world) < 20:  # landmarks 6-10 m ahead, inside the image
            local = np.array([rng.uniform(-2, 2), rng.uniform(-1.5, 1.5), rng.uniform(6, 10)])
            X = R.T @ (local - t)  # noqa: N806
            pixel, _ = project(K.K, R, t, X)
            if np.all((pixel >= 0) & (pixel < [640, 480])):
                world.append(X)
        world = np.array(world)
        pixels, _ = project(K.K, R, t, world)
        e = estimate_pose(world, pixels + rng.normal(0, sigma, pixels.shape))
        estimated.append((e.R, e.t, e.intrinsics.K))
        del centre
    return estimated


def synthetic(trials: int, out: list[str]) -> dict:
    results = {}
    out.append('## Synthetic: 12 points, stations on a 60 deg arc at 8 m, intrinsics varying per view\n')
    out.append('| views | sigma (px) | method | median error (m) | trials all within 0.5 m | failures | ms / call |\n|---|---|---|---|---|---|---|')
    for n_views in (3, 5, 8):
        for sigma in (0.5, 1.0, 2.0):
            rows: dict[str, list] = {}
            for trial in range(trials):
                rng = np.random.default_rng(1000 * n_views + 10 * int(sigma * 10) + trial)
                scene = structure_scene(rng, n_views=n_views, n_points=12, sigma=sigma)
                truth = scene.points
                cameras = localized_cameras(scene, rng, sigma)

                def run(name, function):
                    start = time.perf_counter()
                    try:
                        estimate = function()
                    except IciError:
                        rows.setdefault(name, []).append(None)
                        return
                    elapsed = time.perf_counter() - start
                    errors = [np.linalg.norm(estimate[i] - truth[i]) for i in truth if i in estimate]
                    rows.setdefault(name, []).append((errors, elapsed, len(errors) == len(truth)))

                P = [K.K @ np.column_stack([R, t]) for (R, t), K in zip(scene.poses, scene.intrinsics)]  # noqa: N806
                first, last = scene.observations[0], scene.observations[-1]

                def opencv():
                    ids = list(truth)
                    a = np.array([first[i] for i in ids]).T
                    b = np.array([last[i] for i in ids]).T
                    h = cv2.triangulatePoints(P[0], P[-1], a, b)
                    return {pid: h[:3, j] / h[3, j] for j, pid in enumerate(ids)}

                def positions(result):
                    return {i: landmark.position for i, landmark in result.items()}

                run('OpenCV triangulatePoints, true P (2 views)', opencv)
                run('ici, K known', lambda: positions(triangulate_known_motion(scene.poses, scene.observations, sigma_px=sigma,
                                                                               intrinsics=[K.K for K in scene.intrinsics])))
                run('node case: DLT, cameras localized per view', lambda: dlt([K @ np.column_stack([R, t]) for R, t, K in cameras],
                                                                              scene.observations, list(truth)))
                run('node case: ici with the localized poses and K', lambda: positions(triangulate_known_motion(
                    [(R, t) for R, t, _ in cameras], scene.observations, intrinsics=[K for _, _, K in cameras], sigma_px=sigma)))
                run('ici, K unknown (poses known)', lambda: positions(triangulate_known_motion(scene.poses, scene.observations, sigma_px=sigma)))
                run('ML reference, K unknown (truth start)', lambda: ml_reference(
                    scene.poses, scene.observations, [[K.fx, K.fy, K.u0, K.v0] for K in scene.intrinsics], truth))
            for name, entries in rows.items():
                answered = [e for e in entries if e is not None]
                errors = np.concatenate([e[0] for e in answered]) if answered else np.array([np.nan])
                median = float(np.median(errors))
                results[(n_views, sigma, name)] = median
                within = np.mean([max(e[0]) < 0.5 and e[2] for e in answered]) if answered else 0.0
                ms = 1e3 * np.median([e[1] for e in answered]) if answered else np.nan
                out.append(f'| {n_views} | {sigma} | {name} | {median:.4f} | {100 * within:.0f}% | '
                           f'{len(entries) - len(answered)} of {len(entries)} | {ms:.1f} |')
    return results


def real(out: list[str]) -> dict:
    from ici_msgs_shim.vgg import load_vgg_set, vgg_frames

    shared = REPO.parent / 'shared' / 'data'
    results = {}
    out.append('\n## Real views: the VGG sets\' cameras as known poses, against their published 3-D points\n')
    out.append('| set | views | method | points | median error (% of scene) | median squared Mahalanobis error | ms / call |\n'
               '|---|---|---|---|---|---|---|')
    for name in ('model_house', 'merton1', 'wadham'):
        if not (shared / name).is_dir():
            out.append(f'| {name} | | data not found at {shared} | | | | |')
            continue
        data = load_vgg_set(shared / name)
        frames = vgg_frames(data)
        poses = [(f.R, f.t) for f in frames]
        observations = [{int(i): p for i, p in zip(f.ids, f.pixels)} for f in frames]
        size = float(np.linalg.norm(data.points - data.points.mean(axis=0), axis=1).max())
        for label, kwargs in (('ici, K known', {'intrinsics': [f.intrinsics for f in frames]}), ('ici, K unknown', {})):
            start = time.perf_counter()
            result = triangulate_known_motion(poses, observations, **kwargs)
            elapsed = time.perf_counter() - start
            errors = np.array([result[i].position - data.points[i] for i in result])
            nees = [d @ np.linalg.solve(result[i].covariance, d) for i, d in zip(result, errors)]
            median = float(np.median(np.linalg.norm(errors, axis=1))) / size
            results[(name, label)] = median
            out.append(f'| {name} | {len(frames)} | {label} | {len(result)} of {len(data.points)} | {100 * median:.3f} | '
                       f'{np.median(nees):.2f} | {1e3 * elapsed:.0f} |')
            if label == 'ici, K unknown':
                ids = list(result)
                start = time.perf_counter()
                reference = oracle_start_fit(poses, observations, frames, ids, data.points)
                elapsed = time.perf_counter() - start
                error = float(np.median([np.linalg.norm(reference[i] - data.points[i]) for i in ids])) / size
                results[(name, 'ML reference')] = error
                out.append(f'| {name} | {len(frames)} | ML reference, K unknown (LM from the published points and K, the same '
                           f'points) | {len(ids)} | {100 * error:.3f} | | {1e3 * elapsed:.0f} |')
    return results


def pose_and_structure_rows(trials: int, out: list[str]) -> dict:
    """Sec. 6.2 from tracks alone, against the truth after a similarity alignment."""
    from ici_geometry import Degenerate, NoSolution
    from ici_localizer import pose_and_structure

    results = {}
    out.append('\n## Sec. 6.2: poses and structure from tracks alone (every intrinsic unknown), after a similarity alignment\n')
    out.append('Cameras anywhere within 60 deg of one side of the points at 7-11 m, rolled up to 30 deg, intrinsics varying per view; '
               'nothing starts from the truth. Error: the largest point error after the alignment, relative to the scene. With noise, '
               'errors of a few percent are the conditioning of every intrinsic free per view (compare the 12-30x above), not '
               'wrong answers; without noise anything but exact is wrong.\n')
    out.append('| views | points | sigma (px) | returned | within 1e-6 (sigma 0) or 2 % | refused: ambiguous or minimal | refused: other | '
               'median error (%) | s / call |\n|---|---|---|---|---|---|---|---|---|')
    for views, points, sigma, minimal in ((8, 6, 0.0, True), (10, 6, 0.0, False), (12, 10, 0.5, False), (12, 10, 1.0, False)):
        returned, good, ambiguous, other, errors, times = 0, 0, 0, 0, [], []
        for trial in range(trials):
            scene = structure_scene(np.random.default_rng(5000 + trial), n_views=views, n_points=points, sigma=sigma, general=True)
            start = time.perf_counter()
            try:
                result = pose_and_structure(scene.observations, rng=trial, allow_minimal=minimal, sigma_px=max(sigma, 0.5))
            except Degenerate:
                ambiguous += 1
                continue
            except (NoSolution, IciError):
                other += 1
                continue
            finally:
                times.append(time.perf_counter() - start)
            returned += 1
            ids = sorted(result.landmarks)
            error = similarity_error(np.array([result.landmarks[i].position for i in ids]), np.array([scene.points[i] for i in ids]))
            errors.append(error)
            good += error < (1e-6 if sigma == 0 else 0.02)
        results[(views, points, sigma)] = (returned, good, trials)
        out.append(f'| {views}{" (allow_minimal)" if minimal else ""} | {points} | {sigma} | {returned} of {trials} | {good} | '
                   f'{ambiguous} | {other} | {100 * np.median(errors) if errors else float("nan"):.2g} | {np.median(times):.1f} |')
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--trials', type=int, default=40)
    parser.add_argument('--out', type=Path, default=REPO / 'bench' / 'structure.md')
    args = parser.parse_args()
    start = time.time()
    out = [f'# Structure benchmark\n\nMade by `bench/structure.py --trials {args.trials}`; see its docstring for the methods. '
           f'numpy {np.__version__}, opencv {cv2.__version__}.\n']
    body: list[str] = []
    synthetic_results = synthetic(args.trials, body)
    real_results = real(body)
    sec62 = pose_and_structure_rows(max(args.trials // 2, 5), body)
    summary = ['## Summary against the targets\n', '| target | measured |\n|---|---|']
    for n_views in (3, 5, 8):
        ours = [synthetic_results[(n_views, s, 'ici, K unknown (poses known)')] / synthetic_results[(n_views, s, 'ML reference, K unknown (truth start)')]
                for s in (0.5, 1.0, 2.0)]
        summary.append(f'| K unknown, {n_views} views: within 1.1x of the ML reference | '
                       f'{", ".join(f"{r:.2f}x" for r in ours)} (sigma 0.5, 1, 2 px) |')
        oracle = [synthetic_results[(n_views, s, 'ici, K unknown (poses known)')] / synthetic_results[(n_views, s, 'ici, K known')]
                  for s in (0.5, 1.0, 2.0)]
        summary.append(f'| (how far) K unknown vs K known, {n_views} views | {", ".join(f"{r:.1f}x" for r in oracle)} worse |')
        node = [synthetic_results[(n_views, s, 'node case: ici with the localized poses and K')] / synthetic_results[(n_views, s, 'ici, K known')]
                for s in (0.5, 1.0, 2.0)]
        summary.append(f'| node case (localized poses and K), {n_views} views: within 1.1x of the oracle | '
                       f'{", ".join(f"{r:.2f}x" for r in node)} |')
    for name in ('model_house', 'merton1', 'wadham'):
        if (name, 'ML reference') in real_results:
            ratio = real_results[(name, 'ici, K unknown')] / real_results[(name, 'ML reference')]
            summary.append(f'| real {name}, K unknown: within 1.1x of the ML reference | {ratio:.2f}x |')
    for (views, points, sigma), (returned, good, trials) in sec62.items():
        within = 'exact (1e-6)' if sigma == 0 else 'within 2 % of the scene'
        summary.append(f'| Sec. 6.2, {views} views, {points} points, sigma {sigma}: recovered from no start, failures refused '
                       f'| {good} of {trials} {within}; {trials - returned} refused; {returned - good} returned '
                       f'{"wrong" if sigma == 0 else "with a larger error"} |')
    text = '\n'.join(out + summary + [''] + body) + f'\n\nMachine: {_machine()}. Total run time {time.time() - start:.0f} s.\n'
    args.out.write_text(text)
    print(text)
    return 0


def _machine() -> str:
    import os
    import platform

    return f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}'


if __name__ == '__main__':
    sys.exit(main())
