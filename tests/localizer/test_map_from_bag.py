"""``ici-map-from-bag``: a map and a trajectory from tracks alone (Sec. 6.2 bootstrap, Sec. 5 extension).

The scene: 14 views from general directions (the paper's Sec. 7.8 "different points of view",
tests/helpers/structure_scenes.py) of 40 points, every intrinsic new per view, sigma = 0.5 px,
written as an ici bag. Tolerances: each landmark's error against its own covariance, d^2 =
e^T C^-1 e, is chi^2(3) if the covariance is honest; we require every d^2 below 23.7, the
chi^2(3) quantile of a 0.1 % false alarm over the 40 landmarks (1 - 1e-3 / 40).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from structure_scenes import structure_scene

from ici_geometry import Camera, Intrinsics
from ici_geometry.distortion import Distortion
from ici_geometry.least_squares import chi_square_quantile
from ici_geometry.scene import SceneFrame
from ici_localizer.map_from_bag import main
from ici_msgs_shim import LandmarkMap, load_landmark_map
from ici_msgs_shim.camera_yaml import write_camera_yaml
from ici_msgs_shim.recording import write_ici_bag

REPO = Path(__file__).resolve().parents[2]


def general_views_bag(path: Path, camera: Camera | None = None):
    scene = structure_scene(np.random.default_rng(1), n_views=14, n_points=40, sigma=0.5, general=True, camera=camera)
    ids = np.arange(40, dtype=np.uint32)
    frames = [SceneFrame(stamp_ns=10**18 + k * 10**8, R=R, t=t, intrinsics=k_true, ids=ids,
                         pixels=np.array([o[i] for i in range(40)]), true_pixels=np.array([o[i] for i in range(40)]))
              for k, ((R, t), k_true, o) in enumerate(zip(scene.poses, scene.intrinsics, scene.observations))]
    write_ici_bag(path, frames=frames, landmark_map=LandmarkMap.create('map', [], np.zeros((0, 3))), image_size=(640, 480))
    return scene


def test_metric_map_and_trajectory_from_general_views(tmp_path: Path, capsys) -> None:
    scene = general_views_bag(tmp_path / 'views')
    distance = float(np.linalg.norm(scene.points[3] - scene.points[7]))
    out, trajectory = tmp_path / 'map.yaml', tmp_path / 'trajectory.csv'
    code = main([str(tmp_path / 'views'), str(out), '--known-distance', '3', '7', repr(distance), '--pixel-noise-px', '0.5',
                 '--trajectory', str(trajectory), '--quiet'])
    assert code == 0, capsys.readouterr().err
    learned = load_landmark_map(out)
    assert len(learned) == 40 and learned.covariances is not None
    R1, t1 = scene.poses[0]  # the map's frame is the first camera's
    errors = learned.points - np.array([R1 @ scene.points[int(i)] + t1 for i in learned.ids])
    d2 = np.einsum('ni,nij,nj->n', errors, np.linalg.inv(learned.covariances), errors)
    assert np.max(d2) < chi_square_quantile(1 - 1e-3 / 40, 3), f'worst d2 {np.max(d2):.1f}'
    rows = trajectory.read_text().splitlines()
    assert rows[0] == 'stamp_ns,x,y,z,qx,qy,qz,qw,fx,fy,u0,v0' and len(rows) == 15  # every view posed
    first = np.array(rows[1].split(','), dtype=float)
    assert np.linalg.norm(first[1:4]) < 0.01 * distance  # the first camera is the origin (re-localized, so not exactly)


def test_a_still_lens_maps_with_constant_intrinsics(tmp_path: Path, capsys) -> None:
    """``--constant-intrinsics``: the same scene through one camera; the learning windows share its
    intrinsics and the landmarks stay inside their covariances (the same 0.1 % bound)."""
    scene = general_views_bag(tmp_path / 'views', camera=Camera(Intrinsics(800.0, 808.0, 322.0, 236.0)))
    distance = float(np.linalg.norm(scene.points[3] - scene.points[7]))
    out = tmp_path / 'map.yaml'
    code = main([str(tmp_path / 'views'), str(out), '--known-distance', '3', '7', repr(distance), '--pixel-noise-px', '0.5',
                 '--constant-intrinsics', '--quiet'])
    assert code == 0, capsys.readouterr().err
    learned = load_landmark_map(out)
    R1, t1 = scene.poses[0]
    errors = learned.points - np.array([R1 @ scene.points[int(i)] + t1 for i in learned.ids])
    d2 = np.einsum('ni,nij,nj->n', errors, np.linalg.inv(learned.covariances), errors)
    assert len(learned) == 40 and np.max(d2) < chi_square_quantile(1 - 1e-3 / 40, 3), f'worst d2 {np.max(d2):.1f}'


def test_tracks_through_a_lens_are_refused_without_its_calibration_and_mapped_with_it(tmp_path: Path, capsys) -> None:
    # a fixed camera with a webcam's barrel lens (chessboard_right's radial terms): the points move by up
    # to ~10 px at the edge of the views, 20 times the noise; the pinhole bootstrap cannot explain that
    lens = Camera(Intrinsics(800.0, 820.0, 330.0, 230.0), Distortion('plumb_bob', (-0.28, 0.10)), (640, 480))
    scene = general_views_bag(tmp_path / 'views', lens)
    distance = float(np.linalg.norm(scene.points[3] - scene.points[7]))
    arguments = [str(tmp_path / 'views'), str(tmp_path / 'map.yaml'), '--known-distance', '3', '7', repr(distance),
                 '--pixel-noise-px', '0.5', '--quiet']
    assert main(arguments) == 2
    assert 'distorting lens' in capsys.readouterr().err
    assert not (tmp_path / 'map.yaml').exists()
    write_camera_yaml(tmp_path / 'camera.yaml', 'camera', lens.intrinsics, lens.image_size, lens.distortion)
    assert main([*arguments, '--calibration', str(tmp_path / 'camera.yaml')]) == 0, capsys.readouterr().err
    learned = load_landmark_map(tmp_path / 'map.yaml')
    R1, t1 = scene.poses[0]
    errors = learned.points - np.array([R1 @ scene.points[int(i)] + t1 for i in learned.ids])
    d2 = np.einsum('ni,nij,nj->n', errors, np.linalg.inv(learned.covariances), errors)
    assert len(learned) == 40 and np.max(d2) < chi_square_quantile(1 - 1e-3 / 40, 3), f'worst d2 {np.max(d2):.1f}'


def test_a_walk_that_only_pans_is_refused_not_mapped(tmp_path: Path, capsys) -> None:
    code = main([str(REPO / 'bags' / 'walk'), str(tmp_path / 'map.yaml'), '--pixel-noise-px', '0.5', '--quiet'])
    assert code == 2
    assert 'does not determine the scene' in capsys.readouterr().err
    assert not (tmp_path / 'map.yaml').exists()


def test_bad_arguments_are_one_line_errors(tmp_path: Path, capsys) -> None:
    assert main([str(tmp_path / 'nothing'), str(tmp_path / 'map.yaml'), '--quiet']) == 2
    assert 'ici-map-from-bag: error:' in capsys.readouterr().err
    general_views_bag(tmp_path / 'views')
    assert main([str(tmp_path / 'views'), str(tmp_path / 'map.yaml'), '--known-distance', 'a', 'b', '1', '--quiet']) == 2
    assert '--known-distance takes two landmark ids' in capsys.readouterr().err
    assert main([str(tmp_path / 'views'), str(tmp_path / 'map.yaml'), '--views', '30', '--quiet']) == 2
    assert 'the bootstrap needs 30' in capsys.readouterr().err
