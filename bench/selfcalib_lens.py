"""Benchmark: self-calibration through real lenses, the Sec. 7.1 scene (issue 21's targets).

    make bench-selfcalib-lens     # or: .venv/bin/python bench/selfcalib_lens.py [--trials N] [--output FILE]

Scene: Lourakis & Deriche Sec. 7.1 (ici_geometry.scene.kruppa_sequence: 640x480, alpha_u 840,
alpha_v 770, principal point (310, 270), Table 1's motions, 300 points), every pixel bent by a
plumb_bob lens with k1 from -0.3 to +0.1 and k2 = 1.1 k1^2 (as real lenses pair them), 0.5 px noise.
Per lens, ``calibrate_from_tracks`` (the node's pipeline: F per pair, Kruppa, bundle adjustment with
the radial terms tried and kept if the likelihood-ratio test says so) on independent trials.

Reported per lens: trials calibrated (the rest refused, with the reasons); the focal lengths' mean
|error| (%) and how many trials have both within 2 of their own std, and how many of the focal
lengths are (the target: 95 %; for one Gaussian estimate 95.4 %, for two correlated ones both 91-95 %); the k1
error; how often the lens was kept; and the CameraInfo check: the calibration goes through
``ici_msgs_shim.camera_info`` (K, D as published) into ``cv2.undistortPoints`` on a 21 x 16 grid
over the image, against the true K and D. The lens correction (each pixel's displacement by the
undistortion, with P = its own K) differing from the true one (max px; the target: 0.5), over the
whole image and within the radius the tracks reach (beyond it the lens is extrapolated), and the
rectified pixel itself (P = the true K for both: the K error included). And what the calibration
says of its own correction: its covariance of (fx, fy, u0, v0, k1, k2) propagated to first order
(``correction_sigmas``) gives each grid point's predicted std (the largest over the image is
reported) and, at the point within the tracked radius where the correction is worst, its error
over that std (sqrt of d^2 with two degrees of freedom: beyond 3.7, the 0.1 % limit, the
calibration would be confidently wrong where it matters most); the largest over the trials.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

LENSES = (-0.3, -0.15, -0.05, 0.0, 0.1)
SIGMA_PX = 0.5


def grid(size: tuple[int, int]) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(0, size[0] - 1, 21), np.linspace(0, size[1] - 1, 16))
    return np.column_stack([u.ravel(), v.ravel()])


def rectification_errors(info, K_true: np.ndarray, D_true: np.ndarray, size,  # noqa: N803
                          tracked_radius: float = np.inf) -> tuple[float, float, float]:
    """(max difference of the lens correction over the grid, the same within ``tracked_radius`` of the
    principal point, max difference of the rectified pixel), px."""
    import cv2

    K, D = np.reshape(info.k, (3, 3)), np.asarray(info.d, dtype=np.float64)
    points = grid(size).reshape(-1, 1, 2)
    # undistortPoints' default 5 iterations leave pixels off by several px at a strong lens's corners
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)

    def undistorted(K_, D_, P):  # noqa: N803
        return cv2.undistortPoints(points, K_, D_, R=np.eye(3), P=P, criteria=criteria).reshape(-1, 2)

    own, truth = undistorted(K, D, K), undistorted(K_true, D_true, K_true)
    flat = points.reshape(-1, 2)
    difference = np.linalg.norm((own - flat) - (truth - flat), axis=1)
    inside = np.linalg.norm(flat - K_true[:2, 2], axis=1) <= tracked_radius
    rectified = np.linalg.norm(undistorted(K, D, K_true) - truth, axis=1).max()
    return float(difference.max()), float(difference[inside].max(initial=0.0)), float(rectified)


def correction_sigmas(c, K_true: np.ndarray, D_true: np.ndarray, size,  # noqa: N803
                      tracked_radius: float = np.inf) -> tuple[float, float]:
    """(the largest predicted std of the lens correction over the image, px; at the point within
    ``tracked_radius`` where the correction is worst, its error over its predicted std): the calibration's covariance
    of (fx, fy, u0, v0, k1, k2) propagated to first order through the correction (central differences)."""
    import cv2

    names = c.covariance_names
    if c.covariance is None or 'k1' not in names:
        return 0.0, 0.0
    points = grid(size).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)

    def correction(values: dict) -> np.ndarray:
        K = np.array([[values['fx'], values.get('skew', 0.0), values['u0']], [0, values['fy'], values['v0']], [0, 0, 1.0]])
        D = np.array([values['k1'], values['k2'], 0.0, 0.0, 0.0])
        return (cv2.undistortPoints(points, K, D, R=np.eye(3), P=K, criteria=criteria).reshape(-1, 2)
                - points.reshape(-1, 2)).ravel()

    values = {'fx': c.fx, 'fy': c.fy, 'u0': c.u0, 'v0': c.v0, 'skew': c.K[0, 1], 'k1': c.distortion.coefficients[0],
              'k2': c.distortion.coefficients[1]}
    J = np.empty((points.size, len(names)))
    for j, name in enumerate(names):
        h = 1e-3 if name in ('fx', 'fy', 'u0', 'v0', 'skew') else 1e-6
        J[:, j] = (correction({**values, name: values[name] + h}) - correction({**values, name: values[name] - h})) / (2 * h)
    truth = (cv2.undistortPoints(points, K_true, D_true, R=np.eye(3), P=K_true, criteria=criteria).reshape(-1, 2)
             - points.reshape(-1, 2))
    error = correction(values).reshape(-1, 2) - truth
    covariance = np.einsum('pij,jk,plk->pil', J.reshape(-1, 2, len(names)), c.covariance, J.reshape(-1, 2, len(names)))
    sigma = np.sqrt(np.maximum(np.trace(covariance, axis1=1, axis2=2), 0.0))
    d2 = np.einsum('pi,pij,pj->p', error, np.linalg.inv(covariance + 1e-12 * np.eye(2)), error)
    inside = np.flatnonzero(np.linalg.norm(points.reshape(-1, 2) - K_true[:2, 2], axis=1) <= tracked_radius)
    # judged where the error is largest: near the principal point the correction is second order in the
    # centre's error, which a first-order std cannot show (measured: 0.03 px off against a 0.003 px std)
    worst = inside[np.argmax(np.linalg.norm(error[inside], axis=1))]
    return float(sigma.max()), float(np.sqrt(d2[worst]))


def run(trials: int) -> list[str]:
    from ici_geometry import Distortion, Intrinsics
    from ici_geometry.scene import KRUPPA_IMAGE_SIZE, KRUPPA_INTRINSICS, kruppa_sequence
    from ici_msgs_shim import RclpyBackend, camera_info
    from ici_selfcalib.tracks import calibrate_from_tracks

    backend = RclpyBackend()
    truth = KRUPPA_INTRINSICS
    lines = ['| k1, k2 | calibrated | fx, fy mean abs error | both within 2 std | each within 2 std | k1 error (mean abs) | lens kept | '
             'lens correction vs truth, max px over the image (worst trial) | the same within the tracked radius | '
             'rectified pixel vs truth, max px | predicted std of the correction, max px | '
             'error / predicted std where the correction is worst (tracked radius) | s per trial |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for k1 in LENSES:
        lens = Distortion('plumb_bob', (k1, 1.1 * k1**2)) if k1 else None
        D_true = np.array([k1, 1.1 * k1**2, 0.0, 0.0, 0.0])
        errors, within, k1_errors, kept, corrections, inside, rectified, refusals, seconds = [], 0, [], 0, [], [], [], [], []
        sigmas, ratios, each = [], [], 0
        for trial in range(trials):
            sequence = kruppa_sequence(seed=1000 * trial + 7, noise_px=SIGMA_PX, lens=lens)
            tracks = [{int(i): (float(u), float(v)) for i, (u, v) in zip(f.ids, f.pixels)} for f in sequence.frames]
            start = time.monotonic()
            try:
                c = calibrate_from_tracks(tracks, KRUPPA_IMAGE_SIZE)
            except ValueError as exc:
                refusals.append(str(exc).split(':')[0])
                continue
            seconds.append(time.monotonic() - start)
            error = np.array([c.fx / truth.fx - 1, c.fy / truth.fy - 1])
            errors.append(np.abs(error) * 100)
            within += abs(c.fx - truth.fx) <= 2 * c.std['fx'] and abs(c.fy - truth.fy) <= 2 * c.std['fy']
            each += (abs(c.fx - truth.fx) <= 2 * c.std['fx']) + (abs(c.fy - truth.fy) <= 2 * c.std['fy'])
            estimated = c.distortion.coefficients[0] if c.distortion is not None else 0.0
            k1_errors.append(abs(estimated - k1))
            kept += c.distortion is not None
            info = camera_info(backend, 0, 'camera', Intrinsics(c.fx, c.fy, c.u0, c.v0), KRUPPA_IMAGE_SIZE, c.distortion)
            radius = max(np.linalg.norm(f.pixels - truth.K[:2, 2], axis=1).max() for f in sequence.frames)
            correction, tracked, pixel = rectification_errors(info, truth.K, D_true, KRUPPA_IMAGE_SIZE, radius)
            predicted, ratio = correction_sigmas(c, truth.K, D_true, KRUPPA_IMAGE_SIZE, radius)
            sigmas.append(predicted)
            ratios.append(ratio)
            corrections.append(correction)
            inside.append(tracked)
            rectified.append(pixel)
        n = len(errors)
        label = f'{k1:+.2f}, {1.1 * k1**2:+.3f}'
        if not n:
            lines.append(f'| {label} | 0/{trials} ({"; ".join(sorted(set(refusals)))}) | | | | | | | | | | | |')
        else:
            mean = np.mean(errors, axis=0)
            refused = f' (refused: {"; ".join(sorted(set(refusals)))})' if refusals else ''
            lines.append(f'| {label} | {n}/{trials}{refused} | {mean[0]:.2f} %, {mean[1]:.2f} % | {within}/{n} | {each}/{2 * n} | '
                         f'{np.mean(k1_errors):.4f} | {kept}/{n} | {max(corrections):.2f} | {max(inside):.2f} | {max(rectified):.2f} | '
                         f'{max(sigmas):.2f} | {max(ratios):.1f} | {np.median(seconds):.1f} |')
        print(lines[-1], flush=True)
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--trials', type=int, default=10, help='trials per lens (default 10)')
    parser.add_argument('--output', type=Path, default=REPO / 'bench' / 'selfcalib_lens.md')
    args = parser.parse_args()
    start = time.monotonic()
    lines = run(args.trials)
    args.output.write_text('\n'.join([
        '# Self-calibration through real lenses', '',
        f'`bench/selfcalib_lens.py --trials {args.trials}` on {platform.processor() or platform.machine()}, '
        f'{time.strftime("%Y-%m-%d")}, {time.monotonic() - start:.0f} s. {__doc__.split(chr(10), 2)[2].strip()}', '',
        *lines, '',
    ]))
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
