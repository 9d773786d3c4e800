"""Camera calibration YAML in the camera_calibration_parsers format (what camera_info_manager loads)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from ici_geometry import Camera, Distortion, Intrinsics
from ici_geometry.errors import InvalidInput


def _matrix(rows: int, cols: int, values) -> str:
    data = ', '.join(repr(float(v)) for v in np.asarray(values, float).ravel())
    return f'\n  rows: {rows}\n  cols: {cols}\n  data: [{data}]'


def camera_yaml(camera_name: str, intrinsics: Intrinsics, image_size: tuple[int, int],
                distortion: Distortion | None = None) -> str:
    K = intrinsics.K
    distortion = distortion or Distortion.none()
    width, height = image_size
    return (
        f'image_width: {int(width)}\nimage_height: {int(height)}\ncamera_name: {camera_name}\n'
        f'camera_matrix:{_matrix(3, 3, K)}\ndistortion_model: {distortion.model}\n'
        f'distortion_coefficients:{_matrix(1, len(distortion.coefficients), distortion.coefficients)}\n'
        f'rectification_matrix:{_matrix(3, 3, np.eye(3))}\n'
        f'projection_matrix:{_matrix(3, 4, np.hstack([K, np.zeros((3, 1))]))}\n'
    )


def write_camera_yaml(path: str | Path, camera_name: str, intrinsics: Intrinsics, image_size: tuple[int, int],
                      distortion: Distortion | None = None) -> None:
    """Write atomically (a temporary file renamed), so a reader never sees half a calibration."""
    path = Path(path)
    temporary = path.with_name(path.name + '.tmp')
    temporary.write_text(camera_yaml(camera_name, intrinsics, image_size, distortion))
    temporary.replace(path)


def read_camera_yaml(path: str | Path) -> tuple[str, Intrinsics, tuple[int, int]]:
    """(camera_name, intrinsics, (width, height)) of a calibration YAML; InvalidInput if it is not one."""
    name, camera = read_camera(path)
    return name, camera.intrinsics, camera.image_size


def read_camera(path: str | Path) -> tuple[str, Camera]:
    """(camera_name, the camera: K, distortion and image size) of a calibration YAML; InvalidInput if it is not one."""
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text())
        K = np.asarray(document['camera_matrix']['data'], dtype=np.float64).reshape(3, 3)
        size = (int(document['image_width']), int(document['image_height']))
        coefficients = document.get('distortion_coefficients') or {}
        distortion = Distortion(str(document.get('distortion_model') or 'plumb_bob'),
                                tuple(float(v) for v in coefficients.get('data') or ()))
        return str(document.get('camera_name', '')), Camera(Intrinsics.from_matrix(K), distortion, size)
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as exc:  # ValueError: shapes, InvalidInput
        raise InvalidInput(f'{path}: not a camera calibration YAML: {exc}') from None


DEFAULT_CAMERA_INFO_URL = 'file://${ROS_HOME}/camera_info/${NAME}.yaml'  # camera_info_manager's default


def resolve_camera_info_url(url: str, camera_name: str, environ: dict[str, str] | None = None) -> Path:
    """The file a ``camera_info_url`` names, as camera_info_manager resolves it.

    ``file://`` URLs and plain paths; ``${NAME}`` is the camera name, ``${ROS_HOME}`` the ROS_HOME
    environment variable or ``~/.ros``; an empty URL is camera_info_manager's default,
    ``file://${ROS_HOME}/camera_info/${NAME}.yaml``. ``package://`` needs an ament index this node may
    not have and is refused, as any other scheme.
    """
    import os

    env = os.environ if environ is None else environ
    text = url or DEFAULT_CAMERA_INFO_URL
    ros_home = env.get('ROS_HOME') or str(Path(env.get('HOME', str(Path.home()))) / '.ros')
    text = text.replace('${NAME}', camera_name).replace('${ROS_HOME}', ros_home)
    if '://' in text:
        scheme, _, rest = text.partition('://')
        if scheme != 'file':
            raise InvalidInput(f'camera_info_url {url!r}: only file:// URLs (or a path) are supported, not {scheme}://')
        text = rest
    if '${' in text:
        raise InvalidInput(f'camera_info_url {url!r}: unknown substitution (only ${{NAME}} and ${{ROS_HOME}})')
    return Path(text)
