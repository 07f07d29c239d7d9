"""Joint angles in degrees (flexion, abduction, rotation) from a pose, for the
biomechanics outputs and the benchmarks.
"""
from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from .body_model import JOINTS, Pose

__all__ = ['JOINT_ANGLES', 'LINES', 'heading_error_deg', 'line_heading_deg', 'trunk_twist_deg', 'joint_angles_deg']


# --------------------------------------------------------------------------------------
# Joint angles
# --------------------------------------------------------------------------------------

# (name, segment, component of the Euler decomposition, sign).  The trunk is decomposed
# intrinsically as Z-X-Y (heading first), every other joint as X-Y-Z, both about the
# segment's own axes (REST_ROTATIONS) relative to its rest.
_ANGLE_SPEC: tuple[tuple[str, int, int, float], ...] = (
    ("trunk_flexion", 0, 1, 1.0),
    ("trunk_lateral_bend", 0, 2, 1.0),
    ("trunk_rotation", 0, 0, 1.0),
    ("neck_flexion", 1, 0, 1.0),
    ("neck_lateral_bend", 1, 1, 1.0),
    ("neck_rotation", 1, 2, 1.0),
    ("r_shoulder_flexion", 3, 0, 1.0),
    ("r_shoulder_abduction", 3, 1, 1.0),
    ("r_shoulder_internal_rotation", 3, 2, -1.0),
    ("r_elbow_flexion", 4, 0, 1.0),
    ("l_shoulder_flexion", 6, 0, 1.0),
    ("l_shoulder_abduction", 6, 1, -1.0),
    ("l_shoulder_internal_rotation", 6, 2, 1.0),
    ("l_elbow_flexion", 7, 0, 1.0),
    ("r_hip_flexion", 9, 0, -1.0),
    ("r_hip_abduction", 9, 1, -1.0),
    ("r_hip_internal_rotation", 9, 2, -1.0),
    ("r_knee_flexion", 10, 0, 1.0),
    ("r_ankle_dorsiflexion", 11, 0, -1.0),
    ("l_hip_flexion", 12, 0, -1.0),
    ("l_hip_abduction", 12, 1, 1.0),
    ("l_hip_internal_rotation", 12, 2, 1.0),
    ("l_knee_flexion", 13, 0, 1.0),
    ("l_ankle_dorsiflexion", 14, 0, -1.0),
)

JOINT_ANGLES: tuple[str, ...] = tuple(s[0] for s in _ANGLE_SPEC)
"""The 24 joint angles of :func:`joint_angles_deg` (the acquisition benchmark's set)."""


def joint_angles_deg(pose: Pose) -> dict[str, float]:
    """24 named joint angles of a pose, degrees, all 0 at the rest pose (T-pose).

    Each angle is a component of an intrinsic Euler decomposition of the segment's
    rotation relative to its rest (``expm(rotations[i])``) about the segment's own axes
    (:data:`REST_ROTATIONS`), with a sign chosen so that left and right mirror:

    * trunk (global, Z-X-Y: heading first): ``trunk_rotation`` (about vertical, + turns
      to the subject's left), ``trunk_flexion`` (+ bends forward), ``trunk_lateral_bend``
      (+ bends to the subject's left).
    * neck (X-Y-Z, relative to the trunk): ``neck_flexion`` (+ forward),
      ``neck_lateral_bend`` (+ to the left), ``neck_rotation`` (+ turns left).
    * shoulders (X-Y-Z, relative to the T-pose): ``*_shoulder_flexion`` (horizontal:
      + swings the arm forward), ``*_shoulder_abduction`` (+ raises the arm above
      horizontal), ``*_shoulder_internal_rotation`` (+ turns a forward-bent forearm
      down).
    * elbows: ``*_elbow_flexion`` (+ bends the forearm forward in the T-pose).
    * hips (X-Y-Z): ``*_hip_flexion`` (+ thigh forward), ``*_hip_abduction`` (+ leg away
      from the midline), ``*_hip_internal_rotation`` (+ toes turn in).
    * knees: ``*_knee_flexion`` (+ shank backward).  ankles: ``*_ankle_dorsiflexion``
      (+ toes up).

    Head-on-neck and the wrists are not included.

    Parameters
    ----------
    pose : Pose

    Returns
    -------
    dict mapping :data:`JOINT_ANGLES` names to degrees.
    """
    rv = np.array(pose.rotations, dtype=np.float64)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)     # gimbal lock at exactly 90 deg
        eul = Rotation.from_rotvec(rv).as_euler("XYZ", degrees=True)
        eul[0] = Rotation.from_rotvec(rv[0]).as_euler("ZXY", degrees=True)
    return {name: float(sign * eul[seg, comp]) + 0.0 for name, seg, comp, sign in _ANGLE_SPEC}


# --------------------------------------------------------------------------------------
# Headings of the hip and shoulder lines (from joint centres alone)
# --------------------------------------------------------------------------------------

LINES: dict[str, tuple[str, str]] = {"hips": ("r_hip", "l_hip"), "shoulders": ("r_shoulder", "l_shoulder")}
"""The body's transverse lines whose headings :func:`line_heading_deg` gives: from the
right joint to the left one."""


def line_heading_deg(joints_fj3, line: str) -> np.ndarray:
    """Heading of ``line`` (a key of :data:`LINES`) in each frame, degrees about world Z
    (0 along +X, counter-clockwise seen from above), from ``joints_fj3`` (F, 15, 3) in
    :data:`~mocap.core.model.body_model.JOINTS` order, metres.

    Joint centres alone give it, for any tracker or a ground truth: the hips' heading is
    the pelvis's, the shoulders' the thorax's, and their difference the trunk's twist,
    which one rigid trunk segment cannot take."""
    if line not in LINES:
        raise ValueError(f"unknown line {line!r}; valid: {', '.join(LINES)}")
    J = np.asarray(joints_fj3, dtype=np.float64)
    r, l = (JOINTS.index(n) for n in LINES[line])
    v = J[:, l] - J[:, r]
    return np.degrees(np.arctan2(v[:, 1], v[:, 0]))


def _wrap_deg(d: np.ndarray) -> np.ndarray:
    return (d + 180.0) % 360.0 - 180.0


def heading_error_deg(pred_fj3, truth_fj3, line: str) -> np.ndarray:
    """Per-frame heading error of ``line`` (prediction minus truth, degrees, wrapped to
    [-180, 180)); NaN where either has a missing joint."""
    return _wrap_deg(line_heading_deg(pred_fj3, line) - line_heading_deg(truth_fj3, line))


def trunk_twist_deg(joints_fj3) -> np.ndarray:
    """Per-frame twist of the trunk: the shoulder line's heading minus the hip line's,
    degrees, wrapped to [-180, 180) (> 0: the shoulders turned counter-clockwise seen
    from above, relative to the hips)."""
    return _wrap_deg(line_heading_deg(joints_fj3, "shoulders") - line_heading_deg(joints_fj3, "hips"))
