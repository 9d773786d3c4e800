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

NODES = ('ici_localizer', 'ici_selfcalib')


def load_parameters(path: Path) -> dict[str, dict]:
    try:
        document = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f'{path}: cannot read parameters: {exc}') from None
    if not isinstance(document, dict):
        raise ValueError(f'{path}: expected a mapping of node names')
    unknown = sorted(set(document) - set(NODES))
    if unknown:
        raise ValueError(f'{path}: unknown nodes {unknown} (expected some of {list(NODES)})')
    parameters = {}
    for name, section in document.items():
        values = (section or {}).get('ros__parameters', {})
        if not isinstance(values, dict):
            raise ValueError(f'{path}: {name}.ros__parameters must be a mapping')
        parameters[name] = values
    return parameters


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='ici-bringup', description=__doc__.splitlines()[0])
    parser.add_argument('params', type=Path, help='ROS 2 parameters YAML naming the nodes to run')
    args, ros_args = parser.parse_known_args(argv)
    try:
        parameters = load_parameters(args.params)
    except ValueError as exc:
        print(f'ici-bringup: error: {exc}', file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from ici_localizer.node import LocalizerNode
    from ici_selfcalib.node import SelfCalibrationNode

    classes = {'ici_localizer': LocalizerNode, 'ici_selfcalib': SelfCalibrationNode}
    rclpy.init(args=[sys.argv[0], *ros_args])
    nodes = []
    try:
        for name, values in parameters.items():
            overrides = [Parameter(k, value=v) for k, v in values.items()]
            nodes.append(classes[name](parameter_overrides=overrides))
    except ValueError as exc:
        print(f'ici-bringup: error: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = MultiThreadedExecutor(num_threads=4)
    for node in nodes:
        executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
