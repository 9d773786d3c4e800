"""The report's quick mode: every section builds, every figure it shows exists, and its numbers are sane.

This is what keeps docs/report.md from rotting: a section that breaks, or whose experiment
starts to disagree with its own first-order prediction, fails here, not at the next full
regeneration. Quick mode runs every code path of the full report with fewer trials.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def quick_report(tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp('report') / 'report.md'
    done = subprocess.run([sys.executable, str(REPO / 'bench' / 'report.py'), '--quick', '--out', str(out)],
                          capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return out, out.read_text()


def test_every_section_is_built_and_every_figure_exists(quick_report) -> None:
    sys.path.insert(0, str(REPO / 'bench'))
    from report import available_sections

    out, text = quick_report
    titles = re.findall(r'^## (.+)$', text, flags=re.MULTILINE)
    assert len(titles) == len(available_sections()) >= 2
    images = re.findall(r'!\[[^\]]*\]\(([^)]+)\)', text)
    assert images, 'the report shows no figure'
    for image in images:
        path = out.parent / image
        assert path.is_file() and path.stat().st_size > 1000, image  # a PNG with something drawn
    assert 'cores' in text and 'bench/report.py --quick' in text  # the machine and the command are recorded


def test_the_noise_histograms_follow_their_first_order_prediction(quick_report) -> None:
    """Sec. 8: where the crossings stay inside the range (R_y, t_x), their spread is std(J) / slope.

    200 trials per histogram: the sample std is within about 10 % of the true one (2 sigma), and
    the first-order prediction holds to a few percent at these noise levels; 30 % leaves room for both.
    """
    _, text = quick_report
    rows = re.findall(r'^\| Fig\. (8|9) \| I \| [^|]+\| [^|]+\| ([\d.]+) \| [^|]+\| ([\d.e+]+) \| ([\d.e+]+) \|', text,
                      flags=re.MULTILINE)
    assert len(rows) == 4, rows
    for figure, sigma, predicted, measured in rows:
        assert float(measured) == pytest.approx(float(predicted), rel=0.3), (figure, sigma)


def test_the_trajectory_section_poses_every_frame_of_the_zoom_bag(quick_report) -> None:
    _, text = quick_report
    row = re.search(r'^\| (\d+) / (\d+) \| ([\d.]+) \|', text, flags=re.MULTILINE)
    assert row is not None
    assert row.group(1) == row.group(2) == '60'
    assert float(row.group(3)) < 0.05  # median centre error (m) at 9-12 m, sigma 0.5 px: about 0.01 m
