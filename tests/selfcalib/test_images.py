"""The image front end: tracks from pairwise matches, and input validation."""

import numpy as np
import pytest

from ici_selfcalib.images import build_tracks, calibrate_from_images, match


def test_union_find_chains_matches_into_tracks_and_drops_conflicts() -> None:
    # three images with features f0, f1, f2 each, at distinct pixels
    points = [np.array([[10.0 * k + f, f] for f in range(3)]) for k in range(3)]
    matches = {
        (0, 1): [(0, 0), (1, 1)],
        (1, 2): [(0, 0), (1, 1)],
        (0, 2): [(2, 1)],  # image 0's f2 also joins the f1 chain: two features of image 0 in one track
    }
    tracks = build_tracks(points, matches)
    # only the clean chain (0, f0) - (1, f0) - (2, f0) survives; the conflicting component is dropped
    assert [len(t) for t in tracks] == [1, 1, 1]
    (track_id,) = tracks[0]
    assert all(list(t) == [track_id] for t in tracks)
    assert [t[track_id] for t in tracks] == [(0.0, 0.0), (10.0, 0.0), (20.0, 0.0)]


def test_mutual_ratio_test_matching() -> None:
    rng = np.random.default_rng(0)
    d1 = rng.normal(size=(50, 128)).astype(np.float32)
    d2 = d1[::-1] + rng.normal(scale=0.01, size=(50, 128)).astype(np.float32)
    pairs = match(d1, d2)
    assert sorted(pairs) == [(i, 49 - i) for i in range(50)]


def test_image_input_is_validated() -> None:
    with pytest.raises(ValueError, match='at least 3 images'):
        calibrate_from_images([np.zeros((10, 10), np.uint8)] * 2)
    with pytest.raises(ValueError, match='uint8'):
        calibrate_from_images([np.zeros((10, 10), np.float32)] * 3)
    with pytest.raises(ValueError, match='same size'):
        calibrate_from_images([np.zeros((10, 10), np.uint8), np.zeros((12, 10), np.uint8), np.zeros((10, 10), np.uint8)])


@pytest.mark.slow
def test_fountain_images_calibrate_within_two_percent_focal_and_five_percent_principal_point(shared_data) -> None:
    """fountain_p11, 4x downscaled (768x512): the images alone against the data's K, scaled to match.

    The motion is close to critical (rotation axes a median 4 deg apart), so the
    Kruppa stage alone is off by ~15 % in focal length and a quarter of the image
    height in v0; the bundle adjustment started from the Kruppa focal lengths and
    the image centre reaches the right minimum (measured: 0.1-0.3 % focal, < 0.5 px
    principal point, 0.16 px reprojection RMS). The tolerances are the issue's.
    """
    import cv2

    from ici_geometry import Intrinsics

    folder = shared_data / 'fountain_p11' / 'images'
    images = [cv2.resize(cv2.imread(str(p)), None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
              for p in sorted(folder.glob('*.jpg'))]
    truth = Intrinsics.from_matrix(np.loadtxt(folder / 'K.txt')[:3]).scaled(0.25)
    c = calibrate_from_images(images)
    assert abs(c.fx / truth.fx - 1) < 0.02 and abs(c.fy / truth.fy - 1) < 0.02
    assert abs(c.u0 - truth.u0) < 0.05 * 768 and abs(c.v0 - truth.v0) < 0.05 * 512


def test_euroc_images_through_a_strong_lens_are_refused_with_the_reason(shared_data) -> None:
    """euroc_lcd: four views of cam0 (official D moves the corners ~165 px) in two pairs that see different
    parts of the room: too few independent pairs for four intrinsics, so a refusal that says so - never a K."""
    import cv2

    from ici_geometry.errors import IciError
    from ici_selfcalib.images import calibrate_from_images

    folder = shared_data / 'euroc_lcd'
    images = [cv2.imread(str(folder / f'left_img_{k}.png'), cv2.IMREAD_GRAYSCALE) for k in range(4)]
    with pytest.raises(IciError, match='do not constrain every intrinsic parameter'):
        calibrate_from_images(images)


@pytest.mark.parametrize(('first', 'second'), [('left_img_0', 'left_img_1'), ('left_img_2', 'left_img_3'),
                                               ('left_img_0', 'right_img_0')])
def test_euroc_fundamental_matrices_keep_the_image_rim_as_the_official_undistortion_does(shared_data, first, second) -> None:
    """F on raw pixels of a strong lens (corners moved ~165 px) does not lose the image's rim to the lens:
    its inlier share beyond 330 px from the centre (measured on ici's mutual matches 0.94, 0.75, 0.89 at
    3 px; 32-66 rim matches) is what F finds there on the same matches undistorted with the official K
    and D (0.94, 0.72, 0.91). Where the rim's share is lower it is the matches' (blur, foreshortening),
    not the model's. Tolerance: three binomial stds of the undistorted share (0.04-0.08)."""
    import cv2

    from ici_selfcalib.fundamental import estimate_fundamental
    from ici_selfcalib.images import detect

    folder = shared_data / 'euroc_lcd'
    K = np.array([[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1]])  # cam0's, as the README gives it
    D = np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0])  # (cam1's differs by < 0.3 %)
    (p1, d1), (p2, d2) = (detect(cv2.imread(str(folder / f'{name}.png'), cv2.IMREAD_GRAYSCALE)) for name in (first, second))
    i, j = np.array(match(d1, d2)).T
    raw1, raw2 = p1[i], p2[j]
    undistorted1, undistorted2 = (cv2.undistortPoints(p.reshape(-1, 1, 2), K, D, P=K).reshape(-1, 2) for p in (raw1, raw2))
    rim = np.linalg.norm(raw1 - K[:2, 2], axis=1) > 330.0
    raw_share = estimate_fundamental(raw1, raw2, threshold_px=3.0).inliers[rim].mean()
    undistorted_share = estimate_fundamental(undistorted1, undistorted2, threshold_px=3.0).inliers[rim].mean()
    std = np.sqrt(undistorted_share * (1 - undistorted_share) / rim.sum())
    assert rim.sum() >= 20 and raw_share >= undistorted_share - 3 * std, (raw_share, undistorted_share, rim.sum())
