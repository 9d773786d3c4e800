"""Real lenses: the pose through a distorting lens against k1, on real chessboard views, and self-calibration.

Synthetic frames (bench/distortion.py's scene: 640x480, f 500 px, 20-200 landmarks 4-8 m ahead,
0.5 px noise, plumb_bob k1 from -0.35 to +0.1 with k2 = 1.1 k1^2) go through
:func:`ici_localizer.frames.localize_frame`, the node's function, with its ``distortion`` settings:
``auto`` (the default: a pinhole unless the score test refutes it, then k1, k2 estimated),
``estimate`` (always), ``known`` (the true D held, the intrinsics still unknown: the
maximum-likelihood fit given the lens) and ``none`` (a pinhole that refuses what a lens explains).
Beside them, given the true K: OpenCV's solvePnP with and without D, and, if installed, PoseLib
with K and D and its 1-D radial camera (the true principal point only). ici is told nothing
about the camera; the peers are told its K.
"""

from __future__ import annotations

import numpy as np

from report_parts import common
from report_parts.common import BENCH, Context, figure, table

TITLE = 'Real lenses: pose through distortion beside OpenCV and PoseLib, and self-calibration'
PLOTTED = {
    'auto': ('ici auto (nothing known)', {'color': 'C0', 'marker': 'o', 'lw': 2.2}),
    'estimate': ('ici estimate k1 k2 (nothing known)', {'color': 'C1', 'marker': 's', 'lw': 1.5, 'ls': '--'}),
    'known': ('ici, true D held (K unknown)', {'color': 'C2', 'marker': '^', 'lw': 1.5}),
    'OpenCV, K and D': ('OpenCV solvePnP, true K and D', {'color': 'k', 'marker': 'x', 'lw': 1.0}),
    'OpenCV, K only': ('OpenCV solvePnP, true K, no D', {'color': 'C3', 'marker': 'v', 'lw': 1.0}),
    'PoseLib, K and D': ('PoseLib, true K and D', {'color': 'C4', 'marker': '+', 'lw': 1.0, 'ls': ':'}),
    'PoseLib 1-D radial': ('PoseLib 1-D radial (true principal point)', {'color': 'C5', 'marker': 'd', 'lw': 1.0}),
}


def build(context: Context) -> str:
    distortion = common.bench_module('distortion')
    frames = context.trials(60, 3)
    errors = distortion.synthetic_errors(frames)
    k1s = sorted(errors)

    def draw(fig) -> None:
        axes = fig.add_subplot(1, 1, 1)
        for method, (label, style) in PLOTTED.items():
            medians = [np.median([r for r, _ in errors[k][method]]) if errors[k][method] else np.nan for k in k1s]
            if not np.all(np.isnan(medians)):
                axes.plot(k1s, medians, label=label, ms=5, **style)
        axes.set_yscale('log')
        axes.set_xlabel('k1 of the lens (k2 = 1.1 k1²)')
        axes.set_ylabel('median rotation error (deg)')
        axes.legend(fontsize=7, loc='upper left', bbox_to_anchor=(1.01, 1.0))
        axes.set_title(f'{frames} frames per lens, 0.5 px noise', fontsize=9)

    rows = []
    for k in k1s:
        cells = [f'{k:+.2f}']
        for mode in distortion.MODES:
            published = errors[k][mode]
            beyond = sum(d2 > distortion.LIMIT for _, d2 in published)
            cells.append(f'{len(published)}/{frames}, {beyond}')
        rows.append(cells)
    chessboard = distortion.real([]) if distortion.CHESSBOARD.is_dir() else ['(chessboard_right not found: not run)']
    recorded = (BENCH / 'selfcalib_lens.md').read_text().strip().splitlines() if (BENCH / 'selfcalib_lens.md').exists() else []
    return '\n'.join([
        __doc__.split('\n\n', 1)[1].strip(), '',
        figure(context, 'lenses_rotation_error', draw, size=(9.5, 4.2), alt='pose error against the lens'), '',
        'Frames published, and how many of them lie beyond the 0.1 % limit (16.3) of their own covariance '
        '(the camera centre\'s d², chi-square(3) if the covariance is right):', '',
        table(['k1', *(f'ici {m}' for m in distortion.MODES)], rows), '',
        '`none` refuses every frame a lens bends beyond what a pinhole explains (all but k1 = 0), with the '
        'reason; no mode publishes a frame its covariance does not cover. ici estimates the four intrinsics '
        'and the lens from each frame, the peers are given the true K, hence their lower errors.', '',
        '**Real views**, chessboard_right (13 views of 54 corners through a webcam lens; the reference is '
        '`cv2.calibrateCamera` on all views, and a d² is taken against the sum of the pose\'s covariance '
        'and the reference\'s), computed in this run:', '',
        *chessboard, '',
        'A single planar view cannot fix the principal point: with f, k1, k2 estimated and the principal point '
        'assumed at the image centre (9 px off here), the rotation is off by about a degree, and the covariance '
        'covers it only when the assumption carries its std (`CameraKnowledge.known_std`, the node\'s '
        '`principal_point_std_px`).', '',
        '**Self-calibration through a lens**, recorded by `make bench-selfcalib-lens` (bench/selfcalib_lens.md; '
        'its run takes minutes and is not repeated here):', '',
        *[line for line in recorded if line.startswith('|') or line.startswith('`bench/')],
    ])
