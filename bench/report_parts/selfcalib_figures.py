"""Lourakis & Deriche, Sec. 7.1: Figs. 2-5 (intrinsics against noise), Figs. 6-7 (motion) and Table 3 (metric).

The paper's synthetic experiment redone with ici's code, on the scene bench/selfcalib.py uses
(``ici_geometry.scene.kruppa_sequence``: 640x480, alpha_u 840, alpha_v 770, principal point
(310, 270), zero skew, the three chained motions of Table 1, 300 points at depths of 20-100
focal lengths). Every method of a trial gets the same six fundamental matrices (and their
covariances), estimated by ``ici_selfcalib.estimate_fundamental``.

* Figs. 2-5: mean relative error (%) of alpha_u, alpha_v, u0, v0 against the pixel noise for the
  SVD method (simplified Kruppa, Eq. 29) with 4 or 5 unknowns, unweighted (Figs. 2-3) or weighted
  by the covariance of F (Eqs. 31-33, Figs. 4-5), classical Kruppa ZF (Eq. 21), and as references
  Bougnoux's closed-form focal length, the bundle-adjustment refinement and its Cramer-Rao bound.
* Figs. 6-7: the motion of Table 1's first row recovered from E = A^T F A (Eq. 8) with each
  estimated A: translation direction, rotation axis and relative rotation angle errors.
* Table 3: angles (Eq. 34) and length ratios (Eq. 37) from two views with the weighted SVD 4p A,
  and with the true A and R (the paper's lower bound), beside the paper's numbers; and its row at
  1 px again with Table 1's translations scaled (the paper gives them without a unit).

The methods and references are bench/selfcalib.py's (``single_focal``, ``cramer_rao_mean_error``,
``metric_errors``); this module only runs them on the paper's noise grid and draws them.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ici_geometry.scene import KRUPPA_IMAGE_SIZE, KRUPPA_INTRINSICS, KRUPPA_TABLE_1, kruppa_sequence
from ici_selfcalib import calibrate_from_tracks, estimate_fundamental, self_calibrate
from ici_selfcalib.essential import RelativeMotion, motion_from_fundamental
from report_parts import common

TITLE = 'Self-calibration: Figs. 2-7 and Table 3 of Lourakis & Deriche (Sec. 7.1)'

SIGMAS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0)  # px; the paper's noise "ranged from 0 to 4.0 pixels" (Sec. 7.1.1)
TABLE_3_SIGMAS = (0.0, 0.1, 0.5, 1.0, 1.5)  # px; the rows of the paper's Table 3 (Sec. 7.1.4)
TABULATED_SIGMAS = (1.0, 4.0)  # the noise levels whose numbers are tabulated beside the figures
# Table 1 gives the translations without a unit; ici reads them in the depths' units (840 per focal length).
# Table 3 is rerun with them scaled, to show how much the lower bound depends on that reading.
TRANSLATION_SCALES = (3.0, 10.0)
SEED_OFFSET = 1000  # bench/selfcalib.py's seeds, so its tables and these figures share point sets
TRUTH = np.array([KRUPPA_INTRINSICS.fx, KRUPPA_INTRINSICS.fy, KRUPPA_INTRINSICS.u0, KRUPPA_INTRINSICS.v0])
PARAMETERS = (r'$\alpha_u$', r'$\alpha_v$', '$u_0$', '$v_0$')
PARAMETER_NAMES = ('alpha_u', 'alpha_v', 'u0', 'v0')
MOTION_ERRORS = (('translation direction error', 'deg'), ('rotation axis error', 'deg'),
                 ('rotation angle relative error', '%'))  # the three rows of Figs. 6-7

# Table 3 of the paper, as printed: the estimated A (alpha_u, alpha_v, u0, v0; its skew entries are ~1e-14)
# and the relative errors as fractions, mean and std dev, with the true A and F in parentheses.
PAPER_TABLE_3: dict[float, tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = {
    # sigma: (A, angles (mean, std, lower-bound mean, lower-bound std), length ratios (same))
    0.0: ((840.732, 770.606, 310.058, 270.606), (0.0038, 0.0064, 4.95e-06, 7.95e-06), (0.0192, 0.0705, 1.94e-05, 6.32e-05)),
    0.1: ((840.216, 770.008, 310.905, 267.742), (0.0076, 0.0130, 0.0059, 0.0099), (0.0190, 0.0438, 0.0200, 0.0505)),
    0.5: ((828.684, 769.914, 320.451, 262.45), (0.0466, 0.0726, 0.0449, 0.0776), (0.0972, 0.1748, 0.0924, 0.1921)),
    1.0: ((836.937, 752.633, 329.008, 289.929), (0.0971, 0.2534, 0.0999, 0.3480), (0.1290, 0.2738, 0.1336, 0.2864)),
    1.5: ((830.949, 770.784, 327.062, 261.244), (0.1220, 0.2895, 0.1034, 0.2397), (0.1657, 0.2789, 0.1716, 0.3125)),
}


@cache
def _selfcalib() -> Any:
    """bench/selfcalib.py as a module (imported once): its methods and references are reused, not copied."""
    return common.bench_module('selfcalib')


# --- one trial -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Sample:
    """One trial's input: the noisy scene and the six F of its view pairs, the same for every method."""

    sequence: Any  # ici_geometry.scene.SyntheticSequence
    estimates: list[Any]  # FundamentalEstimate of the pairs (0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)

    @property
    def fundamentals(self) -> list[NDArray[np.float64]]:
        return [e.F for e in self.estimates]

    @property
    def covariances(self) -> list[NDArray[np.float64]]:
        return [e.covariance for e in self.estimates]

    @property
    def tracks(self) -> list[dict[int, tuple[float, float]]]:
        return [dict(enumerate(map(tuple, f.pixels))) for f in self.sequence.frames]


@cache
def _scene(seed: int, translation_scale: float = 1.0) -> tuple[Any, NDArray[np.float64]]:
    """A trial's point set (noise-free) and one standard normal draw per pixel coordinate.

    Generating the scene costs about as much as estimating its six F, so each seed's is made once
    and reused at every sigma; scaling one draw by sigma (common random numbers) also keeps the
    curves' trial-to-trial noise from zigzagging across the noise levels.
    """
    motions = tuple((tuple(translation_scale * np.asarray(t, float)), axis, angle) for t, axis, angle in KRUPPA_TABLE_1)
    sequence = kruppa_sequence(seed=seed, noise_px=0.0, motions=motions)
    shape = (len(sequence.frames), *sequence.frames[0].true_pixels.shape)
    return sequence, np.random.default_rng([seed, 7]).standard_normal(shape)


def draw_sample(seed: int, sigma: float, translation_scale: float = 1.0) -> Sample:
    """Sec. 7.1.1: a new random point set per trial, Gaussian noise sigma, all six F estimated from it."""
    base, unit = _scene(seed, translation_scale)
    frames = tuple(replace(f, pixels=f.true_pixels + sigma * n) for f, n in zip(base.frames, unit, strict=True))
    sequence = replace(base, frames=frames, noise_px=sigma)
    pixels = [f.pixels for f in frames]
    return Sample(sequence, [estimate_fundamental(pixels[i], pixels[j]) for i in range(4) for j in range(i + 1, 4)])


def _kruppa(*, method: str = 'svd', skew: bool = False, weighted: bool = False) -> Callable[[Sample], NDArray[np.float64]]:
    """A from ``self_calibrate``: SVD (Eq. 29) or ZF (Eq. 21), 4 or 5 unknowns, weighted by Eqs. 31-32 or not."""
    def estimate(sample: Sample) -> NDArray[np.float64]:
        covariances = sample.covariances if weighted else None
        return self_calibrate(sample.fundamentals, KRUPPA_IMAGE_SIZE, covariances=covariances, skew=skew, method=method).K

    return estimate


def _bougnoux(sample: Sample) -> NDArray[np.float64]:
    """Bougnoux's one focal (median over the pairs and both views), with the true principal point given."""
    f = float(_selfcalib().single_focal(sample.fundamentals)[0])
    return np.array([[f, 0.0, KRUPPA_INTRINSICS.u0], [0.0, f, KRUPPA_INTRINSICS.v0], [0.0, 0.0, 1.0]])


def _bundle_adjustment(sample: Sample) -> NDArray[np.float64]:
    """ici's full pipeline: robust F, weighted SVD 4p, then bundle adjustment of K, poses and points."""
    return calibrate_from_tracks(sample.tracks, KRUPPA_IMAGE_SIZE).K


def _true_a(sample: Sample) -> NDArray[np.float64]:
    """The "True A" curves of Figs. 6-7: motion error from the noisy F alone."""
    return KRUPPA_INTRINSICS.K


@dataclass(frozen=True)
class Method:
    """A curve: how it estimates A from a sample, and how it is drawn."""

    name: str
    estimate: Callable[[Sample], NDArray[np.float64]]
    color: str
    style: str = '-'  # solid: weighted by the covariance of F (Figs. 4-5); dashed: unweighted (Figs. 2-3)
    principal_point: bool = True  # False: the true principal point is given, not estimated
    expensive: bool = False  # ~0.1-1 s a trial: run on the first trials of each sigma only
    intrinsics: bool = True  # False: a motion reference only (its A is the truth)


METHODS = (
    Method('SVD 4p', _kruppa(), 'C0', '--'),
    Method('SVD 4p, weighted', _kruppa(weighted=True), 'C0'),
    Method('SVD 5p', _kruppa(skew=True), 'C1', '--'),
    Method('SVD 5p, weighted', _kruppa(skew=True, weighted=True), 'C1'),
    # ici weights the SVD method only (self_calibrate refuses covariances with method='zf'): ZF is unweighted
    Method('ZF 4p', _kruppa(method='zf'), 'C2', '--'),
    Method('ZF 5p', _kruppa(method='zf', skew=True), 'C3', '--'),
    Method('Bougnoux (true pp)', _bougnoux, 'C4', '-.', principal_point=False),
    Method('SVD 4p weighted + bundle adjustment', _bundle_adjustment, 'C5', expensive=True),
    Method('true A', _true_a, 'k', ':', intrinsics=False),
)
TABLE_3_METHOD = 'SVD 4p, weighted'  # the paper's Table 3: "the minimization of Eq. (33) ... using four unknowns"


@dataclass
class Trial:
    """What one trial measured, per method; None where the method raised (no plausible solution)."""

    intrinsics: dict[str, NDArray[np.float64] | None] = field(default_factory=dict)  # % errors of PARAMETERS
    motion: dict[str, NDArray[np.float64] | None] = field(default_factory=dict)  # MOTION_ERRORS
    A: dict[str, NDArray[np.float64] | None] = field(default_factory=dict)
    failures: dict[str, str] = field(default_factory=dict)  # method -> the exception's class (NoSolution, ...)
    metric: dict[str, tuple[list[float], list[float]]] | None = None  # bench.metric_errors: Table 3
    metric_tried: bool = False


def intrinsic_errors(A: NDArray[np.float64], method: Method) -> NDArray[np.float64]:
    """|estimate - truth| / truth in %, the ordinate of Figs. 2-5; NaN for a principal point given, not estimated."""
    errors = 100 * np.abs(np.array([A[0, 0], A[1, 1], A[0, 2], A[1, 2]]) - TRUTH) / TRUTH
    if not method.principal_point:
        errors[2:] = np.nan
    return errors


def true_motion(sequence: Any) -> RelativeMotion:
    """Table 1's first motion, from view 0 to view 1 (x1 = R x0 + t in camera frames)."""
    first, second = sequence.frames[:2]
    R = second.R @ first.R.T
    t = second.t - R @ first.t
    return RelativeMotion(R, t / np.linalg.norm(t), 0)


def _angle_deg(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def motion_errors(A: NDArray[np.float64], sample: Sample) -> NDArray[np.float64]:
    """Figs. 6-7: translation direction (deg), rotation axis (deg), rotation angle (relative, %) of motion 1.

    R and t come from E = A^T F A (Eq. 8) of the pair (0, 1) with the estimated A, by the SVD
    decomposition and the cheirality test on F's inliers; the sign of t is part of the error
    (a wrong cheirality choice shows as ~180 degrees).
    """
    e = sample.estimates[0]
    first, second = sample.sequence.frames[:2]
    got = motion_from_fundamental(e.F, A, first.pixels[e.inliers], second.pixels[e.inliers])
    truth = true_motion(sample.sequence)
    return np.array([_angle_deg(got.t, truth.t), _angle_deg(got.rotation_axis, truth.rotation_axis),
                     100 * abs(got.rotation_angle - truth.rotation_angle) / truth.rotation_angle])


def run_trial(seed: int, sigma: float, methods: Sequence[Method], with_metric: bool,
              translation_scale: float = 1.0) -> Trial:
    """Every method on one sample; Table 3's metric measurements too when asked."""
    sample = draw_sample(seed, sigma, translation_scale)
    trial = Trial()
    for method in methods:
        try:
            A = method.estimate(sample)
        except ValueError as exc:  # ici's NoSolution / Degenerate / Refuted, and numpy's LinAlgError
            A = None
            trial.failures[method.name] = type(exc).__name__
        trial.A[method.name] = A
        if method.intrinsics:
            trial.intrinsics[method.name] = None if A is None else intrinsic_errors(A, method)
        trial.motion[method.name] = None if A is None else motion_errors(A, sample)
    if with_metric:
        trial.metric_tried = True
        trial.metric = _selfcalib().metric_errors(sample.sequence, sample.estimates, sample.fundamentals, sample.covariances)
    return trial


# --- the experiment ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Plan:
    """The sizes of this run (context.trials: the quick mode runs the same code on fewer, coarser points)."""

    sigmas: tuple[float, ...]
    table_3_sigmas: tuple[float, ...]
    trials: int  # per sigma, every cheap method (the paper: 100)
    expensive_trials: int  # per sigma, the bundle adjustment (the first trials of the same seeds)
    metric_trials: int  # per Table 3 sigma, each with 100 angles and 100 length ratios
    bound_seeds: int  # scenes the Cramer-Rao bound is averaged over
    scale_trials: int  # per TRANSLATION_SCALES entry, Table 3 at its focus sigma

    @property
    def focus(self) -> float:
        """The Table 3 row discussed in the text and rerun with scaled translations."""
        return 1.0 if 1.0 in self.table_3_sigmas else max(self.table_3_sigmas)


def plan(context: common.Context) -> Plan:
    step = context.trials(1, 2)
    return Plan(sigmas=SIGMAS[::step], table_3_sigmas=TABLE_3_SIGMAS[::step], trials=context.trials(100, 2),
                expensive_trials=context.trials(30, 1), metric_trials=context.trials(20, 2), bound_seeds=context.trials(10, 1),
                scale_trials=context.trials(10, 1))


Results = dict[float, list[Trial]]


@dataclass(frozen=True)
class Run:
    results: Results  # per sigma, the trials on the paper's scene
    bound: NDArray[np.float64]  # Cramer-Rao bound at sigma = 1 px, % of the truth (mean |error| expected)
    scaled: dict[float, list[Trial]]  # per translation scale, Table 3's trials at sizes.focus


def run(context: common.Context, sizes: Plan) -> Run:
    """The trials of every sigma, Table 3 with scaled translations, then the Cramer-Rao bound at 1 px."""
    jobs = [(sigma, k, [m for m in METHODS if k < sizes.expensive_trials or not m.expensive],
             sigma in sizes.table_3_sigmas and k < sizes.metric_trials)
            for sigma in sizes.sigmas for k in range(sizes.trials)]
    # Table 3 rows off the curves' grid (0.1 px) need only its own method and the metric measurements
    only_3 = [m for m in METHODS if m.name == TABLE_3_METHOD]
    jobs += [(sigma, k, only_3, True) for sigma in sizes.table_3_sigmas if sigma not in sizes.sigmas
             for k in range(sizes.metric_trials)]
    scaled_jobs = [(scale, k) for scale in TRANSLATION_SCALES for k in range(sizes.scale_trials)]
    tick = context.counter('self-calibration trials', len(jobs) + len(scaled_jobs) + sizes.bound_seeds)
    results: Results = {}
    scaled: dict[float, list[Trial]] = {}
    bounds = []
    for done, (sigma, k, methods, with_metric) in enumerate(jobs, 1):
        results.setdefault(sigma, []).append(run_trial(SEED_OFFSET + k, sigma, methods, with_metric))
        tick(done)
    for done, (scale, k) in enumerate(scaled_jobs, len(jobs) + 1):
        scaled.setdefault(scale, []).append(run_trial(SEED_OFFSET + k, sizes.focus, only_3, True, scale))
        tick(done)
    for k in range(sizes.bound_seeds):
        # the bound's covariance is sigma^2 (J^T J)^-1 at the true scene: computed at 1 px, scaled by sigma when drawn
        bounds.append(100 * _selfcalib().cramer_rao_mean_error(_scene(SEED_OFFSET + k)[0], 1.0) / TRUTH)
        tick(len(jobs) + len(scaled_jobs) + k + 1)
    return Run(results, np.mean(bounds, axis=0), scaled)


@dataclass(frozen=True)
class Summary:
    """Mean, std and median over the trials where a method gave an answer (``rows``), and how many did not."""

    rows: NDArray[np.float64]  # (answers, columns)
    failures: int
    attempted: int

    @property
    def mean(self) -> NDArray[np.float64]:
        return self.rows.mean(axis=0) if len(self.rows) else np.full(self.rows.shape[1], np.nan)

    @property
    def std(self) -> NDArray[np.float64]:
        return self.rows.std(axis=0) if len(self.rows) else np.full(self.rows.shape[1], np.nan)

    @property
    def median(self) -> NDArray[np.float64]:
        return np.median(self.rows, axis=0) if len(self.rows) else np.full(self.rows.shape[1], np.nan)


def summarise(rows: Sequence[NDArray[np.float64] | None], width: int) -> Summary:
    ok = np.array([r for r in rows if r is not None]).reshape(-1, width)
    return Summary(ok, len(rows) - len(ok), len(rows))


def summaries(results: Results, kind: str) -> dict[str, dict[float, Summary]]:
    """Per method and sigma: the statistics of ``kind`` ('intrinsics' or 'motion') over the trials that ran it."""
    width = len(PARAMETERS) if kind == 'intrinsics' else len(MOTION_ERRORS)
    out: dict[str, dict[float, Summary]] = {}
    for method in METHODS:
        for sigma, trials in results.items():
            rows = [getattr(t, kind)[method.name] for t in trials if method.name in getattr(t, kind)]
            if rows:
                out.setdefault(method.name, {})[sigma] = summarise(rows, width)
    return out


# --- figures -------------------------------------------------------------------------------------------

def _curve(per_sigma: dict[float, Summary], column: int, sigmas: Sequence[float]) -> tuple[list[float], list[float]]:
    """The positive-sigma points with a finite mean (the log axis has no room for sigma = 0's exact zeros)."""
    points = [(s, per_sigma[s].mean[column]) for s in sigmas if s > 0 and s in per_sigma]
    points = [(s, y) for s, y in points if np.isfinite(y) and y > 0]
    return [s for s, _ in points], [y for _, y in points]


def _legend_row(fig: Any, grid: Any, axes: list[Any]) -> None:
    """One legend for all panels, in its own row (common.figure's tight_layout then keeps it clear)."""
    handles: dict[str, Any] = {}  # label -> the first line drawn with it
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    legend_ax = fig.add_subplot(grid[-1, :])
    legend_ax.axis('off')
    legend_ax.legend(list(handles.values()), list(handles), loc='center', ncol=3, frameon=False, fontsize='small')


def draw_intrinsics(fig: Any, stats: dict[str, dict[float, Summary]], bound: NDArray[np.float64],
                    sigmas: Sequence[float]) -> None:
    """Figs. 2-5 in one 2x2 grid: the left columns (means) of the paper's figures, weighted solid, unweighted dashed."""
    grid = fig.add_gridspec(3, 2, height_ratios=(1, 1, 0.3))
    axes = []
    positive = [s for s in sigmas if s > 0]
    for k, parameter in enumerate(PARAMETERS):
        ax = fig.add_subplot(grid[k // 2, k % 2])
        axes.append(ax)
        for method in METHODS:
            if method.name not in stats or (k >= 2 and not method.principal_point):
                continue
            x, y = _curve(stats[method.name], k, sigmas)
            ax.plot(x, y, method.style, color=method.color, marker='o', markersize=3, label=method.name)
        ax.plot(positive, [bound[k] * s for s in positive], ':', color='k', label='Cramer-Rao bound (bundle adjustment)')
        ax.set_yscale('log')
        ax.set_xlim(0, max(sigmas) * 1.03)
        ax.set_xlabel('pixel noise std dev sigma (px)')
        ax.set_ylabel(f'mean relative error of {parameter} (%)')
        ax.set_title(f'{parameter} (Figs. {"2, 4" if k < 2 else "3, 5"})', fontsize='medium')
        ax.grid(True, which='both', alpha=0.3)
    _legend_row(fig, grid, axes)


def draw_motion(fig: Any, stats: dict[str, dict[float, Summary]], sigmas: Sequence[float]) -> None:
    """Figs. 6-7 (their left column, the means) side by side: one panel per motion error."""
    grid = fig.add_gridspec(2, 3, height_ratios=(1, 0.3))
    axes = []
    for k, (name, unit) in enumerate(MOTION_ERRORS):
        ax = fig.add_subplot(grid[0, k])
        axes.append(ax)
        for method in METHODS:
            if method.name in stats:
                x, y = _curve(stats[method.name], k, sigmas)
                ax.plot(x, y, method.style, color=method.color, marker='o', markersize=3, label=method.name)
        ax.set_yscale('log')
        ax.set_xlim(0, max(sigmas) * 1.03)
        ax.set_xlabel('pixel noise std dev sigma (px)')
        ax.set_ylabel(f'mean {name} ({unit})')
        ax.set_title(name, fontsize='medium')
        ax.grid(True, which='both', alpha=0.3)
    _legend_row(fig, grid, axes)


# --- tables and text -----------------------------------------------------------------------------------

def _cell(s: Summary, column: int) -> str:
    return '-' if not np.isfinite(s.mean[column]) else f'{s.mean[column]:.2f} ± {s.std[column]:.2f} ({s.median[column]:.2f})'


def _failed(s: Summary) -> str:
    return f'{s.failures}/{s.attempted}'


def numbers_table(stats: dict[str, dict[float, Summary]], sigmas: Sequence[float], columns: Sequence[str],
                  extra: tuple[str, Callable[[Summary], str]] | None = None) -> str:
    """Mean ± std (median) at the tabulated noise levels: the paper's right columns (std) as numbers."""
    rows = [[name, f'{sigma:g}', *[_cell(per_sigma[sigma], k) for k in range(len(columns))],
             *([extra[1](per_sigma[sigma])] if extra else []), _failed(per_sigma[sigma])]
            for sigma in sigmas for name, per_sigma in stats.items() if sigma in per_sigma]
    return common.table(['method', 'sigma (px)', *columns, *([extra[0]] if extra else []), 'failed'], rows)


def _flipped(s: Summary) -> str:
    """Trials whose translation came out reversed (> 90 deg off: the cheirality test chose -t)."""
    return f'{int(np.sum(s.rows[:, 0] > 90))}/{len(s.rows)}'


def failures_text(stats: dict[str, dict[float, Summary]], results: Results) -> str:
    """Which methods gave no answer, at which sigma, and what they raised."""
    failed = {name: {s: v for s, v in per_sigma.items() if v.failures} for name, per_sigma in stats.items()}
    failed = {name: per_sigma for name, per_sigma in failed.items() if per_sigma}
    if not failed:
        return 'No method failed in any trial.'

    def reasons(name: str) -> str:
        raised = Counter(t.failures[name] for trials in results.values() for t in trials if name in t.failures)
        return ', '.join(f'{count} {kind}' for kind, count in raised.most_common())

    parts = [f'{name}: ' + ', '.join(f'{v.failures}/{v.attempted} at {s:g} px' for s, v in sorted(per_sigma.items()))
             + f' ({reasons(name)})' for name, per_sigma in failed.items()]
    return ('Failures, left out of the means (NoSolution: the fit gave intrinsics no camera has, which ici refuses '
            'rather than returns; Degenerate: the pairs do not constrain every parameter): ' + '; '.join(parts) + '.')


def _ratio(stats: dict[str, dict[float, Summary]], a: str, b: str, sigmas: Sequence[float], columns: Sequence[int]) -> float:
    """Geometric mean over sigmas and columns of mean error a / mean error b (NaN when nothing compares)."""
    ratios = [stats[a][s].mean[c] / stats[b][s].mean[c] for s in sigmas for c in columns
              if s in stats.get(a, {}) and s in stats.get(b, {}) and stats[b][s].mean[c] > 0]
    ratios = [r for r in ratios if np.isfinite(r) and r > 0]
    return float(np.exp(np.mean(np.log(ratios)))) if ratios else float('nan')


def intrinsics_text(stats: dict[str, dict[float, Summary]], bound: NDArray[np.float64], sizes: Plan) -> str:
    """What Figs. 2-5's curves show here, against what the paper says of its own."""
    low = [s for s in sizes.sigmas if 0 < s <= 1.5]
    high = [s for s in sizes.sigmas if s > 1.5]
    focal, centre = (0, 1), (2, 3)
    zf_low, zf_high = (_ratio(stats, 'ZF 4p', 'SVD 4p', sigmas, centre) for sigmas in (low, high))
    zf_focal_low, zf_focal_high = (_ratio(stats, 'ZF 4p', 'SVD 4p', sigmas, focal) for sigmas in (low, high))
    weighting = _ratio(stats, 'SVD 4p, weighted', 'SVD 4p', low + high, range(4))
    weighting_5 = _ratio(stats, 'SVD 5p, weighted', 'SVD 5p', low + high, range(4))
    five = _ratio(stats, 'SVD 5p', 'SVD 4p', low + high, range(4))
    svd = stats['SVD 4p, weighted']
    centre_vs_focal = float(np.mean([np.mean(svd[s].mean[2:]) / np.mean(svd[s].mean[:2]) for s in low + high]))
    zero = sizes.sigmas[0]
    exact = max(float(np.nanmax(stats[m.name][zero].mean)) for m in METHODS
                if m.intrinsics and m.principal_point and zero in stats[m.name])
    bougnoux_0 = stats['Bougnoux (true pp)'][zero].mean
    ba = 'SVD 4p weighted + bundle adjustment'
    ba_vs_bound = {s: float(np.mean(stats[ba][s].mean / (bound * s))) for s in sizes.sigmas if s > 0 and s in stats[ba]}
    ba_median_vs_bound = {s: float(np.mean(stats[ba][s].median / (bound * s))) for s in ba_vs_bound}
    leaves = next((s for s, v in ba_vs_bound.items() if v > 1.3), None)
    svd_vs_bound = {s: float(np.mean(svd[s].mean / (bound * s))) for s in sizes.sigmas if s > 0}
    lines = [
        f'At sigma = 0 every Kruppa method and the refinement recover A exactly (largest mean error {exact:.1e} %); '
        f'Bougnoux\'s single focal length is off by {bougnoux_0[0]:.2f} % / {bougnoux_0[1]:.2f} % from alpha_u / alpha_v '
        'at any noise, since it cannot model the aspect ratio 840/770 (so its curves flatten at low noise).',
        f'ZF against SVD (both 4 unknowns, unweighted, as in Figs. 2-3): the mean principal-point error of ZF is '
        f'{zf_low:.1f}x SVD\'s for 0 < sigma <= 1.5 px and {zf_high:.1f}x above; on the focal lengths {zf_focal_low:.1f}x and '
        f'{zf_focal_high:.1f}x (geometric means over the sigmas). The paper finds the two "roughly the same" below 1.5 px and '
        'SVD better above; '
        + ('here ZF is already worse on the principal point at low noise' if zf_low > 1.3 else
           'here they are close at low noise, as in the paper')
        + (', and the gap widens with the noise.' if zf_high > 1.2 * zf_low else
           ', and the gap does not widen at high noise.'),
        f'Weighting by the covariance of F (Eqs. 31-32) multiplies SVD 4p\'s mean errors by {weighting:.2f} and SVD 5p\'s by '
        f'{weighting_5:.2f} (geometric mean over parameters and sigma > 0; the paper: it "generally reduces the error", '
        'and it suspects its own SVD weights, Sec. 6.2). 5 unknowns against 4: x'
        f'{five:.2f}. The principal point\'s relative error is {centre_vs_focal:.1f}x the focal lengths\' (weighted SVD 4p, '
        'mean over sigma)' + (', as the paper observes.' if centre_vs_focal > 1 else
                              ', unlike the paper, whose focal lengths are the more accurate.'),
        'Against the Cramer-Rao bound of the bundle adjustment (mean over the four parameters): weighted SVD 4p is at '
        + ', '.join(f'{v:.1f}x' for v in svd_vs_bound.values()) + ' the bound at sigma = '
        + ', '.join(f'{s:g}' for s in svd_vs_bound) + ' px; the refinement at '
        + ', '.join(f'{v:.2f}x' for v in ba_vs_bound.values()) + ' (its medians at '
        + ', '.join(f'{v:.2f}x' for v in ba_median_vs_bound.values()) + '). '
        + ('It stays within 1.3x of the bound at every sigma.' if leaves is None else
           f'It leaves the bound from {leaves:g} px on ({ba_vs_bound[leaves]:.1f}x; median {ba_median_vs_bound[leaves]:.1f}x)'
           + (': a few trials end in a wrong minimum, which the mean keeps and the median does not.'
              if ba_median_vs_bound[leaves] < 0.8 * ba_vs_bound[leaves] else '.')),
    ]
    return '\n\n'.join(lines)


def motion_text(stats: dict[str, dict[float, Summary]], intrinsics: dict[str, dict[float, Summary]], sizes: Plan) -> str:
    """What Figs. 6-7's curves show here, and how often the sign of t is lost."""
    mid = 1.0 if 1.0 in sizes.sigmas else sizes.sigmas[len(sizes.sigmas) // 2]
    top = max(sizes.sigmas)
    positive = [s for s in sizes.sigmas if s > 0]
    true_a, svd, zf, bougnoux = (stats[name] for name in ('true A', 'SVD 4p, weighted', 'ZF 4p', 'Bougnoux (true pp)'))
    translation_ratio = _ratio(stats, 'SVD 4p, weighted', 'true A', positive, (0,))
    rotation_5 = _ratio(stats, 'SVD 5p', 'SVD 4p', positive, (2,))

    def reversed_at(per_sigma: dict[float, Summary], sigma: float) -> str:
        return _flipped(per_sigma[sigma])

    errors = true_a[mid].rows[:, 0]
    bougnoux_error = intrinsics['Bougnoux (true pp)'][mid].mean
    share = float(errors[errors > 90].sum() / max(errors.sum(), 1e-12))  # of the true-A mean at mid, from reversals

    return ' '.join([
        f'The translation direction is the poorly observed part, as in the paper: at {mid:g} px its mean error is '
        f'{true_a[mid].mean[0]:.1f} deg with the true A, {svd[mid].mean[0]:.1f} deg with weighted SVD 4p and '
        f'{zf[mid].mean[0]:.1f} deg with ZF 4p; at {top:g} px {true_a[top].mean[0]:.1f}, {svd[top].mean[0]:.1f} and '
        f'{zf[top].mean[0]:.1f} deg. Over sigma > 0 the weighted SVD 4p A multiplies the true-A translation error by '
        f'{translation_ratio:.2f} (geometric mean)'
        + (': the error comes from the pixels, not from A (the paper\'s conclusion).' if translation_ratio < 1.5 else
           ': unlike the paper, A\'s error matters.'),
        f'{100 * share:.0f} % of the true-A mean at {mid:g} px comes from reversals: t pointing backwards (> 90 deg off, '
        f'the cheirality test choosing -t; medians in the table) in {reversed_at(true_a, mid)} trials with the true A '
        f'at {mid:g} px and {reversed_at(true_a, top)} at {top:g} px, and with Bougnoux\'s A (aspect ratio 1, focal '
        f'{bougnoux_error[0]:.0f} % / {bougnoux_error[1]:.0f} % off) in {reversed_at(bougnoux, mid)} already at {mid:g} px. '
        'The likely reason is the scene: with baselines ~1 % of the depths the parallax that fixes the sign of t is '
        '4-20 px, comparable with what a few % of focal error does to the rotational flow (8 deg is ~120 px, so 5 % is '
        '~6 px); so "rough estimates of the intrinsic calibration" (Sec. 7.1.2) do not suffice for t here.',
        f'The rotation axis is recovered to {svd[mid].mean[1]:.2f} deg (true A: {true_a[mid].mean[1]:.2f}) at {mid:g} px, '
        f'and the rotation angle to {svd[mid].mean[2]:.1f} % (true A: {true_a[mid].mean[2]:.1f} %); 5 unknowns multiply '
        f'the rotation-angle error by {rotation_5:.2f} against 4 (the paper: it is "less accurate, especially" with 5).',
    ])


def metric_statistics(trials: Sequence[Trial]) -> dict[str, NDArray[np.float64]]:
    """Per quantity, over all measurements of the trials that gave an A: mean, std, lower-bound mean, its std, medians.

    Fractions, as the paper prints them (bench.metric_errors gives %).
    """
    ok = [t for t in trials if t.metric is not None]
    out = {}
    for key in ('angle', 'length ratio'):
        est = np.concatenate([t.metric[key][0] for t in ok]) / 100
        low = np.concatenate([t.metric[key][1] for t in ok]) / 100
        out[key] = np.array([est.mean(), est.std(), low.mean(), low.std(), np.median(est), np.median(low)])
    return out


def _metric_cells(values: Sequence[float]) -> list[str]:
    """'estimated (lower bound)' for the mean and the std dev, as the paper prints them."""
    return [f'{values[0]:.4f} ({values[2]:.3g})', f'{values[1]:.4f} ({values[3]:.3g})']


def _trials_label(trials: Sequence[Trial]) -> str:
    failed = sum(t.metric is None for t in trials)
    done = len(trials) - failed
    return f'{done} trial{"" if done == 1 else "s"}' + (f', {failed} failed' if failed else '')


def table_3(results: Results, sizes: Plan) -> tuple[str, dict[float, dict[str, NDArray[np.float64]]]]:
    """The paper's layout: sigma, estimated A, angle and length-ratio errors (fractions; true A and R in parentheses)."""
    rows, measured = [], {}
    for sigma in sizes.table_3_sigmas:
        trials = [t for t in results[sigma] if t.metric_tried]
        ok = [t for t in trials if t.metric is not None]
        A = np.mean([[t.A[TABLE_3_METHOD][i, j] for i, j in ((0, 0), (1, 1), (0, 2), (1, 2))] for t in ok], axis=0)
        measured[sigma] = cells = metric_statistics(trials)
        rows.append([f'{sigma:g}', f'ici ({_trials_label(trials)})', ', '.join(f'{v:.1f}' for v in A),
                     *_metric_cells(cells['angle']), *_metric_cells(cells['length ratio'])])
        if sigma in PAPER_TABLE_3:
            A_paper, angles, ratios = PAPER_TABLE_3[sigma]
            rows.append(['', 'paper', ', '.join(f'{v:g}' for v in A_paper), *_metric_cells(angles), *_metric_cells(ratios)])
    headers = ['sigma (px)', 'source', 'estimated A: alpha_u, alpha_v, u0, v0', 'angles: mean', 'angles: std dev',
               'length ratios: mean', 'length ratios: std dev']
    return common.table(headers, rows), measured


def scaled_table(experiment: Run, measured: dict[float, dict[str, NDArray[np.float64]]], sizes: Plan) -> str:
    """Table 3's row at the focus sigma with Table 1's translations scaled: how the lower bound moves with the baseline."""
    focus_trials = [t for t in experiment.results[sizes.focus] if t.metric_tried]
    rows = [['1 (as above)', _trials_label(focus_trials), *_metric_cells(measured[sizes.focus]['angle'])[:1],
             *_metric_cells(measured[sizes.focus]['length ratio'])[:1]]]
    for scale, trials in experiment.scaled.items():
        cells = metric_statistics(trials)
        rows.append([f'{scale:g}', _trials_label(trials), *_metric_cells(cells['angle'])[:1],
                     *_metric_cells(cells['length ratio'])[:1]])
    _, angles, ratios = PAPER_TABLE_3[sizes.focus]
    rows.append(['paper', '', *_metric_cells(angles)[:1], *_metric_cells(ratios)[:1]])
    return common.table(['translations x', 'trials', 'angles: mean (lower bound)', 'length ratios: mean (lower bound)'], rows)


def table_3_text(measured: dict[float, dict[str, NDArray[np.float64]]], experiment: Run, sizes: Plan) -> str:
    sigma = sizes.focus
    angle, ratio = measured[sigma]['angle'], measured[sigma]['length ratio']
    paper_angle, paper_ratio = PAPER_TABLE_3[sigma][1], PAPER_TABLE_3[sigma][2]
    widest = max(experiment.scaled)
    scaled_angle = metric_statistics(experiment.scaled[widest])['angle']
    return ' '.join([
        f'At {sigma:g} px ici\'s mean angle error is {angle[0]:.3f} against the paper\'s {paper_angle[0]:.3f}, and '
        f'{angle[2]:.3f} against {paper_angle[2]:.3f} with the true A and R (length ratios: {ratio[0]:.3f} against '
        f'{paper_ratio[0]:.3f}, lower bound {ratio[2]:.3f} against {paper_ratio[2]:.3f}). The medians are smaller '
        f'({angle[4]:.3f} and {ratio[4]:.3f}; lower bounds {angle[5]:.3f} and {ratio[5]:.3f}): the errors are '
        'heavy-tailed, and a few measurements carry the means and the std devs.',
        ('The paper\'s point holds' if max(angle[0] / angle[2], ratio[0] / ratio[2]) < 1.3 else
         'Unlike in the paper, A matters here')
        + f': the self-calibrated A raises the error by a factor {angle[0] / angle[2]:.2f} for angles '
        f'and {ratio[0] / ratio[2]:.2f} for ratios over the lower bound (the paper: {paper_angle[0] / paper_angle[2]:.2f} '
        f'and {paper_ratio[0] / paper_ratio[2]:.2f}). ici misses the paper\'s absolute numbers because its lower bound, '
        'which no calibration can beat, is already larger. That bound is set by the parallax between the two views, and '
        'the paper gives the translations of Table 1 without their unit: ici reads them in the units of the depths (840 '
        'per focal length), so the baselines are ~1 % of the depths. With the translations scaled (same rotations, '
        f'{sigma:g} px), the lower bound for angles goes from {angle[2]:.3f} to {scaled_angle[2]:.3f} at '
        f'x{widest:g} (the paper: {paper_angle[2]:.3f})'
        + (', so the gap is consistent with a different, unstated baseline-to-depth ratio rather than an error in the '
           'measurement (an inference; the paper does not say).' if scaled_angle[2] < 0.5 * angle[2] else
           ': the baseline does not explain the gap, which stays open.')
        + ' The paper\'s own A at sigma = 0 is not exact (840.732 for 840), ici\'s is.',
    ])


# --- the section ---------------------------------------------------------------------------------------

def build(context: common.Context) -> str:
    sizes = plan(context)
    with common.stopwatch() as elapsed:
        experiment = run(context, sizes)
    results, bound = experiment.results, experiment.bound
    intrinsics = summaries(results, 'intrinsics')
    motion = summaries(results, 'motion')
    curve_sigmas = list(sizes.sigmas)
    intrinsics_figure = common.figure(
        context, 'selfcalib_intrinsics', lambda fig: draw_intrinsics(fig, intrinsics, bound, curve_sigmas),
        size=(11.0, 9.0), alt='relative error of the intrinsics against pixel noise')
    motion_figure = common.figure(context, 'selfcalib_motion', lambda fig: draw_motion(fig, motion, curve_sigmas),
                                  size=(13.0, 4.8), alt='motion errors against pixel noise')
    table_3_markdown, measured = table_3(results, sizes)
    tabulated = [s for s in TABULATED_SIGMAS if s in sizes.sigmas] or [max(sizes.sigmas)]
    grid = ', '.join(f'{s:g}' for s in sizes.sigmas)
    intrinsic_stats = {m.name: intrinsics[m.name] for m in METHODS if m.intrinsics}
    return '\n\n'.join([
        'The synthetic experiment of Sec. 7.1 on ici\'s rendering of its scene (`ici_geometry.scene.kruppa_sequence`: '
        '640x480, alpha_u 840, alpha_v 770, principal point (310, 270), zero skew; the three chained motions of Table 1, '
        'four views, all six fundamental matrices estimated with their covariances by `estimate_fundamental`; 300 points at '
        'depths of 20-100 focal lengths; Gaussian noise of std dev sigma on every pixel coordinate). '
        f'Per sigma in {{{grid}}} px (the paper: 0 to 4 px): {sizes.trials} trials, each a new point set (the paper: 100; '
        'here trial k has the same points at every sigma, and its noise is one standard normal draw times sigma); '
        f'the bundle-adjustment refinement (`calibrate_from_tracks`: robust F, weighted SVD 4p, then K, poses and points '
        f'refined together, ~0.1-2 s a trial) on the first {sizes.expensive_trials} of them. The Cramer-Rao bound is that '
        f'of the bundle adjustment at the true scene (expected mean |error| = sqrt(2/pi) x its std), averaged over '
        f'{sizes.bound_seeds} scenes; it is linear in sigma. Methods and references are bench/selfcalib.py\'s. '
        f'The run took {elapsed():.0f} s.',
        '### Intrinsic parameters against noise (Figs. 2-5)',
        'Plotted: the mean over the trials of |estimate - truth| / truth in %, the left columns of Figs. 2-5 (weighted: solid, '
        'Figs. 4-5; unweighted: dashed, Figs. 2-3; ici weights the SVD method only, so ZF is unweighted in both). Unlike '
        'the paper, no "very large error values" are left out, so a diverged trial lifts a mean; sigma = 0 is off the log '
        'axis. Bougnoux gets the true principal point and a single focal length, compared with both alpha_u and alpha_v.',
        intrinsics_figure,
        intrinsics_text(intrinsics, bound, sizes),
        failures_text(intrinsic_stats, experiment.results),
        'Mean ± std (median), % of the true value, at ' + ' and '.join(f'{s:g}' for s in tabulated) + ' px:',
        numbers_table(intrinsic_stats, tabulated, PARAMETER_NAMES),
        '### Motion from the self-calibrated A (Figs. 6-7)',
        'The motion of Table 1\'s first row (view 0 to view 1) from E = A^T F A (Eq. 8) with each method\'s A and the '
        'pair\'s estimated F, decomposed by SVD with the cheirality test on F\'s inliers '
        '(`ici_selfcalib.essential.motion_from_fundamental`; the paper uses Zhang\'s method, which also refines the five '
        'motion parameters on the reprojection error: ici\'s decomposition is linear only). Errors: the angle between the '
        'true and recovered translation directions (deg), between the rotation axes (deg), and the relative error of the '
        'rotation angle (%); means over the same trials as above ("true A": the exact intrinsics, the paper\'s reference).',
        motion_figure,
        motion_text(motion, intrinsics, sizes),
        'Mean ± std (median) at ' + ' and '.join(f'{s:g}' for s in tabulated) + ' px:',
        numbers_table(motion, tabulated, [f'{name} ({unit})' for name, unit in MOTION_ERRORS],
                      extra=('t reversed', _flipped)),
        '### Metric measurements (Table 3)',
        f'Per sigma of the paper\'s Table 3, {sizes.metric_trials} trials, each with 100 random angles and 100 random length '
        'ratios between segments of the scene\'s points, measured from views 0 and 3 (the widest baseline; the paper does '
        'not say which pair) with the weighted SVD 4p A and R from E (Eqs. 34-37, `ici_selfcalib.metric.TwoViewMetric`), '
        'and, in parentheses, with the true A and R (the paper\'s lower bound). Relative errors as fractions, as the paper '
        'prints them; ici\'s A is the mean over the trials, the paper\'s is one run. The paper\'s rows are quoted from its '
        'Table 3.',
        table_3_markdown,
        f'The same row ({sizes.focus:g} px, weighted SVD 4p A) with Table 1\'s translations scaled, '
        f'{sizes.scale_trials} trials each (same rotations, seeds and noise draws; the visibility test keeps a slightly '
        'different point set):',
        scaled_table(experiment, measured, sizes),
        table_3_text(measured, experiment, sizes),
    ])
