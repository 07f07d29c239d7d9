"""Skeleton curves and joint estimates against the body model's joints."""
from __future__ import annotations

import numpy as np
import pytest

from mocap.core.model.body_model import JOINTS
from mocap.core.model.anthropometry import default_model
from mocap.core.bottomup.registration import key_poses, pose_from_angles, voxelize_body
from mocap.core.bottomup.chains import Registration, find_chains, register
from mocap.core.bottomup.eigenspace import laplacian_eigenmap, voxel_graph
from mocap.core.bottomup.skeleton import JOINT_FRACTIONS, skeleton_from_registration

H = 0.02


def _skeleton(model, pose, h=H):
    vox, _ = voxelize_body(model, pose, h)
    g = voxel_graph(vox, max_gap_m=0.15, min_component=4)
    emap = laplacian_eigenmap(g, dims=6)
    reg = register(find_chains(emap), emap)
    assert reg.ok, reg.reason
    return reg, skeleton_from_registration(reg, g.voxels.centres, h)


@pytest.fixture(scope="module")
def skeletons():
    out = []
    for stature, build, seed in ((1.75, 1.0, 11), (1.6, 0.85, 12), (1.9, 1.2, 13)):
        model = default_model(stature, build)
        for pose in key_poses(model, 2, seed=seed, voxel_size=H):
            reg, sk = _skeleton(model, pose)
            out.append((model, pose, reg, sk))
    return out


def test_joint_estimates_are_within_3cm_on_average(skeletons):
    errs = np.array([np.linalg.norm(sk.joints - model.joints(pose), axis=1)
                     for model, pose, _, sk in skeletons])
    assert errs.mean() < 0.03
    assert errs.mean(axis=0).max() < 0.05          # no joint is systematically off
    assert errs.max() < 0.10


def test_pelvis_is_the_midpoint_of_the_hips(skeletons):
    for _, _, _, sk in skeletons:
        assert np.allclose(sk.joint("pelvis"), 0.5 * (sk.joint("r_hip") + sk.joint("l_hip")))
        assert sk.methods["pelvis"] == "midpoint"
        assert set(sk.methods) == set(JOINTS)


def test_curves_run_from_the_joint_to_the_tip(skeletons):
    model, pose, reg, sk = skeletons[0]
    J = model.joints(pose)
    T = model.forward_kinematics(pose)
    for name, root, tip_seg in (("r_arm", 3, 5), ("l_arm", 6, 8), ("r_leg", 9, 11), ("l_leg", 12, 14)):
        c = sk.curves[name]
        # the curve starts where the limb leaves the trunk, near its joint
        assert np.linalg.norm(c[0] - J[root]) < 0.10
        # the far end of a limb is near the far end of its last segment
        far = T[tip_seg, :3, 3] + T[tip_seg, :3, 2] * model.segments[tip_seg].shape.z0
        assert np.linalg.norm(c[-1] - far) < 0.08
    trunk = sk.curves["trunk"]
    assert np.linalg.norm(trunk[0] - J[0]) < 0.08 and trunk[-1][2] > trunk[0][2] + 0.3


@pytest.mark.parametrize("elbow", [0.0, 90.0])
def test_elbow_found_on_straight_and_bent_arms(elbow):
    model = default_model(1.75, 1.0)
    pose = pose_from_angles(model, {"r_arm_down": 30, "l_arm_down": 30, "r_elbow": elbow,
                                    "l_elbow": elbow, "r_hip_abd": 12, "l_hip_abd": 12},
                            heading_deg=20.0)
    reg, sk = _skeleton(model, pose)
    J = model.joints(pose)
    for name in ("r_elbow", "l_elbow", "r_wrist", "l_wrist"):
        assert np.linalg.norm(sk.joint(name) - J[JOINTS.index(name)]) < 0.04, name


def test_joint_fractions_are_anthropometric():
    assert 0.4 < JOINT_FRACTIONS["elbow"] < 0.45 and 0.36 < JOINT_FRACTIONS["knee"] < 0.4
    assert JOINT_FRACTIONS["elbow"] < JOINT_FRACTIONS["wrist"] < 1.0
    assert JOINT_FRACTIONS["knee"] < JOINT_FRACTIONS["ankle"] < 1.0


def test_needs_a_registered_frame():
    bad = Registration(False, "no", np.zeros(3, int), np.zeros(3))
    with pytest.raises(ValueError, match="registered"):
        skeleton_from_registration(bad, np.zeros((3, 3)), 0.02)


def _heavy_build_bent_arms(elbow_deg):
    """Skeleton and true joints of a heavy build (1.85 m, build 1.25), arms hanging
    30 deg out with both elbows bent by ``elbow_deg``."""
    model = default_model(1.85, 1.25)
    pose = pose_from_angles(model, {"r_arm_down": 30, "l_arm_down": 30, "r_elbow": elbow_deg,
                                    "l_elbow": elbow_deg, "r_hip_abd": 12, "l_hip_abd": 12},
                            heading_deg=20.0)
    _, sk = _skeleton(model, pose)
    return sk, model.joints(pose)


@pytest.mark.parametrize("elbow", [60.0, 90.0])
def test_bent_elbow_of_a_heavy_build_where_the_axes_meet(elbow):
    """A heavy build's trunk hides the top of the upper arm (the chain starts far out)
    and the segments' voxels mix over a wide zone around a bent elbow: the axes fitted
    outside that zone still meet at the elbow (fixed windows in fractions of the chain
    put it 3-4 cm down the arm at 90 degrees)."""
    sk, J = _heavy_build_bent_arms(elbow)
    for name in ("r_elbow", "l_elbow"):
        assert sk.methods[name] == "axes"
        assert np.linalg.norm(sk.joint(name) - J[JOINTS.index(name)]) < 0.02, name


@pytest.mark.parametrize("elbow", [60.0, 90.0])
def test_wrist_from_a_located_elbow_and_the_fingertips(elbow):
    """Where the wrist shows no pinch, it lies its anthropometric fraction of the way
    from a located elbow to the fingertips: the chain's tip is always the hand's, while
    its start depends on how much of the upper arm the trunk hides (a heavy build's
    hanging arm: 10-25 cm), which biased a fraction of the whole chain 2-3 cm distally."""
    sk, J = _heavy_build_bent_arms(elbow)
    for side in ("r_", "l_"):
        assert sk.methods[side + "elbow"] == "axes"
        assert sk.methods[side + "wrist"] == "tip"
        e, w = J[JOINTS.index(side + "elbow")], J[JOINTS.index(side + "wrist")]
        along = float((sk.joint(side + "wrist") - w) @ ((w - e) / np.linalg.norm(w - e)))
        assert abs(along) < 0.015, (side, along)
        assert np.linalg.norm(sk.joint(side + "wrist") - w) < 0.025, side


def test_chord_axis_ignores_phantom_volume_in_the_bend_plane():
    """A heavy segment's hull with phantom volume on one side in the plane of the bend
    (the crook filled; a wedge that thins away from the limb): the slices' centroid
    line lies ~2 cm off the axis that way, the chord-weighted axis within 6 mm."""
    from mocap.core.bottomup.skeleton import _chord_line

    h, r = 0.02, 0.06
    g = np.arange(-15, 16)
    X, Y, Z = np.meshgrid(np.arange(0, 13), g, g, indexing="ij")
    P = h * np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1).astype(float)
    limb = Y.ravel() ** 2 + Z.ravel() ** 2 <= 9                # radius 3 voxels
    # phantom wedge on the +y side of the bend plane (z = 0): 8 cm deep, thinning out
    depth = Y.ravel() - 3
    wedge = (depth > 0) & (depth <= 4) & (np.abs(Z.ravel()) <= 2 - depth // 2)
    V = P[limb | wedge]
    c = V.mean(axis=0)
    assert c[1] > 0.01                                   # the centroid is pulled aside
    line = _chord_line(V, (c, np.array([1.0, 0.0, 0.0])), np.array([0.0, 0.0, 1.0]), h)
    assert line is not None
    p, d = line
    assert abs(p[1]) < 0.006 and abs(p[2]) < 0.003
    assert np.allclose(d, [1.0, 0.0, 0.0])
    # a round limb without phantom: the axis stays where it is
    line = _chord_line(P[limb], (P[limb].mean(axis=0), np.array([1.0, 0.0, 0.0])),
                       np.array([0.0, 0.0, 1.0]), h)
    assert np.linalg.norm(line[0][1:]) < 0.002
