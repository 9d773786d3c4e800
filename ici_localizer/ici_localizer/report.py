"""``ici-pose-report``: compare published poses and intrinsics with a bag's ground truth, live.

Subscribes to the localizer's ``pose`` and ``estimated_camera_info`` and to
``ground_truth/pose`` and ``ground_truth/camera_info`` (as replayed from an
ici bag), pairs them by stamp, and when the topics go quiet prints one line:
frames with ground truth, poses received, rotation error median / max (deg),
camera-centre error median / max (% of the distance to the map's landmarks,
or in map units without a map), and focal error median (%).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ici_geometry import rotation_angle_deg
from ici_geometry.errors import InvalidInput
from ici_msgs_shim.runner import parse_command_line, report_failure, ros_graph


@dataclass
class PoseComparison:
    """Pairs estimates with ground truth by stamp (ROS-free; fed by the CLI's callbacks)."""

    scene_center: NDArray[np.float64] | None = None
    truth: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    estimates: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    true_focal: dict[int, float] = field(default_factory=dict)
    estimated_focal: dict[int, float] = field(default_factory=dict)
    true_intrinsics: list = field(default_factory=list)  # per-frame ground truth (Intrinsics)
    calibrated: object = None  # the latest self-calibrated Intrinsics (camera_info), if any
    selfcalib_status: str = ''  # the latest ici_selfcalib diagnostics message
    selfcalib_busy: bool = False  # ici_selfcalib says it is (about to be) calibrating
    selfcalib_frames: int | None = None  # frames ici_selfcalib has taken in (None: no diagnostics from it yet)
    localizer_frames: int | None = None  # frames ici_localizer has taken in, from its diagnostics
    localizer_poses: int = 0  # poses it has published, from its diagnostics
    intrinsics: dict[str, str] = field(default_factory=dict)  # its intrinsics_* diagnostics (adaptive intrinsics)

    def missing(self, expected_frames: int | None) -> list[str]:
        """What did not arrive: frames the nodes did not take in, poses published but not received."""
        problems = []
        if expected_frames is not None:
            for node, taken in (('ici_localizer', self.localizer_frames), ('ici_selfcalib', self.selfcalib_frames)):
                if taken is not None and taken < expected_frames:
                    problems.append(f'{node} took in {taken} of the {expected_frames} frames replayed')
            if self.localizer_frames is None:
                problems.append('no diagnostics from ici_localizer')
        received = len(self.estimates)
        if received < self.localizer_poses:
            problems.append(f'received {received} of the {self.localizer_poses} poses ici_localizer published')
        return problems

    def summary(self) -> dict[str, float]:
        stamps = sorted(set(self.truth) & set(self.estimates))
        rotation, center = [], []
        for s in stamps:
            (R, t), (R_true, t_true) = self.estimates[s], self.truth[s]
            rotation.append(rotation_angle_deg(R, R_true))
            c, c_true = -R.T @ t, -R_true.T @ t_true
            scale = np.linalg.norm(c_true - self.scene_center) / 100.0 if self.scene_center is not None else 1.0
            center.append(np.linalg.norm(c - c_true) / scale)
        focal = [abs(self.estimated_focal[s] - self.true_focal[s]) / self.true_focal[s] * 100
                 for s in stamps if s in self.estimated_focal and s in self.true_focal]
        nan = float('nan')
        return {
            'frames': len(self.truth), 'poses': len(stamps),
            'rot_median_deg': float(np.median(rotation)) if rotation else nan,
            'rot_max_deg': float(np.max(rotation)) if rotation else nan,
            'center_median': float(np.median(center)) if center else nan,
            'center_max': float(np.max(center)) if center else nan,
            'focal_median_pct': float(np.median(focal)) if focal else nan,
        }

    def format(self, poses: bool = True) -> str:
        s = self.summary()
        unit = '%' if self.scene_center is not None else ' (map units)'
        lines = []
        if poses:
            lines.append(f'{s["poses"]}/{s["frames"]} frames localized; rotation error median {s["rot_median_deg"]:.3f} deg, '
                         f'max {s["rot_max_deg"]:.3f} deg; centre error median {s["center_median"]:.3f}{unit}, '
                         f'max {s["center_max"]:.3f}{unit}; focal error median {s["focal_median_pct"]:.2f}%')
        if poses and self.intrinsics.get('intrinsics_mode', 'per_frame') != 'per_frame':
            lines.append(self.format_intrinsics())
        if self.calibrated is not None and self.true_intrinsics:
            truth = np.mean([[k.fx, k.fy, k.u0, k.v0] for k in self.true_intrinsics], axis=0)
            got = np.array([self.calibrated.fx, self.calibrated.fy, self.calibrated.u0, self.calibrated.v0])
            focal_error = 100 * (got[:2] / truth[:2] - 1)
            lines.append('self-calibration: fx %.1f fy %.1f u0 %.1f v0 %.1f px; truth (mean over frames) '
                         'fx %.1f fy %.1f u0 %.1f v0 %.1f; focal error %+.2f%% / %+.2f%%'
                         % (*got, *truth, *focal_error))
        elif self.selfcalib_status:
            lines.append(f'self-calibration: {self.selfcalib_status}')
        return '\n  '.join(lines)


    def format_intrinsics(self) -> str:
        """The localizer's running estimate: its mode, the changes it detected (at which frames) and its state."""
        i = self.intrinsics
        stamps = sorted(self.truth)
        changes = [int(s) for s in i.get('intrinsics_recent_changes_ns', '').split(',') if s]
        frames = [str(stamps.index(s)) if s in stamps else f'{s} ns' for s in changes]
        at = f' (at frame {", ".join(frames)})' if frames else ''
        calibrations = ', '.join(f'{i[key]} {key.rsplit("_", 1)[1]}' for key in sorted(i)
                                 if key.startswith('intrinsics_calibrations_'))
        return (f'intrinsics {i.get("intrinsics_mode")}: {i.get("intrinsics_changes", "?")} change(s) detected{at}; '
                f'now {i.get("intrinsics_state", "?")}, {i.get("intrinsics_fused_frames", "?")} frames fused, '
                f'zoom rate {i.get("intrinsics_zoom_rate", "?")} a frame'
                + (f'; calibrated camera_info: {calibrations}' if calibrations else ''))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='ici-pose-report', description=__doc__.splitlines()[0])
    parser.add_argument('--map-file', type=Path, help='landmark map YAML: centre errors as %% of distance')
    parser.add_argument('--idle-timeout', type=float, default=2.0)
    parser.add_argument('--timeout', type=float, default=120.0)
    parser.add_argument('--calibration-only', action='store_true',
                        help='no poses expected (an image bag): wait for ici_selfcalib to finish, report its CameraInfo')
    parser.add_argument('--expect-frames', type=int, metavar='N',
                        help='the frames the replay sends: wait until the nodes report (in /diagnostics) that they took '
                        'in N, and fail if any frame or published pose did not arrive')
    parser.add_argument('--wait-for-publishers', type=float, default=0.0, metavar='SECONDS',
                        help="wait up to SECONDS for the localizer's pose and estimated_camera_info publishers (the "
                        "nodes' processes start first), then print 'ready' on stdout; so a replay started after that "
                        'line reaches a report that hears every pose')
    args, ros_argv = parse_command_line(parser, argv)

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo

    from ici_msgs_shim import intrinsics_from_camera_info, load_landmark_map, pose_from_pose_stamped
    from ici_msgs_shim.poses import is_uncalibrated
    from ici_msgs_shim.qos import LATCHED, QosSpec, to_rclpy

    comparison = PoseComparison()
    if args.map_file:
        try:
            comparison.scene_center = load_landmark_map(args.map_file).points.mean(axis=0)
        except InvalidInput as exc:
            return report_failure('ici-pose-report', exc)
    last = [time.monotonic()]

    def on_pose(target):
        def callback(msg):
            stamp, _, R, t = pose_from_pose_stamped(msg)
            target[stamp] = (R, t)
            last[0] = time.monotonic()
        return callback

    def on_info(target):
        def callback(msg):
            stamp, _, intrinsics, _ = intrinsics_from_camera_info(msg)
            target[stamp] = intrinsics.fx
            if target is comparison.true_focal:
                comparison.true_intrinsics.append(intrinsics)
            last[0] = time.monotonic()
        return callback

    def on_calibration(msg):  # an uncalibrated CameraInfo (K = 0, after a reset) withdraws the last one
        comparison.calibrated = None if is_uncalibrated(msg) else intrinsics_from_camera_info(msg)[2]

    def on_diagnostics(msg):
        for status in msg.status:
            values = {v.key: v.value for v in status.values}
            if status.name.endswith('ici_selfcalib: intrinsics'):  # '<fully qualified node name>: <task>'
                comparison.selfcalib_status = status.message
                comparison.selfcalib_busy = values.get('calibrating') == 'True'
                comparison.selfcalib_frames = int(values.get('frames', 0))
                if comparison.selfcalib_busy:
                    last[0] = time.monotonic()
            elif status.name.endswith('ici_localizer: pose'):
                comparison.localizer_frames = int(values.get('frames', 0))
                comparison.localizer_poses = int(values.get('poses', 0))
                comparison.intrinsics = {k: v for k, v in values.items() if k.startswith('intrinsics_')}

    try:
        with ros_graph(ros_argv):
            node = rclpy.create_node('ici_pose_report')
            qos = to_rclpy(QosSpec(reliable=True, transient_local=False, depth=1000))  # a whole replay's burst
            outputs = [node.create_subscription(PoseStamped, 'pose', on_pose(comparison.estimates), qos),
                       node.create_subscription(CameraInfo, 'estimated_camera_info', on_info(comparison.estimated_focal), qos)]
            node.create_subscription(PoseStamped, 'ground_truth/pose', on_pose(comparison.truth), qos)
            node.create_subscription(CameraInfo, 'ground_truth/camera_info', on_info(comparison.true_focal), qos)
            node.create_subscription(CameraInfo, 'camera_info', on_calibration, to_rclpy(LATCHED))
            node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 100)
            if args.wait_for_publishers > 0:
                if not args.calibration_only and not _spin_until(
                        node, lambda: all(s.get_publisher_count() for s in outputs), args.wait_for_publishers):
                    return report_failure('ici-pose-report', f'no publisher on {", ".join(s.topic_name for s in outputs)} '
                                          f'after {args.wait_for_publishers:g} s: is ici_localizer running?')
                print('ready', flush=True)
            expected = args.expect_frames

            def done() -> bool:
                if comparison.selfcalib_busy:  # a self-calibration still running gets to finish
                    return False
                if args.calibration_only:  # every replayed image taken in and the last calibration done
                    return bool(comparison.true_intrinsics) and (comparison.selfcalib_frames or 0) >= len(comparison.true_intrinsics)
                if expected is not None and min(comparison.localizer_frames or 0, comparison.selfcalib_frames or expected) < expected:
                    return False
                return bool(comparison.truth) and len(comparison.estimates) >= comparison.localizer_poses

            deadline = time.monotonic() + args.timeout
            while time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.05)
                if done() and time.monotonic() - last[0] > args.idle_timeout:
                    break
            for _ in range(20):  # let a last latched camera_info / diagnostics message arrive
                rclpy.spin_once(node, timeout_sec=0.05)
            print(comparison.format(poses=not args.calibration_only))
            if args.calibration_only:
                return 0 if comparison.calibrated is not None else 1
            if problems := comparison.missing(expected):
                print('  missing: ' + '; '.join(problems))
                return 1
            return 0 if comparison.summary()['poses'] else 1
    except KeyboardInterrupt:
        return 130


def _spin_until(node, condition, timeout_s: float) -> bool:
    import rclpy

    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    return condition()


if __name__ == '__main__':
    sys.exit(main())
