"""The observation layout: what readers accept and what they reject, with reasons."""

import numpy as np
import pytest

from ici_msgs_shim import LayoutError, Observations, observations_from_cloud, observations_to_cloud
from ici_msgs_shim.layout import FLOAT32, FLOAT64, INT32, UINT32

CANONICAL = [('id', 0, UINT32, 1), ('u', 4, FLOAT32, 1), ('v', 8, FLOAT32, 1)]


def canonical_bytes(ids, us, vs) -> bytes:
    points = np.zeros(len(ids), dtype=[('id', '<u4'), ('u', '<f4'), ('v', '<f4')])
    points['id'], points['u'], points['v'] = ids, us, vs
    return points.tobytes()


def test_writer_emits_exactly_the_canonical_layout(bags_backend) -> None:
    obs = Observations.create(7, 'camera', [3, 1], [[10.5, 20.25], [0.0, 479.0]])
    msg = observations_to_cloud(bags_backend, obs)
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == CANONICAL
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 2, 12, 24)
    assert msg.is_bigendian is False and msg.is_dense is True
    assert msg.data.tobytes() == canonical_bytes([3, 1], [10.5, 0.0], [20.25, 479.0])


def test_float64_pixels_in_any_field_order_with_padding_are_accepted(raw_cloud) -> None:
    # v first, then 4 bytes of padding, then id, then u, in a 32-byte point
    dtype = np.dtype({'names': ['v', 'id', 'u'], 'formats': ['<f8', '<u4', '<f8'], 'offsets': [0, 12, 20], 'itemsize': 32})
    points = np.zeros(2, dtype)
    points['id'], points['u'], points['v'] = [2**32 - 1, 9], [1.0 / 3.0, 2.5], [100.125, -0.5]
    msg = raw_cloud([('v', 0, FLOAT64, 1), ('id', 12, UINT32, 1), ('u', 20, FLOAT64, 1)], 32, points.tobytes())
    obs = observations_from_cloud(msg)
    np.testing.assert_array_equal(obs.ids, [2**32 - 1, 9])
    np.testing.assert_array_equal(obs.pixels, [[1.0 / 3.0, 100.125], [2.5, -0.5]])  # FLOAT64 kept exactly


def test_extra_fields_are_ignored(raw_cloud) -> None:
    dtype = np.dtype({'names': ['id', 'u', 'v', 'score'], 'formats': ['<u4', '<f4', '<f4', '<f4'], 'offsets': [0, 4, 8, 12], 'itemsize': 16})
    points = np.zeros(1, dtype)
    points['id'], points['u'], points['v'], points['score'] = 4, 1.5, 2.5, 0.9
    fields = [*CANONICAL, ('score', 12, FLOAT32, 1)]
    assert observations_from_cloud(raw_cloud(fields, 16, points.tobytes())).pixels.tolist() == [[1.5, 2.5]]


def test_row_padding_beyond_the_points_is_tolerated(raw_cloud) -> None:
    data = canonical_bytes([1, 2], [1, 2], [3, 4]) + b'\0' * 8
    obs = observations_from_cloud(raw_cloud(CANONICAL, 12, data, width=2, row_step=32))
    np.testing.assert_array_equal(obs.ids, [1, 2])


@pytest.mark.parametrize(
    ('fields', 'point_step', 'kwargs', 'reason'),
    [
        ([('id', 0, UINT32, 1), ('u', 4, FLOAT32, 1)], 12, {}, "missing field 'v'"),
        ([('id', 0, UINT32, 1), ('u', 4, INT32, 1), ('v', 8, FLOAT32, 1)], 12, {}, "'u' is INT32; expected FLOAT32 or FLOAT64"),
        ([('id', 0, FLOAT32, 1), ('u', 4, FLOAT32, 1), ('v', 8, FLOAT32, 1)], 12, {}, "'id' is FLOAT32; expected UINT32"),
        ([('id', 0, UINT32, 1), ('u', 4, FLOAT32, 2), ('v', 8, FLOAT32, 1)], 12, {}, "'u' has count 2"),
        ([('id', 0, UINT32, 1), ('u', 4, FLOAT32, 1), ('v', 10, FLOAT32, 1)], 12, {}, "'v' at offset 10 .* does not fit"),
        ([('id', 0, UINT32, 1), ('u', 2, FLOAT32, 1), ('v', 8, FLOAT32, 1)], 12, {}, "'id' and 'u' overlap"),
        ([*CANONICAL, ('u', 8, FLOAT32, 1)], 12, {}, "'u' appears twice"),
        ([('id', 0, UINT32, 1), ('u', 4, FLOAT32, 1), ('v', 8, 99, 1)], 12, {}, 'unknown datatype 99'),
        (CANONICAL, 12, {'is_bigendian': True}, 'big-endian'),
        (CANONICAL, 12, {'width': 1, 'height': 2}, 'height is 2'),
        (CANONICAL, 12, {'width': 3}, 'data has 24 bytes; row_step 36'),
        (CANONICAL, 12, {'width': 2, 'row_step': 12}, 'row_step 12 < point_step 12 x width 2'),
    ],
)
def test_malformed_layouts_are_rejected_with_the_reason(raw_cloud, fields, point_step, kwargs, reason) -> None:
    msg = raw_cloud(fields, point_step, canonical_bytes([1, 2], [1, 2], [3, 4]), **kwargs)
    with pytest.raises(LayoutError, match=reason):
        observations_from_cloud(msg)


def test_a_message_that_is_not_a_cloud_is_rejected(bags_backend) -> None:
    from ici_msgs_shim.stamps import header

    with pytest.raises(LayoutError, match='not a sensor_msgs/PointCloud2'):
        observations_from_cloud(header(bags_backend, 0, 'x'))


def test_observation_construction_validates_ids_and_shapes() -> None:
    with pytest.raises(ValueError, match='ids must be integers'):
        Observations.create(0, 'c', [-1], [[0, 0]])
    with pytest.raises(ValueError, match='ids must be integers'):
        Observations.create(0, 'c', [1.5], [[0, 0]])
    with pytest.raises(ValueError, match='2 ids but 1 pixels'):
        Observations.create(0, 'c', [1, 2], [[0, 0]])
