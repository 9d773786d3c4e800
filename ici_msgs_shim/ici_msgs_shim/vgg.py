"""Oxford VGG multi-view sets (model_house, merton1, wadham) as ici bags: ``ici-convert-vgg``.

One frame per view: observations are the view's corners of the tracked 3D
points (id = row of the 3D point file), the ground-truth pose and K come from
decomposing the view's P = K [R | t], and the 3D points become the landmark
map. The units of these reconstructions are arbitrary, not metres.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ici_geometry import Intrinsics, decompose_projection, project
from ici_geometry.errors import IciError, InvalidInput
from ici_geometry.scene import SceneFrame
from ici_msgs_shim.landmark_map import LandmarkMap
from ici_msgs_shim.recording import invocation, prepare_output, write_ici_bag
from ici_msgs_shim.topics import MAP_FRAME

# (width, height) of each set, from the data's README
IMAGE_SIZES = {'model_house': (768, 576), 'merton1': (1024, 768), 'wadham': (1024, 768)}
START_NS = 1_700_000_000_000_000_000
VIEW_PERIOD_NS = 1_000_000_000


@dataclass(frozen=True)
class VggSet:
    name: str
    image_size: tuple[int, int]
    points: NDArray[np.float64]  # (n, 3)
    projections: tuple[NDArray[np.float64], ...]  # one 3x4 P per view
    corners: tuple[NDArray[np.float64], ...]  # (m_view, 2) per view
    tracks: NDArray[np.int64]  # (n, views): row into corners, -1 where unseen
    mirrored: bool  # the stored world was mirrored and has been flipped back


def _read_matrix(path: Path, columns: int) -> NDArray[np.float64]:
    try:
        values = np.loadtxt(path, ndmin=2)
    except ValueError as exc:  # numpy's parse error: not a matrix of numbers
        raise InvalidInput(f'{path}: {exc}') from None
    if values.shape[1] < columns:
        raise InvalidInput(f'{path}: expected {columns} columns, got {values.shape[1]}')
    return values[:, :columns]


def _one(directory: Path, *names: str) -> Path:
    for name in names:
        if (directory / name).exists():
            return directory / name
    raise InvalidInput(f'{directory}: none of {", ".join(names)} found')


def load_vgg_set(directory: str | Path, image_size: tuple[int, int] | None = None) -> VggSet:
    """Read a VGG set; flip a mirrored world (det(R) = +1 would put points behind cameras)."""
    directory = Path(directory)
    name = directory.name
    p_files = sorted(directory.glob('*.P'))
    if not p_files:
        raise InvalidInput(f'{directory}: no *.P files; not a VGG multi-view set')
    prefix = 'house.' if p_files[0].name.startswith('house.') else ''
    projections = [_read_matrix(p, 4)[:3] for p in p_files]
    corners = [_read_matrix(p.with_suffix('.corners'), 2) for p in p_files]
    points = _read_matrix(_one(directory, f'{prefix}p3d', 'p3d'), 3)
    rows = _one(directory, f'{prefix}nview-corners', 'nview-corners').read_text().split('\n')
    try:
        tracks = np.array(
            [[-1 if token == '*' else int(token) for token in row.split()] for row in rows if row.strip()],
            dtype=np.int64,
        )
    except ValueError as exc:  # a token that is no integer, or rows of different lengths
        raise InvalidInput(f'{directory}: malformed nview-corners: {exc}') from None
    if tracks.shape != (len(points), len(p_files)):
        raise InvalidInput(f'{directory}: tracks are {tracks.shape}, expected ({len(points)}, {len(p_files)})')

    mirrored = _median_depth_sign(points, projections, tracks) < 0
    if mirrored:  # negate the points, P <- P diag(-1, -1, -1, 1): projections unchanged
        points = -points
        projections = [P @ np.diag([-1.0, -1.0, -1.0, 1.0]) for P in projections]
        if _median_depth_sign(points, projections, tracks) < 0:
            raise InvalidInput(f'{directory}: points lie behind the cameras either way')
    size = image_size or IMAGE_SIZES.get(name)
    if size is None:
        raise InvalidInput(f'{directory}: unknown image size; pass it explicitly')
    return VggSet(name, size, points, tuple(projections), tuple(corners), tracks, mirrored)


def _median_depth_sign(points: NDArray[np.float64], projections: list, tracks: NDArray[np.int64]) -> float:
    signs = []
    for view, P in enumerate(projections):
        K, R, t = decompose_projection(P)
        _, depth = project(K, R, t, points[tracks[:, view] >= 0])
        signs.append(np.sign(np.median(depth)))
    return float(np.sign(np.sum(signs)))


def vgg_frames(data: VggSet) -> list[SceneFrame]:
    frames = []
    for view, P in enumerate(data.projections):
        K, R, t = decompose_projection(P)
        seen = np.flatnonzero(data.tracks[:, view] >= 0)
        true_pixels, _ = project(K, R, t, data.points[seen])
        frames.append(
            SceneFrame(
                stamp_ns=START_NS + view * VIEW_PERIOD_NS,
                R=R,
                t=t,
                intrinsics=Intrinsics.from_matrix(K),
                ids=seen.astype(np.uint32),
                pixels=data.corners[view][data.tracks[seen, view]],
                true_pixels=true_pixels,
            ),
        )
    return frames


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='ici-convert-vgg',
        description='Convert a VGG multi-view set (P per view, corners, tracks, 3D points) '
        'into an ici bag plus a landmark-map YAML.',
    )
    parser.add_argument('data_dir', type=Path, help='e.g. ../shared/data/wadham')
    parser.add_argument('output', type=Path, help='bag directory to create')
    parser.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    parser.add_argument('--force', action='store_true', help='replace an existing bag')
    args = parser.parse_args(argv)
    try:
        data = load_vgg_set(args.data_dir)
        prepare_output(args.output, args.force)
        map_path = write_ici_bag(
            args.output,
            frames=vgg_frames(data),
            landmark_map=LandmarkMap.create(MAP_FRAME, np.arange(len(data.points)), data.points),
            image_size=data.image_size,
            storage=args.storage,
            custom_data={
                'ici.source': f'VGG multi-view data: {data.name}',
                'ici.command': invocation('ici-convert-vgg', argv),
                'ici.image_size': f'{data.image_size[0]}x{data.image_size[1]}',
                'ici.mirrored_world_flipped': str(data.mirrored).lower(),
                'ici.units': 'arbitrary (reconstruction scale), not metres',
            },
        )
    except (IciError, OSError) as exc:
        print(f'ici-convert-vgg: error: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {args.output} ({len(data.projections)} views, {len(data.points)} points) and {map_path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
