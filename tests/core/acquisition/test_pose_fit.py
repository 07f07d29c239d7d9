"""The pose that fits a skeleton's joint centres (acquisition.pose_fit) against ground truth."""
from __future__ import annotations

import numpy as np
import pytest

from mocap.core.acquisition.pose_fit import fit_pose_to_joints
from mocap.core.model.angles import JOINT_ANGLES, joint_angles_deg
from mocap.core.model.body_model import Pose
from mocap.core.model.anthropometry import default_model
from mocap.core.bottomup.registration import key_poses

# angles that joint centres alone do not determine (the feet, the head on the neck)
_FREE = {"r_ankle_dorsiflexion", "l_ankle_dorsiflexion", "neck_rotation", "neck_flexion",
         "neck_lateral_bend"}


def _angle_errors(a: Pose, b: Pose, skip=()) -> np.ndarray:
    x, y = joint_angles_deg(a), joint_angles_deg(b)
    return np.array([abs(x[k] - y[k]) for k in JOINT_ANGLES if k not in skip])


def test_fit_pose_to_joints_recovers_ground_truth(model):
    for pose in key_poses(model, 4, seed=11):
        fit, rms = fit_pose_to_joints(model, model.joints(pose))
        assert rms < 1e-4
        assert np.max(np.linalg.norm(model.joints(fit) - model.joints(pose), axis=1)) < 3e-4
        err = _angle_errors(pose, fit, _FREE)
        assert np.median(err) < 0.05 and err.max() < 2.0, err


def test_fit_pose_to_joints_robust_to_bad_start_missing_joints_and_noise(model):
    rng = np.random.default_rng(3)
    pose = key_poses(model, 1, seed=2)[0]
    J = model.joints(pose) + rng.normal(0, 0.01, (15, 3))
    J[5] = np.nan                                             # a wrist not seen
    bad = Pose(pose.root_translation + [0.4, -0.3, 0.2], np.full((15, 3), 0.7))
    fit, rms = fit_pose_to_joints(model, J, initial=bad)
    ok = np.isfinite(J[:, 0])
    d = np.linalg.norm(model.joints(fit)[ok] - J[ok], axis=1)
    assert rms < 0.015 and d.max() < 0.04
    # the pose it found is the true one up to the noise: the trunk's heading and the
    # limbs' directions
    assert np.linalg.norm(model.joints(fit)[ok] - model.joints(pose)[ok], axis=1).mean() < 0.02
    assert abs(joint_angles_deg(fit)["trunk_rotation"] - joint_angles_deg(pose)["trunk_rotation"]) < 5


def test_fit_pose_to_joints_without_trunk_joints_searches_headings(model):
    pose = key_poses(model, 1, seed=7)[0]
    J = model.joints(pose)
    J[[3, 6]] = np.nan                                        # no shoulders: no trunk frame
    fit, rms = fit_pose_to_joints(model, J)
    assert rms < 0.01
