"""Missing, corrupt and half-written bags: one clear line and a nonzero exit, never a traceback."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from bag_helpers import run_tool

from ici_msgs_shim.bagio import BagError, bag_info, iter_raw

REPO = Path(__file__).resolve().parents[2]
MCAP_BAG = REPO / 'bags' / 'synthetic_zoom'
SQLITE_BAG = REPO / 'bags' / 'synthetic_zoom_sqlite3'


def truncated(tmp: Path) -> Path:
    bag = shutil.copytree(MCAP_BAG, tmp / 'truncated')
    mcap = bag / 'synthetic_zoom.mcap'
    os.truncate(mcap, mcap.stat().st_size * 6 // 10)
    return bag


def half_written(tmp: Path) -> Path:
    bag = tmp / 'half_written'
    bag.mkdir()
    shutil.copy(MCAP_BAG / 'synthetic_zoom.mcap', bag)  # rosbag2 writes metadata.yaml on close
    return bag


def garbage_metadata(tmp: Path) -> Path:
    bag = shutil.copytree(MCAP_BAG, tmp / 'garbage')
    (bag / 'metadata.yaml').write_text(':: not yaml [')
    return bag


def scrambled_mcap(tmp: Path) -> Path:
    bag = shutil.copytree(MCAP_BAG, tmp / 'scrambled')
    mcap = bag / 'synthetic_zoom.mcap'
    data = bytearray(mcap.read_bytes())
    for i in range(20_000, 40_000, 97):
        data[i] ^= 0xFF
    mcap.write_bytes(bytes(data))
    return bag


def corrupt_sqlite(tmp: Path) -> Path:
    bag = shutil.copytree(SQLITE_BAG, tmp / 'corrupt_sqlite')
    db = bag / 'synthetic_zoom_sqlite3.db3'
    with db.open('r+b') as handle:
        handle.seek(db.stat().st_size // 3)
        handle.write(b'\xff' * 4000)
    return bag


def empty_dir(tmp: Path) -> Path:
    (tmp / 'empty').mkdir()
    return tmp / 'empty'


CASES = {
    'missing': (lambda tmp: tmp / 'no_such_bag', 'no such bag'),
    'empty directory': (empty_dir, 'not a rosbag2 directory'),
    'half-written': (half_written, 'no metadata.yaml; the recording was probably not closed'),
    'truncated mcap': (truncated, 'cannot read bag'),
    'garbage metadata': (garbage_metadata, 'cannot read bag'),
    'corrupt sqlite3': (corrupt_sqlite, 'malformed'),
    'scrambled mcap chunks': (scrambled_mcap, 'corrupt after'),
}


def read_everything(bag: Path) -> int:
    bag_info(bag)
    return sum(1 for _ in iter_raw(bag))


@pytest.mark.parametrize('case', sorted(CASES))
def test_library_raises_bag_error_with_a_reason(tmp_path: Path, case: str) -> None:
    make, reason = CASES[case]
    with pytest.raises(BagError, match=reason):
        read_everything(make(tmp_path))


@pytest.mark.parametrize('case', sorted(CASES))
def test_replay_cli_reports_one_clear_line_and_fails(tmp_path: Path, case: str) -> None:
    make, reason = CASES[case]
    result = run_tool('ici-replay', str(make(tmp_path)), '--rate', '1000', check=False)
    assert result.returncode in (1, 2)
    assert 'Traceback' not in result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith('ici-replay: error:')]
    assert len(errors) == 1 and reason in errors[0]


def test_asking_for_a_topic_the_bag_lacks_is_a_clear_error() -> None:
    result = run_tool('ici-replay', str(MCAP_BAG), '--topics', '/nope', check=False)
    assert result.returncode == 2
    assert 'no topic /nope' in result.stderr and 'Traceback' not in result.stderr
