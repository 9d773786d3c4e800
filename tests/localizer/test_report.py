"""ici-pose-report's comparison: pairing by stamp and the error measures."""

import numpy as np
import pytest

from ici_geometry import rotation_from_rotvec
from ici_localizer.report import PoseComparison


def test_pairs_by_stamp_and_measures_errors_relative_to_scene_distance() -> None:
    comparison = PoseComparison(scene_center=np.zeros(3))
    R_true, center_true = np.eye(3), np.array([0.0, 0.0, -10.0])
    R_est = rotation_from_rotvec([0.0, np.radians(0.5), 0.0])
    center_est = center_true + [0.1, 0.0, 0.0]  # 0.1 at 10 from the scene: 1 %
    comparison.truth = {1: (R_true, -R_true @ center_true), 2: (R_true, -R_true @ center_true)}
    comparison.estimates = {1: (R_est, -R_est @ center_est), 3: (R_est, -R_est @ center_est)}  # stamp 3 has no truth
    comparison.true_focal, comparison.estimated_focal = {1: 1000.0}, {1: 1010.0}
    summary = comparison.summary()
    assert (summary['frames'], summary['poses']) == (2, 1)
    assert summary['rot_median_deg'] == pytest.approx(0.5)
    assert summary['center_median'] == pytest.approx(1.0)
    assert summary['focal_median_pct'] == pytest.approx(1.0)
    assert comparison.format().startswith('1/2 frames localized; rotation error median 0.500 deg')


def test_no_poses_reports_nan_not_a_crash() -> None:
    comparison = PoseComparison()
    comparison.truth = {1: (np.eye(3), np.zeros(3))}
    assert comparison.summary()['poses'] == 0
    assert 'nan' in comparison.format()


def test_what_did_not_arrive_is_named() -> None:
    """The report fails a replay whose frames did not all reach the nodes, or whose poses did not all reach it."""
    comparison = PoseComparison()
    comparison.estimates = {1: (np.eye(3), np.zeros(3)), 2: (np.eye(3), np.zeros(3))}
    assert comparison.missing(4) == ['no diagnostics from ici_localizer']
    comparison.localizer_frames, comparison.localizer_poses = 4, 2
    assert comparison.missing(4) == [] and comparison.missing(None) == []
    comparison.localizer_poses, comparison.selfcalib_frames = 3, 1
    assert comparison.missing(4) == ['ici_selfcalib took in 1 of the 4 frames replayed',
                                     'received 2 of the 3 poses ici_localizer published']


def test_the_localizers_intrinsics_changes_are_reported_at_their_frames() -> None:
    comparison = PoseComparison()
    comparison.truth = {stamp: (np.eye(3), np.zeros(3)) for stamp in (100, 200, 300, 400)}
    comparison.intrinsics = {'intrinsics_mode': 'adaptive', 'intrinsics_state': 'holding', 'intrinsics_changes': '2',
                             'intrinsics_fused_frames': '2', 'intrinsics_zoom_rate': '+0.0000',
                             'intrinsics_recent_changes_ns': '200,999'}  # 999: a stamp with no ground truth
    assert ('intrinsics adaptive: 2 change(s) detected (at frame 1, 999 ns); now holding, 2 frames fused'
            in comparison.format())
    comparison.intrinsics.update({'intrinsics_calibrations_fused': '1', 'intrinsics_calibrations_refuted': '2'})
    assert comparison.format().endswith('; calibrated camera_info: 1 fused, 2 refuted')
    comparison.intrinsics = {'intrinsics_mode': 'per_frame'}
    assert 'intrinsics' not in comparison.format()
