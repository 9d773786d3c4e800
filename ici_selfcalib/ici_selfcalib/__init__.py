"""ici_selfcalib: intrinsics from fundamental matrices (Lourakis & Deriche, simplified Kruppa).

The self-calibration core and the node arrive with issue #4; this package
currently holds only its ROS metadata.
"""
