"""Landmark-map YAML files: exact round trip and clear errors."""

from pathlib import Path

import numpy as np
import pytest

from ici_msgs_shim import LandmarkMap, load_landmark_map, save_landmark_map


def test_yaml_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    original = LandmarkMap.create('world', [2**32 - 1, 0, 17], rng.normal(size=(3, 3)) * 1e3)
    save_landmark_map(original, tmp_path / 'm.yaml')
    loaded = load_landmark_map(tmp_path / 'm.yaml')
    assert loaded.frame_id == 'world'
    np.testing.assert_array_equal(loaded.ids, original.ids)
    np.testing.assert_array_equal(loaded.points, original.points)


def test_lookup_returns_known_points_in_query_order() -> None:
    landmark_map = LandmarkMap.create('map', [30, 10, 20], [[3, 3, 3], [1, 1, 1], [2, 2, 2]])
    known, points = landmark_map.lookup([20, 99, 30, 10])
    assert known.tolist() == [True, False, True, True]
    np.testing.assert_array_equal(points, [[2, 2, 2], [3, 3, 3], [1, 1, 1]])
    known, points = LandmarkMap.create('map', [], np.zeros((0, 3))).lookup([1])
    assert known.tolist() == [False] and points.shape == (0, 3)


@pytest.mark.parametrize(
    ('text', 'reason'),
    [
        ('frame_id: map\nlandmarks:\n  1: [0, 0, 0]\n  1: [1, 1, 1]\n', 'duplicate key 1'),
        ('frame_id: map\nlandmarks:\n  a: [0, 0, 0]\n', "id 'a' is not an integer"),
        ('frame_id: map\nlandmarks:\n  1: [0, 0]\n', r'expected \[x, y, z\]'),
        ('frame_id: map\nlandmarks:\n  1: [0, .nan, 0]\n', r'expected \[x, y, z\]'),
        ('frame_id: map\nlandmarks:\n  -1: [0, 0, 0]\n', r'ids must be in \[0, 2\^32\)'),
        ('- just a list\n', 'expected a mapping'),
        ('landmarks: [unclosed\n', 'cannot read landmark map'),
    ],
)
def test_malformed_map_files_name_the_problem(tmp_path: Path, text: str, reason: str) -> None:
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match=reason):
        load_landmark_map(path)


def test_a_missing_map_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='cannot read landmark map'):
        load_landmark_map(tmp_path / 'nope.yaml')
