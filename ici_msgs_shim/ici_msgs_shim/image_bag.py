"""``ici-convert-images``: a folder of images of one camera -> an image bag for the self-calibration node.

Writes ``/image`` (sensor_msgs/Image, one per file in name order, resized by
``--scale`` with area averaging) and, when the folder has a ``K.txt`` (the
3x3 intrinsic matrix of the full-size images, as in the Strecha et al.
multi-view sets), ``/ground_truth/camera_info`` with K scaled to match the
resized images (pixel centres at integer coordinates).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ici_geometry import Intrinsics
from ici_geometry.errors import IciError, InvalidInput
from ici_msgs_shim.backends import RosbagsBackend
from ici_msgs_shim.bagio import BagWriter
from ici_msgs_shim.images import CHANNELS, image_to_msg
from ici_msgs_shim.poses import camera_info
from ici_msgs_shim.qos import RELIABLE
from ici_msgs_shim.recording import invocation, prepare_output
from ici_msgs_shim.topics import CAMERA_FRAME, CAMERA_INFO, GROUND_TRUTH_CAMERA_INFO, IMAGE, IMAGE_MSG

START_NS = 1_700_000_000_000_000_000
IMAGE_SUFFIXES = ('.jpg', '.jpeg', '.png', '.pgm', '.ppm', '.bmp', '.tif', '.tiff')


def load_images(folder: Path, scale: float):
    """(BGR images resized by ``scale``, ground-truth intrinsics of the resized images or None)."""
    import cv2

    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise InvalidInput(f'no images in {folder}')
    images = []
    for path in paths:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise InvalidInput(f'{path} is not a readable image')
        if scale != 1.0:
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        images.append(image)
    if len({image.shape for image in images}) != 1:
        raise InvalidInput('the images differ in size: one camera at one resolution is expected')
    k_path = folder / 'K.txt'
    intrinsics = Intrinsics.from_matrix(np.loadtxt(k_path)[:3]).scaled(scale) if k_path.exists() else None
    return images, intrinsics


def dataset_name(folder: Path) -> str:
    """fountain_p11 for .../fountain_p11/images: the set, not its images folder."""
    folder = folder.resolve()
    return folder.parent.name if folder.name.lower() == 'images' else folder.name


def write_image_bag(path: Path, images, intrinsics: Intrinsics | None, *, encoding: str, rate_hz: float,
                    storage: str, custom_data: dict[str, str]) -> None:
    import cv2

    backend = RosbagsBackend()
    height, width = images[0].shape[:2]
    with BagWriter(path, storage=storage) as writer:
        for key, value in custom_data.items():
            writer.set_custom_data(key, value)
        writer.add_topic(IMAGE, IMAGE_MSG, RELIABLE)
        if intrinsics is not None:
            writer.add_topic(GROUND_TRUTH_CAMERA_INFO, CAMERA_INFO, RELIABLE)
        for k, image in enumerate(images):
            stamp = START_NS + round(k * 1e9 / rate_hz)
            pixels = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if encoding == 'mono8' else image
            writer.write(IMAGE, stamp, image_to_msg(backend, stamp, CAMERA_FRAME, pixels, encoding))
            if intrinsics is not None:
                writer.write(GROUND_TRUTH_CAMERA_INFO, stamp,
                             camera_info(backend, stamp, CAMERA_FRAME, intrinsics, (width, height)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='ici-convert-images', description=__doc__.splitlines()[0])
    parser.add_argument('folder', type=Path, help='e.g. ../shared/data/fountain_p11/images')
    parser.add_argument('output', type=Path, help='bag directory to create')
    parser.add_argument('--scale', type=float, default=1.0, help='resize factor, e.g. 0.25')
    parser.add_argument('--encoding', choices=sorted(CHANNELS), default='mono8')
    parser.add_argument('--rate-hz', type=float, default=1.0)
    parser.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    parser.add_argument('--force', action='store_true', help='replace an existing bag')
    args = parser.parse_args(argv)
    try:
        if not 0 < args.scale <= 1 or not args.rate_hz > 0:
            raise InvalidInput('--scale must be in (0, 1] and --rate-hz positive')
        images, intrinsics = load_images(args.folder, args.scale)
        prepare_output(args.output, args.force)
        height, width = images[0].shape[:2]
        write_image_bag(args.output, images, intrinsics, encoding=args.encoding, rate_hz=args.rate_hz,
                        storage=args.storage, custom_data={
                            'ici.source': f'images of {dataset_name(args.folder)}, scaled by {args.scale:g}',
                            'ici.command': invocation('ici-convert-images', argv),
                            'ici.image_size': f'{width}x{height}',
                        })
    except (IciError, OSError) as exc:
        print(f'ici-convert-images: error: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {args.output} ({len(images)} images, {width}x{height}, {args.encoding})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
