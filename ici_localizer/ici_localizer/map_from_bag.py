"""``ici-map-from-bag BAG OUT.yaml``: a landmark map and a trajectory from a bag of tracks alone.

No survey, no calibration: the bag's ``/landmarks`` tracks are all there is.

1. Bootstrap (Werman et al. Sec. 6.2, :func:`~ici_localizer.pose_and_structure.pose_and_structure`):
   ``--views`` frames from the start of the bag, spaced as widely as keeps half the landmarks
   consecutive frames share (at least ``--min-common``) seen in all of them, give every pose, every
   frame's intrinsics and those landmarks, up to scale (or metric with ``--known-distance ID1 ID2
   METRES``), in the frame of the first camera (optical axes: x right, y down, z forward). A
   critical, ambiguous or undetermined start is refused, with the reason.
2. Growth (:mod:`ici_localizer.incremental_map`): every later keyframe that sees enough of the
   landmarks so far joins the same reconstruction, as COLMAP's incremental mapper grows one: registered
   by Sec. 4.1 inside RANSAC (its pose and its own intrinsics), new landmarks triangulated once three
   keyframes see them, and a joint adjustment of every keyframe and landmark (priors included) each time
   the keyframes grew by a quarter. Tracks may come and go: a landmark needs only its own keyframes.
   With ``--constant-intrinsics`` (a lens that holds still) the final adjustment gives every keyframe one
   set of intrinsics unless a likelihood ratio refutes it.
3. Every frame is then localized against the map, as the node would be.

The unit is the bootstrap's (the median landmark depth in the first camera) unless ``--known-distance``
sets it; then the map is scaled to that distance exactly and its covariances carry the distance's
uncertainty.

Through a distorting lens, ``--calibration CAMERA.yaml`` (camera_info_manager's format, e.g. what
``ici_selfcalib`` writes) undistorts every track first: the tracks become those of an ideal pinhole
with the calibration's K, and the per-frame intrinsics stay unknown. That holds while the lens keeps
the calibration's focal length (a zoom lens's distortion follows its focal length: map it with each
segment's own calibration). Without one, tracks a lens bends are refused by the bootstrap's noise test.

Writes the map YAML the node reads (``map_file``; every landmark with its covariance) and,
with ``--trajectory``, a CSV of the posed frames: stamp_ns, the camera centre x, y, z and its
orientation qx, qy, qz, qw (camera to map), fx, fy, u0, v0. Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ici_geometry import Camera, quaternion_xyzw_from_rotation
from ici_geometry.errors import Degenerate, IciError, InvalidInput
from ici_localizer.adaptive import AdaptiveOptions, IntrinsicsTracker, localize_adaptive
from ici_localizer.frames import FrameOutcome, LocalizerSettings
from ici_localizer.learning import LandmarkLearner, learn_from_frame
from ici_localizer.incremental_map import GrownReconstruction, grow_reconstruction
from ici_localizer.intrinsics_priors import IntrinsicsPriors
from ici_localizer.pose_and_structure import MAX_RELATIVE_SIGMA, Reconstruction, pose_and_structure
from ici_msgs_shim import LandmarkMap, Observations, image_size_of_camera_info, observations_from_cloud, save_landmark_map
from ici_msgs_shim.bagio import BagError, bag_info, read_messages
from ici_msgs_shim.camera_yaml import read_camera
from ici_msgs_shim.topics import LANDMARKS



@dataclass
class MapFromTracks:
    """What the tool builds: the map, every posed frame, how the bootstrap went and what the growth left."""

    landmark_map: LandmarkMap
    trajectory: list[tuple[int, np.ndarray, np.ndarray, tuple[float, float, float, float]]]  # stamp, R, t, (fx, fy, u0, v0)
    bootstrap_frames: list[int]
    bootstrap: Reconstruction
    frames: int
    learned: int  # landmarks beyond the bootstrap's
    grown: GrownReconstruction | None = None  # every keyframe's pose and intrinsics, as the joint adjustment left them


def image_size_from_bag(bag: str | Path) -> tuple[int, int] | None:
    """The image size of the bag's first CameraInfo that gives one (a camera topic before a ground-truth one), or None."""
    topics = [t.name for t in bag_info(bag).topics if t.msgtype == 'sensor_msgs/msg/CameraInfo']
    for topic in sorted(topics, key=lambda name: name.startswith('/ground_truth')):
        for _, _, msg in read_messages(bag, [topic]):
            size = image_size_of_camera_info(msg)
            if size is not None:
                return size
            break
    return None


def read_tracks(bag: str | Path) -> list[Observations]:
    """The bag's landmark frames, in time order (frames that break the contract are skipped and counted)."""
    frames, skipped = [], 0
    for _, _, msg in read_messages(bag, [LANDMARKS]):
        try:
            observations = observations_from_cloud(msg)
        except ValueError:
            skipped += 1
            continue
        finite = np.all(np.isfinite(observations.pixels), axis=1)
        _, counts = np.unique(observations.ids[finite], return_counts=True)
        if np.any(counts > 1):
            skipped += 1
            continue
        frames.append(Observations(observations.stamp_ns, observations.frame_id, observations.ids[finite],
                                   observations.pixels[finite]))
    if skipped:
        print(f'ici-map-from-bag: skipped {skipped} landmark messages that break the wire contract', file=sys.stderr)
    if not frames:
        raise InvalidInput(f'{bag}: no {LANDMARKS} frames')
    return frames


def undistorted(frames: list[Observations], camera: Camera) -> tuple[list[Observations], int]:
    """The frames as an ideal pinhole with ``camera``'s K would have seen them, and how many pixels were dropped
    (outside the lens model's valid radius, or not converging)."""
    result, dropped = [], 0
    for frame in frames:
        pixels, valid = camera.undistort_pixels(frame.pixels)
        dropped += int(np.count_nonzero(~valid))
        result.append(Observations(frame.stamp_ns, frame.frame_id, frame.ids[valid], pixels[valid]))
    return result, dropped


def _common(frames: list[Observations], chosen: list[int]) -> set[int]:
    return set(frames[chosen[0]].ids.tolist()).intersection(*[set(frames[i].ids.tolist()) for i in chosen[1:]])


def bootstrap_frames(frames: list[Observations], views: int, min_common: int) -> list[int]:
    """``views`` frames from the start, as widely spaced as keeps half the landmarks consecutive frames share.

    Wider spacing gives the bootstrap baseline; more common landmarks give it structure. Half of what
    ``views`` consecutive frames share (and at least ``min_common``) is the compromise.
    """
    if len(frames) < views:
        raise InvalidInput(f'the bag has {len(frames)} landmark frames; the bootstrap needs {views}')
    wanted = max(min_common, len(_common(frames, list(range(views)))) // 2)
    for step in range(max((len(frames) - 1) // max(views - 1, 1), 1), 0, -1):
        chosen = list(range(0, step * (views - 1) + 1, step))
        if len(_common(frames, chosen)) >= wanted:
            return chosen
    raise InvalidInput(f'no {views} frames from the start of the bag share {min_common} landmarks: '
                       'lower --views or --min-common')


def localize_and_learn(frames: Iterable, survey: LandmarkMap, learner: LandmarkLearner | None,
                       settings: LocalizerSettings, rng: np.random.Generator | None = None,
                       tracker: IntrinsicsTracker | None = None, segment: int | None = None) -> Iterator[tuple[Any, FrameOutcome]]:
    """Localize each frame against the survey and what ``learner`` has learned, and feed it: (frame, outcome).

    The loop of this tool, bench/learning.py and the tests; the node takes the same steps per message.
    ``frames``: objects with ``ids``, finite ``pixels`` and ``stamp_ns``; ``learner`` None localizes against
    the survey alone. The outcome's estimate carries the learned landmarks' common error
    (:func:`~ici_localizer.learning.learn_from_frame`); the map is rebuilt as the node has it
    (:meth:`~ici_localizer.learning.LandmarkLearner.landmark_map`) whenever the learner changed. ``tracker``: the running estimate of
    the camera (the node's ``intrinsics_mode``; None: per frame, as the node's ``per_frame``), whose segments
    the learner's keyframes share intrinsics by; ``segment``: without a tracker, one label for every frame
    (the windows test it).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    prior, landmark_map = None, survey
    given = tracker is not None
    tracker = tracker if given else IntrinsicsTracker(AdaptiveOptions(mode='per_frame'))
    for frame in frames:
        outcome = localize_adaptive(frame.ids, frame.pixels, landmark_map, settings, tracker, rng, prior, frame.stamp_ns)
        if given:
            segment = tracker.segment
        if learner is not None and outcome.estimate is None:
            learner.lost()
        elif learner is not None:
            estimate = learn_from_frame(learner, outcome.estimate, frame.ids, frame.pixels, landmark_map, survey, segment)
            outcome = replace(outcome, estimate=estimate)
            if learner.changed:
                landmark_map, learner.changed = learner.landmark_map(survey), False
        prior = outcome.estimate
        yield frame, outcome


def map_from_tracks(frames: list[Observations], *, views: int = 10, min_common: int = 20,
                    known_distance: tuple[int, int, float] | None = None, sigma_px: float = 1.0,
                    ransac_threshold_px: float = 3.0, max_relative_sigma: float = MAX_RELATIVE_SIGMA,
                    constant_intrinsics: bool = False, priors: IntrinsicsPriors | None = None,
                    progress=None) -> MapFromTracks:
    """Bootstrap by Sec. 6.2, grow over every keyframe, pose every frame; Degenerate if the bootstrap does not
    determine the scene, Refuted if the grown reconstruction does not fit the tracks.

    A reconstruction can fit the tracks to the pixel noise and still be far off when the motion is
    near-critical for unknown, varying intrinsics (a walk that only pans: measured on bags/walk, its
    fy/fx came out 1.9 against 1.02, with landmark sigmas of 26 % of their depth; on general views,
    2-4 %). Its covariance says so: a median largest sigma over ``max_relative_sigma`` of the depth
    is refused rather than written as a map (by :func:`~ici_localizer.pose_and_structure.pose_and_structure`).
    ``priors``: soft priors on every bootstrap frame's intrinsics (aspect, principal point, focal range).

    ``constant_intrinsics``: the lens holds still through the bag, so the final adjustment gives every
    keyframe one set of intrinsics where the data do not refute it; the bootstrap keeps one per view, as
    Sec. 6.2 has it. ``progress(stage, frame, frames, keyframes or posed, landmarks)``.
    """
    chosen = bootstrap_frames(frames, views, min_common)
    common = _common(frames, chosen)
    tracks = [{int(p): uv for p, uv in zip(frames[i].ids.tolist(), frames[i].pixels) if p in common} for i in chosen]
    try:
        reconstruction = pose_and_structure(tracks, known_distance=known_distance, sigma_px=sigma_px,
                                            max_relative_sigma=max_relative_sigma, priors=priors)
    except Degenerate as exc:
        raise Degenerate(f'the bootstrap on frames {chosen[0]}-{chosen[-1]}: {exc}') from None
    grown = grow_reconstruction(frames, reconstruction, chosen, priors=priors, sigma_px=sigma_px,
                                ransac_threshold_px=ransac_threshold_px, shared_intrinsics=constant_intrinsics,
                                known_distance=known_distance,
                                progress=None if progress is None else partial(progress, 'growing'))
    ids = np.array(sorted(grown.landmarks), dtype=np.int64)
    survey = LandmarkMap.create('map', ids, np.array([grown.landmarks[i].position for i in ids]),
                                np.array([grown.landmarks[i].covariance for i in ids]))
    settings = LocalizerSettings(ransac_threshold_px=ransac_threshold_px, pixel_noise_px=sigma_px)
    trajectory = []
    for index, (frame, outcome) in enumerate(localize_and_learn(frames, survey, None, settings)):
        if (estimate := outcome.estimate) is not None:
            trajectory.append((frame.stamp_ns, estimate.R, estimate.t, (estimate.fx, estimate.fy, estimate.u0, estimate.v0)))
        if progress is not None:
            progress('posing', index + 1, len(frames), len(trajectory), len(survey))
    return MapFromTracks(survey, trajectory, chosen, reconstruction, len(frames), len(survey) - len(reconstruction.landmarks),
                         grown)


def write_trajectory(result: MapFromTracks, path: Path) -> None:
    lines = ['stamp_ns,x,y,z,qx,qy,qz,qw,fx,fy,u0,v0']
    for stamp, R, t, k in result.trajectory:
        centre, q = -R.T @ t, quaternion_xyzw_from_rotation(R.T)
        lines.append(','.join([str(stamp), *(repr(float(c)) for c in (*centre, *q, *k))]))
    path.write_text('\n'.join(lines) + '\n')


def _progress(stage: str, done: int, total: int, posed: int, landmarks: int) -> None:
    """``stage`` 'growing' (posed: keyframes registered) or 'posing' (every frame against the map)."""
    if done == total or done % 10 == 0:
        width = 30
        bar = '#' * (width * done // total) + '-' * (width - width * done // total)
        end = '\n' if done == total else ''
        what = 'keyframes' if stage == 'growing' else 'posed'
        print(f'\r{stage:8s} [{bar}] {done}/{total} frames, {posed} {what}, {landmarks} landmarks', end=end,
              file=sys.stderr, flush=True)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='ici-map-from-bag', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', type=Path)
    parser.add_argument('output', type=Path, help='map YAML to write')
    parser.add_argument('--known-distance', nargs=3, metavar=('ID1', 'ID2', 'METRES'),
                        help='two landmarks of the bootstrap and their distance: a metric map')
    parser.add_argument('--trajectory', type=Path, help='CSV of the posed frames')
    parser.add_argument('--calibration', type=Path, metavar='CAMERA.yaml',
                        help="the lens's calibration (camera_info_manager YAML): its K and D undistort the tracks first")
    parser.add_argument('--views', type=int, default=10, help='bootstrap frames (Sec. 6.2 needs 10 to be unambiguous)')
    parser.add_argument('--min-common', type=int, default=20, help='landmarks the bootstrap frames must all see')
    parser.add_argument('--pixel-noise-px', type=float, default=1.0, help='the tracks\' noise (std per coordinate)')
    parser.add_argument('--ransac-threshold-px', type=float, default=3.0)
    parser.add_argument('--max-relative-sigma', type=float, default=MAX_RELATIVE_SIGMA,
                        help='refuse a bootstrap whose landmarks are more uncertain than this fraction of their depth')
    parser.add_argument('--constant-intrinsics', action='store_true',
                        help='the lens holds still: every keyframe shares one set of intrinsics (unless the data refute it)')
    parser.add_argument('--image-size', type=int, nargs=2, metavar=('WIDTH', 'HEIGHT'),
                        help='the images\' size, for the intrinsics priors (default: from the bag\'s CameraInfo)')
    parser.add_argument('--no-priors', action='store_true',
                        help='zero skew alone fixes the bootstrap\'s intrinsics, no priors on aspect, principal point '
                             'and focal length (near-critical motions, e.g. orbits, are then refused)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        known = None
        if args.known_distance is not None:
            first, second, metres = args.known_distance
            try:
                known = (int(first), int(second), float(metres))
            except ValueError:
                raise InvalidInput(f'--known-distance takes two landmark ids and metres, got {args.known_distance}') from None
        frames = read_tracks(args.bag)
        if args.calibration is not None:
            _, camera = read_camera(args.calibration)
            if not camera.distortion.is_identity:
                frames, dropped = undistorted(frames, camera)
                print(f'ici-map-from-bag: undistorted the tracks with {args.calibration} ({camera.distortion.model}); '
                      f'{dropped} pixels outside its valid radius dropped', file=sys.stderr)
        priors = None
        if not args.no_priors:
            size = tuple(args.image_size) if args.image_size is not None else image_size_from_bag(args.bag)
            if size is None:
                print('ici-map-from-bag: no image size (--image-size or a CameraInfo in the bag): the bootstrap runs '
                      'without intrinsics priors', file=sys.stderr)
            else:
                priors = IntrinsicsPriors(size)
        result = map_from_tracks(frames, views=args.views, priors=priors, min_common=args.min_common, known_distance=known,
                                 sigma_px=args.pixel_noise_px, ransac_threshold_px=args.ransac_threshold_px,
                                 max_relative_sigma=args.max_relative_sigma, constant_intrinsics=args.constant_intrinsics,
                                 progress=None if args.quiet else _progress)
        save_landmark_map(result.landmark_map, args.output)
        if args.trajectory is not None:
            write_trajectory(result, args.trajectory)
    except (IciError, BagError, OSError) as exc:
        print(f'ici-map-from-bag: error: {exc}', file=sys.stderr)
        return 2
    scale = 'metric' if known is not None else 'up to scale'
    print(f'wrote {args.output}: {len(result.landmark_map)} landmarks ({len(result.landmark_map) - result.learned} from the '
          f'bootstrap on frames {result.bootstrap_frames[0]}-{result.bootstrap_frames[-1]}, {result.learned} added as it '
          f'grew over {len(result.grown.keyframes)} keyframes), '
          f'{scale}; {len(result.trajectory)} of {result.frames} frames posed'
          + (f'; trajectory in {args.trajectory}' if args.trajectory is not None else ''))
    return 0


if __name__ == '__main__':
    sys.exit(main())
