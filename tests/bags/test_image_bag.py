"""``ici-convert-images``: the fountain_p11 image bag, regenerated and checked against the data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from bag_helpers import run_tool
from bag_meaning import bag_differences

from ici_geometry import Intrinsics
from ici_msgs_shim import intrinsics_from_camera_info
from ici_msgs_shim.bagio import read_messages
from ici_msgs_shim.images import image_from_msg

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / 'bags' / 'fountain_p11_images'


def test_committed_image_bag_regenerates_with_the_same_meaning(shared_data: Path, tmp_path: Path) -> None:
    # pixels are compared exactly: JPEG decoding, the integer-factor INTER_AREA resize and the
    # fixed-point grey conversion are integer arithmetic, the same on every CPU
    run_tool('ici-convert-images', str(shared_data / 'fountain_p11' / 'images'), str(tmp_path / 'bag'),
             '--scale', '0.25', '--rate-hz', '1.0')
    assert bag_differences(tmp_path / 'bag', BAG) == []


def test_image_bag_holds_the_downscaled_images_and_the_scaled_k(shared_data: Path) -> None:
    import cv2

    folder = shared_data / 'fountain_p11' / 'images'
    messages = list(read_messages(BAG))
    images = [image_from_msg(m) for topic, _, m in messages if topic == '/image']
    infos = [intrinsics_from_camera_info(m) for topic, _, m in messages if topic == '/ground_truth/camera_info']
    assert len(images) == len(infos) == 11
    assert all(i.size == (768, 512) and i.pixels.ndim == 2 for i in images)
    first = cv2.resize(cv2.imread(str(folder / '0000.jpg')), None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
    assert np.array_equal(images[0].pixels, cv2.cvtColor(first, cv2.COLOR_BGR2GRAY))
    truth = Intrinsics.from_matrix(np.loadtxt(folder / 'K.txt')[:3]).scaled(0.25)
    _, frame, intrinsics, size = infos[0]
    assert frame == 'camera_optical_frame' and size == (768, 512)
    assert np.allclose(intrinsics.K, truth.K)


def test_a_folder_without_images_is_a_clear_error(tmp_path: Path) -> None:
    result = run_tool('ici-convert-images', str(tmp_path), str(tmp_path / 'out'), check=False)
    assert result.returncode == 2
    assert 'no images' in result.stderr and 'Traceback' not in result.stderr
