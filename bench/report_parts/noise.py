"""Werman et al. Sec. 8: how pixel noise moves the zero-crossings of E_J (Figs. 7-12).

E_J = J_ijk - f_ijk(R, t, M_i, M_j, M_k) (Eq. 38) is the signed difference of the two sides of
Eq. 17 for one triplet of landmarks: the measured invariant (u_i - u_j) / (u_i - u_k) (Eq. 16)
against the one the pose predicts. Varying one external parameter with the others at their
calibration values traces a cross-section of E_J (Fig. 7); its zero-crossing is where the
constraint holds. With noise in the pixels the crossing moves; the paper histograms it over
noisy trials (10 bins, sigma = 1 and 2.5 px; Figs. 8-10, 12).

The paper's two calibration sets give the poses (angles in degrees, translations in mm). Its
calibration object and camera are not given, so the scene here is a stated stand-in: a two-plane
grid in the paper's range of coordinates (X 500-700, Y 0-100, Z 0 and 200 mm, as in its Table 9)
seen by a 640 x 480 camera with fx = fy = 1500 px. The rotation is R = Rz(R_z) Ry(R_y) Rx(R_x).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ici_geometry import Intrinsics, project
from ici_localizer import estimate_pose
from ici_localizer.invariants import ratio_invariants
from report_parts.common import Context, figure, table

TITLE = 'Noise analysis of the invariants (Werman et al. Sec. 8, Figs. 7-12)'
CAMERA = Intrinsics(fx=1500.0, fy=1500.0, u0=319.5, v0=239.5)
SIGMAS = (1.0, 2.5)


@dataclass(frozen=True)
class CalibrationSet:
    name: str
    angles_deg: tuple[float, float, float]  # R_x, R_y, R_z
    t_mm: tuple[float, float, float]

    def pose(self, angles_deg=None, t_mm=None) -> tuple[np.ndarray, np.ndarray]:
        ax, ay, az = self.angles_deg if angles_deg is None else angles_deg
        R = Rotation.from_euler('xyz', [ax, ay, az], degrees=True).as_matrix()  # noqa: N806 - extrinsic x, y, z
        return R, np.asarray(self.t_mm if t_mm is None else t_mm, dtype=np.float64)


SET_I = CalibrationSet('I', (-0.375, -4.795, 0.649), (-694.802, -24.189, 1041.215))
SET_II = CalibrationSet('II', (0.003, -28.727, 0.316), (-434.520, 18.000, 822.988))


@dataclass(frozen=True)
class Sweep:
    """One cross-section: a parameter of a calibration set over the paper's range."""

    figure: str
    calibration: CalibrationSet
    parameter: str  # 'R_y', 't_x' or 't_z'
    low: float
    high: float

    @property
    def unit(self) -> str:
        return 'deg' if self.parameter.startswith('R') else 'mm'

    @property
    def truth(self) -> float:
        index = {'R_x': 0, 'R_y': 1, 'R_z': 2, 't_x': 0, 't_y': 1, 't_z': 2}[self.parameter]
        return (self.calibration.angles_deg if self.parameter.startswith('R') else self.calibration.t_mm)[index]

    def pose_at(self, value: float) -> tuple[np.ndarray, np.ndarray]:
        angles, t = list(self.calibration.angles_deg), list(self.calibration.t_mm)
        index = {'R_x': 0, 'R_y': 1, 'R_z': 2, 't_x': 0, 't_y': 1, 't_z': 2}[self.parameter]
        (angles if self.parameter.startswith('R') else t)[index] = value
        return self.calibration.pose(angles, t)


# the paper's ranges: R_y -10..10 deg, t_x -800..-600 mm, t_z 1000..1100 mm (set I), 800..900 mm (set II)
SWEEPS = [
    Sweep('8', SET_I, 'R_y', -10.0, 10.0),
    Sweep('9', SET_I, 't_x', -800.0, -600.0),
    Sweep('10', SET_I, 't_z', 1000.0, 1100.0),
    Sweep('12', SET_II, 't_z', 800.0, 900.0),
]


def calibration_grid() -> np.ndarray:
    """The stand-in calibration object: two 5 x 5 grids 200 mm apart (mm)."""
    x, y = np.meshgrid(np.linspace(500.0, 700.0, 5), np.linspace(0.0, 100.0, 5))
    plane = np.column_stack([x.ravel(), y.ravel()])
    return np.vstack([np.column_stack([plane, np.full(25, z)]) for z in (0.0, 200.0)])


def triplet(sweep: Sweep, points: np.ndarray) -> tuple[int, int, int]:
    """The triplet of the grid whose zero-crossing pixel noise moves least along ``sweep`` (Sec. 8's advice).

    To first order a crossing moves by std(J) / |dJ/d parameter|, with std(J) per pixel of noise
    sqrt(1 + (1 - J)^2 + J^2) / |u_i - u_k| (the covariance of ``ici_localizer.invariants``): the
    triplet must span the image (large denominator) and its depths must differ, or J hardly
    depends on the pose at all (on a fronto-parallel plane it is affine-invariant).
    """
    order = np.array(list(itertools.permutations(range(len(points)), 3)))
    step = 1e-3 * (sweep.high - sweep.low)

    def parts(value: float) -> tuple[np.ndarray, np.ndarray]:
        R, t = sweep.pose_at(value)  # noqa: N806
        camera = points @ R.T + t
        x = camera[:, 0] / camera[:, 2]
        return x[order[:, 0]] - x[order[:, 1]], x[order[:, 0]] - x[order[:, 2]]

    with np.errstate(divide='ignore', invalid='ignore'):
        numerator, denominator = parts(sweep.truth)
        j = numerator / denominator
        slope = np.divide(*parts(sweep.truth + step)) - np.divide(*parts(sweep.truth - step))
        slope /= 2 * step
        u = project(CAMERA.K, *sweep.calibration.pose(), points)[0][:, 0]
        span = u[order[:, 0]] - u[order[:, 2]]
        spread = np.sqrt(1.0 + (1.0 - j) ** 2 + j**2) / np.abs(span) / np.abs(slope)
    # Sec. 8: numerator and denominator of comparable order, and no pole of J inside the sweep
    same_sign = (np.sign(parts(sweep.low)[1]) == np.sign(denominator)) & (np.sign(parts(sweep.high)[1]) == np.sign(denominator))
    usable = (j > 0.2) & (j < 0.8) & same_sign & np.isfinite(spread)
    return tuple(int(v) for v in order[np.flatnonzero(usable)[np.argmin(spread[usable])]])


def predicted_j(sweep: Sweep, values: np.ndarray, points: np.ndarray) -> np.ndarray:
    """f_ijk (Eq. 17) along the sweep: the invariant of the normalised coordinates x / z."""
    out = np.empty(len(values))
    for n, value in enumerate(values):
        R, t = sweep.pose_at(value)  # noqa: N806
        camera = points @ R.T + t
        out[n] = ratio_invariants(camera[:, 0] / camera[:, 2], 0, 2, np.array([1]))[0]
    return out


def zero_crossings(measured: np.ndarray, values: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """For each measured J, the parameter value where E_J changes sign nearest the sweep's middle (NaN: none)."""
    e = measured[:, None] - predicted[None, :]
    sign_change = np.signbit(e[:, :-1]) != np.signbit(e[:, 1:])
    crossings = np.full(len(measured), np.nan)
    middle = len(values) // 2
    for trial in range(len(measured)):
        found = np.flatnonzero(sign_change[trial])
        if found.size == 0:
            continue
        a = found[np.argmin(np.abs(found - middle))]
        fraction = e[trial, a] / (e[trial, a] - e[trial, a + 1])  # linear between grid points (2000 steps)
        crossings[trial] = values[a] + fraction * (values[a + 1] - values[a])
    return crossings


def measured_j(sweep: Sweep, points: np.ndarray, sigma: float, trials: int, rng: np.random.Generator) -> np.ndarray:
    """J_ijk from the noisy pixels of the triplet, at the calibration pose."""
    pixels, _ = project(CAMERA.K, *sweep.calibration.pose(), points)
    noisy = pixels[None, :, 0] + sigma * rng.standard_normal((trials, 3))
    return (noisy[:, 0] - noisy[:, 1]) / (noisy[:, 0] - noisy[:, 2])


def full_pose_spread(calibration: CalibrationSet, points: np.ndarray, sigma: float, trials: int,
                     rng: np.random.Generator) -> dict[str, float]:
    """Std of R_y, t_x, t_z from estimate_pose on all 50 landmarks (four unknown intrinsics), for comparison."""
    R, t = calibration.pose()  # noqa: N806
    pixels, _ = project(CAMERA.K, R, t, points)
    found = []
    for _ in range(trials):
        estimate = estimate_pose(points, pixels + sigma * rng.standard_normal(pixels.shape))
        angles = Rotation.from_matrix(estimate.R).as_euler('xyz', degrees=True)
        found.append((angles[1], estimate.t[0], estimate.t[2]))
    found = np.array(found)
    spread = np.std(found, axis=0)
    return {'R_y': spread[0], 't_x': spread[1], 't_z': spread[2],
            'corr': float(np.corrcoef(found[:, 0], found[:, 1])[0, 1])}


def build(context: Context) -> str:
    rng = np.random.default_rng(context.seed)
    points = calibration_grid()
    trials = context.trials(full=2000, quick=200)
    values_per_sweep = 2001
    lines: list[str] = [__doc__.split('\n\n', 1)[1].strip(), '']

    # Fig. 7: noise-free cross-sections (R_y, t_x on set I; t_z on set II as the paper does)
    cross = {}
    for sweep in (SWEEPS[0], SWEEPS[1], SWEEPS[3]):
        picked = triplet(sweep, points)
        values = np.linspace(sweep.low, sweep.high, values_per_sweep)
        cross[sweep.parameter, sweep.calibration.name] = (values, predicted_j(sweep, values, points[list(picked)]),
                                                         measured_j(sweep, points[list(picked)], 0.0, 1, rng)[0])

    def draw_fig7(fig) -> None:
        for n, ((parameter, name), (values, predicted, measured)) in enumerate(cross.items()):
            ax = fig.add_subplot(1, 3, n + 1)
            ax.plot(values, measured - predicted)
            ax.axhline(0.0, color='k', lw=0.6)
            ax.set_xlabel(f'{parameter} ({"deg" if parameter[0] == "R" else "mm"}), set {name}')
            ax.set_ylabel('E_J' if n == 0 else '')
            ax.set_title(f'({"abc"[n]})')

    lines += ['### Cross-sections without noise (Fig. 7)', '',
              figure(context, 'noise_fig7_cross_sections', draw_fig7, size=(10.0, 3.2), alt='Fig. 7: E_J cross-sections'), '',
              'Each curve crosses zero once, at the calibration value, with a slope that a Levenberg-Marquardt '
              'search follows from anywhere in the range, as the paper observes.', '']

    # Figs. 8-10, 12: zero-crossing histograms; the slope predicts their width (first order)
    rows, histograms, predicted_std = [], {}, {}
    for sweep in SWEEPS:
        picked = list(triplet(sweep, points))
        values = np.linspace(sweep.low, sweep.high, values_per_sweep)
        predicted = predicted_j(sweep, values, points[picked])
        at_truth = int(np.argmin(np.abs(values - sweep.truth)))
        slope = float(np.gradient(predicted, values)[at_truth])  # dE_J/dparameter = -df/dparameter, at the truth
        pixels, _ = project(CAMERA.K, *sweep.calibration.pose(), points[picked])
        u = pixels[:, 0]
        j = (u[0] - u[1]) / (u[0] - u[2])
        sigma_j_per_px = np.sqrt(1.0 + (1.0 - j) ** 2 + j**2) / abs(u[0] - u[2])  # invariants.py, first order
        predicted_std[sweep.figure] = sigma_j_per_px / abs(slope)  # per pixel of noise
        for sigma in SIGMAS:
            found = zero_crossings(measured_j(sweep, points[picked], sigma, trials, rng), values, predicted)
            histograms[sweep.figure, sigma] = (sweep, found)
            inside = found[np.isfinite(found)]
            rows.append([
                f'Fig. {sweep.figure}', sweep.calibration.name, f'{sweep.parameter} ({sweep.unit})', f'{sweep.truth:g}',
                f'{sigma:g}', f'{abs(slope):.3g}', f'{sigma * sigma_j_per_px / abs(slope):.3g}',
                f'{np.std(inside):.3g}' if inside.size else '-',
                f'{inside.min():.2f} to {inside.max():.2f}' if inside.size else '-',
                f'{100 * (1 - inside.size / trials):.0f} %',
            ])
        context.progress(f'  zero-crossings of {sweep.parameter}, set {sweep.calibration.name}: {2 * trials} trials')

    def draw_histograms(fig) -> None:
        for n, ((number, sigma), (sweep, found)) in enumerate(histograms.items()):
            ax = fig.add_subplot(len(SWEEPS), 2, n + 1)
            inside = found[np.isfinite(found)]
            ax.hist(inside, bins=10, weights=np.full(inside.size, 1.0 / len(found)))
            ax.axvline(sweep.truth, color='k', lw=0.8)
            ax.set_xlabel(f'{sweep.parameter} ({sweep.unit}), set {sweep.calibration.name}')
            ax.set_ylabel('relative frequency')
            ax.set_title(f'Fig. {number}({"ab"[n % 2]}): sigma = {sigma:g} px', fontsize=9)

    lines += ['### Zero-crossings under noise (Figs. 8, 9, 10, 12)', '',
              f'{trials} noisy trials per plot; 10 bins; relative frequency of each bin over all trials (a trial '
              'whose cross-section has no zero in the range is counted in the last column, not drawn). The vertical line '
              'is the calibration value.', '',
              figure(context, 'noise_histograms', draw_histograms, size=(9.0, 10.0), alt='Figs. 8-10, 12: histograms'), '',
              table(['figure', 'set', 'parameter', 'truth', 'sigma (px)', '|dE_J/d parameter|', 'predicted std',
                     'measured std', 'range of crossings', 'no crossing'], rows), '']

    # Fig. 11: the poorly determined t_z of set I, noisy cross-sections
    sweep = SWEEPS[2]
    picked = list(triplet(sweep, points))
    values = np.linspace(sweep.low, sweep.high, values_per_sweep)
    predicted = predicted_j(sweep, values, points[picked])

    def draw_fig11(fig) -> None:
        for n, sigma in enumerate(SIGMAS):
            ax = fig.add_subplot(1, 2, n + 1)
            for measured in measured_j(sweep, points[picked], sigma, 20, rng):
                ax.plot(values, measured - predicted, lw=0.6)
            ax.axhline(0.0, color='k', lw=0.6)
            ax.set_xlabel('t_z (mm), set I')
            ax.set_ylabel('E_J' if n == 0 else '')
            ax.set_title(f'({"ab"[n]}) sigma = {sigma:g} px, 20 trials', fontsize=9)

    u = project(CAMERA.K, *SET_I.pose(), points)[0][:, 0]
    view_deg = float(np.degrees(np.arctan((u.max() - CAMERA.u0) / CAMERA.fx) - np.arctan((u.min() - CAMERA.u0) / CAMERA.fx)))
    spread = {sigma: full_pose_spread(SET_I, points, sigma, context.trials(full=300, quick=30), rng) for sigma in SIGMAS}
    lines += ['### The poorly determined t_z (Fig. 11)', '',
              figure(context, 'noise_fig11_tz', draw_fig11, size=(9.0, 3.2), alt='Fig. 11: noisy t_z cross-sections'), '',
              'What the plots show. The width of each histogram is the noise of the measured invariant divided by the '
              'slope of the cross-section: to first order, std = sigma * sqrt(1 + (1 - J)^2 + J^2) / |u_i - u_k| / '
              '|dE_J/d parameter| (the covariance of `ici_localizer.invariants`), the "predicted std" column. Where the '
              'crossings stay well inside the range (R_y, t_x) the measured spread follows it. For each cross-section '
              'the triplet is the grid\'s best for that parameter (J between 0.2 and 0.8, no pole in the range, the '
              'smallest predicted std), as Sec. 8 advises choosing triplets.', '',
              f'Moving the landmarks along the viewing direction (t_z) changes J only through the small relative change '
              f'of their depths: even with its best triplet, a crossing in t_z moves '
              f'{predicted_std["10"] / predicted_std["9"]:.0f} times further than one in t_x for the same noise '
              f'({predicted_std["10"]:.0f} against {predicted_std["9"]:.1f} mm per pixel, set I). At sigma = 1 the '
              f'predicted spread ({predicted_std["10"]:.0f} mm) is already {predicted_std["10"]:.0f} % of the 100 mm '
              f'range, at 2.5 px {2.5 * predicted_std["10"]:.0f} %: the crossings fill the range evenly and many '
              'trials have none in it (the last column; the '
              'measured std is then only that of the crossings inside the range) - the failure the paper shows in '
              'Figs. 10 and 11.', '',
              f'The paper finds t_z well determined for its calibration set II (Fig. 12). On this stand-in object set '
              f'II is not better ({predicted_std["12"]:.0f} mm per pixel): how well t_z is determined depends on how '
              'far the triplet\'s depths differ, a property of the paper\'s object (not given) at least as much as of '
              'the pose; the paper\'s own conclusion, that t_z "may be problematic for situations with a small field of '
              'view", is what the stand-in shows for both sets.', '',
              'One triplet is one constraint, and a cross-section holds the other five external parameters at their '
              'true values: its spread is conditional on them. The estimator frees all six, and the four intrinsics; '
              'its spread over the same noise, on all 50 landmarks of set I '
              f'({context.trials(full=300, quick=30)} trials):', '',
              table(['sigma (px)', 'std R_y (deg)', 'std t_x (mm)', 'std t_z (mm)', 'correlation of R_y and t_x'],
                    [[f'{s:g}', f'{v["R_y"]:.3f}', f'{v["t_x"]:.2f}', f'{v["t_z"]:.1f}', f'{v["corr"]:.3f}']
                     for s, v in spread.items()]), '',
              'These marginal spreads are larger than the conditional ones of the histograms for R_y and t_x: the '
              f'grid fills a narrow view ({view_deg:.0f} degrees across at fx = {CAMERA.fx:g} px), where turning the '
              'camera about y and '
              'sliding it along x move the image almost alike, and with u0 unknown the image\'s shift cannot tell them '
              'apart (the correlation column). The cross-sections cannot show this: it lives in the directions they '
              'hold fixed. t_z, poorly determined on its own, is bounded once all landmarks constrain it.', '',
              'The paper\'s numbers for Fig. 8 (its own calibration object, not this stand-in): R_y crossings from '
              '-5.425 to -4.178 deg at sigma = 1 and from -6.404 to -2.999 deg at sigma = 2.5. The ranges here differ '
              'with the object, the camera and the number of trials (a range grows with the trials; the std does not).']
    return '\n'.join(lines)
