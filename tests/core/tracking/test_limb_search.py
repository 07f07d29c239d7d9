"""core.tracking.limb_search: limb hypotheses from the visual hull's unexplained part."""
from __future__ import annotations

import numpy as np
import pytest

from mocap.core.model.body_model import JOINTS
from mocap.core.model.anthropometry import default_model
from mocap.core.tracking.limb_search import (LIMBS, HullGrid, covered_by, fibonacci_directions,
                                             limb_candidates, pose_with_limb)
from mocap.core.vision.voxels import Voxels

VS = 0.02


def _voxelise(model, pose, size=VS):
    """The posed body as voxels (cells whose centre is inside), as a perfect hull."""
    J = model.joints(pose)
    lo = J.min(axis=0) - 0.35
    hi = J.max(axis=0) + 0.35
    axes = [np.arange(lo[k], hi[k], size) for k in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3) + 0.5 * size
    occ = (model.inside(pose, g) >= 0).reshape(len(axes[0]), len(axes[1]), len(axes[2]))
    return Voxels.from_occupancy(occ, lo + 0.5 * size, size)


@pytest.fixture(scope="module")
def body():
    return default_model(1.75, 1.0)


def test_fibonacci_directions_cover_the_sphere_evenly():
    d = fibonacci_directions(200)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.linalg.norm(d.mean(axis=0)) < 0.01
    # every direction of a finer set has one of these within 12 degrees
    probe = fibonacci_directions(2000)
    assert np.degrees(np.arccos(np.clip((probe @ d.T).max(axis=1), -1, 1))).max() < 12


def test_pose_with_limb_puts_the_joints_where_asked(body):
    pose = body.standing_pose((0.2, -0.1), 0.8)
    T = body.forward_kinematics(pose)
    for name, limb in LIMBS.items():
        up, lo, end = limb
        A = T[up, :3, 3]
        L1, L2 = (np.linalg.norm(body.segments[s].offset) for s in (lo, end))
        e = A + L1 * np.array([0.6, -0.8, 0.0])
        w = e + L2 * np.array([0.0, 0.6, 0.8])
        T2 = body.forward_kinematics(pose_with_limb(body, pose, limb, e, w))
        assert np.allclose(T2[lo, :3, 3], e, atol=1e-9), name
        assert np.allclose(T2[end, :3, 3], w, atol=1e-9), name
        # the rest of the body does not move
        others = [i for i in range(15) if i not in limb]
        assert np.allclose(T2[others], T[others])


def test_covered_by_and_hull_grid(body):
    pose = body.standing_pose()
    vox = _voxelise(body, pose)
    T = body.forward_kinematics(pose)
    c = vox.centres
    assert covered_by(body, T, c, range(15), 0.0).mean() > 0.95
    trunk_only = covered_by(body, T, c, [0], 0.03)
    assert 0.2 < trunk_only.mean() < 0.8
    grid = HullGrid(vox, dilate=0)
    assert grid.contains(c).all()
    assert not grid.contains(c.max(axis=0) + 0.2)


@pytest.mark.parametrize("limb_name", ["r_arm", "l_leg"])
def test_limb_candidates_find_a_limb_far_from_the_model(body, limb_name):
    """The hull has the limb raised forward; the model has it at rest: the best
    hypothesis puts the far joints within a few centimetres of the truth."""
    limb = LIMBS[limb_name]
    rest = body.standing_pose()
    T = body.forward_kinematics(rest)
    up, lo, end = limb
    A = T[up, :3, 3]
    L1, L2 = (np.linalg.norm(body.segments[s].offset) for s in (lo, end))
    fwd = np.array([0.0, -1.0, 0.0]) if limb_name == "r_arm" else np.array([0.0, -0.7, -0.7])
    e = A + L1 * fwd / np.linalg.norm(fwd)
    w = e + L2 * np.array([0.0, -0.3, 0.95]) / np.linalg.norm([0.0, -0.3, 0.95]) if limb_name == "r_arm" \
        else e + L2 * np.array([0.0, 0.0, -1.0])
    truth = pose_with_limb(body, rest, limb, e, w)
    vox = _voxelise(body, truth)
    cands = limb_candidates(body, rest, vox, limb)
    assert cands, "no hypothesis beats the limb at rest"
    best = body.joints(cands[0][0])
    J = body.joints(truth)
    far = [JOINTS.index(n) for n in (("r_elbow", "r_wrist") if limb_name == "r_arm" else ("l_knee", "l_ankle"))]
    assert np.linalg.norm(best[far] - J[far], axis=1).max() < 0.06
    # the limb already where the hull is: nothing better
    assert all(g < 0.3 * len(vox.centres) for _, g in limb_candidates(body, truth, vox, limb))


def test_capsules_from_one_end_equal_the_full_capsule_test():
    # the fast path skips the points no segment can reach; the bools are the reference's
    from mocap.core.tracking.limb_search import _capsule_cover, _capsules_from, fibonacci_directions

    rng = np.random.default_rng(11)
    for trial in range(5):
        a = rng.normal(size=3)
        b = a + rng.uniform(0.2, 0.5) * fibonacci_directions(200)
        q = a + rng.normal(size=(600, 3)) * 0.4
        # points right on a capsule's surface, where rounding decides
        q[:50] = b[:50] + 0.06 * fibonacci_directions(50)
        r = 0.06
        got = _capsules_from(a, b, q, r)
        ref = _capsule_cover(np.repeat(a[None], len(b), 0), b, q, r)
        assert np.array_equal(got, ref)
        assert got.any() and not got.all()
    assert _capsules_from(a, b[:0], q, r).shape == (0, 600)
    assert _capsules_from(a, b, q[:0], r).shape == (200, 0)


def test_pose_with_trunk_turned_twists_the_upper_body_over_the_legs(body):
    """The trunk turns about its own long axis by the angle asked; neck, head and arms
    turn rigidly with it; each leg is turned back so that its knee and ankle stay where
    they were up to the hip's move round the axis."""
    from scipy.spatial.transform import Rotation

    from mocap.core.model.body_model import SEGMENTS
    from mocap.core.tracking.limb_search import pose_with_trunk_turned

    rng = np.random.default_rng(3)
    pose = body.standing_pose((0.3, 0.1), 0.4)
    rot = np.array(pose.rotations, float, copy=True)
    rot += rng.normal(0.0, 0.3, rot.shape)             # a bent body, not the rest pose
    pose = type(pose)(np.asarray(pose.root_translation, float), rot)
    T = body.forward_kinematics(pose)
    J = body.joints(pose)
    a = np.deg2rad(25.0)
    turned = pose_with_trunk_turned(body, pose, a)
    T2 = body.forward_kinematics(turned)
    J2 = body.joints(turned)
    axis = T[0, :3, 2]
    turn = Rotation.from_rotvec(a * axis).as_matrix()
    o = T[0, :3, 3]
    # the trunk: turned by the angle about its own z through its origin
    assert np.allclose(T2[0, :3, 3], o, atol=1e-12)
    assert np.allclose(T2[0, :3, :3], turn @ T[0, :3, :3], atol=1e-9)
    # the hips move round the axis; neck, head and arms turn rigidly with the trunk
    for name in ("r_thigh", "l_thigh", "neck", "head", "r_upper_arm", "l_hand"):
        i = SEGMENTS.index(name)
        assert np.allclose(T2[i, :3, 3] - o, turn @ (T[i, :3, 3] - o), atol=1e-9), name
    for name in ("neck", "head", "r_upper_arm", "r_forearm", "l_hand"):
        i = SEGMENTS.index(name)
        assert np.allclose(T2[i, :3, :3], turn @ T[i, :3, :3], atol=1e-9), name
    # the knees and ankles stay where they were, but for the hips' move along the bones
    for side in ("r", "l"):
        hip, knee, ankle = (JOINTS.index(f"{side}_{n}") for n in ("hip", "knee", "ankle"))
        moved = np.linalg.norm(J2[hip] - J[hip])
        assert 0.01 < moved < 0.1, moved
        assert np.linalg.norm(J2[knee] - J[knee]) <= moved + 1e-9
        assert np.linalg.norm(J2[ankle] - J[ankle]) <= moved + 1e-9
        # the knee lies on the line from the new hip to the old knee
        d1, d2 = J2[knee] - J2[hip], J[knee] - J2[hip]
        assert np.linalg.norm(np.cross(d1, d2)) < 1e-9 * np.linalg.norm(d2) + 1e-9
