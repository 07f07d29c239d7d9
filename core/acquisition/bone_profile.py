"""Bone lengths by profiling: the voxel-model error over a bone's length, the limb's
poses re-fitted at every trial length (the alternation alone holds a length where it
starts).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..model.body_model import BodyModel, Pose
from .config import _PROFILE_CHILD
from .frame_voxels import FrameVoxels, fit_range, robust_hull_loss, local_points, mid_mask, radial_residuals
from .lm import levenberg_marquardt
from .pose_fit import _HINGES, _S
from .skeleton_fit import model_with_offsets


def _limb_cost(model: BodyModel, fv: FrameVoxels, pose: Pose, segs: list[int], use: np.ndarray,
               robust_m: float, start: np.ndarray | None = None, hinge_weight: float = 0.05,
               iterations: int = 25) -> tuple[float, np.ndarray]:
    """The voxel-model error (hull loss, squared residuals summed) of one key frame's
    voxels ``use`` of segments ``segs``, minimised over those segments' rotations (the
    rest of the pose fixed; elbows and knees held near their hinge), from the pose's or
    from ``start``'s rotations.  Returns (cost, the rotations (len(segs) * 3,))."""
    P, seg = fv.P[use], fv.seg[use]
    x0 = pose.rotations[segs].ravel() if start is None else start
    if len(P) < 10:
        return 0.0, x0
    wo = None if fv.wout is None else fv.wout[use][None]
    dep = fv.depth[use] if fv.depth is not None else np.zeros(len(P))
    prm = model.shape_array[seg]
    hinges = [i for i in segs if i in _HINGES]
    tr0, rot0 = pose.root_translation, pose.rotations

    def fun(X):
        B = len(X)
        rot = np.repeat(rot0[None], B, axis=0)
        rot[:, segs] = X.reshape(B, len(segs), 3)
        T = model.forward_kinematics_batch(np.repeat(tr0[None], B, axis=0), rot)
        loc = local_points(T, P, seg)
        r = radial_residuals(loc.reshape(-1, 3), np.tile(prm, (B, 1)), np.tile(dep, B)).reshape(B, -1)
        # the voxels' residuals are summed, not averaged: every trial length is scored
        # over the same voxels, and the weak hinge penalty only keeps the twist in place
        r = robust_hull_loss(r, wo, robust_m)
        return np.concatenate([r, hinge_weight * rot[:, hinges, 1:].reshape(B, -1)], axis=1)

    x, cost = levenberg_marquardt(fun, x0, iterations=iterations)
    return cost, x


def _lengthened(offsets: np.ndarray, kids: list[int], dl: float) -> np.ndarray:
    """Joint offsets (15, 3) with the offsets of segments ``kids`` (the bones' distal
    joints) lengthened by ``dl`` metres along themselves (a copy)."""
    o = np.array(offsets)
    for k in kids:
        o[k] = o[k] * (1.0 + dl / max(float(np.linalg.norm(o[k])), 1e-9))
    return o


def profile_bone_lengths(model: BodyModel, frames: list[FrameVoxels], poses: list[Pose],
                         bones: Sequence[str], robust_m: float, zone: float,
                         symmetric: bool = True, step_m: float = 0.01,
                         steps: int = 2, progress=None) -> tuple[BodyModel, dict]:
    """Bone lengths at the minimum of the voxel-model error over each bone's length,
    the rotations of the bone and its child segment (:data:`_PROFILE_CHILD`: an upper
    arm's forearm) re-fitted in every key frame at every trial length over those two
    segments' voxels (a profile of the error; paper Figure 10's pose <-> parameter loop,
    solved jointly for one length at a time).

    The alternation of poses and joint locations creeps along a coupled valley: with the
    poses held, a shorter upper arm moves the forearm off its voxels, and the poses
    fitted next hold the elbow where it was (on the benchmark's subjects the upper arms
    stayed 1-2 cm off in both directions, the poses' joints within 2 cm).  Here each
    trial length (``steps`` steps of ``step_m`` each way) gets its own best limb poses
    over the same voxels (the segments' middles at the current model), started from the
    poses of the trial next to it towards the current length (a continuation), then
    again from the trial next to it on the other side, each frame keeping its better
    fit (without that the profile's minimum moved by up to 2 cm between runs whose
    inputs differed in the last bits); the vertex of the least-squares parabola through
    the trials gives the length (within their range).  ``progress``: called with 1 after
    each bone (each side when not ``symmetric``).  Returns (model, {"r_upper_arm":
    change in metres, ...}).
    """
    deltas = step_m * np.arange(-steps, steps + 1)
    rng = fit_range(model, zone)
    base = model.offset_array
    sides = [("r", "l")] if symmetric else [("r",), ("l",)]
    changes = {}
    # the voxels scored: the segments' middles at the current model, the same for all trials
    inside = [mid_mask(local_points(model.forward_kinematics(pose)[None], fv.P, fv.seg)[0], fv.seg, rng)
              for fv, pose in zip(frames, poses)]
    for bone in bones:
        for group in sides:
            segs = {sd: [_S[f"{sd}_{c}"] for c in (bone, _PROFILE_CHILD[bone])] for sd in group}
            kids = [segs[sd][1] for sd in group]
            uses = [{sd: ins & np.isin(fv.seg, segs[sd]) for sd in group} for fv, ins in zip(frames, inside)]

            def fit(j, start):
                return {(f, sd): _limb_cost(models[j], fv, pose, segs[sd], use[sd], robust_m,
                                            start=None if start is None else start[(f, sd)][1])
                        for f, (fv, pose, use) in enumerate(zip(frames, poses, uses)) for sd in group}

            models = [model_with_offsets(model, _lengthened(base, kids, dl)) for dl in deltas]
            mid = int(np.argmin(np.abs(deltas)))
            # continuation: the trials from the current length outwards, each started from
            # the limb poses of the trial next to it on the inside, so that the profile
            # follows one valley rather than jumping between the poses' local minima ...
            first: dict = {}
            for j in sorted(range(len(deltas)), key=lambda j: abs(j - mid)):
                first[j] = fit(j, None if j == mid else first[j - 1 if j > mid else j + 1])
            # ... and once more from the neighbour on the outside (both for the current
            # length), keeping each frame's better fit: the lower envelope of the valleys
            cost = np.zeros(len(deltas))
            for j in range(len(deltas)):
                best = dict(first[j])
                for nb in (j - 1, j + 1):
                    if 0 <= nb < len(deltas) and abs(nb - mid) > abs(j - mid):
                        for key, cx in fit(j, first[nb]).items():
                            if cx[0] < best[key][0]:
                                best[key] = cx
                cost[j] = sum(c_f for c_f, _x in best.values())
            # the vertex of the least-squares parabola through all trials, within their range
            a2, a1, _a0 = np.polyfit(deltas, cost, 2)
            dl = float(deltas[int(np.argmin(cost))])
            if a2 > 0:
                dl = float(np.clip(-a1 / (2.0 * a2), deltas[0], deltas[-1]))
            base = _lengthened(base, kids, dl)
            changes.update({f"{sd}_{bone}": dl for sd in group})
            if progress:
                progress(1)
    return model_with_offsets(model, base), changes
