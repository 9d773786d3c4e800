"""Self-calibration straight from images: features, matching, tracks, then the track pipeline.

SIFT (or ORB) features; every pair of images matched with Lowe's ratio test
and a mutual-nearest check; matches chained into tracks by union-find, and a
track that would hold two features of one image is dropped (it joins two
different scene points). The tracks then go through ``calibrate_from_tracks``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import InvalidInput
from ici_selfcalib.calibration import Calibration
from ici_selfcalib.tracks import UNSET, SelfCalibrationOptions, Unset, calibrate_from_tracks


def gray_image(image: NDArray) -> NDArray[np.uint8]:
    """(H, W) uint8 grey from grey or BGR uint8; ValueError for anything else."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise InvalidInput(f'images must be uint8, got {image.dtype}')
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    raise InvalidInput(f'images must be grayscale (H, W) or BGR (H, W, 3), got shape {image.shape}')


def detect(gray: NDArray[np.uint8], features: str = 'sift', max_features: int = 4000):
    if features == 'sift':
        detector = cv2.SIFT_create(nfeatures=max_features)
    elif features == 'orb':
        detector = cv2.ORB_create(nfeatures=max_features)
    else:
        raise InvalidInput(f"features must be 'sift' or 'orb', got {features!r}")
    keypoints, descriptors = detector.detectAndCompute(gray, None)
    points = np.array([k.pt for k in keypoints], float).reshape(-1, 2)
    return points, descriptors


def match(descriptors_1, descriptors_2, features: str = 'sift', ratio: float = 0.8) -> list[tuple[int, int]]:
    """Mutual nearest neighbours that also pass the ratio test."""
    if descriptors_1 is None or descriptors_2 is None or len(descriptors_1) < 2 or len(descriptors_2) < 2:
        return []
    matcher = cv2.BFMatcher(cv2.NORM_L2 if features == 'sift' else cv2.NORM_HAMMING)
    forward = [candidates[0] for candidates in matcher.knnMatch(descriptors_1, descriptors_2, k=2)
               if len(candidates) == 2 and candidates[0].distance < ratio * candidates[1].distance]
    if not forward:
        return []
    # the mutual check needs the nearest neighbour back only for the features the ratio test kept: a tenth to
    # a quarter of them, so the second brute-force pass shrinks as much (the same neighbours, exactly)
    kept = np.unique([m.trainIdx for m in forward])
    backward = {int(kept[m.queryIdx]): m.trainIdx for m in matcher.match(descriptors_2[kept], descriptors_1)}
    return [(m.queryIdx, m.trainIdx) for m in forward if backward.get(m.trainIdx) == m.queryIdx]


FEATURE_ID_SPAN = 1 << 24  # track id = image id * this + feature index (the track's first feature)


def build_tracks(points: list[NDArray[np.float64]], matches: dict[tuple[int, int], list[tuple[int, int]]],
                 image_ids: Sequence[int] | None = None):
    """Union-find over (image, feature); returns one dict track id -> (u, v) per image.

    Tracks are numbered 0, 1, ... unless ``image_ids`` (one non-negative integer per image, increasing) is
    given: then a track's id is that of its first feature, ``image_id * FEATURE_ID_SPAN + feature``, the
    same whatever other images are in the set as long as that feature's image is.
    """
    parent: dict[tuple[int, int], tuple[int, int]] = {}

    def find(node):
        while parent.setdefault(node, node) != node:
            parent[node] = parent[parent[node]]
            node = parent[node]
        return node

    for (i, j), pairs in matches.items():
        for a, b in pairs:
            root_a, root_b = find((i, a)), find((j, b))
            if root_a != root_b:
                parent[root_a] = root_b
    members: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for node in list(parent):
        members.setdefault(find(node), []).append(node)
    tracks: list[dict[int, tuple[float, float]]] = [{} for _ in points]
    track_id = 0
    for nodes in members.values():
        images = [image for image, _ in nodes]
        if len(nodes) < 2 or len(set(images)) != len(images):
            continue  # a singleton, or two features of one image in one track
        if image_ids is not None:
            image, feature = min(nodes)
            track_id = int(image_ids[image]) * FEATURE_ID_SPAN + int(feature)
        for image, feature in nodes:
            tracks[image][track_id] = tuple(points[image][feature])
        track_id += 1
    return tracks


def tracks_from_images(images: Sequence[NDArray], *, features: str = 'sift', max_features: int = 4000, ratio: float = 0.8):
    grays = [gray_image(image) for image in images]
    if len({g.shape for g in grays}) != 1:
        raise InvalidInput('all images must have the same size (one camera)')
    detected = [detect(g, features, max_features) for g in grays]
    matches = {
        (i, j): match(detected[i][1], detected[j][1], features, ratio)
        for i, j in itertools.combinations(range(len(images)), 2)
    }
    height, width = grays[0].shape
    return build_tracks([points for points, _ in detected], matches), (width, height)


def calibrate_from_images(
    images: Sequence[NDArray],
    *,
    options: SelfCalibrationOptions | None = None,
    refine: bool | Unset = UNSET,
    features: str | Unset = UNSET,
    max_features: int | Unset = UNSET,
    ratio: float | Unset = UNSET,
    threshold_px: float | Unset = UNSET,
) -> Calibration:
    """Constant intrinsics of the camera that took ``images`` (grayscale or BGR uint8, one size).

    ``options`` (:class:`~ici_selfcalib.tracks.SelfCalibrationOptions`) holds every setting, from the
    features to the bundle adjustment; the keywords are shortcuts for its fields.
    """
    options = (options or SelfCalibrationOptions()).updated(
        refine=refine, features=features, max_features=max_features, ratio=ratio, threshold_px=threshold_px)
    if len(images) < 3:
        raise InvalidInput(f'self-calibration needs at least 3 images, got {len(images)}')
    tracks, image_size = tracks_from_images(images, features=options.features, max_features=options.max_features,
                                            ratio=options.ratio)
    return calibrate_from_tracks(tracks, image_size, options=options)
