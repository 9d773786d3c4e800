"""What every section of the report shares: its context (quick or full, where figures go), tables, figures.

A section is a module with ``TITLE`` and ``build(context) -> str`` (its Markdown body). It draws
its figures with :func:`figure` (matplotlib, Agg: no screen), says what it measured and how, and
reports progress through ``context.progress``. ``context.trials(full, quick)`` is the one place a
section's size depends on the mode, so the quick mode runs every code path the full one does.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use('Agg')  # headless: PNG files only
import matplotlib.pyplot as plt  # noqa: E402 - after choosing the backend

REPO = Path(__file__).resolve().parents[2]
BENCH = REPO / 'bench'
SHARED_DATA = REPO.parent / 'shared' / 'data'


@dataclass
class Context:
    """Where a report goes and how big it is."""

    out: Path  # the report's Markdown file; its figures go in a folder beside it
    quick: bool = False
    seed: int = 0
    progress: Callable[[str], None] = field(default=lambda message: print(message, file=sys.stderr, flush=True))

    @property
    def figures(self) -> Path:
        return self.out.with_suffix('')  # docs/report.md -> docs/report/

    def trials(self, full: int, quick: int) -> int:
        return quick if self.quick else full

    def counter(self, label: str, total: int) -> Callable[[int], None]:
        """A progress callback: ``label 12/40`` lines, about ten per loop, so long runs show they are alive."""
        step = max(1, total // 10)

        def tick(done: int) -> None:
            if done == total or done % step == 0:
                self.progress(f'  {label} {done}/{total}')

        return tick


def figure(context: Context, name: str, draw: Callable[[Any], None], *, size: tuple[float, float] = (6.4, 4.0),
           alt: str = '') -> str:
    """Draw with ``draw(fig)`` into ``<figures>/<name>.png``; the Markdown image that shows it."""
    context.figures.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=size, dpi=100)
    try:
        draw(fig)
        fig.tight_layout()
        fig.savefig(context.figures / f'{name}.png')
    finally:
        plt.close(fig)
    relative = f'{context.figures.name}/{name}.png'
    return f'![{alt or name}]({relative})'


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A Markdown table; floats as they are formatted by the caller (strings), others with str()."""
    lines = ['| ' + ' | '.join(headers) + ' |', '|' + '---|' * len(headers)]
    lines += ['| ' + ' | '.join(str(cell) for cell in row) + ' |' for row in rows]
    return '\n'.join(lines)


def machine() -> str:
    """The CPU, its cores, the load and the Python that ran the report."""
    cpuinfo = Path('/proc/cpuinfo')
    model = next((line.split(':', 1)[1].strip() for line in cpuinfo.read_text().splitlines()
                  if line.startswith('model name')), 'unknown CPU') if cpuinfo.exists() else platform.processor()
    load = ' / '.join(f'{x:.2f}' for x in os.getloadavg())
    return f'{model}, {os.cpu_count()} cores (load average {load}), Python {platform.python_version()}'


@contextmanager
def stopwatch() -> Iterator[Callable[[], float]]:
    start = time.perf_counter()
    yield lambda: time.perf_counter() - start


def bench_module(name: str) -> Any:
    """A benchmark script of bench/ as a module (bench/ is not a package), to reuse its methods."""
    import importlib

    if str(BENCH) not in sys.path:
        sys.path.insert(0, str(BENCH))
    return importlib.import_module(name)
