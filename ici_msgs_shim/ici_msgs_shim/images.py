"""sensor_msgs/Image <-> numpy: the 8-bit encodings self-calibration reads (mono8, rgb8, bgr8).

``image_from_msg`` returns the pixels as OpenCV expects them: (H, W) for
mono8 and (H, W, 3) in BGR order for rgb8 and bgr8. Rows may be padded
(``step`` > width x channels), as some drivers do; the padding is dropped.
Anything else - another encoding, a step or data length that does not add
up - raises :class:`ImageLayoutError` with the reason, so a node can count and
log the message instead of crashing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import InvalidInput
from ici_msgs_shim.backends import MessageBackend
from ici_msgs_shim.layout import LayoutError
from ici_msgs_shim.stamps import header, stamp_ns_of

CHANNELS = {'mono8': 1, 'rgb8': 3, 'bgr8': 3}


class ImageLayoutError(LayoutError):
    """A sensor_msgs/Image that cannot be read as an 8-bit mono or colour image."""


@dataclass(frozen=True)
class Image:
    stamp_ns: int
    frame_id: str
    pixels: NDArray[np.uint8]  # (H, W) grey or (H, W, 3) BGR

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), the order of CameraInfo and of every ici image size."""
        return int(self.pixels.shape[1]), int(self.pixels.shape[0])


def image_from_msg(msg: Any) -> Image:
    encoding = str(msg.encoding).lower()
    if encoding not in CHANNELS:
        raise ImageLayoutError(f'encoding {msg.encoding!r} is not one of {", ".join(CHANNELS)}')
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    channels = CHANNELS[encoding]
    if height <= 0 or width <= 0:
        raise ImageLayoutError(f'empty image ({width}x{height})')
    if step < width * channels:
        raise ImageLayoutError(f'step {step} is shorter than a row of {width} x {channels} bytes')
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if data.size != step * height:
        raise ImageLayoutError(f'{data.size} data bytes for {height} rows of step {step} (expected {step * height})')
    rows = data.reshape(height, step)[:, : width * channels]
    pixels = rows.reshape(height, width) if channels == 1 else rows.reshape(height, width, 3)
    if encoding == 'rgb8':
        pixels = pixels[:, :, ::-1]
    return Image(stamp_ns_of(msg.header), str(msg.header.frame_id), np.ascontiguousarray(pixels))


def image_to_msg(backend: MessageBackend, stamp_ns: int, frame_id: str, pixels: NDArray[np.uint8],
                 encoding: str = 'mono8') -> Any:
    """A sensor_msgs/Image from (H, W) grey or (H, W, 3) BGR pixels, written as ``encoding``."""
    pixels = np.asarray(pixels)
    if pixels.dtype != np.uint8:
        raise InvalidInput(f'pixels must be uint8, got {pixels.dtype}')
    channels = CHANNELS.get(encoding)
    if channels is None:
        raise InvalidInput(f'encoding {encoding!r} is not one of {", ".join(CHANNELS)}')
    if channels == 1 and pixels.ndim != 2 or channels == 3 and (pixels.ndim != 3 or pixels.shape[2] != 3):
        raise InvalidInput(f'{encoding} needs {"(H, W)" if channels == 1 else "(H, W, 3)"} pixels, got {pixels.shape}')
    if encoding == 'rgb8':
        pixels = pixels[:, :, ::-1]
    height, width = pixels.shape[:2]
    return backend.new(
        'sensor_msgs/msg/Image', header=header(backend, stamp_ns, frame_id), height=height, width=width,
        encoding=encoding, is_bigendian=0, step=width * channels,
        data=backend.uint8_array(np.ascontiguousarray(pixels).tobytes()),
    )
