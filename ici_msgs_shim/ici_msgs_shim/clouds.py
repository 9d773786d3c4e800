"""sensor_msgs/PointCloud2 <-> the layout-level :class:`~ici_msgs_shim.layout.PackedCloud`."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ici_msgs_shim.backends import MessageBackend
from ici_msgs_shim.layout import CloudLayout, LayoutError, PackedCloud, pack, unpack
from ici_msgs_shim.stamps import header, stamp_ns_of


def cloud_message(
    backend: MessageBackend,
    layout: CloudLayout,
    columns: dict[str, NDArray[Any]],
    stamp_ns: int,
    frame_id: str,
) -> Any:
    packed: PackedCloud = pack(layout, columns)
    return backend.new(
        'sensor_msgs/msg/PointCloud2',
        header=header(backend, stamp_ns, frame_id),
        height=packed.height,
        width=packed.width,
        fields=[
            backend.new('sensor_msgs/msg/PointField', name=n, offset=o, datatype=d, count=c)
            for n, o, d, c in packed.fields
        ],
        is_bigendian=packed.is_bigendian,
        point_step=packed.point_step,
        row_step=packed.row_step,
        data=backend.uint8_array(packed.data),
        is_dense=packed.is_dense,
    )


def read_cloud(layout: CloudLayout, msg: Any) -> tuple[int, str, dict[str, NDArray[Any]]]:
    """(stamp_ns, frame_id, columns) of a PointCloud2 from either backend."""
    try:
        parts = {
            'height': int(msg.height),
            'width': int(msg.width),
            'fields': [(f.name, int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields],
            'is_bigendian': bool(msg.is_bigendian),
            'point_step': int(msg.point_step),
            'row_step': int(msg.row_step),
            'data': np.frombuffer(msg.data, dtype=np.uint8),
        }
        stamp_ns, frame_id = stamp_ns_of(msg.header), str(msg.header.frame_id)
    except (AttributeError, TypeError) as exc:
        raise LayoutError(f'{layout.name}: not a sensor_msgs/PointCloud2: {exc}') from None
    return stamp_ns, frame_id, unpack(layout, **parts)
