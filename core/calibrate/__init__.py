"""Calibrating a rig from a board video (``mocap calibrate``): board detection,
intrinsics, bundle adjustment, the world frame and a report.  Takes videos or images,
gives a calibration file.
"""
