"""ici_selfcalib: camera intrinsics from fundamental matrices (Lourakis & Deriche, simplified Kruppa).

Work in progress (issue #4): the ROS-free core so far is ``estimate_fundamental``
(robust F with its 9x9 covariance) and ``self_calibrate`` (simplified Kruppa
equations from the SVD of F, closed-form start, LM unweighted or weighted by
Eqs. 31-32 with the SVD derivatives of Appendix B; classical ZF as baseline).
The node, track/image front ends, bundle adjustment and benchmark follow.
"""

from ici_selfcalib.calibration import Calibration, self_calibrate
from ici_selfcalib.fundamental import FundamentalEstimate, estimate_fundamental

__all__ = ['Calibration', 'FundamentalEstimate', 'estimate_fundamental', 'self_calibrate']
