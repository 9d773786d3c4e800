"""A separate process that publishes large landmark frames best effort (tests of loss accounting).

usage: publish_big_frames.py TOPIC FRAMES LANDMARKS RATE_HZ [TAIL]
Waits for a subscriber, publishes FRAMES PointCloud2 frames of LANDMARKS random observations, then
TAIL (default 0) small frames of 10: a loss shows only as a gap before a later message that arrives.
"""

import sys
import time

import numpy as np
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

from ici_msgs_shim import Observations, RclpyBackend, observations_to_cloud


def main() -> None:
    topic, frames, landmarks, rate = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    tail = int(sys.argv[5]) if len(sys.argv) > 5 else 0
    rclpy.init()
    node = rclpy.create_node('big_frame_publisher')
    publisher = node.create_publisher(PointCloud2, topic, qos_profile_sensor_data)
    deadline = time.monotonic() + 30
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    rng = np.random.default_rng(0)
    for k in range(frames + tail):
        size = landmarks if k < frames else 10
        pixels = rng.uniform(0, 640, size=(size, 2))
        publisher.publish(observations_to_cloud(RclpyBackend(), Observations.create(k + 1, 'cam', np.arange(size), pixels)))
        time.sleep(1.0 / rate)
    time.sleep(1.0)
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
