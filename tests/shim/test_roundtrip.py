"""numpy -> rclpy -> CDR -> rosbags -> numpy and back, for every message of the contract.

Both backends must produce the same CDR from the same numpy data, so a
message written to a bag by rosbags is the message a live node publishes.
"The same" is modulo alignment padding: CDR leaves padding bytes unspecified,
and Fast CDR (rclpy) does not zero them while rosbags does, so rclpy's bytes
are compared after a decode/encode through rosbags, which zeroes the padding.

Bytes may be compared here, unlike between machines: both encodings are built
in one process from the same numpy values by the same code, and serialising a
float never changes its bits.
"""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from ici_geometry import Intrinsics, rotation_from_rotvec
from ici_msgs_shim import (
    LandmarkMap,
    Observations,
    RclpyBackend,
    RosbagsBackend,
    camera_info,
    intrinsics_from_camera_info,
    landmark_map_from_cloud,
    landmark_map_to_cloud,
    observations_from_cloud,
    observations_to_cloud,
    pose_from_pose_stamped,
    pose_stamped,
)
from ici_msgs_shim.backends import rclpy_message_class

RCLPY = RclpyBackend()
BAGS = RosbagsBackend()
STAMP = 1_700_000_123_456_789_012


def via_rclpy_to_rosbags(msg, typename: str):
    """rclpy message -> CDR -> rosbags message, and the CDR bytes with zeroed padding."""
    decoded = BAGS.typestore.deserialize_cdr(serialize_message(msg), typename)
    return decoded, bytes(BAGS.typestore.serialize_cdr(decoded, typename))


def via_rosbags_to_rclpy(msg, typename: str):
    cdr = bytes(BAGS.typestore.serialize_cdr(msg, typename))  # rosbags returns a memoryview
    return deserialize_message(cdr, rclpy_message_class(typename)), cdr


def float32_pixels(rng: np.random.Generator, n: int) -> np.ndarray:
    # the wire carries FLOAT32: values already representable round-trip exactly
    return rng.uniform(-0.5, 4095.5, size=(n, 2)).astype(np.float32).astype(np.float64)


@pytest.mark.parametrize('n', [0, 1, 7, 500])
def test_observations_round_trip_both_ways_with_identical_cdr(n: int) -> None:
    rng = np.random.default_rng(n)
    # ids above 2^24 are not representable in float32: they must never pass through one
    ids = np.concatenate([[2**24 + 1, 2**32 - 1, 0], rng.integers(0, 2**32, n)])[:n].astype(np.uint32)
    obs = Observations.create(STAMP, 'camera_optical_frame', ids, float32_pixels(rng, n))
    typename = 'sensor_msgs/msg/PointCloud2'

    as_bags, cdr_from_rclpy = via_rclpy_to_rosbags(observations_to_cloud(RCLPY, obs), typename)
    as_rclpy, cdr_from_bags = via_rosbags_to_rclpy(observations_to_cloud(BAGS, obs), typename)
    assert cdr_from_rclpy == cdr_from_bags
    for decoded in (observations_from_cloud(as_bags), observations_from_cloud(as_rclpy)):
        assert decoded.stamp_ns == STAMP and decoded.frame_id == 'camera_optical_frame'
        assert decoded.ids.dtype == np.uint32
        np.testing.assert_array_equal(decoded.ids, obs.ids)
        np.testing.assert_array_equal(decoded.pixels, obs.pixels)
        assert decoded.pixels.shape == (n, 2)


def test_message_to_numpy_to_message_is_the_same_message() -> None:
    obs = Observations.create(STAMP, 'cam', [5, 2**31], float32_pixels(np.random.default_rng(1), 2))
    msg = observations_to_cloud(RCLPY, obs)
    again = observations_to_cloud(RCLPY, observations_from_cloud(msg))
    typename = 'sensor_msgs/msg/PointCloud2'
    assert via_rclpy_to_rosbags(again, typename)[1] == via_rclpy_to_rosbags(msg, typename)[1]


def test_float64_pixels_are_quantised_to_float32_on_the_wire() -> None:
    pixels = np.array([[1.0 / 3.0, 2000.0 + 1e-7]])
    decoded = observations_from_cloud(observations_to_cloud(BAGS, Observations.create(0, 'c', [1], pixels)))
    np.testing.assert_array_equal(decoded.pixels, pixels.astype(np.float32))
    assert np.max(np.abs(decoded.pixels - pixels)) < 5e-4  # float32 ulp at 4096 px is 2^-11


@pytest.mark.parametrize('n', [0, 3, 1331])
def test_landmark_map_cloud_round_trips_exactly(n: int) -> None:
    rng = np.random.default_rng(n)
    landmark_map = LandmarkMap.create('map', rng.permutation(2**32 - 1 - np.arange(n)), rng.normal(size=(n, 3)) * 50)
    typename = 'sensor_msgs/msg/PointCloud2'
    as_bags, cdr_a = via_rclpy_to_rosbags(landmark_map_to_cloud(RCLPY, landmark_map, STAMP), typename)
    as_rclpy, cdr_b = via_rosbags_to_rclpy(landmark_map_to_cloud(BAGS, landmark_map, STAMP), typename)
    assert cdr_a == cdr_b
    for decoded in (landmark_map_from_cloud(as_bags), landmark_map_from_cloud(as_rclpy)):
        np.testing.assert_array_equal(decoded.ids, landmark_map.ids)
        np.testing.assert_array_equal(decoded.points, landmark_map.points)  # FLOAT64 on the wire


@pytest.mark.parametrize('seed', range(5))
def test_pose_stamped_round_trips_through_both_libraries(seed: int) -> None:
    rng = np.random.default_rng(seed)
    R, t = rotation_from_rotvec(rng.normal(size=3)), rng.normal(size=3) * 10
    typename = 'geometry_msgs/msg/PoseStamped'
    as_bags, cdr_a = via_rclpy_to_rosbags(pose_stamped(RCLPY, STAMP, 'map', R, t), typename)
    as_rclpy, cdr_b = via_rosbags_to_rclpy(pose_stamped(BAGS, STAMP, 'map', R, t), typename)
    assert cdr_a == cdr_b
    for decoded in (as_bags, as_rclpy):
        stamp, frame, R2, t2 = pose_from_pose_stamped(decoded)
        assert (stamp, frame) == (STAMP, 'map')
        # quaternion <-> matrix in float64: errors of a few ulp of the 10 m translation
        np.testing.assert_allclose(R2, R, atol=1e-14)
        np.testing.assert_allclose(t2, t, atol=1e-12)
    # the wire pose is the camera in the map frame: position C = -R^T t
    p = as_bags.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], -R.T @ t, atol=1e-12)


def test_camera_info_round_trips_and_follows_ros_conventions() -> None:
    intrinsics = Intrinsics(812.5, 790.25, 318.0, 241.5, skew=-1.5)
    typename = 'sensor_msgs/msg/CameraInfo'
    as_bags, cdr_a = via_rclpy_to_rosbags(camera_info(RCLPY, STAMP, 'cam', intrinsics, (640, 480)), typename)
    as_rclpy, cdr_b = via_rosbags_to_rclpy(camera_info(BAGS, STAMP, 'cam', intrinsics, (640, 480)), typename)
    assert cdr_a == cdr_b
    for decoded in (as_bags, as_rclpy):
        stamp, frame, got, size = intrinsics_from_camera_info(decoded)
        assert (stamp, frame, got, size) == (STAMP, 'cam', intrinsics, (640, 480))
        assert decoded.distortion_model == 'plumb_bob'
        np.testing.assert_array_equal(decoded.d, np.zeros(5))
        np.testing.assert_array_equal(np.reshape(decoded.k, (3, 3)), intrinsics.K)  # row-major
        np.testing.assert_array_equal(np.reshape(decoded.p, (3, 4))[:, :3], intrinsics.K)
        np.testing.assert_array_equal(np.reshape(decoded.p, (3, 4))[:, 3], 0.0)


@pytest.mark.parametrize(('model', 'coefficients'), [
    ('plumb_bob', (-0.2805, 0.1043, -0.00056, 0.0013, -0.0237)),
    ('rational_polynomial', (-0.2, 0.05, 0.001, 0.001, 0.0, 0.1, 0.02, 0.001)),
    ('equidistant', (0.05, -0.01, 0.002, -0.0005)),
])
def test_camera_info_carries_the_distortion_both_ways(model: str, coefficients: tuple, tmp_path) -> None:
    """D and distortion_model as CameraInfo defines them, through both libraries and through the YAML
    camera_info_manager reads; the values are float64 on the wire and in the YAML (repr): exact."""
    from ici_geometry import Camera, Distortion
    from ici_msgs_shim import camera_from_camera_info
    from ici_msgs_shim.camera_yaml import read_camera, write_camera_yaml

    camera = Camera(Intrinsics(542.35, 541.62, 328.32, 246.95), Distortion(model, coefficients), (640, 480))
    typename = 'sensor_msgs/msg/CameraInfo'
    message = camera_info(RCLPY, STAMP, 'cam', camera.intrinsics, camera.image_size, camera.distortion)
    as_bags, cdr_a = via_rclpy_to_rosbags(message, typename)
    as_rclpy, cdr_b = via_rosbags_to_rclpy(camera_info(BAGS, STAMP, 'cam', camera.intrinsics, (640, 480), camera.distortion),
                                           typename)
    assert cdr_a == cdr_b
    for decoded in (as_bags, as_rclpy):
        assert decoded.distortion_model == model and list(decoded.d) == list(coefficients)
        assert camera_from_camera_info(decoded) == (STAMP, 'cam', camera)
    write_camera_yaml(tmp_path / 'cam.yaml', 'cam', camera.intrinsics, camera.image_size, camera.distortion)
    assert read_camera(tmp_path / 'cam.yaml') == ('cam', camera)


def test_an_unknown_distortion_model_is_refused_not_ignored() -> None:
    from ici_geometry.errors import InvalidInput
    from ici_msgs_shim import camera_from_camera_info

    message = camera_info(RCLPY, STAMP, 'cam', Intrinsics(500, 500, 320, 240), (640, 480))
    message.distortion_model = 'kannala_brandt_6'
    with pytest.raises(InvalidInput, match='kannala_brandt_6'):
        camera_from_camera_info(message)
    message.distortion_model, message.d = '', []  # some drivers leave both empty: a pinhole
    assert camera_from_camera_info(message)[2].distortion.is_identity
