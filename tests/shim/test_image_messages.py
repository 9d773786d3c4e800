"""sensor_msgs/Image <-> numpy for mono8, rgb8 and bgr8, through both backends, and bad layouts."""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from ici_msgs_shim import RclpyBackend, RosbagsBackend
from ici_msgs_shim.backends import rclpy_message_class
from ici_msgs_shim.images import ImageLayoutError, image_from_msg, image_to_msg

STAMP = 1_700_000_123_456_789_012
RNG = np.random.default_rng(4)
GREY = RNG.integers(0, 256, (5, 7), dtype=np.uint8)
BGR = RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8)


@pytest.mark.parametrize('backend', [RclpyBackend(), RosbagsBackend()], ids=['rclpy', 'rosbags'])
@pytest.mark.parametrize(('encoding', 'pixels'), [('mono8', GREY), ('rgb8', BGR), ('bgr8', BGR)])
def test_images_round_trip_in_every_encoding(backend, encoding, pixels) -> None:
    msg = image_to_msg(backend, STAMP, 'camera_optical_frame', pixels, encoding)
    if isinstance(backend, RclpyBackend):  # and over the wire
        msg = deserialize_message(serialize_message(msg), rclpy_message_class('sensor_msgs/msg/Image'))
    image = image_from_msg(msg)
    assert image.stamp_ns == STAMP and image.frame_id == 'camera_optical_frame' and image.size == (7, 5)
    assert np.array_equal(image.pixels, pixels)


def test_rgb8_is_stored_red_first() -> None:
    msg = image_to_msg(RosbagsBackend(), STAMP, 'c', BGR, 'rgb8')
    assert list(msg.data[:3]) == list(BGR[0, 0, ::-1])


def test_padded_rows_are_read_and_bad_layouts_rejected() -> None:
    backend = RosbagsBackend()
    msg = image_to_msg(backend, STAMP, 'c', GREY, 'mono8')
    padded = np.zeros((5, 8), np.uint8)
    padded[:, :7] = GREY
    msg.step, msg.data = 8, padded.ravel()
    assert np.array_equal(image_from_msg(msg).pixels, GREY)
    msg.data = padded.ravel()[:-1]
    with pytest.raises(ImageLayoutError, match='data bytes'):
        image_from_msg(msg)
    msg.step = 6
    with pytest.raises(ImageLayoutError, match='shorter than a row'):
        image_from_msg(msg)
    msg.encoding = '16UC1'
    with pytest.raises(ImageLayoutError, match='encoding'):
        image_from_msg(msg)
    with pytest.raises(ValueError, match=r'\(H, W, 3\)'):
        image_to_msg(backend, STAMP, 'c', GREY, 'bgr8')
