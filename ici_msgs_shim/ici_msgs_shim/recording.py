"""Write a sequence of observed frames with ground truth as an ici bag.

The synthetic generator and the real-data converters both end here, so every
bundled bag has the same topics (:data:`~ici_msgs_shim.topics.BAG_TOPICS`),
QoS and frames.
"""

from __future__ import annotations

import shlex
import shutil
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from ici_geometry.errors import InvalidInput
from ici_geometry.scene import SceneFrame
from ici_msgs_shim.backends import RosbagsBackend
from ici_msgs_shim.bagio import BagWriter
from ici_msgs_shim.landmark_map import LandmarkMap, landmark_map_to_cloud, save_landmark_map
from ici_msgs_shim.observations import Observations, observations_to_cloud
from ici_msgs_shim.poses import camera_info, pose_stamped
from ici_msgs_shim.topics import (
    BAG_TOPICS,
    CAMERA_FRAME,
    GROUND_TRUTH_CAMERA_INFO,
    GROUND_TRUTH_POSE,
    LANDMARK_MAP,
    LANDMARKS,
    MAP_FRAME,
)


def map_yaml_path(bag_path: str | Path) -> Path:
    """Where the landmark map of a bag lives: ``<bag>_map.yaml`` beside the bag directory."""
    bag_path = Path(bag_path)
    return bag_path.with_name(bag_path.name + '_map.yaml')


def invocation(prog: str, argv: Sequence[str] | None) -> str:
    """The command line that made a bag, recorded in its custom data so it can be remade."""
    return shlex.join([prog, *(sys.argv[1:] if argv is None else argv)])


def prepare_output(path: Path, force: bool) -> None:
    if path.exists():
        if not force:
            raise FileExistsError(f'{path} exists; pass --force to replace it')
        shutil.rmtree(path)


def write_ici_bag(
    path: str | Path,
    *,
    frames: Iterable[SceneFrame],
    landmark_map: LandmarkMap,
    image_size: tuple[int, int],
    storage: str = 'mcap',
    custom_data: Mapping[str, str] | None = None,
) -> Path:
    """Write the bag and its map YAML; returns the map path.

    Each frame becomes one message on each of the landmarks, ground-truth pose
    and ground-truth CameraInfo topics, all stamped (and recorded) at the image
    time; the map is written once, latched, at the first frame's time.
    """
    backend = RosbagsBackend()
    frames = list(frames)
    if not frames:
        raise InvalidInput('no frames to record')
    with BagWriter(path, storage=storage) as writer:
        for key, value in (custom_data or {}).items():
            writer.set_custom_data(key, value)
        for topic, (msgtype, qos) in BAG_TOPICS.items():
            writer.add_topic(topic, msgtype, qos)
        start = frames[0].stamp_ns
        writer.write(LANDMARK_MAP, start, landmark_map_to_cloud(backend, landmark_map, start))
        for frame in frames:
            obs = Observations.create(frame.stamp_ns, CAMERA_FRAME, frame.ids, frame.pixels)
            writer.write(LANDMARKS, frame.stamp_ns, observations_to_cloud(backend, obs))
            writer.write(
                GROUND_TRUTH_POSE,
                frame.stamp_ns,
                pose_stamped(backend, frame.stamp_ns, MAP_FRAME, frame.R, frame.t),
            )
            writer.write(
                GROUND_TRUTH_CAMERA_INFO,
                frame.stamp_ns,
                camera_info(backend, frame.stamp_ns, CAMERA_FRAME, frame.intrinsics, image_size,
                            getattr(frame, 'distortion', None)),
            )
    map_path = map_yaml_path(path)
    save_landmark_map(landmark_map, map_path)
    return map_path
