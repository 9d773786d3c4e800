"""The anchors: the benchmark tables the project records in bench/*.md, and pose accuracy recomputed in this run.

Two kinds of numbers, kept apart in the text:

* recorded: the key tables of bench/pose.md, pose_speed.md, selfcalib.md, structure.md and load.md,
  read from those files when the report is built (their own runs take 1.5 to 20 minutes each and
  are not repeated here), each with the command, machine and commit its file records, and a
  verdict per target it states; the targets missed, and why, come first;
* computed in this run: median pose error against the number of landmarks n and the pixel noise
  sigma for ici's estimate_pose (four unknown intrinsics, and 'f' with the true principal point)
  beside OpenCV's SQPNP, the DLT and the maximum-likelihood oracle, through bench/pose.py's own
  adapters, scene distribution and metric (``pose.METHODS``, ``pose.random_problem``, ``pose.evaluate``).
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from report_parts import common
from report_parts.common import BENCH, REPO, Context

TITLE = 'The anchors: recorded benchmarks, and pose accuracy against OpenCV in this run'

# ---------------------------------------------------------------- bench/pose.py as a module

OPTIONAL_TOOLS = ('poselib', 'pycolmap')  # requirements/bench.txt: without them their methods are left out


def installed(name: str) -> bool:
    """Whether a module can be imported, without importing it."""
    return importlib.util.find_spec(name) is not None


def pose_bench() -> Any:
    """bench/pose.py as a module (without PoseLib and pycolmap its methods that need them are left out)."""
    return common.bench_module('pose')


# ---------------------------------------------------------------- the sweeps computed in this run

N_SWEEP = (6, 8, 10, 15, 20, 30, 50, 100)  # landmarks, at SIGMA_AT (6: the DLT's minimum)
SIGMA_SWEEP = (0.25, 0.5, 1.0, 2.5, 5.0)  # px, at N_AT
N_AT, SIGMA_AT = 20, 1.0
FAMILIES = {False: 'aspect fy/fx 0.9-1.1 (four unknowns)', True: 'square pixels (fy = fx)'}

ICI, ICI_F, ML = 'ici (fx fy u0 v0)', 'ici (f, true pp)', 'ML resection (oracle start)'
SQPNP, SQPNP_STALE, DLT = 'OpenCV SQPNP, true K (oracle)', 'OpenCV SQPNP, stale K', 'DLT + RQ'
P4PF, COLMAP = 'PoseLib p4pf (true pp)', 'pycolmap abs. pose + focal (true pp)'
# bench/pose.py's method names, the tool each needs beyond OpenCV, and how the figures draw it
PLOTTED: dict[str, tuple[str | None, dict[str, Any]]] = {
    ICI: (None, {'color': 'C0', 'marker': 'o', 'lw': 2.2}),
    ICI_F: (None, {'color': 'C1', 'marker': 's', 'lw': 2.2}),
    DLT: (None, {'color': 'C2', 'marker': '^', 'lw': 1.2}),
    ML: (None, {'color': 'k', 'ls': ':', 'lw': 1.5}),
    SQPNP: (None, {'color': 'C3', 'marker': 'v', 'ls': '--', 'lw': 1.2}),
    SQPNP_STALE: (None, {'color': 'C3', 'marker': 'x', 'ls': '-.', 'lw': 1.2}),
    P4PF: ('poselib', {'color': 'C4', 'marker': 'D', 'lw': 1.2}),
    COLMAP: ('pycolmap', {'color': 'C5', 'marker': 'P', 'lw': 1.2}),
}

Row = tuple[float, float, float, float] | None  # pose.evaluate: rot deg, centre %, focal %, us; None: no answer


@dataclass(frozen=True)
class Cell:
    """One point of a sweep: the scene family (square pixels or not), the landmarks and the pixel noise."""

    square: bool
    n: int
    sigma: float


Results = dict[Cell, dict[str, list[Row]]]


def sweep_cells() -> list[Cell]:
    """Both sweeps, both scene families; the point they share is computed once."""
    pairs = sorted({(n, SIGMA_AT) for n in N_SWEEP} | {(N_AT, sigma) for sigma in SIGMA_SWEEP})
    return [Cell(square, n, sigma) for square in FAMILIES for n, sigma in pairs]


def run_cell(pose: Any, cell: Cell, methods: Sequence[str], trials: int, seed: int) -> dict[str, list[Row]]:
    """Every method on the same scenes of one cell, with bench/pose.py's distribution and metric."""
    # a generator per cell: a cell's scenes do not depend on which cells ran before it
    rng = np.random.default_rng([seed, int(cell.square), cell.n, round(100 * cell.sigma)])
    cases = [pose.Case(pose.random_problem(rng, cell.n, sigma=cell.sigma, square=cell.square), cell.sigma)
             for _ in range(trials)]
    return {name: [pose.evaluate(pose.METHODS[name][0], case) for case in cases]
            for name in methods if cell.n >= pose.METHODS[name][1]}


def run_sweeps(context: Context, pose: Any, methods: Sequence[str], trials: int) -> Results:
    """The sweeps, with a progress line every few cells."""
    cells = sweep_cells()
    tick = context.counter(f'pose cells ({trials} scenes each)', len(cells))
    results = {}
    for done, cell in enumerate(cells, 1):
        results[cell] = run_cell(pose, cell, methods, trials, context.seed)
        tick(done)
    return results


def answers(rows: Sequence[Row]) -> list[tuple[float, float, float, float]]:
    """The answers (as bench/pose.py's summarize counts them: finite rotation), however far off."""
    return [row for row in rows if row is not None and np.isfinite(row[0])]


def median(rows: Sequence[Row], column: int) -> float:
    """Median of one metric over the answers; nan if there are none."""
    good = answers(rows)
    return float(np.median([row[column] for row in good])) if good else float('nan')


def series(results: Results, square: bool, axis: str, method: str, column: int) -> tuple[list[float], list[float]]:
    """(x, median) along one sweep, the cells where the method ran and answered."""
    grid = N_SWEEP if axis == 'n' else SIGMA_SWEEP
    cells = [Cell(square, x, SIGMA_AT) if axis == 'n' else Cell(square, N_AT, x) for x in grid]
    points = [(x, median(results[c][method], column)) for x, c in zip(grid, cells, strict=True) if method in results[c]]
    points = [(x, y) for x, y in points if np.isfinite(y) and y > 0]  # log axes
    return [x for x, _ in points], [y for _, y in points]


def draw_sweep(results: Results, methods: Sequence[str], axis: str) -> Callable[[Any], None]:
    """A 2x2 figure: rotation and centre error (rows) for the two scene families (columns), log-log."""

    def draw(fig: Any) -> None:
        grid = fig.subplots(2, 2, sharex=True, sharey='row')
        for col, square in enumerate(FAMILIES):
            for row, (column, label) in enumerate(((0, 'median rotation error (deg)'), (1, 'median centre error (%)'))):
                ax = grid[row, col]
                for method in methods:
                    x, y = series(results, square, axis, method, column)
                    ax.plot(x, y, label=method, ms=4, **PLOTTED[method][1])
                ax.set_xscale('log')
                ax.set_yscale('log')
                ax.grid(True, which='both', alpha=0.3)
                if col == 0:
                    ax.set_ylabel(label)
                if row == 1:
                    ax.set_xlabel('landmarks n' if axis == 'n' else 'pixel noise sigma (px)')
            fixed = f'sigma = {SIGMA_AT:g} px' if axis == 'n' else f'n = {N_AT}'
            grid[0, col].set_title(f'{FAMILIES[square]}, {fixed}', fontsize=10)
        grid[0, 1].legend(fontsize=7, loc='upper right' if axis == 'n' else 'lower right', ncol=1)
        x_ticks = N_SWEEP if axis == 'n' else SIGMA_SWEEP
        for ax in grid[1]:
            ax.set_xticks(x_ticks, [f'{x:g}' for x in x_ticks])
            ax.minorticks_off()  # the grid's own ticks only: log minor labels would crowd them

    return draw


def cell_text(rows: Sequence[Row]) -> str:
    """'rot / centre' medians of one cell, or the failures if nothing answered."""
    good = answers(rows)
    if not good:
        return f'- ({len(rows)} failed)'
    return f'{median(rows, 0):.3f} / {median(rows, 1):.2f}'


def sweep_table(results: Results, square: bool, methods: Sequence[str]) -> str:
    """This run's medians along n (sigma fixed), with failures and time per solve."""
    shown = (6, 10, 20, 50, 100)
    rows = []
    for method in methods:
        cells = [Cell(square, n, SIGMA_AT) for n in shown]
        line = [results[c][method] if method in results[c] else None for c in cells]
        all_rows = [r for c in sweep_cells() if c.square == square and method in results[c] for r in results[c][method]]
        failed = sum(1 for r in all_rows if r is None or not np.isfinite(r[0]))
        at = results[Cell(square, N_AT, SIGMA_AT)][method]
        rows.append([method, *[cell_text(r) if r is not None else 'n/a' for r in line],
                     f'{failed} of {len(all_rows)}', f'{median(at, 3):.0f}'])
    headers = ['method', *[f'n = {n}' for n in shown], 'no answer (all cells)', f'us/solve (n = {N_AT})']
    return common.table(headers, rows)


def ratio_range(results: Results, square: bool, ours: str, reference: str, min_n: int = 10) -> tuple[float, float, str]:
    """Min and max over the cells (n >= min_n) of ours / reference median rotation error, and where the max is."""
    ratios = {(c.n, c.sigma): median(rows[ours], 0) / median(rows[reference], 0)
              for c, rows in results.items() if c.square == square and c.n >= min_n}
    worst = max(ratios, key=lambda key: ratios[key])
    return min(ratios.values()), ratios[worst], f'n = {worst[0]}, sigma = {worst[1]:g} px'


# ---------------------------------------------------------------- reading the recorded files


def read_recorded(name: str) -> str:
    """bench/<name>.md as the project last recorded it."""
    return (BENCH / f'{name}.md').read_text()


def heading_level(line: str) -> int:
    """1 for '# x', 2 for '## x', ...; 0 for a line that is not a heading."""
    match = re.match(r'(#+) ', line)
    return len(match.group(1)) if match else 0


def section(text: str, heading: str) -> str:
    """The body under the first heading that starts with ``heading``, to the next heading of its level or higher."""
    lines = text.splitlines()
    for start, line in enumerate(lines):
        level = heading_level(line)
        if level and line.lstrip('#').strip().startswith(heading.lstrip('#').strip()):
            end = next((i for i in range(start + 1, len(lines)) if 0 < heading_level(lines[i]) <= level), len(lines))
            return '\n'.join(lines[start + 1:end])
    raise KeyError(f'no heading {heading!r}')


def tables(body: str) -> list[tuple[list[str], list[list[str]]]]:
    """Every pipe table in a Markdown body, as (headers, rows) of stripped cells."""
    found, current = [], []
    for line in [*body.splitlines(), '']:
        if line.strip().startswith('|'):
            current.append([cell.strip() for cell in line.strip().strip('|').split('|')])
        elif current:
            found.append((current[0], current[2:]))  # current[1] is the |---| line
            current = []
    return found


def first_table(body: str) -> tuple[list[str], list[list[str]]]:
    """The first pipe table of a Markdown body."""
    return tables(body)[0]


def paragraphs(body: str) -> list[str]:
    """The text paragraphs of a body (no tables, headings or bullets)."""
    blocks = [block.strip() for block in re.split(r'\n\s*\n', body)]
    return [b for b in blocks if b and not b.startswith(('|', '#', '- '))]


def number(cell: str) -> float:
    """The first number in a cell ('3.1 ms' -> 3.1, '100.0%' -> 100.0); nan if there is none."""
    match = re.search(r'-?\d+(?:\.\d+)?(?:e-?\d+)?', cell)
    return float(match.group()) if match else float('nan')


def row_named(rows: Sequence[Sequence[str]], first: str) -> list[str]:
    """The row whose first cell is ``first``."""
    return list(next(row for row in rows if row[0] == first))


def git(*args: str) -> str | None:
    """git's output in the repository, or None where git or the history is not there."""
    try:
        done = subprocess.run(['git', *args], cwd=REPO, capture_output=True, text=True, timeout=20, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip()


SCRIPTS = {'pose': 'pose.py', 'pose_speed': 'pose.py', 'selfcalib': 'selfcalib.py', 'structure': 'structure.py',
           'load': 'load.py'}
PACKAGES = ('ici_geometry', 'ici_localizer', 'ici_selfcalib')


def recorded_lines(text: str) -> list[str]:
    """What a file says about how and where it was made (its 'Made by', command, machine and run-time lines)."""
    keep = [line.strip() for line in text.splitlines()
            if line.startswith(('Made by', 'Machine:', 'Total run time', '`python bench/'))]
    # bench/load.md's command line runs on into the method description: its first sentence is the provenance
    return [line.split('. ', 1)[0] + '.' if line.startswith('`') else line for line in keep]


def provenance(name: str, text: str) -> str:
    """Where a recorded table comes from: its file, its own run's command and machine, its commit and date."""
    said = ' '.join(recorded_lines(text))
    out = (f'*Recorded, not rerun here:* measured by its own run of `bench/{SCRIPTS[name]}` and copied from '
           f'`bench/{name}.md`, which says: "{said}"')
    last = git('log', '-1', '--format=%h %ad', '--date=short', '--', f'bench/{name}.md')
    if last:
        commit, date = last.split()
        since = git('rev-list', '--count', f'{commit}..HEAD', '--', *PACKAGES, f'bench/{SCRIPTS[name]}')
        out += f' Last recorded in commit `{commit}` on {date}'
        out += f'; {since} commits have changed {", ".join(PACKAGES)} or the script since.' if since else '.'
        if git('status', '--porcelain', '--', f'bench/{name}.md'):
            out += ' (The working copy of the file differs from that commit.)'
    return out + script_check(SCRIPTS[name])


def script_check(script: str) -> str:
    """A warning when the benchmark script that makes a file does not even compile (so the file cannot be remade)."""
    path = BENCH / script
    try:
        compile(path.read_text(), str(path), 'exec')
    except SyntaxError as error:
        return (f' **bench/{script} does not compile as it stands** ({error.msg}): the file cannot '
                'be regenerated until the script is fixed.')
    return ''


# ---------------------------------------------------------------- targets: verdicts and reasons


def verdict(target: str, measured: str) -> str:
    """'met', 'not met', or what kind of row it is, from a summary row's target and measured text."""
    if 'not met' in measured:
        return 'not met'
    if target.startswith('('):  # '(how far)', '(design check)': context the files give, no target
        return 'context, no target'
    head = measured.split('(')[0]  # the measured values; what follows in parentheses is context
    limit = re.search(r'(?:within|at most) (\d+(?:\.\d+)?)x', target)
    if limit:
        values = [float(v) for v in re.findall(r'(\d+(?:\.\d+)?)x', head)]
        inliers = re.search(r'same inliers in (\d+)%', measured)
        ok = bool(values) and max(values) <= float(limit.group(1)) and (inliers is None or inliers.group(1) == '100')
        return 'met' if ok else 'not met'
    limit = re.search(r'at most (\d+(?:\.\d+)?) us', target)
    if limit:
        return 'met' if number(head) <= float(limit.group(1)) else 'not met'
    if 'no worse than' in target and ' vs ' in measured:
        ours, theirs = ([float(v) for v in re.findall(r'\d+\.\d+', part)] for part in measured.split(' vs ', 1))
        return 'met' if all(a <= b for a, b in zip(ours, theirs, strict=True)) else 'not met'
    wrong = re.search(r'(\d+) returned (?:wrong|with a larger error)', measured)
    if wrong:
        return 'met' if wrong.group(1) == '0' else 'not met'
    return 'qualitative, not judged'


def summary_rows(text: str) -> list[list[str]]:
    """A file's 'Summary against the targets' rows with a verdict column."""
    _, rows = first_table(section(text, 'Summary against the targets'))
    return [[target, measured, verdict(target, measured)] for target, measured in rows]


@dataclass(frozen=True)
class Load:
    """One case of bench/load.md's grid."""

    selfcalib: str
    ransac: str
    rate: float
    landmarks: int
    posed: float
    p50: float
    p99: float
    maximum: float
    node_p99: float
    skipped: int
    cpu: float


def load_grid(text: str) -> list[Load]:
    """bench/load.md's rate x landmarks x setting table."""
    headers, rows = first_table(text)
    at = {name: headers.index(name) for name in headers}
    return [Load(row[at['self-calibration']], row[at['RANSAC']], number(row[at['rate']]), int(number(row[at['landmarks']])),
                 number(row[at['posed']]), number(row[at['latency p50']]), number(row[at['p99']]), number(row[at['max']]),
                 number(row[at['node p99']]), int(number(row[at['skipped (queue)']])), number(row[at['localizer CPU']]))
            for row in rows]


def load_targets(grid: Sequence[Load]) -> list[list[str]]:
    """The load target (bench/load.py's rule: at 100 Hz and 50 landmarks every frame posed, p99 < 5 ms), from the grid."""
    rows = []
    for case in grid:
        if case.rate == 100 and case.landmarks == 50:
            met = case.posed == 100.0 and case.p99 < 5.0
            rows.append([f'100 Hz, 50 landmarks, self-calibration {case.selfcalib}, RANSAC {case.ransac}: every frame '
                         'posed, publish-to-pose p99 < 5 ms', f'{case.posed:.1f}% posed, p99 {case.p99:.1f} ms '
                         f'(node {case.node_p99:.1f} ms)', 'met' if met else 'not met'])
    return rows


def outlier_reason(pose_text: str) -> str:
    """Why the 30 % outlier target is missed, from bench/pose.md's outlier table."""
    _, rows = first_table(section(pose_text, '30% gross outliers'))
    robust = number(next(r for r in rows if r[0].startswith('15 of 50'))[2])
    oracle = number(next(r for r in rows if r[0].startswith('the 35 clean'))[2])
    return (f'RANSAC costs {robust:.2f}x, and the oracle that knows the outliers and solves on the 35 clean landmarks '
            f'alone costs {oracle:.2f}x: what the outliers cost is the information of the 15 lost landmarks, '
            'sqrt(50/35) = 1.20x, and outlier rejection adds nothing to it. The 1.2x target sits at that information '
            'limit, so the second decimal is the sampling noise of 200 scenes.')


def focal_ransac_reason(speed_text: str) -> str:
    """Why 'f' loses to p4pf in a RANSAC loop, from bench/pose_speed.md's 'f' table."""
    _, rows = first_table(section(speed_text, "'f' (true principal point) in a RANSAC loop"))
    ici, poselib = row_named(rows, 'ici P4Pf (Python)'), row_named(rows, 'PoseLib p4pf (C++)')
    return (f'the loop, its scoring and its seeds are the same and so is the work ({ici[4]} vs {poselib[4]} samples, '
            f'median; rotation error {ici[5]} vs {poselib[5]} deg); the difference is the minimal solver: ici\'s P4Pf '
            f'runs in Python, {ici[2]} us per solve against PoseLib\'s C++ {poselib[2]} us. The four-unknown solver is '
            'compiled (numba kernels); P4Pf, which only the \'f\' option uses, is not yet.')


def node_reason(structure_text: str) -> str:
    """Why the node case misses 1.1x of the oracle, from bench/structure.md's synthetic table."""
    _, rows = first_table(section(structure_text, 'Synthetic'))
    error = {(r[0], r[1], r[2]): number(r[3]) for r in rows}
    refused = [int(number(r[5])) for r in rows if r[2] == 'node case: ici with the localized poses and K']
    cells = {(v, s) for v, s, _ in error}

    def span(method: str) -> str:
        ratios = [error[(v, s, method)] / error[(v, s, 'ici, K known')] for v, s in cells]
        return f'{min(ratios):.2f}-{max(ratios):.2f}x'

    return ('the node case triangulates with the poses and K that estimate_pose localized from 20 landmarks per view; '
            'the oracle has the true ones, so the node case inherits the localization error. The DLT with the same '
            f'localized cameras is {span("node case: DLT, cameras localized per view")} the oracle, ici '
            f'{span("node case: ici with the localized poses and K")}: the gap is the localization\'s, not the '
            f'triangulation\'s, and no method here gets within 1.1x from those cameras. ici\'s fit test also refuses '
            f'{min(refused)}-{max(refused)} of 40 trials per cell (the localized poses are off by more than the pixel '
            'noise explains), where the DLT answers.')


def tracks_reason(structure_text: str) -> str:
    """Why Sec. 6.2's 'failures refused' is missed: bench/structure.md's own words, and its noise-free wrong answers."""
    body = section(structure_text, 'Sec. 6.2')
    said = paragraphs(body)[0]
    said = said[said.index('With noise'):] if 'With noise' in said else said  # the reading, not the scene
    _, rows = first_table(body)
    # without noise an answer is exact or wrong: returned minus exact is what should have been refused
    wrong = [f'{int(number(r[3]) - number(r[4]))} of {r[3].split(" of ")[-1]} scenes, views {r[0]}, {r[1]} points'
             for r in rows if number(r[2]) == 0 and number(r[3]) > number(r[4])]
    noise_free = (f'Without noise the miss is real: answers returned that are wrong and should have been refused '
                  f'({"; ".join(wrong)}).') if wrong else 'Without noise no wrong answer was returned.'
    return (f'bench/structure.md reads its rows so: "{said}" By that reading the noisy rows above 2 % are the '
            'conditioning of the problem rather than wrong answers: there the 2 % criterion fails, not the solver (the '
            f'file gives no bound to check that against). {noise_free}')


def reason(target: str, recorded: dict[str, str]) -> str:
    """Why a target is missed; the reasons are computed from (or quoted from) the recorded files."""
    if target.startswith('30% outliers'):
        return outlier_reason(recorded['pose'])
    if target.startswith("'f', true pp: faster than p4pf"):
        return focal_ransac_reason(recorded['pose_speed'])
    if target.startswith('node case'):
        return node_reason(recorded['structure'])
    if target.startswith('Sec. 6.2'):
        return tracks_reason(recorded['structure'])
    return 'the benchmark\'s file gives no reason.'


def missed_section(verdicts: dict[str, list[list[str]]], recorded: dict[str, str]) -> str:
    """Every recorded target not met, with what was measured, and one reason per kind of target."""
    lines, explained = [], set()
    for name, rows in verdicts.items():
        for target, measured, judged in rows:
            if judged != 'not met':
                continue
            kind = target.split(',')[0].split(':')[0]  # rows of one target at several sizes share one reason
            lines.append(f'- `bench/{name}.md`: **{target}**: {measured}.')
            if kind not in explained:
                explained.add(kind)
                lines.append(f'  Why: {reason(target, recorded)}')
    judged = [row[2] for rows in verdicts.values() for row in rows]
    intro = (f'Of the target rows the recorded benchmarks state, {judged.count("met")} are met and '
             f'{judged.count("not met")} are not '
             '(the verdicts are this section\'s reading of each file\'s summary table: a ratio at most its limit, '
             'every listed value; the files\' own "not met" kept). The misses:')
    return intro + '\n\n' + '\n'.join(lines) if lines else 'Every target the recorded benchmarks state is met.'


# ---------------------------------------------------------------- the recorded subsections


def pose_recorded(text: str, verdicts: list[list[str]]) -> str:
    """bench/pose.md: its targets, one synthetic cell with every tool, the outlier and real-view tables."""
    cell_headers, cell_rows = first_table(section(section(text, 'Synthetic, aspect'), 'n = 10, sigma = 1.0 px'))
    outlier_headers, outlier_rows = first_table(section(text, '30% gross outliers'))
    real_headers, real_rows = first_table(section(text, 'Real VGG views'))
    keep = (ICI, ICI_F, SQPNP, SQPNP_STALE, ML, P4PF)
    real_rows = [row for row in real_rows if row[0].split(': ', 1)[-1] in keep]
    return '\n\n'.join([
        provenance('pose', text),
        common.table(['target', 'measured', 'verdict'], verdicts),
        'One synthetic cell with every method, PoseLib and pycolmap included (n = 10, sigma = 1 px, aspect 0.9-1.1, '
        '200 trials; the square-pixel methods are misspecified here, the file has the square-pixel draws too):',
        common.table(cell_headers, cell_rows),
        '30 % gross outliers (n = 50, sigma = 1 px):',
        common.table(outlier_headers, outlier_rows),
        'Real views of the VGG sets (ground truth from their P; the file has every method):',
        common.table(real_headers, real_rows),
    ])


def speed_recorded(text: str, verdicts: list[list[str]]) -> str:
    """bench/pose_speed.md: targets, the speed table and the 'f' RANSAC loop."""
    speed_headers, speed_rows = first_table(section(text, 'Speed'))
    focal_headers, focal_rows = first_table(section(text, "'f' (true principal point) in a RANSAC loop"))
    kernels = next((line for line in text.splitlines() if line.startswith('Kernels:')), '')
    return '\n\n'.join([
        provenance('pose_speed', text),
        common.table(['target', 'measured', 'verdict'], verdicts),
        'Time per solve, the methods alternating scene by scene (the file\'s section "Speed"):',
        common.table(speed_headers, speed_rows),
        "'f' (true principal point) inside one RANSAC loop, three minimal solvers (n = 50, 30 % outliers):",
        common.table(focal_headers, focal_rows),
        kernels,
    ])


def cramer_rao_ratio(rows: Sequence[Sequence[str]]) -> tuple[float, float]:
    """Min and max over the four intrinsics of the bundle adjustment's mean error / the Cramer-Rao bound."""
    adjusted = row_named(rows, 'SVD 4p weighted + bundle adjustment')
    bound = row_named(rows, 'Cramer-Rao bound of the bundle adjustment (expected)')
    ratios = [number(a) / number(b) for a, b in zip(adjusted[1:5], bound[1:5], strict=True)]
    return min(ratios), max(ratios)


def selfcalib_recorded(text: str) -> str:
    """bench/selfcalib.md: sigma = 1 px, and the real data (no pass/fail targets in that file)."""
    headers, rows = first_table(section(text, 'sigma = 1.0 px'))
    low, high = cramer_rao_ratio(rows)
    real = tables(section(text, 'Real data'))
    return '\n\n'.join([
        provenance('selfcalib', text),
        'The file states no pass/fail targets: it compares with the paper (its Table 3) and with the Cramer-Rao bound. '
        f'At sigma = 1 px the bundle adjustment\'s mean errors are {low:.2f}-{high:.2f}x that bound (over the four '
        'intrinsics).',
        'Sec. 7.1 scenario, sigma = 1 px, relative errors in %, mean +- std over 40 trials:',
        common.table(headers, rows),
        'Real data:',
        *[common.table(h, r) for h, r in real],
    ])


def structure_recorded(text: str, verdicts: list[list[str]]) -> str:
    """bench/structure.md: targets, the sigma = 1 px synthetic rows, the real views and Sec. 6.2."""
    headers, rows = first_table(section(text, 'Synthetic'))
    real_headers, real_rows = first_table(section(text, 'Real views'))
    tracks_headers, tracks_rows = first_table(section(text, 'Sec. 6.2'))
    return '\n\n'.join([
        provenance('structure', text),
        common.table(['target', 'measured', 'verdict'], verdicts),
        'Structure from known poses, sigma = 1 px rows (the file has 0.5 and 2 px too):',
        common.table(headers, [row for row in rows if row[1] == '1.0']),
        'Real views, the VGG sets\' cameras as known poses:',
        common.table(real_headers, real_rows),
        'Sec. 6.2, poses and structure from tracks alone, every intrinsic unknown:',
        common.table(tracks_headers, tracks_rows),
    ])


def draw_load(grid: Sequence[Load]) -> Callable[[Any], None]:
    """Latency (p50, p99) and the localizer's CPU against the frame rate, one column per setting."""
    settings = list(dict.fromkeys((case.selfcalib, case.ransac) for case in grid))
    sizes = sorted({case.landmarks for case in grid})

    def draw(fig: Any) -> None:
        axes = fig.subplots(2, len(settings), sharex=True, sharey='row', squeeze=False)
        for col, (selfcalib, ransac) in enumerate(settings):
            for k, size in enumerate(sizes):
                cases = sorted((c for c in grid if (c.selfcalib, c.ransac, c.landmarks) == (selfcalib, ransac, size)),
                               key=lambda c: c.rate)
                rates = [c.rate for c in cases]
                axes[0, col].plot(rates, [c.p50 for c in cases], color=f'C{k}', marker='o', ms=3, label=f'{size} lm p50')
                axes[0, col].plot(rates, [c.p99 for c in cases], color=f'C{k}', marker='s', ms=3, ls='--',
                                  label=f'{size} lm p99')
                axes[1, col].plot(rates, [c.cpu for c in cases], color=f'C{k}', marker='o', ms=3, label=f'{size} landmarks')
            axes[0, col].axhline(5.0, color='r', lw=0.8, ls=':')
            axes[0, col].plot([100], [5.0], 'r|', ms=12)  # the target is stated at 100 Hz, 50 landmarks
            axes[0, col].set_title(f'self-calibration {selfcalib}\nRANSAC {ransac}', fontsize=9)
            axes[1, col].set_xlabel('frame rate (Hz)')
            axes[1, col].set_xscale('log')
            axes[1, col].set_xticks([30, 100, 300], ['30', '100', '300'])
            axes[1, col].minorticks_off()
            for ax in axes[:, col]:
                ax.grid(True, alpha=0.3)
        axes[0, 0].set_ylabel('publish-to-pose latency (ms)')
        axes[1, 0].set_ylabel('localizer CPU (% of a core)')
        axes[0, 0].legend(fontsize=6, ncol=2, loc='upper right')
        axes[0, 0].annotate('target p99 < 5 ms', (30, 5.0), xytext=(0, 3), textcoords='offset points', fontsize=7, color='r')

    return draw


def beyond_target_point(grid: Sequence[Load]) -> str:
    """How the p99 fares away from the one point (100 Hz, 50 landmarks) where the target is stated."""
    over = [c for c in grid if c.p99 >= 5.0 and (c.rate, c.landmarks) != (100, 50)]
    if not over:
        return 'Every case of the grid has its p99 under 5 ms.'
    worst = max(over, key=lambda c: c.p99)
    return (f'Away from the target\'s point the p99 reaches 5 ms or more in {len(over)} of {len(grid)} cases, at most '
            f'{worst.p99:.1f} ms ({worst.rate:g} Hz, {worst.landmarks} landmarks, self-calibration {worst.selfcalib}, '
            f'RANSAC {worst.ransac}); the target is stated for 100 Hz and 50 landmarks only.')


def load_recorded(context: Context, text: str, verdicts: list[list[str]], grid: Sequence[Load]) -> str:
    """bench/load.md: the grid as a figure (the recorded numbers, not rerun), its targets and the soak."""
    soak_headers, soak_rows = first_table(section(text, 'Soak'))
    overload = [c for c in grid if c.rate == max(c.rate for c in grid)]
    picture = common.figure(context, 'anchors_load', draw_load(grid), size=(12.0, 5.6),
                            alt='recorded load benchmark: latency and CPU against frame rate')
    return '\n\n'.join([
        provenance('load', text),
        f'The figure plots the recorded grid ({len(grid)} cases of {grid[0].rate:g}-{max(c.rate for c in grid):g} Hz, '
        f'{min(c.landmarks for c in grid)}-{max(c.landmarks for c in grid)} landmarks, RANSAC and self-calibration off '
        'or running): the numbers are the ones bench/load.md recorded, not measured in this run (the benchmark takes '
        'about 20 minutes at its defaults and starts the ROS 2 nodes). Each case ran 5 s and the soak 2 minutes, not '
        'the 10 s and 10 minutes bench/load.py defaults to.',
        picture,
        common.table(['target', 'measured', 'verdict'], verdicts),
        f'Under overload ({overload[0].rate:g} Hz, {len(overload)} cases) at least {min(c.posed for c in overload):.1f}% '
        f'of the frames were posed ({sum(c.skipped for c in overload)} skipped by the 5-deep queue in all), p99 at most '
        f'{max(c.p99 for c in overload):.1f} ms, the largest single latency {max(c.maximum for c in overload):.1f} ms. '
        + beyond_target_point(grid),
        'bench/load.md explains its numbers so:',
        *[f'> {paragraph}' for paragraph in paragraphs(text) if paragraph.startswith('Under overload')],
        'Soak, 100 Hz, 50 landmarks, RANSAC and self-calibration running:',
        common.table(soak_headers, soak_rows),
    ])


# ---------------------------------------------------------------- this run's subsection


def spread(results: Results, square: bool, method: str, column: int, min_n: int = 10) -> tuple[float, float]:
    """Min and max over the cells (n >= min_n) of one method's median."""
    values = [median(rows[method], column) for c, rows in results.items() if c.square == square and c.n >= min_n]
    return min(values), max(values)


def refused(rows: Sequence[Row]) -> set[int]:
    """The scenes (indices) without an answer."""
    return {i for i, row in enumerate(rows) if row is None or not np.isfinite(row[0])}


def fewer_unknowns_note(results: Results) -> str:
    """Where on the aspect draws 'f' (misspecified, fewer unknowns) still has the lower rotation error."""
    cells = {sigma: results[Cell(False, N_AT, sigma)] for sigma in SIGMA_SWEEP}
    lower = [sigma for sigma, rows in cells.items() if median(rows[ICI_F], 0) < median(rows[ICI], 0)]
    if not lower:
        return 'It never has the lower rotation error there.'
    return (f'At sigma = {", ".join(f"{s:g}" for s in lower)} px its fewer unknowns still give it the lower rotation '
            'error: the bias is smaller than the noise the two extra unknowns add.')


def findings(results: Results) -> str:
    """What the sweeps show, in numbers of this run."""
    low, high, worst = ratio_range(results, False, ICI, ML)
    low_sq, high_sq, worst_sq = ratio_range(results, True, ICI, ML)
    f_low, f_high, _ = ratio_range(results, True, ICI_F, SQPNP)
    k_low, k_high, _ = ratio_range(results, False, ICI, SQPNP)
    stale_rot, stale_centre = spread(results, False, SQPNP_STALE, 0), spread(results, False, SQPNP_STALE, 1)
    quiet = results[Cell(False, N_AT, min(SIGMA_SWEEP))]  # where a model error shows as a floor above the noise
    square = results[Cell(True, N_AT, SIGMA_AT)]
    six = results[Cell(False, 6, SIGMA_AT)]
    same = 'the same scenes' if refused(six[ICI]) == refused(six[ICI_F]) else 'other scenes'
    return (
        f'ici with four unknowns against the ML oracle, rotation medians over every cell with n >= 10 (both sweeps): '
        f'{low:.2f}-{high:.2f}x on the aspect draws (largest at {worst}), {low_sq:.2f}-{high_sq:.2f}x with square '
        f'pixels (largest at {worst_sq}); bench/pose.md\'s target is within 1.05x at n >= 10, '
        f'{"met" if max(high, high_sq) <= 1.05 else "not met"} in this run. '
        f'ici\'s rotation error is {k_low:.1f}-{k_high:.1f}x that of SQPNP with the true K on the aspect draws '
        '(n >= 10): the price of not knowing K, which the ML oracle pays as well.\n\n'
        f'With square pixels the \'f\' option (one focal length, the principal point given) has the right model: '
        f'its rotation error is {f_low:.2f}-{f_high:.2f}x that of SQPNP with the whole true K (n >= 10), its centre '
        f'error {median(square[ICI_F], 1):.2f} % against SQPNP\'s {median(square[SQPNP], 1):.2f} % (n = {N_AT}, '
        f'sigma = {SIGMA_AT:g} px): the unknown focal length trades with depth, not with rotation. On the aspect draws '
        f'its square-pixel model is wrong, which shows as a floor: at sigma = {min(SIGMA_SWEEP):g} px (n = {N_AT}) its '
        f'centre error is {median(quiet[ICI_F], 1):.2f} % against {median(quiet[ICI], 1):.2f} % for the four-unknown '
        f'solve, its rotation error {median(quiet[ICI_F], 0):.2f} against {median(quiet[ICI], 0):.2f} deg. '
        f'{fewer_unknowns_note(results)}\n\n'
        f'At n = 6 the four-unknown problem is nearly minimal: ici\'s median rotation error is {median(six[ICI], 0):.1f} '
        f'deg, the ML oracle\'s {median(six[ML], 0):.1f}, and ici refuses {len(refused(six[ICI]))} of {len(six[ICI])} '
        f'scenes (no start converged with every landmark in front of the camera); \'f\', which starts from the same '
        f'solve, refuses {len(refused(six[ICI_F]))}, {same}. With the stale K, SQPNP stays at '
        f'{stale_rot[0]:.1f}-{stale_rot[1]:.1f} deg and {stale_centre[0]:.1f}-{stale_centre[1]:.1f} % whatever n and '
        'sigma (n >= 10): a wrong calibration does not average out.')

CROSS_CHECK_N = (10, 20, 50)  # the cells bench/pose.md and these sweeps share (aspect draws, sigma = 1 px)


def recorded_cell(pose_text: str, n: int) -> dict[str, float]:
    """bench/pose.md's rotation medians (deg) per method at n landmarks, sigma = 1 px, aspect draws."""
    _, rows = first_table(section(section(pose_text, 'Synthetic, aspect'), f'n = {n}, sigma = 1.0 px'))
    return {row[0]: number(row[1]) for row in rows}


def recorded_cross_check(pose_text: str, results: Results) -> str:
    """This run's rotation medians beside bench/pose.md's at the cells both have, and the ratio the target is about."""
    recorded = {n: recorded_cell(pose_text, n) for n in CROSS_CHECK_N}
    here = {n: results[Cell(False, n, 1.0)] for n in CROSS_CHECK_N}
    methods = (ICI, ICI_F, DLT, ML, SQPNP)
    rows = [[m, *[f'{recorded[n][m]:.3f} / {median(here[n][m], 0):.3f}' for n in CROSS_CHECK_N]] for m in methods]
    rows.append([f'{ICI} / ML resection', *[f'{recorded[n][ICI] / recorded[n][ML]:.2f} / '
                                              f'{median(here[n][ICI], 0) / median(here[n][ML], 0):.2f}'
                                              for n in CROSS_CHECK_N]])
    moved = max(abs(median(here[n][m], 0) / recorded[n][m] - 1) for n in CROSS_CHECK_N for m in methods)
    intro = ('The same cells in bench/pose.md (200 trials, other draws of the same distribution) against this run, '
             f'rotation medians, recorded / this run. The medians differ by up to {100 * moved:.0f} %, ici and the ML '
             'oracle together (they see the same scenes); the last row is their ratio, the one the target is about:')
    return intro + '\n\n' + common.table(['method', *[f'n = {n} (deg)' for n in CROSS_CHECK_N]], rows)

def optional_tools_note() -> str:
    """Which of PoseLib and pycolmap ran, and where their numbers are if they did not."""
    missing = {name: tool for name, (tool, _) in PLOTTED.items() if tool and not installed(tool)}
    if not missing:
        return 'PoseLib and pycolmap are installed and ran with the others.'
    tools = sorted(set(missing.values()))
    return (f'{" and ".join(tools)} {"is" if len(tools) == 1 else "are"} not installed here (requirements/bench.txt, '
            f'which `make bench` installs), so {" and ".join(missing)} did not run in this run; their recorded numbers '
            'are in the pose tables below.')


def computed_section(context: Context, pose: Any, recorded: dict[str, str]) -> str:
    """The sweeps of this run: figures, tables, the ratio to the ML oracle, and the cross-check."""
    available = [name for name, (tool, _) in PLOTTED.items() if tool is None or installed(tool)]
    trials = context.trials(1000, 4)
    context.progress(f'  pose sweeps: {len(sweep_cells())} cells x {trials} scenes x {len(available)} methods')
    with common.stopwatch() as elapsed:
        results = run_sweeps(context, pose, available, trials)
    seconds = elapsed()
    by_n = common.figure(context, 'anchors_pose_vs_n', draw_sweep(results, available, 'n'), size=(11.0, 7.6),
                         alt='median pose error against the number of landmarks')
    by_sigma = common.figure(context, 'anchors_pose_vs_sigma', draw_sweep(results, available, 'sigma'), size=(11.0, 7.6),
                             alt='median pose error against the pixel noise')
    return '\n\n'.join([
        f'Computed in this run ({seconds:.0f} s): {trials} scenes per cell, bench/pose.py\'s distribution '
        '(landmarks in a 4 m box 6-10 m ahead, fx 500-1200, principal point +-40 px off centre, 640x480, Gaussian pixel '
        'noise), once with aspect fy/fx drawn in 0.9-1.1 (four unknowns: square-pixel methods are misspecified) and once '
        'with square pixels, every method on the same scenes of a cell, with bench/pose.py\'s adapters and metric: '
        'rotation error, and camera-centre error in % of the distance to the landmarks, medians over every answer '
        'however far off. ici runs estimate_pose with four unknown intrinsics and with \'f\' (one focal length, the '
        'true principal point given). The oracles know what ici does not: OpenCV\'s SQPNP gets the true K, the ML '
        'resection (Levenberg-Marquardt on the reprojection error over pose and fx, fy, u0, v0) starts at the truth and '
        'marks the best a four-unknown estimator gets from these pixels; SQPNP with a stale K (focal x 1.2, centred principal '
        f'point) shows what a wrong calibration costs. {optional_tools_note()}',
        by_n,
        f'Against n at sigma = {SIGMA_AT:g} px, this run\'s medians, rotation (deg) / centre (%), '
        f'{FAMILIES[False]}:',
        sweep_table(results, False, available),
        f'{FAMILIES[True]}:',
        sweep_table(results, True, available),
        by_sigma,
        findings(results),
        recorded_cross_check(recorded['pose'], results),
    ])


# ---------------------------------------------------------------- the section


RECORDED = ('pose', 'pose_speed', 'selfcalib', 'structure', 'load')


def build(context: Context) -> str:
    """The section's Markdown: missed targets, this run's sweeps, then the recorded tables file by file."""
    recorded = {name: read_recorded(name) for name in RECORDED}
    grid = load_grid(recorded['load'])
    verdicts = {'pose': summary_rows(recorded['pose']), 'pose_speed': summary_rows(recorded['pose_speed']),
                'structure': summary_rows(recorded['structure']), 'load': load_targets(grid)}
    context.progress('  compiled kernels ...')
    from ici_localizer.compiled import warm_up

    with common.stopwatch() as elapsed:
        kernels = warm_up()  # from numba's cache: a cold cache would add its compile time to the first cell
    warmed = (f'The compiled kernels loaded in {elapsed():.1f} s before the sweeps.' if kernels is not None
              else 'numba is missing: ici ran on its Python path.')
    pose = pose_bench()
    return '\n\n'.join([
        'The anchors are the benchmarks the project records in bench/*.md, each measured by its own benchmark run; '
        'this section copies their key tables (with the command, machine and commit each file records) and judges the '
        'targets they state, and it recomputes the central comparison, pose error against n and sigma beside OpenCV, '
        'in this run. ' + warmed,
        '### Targets the recorded benchmarks miss',
        missed_section(verdicts, recorded),
        '### Pose error against n and sigma (computed in this run)',
        computed_section(context, pose, recorded),
        '### Recorded: pose accuracy (bench/pose.md)',
        pose_recorded(recorded['pose'], verdicts['pose']),
        '### Recorded: pose speed (bench/pose_speed.md)',
        speed_recorded(recorded['pose_speed'], verdicts['pose_speed']),
        '### Recorded: self-calibration (bench/selfcalib.md)',
        selfcalib_recorded(recorded['selfcalib']),
        '### Recorded: structure (bench/structure.md)',
        structure_recorded(recorded['structure'], verdicts['structure']),
        '### Recorded: localization under load (bench/load.md)',
        load_recorded(context, recorded['load'], verdicts['load'], grid),
    ])
