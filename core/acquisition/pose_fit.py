"""The pose that best fits a skeleton's joint centres (paper Section 3, acquisition step 3:
the skeleton-model fitting error), analytic start then batched least squares.
"""
from __future__ import annotations

import math

import numpy as np

from ..model.body_model import JOINTS, PARENTS, SEGMENTS, BodyModel, Pose
from ..model.rotations import matrix_to_rotvec, rotvec_to_matrix
from .config import AcquisitionError
from .lm import levenberg_marquardt

__all__ = ['fit_pose_to_joints']


_N = len(SEGMENTS)
_J = {n: i for i, n in enumerate(JOINTS)}
_S = {n: i for i, n in enumerate(SEGMENTS)}

# Segments whose rotation moves a joint centre; hands and feet move none, and the head
# moves only the head centre, which the neck's rotation already fits.
_POSED = np.zeros((_N, 3), dtype=bool)
for _n in ("trunk", "neck", "r_upper_arm", "r_forearm", "l_upper_arm", "l_forearm",
           "r_thigh", "r_shank", "l_thigh", "l_shank"):
    _POSED[_S[_n]] = True
# Elbows and knees are (nearly) hinges about their local x: their other two rotations
# are penalised, so that the twist of the upper arm / thigh carries the bend's plane.
_HINGES = tuple(_S[n] for n in ("r_forearm", "l_forearm", "r_shank", "l_shank"))
# (segment, child joint index in JOINTS) for the limb segments, proximal to distal.
_LIMBS = (("r_upper_arm", "r_elbow"), ("r_forearm", "r_wrist"), ("l_upper_arm", "l_elbow"),
          ("l_forearm", "l_wrist"), ("r_thigh", "r_knee"), ("r_shank", "r_ankle"),
          ("l_thigh", "l_knee"), ("l_shank", "l_ankle"))


# --------------------------------------------------------------------------------------
# Pose from joints (skeleton-model fitting, Figure 9)
# --------------------------------------------------------------------------------------

def _rot_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3x3) that turns unit vector a into unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # 180 degrees about any axis perpendicular to a
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        perp /= np.linalg.norm(perp)
        return 2.0 * np.outer(perp, perp) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K * ((1 - c) / s ** 2)


def _trunk_rotation(model: BodyModel, J: np.ndarray) -> np.ndarray | None:
    """World rotation of the trunk frame from hips, shoulders and the base of the neck
    (None when they are missing): z from the pelvis to the neck, x (subject's left) from
    the right to the left hip and shoulder."""
    rows = [_J[n] for n in ("r_hip", "l_hip", "r_shoulder", "l_shoulder", "neck")]
    if not np.all(np.isfinite(J[rows])):
        return None
    pelvis = 0.5 * (J[_J["r_hip"]] + J[_J["l_hip"]])
    # the model's pelvis -> neck direction in the trunk frame
    offs = model.offset_array
    pel_loc = 0.5 * (offs[_S["r_thigh"]] + offs[_S["l_thigh"]])
    up_loc = offs[_S["neck"]] - pel_loc
    lr_loc = (offs[_S["l_thigh"]] - offs[_S["r_thigh"]]) + (offs[_S["l_upper_arm"]] - offs[_S["r_upper_arm"]])
    up_w = J[_J["neck"]] - pelvis
    lr_w = (J[_J["l_hip"]] - J[_J["r_hip"]]) + (J[_J["l_shoulder"]] - J[_J["r_shoulder"]])
    if np.linalg.norm(up_w) < 1e-6 or np.linalg.norm(lr_w) < 1e-6:
        return None

    def frame(u, l):
        z = u / np.linalg.norm(u)
        x = l - z * (l @ z)
        x /= max(np.linalg.norm(x), 1e-12)
        return np.stack([x, np.cross(z, x), z], axis=1)

    Fw = frame(up_w, lr_w)
    Fl = frame(up_loc, lr_loc)
    return Fw @ Fl.T


def _analytic_pose(model: BodyModel, J: np.ndarray, W0: np.ndarray,
                   base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A pose (root translation, (15, 3) rotations) put together segment by segment from
    the joint directions, with the trunk's world rotation ``W0``; rotations the joints do
    not determine are those of ``base``."""
    offs = model.offset_array
    rests = np.stack([s.rest for s in model.segments])
    rot = np.array(base, dtype=np.float64)
    rot[0] = matrix_to_rotvec(rests[0].T @ W0)
    W = np.zeros((_N, 3, 3))
    W[0] = W0
    pel_loc = 0.5 * (offs[_S["r_thigh"]] + offs[_S["l_thigh"]])
    pelvis = J[_J["pelvis"]]
    if not np.all(np.isfinite(pelvis)):
        pelvis = 0.5 * (J[_J["r_hip"]] + J[_J["l_hip"]])
    root = pelvis - W0 @ pel_loc - offs[0]
    # neck: base of the neck -> head centre
    i = _S["neck"]
    head_c = J[_J["head"]]
    W[i] = W0 @ rests[i] @ rotvec_to_matrix(rot[i])
    if np.all(np.isfinite(head_c)) and np.all(np.isfinite(J[_J["neck"]])):
        Wh = W[i] @ rests[_S["head"]] @ rotvec_to_matrix(rot[_S["head"]])
        loc = offs[_S["head"]] + (W[i].T @ Wh) @ np.array(
            [0.0, 0.0, 0.5 * model.segments[_S["head"]].shape.z0])
        d = head_c - J[_J["neck"]]
        if np.linalg.norm(d) > 1e-6:
            Pp = W0 @ rests[i]
            R = _rot_between(loc, Pp.T @ d)
            rot[i] = matrix_to_rotvec(R)
            W[i] = Pp @ R
    for name, child in _LIMBS:
        i = _S[name]
        p = PARENTS[i]
        Pp = W[p] @ rests[i]
        c = [k for k, q in enumerate(PARENTS) if q == i][0]
        jn = {"r_upper_arm": "r_shoulder", "l_upper_arm": "l_shoulder", "r_forearm": "r_elbow",
              "l_forearm": "l_elbow", "r_thigh": "r_hip", "l_thigh": "l_hip",
              "r_shank": "r_knee", "l_shank": "l_knee"}[name]
        a, b = J[_J[jn]], J[_J[child]]
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))) or np.linalg.norm(b - a) < 1e-6:
            W[i] = Pp @ rotvec_to_matrix(rot[i])
            continue
        R = _rot_between(offs[c], Pp.T @ (b - a))
        if name.endswith(("upper_arm", "thigh")):
            # twist about the segment's axis so that the next joint bends about local x
            # with a positive flexion (the distal segment leaning to local -y)
            gname = {"r_upper_arm": "r_wrist", "l_upper_arm": "l_wrist", "r_thigh": "r_ankle",
                     "l_thigh": "l_ankle"}[name]
            e = J[_J[gname]]
            if np.all(np.isfinite(e)):
                u = (Pp @ R).T @ (e - b)
                axis = offs[c] / np.linalg.norm(offs[c])
                u_perp = u - axis * (u @ axis)
                if np.linalg.norm(u_perp) > 0.17 * max(np.linalg.norm(u), 1e-9):
                    # want u_perp along local -y (for an axis along z)
                    ang = math.atan2(u_perp[0], -u_perp[1])
                    ca, sa = math.cos(ang), math.sin(ang)
                    Rz = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
                    R = R @ Rz
        rot[i] = matrix_to_rotvec(R)
        W[i] = Pp @ R
    return root, rot


def _level_feet(model: BodyModel, root: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Rotations with the feet level and pointing where the trunk heads (the joint
    centres do not determine the feet; a standing subject's soles are mostly flat)."""
    rot = np.array(rot)
    T = model.forward_kinematics(Pose(root, rot))
    fwd = -T[0, :3, 1]                      # the trunk's forward (-y) direction
    fwd[2] = 0.0
    if np.linalg.norm(fwd) < 1e-6:
        return rot
    fwd /= np.linalg.norm(fwd)
    up = np.array([0.0, 0.0, 1.0])
    # foot frame at rest: x = +X (left), y = +Z (up), z = -Y (forward)
    want = np.stack([np.cross(up, -fwd) * -1.0, up, fwd], axis=1)
    want[:, 0] = np.cross(want[:, 1], want[:, 2])
    for name in ("r_foot", "l_foot"):
        i = _S[name]
        Pp = T[PARENTS[i], :3, :3] @ model.segments[i].rest
        rot[i] = matrix_to_rotvec(Pp.T @ want)
    return rot


def fit_pose_to_joints(model: BodyModel, joints_j3: np.ndarray, *, initial: Pose | None = None,
                       weights_j=None, hinge_weight: float = 0.05,
                       prior_weight: float = 0.002) -> tuple[Pose, float]:
    """The pose whose joint centres best fit given joints (skeleton-model fitting,
    paper Section 3, Figure 9).

    The pose is first put together analytically (trunk frame from hips, shoulders and
    the base of the neck; each limb segment turned onto its joint-to-joint direction, the
    upper arm / thigh twisted so that the elbow / knee bends about its hinge axis), then
    refined by Levenberg-Marquardt on all the rotations that move a joint centre, with
    small penalties on the elbows' and knees' non-hinge rotations and on departures from
    the start.  When the trunk joints are missing the fit starts from ``initial`` (or the
    standing pose) at eight headings and keeps the best.

    Parameters
    ----------
    model : BodyModel
    joints_j3 : (15, 3) array
        Target joint centres in :data:`JOINTS` order, world metres; rows with NaN are
        ignored.
    initial : Pose, optional
        A starting pose; its hand, foot and head rotations (which no joint centre
        determines) are kept.
    weights_j : (15,) array, optional
        Per-joint weights (default 1).
    hinge_weight : float
        Metres of residual per radian of elbow / knee rotation off its hinge axis.
    prior_weight : float
        Metres of residual per radian of departure from the analytic start.

    Returns
    -------
    (Pose, rms) : the fitted pose and the RMS joint error over the valid joints, metres.
    """
    J = np.asarray(joints_j3, dtype=np.float64)
    if J.shape != (len(JOINTS), 3):
        raise ValueError(f"joints_j3 must have shape ({len(JOINTS)}, 3), got {J.shape}")
    valid = np.all(np.isfinite(J), axis=1)
    if valid.sum() < 3:
        raise AcquisitionError(f"fit_pose_to_joints needs at least 3 joints, got {int(valid.sum())}")
    w = np.ones(len(JOINTS)) if weights_j is None else np.asarray(weights_j, dtype=np.float64)
    w = np.where(valid, w, 0.0)
    Jt = np.where(valid[:, None], J, 0.0)
    base = initial.rotations if initial is not None else np.zeros((_N, 3))

    starts = []
    W0 = _trunk_rotation(model, J)
    if W0 is not None:
        starts.append(_analytic_pose(model, J, W0, base))
    if initial is not None:
        starts.append((np.array(initial.root_translation), np.array(initial.rotations)))
    if W0 is None:
        c = J[valid].mean(axis=0)
        for k in range(8):
            hd = 2 * math.pi * k / 8
            st = model.standing_pose(heading_rad=hd)
            rot = np.array(base)
            rot[0] = st.rotations[0]
            Jm = model.joints(Pose(np.zeros(3), rot))
            root = c - Jm[valid].mean(axis=0)
            starts.append((root, rot))
    free = _POSED.copy()
    nf = int(free.sum())
    sw = np.sqrt(w)

    best = None
    for root0, rot0 in starts:
        p0 = np.concatenate([root0, rot0[free]])
        rot_fixed = np.array(rot0)

        def fun(P):
            B = len(P)
            rot = np.repeat(rot_fixed[None], B, axis=0)
            rot[:, free] = P[:, 3:].reshape(B, nf)
            Jm = model.joints_batch(P[:, :3], rot)
            res = ((Jm - Jt[None]) * sw[None, :, None]).reshape(B, -1)
            hin = hinge_weight * rot[:, _HINGES, 1:].reshape(B, -1)
            pri = prior_weight * (P[:, 3:] - p0[None, 3:])
            return np.concatenate([res, hin, pri], axis=1)

        p, _ = levenberg_marquardt(fun, p0, iterations=60)
        rot = np.array(rot_fixed)
        rot[free] = p[3:]
        if initial is None:
            rot = _level_feet(model, p[:3], rot)
        pose = Pose(p[:3], rot)
        Jm = model.joints(pose)
        err = float(np.sqrt(np.sum(w[:, None] * (Jm - Jt) ** 2) / max(w.sum(), 1e-12)))
        if best is None or err < best[1] - 1e-9:
            best = (pose, err)
    return best
