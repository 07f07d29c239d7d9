"""Build Model and Bake: bones, rigid binding, keys on every frame, poses reproduced."""
from __future__ import annotations

import numpy as np
import pytest

RIGIFY_NAMES = {"spine", "neck", "head", "upper_arm.L", "forearm.L", "hand.L", "upper_arm.R", "forearm.R",
                "hand.R", "thigh.L", "shin.L", "foot.L", "thigh.R", "shin.R", "foot.R"}


def _world_matrices(arm_obj):
    """(B, 4, 4) evaluated pose matrices in world space, model segment order."""
    return np.array([np.array(arm_obj.matrix_world @ pb.matrix) for pb in arm_obj.pose.bones])


def _pose_bones_in_model_order(ext, arm_obj, model):
    names = [ext.blender_convert.bone_name(s.name) for s in model.segments]
    return [arm_obj.pose.bones[n] for n in names]


@pytest.fixture
def built(ext, scene):
    model = ext.anthropometry.default_model(1.80, 1.1)
    arm_obj, mesh_obj = ext.armature.build_body(scene, model)
    return model, arm_obj, mesh_obj


def test_build_model_operator_default_model(ext, scene):
    import bpy

    scene.mocap.stature = 1.62
    assert bpy.ops.mocap.build_model() == {'FINISHED'}
    arm = scene.mocap.armature
    assert arm is not None and arm.type == 'ARMATURE'
    assert len(arm.data.bones) == 15
    assert {b.name for b in arm.data.bones} == RIGIFY_NAMES
    assert ext.armature.model_of(arm).stature == pytest.approx(1.62, abs=1e-6)
    # mirroring tools recognise the names
    for b in arm.data.bones:
        flipped = bpy.utils.flip_name(b.name)
        assert flipped in arm.data.bones, b.name


def test_build_model_operator_from_json_and_bad_file(ext, scene, tmp_path):
    import bpy

    model = ext.anthropometry.default_model(1.9, 0.9)
    model.save_json(tmp_path / "model.json")
    scene.mocap.model_path = str(tmp_path / "model.json")
    assert bpy.ops.mocap.build_model() == {'FINISHED'}
    assert ext.armature.model_of(scene.mocap.armature) == model
    (tmp_path / "bad.json").write_text("{}")
    scene.mocap.model_path = str(tmp_path / "bad.json")
    with pytest.raises(RuntimeError, match="bad.json") as info:
        bpy.ops.mocap.build_model()
    assert "Traceback" not in str(info.value)


def test_bone_hierarchy_and_rest_matrices(ext, built):
    model, arm_obj, _ = built
    bones = arm_obj.data.bones
    bc = ext.blender_convert
    for s in model.segments:
        b = bones[bc.bone_name(s.name)]
        parent = model.segments[s.parent] if s.parent >= 0 else None
        assert (b.parent.name if b.parent else None) == (bc.bone_name(parent.name) if parent else None)
    assert bones["forearm.L"].use_connect and bones["shin.R"].use_connect and bones["head"].use_connect
    assert not bones["upper_arm.L"].use_connect and not bones["thigh.R"].use_connect
    # Blender's rest matrices (head, tail, roll as Blender resolves them) equal core's
    br = bc.bone_rest(model, ext.armature.rest_root_of(arm_obj))
    for i, name in enumerate(br.names):
        np.testing.assert_allclose(np.array(bones[name].matrix_local), br.matrices[i], atol=2e-6)
    # the rest pose stands on the floor, facing -Y, left arm on +X
    assert br.heads[br.names.index("hand.L")][0] > 0.5
    assert bones["foot.L"].tail_local[1] < bones["foot.L"].head_local[1]


def test_mesh_is_rigidly_bound(ext, built):
    model, arm_obj, mesh_obj = built
    names = {vg.index: vg.name for vg in mesh_obj.vertex_groups}
    assert set(names.values()) == RIGIFY_NAMES
    verts = mesh_obj.data.vertices
    assert len(verts) > 1000
    for i in range(0, len(verts), 97):
        v = verts[i]
        assert len(v.groups) == 1 and v.groups[0].weight == 1.0
    mods = [m for m in mesh_obj.modifiers if m.type == 'ARMATURE']
    assert len(mods) == 1 and mods[0].object == arm_obj
    assert mesh_obj.parent == arm_obj


def test_bake_keys_every_frame_and_reproduces_the_poses(ext, built):
    import bpy

    model, arm_obj, mesh_obj = built
    n = 48
    tr, rv = ext.smooth_motion(n, seed=3, spin=5 * np.pi)
    seq = ext.poses.PoseSequence(np.arange(n) + 7, tr, rv, None, fps=30.0)
    scene = bpy.context.scene
    res = ext.bake.bake(arm_obj, model, seq, take_name="walk", frame_start=1,
                        rest_root=ext.armature.rest_root_of(arm_obj), scene=scene)
    assert res.frames == n and res.fcurves == 15 * 4 + 3
    assert (scene.frame_start, scene.frame_end) == (8, 8 + n - 1)
    action = arm_obj.animation_data.action
    assert action.name == "walk" and action == res.action
    from bpy_extras import anim_utils

    if bpy.app.version >= (4, 4, 0):        # layered actions: the slot's channelbag
        bag = anim_utils.action_get_channelbag_for_slot(action, arm_obj.animation_data.action_slot)
        fcurves = list(bag.fcurves)
    else:
        fcurves = list(action.fcurves)
    assert len(fcurves) == 63
    expected = np.arange(n, dtype=np.float32) + 8
    for fc in fcurves:
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        np.testing.assert_array_equal(co[0::2], expected)
    # quaternion keys never jump hemispheres (the trunk spins 2.5 turns)
    q = np.stack([np.array([fc.evaluate(f) for f in expected]) for fc in fcurves
                  if fc.data_path.endswith("rotation_quaternion")], 1).reshape(n, 15, 4)
    assert np.sum(q[1:] * q[:-1], axis=-1).min() > 0.9
    # NLA: one track for the take, holding the action
    tracks = list(arm_obj.animation_data.nla_tracks)
    assert [t.name for t in tracks] == ["walk"]
    assert tracks[0].strips[0].action == action and tracks[0].strips[0].frame_start == 8

    # joints and mesh at several frames equal core's forward kinematics and mesh
    for k in (0, 13, 30, n - 1):
        scene.frame_set(int(expected[k]))
        pose = seq.pose(k)
        T = model.forward_kinematics(pose)
        P = _world_matrices(arm_obj)
        order = [arm_obj.pose.bones.find(ext.blender_convert.bone_name(s.name)) for s in model.segments]
        P = P[order]
        np.testing.assert_allclose(P[:, :3, 3], T[:, :3, 3], atol=2e-5)
        np.testing.assert_allclose(P[:, :3, :3], T[:, :3, :3] @ ext.blender_convert.BONE_FROM_SEGMENT, atol=2e-5)
        dg = bpy.context.evaluated_depsgraph_get()
        ev = mesh_obj.evaluated_get(dg)
        me = ev.to_mesh()
        co = np.empty(3 * len(me.vertices), dtype=np.float32)
        me.vertices.foreach_get("co", co)
        world = co.reshape(-1, 3) @ np.array(ev.matrix_world)[:3, :3].T + np.array(ev.matrix_world)[:3, 3]
        ev.to_mesh_clear()
        ref = model.mesh(pose, n_around=24, n_along=16).vertices
        np.testing.assert_allclose(world, ref, atol=5e-5)


def test_bake_moves_the_arms_with_the_shoulder_girdle(ext, built):
    import bpy

    model, arm_obj, _ = built
    n = 10
    tr, rv = ext.smooth_motion(n, seed=5)
    shift = np.random.default_rng(6).normal(scale=0.03, size=(n, 2, 3))
    seq = ext.poses.PoseSequence(np.arange(n), tr, rv, None, fps=30.0, shoulder_shift=shift)
    res = ext.bake.bake(arm_obj, model, seq, take_name="reach", frame_start=1,
                        rest_root=ext.armature.rest_root_of(arm_obj), scene=bpy.context.scene)
    assert res.fcurves == 15 * 4 + 3 + 2 * 3          # the upper arms' locations are keyed
    order = [arm_obj.pose.bones.find(ext.blender_convert.bone_name(s.name)) for s in model.segments]
    for k in (0, 4, n - 1):
        bpy.context.scene.frame_set(k + 1)
        T = model.forward_kinematics(seq.pose(k))
        P = _world_matrices(arm_obj)[order]
        np.testing.assert_allclose(P[:, :3, 3], T[:, :3, 3], atol=2e-5)
        np.testing.assert_allclose(P[:, :3, :3], T[:, :3, :3] @ ext.blender_convert.BONE_FROM_SEGMENT, atol=2e-5)
    # and the elbows are where the shifted shoulders put them, not where a rigid trunk would
    rigid = model.forward_kinematics(ext.body_model.Pose(tr[n - 1], rv[n - 1]))
    assert np.linalg.norm(P[4, :3, 3] - rigid[4, :3, 3]) > 0.01


def test_second_take_gets_its_own_track(ext, built):
    model, arm_obj, _ = built
    rest = ext.armature.rest_root_of(arm_obj)
    for name, seed in (("take_a", 1), ("take_b", 2)):
        tr, rv = ext.smooth_motion(20, seed=seed)
        ext.bake.bake(arm_obj, model, ext.poses.PoseSequence(np.arange(20), tr, rv, None),
                      take_name=name, rest_root=rest)
    tracks = {t.name: t for t in arm_obj.animation_data.nla_tracks}
    assert set(tracks) == {"take_a", "take_b"}
    assert tracks["take_a"].mute and not tracks["take_b"].mute
    assert arm_obj.animation_data.action.name == "take_b"


def test_bake_operator_from_poses_json(ext, scene, tmp_path):
    import bpy

    assert bpy.ops.mocap.build_model() == {'FINISHED'}
    tr, rv = ext.smooth_motion(30, seed=4)
    take = tmp_path / "my_take"
    take.mkdir()
    ext.poses.write_poses_json(take / "poses.json", ext.poses.PoseSequence(np.arange(30), tr, rv, None, fps=60))
    scene.mocap.poses_path = str(take / "poses.json")
    assert bpy.ops.mocap.bake() == {'FINISHED'}
    arm = scene.mocap.armature
    assert arm.animation_data.action.name == "my_take"
    assert scene.render.fps == 60 and (scene.frame_start, scene.frame_end) == (1, 30)
    scene.mocap.poses_path = str(tmp_path / "missing.json")
    with pytest.raises(RuntimeError, match="missing.json: poses file not found"):
        bpy.ops.mocap.bake()
    assert len(bpy.data.actions) == 1


def test_bake_refuses_foreign_armatures(ext, scene):
    import bpy

    arm = bpy.data.objects.new("plain", bpy.data.armatures.new("plain"))
    scene.collection.objects.link(arm)
    scene.mocap.armature = arm
    scene.mocap.poses_path = "/nonexistent/poses.json"
    with pytest.raises(RuntimeError, match="poses file not found|not a mocap armature"):
        bpy.ops.mocap.bake()


def test_cancelled_bake_leaves_no_action(ext, built):
    import bpy

    model, arm_obj, _ = built
    tr, rv = ext.smooth_motion(10)
    gen = ext.bake.bake_iter(arm_obj, model, ext.poses.PoseSequence(np.arange(10), tr, rv, None),
                             take_name="x", rest_root=ext.armature.rest_root_of(arm_obj))
    for _ in range(4):
        next(gen)
    gen.close()
    assert "x" not in bpy.data.actions
    assert arm_obj.animation_data.action is None
