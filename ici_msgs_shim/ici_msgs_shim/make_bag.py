"""``ici-make-bag``: seeded synthetic bags.

``--scene zoom`` (default): a camera moving through a landmark field while it
zooms (for the localizer). ``--scene kruppa``: the self-calibration scenario
of Lourakis & Deriche Sec. 7.1 - four views of 300 points by a camera with
constant intrinsics (640x480, alpha_u 840, alpha_v 770, principal point
(310, 270)) displaced by the three motions of their Table 1. ``--scene walk``: a
camera carried down a street looking at a facade while it zooms, with a map of the
street's first 10 m only (for learning landmarks, Werman et al. Sec. 5).
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

from ici_geometry.distortion import Distortion
from ici_geometry.errors import IciError
from ici_geometry.scene import hold_zoom_hold, kruppa_sequence, walk_sequence, zoom_lens, zoom_sequence
from ici_msgs_shim.landmark_map import LandmarkMap
from ici_msgs_shim.recording import invocation, prepare_output, write_ici_bag
from ici_msgs_shim.topics import MAP_FRAME


WIDE_LENS = Distortion('plumb_bob', (-0.28, 0.10))  # chessboard_right's lens, radial part (its calibration)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='ici-make-bag',
        description='Write a rosbag2 bag of a camera moving through a landmark field while its '
        'intrinsics change every frame (zoom ramp plus focus jitter, zero skew), with '
        'landmark observations, ground-truth poses and ground-truth CameraInfo.',
    )
    parser.add_argument('output', type=Path, help='bag directory to create')
    parser.add_argument('--scene', choices=['zoom', 'kruppa', 'walk'], default='zoom')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--frames', type=int, default=None, help='default 60 (walk: 300)')
    parser.add_argument('--landmarks', type=int, default=None, help='default 300 (walk: 900)')
    parser.add_argument('--noise-px', type=float, default=0.5, help='pixel noise sigma on u and v')
    parser.add_argument('--rate-hz', type=float, default=10.0)
    parser.add_argument('--focal-min', type=float, default=None, help='default 600 (walk: 450)')
    parser.add_argument('--focal-max', type=float, default=None, help='default 1100 (walk: 700)')
    parser.add_argument('--lens', choices=['pinhole', 'wide', 'zoom'], default='pinhole',
                        help="zoom scene: an ideal pinhole; a fixed wide lens (plumb_bob k1 -0.28, k2 +0.10, the "
                        "chessboard_right webcam's radial part); or a zoom lens whose distortion follows the focal "
                        "length (ici_geometry.scene.zoom_lens). The ground-truth camera_info carries each frame's D")
    parser.add_argument('--constant-intrinsics', action='store_true',
                        help='zoom scene: one camera throughout (fx = --focal-min, no focus breathing, no principal '
                        'point drift or jitter), as self-calibration assumes')
    parser.add_argument('--zoom-profile', choices=['ramp', 'hold-zoom-hold'], default='ramp',
                        help='zoom scene: a geometric zoom from --focal-min to --focal-max over the whole sequence, '
                        'with focus breathing and a drifting principal point (ramp); or a still lens at --focal-min '
                        'for the first third, a zoom to --focal-max over the middle third, a still lens after it '
                        '(hold-zoom-hold: no breathing, the principal point fixed; the adaptive intrinsics\' test)')
    parser.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    parser.add_argument('--force', action='store_true', help='replace an existing bag')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    walk = args.scene == 'walk'
    frames = args.frames if args.frames is not None else (300 if walk else 60)
    landmarks = args.landmarks if args.landmarks is not None else (900 if walk else 300)
    focal_range = (args.focal_min if args.focal_min is not None else (450.0 if walk else 600.0),
                   args.focal_max if args.focal_max is not None else (700.0 if walk else 1100.0))
    try:
        surveyed = None
        if args.scene == 'kruppa':
            sequence = kruppa_sequence(seed=args.seed, noise_px=args.noise_px, n_points=landmarks, rate_hz=args.rate_hz)
        elif walk:
            sequence = walk_sequence(seed=args.seed, n_frames=frames, n_landmarks=landmarks, noise_px=args.noise_px,
                                     rate_hz=args.rate_hz, focal_range=focal_range)
            surveyed = sequence.mapped  # the map covers the walk's start only
        else:
            lens = {'pinhole': None, 'wide': WIDE_LENS, 'zoom': partial(zoom_lens, focal_range=focal_range)}[args.lens]
            still = {'focus_jitter': 0.0, 'principal_drift_px': 0.0, 'principal_jitter_px': 0.0}
            if args.constant_intrinsics:
                constant = {'focal_range': (focal_range[0], focal_range[0]), **still}
            elif args.zoom_profile == 'hold-zoom-hold':
                constant = {'focal_profile': hold_zoom_hold(focal_range), **still}
            else:
                constant = {'focal_range': focal_range}
            sequence = zoom_sequence(seed=args.seed, n_frames=frames, n_landmarks=landmarks, noise_px=args.noise_px,
                                     rate_hz=args.rate_hz, lens=lens, **constant)
        ids, points = sequence.landmark_ids, sequence.landmarks
        if surveyed is not None:
            ids, points = ids[surveyed], points[surveyed]
        prepare_output(args.output, args.force)
        map_path = write_ici_bag(
            args.output,
            frames=sequence.frames,
            landmark_map=LandmarkMap.create(MAP_FRAME, ids, points),
            image_size=sequence.image_size,
            storage=args.storage,
            custom_data={
                'ici.source': f'ici_geometry.scene.{args.scene}_sequence',
                'ici.command': invocation('ici-make-bag', argv),
                'ici.image_size': f'{sequence.image_size[0]}x{sequence.image_size[1]}',
                'ici.noise_px': repr(args.noise_px),
                'ici.seed': str(args.seed),
                **({'ici.lens': args.lens} if args.lens != 'pinhole' else {}),
                **({'ici.zoom_profile': args.zoom_profile} if args.scene == 'zoom' and args.zoom_profile != 'ramp' else {}),
            },
        )
    except (IciError, OSError) as exc:
        print(f'ici-make-bag: error: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {args.output} ({len(sequence.frames)} frames, {len(sequence.landmarks)} landmarks, {len(ids)} in the map) '
          f'and {map_path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
