"""ici_localizer: camera pose from tracked landmarks when the intrinsics are unknown and vary.

The pose solvers (inner camera invariants, Werman et al., Sec. 4) and the node
arrive with issue #3; this package currently holds only its ROS metadata.
"""
