"""Build the tf2_msgs interface package from source and install it into the running venv.

PyPI has the ROS 2 Jazzy runtime and common interfaces as wheels, but no tf2_msgs, so
``ros2_ws/interfaces/tf2_msgs`` (TFMessage only) is generated and compiled here with the
rosidl / ament_cmake wheels of requirements/interfaces.txt. Run it with the venv's python:

    .venv/bin/python scripts/build_interfaces.py [--force]

It installs with the venv as CMake prefix, which is exactly the layout of the ros-jazzy-*
wheels: libraries in <venv>/lib, the Python package in site-packages, share/ and include/
in <venv>. The wheels' .pth bootstrapper puts <venv>/lib on LD_LIBRARY_PATH (it re-executes
python), which is how their message libraries, ours included, are found; no RPATH and no
sourcing are needed. rclpy loads the typesupport libraries from that path, not through the
ament index, but the index entries are installed too, as by any ROS package.

Without cmake or a C/C++ compiler it says so and exits 0: ici then runs without /tf.
A re-run with unchanged inputs only checks the installed package.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from importlib import metadata
from pathlib import Path
from typing import NoReturn

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / 'ros2_ws' / 'interfaces' / 'tf2_msgs'
PREFIX = Path(sys.prefix)  # the venv
SHARE = PREFIX / 'share' / 'tf2_msgs'
STAMP = SHARE / 'ici-build-stamp'  # fingerprint of what was built
MANIFEST = SHARE / 'ici-install-manifest.txt'  # files installed, removed before a reinstall
# Jazzy's tf2_msgs/msg/TFMessage (geometry2): a different hash would not match /tf peers.
EXPECTED_HASH = 'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'
# What a node does with the package: the C typesupport must load, not only the .py.
CHECK = (
    'from rosidl_generator_py import import_type_support\n'
    "import_type_support('tf2_msgs')\n"
    'from tf2_msgs.msg import TFMessage\n'
    'TFMessage.__class__.__import_type_support__()\n'
    'assert TFMessage.__class__._TYPE_SUPPORT is not None\n'
)


def fail(message: str) -> NoReturn:
    sys.exit(f'tf2_msgs build failed: {message}')


def toolchain_present() -> bool:
    """cmake, make and C and C++ compilers (rosidl generates both); CMake honours CC/CXX."""
    cc = os.environ.get('CC') or next((c for c in ('cc', 'gcc', 'clang') if shutil.which(c)), None)
    cxx = os.environ.get('CXX') or next((c for c in ('c++', 'g++', 'clang++') if shutil.which(c)), None)
    return bool(shutil.which('cmake') and shutil.which('make') and cc and cxx)


def missing_build_tools() -> str | None:
    """Why tf2_msgs cannot be built here (None: it can); the tests skip /tf only for such a reason."""
    if not toolchain_present():
        return 'no cmake/C compiler'
    if not (Path(sysconfig.get_paths()['include']) / 'Python.h').is_file():
        return f'no Python.h for {sys.executable} (python3-dev)'
    return None


def fingerprint() -> str:
    """Everything the build depends on: the package, this script, Python and the ROS wheels."""
    digest = hashlib.sha256(sys.version.encode())
    for path in sorted([*PACKAGE.rglob('*'), Path(__file__).resolve()]):
        if path.is_file():
            digest.update(str(path.relative_to(REPO)).encode() + b'\0' + path.read_bytes())
    ros = sorted(f'{d.metadata["Name"]}=={d.version}' for d in metadata.distributions()
                 if (d.metadata['Name'] or '').lower().startswith('ros-'))
    digest.update('\n'.join(ros).encode())
    return digest.hexdigest()


def fresh_env() -> dict[str, str]:
    """This environment with the wheels' bootstrapper undone (it runs again) and no ament prefix."""
    return {k: v for k, v in os.environ.items() if k not in ('_ROS_WHEELS_BOOTSTRAP_COMPLETE', 'AMENT_PREFIX_PATH')}


def load_error() -> str | None:
    """Why a new interpreter of this venv cannot load tf2_msgs, or None if it can."""
    done = subprocess.run([sys.executable, '-c', CHECK], env=fresh_env(), cwd=tempfile.gettempdir(),
                          capture_output=True, text=True)  # cwd: no ./tf2_msgs shadows the installed one
    return None if done.returncode == 0 else done.stderr.strip() or f'exit {done.returncode}'


def run(command: list[str | Path], env: dict[str, str], build: Path) -> None:
    done = subprocess.run([str(c) for c in command], env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)
    if done.returncode != 0:
        tail = '\n'.join(done.stdout.splitlines()[-40:])
        fail(f'{" ".join(str(c) for c in command[:2])} exited {done.returncode} (build dir kept: {build}):\n{tail}')


def build_and_install(build: Path) -> None:
    # Only the venv as prefix, even under a sourced ROS install: the wheels' packages, not a mix.
    env = {**fresh_env(), 'PATH': f'{PREFIX / "bin"}{os.pathsep}{os.environ.get("PATH", "")}',
           'AMENT_PREFIX_PATH': str(PREFIX), 'CMAKE_PREFIX_PATH': str(PREFIX)}
    run(['cmake', '-S', PACKAGE, '-B', build, '-DCMAKE_BUILD_TYPE=Release', '-DBUILD_TESTING=OFF',
         f'-DCMAKE_INSTALL_PREFIX={PREFIX}', f'-DCMAKE_PREFIX_PATH={PREFIX}',
         f'-DPython3_EXECUTABLE={sys.executable}', f'-DPYTHON_EXECUTABLE={sys.executable}'], env, build)
    run(['cmake', '--build', build, '--parallel', str(os.cpu_count() or 1)], env, build)

    # Check the hash before anything lands in the venv.
    description = build / 'rosidl_generator_type_description/tf2_msgs/msg/TFMessage.json'
    hashes = {h['type_name']: h['hash_string'] for h in json.loads(description.read_text())['type_hashes']}
    if hashes.get('tf2_msgs/msg/TFMessage') != EXPECTED_HASH:
        fail(f'TFMessage type hash {hashes.get("tf2_msgs/msg/TFMessage")} is not Jazzy\'s {EXPECTED_HASH}')

    # A previous install's files go first, so nothing stale of an older package stays.
    if MANIFEST.is_file():
        for line in MANIFEST.read_text().splitlines():
            old = Path(line)
            if old.is_relative_to(PREFIX) and (old.is_file() or old.is_symlink()):
                old.unlink()
    run(['cmake', '--install', build], env, build)
    shutil.copyfile(build / 'install_manifest.txt', MANIFEST)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--force', action='store_true', help='rebuild even if nothing changed')
    force = parser.parse_args().force

    if sys.prefix == sys.base_prefix:
        fail(f'run it with the venv\'s python, not {sys.executable}')
    if (missing := missing_build_tools()) is not None:
        print(f'tf2_msgs not built: {missing}; ici runs without /tf')
        return
    if not (PREFIX / 'share/rosidl_default_generators').is_dir():
        fail('the build tools are missing: pip install -r requirements/interfaces.txt')

    stamp = fingerprint()
    if not force and STAMP.is_file() and STAMP.read_text() == stamp and load_error() is None:
        print(f'tf2_msgs up to date in {PREFIX}')
        return
    build = Path(tempfile.mkdtemp(prefix='tf2_msgs-build-'))  # out of tree, fresh each time: no stale cache
    build_and_install(build)  # on failure it exits, keeping the build dir to look at
    shutil.rmtree(build)
    if (error := load_error()) is not None:
        fail(f'installed, but a fresh {sys.executable} cannot load it:\n{error}')
    STAMP.write_text(stamp)
    print(f'tf2_msgs built and installed into {PREFIX} ({EXPECTED_HASH})')


if __name__ == '__main__':
    main()
