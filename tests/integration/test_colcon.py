"""``ros2_ws`` builds with colcon as on a full ROS install, and the result is runnable."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ['ici_geometry', 'ici_msgs_shim', 'ici_localizer', 'ici_selfcalib', 'ici_bringup']
SHIM_SCRIPTS = ['ici-make-bag', 'ici-convert-vgg', 'ici-replay', 'ici-listen']


@pytest.mark.slow
def test_colcon_build_of_ros2_ws_installs_packages_and_console_scripts(tmp_path: Path) -> None:
    colcon = Path(sys.executable).parent / 'colcon'
    build = subprocess.run(
        [str(colcon), '--log-base', str(tmp_path / 'log'), 'build',
         '--base-paths', str(REPO / 'ros2_ws' / 'src'),
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install')],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )
    assert build.returncode == 0, build.stdout + build.stderr
    assert f'Summary: {len(PACKAGES)} packages finished' in build.stdout
    install = tmp_path / 'install'
    for package in PACKAGES:
        assert (install / package / 'share/ament_index/resource_index/packages' / package).is_file()
        assert (install / package / 'share' / package / 'package.xml').is_file()
    for script in SHIM_SCRIPTS:  # where `ros2 run ici_msgs_shim <script>` looks
        assert (install / 'ici_msgs_shim/lib/ici_msgs_shim' / script).is_file()

    # After sourcing, the ament index resolves the package, and its script runs from the install.
    probe = (
        f'source {install}/setup.bash && '
        f'{sys.executable} -c "from ament_index_python.packages import get_package_prefix as p; '
        "import ici_msgs_shim; print(p('ici_msgs_shim')); print(ici_msgs_shim.__file__)\" && "
        f'{install}/ici_msgs_shim/lib/ici_msgs_shim/ici-make-bag {tmp_path}/bag --frames 2'
    )
    run = subprocess.run(['bash', '-c', probe], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    prefix, module, made = run.stdout.splitlines()[:3]
    assert prefix == str(install / 'ici_msgs_shim')
    assert module.startswith(str(install / 'ici_msgs_shim'))
    assert made.startswith(f'wrote {tmp_path}/bag (2 frames')
