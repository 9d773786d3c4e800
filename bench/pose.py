"""Benchmark: camera pose with unknown intrinsics, side by side with established tools.

    make bench            # or: .venv/bin/python bench/pose.py [--trials N] [--out bench/pose.md]
    .venv/bin/python bench/pose.py --speed    # only the speed table (bench/pose_speed.md), ~1 minute

Same data for every method in one run. Synthetic cells: n landmarks in a 4 m
box 6-10 m ahead, sigma px Gaussian noise, intrinsics drawn per trial (fx
500-1200, aspect fy/fx 0.9-1.1, principal point +-40 px off centre, 640x480).
The same draws are then repeated with square pixels (fy = fx), where methods
that assume square pixels (ici 'f u0 v0', ici 'f', PoseLib p4pf, pycolmap) are
correctly specified. Real: every view of the VGG sets, against the ground truth
from decomposing their P.

Methods
* ici (fx fy u0 v0) / (f u0 v0) / (f, true pp): ici_localizer.estimate_pose.
* paper's literal residuals: the same LM on J_12j, K_12j (the first two
  landmarks as base pair) without covariance weighting, Eqs. 38-39.
* OpenCV solvePnP SQPNP with the true K (an oracle) and with a stale K
  (focal x 1.2, principal point at the image centre).
* DLT + RQ: the linear camera, decomposed (n >= 6).
* ML resection: Levenberg-Marquardt on the reprojection error over pose and
  fx, fy, u0, v0, started at the truth (an oracle start, so it finds the
  maximum-likelihood optimum, which reaches the Cramer-Rao bound here).
* PoseLib p4pf (true pp): the minimal 4-point pose+focal solver, best of up
  to 20 random 4-point samples by reprojection error on all points.
* pycolmap estimate_and_refine_absolute_pose (SIMPLE_PINHOLE, true pp,
  estimate_focal_length and refine_focal_length; RANSAC max error 4 sigma + 1 px).

Metrics: rotation error median / p90 (deg), camera-centre error median (% of
the distance to the landmarks' centroid), focal error median (% of fx),
failures (no answer: an error raised or no solution returned), median
microseconds per solve. Medians are over every answer, however far off.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests' / 'helpers'))

from localizer_problems import Problem, random_problem  # noqa: E402

from ici_geometry import Intrinsics, NoSolution, project, rotation_angle_deg  # noqa: E402
from ici_localizer import estimate_pose  # noqa: E402
from ici_localizer.dlt import dlt_pose  # noqa: E402
from ici_localizer.intrinsics import intrinsics_model  # noqa: E402
from ici_localizer.motion import GeneralMotion  # noqa: E402
from ici_localizer.pose import _fit_invariants, _fit_reprojection  # noqa: E402

try:
    import poselib
    import pycolmap
except ImportError:  # the bench extra is missing: main() refuses; the report uses the other methods
    poselib = pycolmap = None

Answer = tuple[np.ndarray, np.ndarray, float]  # R, t, fx


@dataclass(frozen=True)
class Case:
    problem: Problem
    sigma: float


def ici(option: str) -> Callable[[Case], Answer]:
    def solve(case: Case) -> Answer:
        p = case.problem
        pp = (p.intrinsics.u0, p.intrinsics.v0) if option == 'f' else None
        e = estimate_pose(p.world, p.pixels, unknown_intrinsics=option, principal_point=pp)
        return e.R, e.t, e.fx
    return solve


def ici_literal(case: Case) -> Answer:
    """The paper's literal residuals: base pair = the first two landmarks, unweighted; same start as ici."""
    p = case.problem
    model = GeneralMotion()
    if len(p.world) >= 6:
        _, R, t = dlt_pose(p.world, p.pixels)
    else:
        e = estimate_pose(p.world, p.pixels)
        R, t = e.R, e.t
    fit = _fit_invariants(model, model.state_from_pose(R, t), p.world, p.pixels, literal=True)
    c, _ = model.normalized_coordinates(fit.state, p.world)
    k = intrinsics_model('fx fy u0 v0', None).fit(c[: len(p.world)], c[len(p.world):], p.pixels)
    return fit.state.R, fit.state.t, float(k[0])


def opencv(stale: bool) -> Callable[[Case], Answer]:
    def solve(case: Case) -> Answer:
        p = case.problem
        K = p.intrinsics.K.copy()
        if stale:
            K = np.array([[1.2 * K[0, 0], 0, 319.5], [0, 1.2 * K[1, 1], 239.5], [0, 0, 1.0]])
        ok, rvec, tvec = cv2.solvePnP(p.world, p.pixels, K, None, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            raise ValueError('solvePnP failed')
        return cv2.Rodrigues(rvec)[0], tvec.ravel(), K[0, 0]
    return solve


def dlt(case: Case) -> Answer:
    K, R, t = dlt_pose(case.problem.world, case.problem.pixels)
    return R, t, K[0, 0]


def ml_resection(case: Case) -> Answer:
    p = case.problem
    model, intrinsics = GeneralMotion(), intrinsics_model('fx fy u0 v0', None)
    k0 = np.array([p.intrinsics.fx, p.intrinsics.fy, p.intrinsics.u0, p.intrinsics.v0])
    fit = _fit_reprojection(model, intrinsics, model.state_from_pose(p.R, p.t), k0, p.world, p.pixels)
    camera, k = fit.state
    return camera.R, camera.t, float(k[0])


def p4pf(case: Case, rng=np.random.default_rng(7)) -> Answer:
    p = case.problem
    pp = np.array([p.intrinsics.u0, p.intrinsics.v0])
    centred = p.pixels - pp
    n, best = len(p.world), None
    samples = [np.arange(4)] if n == 4 else [rng.choice(n, 4, replace=False) for _ in range(20)]
    for sample in samples:
        poses, focals = poselib.p4pf(centred[sample], p.world[sample], True)
        for pose, f in zip(poses, focals):
            K = Intrinsics(f, f, pp[0], pp[1]).K
            projected, depth = project(K, pose.R, pose.t, p.world)
            if np.any(depth <= 0):
                continue
            error = float(np.sum((projected - p.pixels) ** 2))
            if best is None or error < best[0]:
                best = (error, pose.R, np.asarray(pose.t), f)
    if best is None:
        raise ValueError('p4pf: no solution')
    return best[1], best[2], best[3]


def colmap(case: Case) -> Answer:
    p = case.problem
    camera = pycolmap.Camera(model='SIMPLE_PINHOLE', width=640, height=480,
                             params=[1.2 * p.intrinsics.fx, p.intrinsics.u0, p.intrinsics.v0])
    estimation = pycolmap.AbsolutePoseEstimationOptions()
    estimation.estimate_focal_length = True
    estimation.ransac.max_error = 4 * case.sigma + 1.0
    refinement = pycolmap.AbsolutePoseRefinementOptions()
    refinement.refine_focal_length = True
    result = pycolmap.estimate_and_refine_absolute_pose(p.pixels, p.world, camera, estimation, refinement)
    if result is None:
        raise ValueError('pycolmap: no solution')
    pose = result['cam_from_world']
    return pose.rotation.matrix(), np.asarray(pose.translation), float(camera.params[0])


METHODS: dict[str, tuple[Callable[[Case], Answer], int]] = {  # name: (solver, minimum n)
    'ici (fx fy u0 v0)': (ici('fx fy u0 v0'), 5),
    "paper's literal residuals (fixed base pair, unweighted)": (ici_literal, 5),
    'ici (f u0 v0)': (ici('f u0 v0'), 5),
    'ici (f, true pp)': (ici('f'), 4),
    'OpenCV SQPNP, true K (oracle)': (opencv(False), 4),
    'OpenCV SQPNP, stale K': (opencv(True), 4),
    'DLT + RQ': (dlt, 6),
    'ML resection (oracle start)': (ml_resection, 5),
    'PoseLib p4pf (true pp)': (p4pf, 4),
    'pycolmap abs. pose + focal (true pp)': (colmap, 4),
}


def evaluate(method: Callable[[Case], Answer], case: Case) -> tuple[float, float, float, float] | None:
    p = case.problem
    start = time.perf_counter()
    try:
        R, t, fx = method(case)
    except (ValueError, np.linalg.LinAlgError, cv2.error):
        return None
    elapsed = (time.perf_counter() - start) * 1e6
    center, true_center = -R.T @ t, -p.R.T @ p.t
    distance = np.linalg.norm(true_center - p.world.mean(axis=0))
    return (rotation_angle_deg(R, p.R), 100 * np.linalg.norm(center - true_center) / distance,
            100 * abs(fx - p.intrinsics.fx) / p.intrinsics.fx, elapsed)


def summarize(rows: list[tuple[float, float, float, float] | None]) -> str:
    ok = [r for r in rows if r is not None and np.isfinite(r[0])]
    failures = len(rows) - len(ok)
    if not ok:
        return f'| - | - | - | - | {failures} | - |'
    a = np.array(ok)
    return (f'| {np.median(a[:, 0]):.3f} | {np.percentile(a[:, 0], 90):.3f} | {np.median(a[:, 1]):.3f} '
            f'| {np.median(a[:, 2]):.2f} | {failures} | {np.median(a[:, 3]):.0f} |')


HEADER = '| method | rot med (deg) | rot p90 (deg) | centre med (%) | focal med (%) | failures | us/solve |\n|---|---|---|---|---|---|---|'


def synthetic(trials: int, square: bool, out: list[str]) -> dict:
    medians = {}
    for n in (5, 6, 10, 20, 50):
        for sigma in (0.0, 0.5, 1.0, 2.5):
            rng = np.random.default_rng(1000 * n + int(10 * sigma))
            cases = []
            for _ in range(trials):
                p = random_problem(rng, n, sigma=sigma)
                if square:  # the same draw with fy = fx, pixels re-projected with the same noise
                    noise = p.pixels - p.true_pixels
                    k = Intrinsics(p.intrinsics.fx, p.intrinsics.fx, p.intrinsics.u0, p.intrinsics.v0)
                    true_pixels, _ = project(k.K, p.R, p.t, p.world)
                    p = Problem(k, p.R, p.t, p.world, true_pixels + noise, true_pixels)
                cases.append(Case(p, sigma))
            out.append(f'\n### n = {n}, sigma = {sigma} px ({trials} trials)\n\n{HEADER}')
            for name, (method, minimum) in METHODS.items():
                if n < minimum:
                    continue
                rows = [evaluate(method, case) for case in cases]
                out.append(f'| {name} ' + summarize(rows))
                good = [r[0] for r in rows if r is not None]
                medians[(name, n, sigma)] = (float(np.median(good)) if good else np.nan,
                                             float(np.median([r[3] for r in rows if r is not None])) if good else np.nan)
            print(f'  {"square" if square else "aspect"} n={n} sigma={sigma} done', file=sys.stderr)
    return medians


def outliers(trials: int, out: list[str]) -> tuple[float, float]:
    rng = np.random.default_rng(99)
    clean, robust, oracle = [], [], []
    for _ in range(trials):
        p = random_problem(rng, 50, sigma=1.0)
        corrupted = p.pixels.copy()
        bad = rng.choice(50, 15, replace=False)
        corrupted[bad] = rng.uniform([0, 0], [640, 480], (15, 2))
        good = np.setdiff1d(np.arange(50), bad)
        clean.append(rotation_angle_deg(estimate_pose(p.world, p.pixels).R, p.R))
        # RANSAC draws from its own seed: with the scenes' generator, how many numbers it consumed would
        # change every later scene (and the medians) whenever the sampler changes
        robust.append(rotation_angle_deg(estimate_pose(p.world, corrupted, ransac_threshold_px=4.0, rng=len(robust)).R, p.R))
        oracle.append(rotation_angle_deg(estimate_pose(p.world[good], p.pixels[good]).R, p.R))
    ratio = float(np.median(robust) / np.median(clean))
    out.append(f'\n## 30% gross outliers (n = 50, sigma = 1 px, {trials} trials)\n\n'
               f'| ici (fx fy u0 v0) | rot med (deg) | vs no outliers |\n|---|---|---|\n'
               f'| no outliers (50 clean landmarks) | {np.median(clean):.3f} | 1.00x |\n'
               f'| 15 of 50 replaced by uniform outliers, RANSAC 4 px | {np.median(robust):.3f} | {ratio:.2f}x |\n'
               f'| the 35 clean landmarks alone (an oracle that knows the outliers) | {np.median(oracle):.3f} '
               f'| {np.median(oracle) / np.median(clean):.2f}x |\n\n'
               'Losing 15 of 50 landmarks costs sqrt(50/35) = 1.20x by itself; the oracle row measures that '
               'information loss, the RANSAC row what outlier rejection adds to it.')
    return float(np.median(clean)), ratio


def real_data(out: list[str]) -> dict:
    from ici_msgs_shim.vgg import load_vgg_set, vgg_frames

    shared = REPO.parent / 'shared' / 'data'
    results = {}
    out.append('\n## Real VGG views (ground truth from the given P)\n\n' + HEADER.replace('| method', '| set / method'))
    for name in ('model_house', 'merton1', 'wadham'):
        if not (shared / name).is_dir():
            out.append(f'| {name}: data not found at {shared} | | | | | | |')
            continue
        data = load_vgg_set(shared / name)
        cases = []
        for frame in vgg_frames(data):
            world = data.points[frame.ids.astype(int)]
            cases.append(Case(Problem(frame.intrinsics, frame.R, frame.t, world, frame.pixels, frame.true_pixels), 0.5))
        for method_name, (method, _) in METHODS.items():
            rows = [evaluate(method, case) for case in cases]
            out.append(f'| {name} ({len(cases)} views): {method_name} ' + summarize(rows))
            good = [r[0] for r in rows if r is not None]
            results[(name, method_name)] = float(np.median(good)) if good else np.nan
    return results


# ---------------------------------------------------------------- speed (issue 10's targets)


def _machine() -> str:
    model = next((line.split(':', 1)[1].strip() for line in Path('/proc/cpuinfo').read_text().splitlines()
                  if line.startswith('model name')), 'unknown CPU') if Path('/proc/cpuinfo').exists() else 'unknown CPU'
    return f'{model}, {os.cpu_count()} cores, load average {" / ".join(f"{x:.2f}" for x in os.getloadavg())}'


def _timed(function, *args, **kwargs):
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return result, (time.perf_counter() - start) * 1e6


def _kernel_times() -> tuple[float, float, float]:
    """(import numba s, compile s with an empty cache, load s from that cache), each in a fresh process."""
    import subprocess
    import tempfile

    probe = ('import time; t = time.perf_counter(); import numba; i = time.perf_counter() - t; '
             'from ici_localizer.compiled import warm_up; w = warm_up(); print(i, sum(w.values()))')
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, 'NUMBA_CACHE_DIR': cache}
        first = subprocess.run([sys.executable, '-c', probe], env=env, capture_output=True, text=True, check=True).stdout.split()
        second = subprocess.run([sys.executable, '-c', probe], env=env, capture_output=True, text=True, check=True).stdout.split()
    return float(second[0]), float(first[1]), float(second[1])


def speed(trials: int, out: list[str]) -> list[str]:
    """Per scene, alternating: ici compiled, ici Python path, OpenCV with the true K. Returns summary rows."""
    from ici_localizer.compiled import compiled_path_available, warm_up

    if not compiled_path_available():
        sys.exit('bench/pose.py --speed needs numba (requirements/runtime.txt)')
    warm_up()
    summary = []
    out.append(f'\n## Speed (issue 10), {trials} scenes per row, methods alternating per scene\n\nMachine: {_machine()}.\n')
    out.append('| problem | ici compiled (us, median) | ici Python path (us) | OpenCV (us) | ratio compiled / OpenCV | '
               'ici rot med (deg) | ML rot med (deg) | ici / ML |\n|---|---|---|---|---|---|---|---|')
    for n, limit in ((10, 1.0), (50, 1.5)):  # issue 25's targets (issue 10's were 1.5x and 2.0x)
        rng = np.random.default_rng(77 + n)
        fast, slow, cv, ici_err, ml_err, agree = [], [], [], [], [], []
        problems = [random_problem(rng, n, sigma=1.0) for _ in range(trials)]
        estimates = []
        for p in problems:  # timing: ici and OpenCV alternate, nothing else in between
            e, t_fast = _timed(estimate_pose, p.world, p.pixels, compiled=True)
            _, t_cv = _timed(cv2.solvePnP, p.world, p.pixels, p.intrinsics.K, None, flags=cv2.SOLVEPNP_SQPNP)
            fast.append(t_fast)
            cv.append(t_cv)
            estimates.append(e)
        for trial, (p, e) in enumerate(zip(problems, estimates)):  # then the Python path and the accuracy
            if trial % 4 == 0:  # the Python path is slow: every fourth scene
                e_slow, t_slow = _timed(estimate_pose, p.world, p.pixels, compiled=False)
                slow.append(t_slow)
                agree.append(max(np.abs(e.R - e_slow.R).max(), abs(e.fx - e_slow.fx) / e_slow.fx))
            ici_err.append(rotation_angle_deg(e.R, p.R))
            ml_err.append(rotation_angle_deg(ml_resection(Case(p, 1.0))[0], p.R))
        ratio = np.median(fast) / np.median(cv)
        accuracy = np.median(ici_err) / np.median(ml_err)
        out.append(f'| general solve, n = {n}, sigma 1 px (OpenCV: SQPNP, true K) | {np.median(fast):.0f} '
                   f'| {np.median(slow):.0f} | {np.median(cv):.0f} | {ratio:.2f}x | {np.median(ici_err):.3f} '
                   f'| {np.median(ml_err):.3f} | {accuracy:.3f}x |')
        summary.append(f'| general solve n = {n}: at most {limit}x SQPNP (true K) | {ratio:.2f}x ({np.median(fast):.0f} vs '
                       f'{np.median(cv):.0f} us; Python path {np.median(slow):.0f} us); compiled = Python to {max(agree):.0e} |')
        summary.append(f'| general solve n = {n}: accuracy within 1.05x of ML | {accuracy:.3f}x |')

    rng = np.random.default_rng(5)
    fast, slow, cv, same, samples = [], [], [], [], []
    for trial in range(trials):
        p = random_problem(rng, 50, sigma=1.0)
        pixels = p.pixels.copy()
        bad = rng.choice(50, 15, replace=False)
        pixels[bad] = rng.uniform([0, 0], [640, 480], (15, 2))
        e, t_fast = _timed(estimate_pose, p.world, pixels, ransac_threshold_px=3.0, rng=trial, compiled=True)
        _, t_cv = _timed(cv2.solvePnPRansac, p.world, pixels, p.intrinsics.K, None, reprojectionError=3.0)
        fast.append(t_fast)
        cv.append(t_cv)
        samples.append(e.ransac.iterations)
        if trial % 4 == 0:
            e_slow, t_slow = _timed(estimate_pose, p.world, pixels, ransac_threshold_px=3.0, rng=trial, compiled=False)
            slow.append(t_slow)
            same.append(bool(np.array_equal(e.inliers, e_slow.inliers)))
    ratio = np.median(fast) / np.median(cv)
    out.append(f'| RANSAC, n = 50, 30% outliers, 3 px (OpenCV: solvePnPRansac, true K) | {np.median(fast):.0f} | '
               f'{np.median(slow):.0f} | {np.median(cv):.0f} | {ratio:.2f}x | | | |')
    summary.append(f'| RANSAC n = 50, 30% outliers: at most 1x solvePnPRansac (true K), same inlier sets as the Python '
                   f'path | {ratio:.2f}x ({np.median(fast):.0f} vs {np.median(cv):.0f} us, median {np.median(samples):.0f} '
                   f'samples); same inliers in {100 * np.mean(same):.0f}% of {len(same)} scenes |')

    # tracking: a smooth sequence (the camera drifts 1 cm and 0.1 deg per frame), the previous pose as the prior
    rng = np.random.default_rng(6)
    p = random_problem(rng, 50, sigma=0.0)
    tracked, sampled, prior, held = [], [], None, 0
    from ici_geometry import rotation_from_rotvec

    R, t = p.R, p.t
    for frame in range(trials):
        R = rotation_from_rotvec(rng.normal(0, 0.001, 3)) @ R
        t = t + rng.normal(0, 0.01, 3)
        pixels, _ = project(p.intrinsics.K, R, t, p.world)
        pixels = pixels + rng.normal(0, 1.0, pixels.shape)
        pixels[rng.choice(50, 10, replace=False)] = rng.uniform([0, 0], [640, 480], (10, 2))
        e, t_tracked = _timed(estimate_pose, p.world, pixels, ransac_threshold_px=3.0, rng=frame, prior=prior)
        _, t_sampled = _timed(estimate_pose, p.world, pixels, ransac_threshold_px=3.0, rng=frame)
        held += e.ransac.iterations == 0
        prior = e
        tracked.append(t_tracked)
        sampled.append(t_sampled)
    out.append(f'| tracking: smooth sequence, n = 50, 20% outliers, previous pose as prior | {np.median(tracked):.0f} | | | '
               f'without the prior {np.median(sampled):.0f} us; the prior held in {held} of {trials} frames | | | |')
    summary.append(f'| tracking (node): a smooth sequence costs little more than one refinement | {np.median(tracked):.0f} us '
                   f'with the prior vs {np.median(sampled):.0f} us sampling (prior held {held}/{trials}) |')

    summary += _focal_ransac(trials, out)
    imported, compiled, loaded = _kernel_times()
    out.append(f'\nKernels: importing numba {imported:.2f} s; compiling every kernel into an empty cache {compiled:.1f} s '
               f'(once, at `make` set-up); loading them from the cache {loaded:.2f} s (each node start, before it subscribes).')
    return summary


def _focal_ransac(trials: int, out: list[str]) -> list[str]:
    """'f' with the true principal point inside one RANSAC loop (ici_geometry.ransac), three minimal solvers.

    Same loop, same scoring and local optimisation, same generator seeds; only the
    hypotheses differ: ici's P4Pf compiled (what estimate_pose uses) and in Python (its
    oracle), PoseLib's p4pf (C++, through its binding), and the 5-point zero-skew solver
    that 'f' sampled before P4Pf existed. Per scene the solvers alternate.
    """
    from ici_geometry.ransac import RansacOptions, ransac
    from ici_localizer.minimal import CameraSolution, solve_p5_zero_skew
    from ici_localizer.compiled import solve_p4pf_fast
    from ici_localizer.p4pf import solve_p4pf
    from ici_localizer.pose import PoseRansacEstimator

    class CompiledFocal(PoseRansacEstimator):
        def __init__(self, *args):
            super().__init__(*args, compiled=True)

    class PoseLibFocal(PoseRansacEstimator):
        def _focal(self, world, pixels):
            pp = np.array(self.intrinsics.principal_point)
            poses, focals = poselib.p4pf(pixels - pp, world, True)
            return [CameraSolution(pose.R, np.asarray(pose.t), Intrinsics(f, f, pp[0], pp[1])) for pose, f in zip(poses, focals)]

    class FivePoint(PoseRansacEstimator):
        def __init__(self, *args):
            super().__init__(*args)
            self.sample_size, self._solver = 5, solve_p5_zero_skew

    kinds = {'ici P4Pf (compiled)': CompiledFocal, 'ici P4Pf (Python)': PoseRansacEstimator, 'PoseLib p4pf (C++)': PoseLibFocal,
             '5-point zero-skew': FivePoint}
    times = {name: [] for name in kinds}
    errors = {name: [] for name in kinds}
    samples = {name: [] for name in kinds}
    failures = {name: 0 for name in kinds}
    solver_times = {name: [] for name in kinds}
    rng = np.random.default_rng(8)
    options = RansacOptions(threshold=3.0)
    model = GeneralMotion()
    for trial in range(trials):
        p = random_problem(rng, 50, sigma=1.0, square=True)
        pixels = p.pixels.copy()
        pixels[rng.choice(50, 15, replace=False)] = rng.uniform([0, 0], [640, 480], (15, 2))
        pp = (p.intrinsics.u0, p.intrinsics.v0)
        intrinsics = intrinsics_model('f', pp)
        for name, kind in kinds.items():
            if kind is FivePoint and trial % 10:  # it often runs to the 5000-sample cap: every tenth scene
                continue
            estimator = kind(model, intrinsics, p.world, pixels)
            start = time.perf_counter()
            try:
                found = ransac(estimator, options, np.random.default_rng(trial))
            except NoSolution:  # no sample's hypothesis explained more than a sample
                failures[name] += 1
                times[name].append(time.perf_counter() - start)
                continue
            times[name].append(time.perf_counter() - start)
            samples[name].append(found.stats.iterations)
            errors[name].append(rotation_angle_deg(found.model.camera.R, p.R))
        sample = rng.choice(50, 5, replace=False)
        _, t_compiled = _timed(solve_p4pf_fast, p.world[sample[:4]], p.pixels[sample[:4]], pp)
        _, t_ici = _timed(solve_p4pf, p.world[sample[:4]], p.pixels[sample[:4]], pp)
        _, t_poselib = _timed(poselib.p4pf, p.pixels[sample[:4]] - pp, p.world[sample[:4]], True)
        _, t_five = _timed(solve_p5_zero_skew, p.world[sample], p.pixels[sample])
        solver_times['ici P4Pf (compiled)'].append(t_compiled)
        solver_times['ici P4Pf (Python)'].append(t_ici)
        solver_times['PoseLib p4pf (C++)'].append(t_poselib)
        solver_times['5-point zero-skew'].append(t_five)
    out.append(f"\n## 'f' (true principal point) in a RANSAC loop, n = 50, 30% outliers, {trials} scenes\n\n"
               'One loop (`ici_geometry.ransac`: MSAC, local optimisation, the same seeds), three minimal solvers; '
               'the rotation error is that of the loop\'s best model after its local optimisation.\n')
    out.append('| minimal solver | sample | solver alone (us) | RANSAC (us, median) | samples (median) | rot med (deg) | '
               'no consensus |\n|---|---|---|---|---|---|---|')
    for name in kinds:
        size = 5 if name.startswith('5') else 4
        found_any = bool(errors[name])
        out.append(f'| {name} | {size} | {np.median(solver_times[name]):.0f} | {1e6 * np.median(times[name]):.0f} | '
                   f'{np.median(samples[name]) if found_any else float("nan"):.0f} | '
                   f'{np.median(errors[name]) if found_any else float("nan"):.3f} | {failures[name]} of {len(times[name])} |')
    ours, theirs = 1e6 * np.median(times['ici P4Pf (compiled)']), 1e6 * np.median(times['PoseLib p4pf (C++)'])
    python = 1e6 * np.median(times['ici P4Pf (Python)'])
    solves = (f"{np.median(solver_times['ici P4Pf (compiled)']):.0f} vs {np.median(solver_times['PoseLib p4pf (C++)']):.0f} us "
              f"per minimal solve; the Python P4Pf {python:.0f} us in the loop, "
              f"{np.median(solver_times['ici P4Pf (Python)']):.0f} us per solve")
    verdict = 'met' if ours <= theirs else 'not met'
    return [f"| 'f', true pp: at most 1x p4pf in the same RANSAC loop | {verdict}: {ours / theirs:.2f}x ({ours:.0f} vs "
            f"{theirs:.0f} us; {solves}) |"]


def main() -> int:
    if poselib is None or pycolmap is None:
        sys.exit('bench/pose.py needs the benchmark extra: make bench (pip install -r requirements/bench.txt)')
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--trials', type=int, default=200)
    parser.add_argument('--out', type=Path, default=REPO / 'bench' / 'pose.md')
    parser.add_argument('--speed', action='store_true', help='only the speed table, written to bench/pose_speed.md')
    parser.add_argument('--speed-trials', type=int, default=300)
    args = parser.parse_args()
    speed_out = [f'# Pose speed\n\nMade by `bench/pose.py --speed` (also part of `make bench`), {args.speed_trials} scenes per row.\n']
    speed_summary = ['## Summary against the targets\n', '| target | measured |\n|---|---|']
    speed_summary += speed(args.speed_trials, speed_out)
    speed_text = '\n'.join(speed_out[:1] + speed_summary + speed_out[1:]) + '\n'
    (REPO / 'bench' / 'pose_speed.md').write_text(speed_text)
    print(speed_text)
    if args.speed:
        return 0
    out = [f'# Pose benchmark\n\nMade by `make bench` (`bench/pose.py --trials {args.trials}`); see the docstring for the methods.\n'
           f'Machine: {np.__version__=}, opencv {cv2.__version__}, poselib {poselib.__version__}, pycolmap {pycolmap.__version__}.\n']
    start = time.time()
    summary: list[str] = []
    out.append('## Synthetic, aspect 0.9-1.1 (the four-unknown case; square-pixel methods are misspecified)')
    aspect = synthetic(args.trials, False, out)
    out.append('\n## Synthetic, the same draws with square pixels (fy = fx)')
    square = synthetic(args.trials, True, out)
    clean, ratio = outliers(args.trials, out)
    real = real_data(out)

    ml = 'ML resection (oracle start)'
    summary.append('## Summary against the targets\n')
    summary.append('| target | measured |\n|---|---|')
    for sigma in (0.5, 1.0, 2.5):
        ratios = [aspect[('ici (fx fy u0 v0)', n, sigma)][0] / aspect[(ml, n, sigma)][0] for n in (10, 20, 50)]
        summary.append(f'| rot med within 1.05x of ML at n >= 10, sigma {sigma} | {", ".join(f"{r:.2f}x" for r in ratios)} (n = 10, 20, 50) |')
    literal = "paper's literal residuals (fixed base pair, unweighted)"
    for sigma in (0.5, 1.0, 2.5):
        ratios = [aspect[(literal, n, sigma)][0] / aspect[('ici (fx fy u0 v0)', n, sigma)][0] for n in (10, 20, 50)]
        summary.append(f'| (design check) literal paper residuals vs ici, sigma {sigma} | {", ".join(f"{r:.2f}x" for r in ratios)} worse (n = 10, 20, 50) |')
    for name in ('model_house', 'merton1', 'wadham'):
        if (name, ml) in real:
            summary.append(f'| real {name}: within 1.1x of ML | {real[(name, "ici (fx fy u0 v0)")] / real[(name, ml)]:.2f}x |')
    for sigma in (0.5, 1.0, 2.5):
        ours = [square[('ici (f, true pp)', n, sigma)][0] for n in (10, 20, 50)]
        theirs = [square[('PoseLib p4pf (true pp)', n, sigma)][0] for n in (10, 20, 50)]
        summary.append(f'| f only, true pp: no worse than p4pf, sigma {sigma} | ici {", ".join(f"{x:.3f}" for x in ours)} vs p4pf {", ".join(f"{x:.3f}" for x in theirs)} deg (n = 10, 20, 50) |')
    summary.append(f'| 30% outliers cost at most 1.2x | {ratio:.2f}x (the information limit, losing 15 of 50 points, is 1.20x) |')
    t_ici, t_colmap = aspect[('ici (fx fy u0 v0)', 10, 1.0)][1], aspect[('pycolmap abs. pose + focal (true pp)', 10, 1.0)][1]
    summary.append(f'| general solve at n = 10 at most 250 us | {t_ici:.0f} us (pycolmap {t_colmap:.0f} us, ML LM {aspect[(ml, 10, 1.0)][1]:.0f} us) |')
    text = '\n'.join(out[:1] + summary + out[1:]) + f'\n\nTotal run time {time.time() - start:.0f} s.\n'
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
