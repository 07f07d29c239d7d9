"""Bone lengths by profiling the voxel-model error (acquisition.bone_profile)."""
from __future__ import annotations

import numpy as np
import pytest

from mocap.core.acquisition.bone_profile import profile_bone_lengths
from mocap.core.acquisition.config import AcquisitionConfig
from mocap.core.acquisition.frame_voxels import FrameVoxels
from mocap.core.acquisition.pose_fit import _S
from mocap.core.acquisition.skeleton_fit import model_with_offsets, offset_map
from mocap.core.acquisition.voxel_fit import _fit_offsets_to_voxels, _fit_pose_to_voxels
from mocap.core.model.anthropometry import default_model
from mocap.core.errors import ConfigError


def test_profile_finds_the_upper_arm_length_that_the_held_poses_hide():
    """The body's surface in four bent-arm poses, a model whose upper arms are 15 mm
    too long (or short) and the poses that fit the surface best with it: the profile
    (the arm's poses re-fitted at each trial length) finds the true length within 3 mm;
    the joint-location fit with those poses held moves it less than half as far."""
    from mocap.core.bottomup.registration import pose_from_angles
    true = default_model(1.75)
    poses = [pose_from_angles(true, {"r_arm_down": dn, "l_arm_down": dn, "r_elbow": el, "l_elbow": el})
             for dn, el in ((30, 70), (50, 90), (20, 60), (45, 100))]
    frames = []
    for pose in poses:
        mesh = true.mesh(pose)
        seg = mesh.vertex_segment
        frames.append(FrameVoxels(mesh.vertices, np.zeros(len(seg), int), seg))
    ua = offset_map(true, True)[0].index("upper_arm")
    for err in (0.015, -0.015):
        o = true.offset_array
        for side in ("r", "l"):
            k = _S[f"{side}_forearm"]
            o[k] = o[k] * (1.0 + err / np.linalg.norm(o[k]))
        wrong = model_with_offsets(true, o)
        # the poses that fit the surface best with the wrong model
        fitted = [_fit_pose_to_voxels(wrong, fv, p, 0.0, zone=1.0)[0] for fv, p in zip(frames, poses)]
        held = _fit_offsets_to_voxels(wrong, frames, fitted, 0.0, True, zone=1.0)
        prof, changes = profile_bone_lengths(wrong, frames, fitted, ["upper_arm"], 0.0, 1.0)
        got = prof.bone_lengths["r_upper_arm"] - true.bone_lengths["r_upper_arm"]
        moved_held = abs(held.bone_lengths["r_upper_arm"] - wrong.bone_lengths["r_upper_arm"])
        assert abs(got) < 0.003, (err, got)
        assert moved_held < 0.5 * abs(err), (err, moved_held)
        assert changes["r_upper_arm"] == changes["l_upper_arm"]
        assert prof.bone_lengths["l_upper_arm"] == pytest.approx(prof.bone_lengths["r_upper_arm"])
        assert prof.bone_lengths["r_forearm"] == pytest.approx(true.bone_lengths["r_forearm"])
    # a model hand 50 % too long (an end segment's length comes from its few voxels'
    # extent) does not lengthen the upper arm: the profile scores the upper arm's and the
    # forearm's voxels only (scoring the hand's too made it 10 mm long here)
    sh = true.shape_array
    for side in ("r", "l"):
        sh[_S[f"{side}_hand"], 2] *= 1.5
    prof = profile_bone_lengths(true.with_shape_array(sh), frames, poses, ["upper_arm"], 0.0, 1.0)[0]
    assert abs(prof.bone_lengths["r_upper_arm"] - true.bone_lengths["r_upper_arm"]) < 0.003
    with pytest.raises(ConfigError, match="profile_bones"):
        AcquisitionConfig(profile_bones=("elbow",))
