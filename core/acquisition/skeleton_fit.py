"""The skeleton fit (paper Section 3, acquisition steps 2-3, Figure 9): the stature from
the key frames' limbs, then bone lengths and joint places in the trunk alternating with
the key-frame poses; which bottom-up joints are trusted (floored ankles, pinched elbows,
hips from the stature).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..model.anthropometry import ANTHROPOMETRIC_RATIOS as _AR
from ..model.body_model import JOINTS, PARENTS, BodyModel, Pose
from .config import AcquisitionConfig, AcquisitionError
from .pose_fit import _J, _N, _S, fit_pose_to_joints

__all__ = ['stature_from_limbs', 'fit_skeleton_model']


# --------------------------------------------------------------------------------------
# Skeleton model: stature and joint locations (Figure 9)
# --------------------------------------------------------------------------------------

_BONES = (("upper_arm_length", (("r_shoulder", "r_elbow"), ("l_shoulder", "l_elbow"))),
          ("forearm_length", (("r_elbow", "r_wrist"), ("l_elbow", "l_wrist"))),
          ("thigh_length", (("r_hip", "r_knee"), ("l_hip", "l_knee"))),
          ("shank_length", (("r_knee", "r_ankle"), ("l_knee", "l_ankle"))))


def stature_from_limbs(joints_kj3: np.ndarray) -> float:
    """Stature estimate (metres) from the long-bone lengths of skeletons, with the
    anthropometric ratios (the median over bones and frames)."""
    est = []
    for ratio, pairs in _BONES:
        for a, b in pairs:
            L = np.linalg.norm(joints_kj3[:, _J[a]] - joints_kj3[:, _J[b]], axis=1)
            est.append(L[np.isfinite(L)] / _AR[ratio])
    e = np.concatenate(est)
    if e.size == 0:
        raise AcquisitionError("no limb lengths in the key-frame skeletons")
    return float(np.median(e))


# linear joint-location parameters q -> offsets: offsets = c + M q
_Q_NAMES_SYM = ("neck_y", "neck_z", "head_z", "shoulder_x", "shoulder_y", "shoulder_z", "hip_x",
                "upper_arm", "forearm", "thigh", "shank")


def offset_map(model: BodyModel, symmetric: bool):
    """(names, q0, M (15*3, nq), c (15*3,)) with offsets.ravel() = c + M q."""
    offs = model.offset_array
    names = list(_Q_NAMES_SYM[:7])
    bones = ("upper_arm", "forearm", "thigh", "shank")
    names += list(bones) if symmetric else [f"{s}_{b}" for b in bones for s in ("r", "l")]
    nq = len(names)
    M = np.zeros((_N, 3, nq))
    c = np.array(offs)
    q0 = np.zeros(nq)
    col = {n: k for k, n in enumerate(names)}

    def put(seg, axis, name, sign=1.0):
        M[_S[seg], axis, col[name]] = sign
        c[_S[seg], axis] = 0.0
        q0[col[name]] = sign * offs[_S[seg], axis] if q0[col[name]] == 0 else q0[col[name]]

    put("neck", 1, "neck_y")
    put("neck", 2, "neck_z")
    put("head", 2, "head_z")
    put("r_upper_arm", 0, "shoulder_x", -1.0)
    put("l_upper_arm", 0, "shoulder_x")
    for s in ("r", "l"):
        put(f"{s}_upper_arm", 1, "shoulder_y")
        put(f"{s}_upper_arm", 2, "shoulder_z")
    put("r_thigh", 0, "hip_x", -1.0)
    put("l_thigh", 0, "hip_x")
    child = {"upper_arm": "forearm", "forearm": "hand", "thigh": "shank", "shank": "foot"}
    for b in bones:
        for s in ("r", "l"):
            put(f"{s}_{child[b]}", 2, b if symmetric else f"{s}_{b}")
    # the left side's values where both sides share a parameter: use the mean
    for k, n in enumerate(names):
        cols = M[:, :, k]
        nz = np.argwhere(cols != 0)
        vals = [offs[i, a] * cols[i, a] for i, a in nz]
        q0[k] = float(np.mean(vals))
    return names, q0, M.reshape(_N * 3, nq), c.ravel()


def model_with_offsets(model: BodyModel, offsets: np.ndarray) -> BodyModel:
    """``model`` with new joint offsets; each segment's z0 keeps its overlap past the
    joint of its child (z0 - bone length)."""
    old = model.offset_array
    sh = model.shape_array
    for i in range(_N):
        kids = [k for k, p in enumerate(PARENTS) if p == i]
        if len(kids) == 1 and i != 0:
            k = kids[0]
            sh[i, 2] = max(sh[i, 2] + np.linalg.norm(offsets[k]) - np.linalg.norm(old[k]), 0.02)
    if True:
        # the trunk reaches past the neck joint by the same amount as before
        sh[0, 2] = max(sh[0, 2] + offsets[_S["neck"], 2] - old[_S["neck"], 2], 0.1)
    return model.with_offsets(offsets).with_shape_array(sh)


_SHOULDER_Q = ("shoulder_x", "shoulder_y", "shoulder_z")


def _fit_offsets(model: BodyModel, poses: list[Pose], Jt: np.ndarray, w: np.ndarray,
                 symmetric: bool, relax: float = 1.0, fit_shoulders: bool = False) -> BodyModel:
    """Joint locations that minimise the skeleton-model error over all key frames, the
    poses fixed (joint centres are affine in the offsets: one linear least squares)."""
    names, q0, M, c = offset_map(model, symmetric)
    nq = len(q0)
    tr = np.stack([p.root_translation for p in poses])
    rot = np.stack([p.rotations for p in poses])
    K = len(poses)

    def joints_for(q):
        mdl = model.with_offsets((c + M @ q).reshape(_N, 3))
        return mdl.joints_batch(tr, rot)               # (K, 15, 3)

    base = joints_for(np.zeros(nq))
    A = np.stack([(joints_for(np.eye(nq)[k]) - base) for k in range(nq)], axis=-1)   # (K,15,3,nq)
    sw = np.sqrt(w)[..., None, None]                   # (K, 15, 1, 1)
    Am = (A * sw).reshape(-1, nq)
    bm = ((np.nan_to_num(Jt) - base) * sw[..., 0]).reshape(-1)
    # a weak pull towards the current values keeps poorly seen parameters in place
    lam = np.full(nq, 1e-3 * math.sqrt(K))
    if not fit_shoulders:
        lam[[names.index(n) for n in _SHOULDER_Q]] = 10.0 * math.sqrt(K)
    Am = np.vstack([Am, np.diag(lam)])
    bm = np.concatenate([bm, lam * q0])
    q, *_ = np.linalg.lstsq(Am, bm, rcond=None)
    # over-relaxation: alternating minimisation creeps along the coupled directions
    q = q0 + relax * (q - q0)
    return model_with_offsets(model, (c + M @ q).reshape(_N, 3))


def _fit_all_poses(model, Jt, w, initial=None):
    poses, errs = [], []
    for k in range(len(Jt)):
        p, e = fit_pose_to_joints(model, Jt[k], initial=None if initial is None else initial[k],
                                  weights_j=w[k])
        poses.append(p)
        errs.append(e)
    return poses, float(np.sqrt(np.mean(np.square(errs))))


#: weight (joints: 1) of an outlier distal joint's stand-in in the key-frame pose fits
_DIRECTION_WEIGHT = 0.5


def fit_skeleton_model(joints_kj3: np.ndarray, config: AcquisitionConfig = AcquisitionConfig(),
                       *, progress=None, joint_weights: np.ndarray | None = None,
                       direction_only: np.ndarray | None = None):
    """Stature search and the pose <-> joint-location loop (paper Figure 9).

    ``joint_weights`` (K, 15), optional: each key-frame joint's weight in the fits (a
    multiplier of the default weights; e.g. :func:`elbow_weights`).  ``direction_only``
    (K, 15) bool, optional: distal joints of long bones (elbow, wrist, knee, ankle) that
    give the key frame's pose only their bone's direction from the parent joint (a
    stand-in at the model's bone length, weight ``_DIRECTION_WEIGHT``), not its length.

    After the stature search, joints more than max(4 x the median joint error, 6 cm) off
    the best basic skeleton get no weight and frames whose RMS error exceeds 2.5 x the
    median (and 4 cm) are dropped (a mislabelled limb in a registered frame).

    Returns (model, poses, rms residual metres, stature estimate metres, history,
    keep: (K,) bool, the key frames kept; ``poses`` are those of the kept frames).
    """
    from ..model.anthropometry import default_model

    Jall = np.asarray(joints_kj3, dtype=np.float64)
    valid = np.all(np.isfinite(Jall), axis=2)
    Jraw = Jall.copy()
    # such a distal joint still says which way its bone points (it lies on the limb's
    # voxels past the parent joint, only too near or too far): with
    # ``config.outlier_directions`` the poses are fitted to a stand-in at the model's bone
    # length in that direction, so that the limb is not left straight or where the pose
    # prior puts it; the bone lengths are not fitted to it
    Udir = np.full_like(Jall, np.nan)             # unit direction parent -> joint
    Adir = np.zeros(Jall.shape[:2], dtype=np.int64)   # the parent joint
    if direction_only is not None:
        # joints that tell only their bone's direction (e.g. biased elbows of straight
        # arms): stand-ins for the poses, no part in the bone lengths
        parent = {b: a for _r, pairs in _BONES for a, b in pairs}
        dmask = np.asarray(direction_only, dtype=bool) & valid
        for j in np.flatnonzero(dmask.any(axis=0)):
            a = _J[parent[JOINTS[j]]]
            d = dmask[:, j] & valid[:, a]
            L = np.linalg.norm(Jraw[:, j] - Jraw[:, a], axis=1)
            d &= L > 1e-6
            Udir[d, j] = (Jraw[d, j] - Jraw[d, a]) / L[d, None]
            Adir[d, j] = a
        valid &= ~dmask
        Jall = np.where(valid[..., None], Jall, np.nan)
    # a limb cut short or run long in one frame (a foot or hand lost to the trunk or to
    # the floor): its distal joint is not used where its bone is more than
    # ``bone_outlier_frac`` off the bone's upper-quartile length over the key frames (both sides)
    for _ratio, pairs in _BONES:
        Ls = [np.linalg.norm(Jall[:, _J[a]] - Jall[:, _J[b]], axis=1) for a, b in pairs]
        # the reference is an upper quartile: a limb cut short (a foot or hand lost) is
        # the common failure, and one side can be cut in most frames
        med = float(np.nanpercentile(np.concatenate(Ls), 75))
        for (a, b), L in zip(pairs, Ls):
            bad = np.abs(L - med) > config.bone_outlier_frac * med
            valid[bad, _J[b]] = False
            if config.outlier_directions:
                d = bad & (L > 0.3 * med)
                Udir[d, _J[b]] = (Jraw[d, _J[b]] - Jraw[d, _J[a]]) / L[d, None]
                Adir[d, _J[b]] = _J[a]
    Jall = np.where(valid[..., None], Jall, np.nan)
    w = valid.astype(float)
    if joint_weights is not None:
        w = w * np.asarray(joint_weights, dtype=np.float64)
    w[:, [_J["r_shoulder"], _J["l_shoulder"]]] *= config.shoulder_weight
    has_dir = np.all(np.isfinite(Udir), axis=2) & ~valid
    H0 = stature_from_limbs(Jall)
    H0 = float(np.clip(H0, 1.0, 2.4))
    f = config.stature_search_frac
    grid = np.linspace(H0 * (1 - f), H0 * (1 + f), config.stature_steps) if config.stature_steps > 1 else [H0]
    best = None
    for H in grid:
        mdl = default_model(float(np.clip(H, 0.5, 2.5)))
        poses, rms = _fit_all_poses(mdl, Jall, w)
        if best is None or rms < best[2]:
            best = (mdl, poses, rms)
        if progress:
            progress(1)
    model, poses, rms = best
    # gross errors of the bottom-up skeletons (a mislabelled or cut limb): joints far off
    # the best basic skeleton's fit get no weight, frames far off it are dropped
    E = np.linalg.norm(np.stack([model.joints(p) for p in poses]) - np.nan_to_num(Jall), axis=2)
    E = np.where(valid, E, np.nan)
    tau = max(4.0 * float(np.nanmedian(E)), 0.06)
    w = np.where(valid & (E <= tau), w, 0.0)
    frame_rms = np.sqrt(np.nanmean(E ** 2, axis=1))
    keep = (frame_rms <= max(2.5 * float(np.median(frame_rms)), 0.04)) & ((w > 0).sum(axis=1) >= 8)
    if keep.sum() < max(2, int(0.5 * len(keep))):
        keep = np.ones(len(keep), dtype=bool)
    Jall, w, poses = Jall[keep], w[keep], [p for p, k in zip(poses, keep) if k]
    # the poses' targets: the joints, and the stand-ins of outlier distal joints (their
    # direction only) where a joint is missing
    has_dir = has_dir[keep] & (w == 0)
    Jpar = np.take_along_axis(Jraw[keep], Adir[keep][..., None], axis=1)
    Udir = Udir[keep]
    wp = np.where(has_dir, _DIRECTION_WEIGHT, w)

    def targets(mdl):
        # stand-ins at the model's bone lengths: they tell the direction, not the length
        L = np.linalg.norm(mdl.offset_array, axis=1)
        return np.where(has_dir[..., None], Jpar + L[None, :, None] * Udir, Jall)

    Jp = targets(model)
    poses, rms = _fit_all_poses(model, Jp, wp, initial=poses)
    history = [rms]
    for _ in range(config.skeleton_iterations):
        cand = _fit_offsets(model, poses, Jall, w, config.symmetric, relax=1.8,
                            fit_shoulders=config.fit_shoulders)
        cposes, new = _fit_all_poses(cand, targets(cand), wp, initial=poses)
        if new > rms:
            cand = _fit_offsets(model, poses, Jall, w, config.symmetric,
                                fit_shoulders=config.fit_shoulders)
            cposes, new = _fit_all_poses(cand, targets(cand), wp, initial=poses)
        model, poses = cand, cposes
        history.append(new)
        if progress:
            progress(1)
        if rms - new < config.tolerance_m:
            rms = new
            break
        rms = new
    return model, poses, rms, H0, history, keep


def floored_ankles(J: np.ndarray, results: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """Key-frame ankles of feet standing on the floor, from the floor: (joints (K, 15, 3)
    metres, a copy; (K, 15) bool, the ankles so placed).

    The visual hull swells above the foot (the wedge between the shin and the toes that
    no camera sees into), which lifts the bottom-up ankle.  Where a leg's lowest voxel
    lies on the floor (the lowest voxel of all key frames) with the heel down (some of
    the floor contact behind the ankle), its ankle is put on the line knee -> ankle at
    ``ankle_height`` (anthropometric ratio of the stature estimated from the limbs) above
    the floor, if that moves it by less than 8 cm.
    """
    J = np.array(J)
    floored = np.zeros(J.shape[:2], dtype=bool)
    h = float(results[0].voxels.voxel_size)
    floor = min(float(r.voxels.centres[:, 2].min()) for r in results) - 0.5 * h
    H = stature_from_limbs(J)
    ah = _AR["ankle_height"] * H
    for k, r in enumerate(results):
        P = r.voxels.centres
        lab = np.asarray(r.labels)
        for chain, knee, ankle in ((4, "r_knee", "r_ankle"), (5, "l_knee", "l_ankle")):
            m = lab == chain
            if not m.any() or P[m, 2].min() - 0.5 * h - floor > 1.5 * h:
                continue
            a, b = J[k, _J[knee]], J[k, _J[ankle]]
            if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
                continue
            # only a flat foot's ankle is at ankle height: the heel is down where the
            # foot's floor contact reaches back under the ankle; a raised heel (the foot
            # on its ball or toes) leaves all of it in front, and the ankle higher
            Q = P[m][P[m, 2] - 0.5 * h - floor <= 1.5 * h][:, :2] - b[:2]
            c = Q.mean(axis=0)
            if np.linalg.norm(c) > 1e-6 and float((Q @ (c / np.linalg.norm(c))).min()) > 0.0:
                continue
            u = (b - a) / max(np.linalg.norm(b - a), 1e-9)
            if u[2] > -0.7:                       # the shank is not near vertical
                continue
            t = (floor + ah - a[2]) / u[2]
            cand = a + u * t
            if np.linalg.norm(cand - b) < 0.08:
                J[k, _J[ankle]] = cand
                floored[k, _J[ankle]] = True
    return J, floored


def direction_only_ankles(J: np.ndarray, floored: np.ndarray, min_floored: int) -> np.ndarray:
    """(K, 15) bool: the key-frame ankles that give the poses only the shank's direction.

    With at least ``min_floored`` ankles put above the floor (``floored``, flat feet:
    :func:`floored_ankles`), every other ankle that has a located knee: a raised foot
    (hanging below a bent knee, or lifted) lies across the leg's chain, so the chain ends
    a few cm past the ankle and the ankle placed at its anthropometric fraction of the
    chain falls short along the shank.  On the benchmark's subjects (knees bent up to
    60 deg) those ankles lay a median 2-17 cm short, and the shanks fitted to them were
    left straight in the raised frames' poses (the ankle an outlier) and short; their
    direction from the knee is still the shank's (bottom-up puts the ankle on the
    shank's axis).  All False with fewer floored ankles or ``min_floored`` 0.
    """
    out = np.zeros(floored.shape, dtype=bool)
    if min_floored <= 0 or int(floored.sum()) < min_floored:
        return out
    ok = np.all(np.isfinite(J), axis=2)
    for knee, ankle in (("r_knee", "r_ankle"), ("l_knee", "l_ankle")):
        out[:, _J[ankle]] = ok[:, _J[ankle]] & ok[:, _J[knee]] & ~floored[:, _J[ankle]]
    return out


def elbow_weights(J: np.ndarray, results: Sequence) -> np.ndarray:
    """(K, 15) weights of the key-frame joints: 1, but sin^2 of the arm's bend for an
    elbow placed where the upper arm's and forearm's axes meet (skeleton method "axes").

    Such an elbow lies on the forearm's axis (a thin segment, well fitted), but the
    upper arm's axis is fitted to a heavier segment with phantom volume in the plane of
    the bend (the crook filled, the trunk near): a sideways offset d of that line slides
    the meeting point d / sin(bend) along the forearm, d cot(bend) along the upper arm.
    The weight sin^2(bend) = 1 / (1 + cot^2(bend)) is the inverse of that error's
    variance (an error along the arm as large as the offset, plus the offset's share
    cot(bend), in quadrature), 1 at a right angle; on the benchmark's
    heaviest subject the "axes" elbows of arms bent 35-50 deg lay +27 mm down the arm
    (median), those bent 50-65 deg +19 mm (paper Section 3, Figure 9's key frames).
    """
    K = len(J)
    w = np.ones((K, len(JOINTS)))
    for k, r in enumerate(results):
        methods = getattr(getattr(r, "skeleton", None), "methods", {}) or {}
        for side in ("r_", "l_"):
            if methods.get(side + "elbow") != "axes":
                continue
            s, e, wr = (J[k, _J[side + n]] for n in ("shoulder", "elbow", "wrist"))
            u, v = e - s, wr - e
            nu, nv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
            if not (np.isfinite(nu) and np.isfinite(nv)) or nu < 1e-6 or nv < 1e-6:
                continue
            c = float(np.clip(u @ v / (nu * nv), -1.0, 1.0))
            w[k, _J[side + "elbow"]] = max(1.0 - c * c, 0.05)
    return w


def direction_only_elbows(results: Sequence, min_axes: int) -> np.ndarray:
    """(K, 15) bool: key-frame elbows placed by a pinch or a bend of the arm's chain,
    where at least ``min_axes`` key-frame elbows (both arms together) were placed where
    the axes of the upper arm and forearm meet (skeleton method "axes"); all False
    with fewer, or ``min_axes`` 0.  They give the key frames' poses the upper arm's
    direction only, not its length (:func:`fit_skeleton_model`'s ``direction_only``).

    A pinch or bend elbow is searched around the elbow's anthropometric fraction of the
    chain, and the chain starts where the arm leaves the trunk's voxels, 1-26 cm below
    the shoulder: on the benchmark's four subjects such elbows lay 14-40 mm (median)
    too far down the arm, against -7..+5 mm for the "axes" elbows of the three lighter
    subjects (paper Section 3, the key-frame skeletons of Figure 9).  Their direction
    from the shoulder is still the upper arm's (a straight arm's elbow lies on it):
    left out altogether, a straight arm's elbow would be held in the pose fit by the
    wrist alone.
    """
    names = ("r_elbow", "l_elbow")
    out = np.zeros((len(results), len(JOINTS)), dtype=bool)
    if min_axes <= 0:
        return out
    meth = [getattr(getattr(r, "skeleton", None), "methods", {}) or {} for r in results]
    n_axes = sum(1 for m in meth for n in names if m.get(n) == "axes")
    if n_axes < min_axes:
        return out
    for k, m in enumerate(meth):
        for n in names:
            out[k, _J[n]] = m.get(n) in ("pinch", "bend")
    return out
