"""ici_selfcalib: camera intrinsics from fundamental matrices (Lourakis & Deriche, simplified Kruppa).

ROS-free core: ``estimate_fundamental`` (robust F with its 9x9 covariance and
usability flags), ``self_calibrate`` (simplified Kruppa equations from the SVD
of F, closed-form start, LM unweighted or weighted by Eqs. 31-32 with the SVD
derivatives of Appendix B, a robust loss over pairs; classical ZF as the
baseline), ``calibrate_from_tracks`` (pairs, degeneracy checks, bundle
adjustment) and ``calibrate_from_images`` (SIFT/ORB tracks, then the same).
The node (:mod:`ici_selfcalib.node`) runs a :mod:`ici_selfcalib.session` of
keyframes from landmark tracks or images and publishes CameraInfo.
"""

from ici_selfcalib.calibration import Calibration, self_calibrate
from ici_selfcalib.fundamental import FundamentalEstimate, estimate_fundamental
from ici_selfcalib.images import calibrate_from_images
from ici_selfcalib.tracks import SelfCalibrationOptions, calibrate_from_tracks

__all__ = [
    'Calibration', 'FundamentalEstimate', 'SelfCalibrationOptions', 'calibrate_from_images', 'calibrate_from_tracks',
    'estimate_fundamental', 'self_calibrate',
]
