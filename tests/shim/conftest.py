from __future__ import annotations

import numpy as np
import pytest

from ici_msgs_shim import RosbagsBackend
from ici_msgs_shim.stamps import header


@pytest.fixture(scope='session')
def bags_backend() -> RosbagsBackend:
    return RosbagsBackend()


@pytest.fixture(scope='session')
def raw_cloud(bags_backend: RosbagsBackend):
    """Build a PointCloud2 from raw parts, to hand-craft layouts a writer of ours never makes."""

    def build(fields, point_step, data: bytes, *, width=None, height=1, row_step=None, is_bigendian=False):
        width = len(data) // point_step if width is None else width
        return bags_backend.new(
            'sensor_msgs/msg/PointCloud2',
            header=header(bags_backend, 5, 'camera'),
            height=height,
            width=width,
            fields=[
                bags_backend.new('sensor_msgs/msg/PointField', name=n, offset=o, datatype=d, count=c)
                for n, o, d, c in fields
            ],
            is_bigendian=is_bigendian,
            point_step=point_step,
            row_step=point_step * width if row_step is None else row_step,
            data=np.frombuffer(data, np.uint8).copy(),
            is_dense=True,
        )

    return build
