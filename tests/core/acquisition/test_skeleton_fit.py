"""The skeleton fit and which bottom-up joints it trusts (acquisition.skeleton_fit)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mocap.core.acquisition.config import AcquisitionConfig
from mocap.core.acquisition.skeleton_fit import (direction_only_ankles, direction_only_elbows, elbow_weights,
                                                 floored_ankles, fit_skeleton_model,
                                                 stature_from_limbs)
from mocap.core.model.body_model import JOINTS
from mocap.core.model.anthropometry import default_model
from mocap.core.bottomup.registration import key_poses, voxelize_body


def test_stature_from_limbs_on_exact_skeletons(model):
    J = np.stack([model.joints(p) for p in key_poses(model, 3, seed=1)])
    assert abs(stature_from_limbs(J) - 1.72) < 0.02


def test_outlier_ankle_still_gives_the_shank_its_direction():
    """A raised leg's ankle that bottom-up puts far down the foot (its shank 40 % long) is
    an outlier for the shank's length; with ``outlier_directions`` it still turns that
    frame's shank (a stand-in at the model's length), without it the knee stays straight
    where the pose prior leaves it."""
    from mocap.core.bottomup.registration import pose_from_angles
    from mocap.core.model.body_model import JOINTS
    true = default_model(1.75, 1.0)
    poses = list(key_poses(true, 6, seed=5))
    raised = pose_from_angles(true, {"r_hip_flex": 60, "r_knee": 90, "l_arm_down": 40,
                                     "r_arm_down": 40})
    poses += [raised, raised]
    J = np.stack([true.joints(p) for p in poses])
    k, a = JOINTS.index("r_knee"), JOINTS.index("r_ankle")
    J[-2:, a] = J[-2:, k] + 1.4 * (J[-2:, a] - J[-2:, k])
    Jt = true.joints(raised)
    want = (Jt[a] - Jt[k]) / np.linalg.norm(Jt[a] - Jt[k])
    ang = {}
    for on in (True, False):
        cfg = AcquisitionConfig(outlier_directions=on, skeleton_iterations=2, stature_steps=1,
                                  floor_ankles=False)
        mdl, fitted, *_rest, keep = fit_skeleton_model(J, cfg)
        assert keep.all()
        Jm = mdl.joints(fitted[-1])
        got = (Jm[a] - Jm[k]) / np.linalg.norm(Jm[a] - Jm[k])
        ang[on] = np.degrees(np.arccos(np.clip(got @ want, -1, 1)))
        # the shank's length is not pulled towards the outliers either way
        assert abs(mdl.bone_lengths["r_shank"] - true.bone_lengths["r_shank"]) < 0.01
    assert ang[True] < 5.0, ang
    assert ang[False] > 30.0, ang


def test_floor_ankles_only_under_a_flat_foot():
    """A foot on the floor with its heel down has its ankle at ankle height; one on its
    ball (heel raised: all the floor contact in front of the ankle) keeps its ankle."""
    from mocap.core.model.anthropometry import ANTHROPOMETRIC_RATIOS
    from mocap.core.model.body_model import JOINTS
    mdl = default_model(1.75, 1.0)
    pose = mdl.standing_pose()
    J = mdl.joints(pose)
    h = 0.02
    ra, rk = JOINTS.index("r_ankle"), JOINTS.index("r_knee")
    J[ra, 2] += 0.03                        # the hull's swelling lifts the ankle
    fwd = np.array([0.0, -1.0])             # the subject faces -Y

    def result(back_m):
        s = np.arange(back_m, 0.16, h)      # floor contact from back_m in front of the ankle
        sole = np.c_[J[ra, 0] + 0 * s, J[ra, 1] + s * fwd[1], np.full_like(s, 0.5 * h)]
        shin = np.c_[np.full(10, J[ra, 0]), np.full(10, J[ra, 1]), np.linspace(0.1, 0.5, 10)]
        P = np.vstack([sole, shin])
        return SimpleNamespace(voxels=SimpleNamespace(centres=P, voxel_size=h),
                               labels=np.full(len(P), 4))
    ah = ANTHROPOMETRIC_RATIOS["ankle_height"] * stature_from_limbs(J[None])
    flat, floored = floored_ankles(J[None], [result(-0.06)])
    flat = flat[0]
    assert abs(flat[ra, 2] - ah) < 1e-6
    assert np.allclose(flat[rk], J[rk])
    assert np.array_equal(np.flatnonzero(floored[0]), [ra])
    raised, floored = floored_ankles(J[None], [result(0.06)])
    assert np.allclose(raised[0, ra], J[ra])
    assert not floored.any()


def test_pinch_and_bend_elbows_give_only_directions_where_axes_elbows_were_found(model):
    """Bottom-up elbows found by a pinch or bend of the chain lie too far down the arm
    (the chain starts below the shoulder); with enough "axes" elbows (where the two
    segments' axes meet) they give the poses only the upper arm's direction: the upper
    arm comes out its true length, and their frames' elbows are still where they are."""
    J_ = {n: i for i, n in enumerate(JOINTS)}
    poses = key_poses(model, 8, seed=21)
    T = np.stack([model.joints(p) for p in poses])
    J = T.copy()
    results = []
    for k in range(len(poses)):
        how = "axes" if k % 2 == 0 else ("pinch" if k % 4 == 1 else "bend")
        methods = {"r_elbow": how, "l_elbow": how, "r_knee": "pinch", "l_knee": "pinch"}
        if how != "axes":
            for side in ("r_", "l_"):
                s, e = J[k, J_[side + "shoulder"]], J[k, J_[side + "elbow"]]
                J[k, J_[side + "elbow"]] = e + 0.03 * (e - s) / np.linalg.norm(e - s)
        results.append(SimpleNamespace(skeleton=SimpleNamespace(methods=methods)))
    mask = direction_only_elbows(results, 4)
    odd = np.arange(len(poses)) % 2 == 1
    assert np.array_equal(mask[:, J_["r_elbow"]], odd) and np.array_equal(mask[:, J_["l_elbow"]], odd)
    assert mask.sum() == 2 * odd.sum()                       # knees are not touched
    # too few axes elbows (or min_axes 0): none
    assert not direction_only_elbows(results, 9).any()
    assert not direction_only_elbows(results, 0).any()
    true_ua = model.bone_lengths["r_upper_arm"]
    cfg = AcquisitionConfig(stature_steps=3, skeleton_iterations=4)
    biased = fit_skeleton_model(J, cfg)[0].bone_lengths["r_upper_arm"]
    fitted, fposes = fit_skeleton_model(J, cfg, direction_only=mask)[:2]
    assert biased - true_ua > 0.008
    assert abs(fitted.bone_lengths["r_upper_arm"] - true_ua) < 0.004
    E = np.stack([fitted.joints(p) for p in fposes])
    for k in np.flatnonzero(odd):
        for side in ("r_", "l_"):
            assert np.linalg.norm(E[k, J_[side + "elbow"]] - T[k, J_[side + "elbow"]]) < 0.02


def test_axes_elbows_are_weighted_by_the_arms_bend():
    """An "axes" elbow's weight is sin^2 of the bend (its error along the arm grows as
    cot(bend)); other joints and elbows placed otherwise keep weight 1."""
    J_ = {n: i for i, n in enumerate(JOINTS)}
    J = np.zeros((2, len(JOINTS), 3))
    for k, bend in enumerate((90.0, 30.0)):
        for side, x in (("r_", -1.0), ("l_", 1.0)):
            J[k, J_[side + "shoulder"]] = (0.2 * x, 0.0, 1.4)
            J[k, J_[side + "elbow"]] = (0.2 * x, 0.0, 1.1)           # upper arm straight down
            b = np.radians(bend)
            J[k, J_[side + "wrist"]] = J[k, J_[side + "elbow"]] + 0.25 * np.array(
                [0.0, -np.sin(b), -np.cos(b)])
    results = [SimpleNamespace(skeleton=SimpleNamespace(methods={"r_elbow": "axes", "l_elbow": "pinch"}))
               for _ in range(2)]
    w = elbow_weights(J, results)
    assert w[0, J_["r_elbow"]] == pytest.approx(1.0)
    assert w[1, J_["r_elbow"]] == pytest.approx(0.25)
    assert np.all(w[:, J_["l_elbow"]] == 1.0)
    mask = np.ones(len(JOINTS), dtype=bool)
    mask[J_["r_elbow"]] = False
    assert np.all(w[:, mask] == 1.0)


def test_raised_feet_ankles_give_only_the_shanks_direction(model):
    """Bottom-up puts a raised foot's ankle short along the shank (the foot hangs across
    the leg's chain, which ends just past the ankle).  With enough ankles put above the
    floor (flat feet) the others give the poses only the shank's direction: the shank
    comes out its true length and the raised frames' shanks still point where they do;
    used as joints they shorten the shank (the real hulls' 10-30 cm short ankles are
    dropped as outliers, the few-cm ones are not)."""
    from mocap.core.bottomup.registration import pose_from_angles
    J_ = {n: i for i, n in enumerate(JOINTS)}
    poses = list(key_poses(model, 6, seed=8))
    for flex, knee in ((20, 60), (35, 50), (10, 70), (25, 65)):
        poses.append(pose_from_angles(model, {"r_hip_flex": flex, "r_knee": knee,
                                              "l_arm_down": 40, "r_arm_down": 40}))
    T = np.stack([model.joints(p) for p in poses])
    J = T.copy()
    k, a = J_["r_knee"], J_["r_ankle"]
    raised = np.arange(len(poses)) >= 6
    # the raised ankles 10 % (4 cm) short along the shank
    J[raised, a] = J[raised, k] + 0.9 * (J[raised, a] - J[raised, k])
    floored = np.zeros(J.shape[:2], dtype=bool)
    floored[~raised, a] = True
    floored[:, J_["l_ankle"]] = True
    mask = direction_only_ankles(J, floored, 4)
    assert np.array_equal(np.flatnonzero(mask.any(axis=0)), [a])
    assert np.array_equal(mask[:, a], raised)
    assert not direction_only_ankles(J, floored, 100).any()      # too few floored
    assert not direction_only_ankles(J, floored, 0).any()
    Jn = J.copy()
    Jn[raised, k] = np.nan                                           # no knee: kept as a joint
    assert not direction_only_ankles(Jn, floored, 4)[:, a].any()
    true_sh = model.bone_lengths["r_shank"]
    cfg = AcquisitionConfig(stature_steps=3, skeleton_iterations=4, floor_ankles=False)
    short, sposes = fit_skeleton_model(J, cfg)[:2]
    fitted, fposes = fit_skeleton_model(J, cfg, direction_only=mask)[:2]
    assert true_sh - short.bone_lengths["r_shank"] > 0.005
    assert abs(fitted.bone_lengths["r_shank"] - true_sh) < 0.002
    for kk in np.flatnonzero(raised):
        want = (T[kk, a] - T[kk, k]) / np.linalg.norm(T[kk, a] - T[kk, k])
        Jm = fitted.joints(fposes[kk])
        got = (Jm[a] - Jm[k]) / np.linalg.norm(Jm[a] - Jm[k])
        assert np.degrees(np.arccos(np.clip(got @ want, -1, 1))) < 5.0
