"""Pose through real lenses: ici's lens models beside OpenCV with and without D, on synthetic and real views.

``make bench-distortion`` (or ``bench/distortion.py [--frames N]``) prints and records bench/distortion.md:

1. **Synthetic** (Issue 21's setting): 640x480, f 500 px, 0.5 px noise, 20-200 landmarks 4-8 m ahead,
   plumb_bob k1 from -0.35 to +0.1 with k2 = 1.1 k1^2 (as real lenses pair them). Per lens and method:
   frames published, the median rotation error, and how many published poses lie beyond the chi^2(3)
   0.1 % limit (16.3) of their own covariance (the camera centre's d^2; for OpenCV, which reports no
   covariance, not applicable). ici runs ``localize_frame`` (the node's function) with ``distortion``
   auto (the default), none (a pinhole, refusing a frame a lens explains), estimate (k1, k2 always), and
   known (the true D held: the maximum-likelihood fit given the lens); OpenCV's ``solvePnP`` (SQPnP, then
   its Levenberg-Marquardt) is given the true K, with and without D; PoseLib (requirements/bench.txt, if
   installed) the true K and D (its OPENCV camera, LO-RANSAC and refinement), and its 1-D radial camera,
   which needs only the principal point (the rotation is compared). Three Cramer-Rao bounds of the
   rotation (``rotation_bound_deg`` at the true pose, 0.5 px; median over the frames) say what each
   knowledge allows: four intrinsics free with the true D (what ici known solves), k1 and k2 free too
   (ici estimate), and K and D known (OpenCV's and PoseLib's K and D columns). A lens changes what
   the frames see, so each lens is judged against its own bound, not against the pinhole row.
2. **Real** (``../shared/data/chessboard_right``: OpenCV's right-camera chessboard, a strongly distorting
   lens, 13 views of 54 corners; the board's corners are the map): the reference is ``cv2.calibrateCamera``
   on all views (K, D and every view's pose, with the stds ``cv2.calibrateCameraExtended`` gives them: a
   pose's d^2 is taken against the sum of its covariance and the reference's). Per view: ici with the
   focal length and k1, k2 estimated
   (the principal point assumed at the image centre: held exact, or held with a std of 2 % of the width,
   which the covariance then carries); ici with the K that ``cv2.calibrateCamera`` gives from the
   *other* 12 views held and k1, k2 estimated (the distortion per frame); ici with that K and D held
   and the focal length free (exact, or with the stds ``cv2.calibrateCameraExtended`` reports) or
   nothing free; and OpenCV ``solvePnP`` with that K and D and with that K alone. Each row's bound is
   the Cramer-Rao bound of its knowledge (``rotation_bound_deg``): a plane seen in one view
   determines the focal length only through its tilt, and the principal point not at all, so what
   a method may leave free sets how close to OpenCV it can come. The reference poses are fitted to
   the same corners, so an error against them can fall below the bound (OpenCV's does).
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests' / 'helpers'))
CHESSBOARD = REPO.parent / 'shared' / 'data' / 'chessboard_right'
LIMIT = 16.27  # chi-square(3) 0.999 quantile
LENSES = (-0.35, -0.25, -0.15, -0.05, 0.0, 0.05, 0.1)


def rotation_error_deg(R, R_true) -> float:
    from ici_geometry import rotation_angle_deg

    return rotation_angle_deg(R, R_true)


MODES = ('auto', 'none', 'estimate', 'known')  # ici's distortion settings
PEERS = ('OpenCV, K and D', 'OpenCV, K only', 'PoseLib, K and D', 'PoseLib 1-D radial')
# Cramer-Rao bounds of the rotation, per knowledge: what ici known, ici estimate and OpenCV K D solve for
BOUNDS = {'bound: K free, D known': ('fx', 'fy', 'cx', 'cy'), 'bound: K, k1, k2 free': ('fx', 'fy', 'cx', 'cy', 'k1', 'k2'),
          'bound: K and D known': ()}


def installed(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None


def synthetic_errors(frames: int, lenses=LENSES) -> dict[float, dict[str, list[tuple[float, float]]]]:
    """Per k1 and method, (rotation error deg, centre d^2 or NaN) of each published frame; PoseLib's
    methods only if it is installed (requirements/bench.txt). The frames ici refused are those missing."""
    import cv2
    from localizer_problems import lens_problem

    from ici_geometry import Distortion
    from ici_localizer.frames import LocalizerSettings, localize_frame
    from ici_msgs_shim import LandmarkMap

    poselib = __import__('poselib') if installed('poselib') else None
    out = {}
    for k1 in lenses:
        lens = Distortion('plumb_bob', (k1, 1.1 * k1 * k1))
        rng = np.random.default_rng(int(1000 * (k1 + 1)))
        results = {m: [] for m in (*MODES, *PEERS, *BOUNDS)}
        for _ in range(frames):
            problem = lens_problem(rng, int(rng.integers(20, 200)), lens, sigma=0.5)
            ids = np.arange(len(problem.world), dtype=np.uint32)
            landmark_map = LandmarkMap('map', ids, problem.world)
            centre = -problem.R.T @ problem.t
            for mode in MODES:
                settings = LocalizerSettings(pixel_noise_px=0.5, image_size=(640, 480), distortion=mode,
                                             lens=lens if mode == 'known' else None)
                outcome = localize_frame(ids, problem.pixels, landmark_map, settings)
                if outcome.estimate is None:
                    continue
                e = outcome.estimate.camera_center - centre
                d2 = float(e @ np.linalg.solve(outcome.estimate.covariance[:3, :3], e))
                results[mode].append((rotation_error_deg(outcome.estimate.R, problem.R), d2))
            k = problem.intrinsics
            rvec_true, D_true = cv2.Rodrigues(problem.R)[0], np.array([*lens.coefficients, 0.0, 0.0, 0.0])
            for name, free in BOUNDS.items():
                bound = rotation_bound_deg(problem.world, rvec_true, problem.t, k.K, D_true, 0.5, free, samples=1000)
                results[name].append((bound, float('nan')))
            for name, D in (('OpenCV, K and D', np.array(lens.coefficients)), ('OpenCV, K only', None)):
                ok, rvec, tvec = cv2.solvePnP(problem.world, problem.pixels, k.K, D, flags=cv2.SOLVEPNP_SQPNP)
                rvec, tvec = cv2.solvePnPRefineLM(problem.world, problem.pixels, k.K, D, rvec, tvec)
                results[name].append((rotation_error_deg(cv2.Rodrigues(rvec)[0], problem.R), float('nan')))
            if poselib is not None:
                d = [*lens.coefficients, 0.0, 0.0][:4]
                camera = {'model': 'OPENCV', 'width': 640, 'height': 480, 'params': [k.fx, k.fy, k.u0, k.v0, *d]}
                pose, _ = poselib.estimate_absolute_pose(problem.pixels, problem.world, camera, {'max_reproj_error': 3.0}, {})
                results['PoseLib, K and D'].append((rotation_error_deg(pose.R, problem.R), float('nan')))
                # the 1-D radial camera needs neither focal length nor distortion, only the principal point
                pose, _ = poselib.estimate_1D_radial_absolute_pose(problem.pixels - [k.u0, k.v0], problem.world,
                                                                    {'max_reproj_error': 3.0}, {})
                results['PoseLib 1-D radial'].append((rotation_error_deg(pose.R, problem.R), float('nan')))
        out[k1] = results
    return out


def synthetic(frames: int) -> list[str]:
    peers = [p for p in PEERS if installed('poselib') or not p.startswith('PoseLib')] + list(BOUNDS)
    lines = ['| k1, k2 | ' + ' | '.join(f'ici {m}' for m in MODES) + ' | ' + ' | '.join(peers) + ' |',
             '|---|' + '---|' * (len(MODES) + len(peers))]
    for k1, results in synthetic_errors(frames).items():
        cells = []
        for mode in MODES:
            r = np.array(results[mode]).reshape(-1, 2)
            beyond = int(np.sum(r[:, 1] > LIMIT))
            cells.append(f'{len(r)}/{frames} posed, {np.median(r[:, 0]):.3f}°, {beyond} beyond' if len(r) else f'0/{frames} posed')
        for name in peers:
            cells.append(f'{np.median(np.array(results[name])[:, 0]):.3f}°')
        lines.append(f'| {k1:+.2f}, {1.1 * k1 * k1:+.3f} | ' + ' | '.join(cells) + ' |')
        print(lines[-1], flush=True)
    return lines


def chessboard_views():
    """(object points (54, 3), [(name, corners (54, 2))], image size) of the views where OpenCV finds the board."""
    import cv2

    pattern, square = (9, 6), 25.0
    board = np.zeros((54, 3))
    board[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * square
    views = []
    for path in sorted(CHESSBOARD.glob('right*.jpg')):
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        found, corners = cv2.findChessboardCorners(gray, pattern)
        if not found:
            continue
        corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3))
        views.append((path.name, corners.reshape(-1, 2).astype(np.float64)))
    return board, views, gray.shape[::-1]


def centre_covariance(rvec, tvec, std, samples: int = 2000) -> np.ndarray:
    """Covariance of the camera centre -R^T t of a view whose rvec, tvec have these stds (independent),
    by sampling (cv2.calibrateCameraExtended reports only the stds)."""
    import cv2

    rng = np.random.default_rng(0)
    centres = []
    for _ in range(samples):
        R = cv2.Rodrigues(np.ravel(rvec) + rng.normal(0.0, std[:3]))[0]
        centres.append(-R.T @ (np.ravel(tvec) + rng.normal(0.0, std[3:])))
    return np.cov(np.array(centres).T)


def rotation_bound_deg(board, rvec, tvec, K, D, sigma_px: float, free: tuple[str, ...],
                       prior_std: dict[str, float] | None = None, samples: int = 4000) -> float:
    """The median rotation error an efficient estimator would have on this view (the Cramer-Rao bound).

    The view is projected through the reference camera (K, D) at its reference pose; the parameters
    are the rotation (a left perturbation, so the error angle is the perturbation's norm), the
    translation, and those of fx fy cx cy k1 k2 p1 p2 k3 named in ``free`` ('f': fx and fy scaled
    together); ``prior_std`` adds a Gaussian prior on some of them (what a std of a held value says).
    The rotation block of the inverse information, sampled, gives the median angle.
    """
    import cv2

    from ici_geometry.rotations import rotation_from_rotvec

    names = ('fx', 'fy', 'cx', 'cy', 'k1', 'k2', 'p1', 'p2', 'k3')
    R0 = cv2.Rodrigues(np.ravel(rvec))[0]
    base = np.concatenate([np.zeros(3), np.ravel(tvec), [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], np.ravel(D)[:5]])

    def project(theta):
        Kt = np.array([[theta[6], 0, theta[8]], [0, theta[7], theta[9]], [0, 0, 1]])
        r = cv2.Rodrigues(rotation_from_rotvec(theta[:3]) @ R0)[0]
        return cv2.projectPoints(board, r, theta[3:6], Kt, theta[10:])[0].ravel()

    steps = np.concatenate([np.full(3, 1e-6), np.full(3, 1e-6 * np.linalg.norm(tvec)), np.full(4, 1e-3), np.full(5, 1e-6)])
    J = np.empty((2 * len(board), base.size))
    for j, h in enumerate(steps):
        e = np.zeros_like(base)
        e[j] = h
        J[:, j] = (project(base + e) - project(base - e)) / (2 * h)
    columns = [J[:, :6]]
    prior_std = prior_std or {}
    for name in free:
        columns.append((J[:, 6] * base[6] + J[:, 7] * base[7])[:, None] if name == 'f' else J[:, [6 + names.index(name)]])
    held_with_std = [n for n in prior_std if n not in free]
    for name in held_with_std:  # a held value with a std is, for the bound, a free one with that prior
        columns.append(J[:, [6 + names.index(name)]])
    A = np.hstack(columns)
    information = A.T @ A / sigma_px ** 2
    for k, name in enumerate(held_with_std):
        information[6 + len(free) + k, 6 + len(free) + k] += 1.0 / prior_std[name] ** 2
    for k, name in enumerate(free):
        if name in prior_std:
            information[6 + k, 6 + k] += 1.0 / prior_std[name] ** 2
    C = np.linalg.inv(information)[:3, :3]
    draws = np.random.default_rng(0).multivariate_normal(np.zeros(3), C, size=samples)
    return math.degrees(float(np.median(np.linalg.norm(draws, axis=1))))


def real(out_lines: list[str]) -> list[str]:
    import cv2

    from ici_geometry import Camera, CameraKnowledge, Distortion, Intrinsics
    from ici_localizer import estimate_pose

    board, views, size = chessboard_views()
    objects = [board.astype(np.float32)] * len(views)
    images = [c.astype(np.float32) for _, c in views]
    rms, K, D, rvecs, tvecs, _, extrinsic_std, _ = cv2.calibrateCameraExtended(objects, images, size, None, None)
    reference = [cv2.Rodrigues(r)[0] for r in rvecs]
    reference_cov = [centre_covariance(rvecs[k], tvecs[k], extrinsic_std.ravel()[6 * k:6 * k + 6]) for k in range(len(views))]
    names = ('ici f k1 k2, centre held exact', 'ici f k1 k2, centre +- 2 %', 'ici k1 k2, K of the other views held',
             'ici f, K D of the other views held exact', 'ici f, K D of the other views +- their std',
             'ici, K D of the other views held', 'OpenCV K D', 'OpenCV K only')
    sigma_px = rms / math.sqrt(2.0)  # calibrateCamera's RMS is per corner (both coordinates)
    bounds = {name: [] for name in names}
    errors = {name: [] for name in names}
    # (all methods but ici's first two are given the other views' calibration, leave-one-out)
    covered = {name: [] for name in errors}
    centre_std = 0.02 * size[0]  # a principal point assumed at the centre: real lenses' are within ~2 % of the width
    for index, (_, corners) in enumerate(views):
        centre = -reference[index].T @ tvecs[index].ravel()
        start = Camera(Intrinsics(500.0, 500.0, (size[0] - 1) / 2, (size[1] - 1) / 2))
        others = [k for k in range(len(views)) if k != index]
        _, K_o, D_o, _, _, std_o, _, _ = cv2.calibrateCameraExtended(
            [objects[k] for k in others], [images[k] for k in others], size, None, None)
        held = Camera(Intrinsics(K_o[0, 0], K_o[1, 1], K_o[0, 2], K_o[1, 2]), Distortion('plumb_bob', tuple(D_o.ravel())))
        held_std = dict(zip(('u0', 'v0', 'k1', 'k2', 'p1', 'p2', 'k3'), std_o.ravel()[2:9]))
        knowledges = (
            ('ici f k1 k2, centre held exact', CameraKnowledge(start, frozenset({'f', 'k1', 'k2'}))),
            ('ici f k1 k2, centre +- 2 %', CameraKnowledge(start, frozenset({'f', 'k1', 'k2'}),
                                                           known_std={'u0': centre_std, 'v0': centre_std})),
            ('ici k1 k2, K of the other views held', CameraKnowledge(replace(held, distortion=Distortion.none()),
                                                                      frozenset({'k1', 'k2'}))),
            ('ici f, K D of the other views held exact', CameraKnowledge(held, frozenset({'f'}))),
            ('ici f, K D of the other views +- their std', CameraKnowledge(held, frozenset({'f'}), known_std=held_std)),
            ('ici, K D of the other views held', CameraKnowledge(held, frozenset())),
        )
        # what each method's knowledge allows at best (the truth's K and D, its free parameters; priors as stds)
        opencv_std = {('cx' if n == 'u0' else 'cy' if n == 'v0' else n): v for n, v in held_std.items()}
        for name, free, prior in (
                ('ici f k1 k2, centre held exact', ('f', 'k1', 'k2'), None),
                ('ici f k1 k2, centre +- 2 %', ('f', 'k1', 'k2'), {'cx': centre_std, 'cy': centre_std}),
                ('ici k1 k2, K of the other views held', ('k1', 'k2'), None),
                ('ici f, K D of the other views held exact', ('f',), None),
                ('ici f, K D of the other views +- their std', ('f',), opencv_std),
                ('ici, K D of the other views held', (), None), ('OpenCV K D', (), None), ('OpenCV K only', (), None)):
            bounds[name].append(rotation_bound_deg(board, rvecs[index], tvecs[index], K, D, sigma_px, free, prior))
        for name, knowledge in knowledges:
            try:
                estimate = estimate_pose(board, corners, camera=knowledge)
            except ValueError as exc:
                print(f'  {views[index][0]} {name}: {exc}')
                continue
            errors[name].append(rotation_error_deg(estimate.R, reference[index]))
            e = estimate.camera_center - centre
            # the reference is a fit too: the difference's covariance is the sum (its share: 10-40 % in std)
            covered[name].append(float(e @ np.linalg.solve(estimate.covariance[:3, :3] + reference_cov[index], e)))
        for name, dist in (('OpenCV K D', D_o), ('OpenCV K only', None)):  # calibrated on the other views, as ici's
            ok, rvec, tvec = cv2.solvePnP(board, corners, K_o, dist)
            errors[name].append(rotation_error_deg(cv2.Rodrigues(rvec)[0], reference[index]))
    lines = [f'Reference: cv2.calibrateCamera on all {len(views)} views: fx {K[0, 0]:.2f}, fy {K[1, 1]:.2f}, '
             f'cx {K[0, 2]:.2f}, cy {K[1, 2]:.2f}, D {np.round(D.ravel(), 4).tolist()}, RMS {rms:.2f} px.', '',
             f'The bound: the median rotation error an efficient estimator with that knowledge would have (the '
             f'Cramer-Rao bound at the reference camera and pose, {sigma_px:.2f} px per coordinate; a held value '
             'with a std enters as a prior), the median over the views. A fitted value held exactly (the centre '
             'at the image centre, the other views\' K) adds its bias, which no bound shows.', '',
             '| method | views posed | rotation error median (deg) | max | x OpenCV K D | bound (deg) | x bound '
             '| centre d^2 beyond 16.3 |', '|---|---|---|---|---|---|---|---|']
    reference_median = float(np.median(errors['OpenCV K D']))
    for name, values in errors.items():
        values = np.array(values)
        beyond = f'{int(np.sum(np.array(covered[name]) > LIMIT))} of {len(covered[name])}' if covered[name] else 'n/a'
        bound = float(np.median(bounds[name]))
        lines.append(f'| {name} | {len(values)}/{len(views)} | {np.median(values):.3f} | {values.max():.3f} | '
                     f'{np.median(values) / reference_median:.1f} | {bound:.3f} | {np.median(values) / bound:.1f} | {beyond} |')
        print(lines[-1], flush=True)
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=int, default=200, help='synthetic frames per lens (default 200)')
    parser.add_argument('--output', type=Path, default=REPO / 'bench' / 'distortion.md')
    args = parser.parse_args()
    start = time.monotonic()
    synthetic_lines = synthetic(args.frames)
    real_lines = real([]) if CHESSBOARD.is_dir() else ['(chessboard_right not found beside the clone: not run)']
    text = '\n'.join([
        '# Pose through real lenses', '',
        f'`bench/distortion.py --frames {args.frames}` on {platform.processor() or platform.machine()}, '
        f'{time.strftime("%Y-%m-%d")}, {time.monotonic() - start:.0f} s. {__doc__.split(chr(10), 2)[2].strip()}', '',
        '## Synthetic', '',
        'Each cell: frames published of those given, the median rotation error, and how many published poses '
        'lie beyond the 0.1 % limit of their own covariance. OpenCV cells: the median rotation error.', '',
        *synthetic_lines, '', '## Real: chessboard_right', '', *real_lines, '',
    ])
    args.output.write_text(text)
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
