"""``ici-convert-vgg``: the real VGG sets as bags, checked against the data's own numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from bag_helpers import run_tool
from bag_meaning import bag_differences, map_differences

from ici_geometry import project
from ici_msgs_shim.vgg import load_vgg_set, vgg_frames

REPO = Path(__file__).resolve().parents[2]

# reprojection RMS of the given P and points, as measured in shared/data/README.md
PUBLISHED_RMS = {'model_house': 0.62, 'merton1': 0.17, 'wadham': 0.19}


@pytest.mark.parametrize('name', sorted(PUBLISHED_RMS))
def test_ground_truth_reprojects_the_tracks_as_the_data_readme_says(shared_data: Path, name: str) -> None:
    data = load_vgg_set(shared_data / name)
    assert data.mirrored == (name == 'model_house')  # only model_house is stored mirrored
    residuals = []
    for frame in vgg_frames(data):
        known = frame.ids.astype(int)
        pixels, depth = project(frame.intrinsics.K, frame.R, frame.t, data.points[known])
        assert np.all(depth > 0), 'after un-mirroring every point is in front of every camera'
        residuals.append(frame.pixels - pixels)
    rms = np.sqrt(np.mean(np.sum(np.concatenate(residuals) ** 2, axis=1)))
    assert rms == pytest.approx(PUBLISHED_RMS[name], abs=0.005)  # the README quotes two decimals


@pytest.mark.parametrize('name', sorted(PUBLISHED_RMS))
def test_committed_vgg_bags_regenerate_with_the_same_meaning(shared_data: Path, tmp_path: Path, name: str) -> None:
    run_tool('ici-convert-vgg', str(shared_data / name), str(tmp_path / name))
    assert bag_differences(tmp_path / name, REPO / 'bags' / name) == []
    assert map_differences(tmp_path / f'{name}_map.yaml', REPO / 'bags' / f'{name}_map.yaml') == []


def test_a_folder_that_is_not_a_vgg_set_is_a_clear_error(tmp_path: Path) -> None:
    result = run_tool('ici-convert-vgg', str(tmp_path), str(tmp_path / 'out'), check=False)
    assert result.returncode == 2
    assert 'no *.P files' in result.stderr and 'Traceback' not in result.stderr
