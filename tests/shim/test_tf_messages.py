"""TFMessage conversions, through rosbags' Jazzy typestore (the same field names as rclpy's)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ici_geometry import rotation_from_rotvec
from ici_geometry.transforms import Rigid
from ici_msgs_shim.stamps import header
from ici_msgs_shim.tf import TF_MESSAGE, tf_message, transform_stamped, transforms_from_tf_message


def test_transforms_round_trip_through_a_serialized_tf_message(bags_backend):
    rng = np.random.default_rng(0)
    sent = [Rigid(rotation_from_rotvec(rng.normal(size=3)), rng.normal(size=3)) for _ in range(3)]
    msg = tf_message(bags_backend, [transform_stamped(bags_backend, 1_500_000_000 + k, 'map', f'camera{k}', T)
                                    for k, T in enumerate(sent)])
    typestore = bags_backend.typestore
    received = typestore.deserialize_cdr(typestore.serialize_cdr(msg, TF_MESSAGE), TF_MESSAGE)
    usable, refused = transforms_from_tf_message(received)
    assert refused == []
    assert [(u.parent, u.child, u.stamp_ns) for u in usable] == [('map', f'camera{k}', 1_500_000_000 + k) for k in range(3)]
    for u, T in zip(usable, sent, strict=True):
        # float64 on the wire; the quaternion is renormalised: 1e-12 is far above rounding
        np.testing.assert_allclose(u.transform.R, T.R, atol=1e-12)
        np.testing.assert_allclose(u.transform.t, T.t, atol=1e-12)


def test_unusable_transforms_are_refused_with_a_reason_and_the_rest_kept(bags_backend):
    good = transform_stamped(bags_backend, 7, '/odom', 'base_link', Rigid.identity())  # a leading '/' is stripped, as tf2 does
    same = transform_stamped(bags_backend, 7, 'a', 'a', Rigid.identity())
    nan = transform_stamped(bags_backend, 7, 'a', 'b', Rigid(np.eye(3), np.array([math.nan, 0.0, 0.0])))
    zero_rotation = transform_stamped(bags_backend, 7, 'a', 'c', Rigid.identity())
    zero_rotation.transform.rotation.w = 0.0
    no_parent = bags_backend.new('geometry_msgs/msg/TransformStamped', header=header(bags_backend, 7, ''),
                                 child_frame_id='x', transform=good.transform)
    usable, refused = transforms_from_tf_message(tf_message(bags_backend, [same, good, nan, zero_rotation, no_parent]))
    assert [(u.parent, u.child) for u in usable] == [('odom', 'base_link')]
    assert len(refused) == 4
    assert any('not finite' in r for r in refused) and any('quaternion' in r for r in refused)


def test_the_tf2_ros_adapter_maps_lookups_tolerance_and_errors(bags_backend):
    """On a full install tf2_ros reads /tf; this checks the adapter's side against a stand-in with tf2_ros's API
    (Buffer.lookup_transform / can_transform, its exception classes). tf2_ros itself is not on PyPI."""
    import types

    from ici_geometry.transforms import TransformUnavailable
    from ici_msgs_shim.tf_broadcast import Tf2RosBuffer

    class TransformException(Exception):  # noqa: N818 - tf2's names
        pass

    class ExtrapolationException(TransformException):
        pass

    class LookupException(TransformException):
        pass

    stored = transform_stamped(bags_backend, 2_000_000_000, 'odom', 'base_link',
                               Rigid(rotation_from_rotvec([0.0, 0.0, 0.3]), np.array([1.0, 2.0, 0.0])))

    class Buffer:
        def __init__(self, cache_time, node):
            self.cache_time = cache_time

        def lookup_transform(self, target, source, time):
            if (target, source) != ('odom', 'base_link'):
                raise LookupException(f'"{target}" passed to lookupTransform argument target_frame does not exist')
            if time.nanoseconds not in (0, 2_000_000_000):
                raise ExtrapolationException('Lookup would require extrapolation into the future')
            return stored

        def can_transform(self, target, source, time):
            return (target, source) == ('odom', 'base_link')

    fake = types.SimpleNamespace(Buffer=Buffer, TransformListener=lambda buffer, node, spin_thread: None,
                                 TransformException=TransformException, ExtrapolationException=ExtrapolationException)
    adapter = Tf2RosBuffer(fake, node=None)
    assert adapter.buffer.cache_time.nanoseconds == 10_000_000_000
    exact = adapter.lookup('odom', 'base_link', 2_000_000_000)
    np.testing.assert_allclose(exact.t, [1.0, 2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(adapter.lookup('odom', 'base_link', 2_050_000_000, tolerance_s=0.1).t, exact.t, atol=1e-12)
    with pytest.raises(TransformUnavailable, match=r'0\.200 s from the image time'):
        adapter.lookup('odom', 'base_link', 2_200_000_000, tolerance_s=0.1)
    with pytest.raises(TransformUnavailable, match='does not exist'):
        adapter.lookup('map', 'base_link', None)
    assert adapter.can_transform('odom', 'base_link') and not adapter.can_transform('map', 'odom')
