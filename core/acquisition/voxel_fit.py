"""The voxel-model loop (paper Section 3, acquisition step 5, Figure 10): the pose per key
frame that minimises the voxel-model error, alternating with the shapes and the joint
locations.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..model.body_model import PARENTS, BodyModel, Pose
from ..model.rotations import rotvec_to_matrix
from .bone_profile import profile_bone_lengths
from .config import AcquisitionConfig
from .frame_voxels import (FrameVoxels, assign_segments, fit_range, key_frame_voxels, robust_hull_loss,
                           local_points, mid_mask, segment_locals, tight_planes, voxel_depths,
                           radial_residuals)
from .lm import levenberg_marquardt
from .pose_fit import _HINGES, _N, _S
from .shape_fit import fit_shapes, with_foot_height
from .skeleton_fit import _SHOULDER_Q, model_with_offsets, offset_map

__all__ = ['fit_voxel_model']


def _fit_pose_to_voxels(model: BodyModel, fv: FrameVoxels, pose: Pose, offset_m: float,
                        joints_j3: np.ndarray | None = None, joint_weight: float = 0.1,
                        hinge_weight: float = 0.05, iterations: int = 25,
                        zone: float = 0.0, robust_m: float = 0.0) -> tuple[Pose, float]:
    """The pose minimising the voxel-model fitting error of one key frame (segment
    assignment fixed), with a weak pull towards the skeleton's joints."""
    sh = model.shape_array
    T0 = model.forward_kinematics(pose)[None]
    loc0 = local_points(T0, fv.P, fv.seg)[0]
    use = mid_mask(loc0, fv.seg, fit_range(model, zone))
    P, seg = fv.P[use], fv.seg[use]
    wo = None if fv.wout is None else fv.wout[use]
    off_v = offset_m if fv.depth is None else fv.depth[use]
    prm = sh[seg]
    n_vox = max(len(P), 1)
    vw = 1.0 / math.sqrt(n_vox)
    jw = None
    if joints_j3 is not None:
        ok = np.all(np.isfinite(joints_j3), axis=1)
        Jt = np.where(ok[:, None], joints_j3, 0.0)
        jw = joint_weight * ok[:, None] / math.sqrt(max(ok.sum(), 1))
    p0 = np.concatenate([pose.root_translation, pose.rotations.ravel()])

    def fun(X):
        B = len(X)
        tr, rot = X[:, :3], X[:, 3:].reshape(B, _N, 3)
        T = model.forward_kinematics_batch(tr, rot)
        loc = local_points(T, P, seg)
        r = radial_residuals(loc.reshape(-1, 3), np.tile(prm, (B, 1)),
                             off_v if np.ndim(off_v) == 0 else np.tile(off_v, B)).reshape(B, -1)
        r = robust_hull_loss(r, None if wo is None else wo[None], robust_m) * vw
        parts = [r, hinge_weight * rot[:, _HINGES, 1:].reshape(B, -1) / math.sqrt(8.0),
                 0.01 * (X[:, 3:] - p0[None, 3:]) / math.sqrt(45.0)]
        if jw is not None:
            Jm = model.joints_from_transforms(T)
            parts.append(((Jm - Jt[None]) * jw[None]).reshape(B, -1))
        return np.concatenate(parts, axis=1)

    p, _ = levenberg_marquardt(fun, p0, iterations=iterations)
    new = Pose(p[:3], p[3:].reshape(_N, 3))
    T = model.forward_kinematics(new)[None]
    r = radial_residuals(local_points(T, P, seg)[0], prm, off_v)
    return new, float(np.sqrt(np.mean(r ** 2))) if r.size else 0.0


def _fk_offsets(rests: np.ndarray, offs: np.ndarray, tr: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Forward kinematics with per-pose joint offsets: (B, 15, 3) offsets, (B, 3)
    translations, (B, 15, 3) rotation vectors -> (B, 15, 4, 4)."""
    B = len(rot)
    local = rests[None] @ rotvec_to_matrix(rot)
    W = np.empty((B, _N, 3, 3))
    o = np.empty((B, _N, 3))
    W[:, 0] = local[:, 0]
    o[:, 0] = tr + offs[:, 0]
    for i in range(1, _N):
        p = PARENTS[i]
        W[:, i] = W[:, p] @ local[:, i]
        o[:, i] = o[:, p] + np.einsum("bij,bj->bi", W[:, p], offs[:, i])
    T = np.zeros((B, _N, 4, 4))
    T[:, :, :3, :3] = W
    T[:, :, :3, 3] = o
    T[:, :, 3, 3] = 1.0
    return T


def _fit_offsets_to_voxels(model: BodyModel, frames: list[FrameVoxels], poses: list[Pose],
                           offset_m: float, symmetric: bool, prior_m: float = 0.002,
                           relax: float = 1.0, fit_shoulders: bool = False,
                           zone: float = 0.0, robust_m: float = 0.0,
                           q_ref: np.ndarray | None = None, max_move_m: float = 0.0) -> BodyModel:
    """Joint locations (bone lengths, shoulder / hip / neck positions) that minimise the
    voxel-model error over all key frames, the poses fixed: where a bent limb's two
    segments lie in the voxels says where its joint is."""
    names, q0, M, c = offset_map(model, symmetric)
    nq = len(q0)
    rests = np.stack([sg.rest for sg in model.segments])
    sh = model.shape_array
    off_cur = model.offset_array
    K = len(frames)
    tr = np.stack([p.root_translation for p in poses])
    rot = np.stack([p.rotations for p in poses])
    # the points (segment middles at the current model) of all frames together
    T0 = model.forward_kinematics_batch(tr, rot)
    rng = fit_range(model, zone)
    Ps, Ss, Fs, Ws, Ds = [], [], [], [], []
    for k, fv in enumerate(frames):
        loc = local_points(T0[k:k + 1], fv.P, fv.seg)[0]
        m = mid_mask(loc, fv.seg, rng)
        Ps.append(fv.P[m]); Ss.append(fv.seg[m]); Fs.append(np.full(int(m.sum()), k))
        Ws.append(np.ones(int(m.sum())) if fv.wout is None else fv.wout[m])
        Ds.append(np.full(int(m.sum()), offset_m) if fv.depth is None else fv.depth[m])
    P, seg, fr, dep = np.concatenate(Ps), np.concatenate(Ss), np.concatenate(Fs), np.concatenate(Ds)
    wo = np.concatenate(Ws)[None] if any(fv.wout is not None for fv in frames) else None
    if len(P) < 50:
        return model
    kid = np.array([[k for k, p in enumerate(PARENTS) if p == i][0] if
                    len([k for k, p in enumerate(PARENTS) if p == i]) == 1 and i != 0 else -1
                    for i in range(_N)])
    vw = 1.0 / math.sqrt(len(P))
    pw = np.full(nq, prior_m)
    if not fit_shoulders:
        pw[[names.index(n) for n in _SHOULDER_Q]] = 1.0

    def fun(Q):
        B = len(Q)
        offs = (c[None] + Q @ M.T).reshape(B, _N, 3)
        T = _fk_offsets(rests, np.repeat(offs, K, axis=0), np.tile(tr, (B, 1)),
                        np.tile(rot, (B, 1, 1))).reshape(B, K, _N, 4, 4)
        R = T[:, fr, seg, :3, :3]                      # (B, N, 3, 3)
        t = T[:, :, :, :3, 3][:, fr, seg]            # (B, N, 3)
        loc = np.einsum("bnji,bnj->bni", R, P[None] - t)
        z0 = np.repeat(sh[None, :, 2], B, axis=0)
        has = kid >= 0
        z0[:, has] += (np.linalg.norm(offs[:, kid[has]], axis=2)
                       - np.linalg.norm(off_cur[kid[has]], axis=1)[None])
        z0[:, 0] += offs[:, _S["neck"], 2] - off_cur[_S["neck"], 2]
        prm = np.repeat(sh[None, seg], B, axis=0)
        prm[:, :, 2] = z0[:, seg]
        r = radial_residuals(loc.reshape(-1, 3), prm.reshape(-1, 5), np.tile(dep, B)).reshape(B, -1)
        r = robust_hull_loss(r, wo, robust_m) * vw
        return np.concatenate([r, pw[None] * (Q - q0[None])], axis=1)

    q, _ = levenberg_marquardt(fun, q0, iterations=15)
    q = q0 + relax * (q - q0)
    if q_ref is not None and max_move_m > 0:
        # stay within max_move_m of the skeleton stage's joint locations
        q = np.clip(q, q_ref - max_move_m, q_ref + max_move_m)
    return model_with_offsets(model, (c + M @ q).reshape(_N, 3))


def fit_voxel_model(model: BodyModel, results: Sequence, poses: list[Pose],
                    config: AcquisitionConfig = AcquisitionConfig(), *, progress=None,
                    views: Sequence | None = None, foot_height_m: float | None = None):
    """Initial super-quadrics from the registered voxels, then the pose <-> shape loop
    (paper Figure 10).

    ``views``: per result (edge (N0, C) bool, camera centres (C, 3), silhouette growth
    metres) (:func:`silhouette_edges`; edge may be packed along the cameras with
    ``np.packbits``), or None (voxels not from silhouettes, e.g. exact voxelisations:
    plain least squares).  With views and ``config.hull_loss`` the loop
    fits with the hull loss (module docstring): residuals of voxels outside the model
    through a Cauchy loss, weighted ``config.outside_weight`` where no silhouette edge
    bounds the body in the voxel's direction (:func:`_tight`).  The joint locations move
    at most ``config.voxel_joint_max_move_m`` from the skeleton model's.

    ``foot_height_m``: the soles' depth below the ankles (metres), or None (the feet's
    vertical radii fitted to the voxels).  :func:`acquire` passes the ankle height at
    which ``config.floor_ankles`` put the key-frame ankles above the floor: the hull
    says little about a foot's height (the floor below, the swelling between shin and
    toes above it), and a sole less deep than that would leave the fitted body standing
    above the floor, its stature short by the difference.

    Returns (model, poses, rms residual metres, history, the model of the initial
    super-quadric estimate)."""
    h = float(results[0].voxels.voxel_size)
    off = config.surface_offset_voxels * h
    frames = [key_frame_voxels(r, view=None if views is None else views[k]) for k, r in enumerate(results)]
    joints = [r.joints for r in results]
    for fv, pose in zip(frames, poses):
        fv.seg = assign_segments(model, pose, fv.P, fv.chain)
    ref = model.shape_array           # the average body of the skeleton stage's stature
    zone = config.joint_zone
    model = with_foot_height(fit_shapes(model, frames, poses, off, init=True, ref=ref, zone=zone,
                                          taper_weight=config.taper_weight), foot_height_m)
    initial = model
    history = []
    rms_prev = math.inf
    rms = math.inf
    # voxels from silhouettes: the hull loss (module docstring); the hull's silhouettes are
    # grown by the carving's inside tolerance, so its boundary voxels' centres lie that
    # much less inside the body than half a voxel
    hull = config.hull_loss and views is not None
    q_skel = offset_map(model, config.symmetric)[1]
    cos_min = math.cos(math.radians(config.tight_deg))
    grow = float(np.mean([fv.growth for fv in frames])) if hull else 0.0
    off_l, rob = (off - grow, config.robust_voxels * h) if hull else (off, 0.0)
    n_rounds = max(config.shape_iterations, 1)
    n_profiles = config.profile_rounds if config.profile_bones else 0
    it = 0
    while True:
        new_poses, errs = [], []
        for fv, pose, J in zip(frames, poses, joints):
            fv.seg = assign_segments(model, pose, fv.P, fv.chain)
            if config.depth_from_normal:
                fv.depth = voxel_depths(model, pose, fv, off) - (grow if hull else 0.0)
            if hull:
                tight, fv.normal = tight_planes(model, pose, fv, cos_min)
                fv.wout = np.where(tight, 1.0, config.outside_weight)
            p, e = _fit_pose_to_voxels(model, fv, pose, off_l, J,
                                       joint_weight=0.1 if it == 0 else 0.02, zone=zone, robust_m=rob)
            new_poses.append(p)
            errs.append(e)
        poses = new_poses
        if config.voxel_joints:
            model = _fit_offsets_to_voxels(model, frames, poses, off_l, config.symmetric,
                                           relax=config.voxel_joint_relax,
                                           fit_shoulders=config.fit_shoulders, zone=zone, robust_m=rob,
                                           q_ref=q_skel, max_move_m=config.voxel_joint_max_move_m)
        model = fit_shapes(model, frames, poses, off_l, init=False, ref=ref, zone=zone, robust_m=rob,
                            aspect_weight=config.aspect_weight if hull else 0.0,
                            taper_weight=config.taper_weight, planes=hull and config.tangent_planes)
        model = with_foot_height(model, foot_height_m)
        # residual of the final model over the segments' middles
        local, seg = segment_locals(model, frames, poses)
        sh = model.shape_array
        m = mid_mask(local, seg, fit_range(model, zone))
        r = radial_residuals(local[m], sh[seg[m]], off)
        rms = float(np.sqrt(np.mean(r ** 2))) if r.size else 0.0
        history.append(rms)
        if progress:
            progress(1)
        it += 1
        done = rms_prev - rms < config.tolerance_m or it >= n_rounds
        rms_prev = rms
        if done and n_profiles == 0:
            break
        if done:
            # the loop has converged: the profiled bones' lengths, then one more round
            # fits the poses, joints and shapes to them (``profile_rounds`` times: the
            # limb's shapes follow the new length, and the next profile moves it on)
            model, _changes = profile_bone_lengths(model, frames, poses, config.profile_bones, rob, zone,
                                                   config.symmetric, config.profile_step_m,
                                                   progress=progress)
            names, q_new = offset_map(model, config.symmetric)[:2]
            for k, n in enumerate(names):
                # the profiled lengths are the new reference of the joint-location clamp
                if n in config.profile_bones or n.split("_", 1)[-1] in config.profile_bones:
                    q_skel[k] = q_new[k]
            n_profiles -= 1
            n_rounds = it + 1
            rms_prev = math.inf
    return model, poses, rms, history, initial
