"""The ``ici_selfcalib`` node: tracked landmarks in, the camera's intrinsics out as CameraInfo.

A thin adapter around :mod:`ici_selfcalib.session`:

* ``source: landmarks`` subscribes ``landmarks`` (sensor_msgs/PointCloud2 id,u,v
  through ici_msgs_shim; tracks are matched by id across frames);
  ``source: image`` subscribes ``image`` (sensor_msgs/Image mono8, rgb8 or bgr8;
  SIFT or ORB features matched with a ratio test between keyframes);
* picks keyframes, recalibrates after each one on a worker thread (so the
  subscription keeps up; keyframes that arrive meanwhile are folded into the
  next run; images are tracked on another, the newest waiting one wins), and
  publishes ``camera_info`` (K, P = [K | 0], zero plumb_bob distortion, width
  and height, the input's frame id; transient-local so late subscribers get the
  latest) only when the estimate is well conditioned and constant intrinsics
  hold; writes it to ``output_yaml`` (camera_calibration_parsers format), and at
  start-up serves the calibration saved there if it matches the image size;
* publishes ``/diagnostics`` (standard deviations, residual, keyframes, why an
  update was withheld, rejected and dropped messages, a failing ``output_yaml``
  as ERROR) and serves ``~/reset`` (std_srvs/Trigger: the lens changed), which
  forgets the keyframes and the image size and publishes an uncalibrated
  CameraInfo (K, R, P all zero, as sensor_msgs defines it) in place of the old one.

As camera_info_manager and camera_calibration do it: ``camera_info_url`` (``file://``,
``${ROS_HOME}``, ``${NAME}``; it replaces ``output_yaml`` when set) is where calibrations are written
and read back; ``~/set_camera_info`` (sensor_msgs/SetCameraInfo) serves and stores a calibration
set from outside; and with ``commit_service`` each accepted calibration is sent to the camera
driver's SetCameraInfo service (diagnostics ``commit``: pending, committed, or why not).
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from sensor_msgs.srv import SetCameraInfo
from std_srvs.srv import Trigger

from ici_geometry import Camera, Distortion, Intrinsics, implausibility
from ici_geometry.errors import InvalidInput
from ici_msgs_shim import LayoutError, RclpyBackend, camera_from_camera_info, camera_info, observations_from_cloud
from ici_msgs_shim.camera_yaml import read_camera, resolve_camera_info_url, write_camera_yaml
from ici_msgs_shim.diagnostics import ERROR, OK, WARN
from ici_msgs_shim.images import image_from_msg
from ici_msgs_shim.lifecycle import ConfiguredNode
from ici_msgs_shim.node_parameters import DiagnosticsTimer, descriptor
from ici_msgs_shim.qos import LATCHED, QosSpec, SubscriptionHealth, overridable, to_rclpy
from ici_msgs_shim.runner import run_node
from ici_selfcalib.session import ImageSession, SessionSettings, TrackSession
from ici_selfcalib.worker import LatestWorker

BACKEND = RclpyBackend()


SESSION_SOURCE = 'calibrated from'  # how a calibration of this session is named while served


class SelfCalibrationNode(ConfiguredNode):
    """Parameters that shape the session (source, image size, keyframe selection, features, QoS) are
    read-only: a change is refused. ``max_relative_std``, ``max_focal_variation``, ``output_yaml``,
    ``camera_name`` and ``diagnostic_updater.period`` apply from the next calibration or diagnostics message.
    The managed variant is :class:`ici_selfcalib.managed.ManagedSelfCalibrationNode`; both run the steps
    below (:mod:`ici_msgs_shim.lifecycle`).
    """

    NODE_NAME = 'ici_selfcalib'

    def _declare_parameters(self) -> None:
        P = ParameterType

        def fixed(name, default, description, kind, **ranges):
            self.declare_parameter(name, default, descriptor(f'{description}; read at start-up', kind, read_only=True, **ranges))

        fixed('source', 'landmarks', "'landmarks' (tracked points) or 'image'", P.PARAMETER_STRING)
        fixed('image_width', 0, 'image width in pixels (required for landmarks)', P.PARAMETER_INTEGER, integer=(0, 100000))
        fixed('image_height', 0, 'image height in pixels (required for landmarks)', P.PARAMETER_INTEGER, integer=(0, 100000))
        fixed('min_common_tracks', 30, 'tracks a keyframe shares with the last', P.PARAMETER_INTEGER, integer=(8, 100000))
        fixed('keyframe_parallax_px', 20.0, 'median track motion for a new keyframe', P.PARAMETER_DOUBLE, floating=(0.0, 10000.0))
        fixed('window_keyframes', 12, 'keyframes kept', P.PARAMETER_INTEGER, integer=(3, 1000))
        fixed('max_tracks_per_frame', 2000, 'landmarks source: tracks kept per frame (a fixed subsample beyond): '
              'memory and time stay bounded', P.PARAMETER_INTEGER, integer=(8, 1000000))
        fixed('refine', True, 'bundle-adjust after the Kruppa stage', P.PARAMETER_BOOL)
        fixed('features', 'sift', "image source: 'sift' or 'orb'", P.PARAMETER_STRING)
        fixed('max_features', 4000, 'image source: features per image', P.PARAMETER_INTEGER, integer=(50, 100000))
        fixed('match_ratio', 0.8, "image source: Lowe's ratio test", P.PARAMETER_DOUBLE, floating=(0.1, 1.0))
        fixed('landmarks_reliable', False, 'reliable landmarks subscription', P.PARAMETER_BOOL)
        fixed('landmarks_queue_depth', 10, 'landmarks queue depth', P.PARAMETER_INTEGER, integer=(1, 10000))
        fixed('image_reliable', True, 'reliable image subscription: a best-effort image above ~0.5 MB is fragmented '
              'and mostly lost between processes (false: sensor-data QoS, for a best-effort camera driver)', P.PARAMETER_BOOL)
        fixed('image_queue_depth', 5, 'image queue depth', P.PARAMETER_INTEGER, integer=(1, 10000))
        self.declare_parameter('camera_name', 'camera', descriptor('camera_name in the YAML', P.PARAMETER_STRING))
        self.declare_parameter('output_yaml', '', descriptor('write each published calibration here', P.PARAMETER_STRING))
        self.declare_parameter('camera_info_url', '', descriptor(
            'where to write (and read back) the calibration, as camera_info_manager resolves it (file://, ${ROS_HOME}, '
            '${NAME}); empty: output_yaml', P.PARAMETER_STRING))
        self.declare_parameter('commit_service', '', descriptor(
            "the camera driver's sensor_msgs/SetCameraInfo service to commit each accepted calibration to, as "
            'camera_calibration does (empty: off)', P.PARAMETER_STRING))
        self.declare_parameter('max_relative_std', 0.05, descriptor(
            'withhold estimates whose focal std / focal or principal-point std / image size exceeds this',
            P.PARAMETER_DOUBLE, floating=(0.0, 1.0)))
        self.declare_parameter('max_focal_variation', 0.02, descriptor(
            'refuse a calibration when per-keyframe focal lengths of a free fit differ by more than this fraction '
            '(and beyond their noise): the camera zooms; 0 refuses any significant change', P.PARAMETER_DOUBLE,
            floating=(0.0, 1.0)))
        DiagnosticsTimer.declare_parameters(self)

    def _configure(self) -> None:
        """Validation, the session, topics, services and diagnostics, then the worker threads (last: nothing
        after them can fail, so a refused configuration leaves no thread behind)."""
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
        self.first_input_s: float | None = None  # monotonic time of the session's first frame
        self.first_calibration_s: float | None = None  # from then to the first calibration served from the data
        self.output_error = ''  # why output_yaml could not be written, until it can
        self.served: tuple[str, Camera] | None = None  # (where from, camera) of the latched camera_info
        self.lock = threading.Lock()  # the session is shared with the workers
        self.closing = False
        self._latest_camera_info: Any = None  # the latched output's latest message (republished on activation)
        self.camera_info_publisher = self.create_output_publisher(CameraInfo, 'camera_info', to_rclpy(LATCHED),
                                                                  qos_overriding_options=overridable())
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.input_health = SubscriptionHealth()  # lost (fragmented best-effort) messages, QoS mismatches
        if self.source == 'landmarks':
            qos = QosSpec(self.get_parameter('landmarks_reliable').value, False, self.get_parameter('landmarks_queue_depth').value)
            self.create_subscription(PointCloud2, 'landmarks', self._on_landmarks, to_rclpy(qos), raw=True,
                                     qos_overriding_options=overridable(),
                                     event_callbacks=self.input_health.event_callbacks())
        else:
            qos = QosSpec(self.get_parameter('image_reliable').value, False, self.get_parameter('image_queue_depth').value)
            self.create_subscription(Image, 'image', self._on_image, to_rclpy(qos), raw=True,
                                     qos_overriding_options=overridable(),
                                     event_callbacks=self.input_health.event_callbacks())
        self.create_service(Trigger, '~/reset', self._on_reset)  # private: /ici_selfcalib/reset, one per node
        # as camera_info_manager serves it: a calibration set from outside is served, and stored, as our own
        self.create_service(SetCameraInfo, '~/set_camera_info', self._on_set_camera_info)
        self._commit_clients: dict[str, Any] = {}
        self.commit_status = 'off'  # the last commit to the driver: off, pending, committed, or why it failed
        self.diagnostics = DiagnosticsTimer(self, self._publish_diagnostics, input_topic=self.source, activity=self.activity)
        self.add_parameter_callbacks(self._validate_parameters, self._apply_parameters)
        if self.image_size is not None:
            self._serve_saved_calibration(self.image_size)
        self.worker = LatestWorker(self._calibrate_once, 'ici_selfcalib_calibration')
        # SIFT on 12 MP takes seconds: images wait here, image_queue_depth of them, the oldest dropped first
        self.tracker = LatestWorker(self._track_image, 'ici_selfcalib_features', self.get_parameter('image_queue_depth').value)

    def _release(self) -> None:
        """Stop the workers: a calibration finishing after this publishes nothing."""
        self.closing = True
        self.tracker.stop()
        self.worker.stop()

    def _forget(self) -> None:
        """The session, its keyframes and the calibration served (the next configure starts afresh)."""
        with self.lock:
            self.session, self.image_size, self.served, self._latest_camera_info = None, None, None, None
            self.first_input_s = self.first_calibration_s = None
        self._commit_clients = {}

    def _activated(self) -> None:
        """Publish the latched camera_info withheld while inactive (e.g. the saved calibration served at configure)."""
        if self._latest_camera_info is not None:
            self.camera_info_publisher.publish(self._latest_camera_info)

    def _publish_camera_info(self, msg: Any) -> None:
        self._latest_camera_info = msg
        self.camera_info_publisher.publish(msg)

    def _validate_parameters(self, parameters: list[Any]) -> SetParametersResult:
        for p in parameters:
            if p.name == 'camera_info_url' and p.value:
                try:
                    resolve_camera_info_url(p.value, self.get_parameter('camera_name').value)
                except InvalidInput as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _calibration_path(self) -> Path | None:
        """Where calibrations are written and read back: camera_info_url if set, else output_yaml, else nowhere."""
        url = self.get_parameter('camera_info_url').value
        if url:
            return resolve_camera_info_url(url, self.get_parameter('camera_name').value)
        output = self.get_parameter('output_yaml').value
        return Path(output) if output else None

    def _apply_parameters(self, parameters: list[Any]) -> None:
        """rclpy has checked types, ranges and read-only flags; camera_name and output_yaml are read when used."""
        self.diagnostics.apply(parameters)
        for p in parameters:
            if p.name in ('max_relative_std', 'max_focal_variation'):
                with self.lock:
                    if self.session is not None:  # the next assessment judges by the new limit
                        self.session.update_settings(**{p.name: p.value})

    def _new_session(self, image_size: tuple[int, int]) -> TrackSession:
        settings = SessionSettings(
            image_size=image_size,
            min_common_tracks=self.get_parameter('min_common_tracks').value,
            keyframe_parallax_px=self.get_parameter('keyframe_parallax_px').value,
            window=self.get_parameter('window_keyframes').value,
            max_relative_std=self.get_parameter('max_relative_std').value,
            refine=self.get_parameter('refine').value,
            max_focal_variation=self.get_parameter('max_focal_variation').value,
            max_tracks_per_frame=self.get_parameter('max_tracks_per_frame').value,
        )
        if self.source == 'landmarks':
            return TrackSession(settings)
        return ImageSession(settings, features=self.get_parameter('features').value,
                            max_features=self.get_parameter('max_features').value,
                            ratio=self.get_parameter('match_ratio').value)

    def _serve_saved_calibration(self, image_size: tuple[int, int]) -> None:
        """At start-up (or the first image): republish the calibration output_yaml holds, if it fits."""
        output = self._calibration_path()
        if output is None or not output.exists():
            return
        try:
            _, saved = read_camera(output)
            intrinsics, size, lens = saved.intrinsics, saved.image_size, saved.distortion
        except InvalidInput as exc:
            self.get_logger().warning(f'not serving the saved calibration: {exc}')
            return
        if size != tuple(image_size):
            self.get_logger().warning(f'not serving {output}: it is for {size[0]}x{size[1]}, the images are '
                                      f'{image_size[0]}x{image_size[1]}')
            return
        self._publish_camera_info(camera_info(BACKEND, self.get_clock().now().nanoseconds, self.frame_id, intrinsics, image_size,
                                              lens))
        self.served = (f'saved in {output}', Camera(intrinsics, lens, size))
        self.get_logger().info(f'serving the calibration saved in {output} until a new one is made')

    def _reject(self, reason: str) -> None:
        self.rejected_messages += 1
        self.get_logger().warn(f'rejected message: {reason}', throttle_duration_sec=5.0)
        if self.session is not None:
            self.session.last_reason = f'rejected message: {reason}'

    def _on_landmarks(self, data: bytes) -> None:
        self.diagnostics.saw_input()
        if not self.activity.admit():  # a managed node while inactive: counted, not processed
            return
        self._started()
        try:
            observations = observations_from_cloud(deserialize_message(data, PointCloud2))
        except Exception as exc:  # noqa: BLE001 - bad layouts (LayoutError) and undecodable bytes alike are counted
            self._reject(str(exc))
            return
        self.diagnostics.camera_frame = observations.frame_id or self.diagnostics.camera_frame
        with self.lock:
            self.frame_id = observations.frame_id
            keyframe = self.session.add_frame(observations.stamp_ns, observations.ids, observations.pixels)
        if keyframe:
            self.worker.request()

    def _on_image(self, data: bytes) -> None:
        """Decode and check on the executor; features are tracked on the tracker thread (newest image wins)."""
        self.diagnostics.saw_input()
        if not self.activity.admit():
            return
        self._started()
        try:
            image = image_from_msg(deserialize_message(data, Image))
        except Exception as exc:  # noqa: BLE001 - bad layouts (ImageLayoutError) and undecodable bytes alike
            self._reject(str(exc))
            return
        self.diagnostics.camera_frame = image.frame_id or self.diagnostics.camera_frame
        with self.lock:
            first = self.session is None
            if first:
                self.image_size = image.size
                self.session = self._new_session(image.size)
            session = self.session
            if image.size != self.image_size:
                reason = f'image is {image.size[0]}x{image.size[1]}, expected {self.image_size[0]}x{self.image_size[1]}'
            else:
                reason = ''
                self.frame_id = image.frame_id
        if first:
            self._serve_saved_calibration(image.size)
        if reason:
            self._reject(reason)
        else:
            self.tracker.submit((image, session, session.generation))

    def _started(self) -> None:
        """The clock of time-to-first-calibration starts at the session's first frame."""
        if self.first_input_s is None:
            self.first_input_s = time.monotonic()

    def _track_image(self, payload) -> None:
        image, session, generation = payload
        try:
            points, descriptors = session.detect_features(image.pixels)  # no lock: seconds on a large image
        except Exception as exc:  # noqa: BLE001 - e.g. an OpenCV error on a pathological image
            self._reject(f'feature tracking failed: {exc}')
            return
        with self.lock:
            if session is not self.session or generation != session.generation:
                return  # reset meanwhile: an image of the old lens
            keyframe = session.add_features(image.stamp_ns, points, descriptors)
        if keyframe:
            self.worker.request()

    def _calibrate_once(self, _payload: object = None) -> None:
        """One calibration from a snapshot of the keyframes (worker thread); publish if trustworthy."""
        with self.lock:
            session = self.session
            if session is None or not session.stamps:
                return  # reset before the worker got here
            frames, stamps, generation = list(session.keyframes), list(session.stamps), session.generation
            stamp_ns, frame_id, served, warm = stamps[-1], self.frame_id, session.last, session.warm
        assessment = session.assess(frames, served, warm=warm, stamps=stamps)
        with self.lock:
            if session is not self.session or generation != session.generation or self.closing:
                return  # reset meanwhile: this calibration belongs to the old lens (or the node is going)
            accepted = session.record(frames, assessment, stamps=stamps)
            withdraw = session.last is None and self.served is not None and self.served[0].startswith(SESSION_SOURCE)
        solved = f'{assessment.solve} solve of {len(frames)} keyframes in {assessment.seconds:.2f} s'
        if accepted is None:
            self.get_logger().info(f'calibration withheld ({solved}): {session.last_reason}')
            if withdraw:  # the session refuted the constancy of what it served: nothing stands now
                self.get_logger().warning(f'calibration withdrawn: {session.last_reason}')
                self._serve_uncalibrated(stamp_ns)
            return
        if self.first_calibration_s is None:
            self.first_calibration_s = time.monotonic() - self.first_input_s
        self.get_logger().info(f'calibrated ({solved}; {time.monotonic() - self.first_input_s:.1f} s after the first '
                               f'frame): fx {accepted.fx:.1f} fy {accepted.fy:.1f} u0 {accepted.u0:.1f} v0 {accepted.v0:.1f}')
        camera = Camera(Intrinsics(accepted.fx, accepted.fy, accepted.u0, accepted.v0),
                        accepted.distortion or Distortion.none(), session.settings.image_size)
        self._serve(camera, stamp_ns, frame_id, f'{SESSION_SOURCE} {len(frames)} keyframes')
        self._commit(camera, stamp_ns, frame_id)

    def _serve(self, camera: Camera, stamp_ns: int, frame_id: str, source: str) -> None:
        """Publish a calibration (latched), remember it, and write it where calibrations are kept."""
        intrinsics, size = camera.intrinsics, camera.image_size
        self._publish_camera_info(camera_info(BACKEND, stamp_ns, frame_id, intrinsics, size, camera.distortion))
        self.served = (source, camera)
        try:
            output = self._calibration_path()
        except InvalidInput as exc:
            self.output_error = str(exc)
            return
        if output is not None:
            by_url = bool(self.get_parameter('camera_info_url').value)
            try:
                if by_url:  # as camera_info_manager: ${ROS_HOME}/camera_info may not exist yet
                    output.parent.mkdir(parents=True, exist_ok=True)
                write_camera_yaml(output, self.get_parameter('camera_name').value, intrinsics, size, camera.distortion)
                self.output_error = ''
            except OSError as exc:
                which = 'camera_info_url' if by_url else 'output_yaml'
                self.output_error = f'cannot write {which} {output}: {exc.strerror or exc}'
                self.get_logger().error(self.output_error)

    def _commit(self, camera: Camera, stamp_ns: int, frame_id: str) -> None:
        """Send an accepted calibration to the driver's set_camera_info (commit_service), as camera_calibration does."""
        service = self.get_parameter('commit_service').value
        if not service:
            return
        client = self._commit_clients.get(service) or self._commit_clients.setdefault(
            service, self.create_client(SetCameraInfo, service))
        if not client.service_is_ready():
            self.commit_status = f'{service} is not available: not committed'
            self.get_logger().warning(self.commit_status, throttle_duration_sec=10.0)
            return
        request = SetCameraInfo.Request()
        request.camera_info = camera_info(BACKEND, stamp_ns, frame_id, camera.intrinsics, camera.image_size, camera.distortion)
        self.commit_status = f'pending on {service}'
        client.call_async(request).add_done_callback(lambda future: self._committed(service, future))

    def _committed(self, service: str, future: Any) -> None:
        try:
            response = future.result()
        except Exception as exc:  # noqa: BLE001 - a failed call is reported, never fatal
            self.commit_status = f'{service} failed: {exc}'
        else:
            self.commit_status = (f'committed to {service}' if response.success
                                  else f'{service} refused it: {response.status_message}')
        (self.get_logger().info if self.commit_status.startswith('committed') else self.get_logger().error)(self.commit_status)

    def _on_set_camera_info(self, request: SetCameraInfo.Request, response: SetCameraInfo.Response) -> SetCameraInfo.Response:
        """Serve a calibration set from outside (a calibration tool, an operator) as camera_info_manager does."""
        try:
            _, frame_id, given = camera_from_camera_info(request.camera_info)
            intrinsics, size = given.intrinsics, given.image_size or (0, 0)
            if intrinsics is None or size[0] <= 0 or size[1] <= 0:
                raise InvalidInput('the CameraInfo must be calibrated (K set) and give the image size')
            if self.image_size is not None and tuple(size) != tuple(self.image_size):
                raise InvalidInput(f'it is for {size[0]}x{size[1]}, the images are {self.image_size[0]}x{self.image_size[1]}')
            if (reason := implausibility(intrinsics, tuple(size))) is not None:
                raise InvalidInput(f'no camera has these intrinsics: {reason}')
        except (InvalidInput, LayoutError) as exc:
            response.success, response.status_message = False, f'not set: {exc}'
            return response
        now = self.get_clock().now().nanoseconds
        self._serve(given, now, frame_id or self.frame_id, 'set by set_camera_info')
        response.success = not self.output_error
        response.status_message = self.output_error or 'served' + (f' and stored in {self._calibration_path()}'
                                                                   if self._calibration_path() else '')
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """The lens changed: forget the keyframes (and for images, their size); serve 'uncalibrated'."""
        with self.lock:
            if self.session is not None:
                self.session.reset()
                if self.source == 'image':  # the next image sets the size: a new lens may come with a new one
                    self.session, self.image_size = None, None
            self.first_input_s = self.first_calibration_s = None  # the new lens's clock starts at its first frame
        self._serve_uncalibrated(self.get_clock().now().nanoseconds)
        response.success, response.message = True, 'self-calibration restarted; camera_info is uncalibrated until a new one'
        return response

    def _serve_uncalibrated(self, stamp_ns: int) -> None:
        """camera_info with K = 0 (camera_info_manager's 'uncalibrated'), latched: the last one no longer stands."""
        with self.lock:
            size = self.image_size or (0, 0)
            self.served = None
        self._publish_camera_info(camera_info(BACKEND, stamp_ns, self.frame_id, None, size))

    def _publish_diagnostics(self) -> None:
        session = self.session
        served = self.served
        values: dict[str, object] = {
            'rejected_messages': self.rejected_messages, 'dropped_images': self.tracker.dropped, 'source': self.source,
            'lost_messages': self.input_health.lost,
            'internal_errors': self.worker.failures + self.tracker.failures,
            'serving': served[0] if served else 'uncalibrated', 'commit': self.commit_status,
        }
        if session is None:
            problem = self.input_health.problem(self.source)
            level, message = (ERROR, problem) if problem else (WARN, 'no image yet')
            self.diagnostics_publisher.publish(self.diagnostics.array(
                BACKEND, self.get_clock().now().nanoseconds, 'intrinsics', level, message, values))
            return
        calibration = session.last
        if (problem := self.input_health.problem(self.source)) is not None:
            level, message = ERROR, problem
        elif self.output_error:
            level, message = ERROR, self.output_error
        elif values['internal_errors']:
            level, message = ERROR, f'{values["internal_errors"]} internal errors (see the log)'
        elif calibration is None and served is not None:
            level, message = OK, f'serving the calibration {served[0]}; recalibrating: {session.last_reason}'
        elif calibration is None:
            level, message = (ERROR if session.frames_seen else WARN), f'no calibration: {session.last_reason}'
        elif session.last_reason:
            since = (f' (unconfirmed by the {session.unconfirmed_windows} windows since)'
                     if session.unconfirmed_windows else '')
            level, message = WARN, f'holding the last calibration{since}; latest update withheld: {session.last_reason}'
        else:
            level, message = OK, f'calibrated from {session.calibrated_keyframes} keyframes'
        values.update({
            'frames': session.frames_seen, 'keyframes': len(session.keyframes), 'calibrations': session.calibrations,
            'calibrated_keyframes': session.calibrated_keyframes, 'calibrating': self.worker.busy,
            'full_solves': session.solves['full'], 'incremental_solves': session.solves['incremental'],
            'last_solve': session.last_solve, 'last_solve_s': f'{session.last_solve_s:.3f}',
            'first_calibration_s': '' if self.first_calibration_s is None else f'{self.first_calibration_s:.2f}',
        })
        if calibration is not None:
            values.update({'calibrated_until_ns': session.calibrated_until_ns,
                           'unconfirmed_windows': session.unconfirmed_windows})
            values.update({f'{k}': f'{getattr(calibration, k):.2f}' for k in ('fx', 'fy', 'u0', 'v0')})
            values.update({f'std_{k}': f'{v:.3f}' for k, v in calibration.std.items()})
            values.update({'residual': f'{calibration.residual:.4g}', 'method': calibration.method,
                           'dropped_pairs': str(calibration.dropped_pairs)})
            lens = calibration.distortion
            values['lens'] = (f'{lens.model} k1 {lens.get("k1"):+.4f} k2 {lens.get("k2"):+.4f}' if lens is not None
                              else 'pinhole (a radial lens was not needed)' if calibration.lens_statistic == calibration.lens_statistic
                              else 'pinhole (not tested)')
        self.diagnostics_publisher.publish(
            self.diagnostics.array(BACKEND, self.get_clock().now().nanoseconds, 'intrinsics', level, message, values),
        )


def main(argv: list[str] | None = None) -> int:
    return run_node(SelfCalibrationNode, 'ici_selfcalib', argv, description=__doc__)


if __name__ == '__main__':
    sys.exit(main())
