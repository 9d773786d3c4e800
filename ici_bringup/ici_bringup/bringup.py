"""``ici-bringup PARAMS.yaml``: run ici_localizer and ici_selfcalib in one process.

PARAMS.yaml is an ordinary ROS 2 parameters file; a node runs when its name
(``ici_localizer``, ``ici_selfcalib``) is a top-level key, with that key's
``ros__parameters``. Both share one multi-threaded executor, so a slow
self-calibration does not hold up localization. This stands in for
``ros2 launch ici_bringup ici.launch.py`` where launch is not installed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from ici_geometry.errors import InvalidInput

NODES = ('ici_localizer', 'ici_selfcalib')


def load_parameters(path: Path) -> dict[str, dict]:
    try:
        document = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InvalidInput(f'{path}: cannot read parameters: {exc}') from None
    if not isinstance(document, dict):
        raise InvalidInput(f'{path}: expected a mapping of node names')
    unknown = sorted(set(document) - set(NODES))
    if unknown:
        raise InvalidInput(f'{path}: unknown nodes {unknown} (expected some of {list(NODES)})')
    parameters = {}
    for name, section in document.items():
        values = (section or {}).get('ros__parameters', {})
        if not isinstance(values, dict):
            raise InvalidInput(f'{path}: {name}.ros__parameters must be a mapping')
        parameters[name] = values
    return parameters


def main(argv: list[str] | None = None) -> int:
    from ici_msgs_shim.runner import parse_command_line, report_failure, run_nodes

    parser = argparse.ArgumentParser(prog='ici-bringup', description=__doc__.splitlines()[0])
    parser.add_argument('params', type=Path, help='ROS 2 parameters YAML naming the nodes to run')
    try:
        args, ros_argv = parse_command_line(parser, argv)
        parameters = load_parameters(args.params)
    except InvalidInput as exc:
        return report_failure('ici-bringup', exc)

    from rclpy.parameter import Parameter

    from ici_localizer.node import LocalizerNode
    from ici_selfcalib.node import SelfCalibrationNode

    classes = {'ici_localizer': LocalizerNode, 'ici_selfcalib': SelfCalibrationNode}

    def factory(name: str, values: dict):
        return lambda: classes[name](parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])

    # one multi-threaded executor: a slow self-calibration callback must not hold up localization
    return run_nodes('ici-bringup', [factory(n, v) for n, v in parameters.items()], ros_argv=ros_argv, threads=4)


if __name__ == '__main__':
    sys.exit(main())
