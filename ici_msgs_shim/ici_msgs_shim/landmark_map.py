"""Known 3D landmarks: a YAML file (``frame_id``, id -> [x, y, z] in metres) or a latched cloud.

YAML form::

    frame_id: map
    landmarks:
      17: [1.25, -0.5, 2.0]
      42: [3.0, 0.75, 1.5]
    covariances:          # optional: landmarks that are not exact (learned ones), in m^2,
      42: [1.0e-4, 0, 0, 1.0e-4, 0, 4.0e-4]   # upper triangle xx, xy, xz, yy, yz, zz

A landmark without a covariance is taken as exact (a survey).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray

from ici_geometry.errors import InvalidInput
from ici_msgs_shim.backends import MessageBackend
from ici_msgs_shim.clouds import cloud_message, read_cloud
from ici_msgs_shim.layout import MAP_LAYOUT

UPPER_TRIANGLE = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


@dataclass(frozen=True, eq=False)
class LandmarkMap:
    frame_id: str
    ids: NDArray[np.uint32]  # unique
    points: NDArray[np.float64]  # (n, 3)
    covariances: NDArray[np.float64] | None = None  # (n, 3, 3) m^2, zero for exact landmarks; None: all exact

    @classmethod
    def create(cls, frame_id: str, ids: ArrayLike, points: ArrayLike, covariances: ArrayLike | None = None) -> LandmarkMap:
        ids_array = np.asarray(ids)
        if ids_array.size and (ids_array.min() < 0 or ids_array.max() >= 2**32):
            raise InvalidInput('landmark ids must be in [0, 2^32)')
        ids_array = ids_array.astype(np.uint32)
        points_array = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(points_array) != len(ids_array):
            raise InvalidInput(f'{len(ids_array)} ids but {len(points_array)} points')
        if len(np.unique(ids_array)) != len(ids_array):
            raise InvalidInput('landmark map has duplicate ids')
        if not np.all(np.isfinite(points_array)):
            raise InvalidInput('landmark map has non-finite coordinates')
        if covariances is None:
            return cls(str(frame_id), ids_array, points_array)
        cov = np.asarray(covariances, dtype=np.float64)
        if cov.shape != (len(ids_array), 3, 3) or not np.all(np.isfinite(cov)):
            raise InvalidInput(f'landmark covariances must be finite, one 3 x 3 per landmark; got shape {cov.shape}')
        # rounding leaves a PSD matrix's smallest eigenvalue at about -1e-16 of its largest: the tolerance is relative
        eigenvalues = np.linalg.eigvalsh(0.5 * (cov + cov.transpose(0, 2, 1))) if len(cov) else np.zeros((0, 3))
        if np.abs(cov - cov.transpose(0, 2, 1)).max(initial=0.0) > 1e-9 * max(np.abs(cov).max(initial=0.0), 1e-30) \
                or np.any(eigenvalues[:, 0] < -1e-12 * np.maximum(eigenvalues[:, -1], 1.0)):
            raise InvalidInput('landmark covariances must be symmetric and positive semi-definite')
        return cls(str(frame_id), ids_array, points_array, cov)

    def __len__(self) -> int:
        return len(self.ids)

    def _rows(self, ids: ArrayLike) -> tuple[NDArray[np.bool_], NDArray[np.intp]]:
        """(known mask over ``ids``, the map rows of the known ones in the order given)."""
        query = np.asarray(ids, dtype=np.uint32)
        order = np.argsort(self.ids)
        sorted_ids = self.ids[order]
        pos = np.clip(np.searchsorted(sorted_ids, query), 0, max(len(sorted_ids) - 1, 0))
        known = (sorted_ids[pos] == query) if len(sorted_ids) else np.zeros(len(query), bool)
        return known, order[pos[known]]

    def lookup(self, ids: ArrayLike) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """(known mask, points of the known ids in the order given)."""
        known, rows = self._rows(ids)
        return known, self.points[rows]

    def lookup_covariances(self, ids: ArrayLike) -> NDArray[np.float64] | None:
        """Covariances (k, 3, 3) of the known ones among ``ids``, in the order given; None if every landmark is exact."""
        return None if self.covariances is None else self.covariances[self._rows(ids)[1]]


def combined_map(surveyed: LandmarkMap, ids: ArrayLike, points: ArrayLike, covariances: ArrayLike) -> LandmarkMap:
    """``surveyed`` (exact, unless it has covariances) with more landmarks ``ids`` at ``points``, ``covariances``."""
    ids, points = np.asarray(ids), np.asarray(points, dtype=np.float64).reshape(-1, 3)
    own = surveyed.covariances if surveyed.covariances is not None else np.zeros((len(surveyed), 3, 3))
    return LandmarkMap.create(surveyed.frame_id, np.concatenate([surveyed.ids.astype(np.int64), ids.astype(np.int64)]),
                              np.vstack([surveyed.points, points]),
                              np.concatenate([own, np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3)]))


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate mapping keys (PyYAML keeps the last one silently)."""


def _construct_unique_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    mapping: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in mapping:
            raise InvalidInput(f'duplicate key {key!r} (line {key_node.start_mark.line + 1})')
        mapping[key] = loader.construct_object(value_node, deep=True)
    return mapping


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping,
)


def load_landmark_map(path: str | Path) -> LandmarkMap:
    """Read a map YAML; ``ValueError`` naming the file and the problem if it is malformed."""
    path = Path(path)
    try:
        document = yaml.load(path.read_text(), Loader=_UniqueKeyLoader)  # noqa: S506 - safe loader
    except (OSError, yaml.YAMLError, ValueError) as exc:  # PyYAML's constructors raise ValueError too
        raise InvalidInput(f'{path}: cannot read landmark map: {exc}') from None
    if not isinstance(document, dict) or not isinstance(document.get('landmarks'), dict):
        raise InvalidInput(f'{path}: expected a mapping with "frame_id" and "landmarks"')
    frame_id = document.get('frame_id', 'map')
    ids, points = [], []
    for key, value in document['landmarks'].items():
        if not isinstance(key, int) or isinstance(key, bool):
            raise InvalidInput(f'{path}: landmark id {key!r} is not an integer')
        if (
            not isinstance(value, list)
            or len(value) != 3
            or not all(isinstance(c, (int, float)) and math.isfinite(c) for c in value)
        ):
            raise InvalidInput(f'{path}: landmark {key}: expected [x, y, z], got {value!r}')
        ids.append(key)
        points.append(value)
    covariances = None
    if document.get('covariances') is not None:
        given = document['covariances']
        if not isinstance(given, dict):
            raise InvalidInput(f'{path}: "covariances" must map landmark ids to [xx, xy, xz, yy, yz, zz]')
        row = {pid: i for i, pid in enumerate(ids)}
        covariances = np.zeros((len(ids), 3, 3))
        for key, value in given.items():
            if key not in row:
                raise InvalidInput(f'{path}: covariance for landmark {key!r}, which the map does not have')
            if (not isinstance(value, list) or len(value) != 6
                    or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in value)):
                raise InvalidInput(f'{path}: landmark {key}: covariance must be [xx, xy, xz, yy, yz, zz], got {value!r}')
            xx, xy, xz, yy, yz, zz = value
            covariances[row[key]] = [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]
    try:
        return LandmarkMap.create(str(frame_id), np.array(ids, dtype=np.int64), points, covariances)
    except InvalidInput as exc:
        raise InvalidInput(f'{path}: {exc}') from None


def _yaml_float(value: float) -> str:
    """``repr`` (it loads back exactly), with a '.' in the mantissa: YAML 1.1 reads 1e-05 as a string."""
    text = repr(float(value))
    mantissa, e, exponent = text.partition('e')
    return f'{mantissa}.0e{exponent}' if e and '.' not in mantissa else text


def save_landmark_map(landmark_map: LandmarkMap, path: str | Path) -> None:
    """Write the map as YAML; floats are written with ``repr`` so they load back exactly."""
    lines = [f'frame_id: {landmark_map.frame_id}', 'landmarks:']
    lines += [
        f'  {int(i)}: [{_yaml_float(x)}, {_yaml_float(y)}, {_yaml_float(z)}]'
        for i, (x, y, z) in zip(landmark_map.ids, landmark_map.points)
    ]
    if landmark_map.covariances is not None:
        lines.append('covariances:')
        lines += [f'  {int(i)}: [{", ".join(_yaml_float(c[a, b]) for a, b in UPPER_TRIANGLE)}]'
                  for i, c in zip(landmark_map.ids, landmark_map.covariances) if np.any(c)]
    Path(path).write_text('\n'.join(lines) + '\n')


def landmark_map_to_cloud(backend: MessageBackend, landmark_map: LandmarkMap, stamp_ns: int = 0) -> Any:
    columns = {
        'id': landmark_map.ids,
        'x': landmark_map.points[:, 0],
        'y': landmark_map.points[:, 1],
        'z': landmark_map.points[:, 2],
    }
    return cloud_message(backend, MAP_LAYOUT, columns, stamp_ns, landmark_map.frame_id)


def landmark_map_from_cloud(msg: Any) -> LandmarkMap:
    _, frame_id, columns = read_cloud(MAP_LAYOUT, msg)
    points = np.column_stack([columns['x'], columns['y'], columns['z']])
    return LandmarkMap.create(frame_id, columns['id'], points)
