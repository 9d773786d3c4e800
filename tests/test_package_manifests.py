"""Every package.xml declares what its package imports, and nothing it does not.

rosdep and a plain colcon install on a full ROS 2 system know a package's
dependencies only from its manifest, so an import the manifest misses breaks
there while everything passes here (the venv has all of them). The imports are
read from the source with ``ast`` (module level and inside functions, the
launch files included), mapped to rosdep keys, and compared with the
``depend`` / ``exec_depend`` entries. The shim builds messages from type names
(``'sensor_msgs/msg/PointCloud2'``) and imports their package at run time, so
every such name written in the source counts as an import of its package,
and so does a module of the project run by name (``python -m ici_localizer.node``).
"""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ['ici_geometry', 'ici_msgs_shim', 'ici_localizer', 'ici_selfcalib', 'ici_bringup']

# Python module -> rosdep key, for modules whose key is not the module's own name
ROSDEP_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'cv2': 'python3-opencv',
    'yaml': 'python3-yaml',
    'rosbags': 'python3-rosbags',
    'numba': 'python3-numba',
}
# ROS packages whose Python module has the package's name
ROS_PACKAGES = {
    'rclpy', 'launch', 'launch_ros', 'ament_index_python', 'rcl_interfaces', 'builtin_interfaces', 'std_msgs',
    'sensor_msgs', 'geometry_msgs', 'diagnostic_msgs', 'std_srvs', 'rosgraph_msgs', 'visualization_msgs', 'lifecycle_msgs',
    'tf2_msgs', 'tf2_ros',
    *PACKAGES,
}


MESSAGE_TYPE = re.compile(r'^([a-z][a-z0-9_]*)/(?:msg|srv|action)/[A-Z][A-Za-z0-9]*$')
# a module run by name ('python -m ici_localizer.node' from ici-bringup)
OWN_MODULE = re.compile(r'^(' + '|'.join(PACKAGES) + r')\.[a-z_.]+$')


def imported_modules(package: str) -> set[str]:
    """Top-level names of every absolute import, and the packages of message type names, in the package."""
    root = REPO / package
    files = [*(root / package).rglob('*.py'), *(root / 'launch').glob('*.py')]
    modules = set()
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                modules.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                modules.add(node.module.split('.')[0])
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and (
                match := MESSAGE_TYPE.match(node.value) or OWN_MODULE.match(node.value)
            ):
                modules.add(match.group(1))
    return modules - set(sys.stdlib_module_names) - {'__future__', package}


def required_keys(package: str) -> set[str]:
    keys = set()
    for module in imported_modules(package):
        if module in ROSDEP_KEYS:
            keys.add(ROSDEP_KEYS[module])
        elif module in ROS_PACKAGES:
            keys.add(module)
        else:
            pytest.fail(f'{package} imports {module!r}: add its rosdep key to ROSDEP_KEYS or ROS_PACKAGES')
    return keys


def declared_keys(package: str) -> set[str]:
    manifest = ET.parse(REPO / package / 'package.xml').getroot()
    return {element.text.strip() for tag in ('depend', 'exec_depend') for element in manifest.iter(tag)}


@pytest.mark.parametrize('package', PACKAGES)
def test_manifest_declares_exactly_what_the_package_imports(package: str) -> None:
    required, declared = required_keys(package), declared_keys(package)
    assert sorted(required - declared) == [], f'{package}/package.xml misses these imports'
    assert sorted(declared - required) == [], f'{package}/package.xml declares what {package} never imports'


def test_the_import_scan_sees_imports_inside_functions() -> None:
    """rclpy and cv2 are imported lazily in places; the scan must still find them."""
    assert {'rclpy', 'cv2', 'yaml', 'diagnostic_msgs', 'std_msgs'} <= imported_modules('ici_msgs_shim')
    assert 'ament_index_python' in imported_modules('ici_bringup')  # from its launch file
