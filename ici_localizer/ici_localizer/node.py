"""The ``ici_localizer`` node: tracked landmark pixels in, camera pose out.

A thin adapter: it declares and validates parameters, converts messages
through :mod:`ici_msgs_shim`, calls :func:`ici_localizer.adaptive.localize_adaptive`
(:func:`~ici_localizer.frames.localize_frame` with the ``intrinsics_mode``) and publishes. Topics (relative, so they remap and namespace as usual):

* subscribes ``landmarks`` (sensor_msgs/PointCloud2 id,u,v; sensor-data QoS, or reliable with
  ``landmarks_reliable`` to process every frame of a replay),
  when no ``map_file`` is set, ``landmark_map`` (PointCloud2 id,x,y,z; latched), and, for
  ``unknown_intrinsics`` 'none' without ``camera_intrinsics``, ``camera_info`` (a calibrated
  CameraInfo; its K is used, the pixels are taken as undistorted);
* publishes ``pose`` (PoseStamped, the camera in ``map_frame``, stamped with the
  image time), ``pose_with_covariance`` (PoseWithCovarianceStamped, REP 103
  order), ``estimated_camera_info`` (CameraInfo of the per-frame intrinsics)
  and ``/diagnostics``;
* broadcasts on ``/tf`` ``map -> camera``, or with ``base_frame`` ``map -> base`` (or ``map -> odom``
  with ``odom_frame``), and publishes ``base_pose_with_covariance`` of the base
  (:mod:`ici_msgs_shim.tf_broadcast`: ``publish_tf``, ``camera_frame``, ``camera_in_base``).

With ``learn_landmarks`` it also adopts landmarks that are not in the map
(:mod:`ici_localizer.learning`, Sec. 5), uses them for later poses, publishes the
map it localizes against (surveyed and learned) on the latched ``~/landmark_map``
(private: ``landmark_map`` is its input), and writes it to ``map_save_path`` on the
``~/save_map`` service (std_srvs/Trigger) and at shutdown.

No input stops it: undecodable messages, layouts that break the contract,
unknown or duplicate ids, NaN pixels and unsolvable frames are counted and
reported in diagnostics, and that frame publishes no pose.
"""

from __future__ import annotations

import sys
import time
import traceback
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from ici_geometry.distortion import COEFFICIENTS, Distortion
from ici_geometry.errors import InvalidInput
from ici_localizer.compiled import compiled_path_enabled, warm_up
from ici_localizer.adaptive import AdaptiveOptions, IntrinsicsTracker, localize_adaptive
from ici_localizer.frames import DISTORTION_OPTIONS, INTRINSICS_MODES, LocalizerSettings, LocalizerStats, rejected
from ici_localizer.intrinsics import OPTIONS
from ici_localizer.learning import LandmarkLearner, LearningOptions, learn_from_frame
from ici_localizer.motion import MOTION_DOF
from ici_msgs_shim import (
    LandmarkMap,
    LayoutError,
    RclpyBackend,
    camera_from_camera_info,
    camera_info,
    landmark_map_from_cloud,
    landmark_map_to_cloud,
    load_landmark_map,
    observations_from_cloud,
    pose_stamped,
    save_landmark_map,
)
from ici_msgs_shim.diagnostics import ERROR, OK, WARN
from ici_msgs_shim.lifecycle import ConfiguredNode
from ici_msgs_shim.markers import frustum_marker, landmark_markers
from ici_msgs_shim.node_parameters import DiagnosticsTimer, descriptor
from ici_msgs_shim.poses import pose_with_covariance_stamped
from ici_msgs_shim.qos import LATCHED, RELIABLE, SENSOR_DATA, QosSpec, SubscriptionHealth, overridable, to_rclpy
from ici_msgs_shim.runner import run_node
from ici_msgs_shim.tf_broadcast import PoseBroadcaster

BACKEND = RclpyBackend()


class LocalizerNode(ConfiguredNode):
    """Every parameter is validated when set; each accepted change takes effect from the next frame.

    ``landmarks_reliable`` and ``landmarks_queue_depth`` shape the subscription
    and are read-only (a change is refused, not ignored). The managed variant is
    :class:`ici_localizer.managed.ManagedLocalizerNode`; both run the steps below
    (:mod:`ici_msgs_shim.lifecycle`).
    """

    NODE_NAME = 'ici_localizer'

    def _declare_parameters(self) -> None:
        P = ParameterType
        self.declare_parameter('map_file', '', descriptor('landmark map YAML; empty: the latched landmark_map topic', P.PARAMETER_STRING))
        self.declare_parameter('map_frame', '', descriptor("frame_id of published poses; empty: the map's own frame_id",
                                                          P.PARAMETER_STRING))
        self.declare_parameter('motion', 'general', descriptor(f'one of {sorted(MOTION_DOF)}', P.PARAMETER_STRING))
        self.declare_parameter('unknown_intrinsics', 'fx fy u0 v0', descriptor(f'one of {list(OPTIONS)}', P.PARAMETER_STRING))
        self.declare_parameter('principal_point', Parameter.Type.DOUBLE_ARRAY,
                               descriptor("[u0, v0] in pixels; required with unknown_intrinsics 'f'", P.PARAMETER_DOUBLE_ARRAY))
        self.declare_parameter('principal_point_std_px', 0.0, descriptor(
            "how far principal_point may be off, px (one std; e.g. 2 % of the width when it is assumed at the image "
            'centre): it widens the pose covariance to first order; 0: exact', P.PARAMETER_DOUBLE, floating=(0.0, 10000.0)))
        self.declare_parameter('camera_intrinsics', Parameter.Type.DOUBLE_ARRAY,
                               descriptor("[fx, fy, u0, v0] in pixels for unknown_intrinsics 'none'; unset: from the "
                                          'camera_info topic', P.PARAMETER_DOUBLE_ARRAY))
        self.declare_parameter('ransac_threshold_px', 0.0, descriptor('RANSAC inlier threshold in pixels; 0 disables RANSAC',
                                                                      P.PARAMETER_DOUBLE, floating=(0.0, 1000.0)))
        self.declare_parameter('min_landmarks', 6, descriptor('frames with fewer known landmarks (or inliers) are rejected',
                                                              P.PARAMETER_INTEGER, integer=(1, 100000)))
        self.declare_parameter('min_inlier_ratio', 0.5, descriptor('frames whose inliers are a smaller fraction of the '
                                                                   'known landmarks are rejected', P.PARAMETER_DOUBLE,
                                                                   floating=(0.0, 1.0)))
        self.declare_parameter('pixel_noise_px', 1.0, descriptor('tracker noise (std per coordinate, px): a fit whose '
                                                                 'residuals it cannot explain (chi-square, p < 0.001) is '
                                                                 'rejected', P.PARAMETER_DOUBLE, floating=(0.01, 100.0)))
        self.declare_parameter('ransac_seed', 0, descriptor('seed of the RANSAC sampler (replays are reproducible); '
                                                            'setting it reseeds', P.PARAMETER_INTEGER, integer=(0, 2**63 - 1)))
        self.declare_parameter('tracking', True, descriptor("with RANSAC, start from the previous frame's pose and sample "
                                                            'only if it does not explain the frame', P.PARAMETER_BOOL))
        self.declare_parameter('planar_height', 0.0, descriptor("camera centre Y for motion 'planar'", P.PARAMETER_DOUBLE))
        self.declare_parameter('distortion', 'auto', descriptor(
            f'how the lens is modelled, one of {list(DISTORTION_OPTIONS)}: auto holds a known lens (the distortion_* '
            'parameters, or a calibrated camera_info with D) at its focal length, and otherwise estimates k1, k2 on '
            'frames whose pixels refute a pinhole; none refuses those frames; known holds the lens; estimate fits k1, k2 '
            'on every frame', P.PARAMETER_STRING))
        self.declare_parameter('intrinsics_mode', 'adaptive', descriptor(
            f'how the intrinsics are carried between frames, one of {list(INTRINSICS_MODES)}: per_frame solves them '
            'afresh every frame; adaptive fuses the frames of a lens that holds still, drifts or zooms steadily into '
            'a prior for each frame (MAP) and falls back to per_frame the frame a change is detected; fixed never '
            'falls back. A calibrated camera_info joins the estimate when the frames agree with it. Changing it '
            'restarts the estimate', P.PARAMETER_STRING))
        self.declare_parameter('camera_info_focal_std', 0.01, descriptor(
            "a calibrated camera_info's focal-length std, relative, as a prior in adaptive mode", P.PARAMETER_DOUBLE,
            floating=(1e-6, 1.0)))
        self.declare_parameter('camera_info_principal_std_px', 3.0, descriptor(
            "its principal point's std (px)", P.PARAMETER_DOUBLE, floating=(1e-3, 1e4)))
        self.declare_parameter('distortion_model', 'plumb_bob', descriptor(
            f'model of distortion_coefficients: one of {sorted(COEFFICIENTS)}', P.PARAMETER_STRING))
        self.declare_parameter('distortion_coefficients', Parameter.Type.DOUBLE_ARRAY, descriptor(
            "the lens's D in CameraInfo order (plumb_bob: k1 k2 p1 p2 k3); unset: from a calibrated camera_info, "
            'whose K gives the focal length it holds at (for these parameters: camera_intrinsics, if set)',
            P.PARAMETER_DOUBLE_ARRAY))
        self.declare_parameter('image_width', 0, descriptor('for estimated_camera_info (0: unknown)', P.PARAMETER_INTEGER,
                                                            integer=(0, 100000)))
        self.declare_parameter('image_height', 0, descriptor('for estimated_camera_info (0: unknown)', P.PARAMETER_INTEGER,
                                                             integer=(0, 100000)))
        self.declare_parameter(
            'landmarks_reliable', False,
            descriptor('subscribe reliably (every frame, e.g. replaying a bag for evaluation) instead of with '
                       'sensor-data QoS (latest frames, best effort); read at start-up', P.PARAMETER_BOOL, read_only=True),
        )
        self.declare_parameter('landmarks_queue_depth', 5, descriptor('landmarks subscription queue depth; read at start-up',
                                                                      P.PARAMETER_INTEGER, read_only=True, integer=(1, 10000)))
        self.declare_parameter('publish_markers', True, descriptor(
            'publish ~/landmark_markers (the map: surveyed and learned) and ~/camera_marker (the frustum) for RViz',
            P.PARAMETER_BOOL))
        self._declare_learning_parameters()
        PoseBroadcaster.declare(self)
        DiagnosticsTimer.declare_parameters(self)

    def _configure(self) -> None:
        """Settings, the map, the kernels, then the topics, services, diagnostics and parameter callbacks."""
        self.stats = LocalizerStats()
        self._camera_info_intrinsics: tuple[float, float, float, float] | None = None  # latest calibrated camera_info
        self._camera_info_lens: Distortion | None = None  # its D, unless zero
        self._calibrations: dict[str, int] = {}  # calibrated camera_infos by what the running estimate did with them
        self._rng = np.random.default_rng(self.get_parameter('ransac_seed').value)
        self.settings = self._settings_from({}, complete=True)  # a start-up combination must be usable
        if (note := self.settings.ignored()) is not None:
            self.get_logger().warning(note)
        self._file_map: LandmarkMap | None = None
        self._topic_map: LandmarkMap | None = None  # kept even while a file is used: clearing map_file falls back to it
        self._load_map_file(self.get_parameter('map_file').value)
        self._prior = None  # the previous frame's pose while frames keep being posed (tracking)
        self._intrinsics = IntrinsicsTracker(AdaptiveOptions(mode=self.settings.intrinsics_mode))
        self._compile_kernels()

        output = self.create_output_publisher  # silent while a managed node is inactive
        self.pose_publisher = output(PoseStamped, 'pose', to_rclpy(RELIABLE), qos_overriding_options=overridable())
        self.covariance_publisher = output(PoseWithCovarianceStamped, 'pose_with_covariance', to_rclpy(RELIABLE),
                                           qos_overriding_options=overridable())
        self.camera_info_publisher = output(CameraInfo, 'estimated_camera_info', to_rclpy(RELIABLE),
                                            qos_overriding_options=overridable())
        self.diagnostics_publisher = self.create_publisher(DiagnosticArray, '/diagnostics', 10)  # also while inactive
        self.landmark_markers_publisher = output(MarkerArray, '~/landmark_markers', to_rclpy(LATCHED))
        self.camera_marker_publisher = output(Marker, '~/camera_marker', to_rclpy(RELIABLE))
        self.transforms = PoseBroadcaster(self, BACKEND, output)  # /tf, base_pose_with_covariance
        self._markers_for: LandmarkMap | None = None  # the map the latched markers show
        # raw: decode inside the callback, so a payload that is not a PointCloud2 is a counted rejection
        landmarks_qos = QosSpec(
            reliable=self.get_parameter('landmarks_reliable').value, transient_local=False,
            depth=self.get_parameter('landmarks_queue_depth').value,
        )
        self.landmarks_health = SubscriptionHealth()  # lost (fragmented best-effort) frames, QoS mismatches
        self.create_subscription(PointCloud2, 'landmarks', self._on_landmarks_with_info, to_rclpy(landmarks_qos),
                                 qos_overriding_options=overridable(),
                                 raw=True, event_callbacks=self.landmarks_health.event_callbacks())
        self.create_subscription(PointCloud2, 'landmark_map', self._on_map, to_rclpy(LATCHED), raw=True)
        # best effort matches any camera driver's publisher; only used with unknown_intrinsics 'none'
        self.create_subscription(CameraInfo, 'camera_info', self._on_camera_info, to_rclpy(SENSOR_DATA), raw=True)
        self._last_estimate = None
        self._start_learning()
        self.diagnostics = DiagnosticsTimer(self, self._publish_diagnostics, input_topic='landmarks', activity=self.activity,
                                            camera_frame=self.transforms.camera_frame)
        self.add_parameter_callbacks(self._validate_parameters, self._apply_parameters)

    def _release(self) -> None:
        """Save the learned map to map_save_path (at shutdown, and when a managed node is cleaned up); stop the
        learning worker."""
        if self.get_parameter('learn_landmarks').value and self.get_parameter('map_save_path').value:
            self._save_map()
        if getattr(self, '_learning_worker', None) is not None:
            self._learning_worker.shutdown(wait=False, cancel_futures=True)
            self._learning_worker = None

    def _forget(self) -> None:
        """The maps, the learner and the tracked pose (the next configure starts afresh)."""
        self._file_map = self._topic_map = self._learned_map = self._learned_from = None
        self.learner, self._prior, self._last_estimate, self._markers_for = None, None, None, None
        self._intrinsics = IntrinsicsTracker(AdaptiveOptions(mode=self.settings.intrinsics_mode))

    # --- learning landmarks (Sec. 5) ----------------------------------------------
    def _declare_learning_parameters(self) -> None:
        P, defaults = ParameterType, LearningOptions()  # noqa: N806
        learning = {  # name: (default, description, kind, range); all read at start-up
            'learn_landmarks': (False, 'adopt landmarks that are not in the map (triangulated from localized frames)',
                                P.PARAMETER_BOOL, None),
            'learn_max_sigma_m': (defaults.max_sigma_m, ('a landmark is used once the largest 1-sigma axis of its covariance '
                                                         "(with its window's shared error) is at most this"),
                                  P.PARAMETER_DOUBLE, (1e-6, 1e3)),
            'learn_min_views': (defaults.min_views, 'keyframes a new landmark must be seen from', P.PARAMETER_INTEGER, (2, 1000)),
            'learn_min_parallax_deg': (defaults.min_parallax_deg, 'smallest angle between two rays of a new landmark',
                                       P.PARAMETER_DOUBLE, (0.0, 89.0)),
            'learn_window': (defaults.window, 'keyframes adjusted together', P.PARAMETER_INTEGER, (3, 1000)),
            'learn_keyframe_distance_m': (defaults.keyframe_distance_m, 'camera motion that makes a localized frame a keyframe',
                                          P.PARAMETER_DOUBLE, (1e-6, 1e6)),
            'map_save_path': ('', 'where save_map and shutdown write the map (surveyed and learned); empty: not written',
                              P.PARAMETER_STRING, None),
            'learn_in_background': (False, ('adjust the keyframe windows in a worker thread, off the frame path (a live '
                                            'camera at a high rate: an adjustment takes tens of ms); false: inline, so a '
                                            'replay learns the same every time. What a window learns then arrives a few '
                                            'frames later, which a camera moving fast past the map may not survive'),
                                    P.PARAMETER_BOOL, None),
        }
        for name, (default, text, kind, bounds) in learning.items():
            limits = ({'integer': bounds} if kind == P.PARAMETER_INTEGER else {'floating': bounds}) if bounds else {}
            self.declare_parameter(name, default, descriptor(f'{text}; read at start-up', kind, read_only=True, **limits))

    def _start_learning(self) -> None:
        self.learner: LandmarkLearner | None = None
        self._learned_map: LandmarkMap | None = None  # the surveyed map with the learned landmarks, rebuilt on change
        self._learned_from: LandmarkMap | None = None  # the surveyed map the learner's landmarks belong to
        self._learning_worker: ThreadPoolExecutor | None = None
        if not self.get_parameter('learn_landmarks').value:
            return
        value = self.get_parameter
        if value('learn_in_background').value:
            # a thread: a process would need the node's main module importable again (spawn; fork is unsafe
            # beside the DDS threads). It shares the GIL, but the frames no longer wait for a whole adjustment.
            self._learning_worker = ThreadPoolExecutor(1, thread_name_prefix='ici_learning')
        self._learning_options = LearningOptions(
            min_views=value('learn_min_views').value, min_parallax_deg=value('learn_min_parallax_deg').value,
            max_sigma_m=value('learn_max_sigma_m').value, window=value('learn_window').value,
            keyframe_distance_m=value('learn_keyframe_distance_m').value, pixel_noise_px=self.settings.pixel_noise_px,
        ).validate()
        self.learned_map_publisher = self.create_output_publisher(PointCloud2, '~/landmark_map', to_rclpy(LATCHED))
        self.create_service(Trigger, '~/save_map', self._on_save_map)
        self.get_logger().info('learning landmarks that are not in the map'
                               + (f'; the map is saved to {value("map_save_path").value}' if value('map_save_path').value else ''))

    def _map_for_frame(self) -> LandmarkMap | None:
        """The map a frame is localized against: the surveyed one, with the learned landmarks if learning."""
        surveyed = self.landmark_map
        if self.learner is None and self.get_parameter('learn_landmarks').value and surveyed is not None:
            self.learner = LandmarkLearner(self._learning_options, executor=self._learning_worker)
        if self.learner is None or surveyed is None:
            return surveyed
        if surveyed is not self._learned_from:  # a new survey: landmarks learned against another are meaningless
            if self._learned_from is not None:
                self.get_logger().warning(f'the landmark map changed: forgetting {len(self.learner.learned)} learned landmarks')
            self.learner, self._learned_from, self._learned_map = (
                LandmarkLearner(self._learning_options, executor=self._learning_worker), surveyed, surveyed)
        return self._learned_map

    def _learn_from(self, observations, estimate, landmark_map: LandmarkMap) -> Any:
        """Feed a published frame to the learner; the estimate with the learned landmarks' shared error."""
        surveyed = self._learned_from
        finite = np.all(np.isfinite(observations.pixels), axis=1)
        ids, pixels = observations.ids[finite], observations.pixels[finite]
        estimate = learn_from_frame(self.learner, estimate, ids, pixels, landmark_map, surveyed, self._intrinsics.segment)
        if self.learner.changed:
            self._learned_map = self.learner.landmark_map(surveyed)
            self.learned_map_publisher.publish(landmark_map_to_cloud(BACKEND, self._learned_map, observations.stamp_ns))
            self.learner.changed = False
        return estimate

    def _on_save_map(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._save_map()
        return response

    def _save_map(self) -> tuple[bool, str]:
        path = self.get_parameter('map_save_path').value
        if not path:
            return False, 'map_save_path is not set'
        if self._learned_from is not None and self.learner is not None:
            self.learner.collect(wait=True)  # a window the worker is adjusting belongs in the saved map
            ids = self.learner.positions()[0]
            saved = self.learner.landmark_map(self._learned_from)
        elif self.landmark_map is not None:  # no frame yet: the survey as it is
            ids, saved = (), self.landmark_map
        else:
            return False, 'no landmark map yet'
        try:
            save_landmark_map(saved, path)
        except OSError as exc:
            self.get_logger().error(f'cannot save the map to {path}: {exc}')
            return False, f'cannot write {path}: {exc}'
        message = f'saved {len(saved)} landmarks ({len(ids)} learned) to {path}'
        self.get_logger().info(message)
        return True, message

    def _compile_kernels(self) -> None:
        """Compile or load the numba kernels before subscribing, so the first frame is not seconds late."""
        if not compiled_path_enabled():
            self.get_logger().info('poses are solved by the Python path (ICI_COMPILED=0, or numba is not installed)')
            return
        self.get_logger().info(f'compiled kernels ready in {sum(warm_up().values()):.2f} s')

    @property
    def landmark_map(self) -> LandmarkMap | None:
        """The map in use: the file's if ``map_file`` is set, else the latest on ``landmark_map``."""
        return self._file_map if self.get_parameter('map_file').value else self._topic_map

    # --- parameters -------------------------------------------------------------
    def _value(self, name: str, overrides: dict[str, Any]) -> Any:
        if name in overrides:
            return overrides[name]
        try:
            return self.get_parameter(name).value
        except ParameterUninitializedException:
            return None

    def _settings_from(self, overrides: dict[str, Any], complete: bool = False) -> LocalizerSettings:
        """The settings these parameter values give; InvalidInput if one is invalid.

        ``complete=False`` (a change at run time) accepts ``unknown_intrinsics`` 'f' before its
        ``principal_point``, or the reverse, as ``ros2 param set`` sets one at a time; frames are
        rejected with the reason until the combination is usable.
        """
        principal_point = self._value('principal_point', overrides)
        if principal_point is not None and len(principal_point) == 0:
            principal_point = None
        given = self._value('camera_intrinsics', overrides)
        given = tuple(float(c) for c in given) if given is not None and len(given) > 0 else None
        known = given or self._camera_info_intrinsics
        coefficients = self._value('distortion_coefficients', overrides)
        if coefficients is not None and len(coefficients) > 0:
            lens, lens_focal = Distortion(self._value('distortion_model', overrides), tuple(coefficients)), None
            lens_focal = given[0] if given else None
        else:
            lens, lens_focal = self._camera_info_lens, (self._camera_info_intrinsics or (None,))[0]
        threshold = float(self._value('ransac_threshold_px', overrides))
        width, height = int(self._value('image_width', overrides)), int(self._value('image_height', overrides))
        return LocalizerSettings(
            motion=self._value('motion', overrides),
            unknown_intrinsics=self._value('unknown_intrinsics', overrides),
            principal_point=tuple(float(c) for c in principal_point) if principal_point is not None else None,
            principal_point_std_px=float(self._value('principal_point_std_px', overrides)),
            known_intrinsics=known,
            ransac_threshold_px=threshold if threshold > 0 else None,
            min_landmarks=int(self._value('min_landmarks', overrides)),
            planar_height=float(self._value('planar_height', overrides)),
            min_inlier_ratio=float(self._value('min_inlier_ratio', overrides)),
            pixel_noise_px=float(self._value('pixel_noise_px', overrides)),
            image_size=(width, height) if width > 0 and height > 0 else None,
            tracking=bool(self._value('tracking', overrides)),
            distortion=self._value('distortion', overrides), lens=lens, lens_focal_px=lens_focal,
            intrinsics_mode=self._value('intrinsics_mode', overrides),
        ).validate(complete=complete)

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Refuse a change the node could not apply; rclpy has checked types, ranges and read-only flags."""
        overrides = {p.name: p.value for p in parameters}
        try:
            settings = self._settings_from(overrides)
            if overrides.get('map_file'):
                self._usable_map(load_landmark_map(overrides['map_file']), overrides['map_file'], settings)
        except InvalidInput as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _usable_map(self, landmark_map: LandmarkMap, source: str, settings: LocalizerSettings) -> LandmarkMap:
        if len(landmark_map) < settings.min_landmarks:
            raise InvalidInput(f'{source}: the map has {len(landmark_map)} landmarks, fewer than min_landmarks '
                               f'({settings.min_landmarks}): no frame could be localized')
        return landmark_map

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        self.settings = self._settings_from({})
        if self.settings.intrinsics_mode != self._intrinsics.options.mode:  # a new mode starts a new estimate
            self._intrinsics = IntrinsicsTracker(AdaptiveOptions(mode=self.settings.intrinsics_mode))
        self.diagnostics.apply(parameters)
        for p in parameters:
            if p.name == 'map_file':
                self._load_map_file(p.value)
            elif p.name == 'ransac_seed':  # the sampler restarts: frames after this replay like a fresh start
                self._rng = np.random.default_rng(p.value)
                self._prior = None

    def _load_map_file(self, path: str) -> None:
        if not path:
            self._file_map = None
            source = f'the landmark_map topic ({len(self._topic_map)} landmarks)' if self._topic_map else 'the landmark_map topic'
            self.get_logger().info(f'no map_file: using {source}')
            return
        # validated before a change; at start-up a bad file fails here
        self._file_map = self._usable_map(load_landmark_map(path), path, self.settings)
        self.get_logger().info(f'loaded {len(self._file_map)} landmarks from {path} (frame {self._file_map.frame_id!r})')

    # --- callbacks -------------------------------------------------------------
    def _on_map(self, data: bytes) -> None:
        try:
            self._topic_map = self._usable_map(landmark_map_from_cloud(deserialize_message(data, PointCloud2)),
                                               'landmark_map', self.settings)
        except Exception as exc:  # noqa: BLE001 - any bad map message is reported, never fatal
            self.get_logger().warning(f'ignoring landmark_map: {exc}')

    def _on_camera_info(self, data: bytes) -> None:
        """The camera's calibration: K for unknown_intrinsics 'none' (unless camera_intrinsics is set), and
        the lens, D with its model, for distortion auto and known (unless distortion_coefficients is set).

        A D of zeros is not taken as a known ideal lens: drivers send it for rectified images and when
        they know nothing; auto then tests each frame as without it.
        """
        try:
            _, _, camera = camera_from_camera_info(deserialize_message(data, CameraInfo))
            intrinsics = camera.intrinsics
            if abs(intrinsics.skew) > 1e-9 * intrinsics.fx:
                raise InvalidInput(f'K has skew {intrinsics.skew:g}: this version models zero skew')
        except Exception as exc:  # noqa: BLE001 - an uncalibrated or malformed CameraInfo is reported, never fatal
            if self.settings.unknown_intrinsics == 'none' or self.settings.distortion == 'known':
                self.get_logger().warning(f'ignoring camera_info: {exc}', throttle_duration_sec=10.0)
            return
        known = (intrinsics.fx, intrinsics.fy, intrinsics.u0, intrinsics.v0)
        lens = None if camera.distortion.is_identity else camera.distortion
        if known == self._camera_info_intrinsics and lens == self._camera_info_lens:
            return
        previous = self._camera_info_intrinsics, self._camera_info_lens
        self._camera_info_intrinsics, self._camera_info_lens = known, lens
        if self.settings.unknown_intrinsics == 'fx fy u0 v0' and np.all(np.isfinite(known)) and min(known[:2]) > 0:
            focal = self.get_parameter('camera_info_focal_std').value
            centre = self.get_parameter('camera_info_principal_std_px').value
            covariance = np.diag([(focal * known[0]) ** 2, (focal * known[1]) ** 2, centre**2, centre**2])
            outcome = self._intrinsics.absorb_calibration(np.array(known), covariance)
            self._calibrations[outcome] = self._calibrations.get(outcome, 0) + 1
            if outcome == 'refuted':
                self.get_logger().warning(f'camera_info K {known} disagrees with what the frames say now (a zoom, a '
                                          'focus change or a stale calibration): not used as a prior')
        try:  # the settings' own check (finite, positive focal lengths) decides whether this K is usable
            self.settings = self._settings_from({})
        except InvalidInput as exc:
            self._camera_info_intrinsics, self._camera_info_lens = previous
            if self.settings.unknown_intrinsics == 'none':
                self.get_logger().warning(f'ignoring camera_info: {exc}', throttle_duration_sec=10.0)

    def _on_landmarks_with_info(self, data: bytes, info: dict) -> None:
        """The subscription's callback: sequence gaps count skipped frames, the source time gives latency.

        The map and camera_info are taken in any state; frames only while active (else counted as dropped).
        """
        self.landmarks_health.saw(info)
        self.diagnostics.saw_input()
        if self.activity.admit():
            self._on_landmarks(data, info.get('source_timestamp'))

    def _on_landmarks(self, data: bytes, source_ns: int | None = None) -> None:
        try:
            msg = deserialize_message(data, PointCloud2)
        except Exception as exc:  # noqa: BLE001 - a corrupt payload must not stop the node
            self.stats.record(rejected('layout', f'undecodable PointCloud2: {exc}'))
            return
        try:
            observations = observations_from_cloud(msg)
        except LayoutError as exc:
            self.stats.record(rejected('layout', str(exc)))
            return
        self.diagnostics.camera_frame = self.transforms.camera_frame or observations.frame_id or self.diagnostics.camera_frame
        landmark_map = self._map_for_frame()  # one map for the whole frame, whatever a parameter change does meanwhile
        try:
            outcome = localize_adaptive(observations.ids, observations.pixels, landmark_map, self.settings,
                                        self._intrinsics, self._rng, prior=self._prior, stamp_ns=observations.stamp_ns)
        except Exception as exc:  # noqa: BLE001 - a bug: logged with its traceback and counted, never a pose
            self.get_logger().error(f'internal error on the frame at {observations.stamp_ns} ns:\n{traceback.format_exc()}')
            outcome = rejected('internal_error', f'internal error: {type(exc).__name__}: {exc}')
        estimate = outcome.estimate
        if estimate is not None and self.learner is not None:
            try:
                estimate = self._learn_from(observations, estimate, landmark_map)
            except Exception:  # noqa: BLE001 - a bug in learning must not cost the pose: logged, learning goes on
                self.get_logger().error(f'internal error while learning landmarks:\n{traceback.format_exc()}')
                self.stats.learning_errors += 1
        elif estimate is None and self.learner is not None:
            self.learner.lost()  # a frame without a pose: the next keyframe starts a new window
        self._prior = estimate  # None after a rejected frame: the next one samples afresh
        if estimate is not None:
            self._publish(observations, estimate, landmark_map)
        else:
            self.get_logger().debug(f'frame at {observations.stamp_ns} ns rejected: {outcome.reason}')
        # from the tracker's publish to our outputs: transport, queueing and solving (one machine's clock)
        latency = (time.time_ns() - source_ns) / 1e9 if source_ns else float('nan')
        self.stats.record(outcome, latency_s=latency)

    def _publish(self, observations, estimate, landmark_map: LandmarkMap) -> None:
        # the pose is in the map's coordinates: its frame, unless map_frame names another on purpose
        stamp, frame = observations.stamp_ns, self.get_parameter('map_frame').value or landmark_map.frame_id
        self.pose_publisher.publish(pose_stamped(BACKEND, stamp, frame, estimate.R, estimate.t))
        self.covariance_publisher.publish(
            pose_with_covariance_stamped(BACKEND, stamp, frame, estimate.R, estimate.t, estimate.covariance),
        )
        try:
            self.transforms.publish(stamp, frame, observations.frame_id, estimate.R, estimate.t, estimate.covariance)
        except Exception:  # noqa: BLE001 - a bug in the TF output must not cost the pose: logged and counted
            self.get_logger().error(f'internal error publishing the transforms:\n{traceback.format_exc()}')
            self.transforms.counts['tf_errors'] += 1
        size = (self.get_parameter('image_width').value, self.get_parameter('image_height').value)
        self.camera_info_publisher.publish(camera_info(BACKEND, stamp, observations.frame_id, estimate.intrinsics, size,
                                                       estimate.distortion))
        self._last_estimate = estimate
        if self.get_parameter('publish_markers').value:
            self._publish_markers(stamp, frame, observations, estimate, landmark_map, size)

    def _publish_markers(self, stamp: int, frame: str, observations, estimate, landmark_map: LandmarkMap, size) -> None:
        """The map's markers when it changed (latched), and the frustum of this pose."""
        if landmark_map is not self._markers_for:
            self.landmark_markers_publisher.publish(landmark_markers(stamp, landmark_map))
            self._markers_for = landmark_map
        _, points = landmark_map.lookup(observations.ids)
        depths = points @ estimate.R[2] + estimate.t[2]
        depth = 0.25 * float(np.median(depths[depths > 0])) if np.any(depths > 0) else 1.0
        if size[0] <= 0 or size[1] <= 0:  # unknown image size: the one the principal point centres
            size = (round(2 * estimate.u0 + 1), round(2 * estimate.v0 + 1))
        self.camera_marker_publisher.publish(frustum_marker(stamp, frame, estimate.R, estimate.t, estimate.camera, size, depth))

    def _publish_diagnostics(self) -> None:
        """The state now (the last ``stats.window_s`` seconds of frames), then totals since start-up."""
        stats, estimate, recent = self.stats, self._last_estimate, self.stats.window()
        rejected = sum(recent.rejected.values())
        if self.landmark_map is None:
            level, message = ERROR, 'no landmark map'
        elif (problem := self.landmarks_health.problem('landmarks')) is not None:
            level, message = ERROR, problem
        elif (problem := self.settings.incomplete()) is not None:
            level, message = ERROR, f'settings: {problem}'
        elif recent.rejected['internal_error']:
            level, message = ERROR, f'{recent.rejected["internal_error"]} recent frames hit an internal error (see the log)'
        elif recent.frames == 0:
            level, message = (WARN, f'no landmark frames in the last {recent.seconds:g} s') if stats.frames else (OK, 'waiting for landmark frames')
        elif recent.poses == 0:
            level, message = ERROR, f'no pose in the last {recent.frames} frames: {recent.last_reason}'
        elif rejected:
            level, message = WARN, f'{rejected} of the last {recent.frames} frames rejected; last: {recent.last_reason}'
        else:
            level, message = OK, f'{recent.poses} poses in the last {recent.seconds:g} s'
        values: dict[str, object] = {
            'recent_frames': recent.frames, 'recent_poses': recent.poses, 'recent_rate_hz': f'{recent.rate_hz:.1f}',
            'frames': stats.frames, 'poses': stats.poses, 'unknown_ids': stats.unknown_ids,
            'non_finite_pixels': stats.non_finite_pixels, 'map_landmarks': len(self.landmark_map or ()),
            'lost_messages': self.landmarks_health.lost, 'skipped_frames': self.landmarks_health.skipped,
            'recent_latency_p50_ms': f'{recent.latency_ms(50):.1f}', 'recent_latency_p99_ms': f'{recent.latency_ms(99):.1f}',
            'map_frame': self.get_parameter('map_frame').value or (self.landmark_map.frame_id if self.landmark_map else ''),
        }
        if (note := self.settings.ignored()) is not None:
            values['settings_note'] = note
        values.update(self.transforms.diagnostics())
        if self.learner is not None:
            values.update({'mapped_landmarks': len(self._learned_from or ()), 'learned_landmarks': len(self.learner.learned),
                           'candidate_landmarks': self.learner.candidates, 'learning_errors': self.stats.learning_errors})
            values.update({f'learning_{k}': v for k, v in sorted(self.learner.counts.items())})
        values.update({f'rejected_{k}': v for k, v in sorted(stats.rejected.items())})
        values['lens'] = self._lens_summary(estimate)
        tracker = self._intrinsics
        values.update({'intrinsics_mode': tracker.options.mode, 'intrinsics_state': tracker.state_name,
                       'intrinsics_changes': tracker.changes, 'intrinsics_fused_frames': tracker.fused,
                       'intrinsics_zoom_rate': f'{tracker.rate:+.4f}', 'intrinsics_unfused_frames': tracker.unfused})
        if tracker.last_change_ns is not None:
            values['intrinsics_last_change_ns'] = tracker.last_change_ns
            values['intrinsics_recent_changes_ns'] = ','.join(str(stamp) for stamp in tracker.change_stamps)
        values.update({f'intrinsics_calibrations_{k}': v for k, v in sorted(self._calibrations.items())})
        if estimate is not None:
            values.update({
                'last_inliers': int(estimate.inliers.sum()), 'last_rms_px': f'{estimate.rms_px:.3f}',
                'last_fx': f'{estimate.fx:.2f}', 'last_fy': f'{estimate.fy:.2f}',
                # RANSAC samples the last pose took (0: the previous pose held)
                'last_ransac_samples': estimate.ransac.iterations if estimate.ransac is not None else 'no RANSAC',
            })
        self.diagnostics_publisher.publish(
            self.diagnostics.array(BACKEND, self.get_clock().now().nanoseconds, 'pose', level, message, values),
        )


    def _lens_summary(self, estimate) -> str:
        """How the last frame's lens was modelled, for diagnostics."""
        mode = self.settings.distortion
        if estimate is None or estimate.distortion is None:
            return f'{mode}: pinhole'
        lens = estimate.distortion
        values = ' '.join(f'{n} {lens.get(n):+.4f}' for n in lens.names if lens.get(n))
        how = 'estimated' if estimate.free_distortion else 'held'
        return f'{mode}: {lens.model} {how} ({values or "zero"})'


def main(argv: list[str] | None = None) -> int:
    return run_node(LocalizerNode, 'ici_localizer', argv, description=__doc__)


if __name__ == '__main__':
    sys.exit(main())
