"""camera_info_url resolved as camera_info_manager does (file://, ${ROS_HOME}, ${NAME})."""

from __future__ import annotations

from pathlib import Path

import pytest

from ici_msgs_shim.camera_yaml import resolve_camera_info_url


def test_substitutions_and_defaults() -> None:
    env = {'ROS_HOME': '/data/ros', 'HOME': '/home/robot'}
    assert resolve_camera_info_url('file://${ROS_HOME}/cams/${NAME}.yaml', 'front', env) == Path('/data/ros/cams/front.yaml')
    assert resolve_camera_info_url('', 'front', env) == Path('/data/ros/camera_info/front.yaml')  # the default URL
    assert resolve_camera_info_url('', 'front', {'HOME': '/home/robot'}) == Path('/home/robot/.ros/camera_info/front.yaml')
    assert resolve_camera_info_url('/tmp/${NAME}.yaml', 'left', env) == Path('/tmp/left.yaml')  # a plain path


@pytest.mark.parametrize(('url', 'reason'), [
    ('package://ici_bringup/config/cam.yaml', 'only file://'),
    ('http://example.com/cam.yaml', 'only file://'),
    ('file:///tmp/${CAMERA}.yaml', 'unknown substitution'),
])
def test_other_urls_are_refused(url: str, reason: str) -> None:
    with pytest.raises(ValueError, match=reason):
        resolve_camera_info_url(url, 'cam', {})
