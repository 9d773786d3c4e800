"""The localizer's TF output and its robot-base pose, as a localization node of a robot stack gives them.

Parameters (read at start-up):

* ``publish_tf`` (default true): broadcast on /tf. False leaves every transform to others
  (e.g. robot_localization, which then fuses ``base_pose_with_covariance``).
* ``camera_frame`` (default: the landmarks' ``frame_id``): the camera's optical frame.
* ``base_frame`` (default empty): the robot's base. Empty: TF ``map_frame -> camera_frame``.
  Set: the base's pose is the camera's through the fixed mounting, published as
  ``base_pose_with_covariance`` (the covariance carried through the offset) and, on TF,
  ``map -> odom`` when ``odom_frame`` is set and ``odom -> base`` is on /tf (REP 105: the
  localizer corrects odometry's drift and never reparents the base), else ``map -> base``.
* ``camera_in_base`` ([x, y, z, qx, qy, qz, qw], default empty): the camera optical frame's pose
  in ``base_frame``. Empty: looked up on /tf_static and /tf (e.g. robot_state_publisher's
  ``base_link -> camera_link -> camera_optical_frame`` chain), through tf2_ros's buffer on a full
  ROS 2 install and ici's :class:`~ici_geometry.transforms.TransformBuffer` where only the PyPI
  wheels are. The broadcaster is a /tf publisher with tf2_ros's QoS either way (a lifecycle
  publisher in the managed node, silent while inactive).
* ``odom_frame`` (default empty) and ``transform_tolerance_s`` (0.1 s): how far from an image's
  time the odometry may be (interpolated between its messages, never extrapolated further).

A frame whose transforms cannot be formed (no mounting yet, odometry too old) still publishes
the camera's pose; the TF and base pose are withheld and counted with the reason.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ici_geometry.errors import IciError, InvalidInput
from ici_geometry.transforms import Rigid, TransformBuffer, TransformUnavailable, carried_pose_covariance
from ici_msgs_shim.qos import RELIABLE, to_rclpy
from ici_msgs_shim.tf import (
    NO_TF2_MSGS,
    TF_QOS,
    TF_STATIC_LISTEN_QOS,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    tf_message,
    tf_message_class,
    transform_stamped,
    transforms_from_tf_message,
)


class PoseBroadcaster:
    """Publishes each accepted pose's transforms and base pose; :meth:`declare` first declares its parameters."""

    @staticmethod
    def declare(node: Any) -> None:
        """Declare the TF parameters on ``node`` (in its constructor, so overrides and params files reach them)."""
        from rcl_interfaces.msg import ParameterType as P  # noqa: N817
        from rclpy.parameter import Parameter

        from ici_msgs_shim.node_parameters import descriptor

        def fixed(name: str, default: Any, text: str, kind: int, **limits: Any) -> None:
            node.declare_parameter(name, default, descriptor(f'{text}; read at start-up', kind, read_only=True, **limits))

        fixed('publish_tf', True, 'broadcast the pose on /tf', P.PARAMETER_BOOL)
        fixed('camera_frame', '', "the camera optical frame (empty: the landmarks' frame_id)", P.PARAMETER_STRING)
        fixed('base_frame', '', "the robot's base frame (empty: TF map -> camera)", P.PARAMETER_STRING)
        fixed('odom_frame', '', 'the odometry frame: with base_frame, TF map -> odom (REP 105)', P.PARAMETER_STRING)
        fixed('transform_tolerance_s', 0.1, 'how far odometry on /tf may be from an image time', P.PARAMETER_DOUBLE,
              floating=(0.0, 10.0))
        node.declare_parameter('camera_in_base', Parameter.Type.DOUBLE_ARRAY, descriptor(
            "the camera optical frame's pose in base_frame, [x, y, z, qx, qy, qz, qw]; unset: from /tf_static and /tf; "
            'read at start-up', P.PARAMETER_DOUBLE_ARRAY, read_only=True))

    def __init__(self, node: Any, backend: Any, create_publisher: Any = None) -> None:
        """Read and check the parameters (InvalidInput if they contradict each other), create the topics.

        ``create_publisher`` makes the output publishers (default ``node.create_publisher``; a managed
        node passes its lifecycle publishers'). The node owns what is created here and destroys it.
        """
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from rclpy.exceptions import ParameterUninitializedException

        from ici_msgs_shim.qos import overridable

        value = lambda name: node.get_parameter(name).value  # noqa: E731
        self.enabled, self.camera_frame = value('publish_tf'), value('camera_frame')
        self.base_frame, self.odom_frame = value('base_frame'), value('odom_frame')
        self.tolerance_s = value('transform_tolerance_s')
        try:
            mounting = value('camera_in_base')
        except ParameterUninitializedException:  # declared without a default: not given
            mounting = None
        self.camera_in_base = Rigid.from_xyz_quaternion(mounting) if mounting is not None and len(mounting) else None
        if self.camera_in_base is not None and not self.base_frame:
            raise InvalidInput('camera_in_base is set but base_frame is not: the mounting has nothing to attach to')
        if self.odom_frame and not self.base_frame:
            raise InvalidInput('odom_frame needs base_frame: map -> odom is computed through the base')
        if self.base_frame and self.base_frame in (self.odom_frame, self.camera_frame):
            raise InvalidInput(f'base_frame {self.base_frame!r} must differ from odom_frame and camera_frame')

        self.node, self.backend = node, backend
        self.counts = {'tf_published': 0, 'base_poses': 0, 'tf_withheld': 0, 'tf_errors': 0}
        self.last_withheld = ''
        self.tf_type = tf_message_class()
        self.buffer: Any = None  # tf2_ros's buffer on a full ROS 2 install, else ici's (fed below)
        self._broadcast_edges: set[tuple[str, str]] = set()  # ours: heard back on /tf, never taken as input
        output = create_publisher or node.create_publisher
        self.tf_publisher = None
        if self.tf_type is None:
            node.get_logger().warning(NO_TF2_MSGS)
        elif self.enabled:
            self.tf_publisher = output(self.tf_type, TF_TOPIC, to_rclpy(TF_QOS))
        self.base_publisher = None
        if self.base_frame:
            self.base_publisher = output(PoseWithCovarianceStamped, 'base_pose_with_covariance', to_rclpy(RELIABLE),
                                         qos_overriding_options=overridable())
            # the mounting (unless given) and, for map -> odom, the odometry come from TF
            if self.tf_type is not None and (self.camera_in_base is None or (self.odom_frame and self.tf_publisher)):
                self.buffer = Tf2RosBuffer.create(node)
                if self.buffer is None:  # no tf2_ros (the PyPI wheels): listen as tf2_ros.TransformListener does
                    self.buffer = TransformBuffer()
                    node.create_subscription(self.tf_type, TF_TOPIC, self._on_tf, to_rclpy(TF_QOS))
                    node.create_subscription(self.tf_type, TF_STATIC_TOPIC, self._on_tf_static,
                                             to_rclpy(TF_STATIC_LISTEN_QOS))

    # --- listening ---------------------------------------------------------------
    def _on_tf(self, msg: Any) -> None:
        self._store(msg, static=False)

    def _on_tf_static(self, msg: Any) -> None:
        self._store(msg, static=True)

    def _store(self, msg: Any, static: bool) -> None:
        usable, refused = transforms_from_tf_message(msg)
        for item in usable:
            if (item.parent, item.child) in self._broadcast_edges:
                continue
            try:
                self.buffer.set_transform(item.parent, item.child, item.transform, item.stamp_ns, static=static)
            except InvalidInput as exc:
                refused.append(str(exc))
        if refused:
            self.node.get_logger().warning(f'ignoring {len(refused)} transforms on /tf: {refused[0]}',
                                           throttle_duration_sec=10.0)

    # --- publishing --------------------------------------------------------------
    def publish(self, stamp_ns: int, map_frame: str, input_frame: str, R: np.ndarray, t: np.ndarray,  # noqa: N803
                covariance: np.ndarray) -> None:
        """The transforms (and base pose) of a published camera pose ``x_cam = R @ X + t`` in ``map_frame``."""
        camera_frame = self.camera_frame or input_frame
        camera_in_map = Rigid.camera_in_world(R, t)
        if not camera_frame:
            return self._withhold('the landmarks have no frame_id and camera_frame is not set')
        if not self.base_frame:
            return self._broadcast(stamp_ns, map_frame, camera_frame, camera_in_map)
        try:
            if self.camera_in_base is not None:
                camera_in_base = self.camera_in_base
            elif self.buffer is None:
                raise TransformUnavailable('tf2_msgs is not installed, so /tf_static cannot be read: set camera_in_base')
            else:
                camera_in_base = self.buffer.lookup(self.base_frame, camera_frame, None)
        except IciError as exc:
            return self._withhold(f'no mounting of {camera_frame!r} on {self.base_frame!r}: {exc}')
        base_offset = ~camera_in_base  # the base's pose in the camera frame
        base_in_map = camera_in_map @ base_offset
        self._publish_base_pose(stamp_ns, map_frame, base_in_map, carried_pose_covariance(camera_in_map, base_offset, covariance))
        if self.tf_publisher is None:
            return None  # the odometry is only needed for map -> odom
        if not self.odom_frame or self.buffer is None or not self.buffer.can_transform(self.odom_frame, self.base_frame):
            return self._broadcast(stamp_ns, map_frame, self.base_frame, base_in_map)
        try:
            base_in_odom = self.buffer.lookup(self.odom_frame, self.base_frame, stamp_ns, self.tolerance_s)
        except IciError as exc:
            return self._withhold(f'no odometry at the image time: {exc}')
        return self._broadcast(stamp_ns, map_frame, self.odom_frame, base_in_map @ ~base_in_odom)

    def _publish_base_pose(self, stamp_ns: int, map_frame: str, base_in_map: Rigid, covariance: np.ndarray) -> None:
        from ici_msgs_shim.poses import pose_with_covariance_stamped

        map_in_base = ~base_in_map  # ici's world-to-frame (R, t), as pose messages take it
        self.base_publisher.publish(pose_with_covariance_stamped(self.backend, stamp_ns, map_frame, map_in_base.R,
                                                                 map_in_base.t, covariance))
        self.counts['base_poses'] += 1

    def _broadcast(self, stamp_ns: int, parent: str, child: str, child_in_parent: Rigid) -> None:
        if self.tf_publisher is None:
            return
        self._broadcast_edges.add((parent, child))
        self.tf_publisher.publish(tf_message(self.backend, [transform_stamped(self.backend, stamp_ns, parent, child,
                                                                              child_in_parent)]))
        self.counts['tf_published'] += 1

    def _withhold(self, reason: str) -> None:
        self.counts['tf_withheld'] += 1
        self.last_withheld = reason
        self.node.get_logger().warning(f'transforms withheld: {reason}', throttle_duration_sec=10.0)

    def diagnostics(self) -> dict[str, object]:
        """What the TF output does, for the node's diagnostics values."""
        if self.tf_type is None:
            mode = 'off: tf2_msgs is not installed'
        elif not self.enabled:
            mode = 'off (publish_tf false)'
        elif not self.base_frame:
            mode = 'map -> camera'
        elif self.odom_frame and self.buffer is not None and self.buffer.can_transform(self.odom_frame, self.base_frame):
            mode = 'map -> odom'
        else:
            mode = 'map -> base' + (' (no odometry on /tf yet)' if self.odom_frame else '')
        values: dict[str, object] = {'tf': mode, **self.counts}
        if self.last_withheld:
            values['tf_last_withheld'] = self.last_withheld
        return values


class Tf2RosBuffer:
    """tf2_ros's Buffer and TransformListener behind :class:`~ici_geometry.transforms.TransformBuffer`'s lookups.

    On a full ROS 2 install the transforms are read by tf2 itself, as every other node there reads
    them; tf2's lookups interpolate and never extrapolate, and ``tolerance_s`` is applied on top,
    as ici's own buffer does it: an image time just past the newest odometry takes the newest.
    """

    def __init__(self, tf2_ros: Any, node: Any, cache_s: float = 10.0) -> None:
        from rclpy.duration import Duration

        self.tf2_ros = tf2_ros
        self.buffer = tf2_ros.Buffer(cache_time=Duration(seconds=cache_s), node=node)
        self.listener = tf2_ros.TransformListener(self.buffer, node, spin_thread=False)

    @classmethod
    def create(cls, node: Any) -> Tf2RosBuffer | None:
        """The tf2_ros listener on ``node``, or None where tf2_ros is not installed."""
        try:
            import tf2_ros
        except ImportError:
            return None
        return cls(tf2_ros, node)

    def lookup(self, target: str, source: str, stamp_ns: int | None = None, tolerance_s: float = 0.0) -> Rigid:
        from rclpy.time import Time

        from ici_msgs_shim.stamps import stamp_ns_of
        from ici_msgs_shim.tf import rigid_from_transform

        try:
            try:
                found = self.buffer.lookup_transform(target, source, Time() if stamp_ns is None else Time(nanoseconds=stamp_ns))
            except self.tf2_ros.ExtrapolationException:
                if stamp_ns is None:
                    raise
                found = self.buffer.lookup_transform(target, source, Time())  # the newest, if it is near enough
                gap_s = abs(stamp_ns_of(found.header) - stamp_ns) / 1e9
                if gap_s > tolerance_s:
                    raise TransformUnavailable(f'{target!r} -> {source!r}: the newest transform is {gap_s:.3f} s from '
                                               f'the image time (tolerance {tolerance_s:g} s)') from None
        except self.tf2_ros.TransformException as exc:
            raise TransformUnavailable(f'{target!r} -> {source!r}: {exc}') from None
        return rigid_from_transform(found.transform)

    def can_transform(self, target: str, source: str) -> bool:
        from rclpy.time import Time

        return bool(self.buffer.can_transform(target, source, Time()))
