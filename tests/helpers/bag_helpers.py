"""Helpers for tests that drive the project's console scripts (bags are compared in bag_meaning)."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

from ici_msgs_shim.bagio import bag_info

BIN = Path(sys.executable).parent


def run_tool(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run one of the project's console scripts as a user would."""
    tool, *rest = args
    return subprocess.run([str(BIN / tool), *rest], capture_output=True, text=True, timeout=120, check=check)


def recorded_command(bag: Path) -> list[str]:
    """The command that made a bag, from its custom data (what bags/README.md also lists)."""
    return shlex.split(bag_info(bag).custom_data['ici.command'])
