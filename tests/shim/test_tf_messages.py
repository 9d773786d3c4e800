"""TFMessage conversions, through rosbags' Jazzy typestore (the same field names as rclpy's)."""

from __future__ import annotations

import math

import numpy as np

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
