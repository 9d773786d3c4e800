"""Landmark observations of one image: ids and pixels, as a tracker publishes them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry.errors import InvalidInput
from ici_msgs_shim.backends import MessageBackend
from ici_msgs_shim.clouds import cloud_message, read_cloud
from ici_msgs_shim.layout import OBSERVATION_LAYOUT


@dataclass(frozen=True, eq=False)
class Observations:
    """Pixels (n, 2) of landmarks ``ids`` (n,) seen in the image taken at ``stamp_ns``.

    Pixel origin at the centre of the top-left pixel, u right, v down;
    ``frame_id`` is the camera optical frame. On the wire u, v are FLOAT32, so
    pixels are quantised to float32 (under 5e-4 px anywhere in a 4k image).
    """

    stamp_ns: int
    frame_id: str
    ids: NDArray[np.uint32]
    pixels: NDArray[np.float64]

    @classmethod
    def create(cls, stamp_ns: int, frame_id: str, ids: ArrayLike, pixels: ArrayLike) -> Observations:
        ids_array = np.asarray(ids)
        if ids_array.size and (
            not np.issubdtype(ids_array.dtype, np.integer)
            or ids_array.min() < 0
            or ids_array.max() >= 2**32
        ):
            raise InvalidInput('landmark ids must be integers in [0, 2^32)')
        pixel_array = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        if len(pixel_array) != len(ids_array):
            raise InvalidInput(f'{len(ids_array)} ids but {len(pixel_array)} pixels')
        return cls(int(stamp_ns), str(frame_id), ids_array.astype(np.uint32), pixel_array)

    def __len__(self) -> int:
        return len(self.ids)


def observations_to_cloud(backend: MessageBackend, obs: Observations) -> Any:
    columns = {'id': obs.ids, 'u': obs.pixels[:, 0], 'v': obs.pixels[:, 1]}
    return cloud_message(backend, OBSERVATION_LAYOUT, columns, obs.stamp_ns, obs.frame_id)


def observations_from_cloud(msg: Any) -> Observations:
    """Decode a PointCloud2 (rclpy or rosbags); :class:`LayoutError` if it breaks the contract."""
    stamp_ns, frame_id, columns = read_cloud(OBSERVATION_LAYOUT, msg)
    pixels = np.column_stack([columns['u'], columns['v']]) if len(columns['id']) else np.zeros((0, 2))
    return Observations(stamp_ns, frame_id, columns['id'], pixels)
