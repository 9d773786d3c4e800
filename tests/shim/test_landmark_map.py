"""Landmark-map YAML files: exact round trip and clear errors."""

from pathlib import Path

import numpy as np
import pytest

from ici_msgs_shim import LandmarkMap, load_landmark_map, save_landmark_map


def test_yaml_round_trip_is_exact(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    original = LandmarkMap.create('world', [2**32 - 1, 0, 17, 5], np.vstack([rng.normal(size=(3, 3)) * 1e3, [1e-05, -3e20, 2.5e-300]]))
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


def test_covariances_round_trip_and_exact_landmarks_stay_exact(tmp_path: Path) -> None:
    covariances = np.zeros((3, 3, 3))
    covariances[1] = [[4e-4, 1e-5, 0], [1e-5, 9e-4, -2e-5], [0, -2e-5, 1e-3]]
    original = LandmarkMap.create('map', [5, 6, 7], np.arange(9.0).reshape(3, 3), covariances)
    save_landmark_map(original, tmp_path / 'm.yaml')
    text = (tmp_path / 'm.yaml').read_text()
    assert 'covariances:\n  6: [' in text and '  5: [' not in text.split('covariances:')[1]  # exact ones are not written
    loaded = load_landmark_map(tmp_path / 'm.yaml')
    np.testing.assert_array_equal(loaded.covariances, covariances)  # repr floats: bit for bit
    np.testing.assert_array_equal(loaded.lookup_covariances([7, 6, 99]), covariances[[2, 1]])
    assert LandmarkMap.create('map', [1], [[0, 0, 0]]).lookup_covariances([1]) is None


def test_combined_map_appends_uncertain_landmarks_to_an_exact_survey() -> None:
    from ici_msgs_shim import combined_map

    survey = LandmarkMap.create('site', [1, 2], [[0, 0, 0], [1, 1, 1]])
    combined = combined_map(survey, [9], [[2, 2, 2]], [np.eye(3) * 1e-4])
    assert combined.frame_id == 'site' and combined.ids.tolist() == [1, 2, 9]
    np.testing.assert_array_equal(combined.lookup_covariances([1, 9]), [np.zeros((3, 3)), np.eye(3) * 1e-4])
    with pytest.raises(ValueError, match='duplicate ids'):
        combined_map(survey, [2], [[2, 2, 2]], [np.eye(3)])


@pytest.mark.parametrize(
    ('text', 'reason'),
    [
        ('landmarks:\n  1: [0, 0, 0]\ncovariances:\n  2: [1, 0, 0, 1, 0, 1]\n', 'which the map does not have'),
        ('landmarks:\n  1: [0, 0, 0]\ncovariances:\n  1: [1, 0, 0]\n', r'must be \[xx, xy, xz, yy, yz, zz\]'),
        ('landmarks:\n  1: [0, 0, 0]\ncovariances:\n  1: [1, 0, 0, 1, 0, .nan]\n', r'must be \[xx, xy, xz, yy, yz, zz\]'),
        ('landmarks:\n  1: [0, 0, 0]\ncovariances:\n  1: [1, 5, 0, 1, 0, 1]\n', 'positive semi-definite'),
        ('landmarks:\n  1: [0, 0, 0]\ncovariances: [1, 2]\n', '"covariances" must map landmark ids'),
    ],
)
def test_malformed_covariances_name_the_problem(tmp_path: Path, text: str, reason: str) -> None:
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ValueError, match=reason):
        load_landmark_map(path)


def test_the_semi_definite_test_is_relative_to_the_covariance_scale() -> None:
    """A huge, nearly singular covariance is positive semi-definite up to rounding (its smallest eigenvalue
    ~1e-16 of its largest, of either sign): accepted. A clearly indefinite one is refused at any scale."""
    rng = np.random.default_rng(1)
    axes = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    for largest in (1e-6, 1.0, 1e20):
        nearly_singular = axes @ np.diag([largest, 1e-3 * largest, -1e-15 * largest]) @ axes.T
        LandmarkMap.create('map', [1], [[0.0, 0.0, 0.0]], [0.5 * (nearly_singular + nearly_singular.T)])
        indefinite = axes @ np.diag([largest, 1e-3 * largest, -1e-3 * largest]) @ axes.T
        with pytest.raises(ValueError, match='positive semi-definite'):
            LandmarkMap.create('map', [1], [[0.0, 0.0, 0.0]], [0.5 * (indefinite + indefinite.T)])
