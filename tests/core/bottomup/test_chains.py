"""Chains in eigenspace and registration: labels against the body model's ground truth,
invariance to the eigenvectors' signs and mixing, the node graph, rejection, time."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mocap.core.model.anthropometry import default_model
from mocap.core.bottomup.registration import (failure_poses, key_poses, pose_from_angles, touching_chains,
                                              voxelize_body)
from mocap.core.bottomup.chains import (CHAINS, SEGMENT_CHAIN, ChainConfig, chain_labels_from_segments,
                                        find_chains, register, trunk_blob)
from mocap.core.bottomup.eigenspace import laplacian_eigenmap, voxel_graph

H = 0.025


def _frame(model, pose, h=H):
    vox, seg = voxelize_body(model, pose, h)
    g = voxel_graph(vox, max_gap_m=0.15, min_component=4)
    emap = laplacian_eigenmap(g, dims=6)
    truth = chain_labels_from_segments(seg)[g.keep]
    return emap, truth


@pytest.fixture(scope="module")
def frames():
    out = []
    for stature, build, seed in ((1.75, 1.0, 3), (1.6, 0.85, 4), (1.9, 1.2, 5)):
        model = default_model(stature, build)
        for pose in key_poses(model, 2, seed=seed, voxel_size=H):
            out.append((model, pose) + _frame(model, pose))
    return out


def test_segment_chain_map():
    assert len(SEGMENT_CHAIN) == 15 and CHAINS[0] == "trunk"
    assert np.array_equal(chain_labels_from_segments([0, 1, 2, 5, 8, 11, 14, -1]),
                          [0, 1, 1, 2, 3, 4, 5, -1])


def test_chains_match_ground_truth(frames):
    for model, pose, emap, truth in frames:
        search = find_chains(emap)
        assert search.complete, search.note
        reg = register(search, emap)
        assert reg.ok, reg.reason
        acc = np.mean(reg.labels == truth)
        assert acc >= 0.97
        # every chain is mostly one ground-truth chain, the right one
        for name, ch in reg.chain_of.items():
            assert np.mean(truth[ch.nodes] == CHAINS.index(name)) > 0.97


def test_positions_run_from_the_joint_to_the_tip(frames):
    model, pose, emap, truth = frames[0]
    reg = register(find_chains(emap), emap)
    P = emap.graph.voxels.centres
    J = model.joints(pose)
    # a chain starts where its limb leaves the trunk, about a limb radius from the joint
    # centre inside the body
    for name, joint, near in (("r_arm", 3, 0.10), ("l_leg", 12, 0.11), ("head", 1, 0.11)):
        ch = reg.chain_of[name]
        assert ch.position.min() >= -1e-9 and ch.position.max() <= ch.length + 1e-9
        # position along the chain grows with the distance from the chain's joint
        d = np.linalg.norm(P[ch.nodes] - J[joint], axis=1)
        assert np.corrcoef(ch.position, d)[0, 1] > 0.9
        assert np.all(np.diff(ch.slice_position) > 0)
        assert np.linalg.norm(ch.base - J[joint]) < near


def _transformed(emap, R):
    return dataclasses.replace(emap, vectors=emap.vectors @ R, block=None)


def test_labels_do_not_depend_on_eigenvector_signs_or_mixing(frames):
    rng = np.random.default_rng(0)
    for model, pose, emap, truth in frames[:3]:
        base = register(find_chains(emap), emap).labels
        flips = np.diag(rng.choice([-1.0, 1.0], 6))
        swap = np.eye(6)[:, [1, 0, 3, 2, 5, 4]]                    # order within pairs
        c, s = np.cos(0.9), np.sin(0.9)
        rot = np.eye(6)
        rot[0:2, 0:2] = [[c, -s], [s, c]]                           # mixing within a pair
        rot[2:4, 2:4] = [[c, s], [-s, c]]
        q, _ = np.linalg.qr(rng.standard_normal((6, 6)))            # any orthogonal map
        for R in (flips, swap, rot, q):
            lab = register(find_chains(_transformed(emap, R)), _transformed(emap, R)).labels
            assert np.array_equal(lab, base)


def test_trunk_blob_is_equivariant(frames):
    _, _, emap, truth = frames[0]
    Y = emap.embedding
    c, r = trunk_blob(Y)
    q, _ = np.linalg.qr(np.random.default_rng(1).standard_normal((6, 6)))
    c2, r2 = trunk_blob(Y @ q)
    assert np.allclose(c2, c @ q) and r2 == pytest.approx(r)
    # the blob is the trunk: most trunk voxels inside two radii, no limb voxel
    d = np.linalg.norm(Y - c, axis=1)
    assert np.mean(d[truth == 0] < 2 * r) > 0.8
    assert np.mean(d[truth > 1] < 2 * r) < 0.01


def test_node_graph_is_the_body_graph(frames):
    _, pose, emap, _ = frames[1]
    reg = register(find_chains(emap), emap)
    edges = reg.nodes["edges"]
    assert len(edges) == 6
    assert ("pelvis", "neck", "trunk") in edges
    at_neck = {c for a, b, c in edges if a == "neck"}
    at_pelvis = {c for a, b, c in edges if a == "pelvis"}
    assert at_neck == {"head", "r_arm", "l_arm"} and at_pelvis == {"trunk", "r_leg", "l_leg"}
    # up is up, the axes are orthonormal and right-handed (left = up x front)
    assert reg.up[2] > 0.8
    assert np.allclose(np.cross(reg.up, reg.front), reg.left, atol=1e-6)
    assert abs(reg.up @ reg.front) < 1e-6


def test_front_and_left_follow_the_subject():
    model = default_model(1.75, 1.0)
    ang = {"r_arm_down": 30, "l_arm_down": 30, "r_hip_abd": 12, "l_hip_abd": 12}
    for heading in (0.0, 90.0, 200.0):
        pose = pose_from_angles(model, ang, heading_deg=heading)
        emap, truth = _frame(model, pose)
        reg = register(find_chains(emap), emap)
        assert reg.ok, reg.reason
        a = np.radians(heading)
        # at heading 0 the subject faces -Y and its left is +X; headings turn about +Z
        front = np.array([np.sin(a), -np.cos(a), 0.0])
        left = np.array([np.cos(a), np.sin(a), 0.0])
        assert reg.front @ front > 0.9 and reg.left @ left > 0.9
        assert np.mean(reg.labels == truth) > 0.97


@pytest.mark.parametrize("stature,build", [(1.75, 1.0), (1.6, 0.85)])
def test_poses_built_to_fail_are_rejected(stature, build):
    model = default_model(stature, build)
    for name, pose in failure_poses(model, headings=(40.0,)):
        vox, seg = voxelize_body(model, pose, H)
        truth = chain_labels_from_segments(seg)
        assert touching_chains(vox, truth, model.joints(pose)), f"{name} does not touch"
        g = voxel_graph(vox, max_gap_m=0.15, min_component=4)
        emap = laplacian_eigenmap(g, dims=6)
        reg = register(find_chains(emap), emap)
        assert not reg.ok, f"{name} was registered"
        assert reg.reason
        assert np.all(reg.labels == -1) and np.all(np.isnan(reg.position))


def _curves(reg, P):
    return {name: ch.centres for name, ch in reg.chain_of.items()}


def test_labels_kept_over_time_and_contradictions_reported():
    model = default_model(1.75, 1.0)
    ang = {"r_arm_down": 20, "l_arm_down": 40, "r_elbow": 30, "r_hip_abd": 12, "l_hip_abd": 10}
    p0 = pose_from_angles(model, ang, heading_deg=30.0)
    ang["r_elbow"] = 40
    p1 = pose_from_angles(model, ang, heading_deg=34.0)
    e0, _ = _frame(model, p0)
    e1, t1 = _frame(model, p1)
    r0 = register(find_chains(e0), e0)
    P0 = e0.graph.voxels.centres
    r1 = register(find_chains(e1), e1, previous=r0, previous_chains=_curves(r0, P0))
    assert r1.ok and r1.temporal == "agreed"
    assert np.mean(r1.labels == t1) > 0.97
    # a previous frame whose left and right are swapped: the conflict is reported
    swapped = _curves(r0, P0)
    swapped["r_arm"], swapped["l_arm"] = swapped["l_arm"], swapped["r_arm"]
    r_bad = register(find_chains(e1), e1, previous=r0, previous_chains=swapped)
    assert not r_bad.ok and "previous frame" in r_bad.reason
    # too far from the previous frame to match: decided per frame
    far = {k: v + np.array([2.0, 0.0, 0.0]) for k, v in _curves(r0, P0).items()}
    r_far = register(find_chains(e1), e1, previous=r0, previous_chains=far)
    assert r_far.ok and r_far.temporal == "none"


def test_config_ranges_are_used():
    model = default_model(1.75, 1.0)
    pose = pose_from_angles(model, {"r_arm_down": 30, "l_arm_down": 30, "r_hip_abd": 12,
                                    "l_hip_abd": 12})
    emap, _ = _frame(model, pose)
    strict = ChainConfig(arm_leg_ratio_min=0.85, arm_leg_ratio_max=0.95)
    reg = register(find_chains(emap, strict), emap, strict)
    assert not reg.ok and "arm/leg" in reg.reason


def test_legs_on_the_floor_groups_by_gravity_only_when_it_is_unambiguous():
    from types import SimpleNamespace

    from mocap.core.bottomup.chains import _legs_on_the_floor

    up = np.array([0.0, 0.0, 1.0])
    P = np.array([[0.0, 0.0, 0.02], [0.0, 0.0, 1.7]])        # the hull spans the floor to 1.7 m

    def chains(tips_z, bases_z):
        return ([SimpleNamespace(tip=np.array([0.1 * i, 0.0, z])) for i, z in enumerate(tips_z)],
                np.array([[0.1 * i, 0.0, z] for i, z in enumerate(bases_z)]))

    # an arm hanging against the side (base low, tip at 0.75 m), the feet on the floor
    ch, bases = chains([1.65, 0.75, 1.2, 0.05, 0.08], [1.45, 0.9, 1.35, 0.75, 0.78])
    assert _legs_on_the_floor(ch, P, up, bases) == ([3, 4], [1, 2, 0])
    # a hand down at the floor too (a deep bend): ambiguous, no grouping
    ch, bases = chains([1.0, 0.1, 1.2, 0.05, 0.08], [1.1, 1.0, 1.1, 0.75, 0.78])
    assert _legs_on_the_floor(ch, P, up, bases) is None
    # one foot raised high (a leg out to the side): not two feet on the floor
    ch, bases = chains([1.65, 1.2, 1.2, 0.05, 0.5], [1.45, 1.35, 1.35, 0.75, 0.8])
    assert _legs_on_the_floor(ch, P, up, bases) is None
    # the "legs" attach above the others (upside down): no grouping
    ch, bases = chains([1.65, 1.2, 1.2, 0.05, 0.08], [0.5, 0.5, 0.5, 1.4, 1.4])
    assert _legs_on_the_floor(ch, P, up, bases) is None


def test_a_straight_leg_with_a_long_shoe_is_not_a_bent_knee():
    from types import SimpleNamespace

    from mocap.core.bottomup.chains import _knee_direction, _to_ankle

    up = np.array([0.0, 0.0, 1.0])
    # a straight leg from the crotch (0.72 m) down to the ankle (0.08 m), then a 0.28 m shoe
    # along +y on the floor: the chain's slices every 2 cm, base to tip
    leg_z = np.arange(0.72, 0.08, -0.02)
    shoe_y = np.arange(0.02, 0.30, 0.02)
    centres = np.concatenate([np.c_[np.zeros_like(leg_z), np.zeros_like(leg_z), leg_z],
                              np.c_[np.zeros_like(shoe_y), shoe_y, np.full_like(shoe_y, 0.04)]])
    s = np.concatenate([0.72 - leg_z, 0.64 + shoe_y])
    leg = SimpleNamespace(slice_position=s, centres=centres, length=float(s[-1] + 0.01))
    assert abs(_to_ankle(leg, up) - 0.62) < 0.03
    assert np.linalg.norm(_knee_direction(leg, up)) < 0.05          # straight: no bend
    # the same leg bent 60 deg at the knee (thigh forward): a bend towards the front
    thigh = np.c_[np.zeros(16), -np.sin(np.radians(60)) * np.arange(16)[::-1] * 0.02, 0.4 + np.arange(16)[::-1] * 0.01]
    bent = SimpleNamespace(slice_position=s, centres=np.concatenate([thigh, centres[16:]]), length=leg.length)
    assert np.linalg.norm(_knee_direction(bent, up)) > 0.5
