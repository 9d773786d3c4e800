"""The ``ici_selfcalib`` node: tracked landmarks in, the camera's intrinsics out as CameraInfo.

A thin adapter around :class:`ici_selfcalib.session.TrackSession`:

* subscribes ``landmarks`` (sensor_msgs/PointCloud2 id,u,v through ici_msgs_shim;
  tracks are matched by id across frames);
* picks keyframes, recalibrates after each one, and publishes ``camera_info``
  (K, P = [K | 0], zero plumb_bob distortion, width and height, transient-local
  so late subscribers get the latest) only when the estimate is well
  conditioned; writes it to ``output_yaml`` (camera_calibration_parsers format);
* publishes ``/diagnostics`` (standard deviations, residual, keyframes, why an
  update was withheld) and serves ``reset`` (std_srvs/Trigger: the lens changed).

The image front end (sensor_msgs/Image) is not wired into the node yet; use
``ici_selfcalib.calibrate_from_images`` offline.
"""

from __future__ import annotations

import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_srvs.srv import Trigger

from ici_geometry import Intrinsics
from ici_msgs_shim import RclpyBackend, camera_info, observations_from_cloud
from ici_msgs_shim.camera_yaml import write_camera_yaml
from ici_msgs_shim.runner import run_node
from ici_msgs_shim.diagnostics import ERROR, OK, WARN, diagnostic_array
from ici_msgs_shim.qos import LATCHED, QosSpec, to_rclpy
from ici_selfcalib.session import SessionSettings, TrackSession

BACKEND = RclpyBackend()


def _descriptor(description: str, kind: int, **extra: Any) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, type=kind, read_only=True, **extra)


class SelfCalibrationNode(Node):
    def __init__(self, **node_options: Any) -> None:
        super().__init__('ici_selfcalib', **node_options)
        P = ParameterType
        self.declare_parameter('image_width', 0, _descriptor('image width in pixels (required)', P.PARAMETER_INTEGER))
        self.declare_parameter('image_height', 0, _descriptor('image height in pixels (required)', P.PARAMETER_INTEGER))
        self.declare_parameter('camera_name', 'camera', _descriptor('camera_name in the YAML', P.PARAMETER_STRING))
        self.declare_parameter('output_yaml', '', _descriptor('write each published calibration here', P.PARAMETER_STRING))
        self.declare_parameter('min_common_tracks', 30, _descriptor('tracks a keyframe shares with the last', P.PARAMETER_INTEGER,
                               integer_range=[IntegerRange(from_value=8, to_value=100000)]))
        self.declare_parameter('keyframe_parallax_px', 20.0, _descriptor('median track motion for a new keyframe', P.PARAMETER_DOUBLE,
                               floating_point_range=[FloatingPointRange(from_value=0.0, to_value=10000.0)]))
        self.declare_parameter('window_keyframes', 12, _descriptor('keyframes kept', P.PARAMETER_INTEGER,
                               integer_range=[IntegerRange(from_value=3, to_value=1000)]))
        self.declare_parameter('max_relative_std', 0.05, _descriptor('withhold estimates less certain than this', P.PARAMETER_DOUBLE))
        self.declare_parameter('refine', True, _descriptor('bundle-adjust after the Kruppa stage', P.PARAMETER_BOOL))
        self.declare_parameter('landmarks_reliable', False, _descriptor('reliable landmarks subscription', P.PARAMETER_BOOL))
        self.declare_parameter('landmarks_queue_depth', 10, _descriptor('landmarks queue depth', P.PARAMETER_INTEGER))
        self.declare_parameter('diagnostics_period_s', 1.0, _descriptor('seconds between /diagnostics', P.PARAMETER_DOUBLE))
        width, height = self.get_parameter('image_width').value, self.get_parameter('image_height').value
        if width <= 0 or height <= 0:
            raise ValueError('image_width and image_height must be set (positive)')
        self.image_size = (width, height)
        self.session = TrackSession(SessionSettings(
            image_size=self.image_size,
            min_common_tracks=self.get_parameter('min_common_tracks').value,
            keyframe_parallax_px=self.get_parameter('keyframe_parallax_px').value,
            window=self.get_parameter('window_keyframes').value,
            max_relative_std=self.get_parameter('max_relative_std').value,
            refine=self.get_parameter('refine').value,
        ))
        self.rejected_messages = 0
        self.frame_id = ''
        self.camera_info_publisher = self.create_publisher(CameraInfo, 'camera_info', to_rclpy(LATCHED))
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        qos = QosSpec(self.get_parameter('landmarks_reliable').value, False, self.get_parameter('landmarks_queue_depth').value)
        self.create_subscription(PointCloud2, 'landmarks', self._on_landmarks, to_rclpy(qos), raw=True)
        self.create_service(Trigger, 'reset', self._on_reset)
        self.create_timer(self.get_parameter('diagnostics_period_s').value, self._publish_diagnostics)

    def _on_landmarks(self, data: bytes) -> None:
        try:
            observations = observations_from_cloud(deserialize_message(data, PointCloud2))
        except Exception as exc:  # noqa: BLE001 - bad layouts (LayoutError) and undecodable bytes alike are counted
            self.rejected_messages += 1
            self.session.last_reason = f'rejected message: {exc}'
            return
        self.frame_id = observations.frame_id
        if not self.session.add_frame(observations.stamp_ns, observations.ids, observations.pixels):
            return
        calibration = self.session.calibrate()
        if calibration is None:
            self.get_logger().info(f'calibration withheld: {self.session.last_reason}')
            return
        intrinsics = Intrinsics(calibration.fx, calibration.fy, calibration.u0, calibration.v0)
        self.camera_info_publisher.publish(camera_info(BACKEND, observations.stamp_ns, self.frame_id, intrinsics, self.image_size))
        output = self.get_parameter('output_yaml').value
        if output:
            write_camera_yaml(output, self.get_parameter('camera_name').value, intrinsics, self.image_size)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.session.reset()
        response.success, response.message = True, 'self-calibration restarted'
        return response

    def _publish_diagnostics(self) -> None:
        session, calibration = self.session, self.session.last
        if calibration is None:
            level, message = (ERROR if session.frames_seen else WARN), f'no calibration: {session.last_reason}'
        elif session.last_reason:
            level, message = WARN, f'holding the last calibration; latest update withheld: {session.last_reason}'
        else:
            level, message = OK, f'calibrated from {len(session.keyframes)} keyframes'
        values: dict[str, object] = {
            'frames': session.frames_seen, 'keyframes': len(session.keyframes), 'calibrations': session.calibrations,
            'rejected_messages': self.rejected_messages,
        }
        if calibration is not None:
            values.update({f'{k}': f'{getattr(calibration, k):.2f}' for k in ('fx', 'fy', 'u0', 'v0')})
            values.update({f'std_{k}': f'{v:.3f}' for k, v in calibration.std.items()})
            values.update({'residual': f'{calibration.residual:.4g}', 'method': calibration.method,
                           'dropped_pairs': str(calibration.dropped_pairs)})
        self.diagnostics_publisher.publish(
            diagnostic_array(BACKEND, self.get_clock().now().nanoseconds, 'ici_selfcalib: intrinsics', level, message, values),
        )


def main(argv: list[str] | None = None) -> int:
    return run_node(SelfCalibrationNode, 'ici_selfcalib', argv)


if __name__ == '__main__':
    sys.exit(main())
