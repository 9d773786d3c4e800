"""The ``ici_selfcalib`` node: tracked landmarks in, the camera's intrinsics out as CameraInfo.

A thin adapter around :mod:`ici_selfcalib.session`:

* ``source: landmarks`` subscribes ``landmarks`` (sensor_msgs/PointCloud2 id,u,v
  through ici_msgs_shim; tracks are matched by id across frames);
  ``source: image`` subscribes ``image`` (sensor_msgs/Image mono8, rgb8 or bgr8;
  SIFT or ORB features matched with a ratio test between keyframes);
* picks keyframes, recalibrates after each one on a worker thread (so the
  subscription keeps up; keyframes that arrive meanwhile are folded into the
  next run), and publishes ``camera_info`` (K, P = [K | 0], zero plumb_bob
  distortion, width and height, the input's frame id; transient-local so late
  subscribers get the latest) only when the estimate is well conditioned;
  writes it to ``output_yaml`` (camera_calibration_parsers format);
* publishes ``/diagnostics`` (standard deviations, residual, keyframes, why an
  update was withheld, rejected messages) and serves ``reset`` (std_srvs/Trigger:
  the lens changed).
"""

from __future__ import annotations

import sys
import threading
from dataclasses import replace
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_srvs.srv import Trigger

from ici_geometry import Intrinsics
from ici_geometry.errors import InvalidInput
from ici_msgs_shim import RclpyBackend, camera_info, observations_from_cloud
from ici_msgs_shim.camera_yaml import write_camera_yaml
from ici_msgs_shim.diagnostics import ERROR, OK, WARN, diagnostic_array
from ici_msgs_shim.images import image_from_msg
from ici_msgs_shim.node_parameters import DiagnosticsTimer, descriptor
from ici_msgs_shim.qos import LATCHED, QosSpec, to_rclpy
from ici_msgs_shim.runner import run_node
from ici_selfcalib.session import ImageSession, SessionSettings, TrackSession

BACKEND = RclpyBackend()


class SelfCalibrationNode(Node):
    """Parameters that shape the session (source, image size, keyframe selection, features, QoS) are
    read-only: a change is refused. ``max_relative_std``, ``max_focal_variation``, ``output_yaml``,
    ``camera_name`` and ``diagnostics_period_s`` apply from the next calibration or diagnostics message.
    """

    def __init__(self, **node_options: Any) -> None:
        super().__init__('ici_selfcalib', **node_options)
        P = ParameterType

        def fixed(name, default, description, kind, **ranges):
            self.declare_parameter(name, default, descriptor(f'{description}; read at start-up', kind, read_only=True, **ranges))

        fixed('source', 'landmarks', "'landmarks' (tracked points) or 'image'", P.PARAMETER_STRING)
        fixed('image_width', 0, 'image width in pixels (required for landmarks)', P.PARAMETER_INTEGER, integer=(0, 100000))
        fixed('image_height', 0, 'image height in pixels (required for landmarks)', P.PARAMETER_INTEGER, integer=(0, 100000))
        fixed('min_common_tracks', 30, 'tracks a keyframe shares with the last', P.PARAMETER_INTEGER, integer=(8, 100000))
        fixed('keyframe_parallax_px', 20.0, 'median track motion for a new keyframe', P.PARAMETER_DOUBLE, floating=(0.0, 10000.0))
        fixed('window_keyframes', 12, 'keyframes kept', P.PARAMETER_INTEGER, integer=(3, 1000))
        fixed('refine', True, 'bundle-adjust after the Kruppa stage', P.PARAMETER_BOOL)
        fixed('features', 'sift', "image source: 'sift' or 'orb'", P.PARAMETER_STRING)
        fixed('max_features', 4000, 'image source: features per image', P.PARAMETER_INTEGER, integer=(50, 100000))
        fixed('match_ratio', 0.8, "image source: Lowe's ratio test", P.PARAMETER_DOUBLE, floating=(0.1, 1.0))
        fixed('landmarks_reliable', False, 'reliable landmarks subscription', P.PARAMETER_BOOL)
        fixed('landmarks_queue_depth', 10, 'landmarks queue depth', P.PARAMETER_INTEGER, integer=(1, 10000))
        fixed('image_reliable', False, 'reliable image subscription (default: sensor data)', P.PARAMETER_BOOL)
        fixed('image_queue_depth', 5, 'image queue depth', P.PARAMETER_INTEGER, integer=(1, 10000))
        self.declare_parameter('camera_name', 'camera', descriptor('camera_name in the YAML', P.PARAMETER_STRING))
        self.declare_parameter('output_yaml', '', descriptor('write each published calibration here', P.PARAMETER_STRING))
        self.declare_parameter('max_relative_std', 0.05, descriptor(
            'withhold estimates whose focal std / focal or principal-point std / image size exceeds this',
            P.PARAMETER_DOUBLE, floating=(0.0, 1.0)))
        self.declare_parameter('max_focal_variation', 0.02, descriptor(
            'refuse a calibration when per-keyframe focal lengths of a free fit differ by more than this fraction '
            '(and beyond their noise): the camera zooms; 0 refuses any significant change', P.PARAMETER_DOUBLE,
            floating=(0.0, 1.0)))
        self.source = self.get_parameter('source').value
        if self.source not in ('landmarks', 'image'):
            raise InvalidInput(f"source must be 'landmarks' or 'image', got {self.source!r}")
        features = self.get_parameter('features').value
        if features not in ('sift', 'orb'):
            raise InvalidInput(f"features must be 'sift' or 'orb', got {features!r}")
        width, height = self.get_parameter('image_width').value, self.get_parameter('image_height').value
        if self.source == 'landmarks' and (width <= 0 or height <= 0):
            raise InvalidInput('image_width and image_height must be set (positive) for the landmarks source')
        self.image_size = (width, height) if width > 0 and height > 0 else None  # image source: from the first image
        self.session: TrackSession | None = None
        if self.image_size is not None:
            self.session = self._new_session(self.image_size)
        self.rejected_messages = 0
        self.frame_id = ''
        self.lock = threading.Lock()  # the session is shared with the calibration worker
        self.camera_info_publisher = self.create_publisher(CameraInfo, 'camera_info', to_rclpy(LATCHED))
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        if self.source == 'landmarks':
            qos = QosSpec(self.get_parameter('landmarks_reliable').value, False, self.get_parameter('landmarks_queue_depth').value)
            self.create_subscription(PointCloud2, 'landmarks', self._on_landmarks, to_rclpy(qos), raw=True)
        else:
            qos = QosSpec(self.get_parameter('image_reliable').value, False, self.get_parameter('image_queue_depth').value)
            self.create_subscription(Image, 'image', self._on_image, to_rclpy(qos), raw=True)
        self.create_service(Trigger, '~/reset', self._on_reset)  # private: /ici_selfcalib/reset, one per node
        self.diagnostics = DiagnosticsTimer(self, self._publish_diagnostics)
        self.worker = CalibrationWorker(self._calibrate_once)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _apply_parameters(self, parameters: list[Any]) -> None:
        """rclpy has checked types, ranges and read-only flags; camera_name and output_yaml are read when used."""
        self.diagnostics.apply(parameters)
        for p in parameters:
            if p.name in ('max_relative_std', 'max_focal_variation'):
                with self.lock:
                    if self.session is not None:  # the next assessment judges by the new limit
                        self.session.settings = replace(self.session.settings, **{p.name: p.value})

    def _new_session(self, image_size: tuple[int, int]) -> TrackSession:
        settings = SessionSettings(
            image_size=image_size,
            min_common_tracks=self.get_parameter('min_common_tracks').value,
            keyframe_parallax_px=self.get_parameter('keyframe_parallax_px').value,
            window=self.get_parameter('window_keyframes').value,
            max_relative_std=self.get_parameter('max_relative_std').value,
            refine=self.get_parameter('refine').value,
            max_focal_variation=self.get_parameter('max_focal_variation').value,
        )
        if self.source == 'landmarks':
            return TrackSession(settings)
        return ImageSession(settings, features=self.get_parameter('features').value,
                            max_features=self.get_parameter('max_features').value,
                            ratio=self.get_parameter('match_ratio').value)

    def _reject(self, reason: str) -> None:
        self.rejected_messages += 1
        self.get_logger().warn(f'rejected message: {reason}', throttle_duration_sec=5.0)
        if self.session is not None:
            self.session.last_reason = f'rejected message: {reason}'

    def _on_landmarks(self, data: bytes) -> None:
        try:
            observations = observations_from_cloud(deserialize_message(data, PointCloud2))
        except Exception as exc:  # noqa: BLE001 - bad layouts (LayoutError) and undecodable bytes alike are counted
            self._reject(str(exc))
            return
        with self.lock:
            self.frame_id = observations.frame_id
            keyframe = self.session.add_frame(observations.stamp_ns, observations.ids, observations.pixels)
        if keyframe:
            self.worker.request()

    def _on_image(self, data: bytes) -> None:
        try:
            image = image_from_msg(deserialize_message(data, Image))
        except Exception as exc:  # noqa: BLE001 - bad layouts (ImageLayoutError) and undecodable bytes alike
            self._reject(str(exc))
            return
        reason, keyframe = '', False
        with self.lock:
            if self.session is None:
                self.image_size = image.size
                self.session = self._new_session(image.size)
            if image.size != self.image_size:
                reason = f'image is {image.size[0]}x{image.size[1]}, expected {self.image_size[0]}x{self.image_size[1]}'
            else:
                self.frame_id = image.frame_id
                try:  # feature detection and matching run here: a slow consumer drops images at the queue
                    keyframe = self.session.add_image(image.stamp_ns, image.pixels)
                except Exception as exc:  # noqa: BLE001 - e.g. an OpenCV error on a pathological image
                    reason = f'feature tracking failed: {exc}'
        if reason:
            self._reject(reason)
        elif keyframe:
            self.worker.request()

    def _calibrate_once(self) -> None:
        """One calibration from a snapshot of the keyframes (worker thread); publish if trustworthy."""
        with self.lock:
            session = self.session
            if session is None or not session.stamps:
                return  # reset before the worker got here
            frames, generation, stamp_ns = list(session.keyframes), session.generation, session.stamps[-1]
            frame_id = self.frame_id
        calibration, reason = session.assess(frames)
        with self.lock:
            if session is not self.session or generation != session.generation:
                return  # reset meanwhile: this calibration belongs to the old lens
            session.record(frames, calibration, reason)
        if calibration is None:
            self.get_logger().info(f'calibration withheld: {reason}')
            return
        intrinsics = Intrinsics(calibration.fx, calibration.fy, calibration.u0, calibration.v0)
        self.camera_info_publisher.publish(camera_info(BACKEND, stamp_ns, frame_id, intrinsics, self.image_size))
        output = self.get_parameter('output_yaml').value
        if output:
            write_camera_yaml(output, self.get_parameter('camera_name').value, intrinsics, self.image_size)

    def destroy_node(self) -> None:
        self.worker.stop()
        super().destroy_node()

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self.lock:
            if self.session is not None:
                self.session.reset()
        response.success, response.message = True, 'self-calibration restarted'
        return response

    def _publish_diagnostics(self) -> None:
        session = self.session
        if session is None:
            self.diagnostics_publisher.publish(diagnostic_array(
                BACKEND, self.get_clock().now().nanoseconds, 'ici_selfcalib: intrinsics', WARN, 'no image yet',
                {'rejected_messages': self.rejected_messages}))
            return
        calibration = session.last
        if calibration is None:
            level, message = (ERROR if session.frames_seen else WARN), f'no calibration: {session.last_reason}'
        elif session.last_reason:
            level, message = WARN, f'holding the last calibration; latest update withheld: {session.last_reason}'
        else:
            level, message = OK, f'calibrated from {len(session.keyframes)} keyframes'
        values: dict[str, object] = {
            'frames': session.frames_seen, 'keyframes': len(session.keyframes), 'calibrations': session.calibrations,
            'calibrated_keyframes': session.calibrated_keyframes, 'calibrating': self.worker.busy,
            'rejected_messages': self.rejected_messages, 'source': self.source,
        }
        if calibration is not None:
            values.update({f'{k}': f'{getattr(calibration, k):.2f}' for k in ('fx', 'fy', 'u0', 'v0')})
            values.update({f'std_{k}': f'{v:.3f}' for k, v in calibration.std.items()})
            values.update({'residual': f'{calibration.residual:.4g}', 'method': calibration.method,
                           'dropped_pairs': str(calibration.dropped_pairs)})
        self.diagnostics_publisher.publish(
            diagnostic_array(BACKEND, self.get_clock().now().nanoseconds, 'ici_selfcalib: intrinsics', level, message, values),
        )


class CalibrationWorker:
    """Runs ``calibrate`` on its own thread whenever requested; requests while busy coalesce into one rerun."""

    def __init__(self, calibrate) -> None:
        self._calibrate = calibrate
        self._condition = threading.Condition()
        self._pending = self._running = self._stopped = False
        self._thread = threading.Thread(target=self._loop, name='ici_selfcalib_calibration', daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        with self._condition:
            return self._pending or self._running

    def request(self) -> None:
        with self._condition:
            self._pending = True
            self._condition.notify()

    def wait_idle(self, timeout_s: float) -> bool:
        with self._condition:
            return self._condition.wait_for(lambda: not (self._pending or self._running), timeout_s)

    def stop(self) -> None:
        with self._condition:
            self._stopped = True
            self._condition.notify_all()
        self._thread.join(timeout=60.0)

    def _loop(self) -> None:
        while True:
            with self._condition:
                self._condition.wait_for(lambda: self._pending or self._stopped)
                if self._stopped:
                    return
                self._pending, self._running = False, True
            try:
                self._calibrate()
            except Exception as exc:  # noqa: BLE001 - a bug must not kill the worker silently
                print(f'ici_selfcalib: calibration failed: {exc!r}', file=sys.stderr)
            finally:
                with self._condition:
                    self._running = False
                    self._condition.notify_all()


def main(argv: list[str] | None = None) -> int:
    return run_node(SelfCalibrationNode, 'ici_selfcalib', argv, description=__doc__)


if __name__ == '__main__':
    sys.exit(main())
