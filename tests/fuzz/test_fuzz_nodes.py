"""Fuzzing both nodes through their subscription callbacks and their parameters.

Seeded and repeatable: ``ICI_FUZZ_CASES`` inputs of each kind (300 in the
test suite, 10000 with ``make fuzz``). Each kind is invalid by construction,
so the property is strict: the node never raises out of a callback, never
publishes a pose or a camera_info for such an input, counts it, and still
answers the next good input.

* PointCloud2 for ``landmarks``: undecodable bytes; random layouts (field
  names, types, offsets, counts, steps, sizes, endianness); the contract's
  layout with truncated or extended data; garbage pixels (random, shuffled,
  NaN, inf, 1e30) for the map's ids; duplicate ids.
* PointCloud2 for ``landmark_map``: the same layouts and broken values; a
  broken map is ignored, the one in use stays.
* Image for ``image``: undecodable bytes; random encodings, sizes, steps and
  data lengths; random pixels (valid, so counted as frames, never a calibration).
* Parameters: random names' values of random types and ranges, one at a time
  and atomically; afterwards the defaults are set back and a good frame must
  give a pose again.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
BAGS = REPO / 'bags'
CASES = int(os.environ.get('ICI_FUZZ_CASES', '300'))
pytestmark = pytest.mark.ros

DATATYPES = list(range(0, 10))  # 1-8 are PointField's; 0 and 9 are not


def random_fields(rng):
    from sensor_msgs.msg import PointField

    names = ['id', 'u', 'v', 'x', 'y', 'z', 'rgb', '', 'u\x00']
    count = int(rng.integers(0, 6))
    return [PointField(name=str(rng.choice(names)), offset=int(rng.integers(-2, 40)) % 2**32,
                       datatype=int(rng.choice(DATATYPES)), count=int(rng.integers(0, 3))) for _ in range(count)]


def random_cloud(rng, stamp: int):
    """A PointCloud2 with an arbitrary layout and data length."""
    from sensor_msgs.msg import PointCloud2

    msg = PointCloud2()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
    msg.header.frame_id = 'fuzz'
    msg.height, msg.width = int(rng.integers(0, 4)), int(rng.integers(0, 50))
    msg.fields = random_fields(rng)
    msg.is_bigendian = bool(rng.random() < 0.2)
    msg.point_step = int(rng.integers(0, 40))
    msg.row_step = int(rng.integers(0, 2000))
    msg.data = rng.integers(0, 256, size=int(rng.integers(0, 3000)), dtype=np.uint8).tobytes()
    msg.is_dense = bool(rng.random() < 0.5)
    return msg


def contract_cloud(ids, pixels, stamp: int):
    from ici_msgs_shim import Observations, RclpyBackend, observations_to_cloud

    return observations_to_cloud(RclpyBackend(), Observations.create(stamp, 'fuzz', ids, pixels))


def invalid_landmark_frames(rng, landmark_map, good, count: int):
    """(kind, serialized bytes) of frames no pose may come from, stamps 1..count."""
    from rclpy.serialization import serialize_message

    kinds = ['bytes', 'layout', 'truncated', 'random_pixels', 'shuffled', 'non_finite', 'huge', 'duplicates']
    for k in range(count):
        kind, stamp = kinds[k % len(kinds)], k + 1
        n = int(rng.integers(1, 400))
        ids = rng.choice(landmark_map.ids, size=min(n, len(landmark_map)), replace=False)
        if kind == 'bytes':
            yield kind, rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
            continue
        if kind == 'layout':
            msg = random_cloud(rng, stamp)
        elif kind == 'truncated':
            msg = contract_cloud(good.ids, good.pixels, stamp)
            cut = int(rng.integers(0, len(msg.data)))
            msg.data = bytes(msg.data)[:cut] if rng.random() < 0.5 else bytes(msg.data) + b'\x00' * (cut % 11 + 1)
        elif kind == 'random_pixels':
            msg = contract_cloud(ids, rng.uniform(-100, 1100, size=(len(ids), 2)), stamp)
        elif kind == 'shuffled':
            msg = contract_cloud(good.ids, good.pixels[rng.permutation(len(good.ids))], stamp)
        elif kind == 'non_finite':  # all of them: a frame with some finite pixels may rightly give a pose
            pixels = rng.choice([np.nan, np.inf, -np.inf], size=good.pixels.shape)
            msg = contract_cloud(good.ids, pixels, stamp)
        elif kind == 'huge':
            pixels = good.pixels.copy()
            pixels[int(rng.integers(len(pixels)))] = 1e30
            msg = contract_cloud(good.ids, pixels, stamp)
        else:
            doubled = np.concatenate([good.ids[:20], good.ids[:20]])
            msg = contract_cloud(doubled, np.vstack([good.pixels[:20], good.pixels[:20] + 0.5]), stamp)
        yield kind, serialize_message(msg)


@pytest.fixture
def localizer(rclpy_context):
    from rclpy.parameter import Parameter

    from ici_localizer.node import LocalizerNode

    node = LocalizerNode(context=rclpy_context, parameter_overrides=[
        Parameter('map_file', value=str(BAGS / 'wadham_map.yaml')), Parameter('ransac_threshold_px', value=3.0)])
    published = []
    for publisher in (node.pose_publisher, node.covariance_publisher, node.camera_info_publisher):
        original = publisher.publish
        publisher.publish = lambda msg, original=original: (published.append(msg), original(msg))
    node.published_for_test = published
    yield node
    node.destroy_node()


def good_frame():
    from ici_msgs_shim import observations_from_cloud
    from ici_msgs_shim.bagio import read_messages

    return observations_from_cloud(next(m for _, _, m in read_messages(BAGS / 'wadham', ['/landmarks'])))


def stamps_of(messages) -> set[int]:
    return {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in messages}


def answers_a_good_frame(node, good, stamp: int) -> bool:
    from rclpy.serialization import serialize_message

    before = node.stats.poses
    node._on_landmarks(serialize_message(contract_cloud(good.ids, good.pixels, stamp)))
    return node.stats.poses == before + 1


def test_invalid_landmark_frames_never_give_a_pose(localizer) -> None:
    rng = np.random.default_rng(20261215)
    good = good_frame()
    kinds = {}
    for kind, data in invalid_landmark_frames(rng, localizer.landmark_map, good, CASES):
        localizer._on_landmarks(data)  # must not raise
        kinds[kind] = kinds.get(kind, 0) + 1
    assert localizer.stats.frames == CASES and localizer.stats.poses == 0, localizer.stats.rejected
    assert localizer.published_for_test == []
    assert localizer.stats.rejected['internal_error'] == 0
    assert answers_a_good_frame(localizer, good, 10**12)
    assert stamps_of(localizer.published_for_test) == {10**12}


def test_broken_maps_are_ignored_and_the_map_in_use_stays(localizer) -> None:
    from rclpy.serialization import serialize_message

    from ici_msgs_shim import RclpyBackend, landmark_map_to_cloud

    assert localizer.set_parameters_atomically([]).successful
    rng = np.random.default_rng(7)
    good = good_frame()
    wadham = localizer.landmark_map
    from rclpy.parameter import Parameter

    assert localizer.set_parameters([Parameter('map_file', value='')])[0].successful  # the topic map is in use now
    localizer._on_map(serialize_message(landmark_map_to_cloud(RclpyBackend(), wadham)))
    for k in range(CASES):
        if k % 3 == 0:
            data = rng.integers(0, 256, size=int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
        elif k % 3 == 1:
            data = serialize_message(random_cloud(rng, k))
        else:  # the map layout with broken values: NaN, duplicate ids, too few landmarks
            msg = landmark_map_to_cloud(RclpyBackend(), wadham)
            values = np.frombuffer(bytes(msg.data), dtype=np.uint8).copy()
            values[rng.integers(0, len(values), size=int(rng.integers(1, 50)))] = 0xFF  # NaN bytes and id clashes
            msg.data = values[: int(rng.integers(0, len(values)))].tobytes() if rng.random() < 0.3 else values.tobytes()
            data = serialize_message(msg)
        localizer._on_map(data)  # must not raise
        assert localizer.landmark_map is not None
    assert answers_a_good_frame(localizer, good, 10**12)


def random_parameter_value(rng, name: str):
    from rclpy.parameter import Parameter

    choices = [
        lambda: Parameter(name, value=float(rng.choice([-1e9, -1.0, 0.0, 1e-9, 0.5, 3.0, 1e9, np.nan, np.inf]))),
        lambda: Parameter(name, value=int(rng.choice([-(2**40), -1, 0, 1, 5, 10**7]))),
        lambda: Parameter(name, value=str(rng.choice(['', 'f', 'general', 'fx fy u0 v0', 'planar', '/no/such', 'x' * 300]))),
        lambda: Parameter(name, value=bool(rng.random() < 0.5)),
        lambda: Parameter(name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in rng.uniform(-1e4, 1e4, int(rng.integers(0, 4)))]),
    ]
    return choices[int(rng.integers(len(choices)))]()


UNSET_ARRAYS = ('principal_point', 'camera_intrinsics', 'distortion_coefficients')  # array parameters without a default


def test_random_parameter_changes_never_break_the_localizer(localizer) -> None:
    from rclpy.parameter import Parameter

    rng = np.random.default_rng(11)
    good = good_frame()
    names = sorted(set(localizer._parameters) - {'use_sim_time', 'start_type_description_service'})
    defaults = {name: localizer._parameters[name].value for name in names}  # UNSET_ARRAYS: None (not set)
    for k in range(CASES):
        picked = rng.choice(names, size=int(rng.integers(1, 4)), replace=False)
        parameters = [random_parameter_value(rng, str(name)) for name in picked]
        if rng.random() < 0.5:
            localizer.set_parameters_atomically(parameters)
        else:
            localizer.set_parameters(parameters)
        localizer._on_landmarks(b'\x00garbage')  # still a counted rejection, whatever the settings
        assert localizer.stats.rejected['internal_error'] == 0
    restore = [Parameter(n, Parameter.Type.DOUBLE_ARRAY, []) if n in UNSET_ARRAYS and v is None else Parameter(n, value=v)
               for n, v in defaults.items() if not localizer.describe_parameter(n).read_only]
    assert localizer.set_parameters_atomically(restore).successful
    assert localizer.diagnostics.period_s > 0
    assert answers_a_good_frame(localizer, good, 10**12)


def test_invalid_images_never_give_a_calibration_and_the_node_keeps_going(rclpy_context) -> None:
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    from ici_msgs_shim import RclpyBackend
    from ici_msgs_shim.images import image_to_msg
    from ici_selfcalib.node import SelfCalibrationNode

    node = SelfCalibrationNode(context=rclpy_context, parameter_overrides=[Parameter('source', value='image')])
    published = []
    node.camera_info_publisher.publish = published.append
    rng = np.random.default_rng(3)
    try:
        first = image_to_msg(RclpyBackend(), 1, 'cam', np.zeros((48, 64), np.uint8), 'mono8')
        node._on_image(serialize_message(first))  # fixes the size: 64 x 48
        for k in range(CASES):
            kind = k % 3
            if kind == 0:
                data = rng.integers(0, 256, size=int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
            else:
                msg = Image()
                msg.height, msg.width = int(rng.integers(0, 70)), int(rng.integers(0, 90))
                msg.encoding = str(rng.choice(['mono8', 'rgb8', 'bgr8', '16UC1', 'bayer_rggb8', '', 'mono16']))
                msg.step = int(rng.integers(0, 300))
                msg.is_bigendian = int(rng.integers(0, 2))
                msg.data = rng.integers(0, 256, size=int(rng.integers(0, 20000)), dtype=np.uint8).tobytes()
                data = serialize_message(msg)
            node._on_image(data)  # must not raise
        assert node.tracker.wait_idle(60.0) and node.worker.wait_idle(120.0)
        assert published == [] and node.worker.failures == 0 and node.tracker.failures == 0
        before = node.session.frames_seen
        node._on_image(serialize_message(first))
        assert node.tracker.wait_idle(30.0) and node.session.frames_seen == before + 1
    finally:
        node.destroy_node()


@pytest.mark.parametrize('option', ['fx fy u0 v0', 'none'])
def test_garbage_after_good_frames_never_gives_a_pose_with_tracking(localizer, option) -> None:
    """The tracking prior and the calibrated option are new ways to a pose: garbage must take neither.

    Good frames (which set the prior) alternate with invalid ones; only the good stamps may be published.
    With 'none' the intrinsics come from a calibrated CameraInfo, after garbage CameraInfo messages,
    which must be ignored without stopping the node.
    """
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CameraInfo

    rng = np.random.default_rng(99)
    good = good_frame()
    assert localizer.get_parameter('tracking').value
    if option == 'none':
        assert answers_a_good_frame(localizer, good, 2 * 10**12)
        estimate = localizer._last_estimate
        assert localizer.set_parameters([Parameter('unknown_intrinsics', value='none')])[0].successful
        for k in range(CASES):  # garbage camera_info: bytes, and CameraInfo with random, NaN or negative K
            if k % 2:
                data = rng.integers(0, 256, size=int(rng.integers(0, 300)), dtype=np.uint8).tobytes()
            else:
                msg = CameraInfo()
                msg.k = [float(v) for v in rng.choice([np.nan, -500.0, 0.0, 1e300, 320.0, 1.0], size=9)]
                data = serialize_message(msg)
            localizer._on_camera_info(data)  # must not raise
        assert localizer.settings.incomplete() is not None  # none of it was a usable calibration
        from ici_geometry import Intrinsics
        from ici_msgs_shim import RclpyBackend, camera_info

        calibrated = Intrinsics(estimate.fx, estimate.fy, estimate.u0, estimate.v0)
        localizer._on_camera_info(serialize_message(camera_info(RclpyBackend(), 0, 'camera', calibrated, (1024, 768))))
        assert localizer.settings.incomplete() is None
    localizer.published_for_test.clear()
    good_stamps = set()
    for k, (_, data) in enumerate(invalid_landmark_frames(rng, localizer.landmark_map, good, CASES)):
        if k % 3 == 0:
            stamp = 10**12 + k
            good_stamps.add(stamp)
            assert answers_a_good_frame(localizer, good, stamp)  # sets the prior
        localizer._on_landmarks(data)  # must not raise
    assert stamps_of(localizer.published_for_test) == good_stamps
    assert localizer.stats.rejected['internal_error'] == 0
