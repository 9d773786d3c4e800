"""``make test``: the whole suite, in three pytest runs grouped by what they need of the machine.

1. **Numerics** (every test not marked ``ros``): one pytest worker per core
   (pytest-xdist; a test file stays on one worker, in order), each with one
   OpenBLAS thread so that the workers do not oversubscribe the cores. It also
   records which tests ask the compiled-kernel switch (``tests/conftest.py``).
2. **Live graph** (marked ``ros``: nodes, replays and tools talking over DDS),
   after the numerics: one worker per core as well, a test file per worker,
   each worker on a ROS domain of its own. These tests wait on discovery and
   on processes starting more than they compute, and each is written to hold
   on a loaded machine (they are part of what a robot's computer does).
3. **The Python path**: the tests of ``tests/localizer`` that asked the
   switch, again with ``ICI_COMPILED=0``, the compiled kernels' oracle (all
   of ``tests/localizer`` if nothing was recorded). The others ran the same
   code in step 1.

Each pytest run claims its own ROS domain (``tests/conftest.py``), so the
workers never see each other. Extra arguments go to every run (``-x``,
``-k NAME``). The exit status is the first failing run's; every run runs.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LOCALIZER_TESTS = 'tests/localizer'


def workers() -> str:
    return str(max(1, min(os.cpu_count() or 1, 8)))


def run(title: str, arguments: list[str], environment: dict[str, str]) -> tuple[int, float]:
    print(f'\n=== {title}\n', flush=True)
    start = time.monotonic()
    status = subprocess.call([sys.executable, '-m', 'pytest', *arguments], cwd=REPO, env=environment)
    return status, time.monotonic() - start


def recorded_tests(directory: Path) -> list[str]:
    names = set()
    for record in directory.glob('*.txt'):
        names.update(line for line in record.read_text().splitlines() if line.startswith(f'{LOCALIZER_TESTS}/'))
    return sorted(names)


def main(extra: list[str]) -> int:
    base = dict(os.environ)
    single_blas = {**base, 'OPENBLAS_NUM_THREADS': base.get('OPENBLAS_NUM_THREADS', '1')}
    results = []
    with tempfile.TemporaryDirectory(prefix='ici-switch-') as record:
        results.append(('numerics', *run(
            f'numerics: every test not marked ros, {workers()} workers',
            ['-m', 'not ros', '-n', workers(), '--dist', 'loadfile', *extra],
            {**single_blas, 'ICI_SWITCH_RECORD': record},
        )))
        results.append(('live graph', *run(
            f'live graph: the tests marked ros, {workers()} workers',
            ['-m', 'ros', '-n', workers(), '--dist', 'loadfile', *extra], single_blas,
        )))
        selected = recorded_tests(Path(record)) or [LOCALIZER_TESTS]
        results.append(('Python path', *run(
            f'Python path (ICI_COMPILED=0): the {len(selected)} localizer tests that ask the compiled-kernel switch',
            ['-q', '-n', workers(), *extra, *selected],
            {**single_blas, 'ICI_COMPILED': '0'},
        )))
    print('\n=== make test: ' + '; '.join(
        f'{name} {"passed" if status == 0 else f"FAILED ({status})"} in {seconds:.0f} s' for name, status, seconds in results))
    # pytest's 5 (nothing collected) is a failure too: a run that selects nothing checks nothing
    return next((status for _, status, _ in results if status), 0)


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
