"""``ici-make-bag``: readable output that matches its own ground truth, reproducibly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from bag_helpers import recorded_command, run_tool
from bag_meaning import bag_differences, map_differences

from ici_geometry import project
from ici_msgs_shim import intrinsics_from_camera_info, load_landmark_map, observations_from_cloud, pose_from_pose_stamped
from ici_msgs_shim.bagio import bag_info, read_messages
from ici_msgs_shim.recording import map_yaml_path
from ici_msgs_shim.topics import BAG_TOPICS, GROUND_TRUTH_CAMERA_INFO, GROUND_TRUTH_POSE, LANDMARKS

REPO = Path(__file__).resolve().parents[2]


def reprojection_residuals(bag: Path) -> np.ndarray:
    """Observed minus projected pixels of every observation, using the bag's own ground truth."""
    landmark_map = load_landmark_map(map_yaml_path(bag))
    frames: dict[int, dict[str, object]] = {}
    for topic, _, msg in read_messages(bag, [LANDMARKS, GROUND_TRUTH_POSE, GROUND_TRUTH_CAMERA_INFO]):
        if topic == LANDMARKS:
            obs = observations_from_cloud(msg)
            frames.setdefault(obs.stamp_ns, {})['obs'] = obs
        elif topic == GROUND_TRUTH_POSE:
            stamp, frame_id, R, t = pose_from_pose_stamped(msg)
            assert frame_id == 'map'
            frames.setdefault(stamp, {})['pose'] = (R, t)
        else:
            stamp, _, intrinsics, _ = intrinsics_from_camera_info(msg)
            frames.setdefault(stamp, {})['K'] = intrinsics.K
    residuals = []
    for parts in frames.values():
        assert set(parts) == {'obs', 'pose', 'K'}, 'every image has observations, a pose and a CameraInfo'
        obs = parts['obs']
        known, points = landmark_map.lookup(obs.ids)
        assert known.all()
        pixels, depth = project(parts['K'], *parts['pose'], points)
        assert np.all(depth > 0)
        residuals.append(obs.pixels - pixels)
    return np.concatenate(residuals)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_noise_free_bag_reprojects_exactly_with_its_ground_truth(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / 'exact'
    run_tool('ici-make-bag', str(bag), '--noise-px', '0', '--frames', '12', '--storage', storage)
    info = bag_info(bag)
    assert info.storage == storage
    assert {t.name: t.msgtype for t in info.topics} == {k: v[0] for k, v in BAG_TOPICS.items()}
    assert {t.name: t.count for t in info.topics} == {
        '/landmark_map': 1, '/landmarks': 12, '/ground_truth/pose': 12, '/ground_truth/camera_info': 12,
    }
    # only float32 quantisation of u, v remains: half an ulp at 640 px is 3e-5 px;
    # the pose passes through a quaternion (1e-16 rad x 15 m depth x 1100 px focal)
    assert np.max(np.abs(reprojection_residuals(bag))) < 1e-4


def test_noisy_bag_carries_the_requested_pixel_noise(tmp_path: Path) -> None:
    bag = tmp_path / 'noisy'
    run_tool('ici-make-bag', str(bag), '--noise-px', '1.5', '--seed', '9')
    r = reprojection_residuals(bag).ravel()
    # ~34k samples: the sample std has a relative standard error of 0.4%; allow 3%
    assert np.std(r) == pytest.approx(1.5, rel=0.03)


def test_same_seed_gives_the_same_messages_and_another_seed_does_not(tmp_path: Path) -> None:
    for name, seed in [('a', '5'), ('b', '5'), ('c', '6')]:
        run_tool('ici-make-bag', str(tmp_path / name), '--seed', seed, '--frames', '8')
    assert bag_differences(tmp_path / 'a', tmp_path / 'b') == []
    different = bag_differences(tmp_path / 'a', tmp_path / 'c')
    # another seed is another scene: pixels, poses and intrinsics all differ far beyond the tolerance
    assert any('/landmarks' in d and 'data[u]' in d for d in different)
    assert any('/ground_truth/pose' in d for d in different)


def test_committed_synthetic_bags_regenerate_with_the_same_meaning(tmp_path: Path) -> None:
    for committed in [REPO / 'bags' / name for name in ('synthetic_zoom', 'synthetic_zoom_sqlite3', 'kruppa_tracks', 'walk',
                                                         'synthetic_wide', 'synthetic_zoom_lens', 'synthetic_hold_zoom_hold')]:
        tool, _, *options = recorded_command(committed)
        options = [o for o in options if o != '--force']
        fresh = tmp_path / committed.name
        run_tool(tool, str(fresh), *options)
        assert bag_differences(fresh, committed) == [], committed.name
        assert map_differences(map_yaml_path(fresh), map_yaml_path(committed)) == [], committed.name


def test_refuses_to_overwrite_without_force(tmp_path: Path) -> None:
    run_tool('ici-make-bag', str(tmp_path / 'x'), '--frames', '2')
    result = run_tool('ici-make-bag', str(tmp_path / 'x'), '--frames', '2', check=False)
    assert result.returncode == 2
    assert 'exists; pass --force' in result.stderr
    assert run_tool('ici-make-bag', str(tmp_path / 'x'), '--frames', '3', '--force').returncode == 0
