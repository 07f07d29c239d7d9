"""Retarget to Active Armature: target rigs built in code (Mixamo, Unreal, Rigify names) in
an A-pose, with other bone rolls and proportions and an object transform; the target's
bones, re-read from Blender after retargeting, point where the mocap bones point."""
from __future__ import annotations

import numpy as np
import pytest

N = 8


def _bake_source(ext, scene):
    model = ext.anthropometry.default_model(1.75, 1.0)
    arm, _ = ext.armature.build_body(scene, model)
    tr, rv = ext.smooth_motion(N, seed=3)
    seq = ext.poses.PoseSequence(np.arange(N), tr, rv, None, fps=30.0)
    ext.bake.bake(arm, model, seq, take_name="src", rest_root=ext.armature.rest_root_of(arm), scene=scene)
    return arm


def _build_target(scene, source, bones: dict, *, a_pose_deg=40.0, scale=0.85, seed=0):
    """An armature with ``bones`` (mocap bone -> target name), an unmapped top bone and two
    extra spine bones, arms in an A-pose, random rolls, shorter proportions, and an object
    turned and moved."""
    import bpy
    from mathutils import Matrix

    rng = np.random.default_rng(seed)
    arm = bpy.data.armatures.new("Character")
    obj = bpy.data.objects.new("Character", arm)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    eb = arm.edit_bones
    src = {b.name: b for b in source.data.bones}

    def head(n):
        return np.array(src[n].head_local) * scale

    def tail(n):
        return np.array(src[n].tail_local) * scale

    def new(name, h, t, parent=None):
        b = eb.new(name)
        b.head, b.tail = [float(v) for v in h], [float(v) for v in t]
        b.roll = float(rng.uniform(-np.pi, np.pi))
        if parent is not None:
            b.parent = eb[parent]
        return b

    new("root_top", [0, 0, 0], [0, 0.2, 0])
    hips = new(bones["spine"], head("spine"), head("spine") + [0, 0, 0.1], "root_top")
    mid = new("chest_a", hips.tail, head("spine") + 0.5 * (head("neck") - head("spine")), bones["spine"])
    top = new("chest_b", mid.tail, head("neck"), "chest_a")
    new(bones["neck"], head("neck"), tail("neck"), "chest_b")
    new(bones["head"], tail("neck"), tail("head"), bones["neck"])
    for s, sgn in (("L", 1.0), ("R", -1.0)):
        a = np.radians(a_pose_deg)
        d = np.array([sgn * np.cos(a), 0.0, -np.sin(a)])
        sh = head(f"upper_arm.{s}")
        l1 = np.linalg.norm(tail(f"upper_arm.{s}") - sh)
        l2 = np.linalg.norm(tail(f"forearm.{s}") - tail(f"upper_arm.{s}"))
        new(bones[f"upper_arm.{s}"], sh, sh + l1 * d, "chest_b")
        new(bones[f"forearm.{s}"], sh + l1 * d, sh + (l1 + l2) * d, bones[f"upper_arm.{s}"])
        new(bones[f"hand.{s}"], sh + (l1 + l2) * d, sh + (l1 + l2 + 0.08) * d, bones[f"forearm.{s}"])
        new(bones[f"thigh.{s}"], head(f"thigh.{s}"), head(f"shin.{s}"), bones["spine"])
        new(bones[f"shin.{s}"], head(f"shin.{s}"), head(f"foot.{s}"), bones[f"thigh.{s}"])
        new(bones[f"foot.{s}"], head(f"foot.{s}"), tail(f"foot.{s}"), bones[f"shin.{s}"])
    del top
    bpy.ops.object.mode_set(mode='OBJECT')
    obj.matrix_world = Matrix.Translation((1.5, -0.5, 0.0)) @ Matrix.Rotation(0.7, 4, 'Z')
    return obj


@pytest.mark.parametrize("map_name", ["mixamo", "unreal", "rigify_metarig"])
def test_retarget_operator_directions_within_a_degree(ext, scene, map_name):
    import bpy

    core_rt = ext.mod("core.animation.retarget")
    bones = core_rt.load_map(map_name).bones
    src = _bake_source(ext, scene)
    tgt = _build_target(scene, src, bones)
    scene.mocap.armature = src
    for o in scene.objects:
        o.select_set(False)
    tgt.select_set(True)
    bpy.context.view_layer.objects.active = tgt
    assert bpy.ops.mocap.retarget(bone_map=map_name) == {'FINISHED'}
    assert tgt.animation_data.action is not None
    worst = 0.0
    for f in (scene.frame_start, scene.frame_start + 3, scene.frame_end):
        scene.frame_set(f)
        for s, t in bones.items():
            ps, pt = src.pose.bones[s], tgt.pose.bones[t]
            ds = np.array(src.matrix_world @ ps.tail) - np.array(src.matrix_world @ ps.head)
            dt = np.array(tgt.matrix_world @ pt.tail) - np.array(tgt.matrix_world @ pt.head)
            c = ds @ dt / (np.linalg.norm(ds) * np.linalg.norm(dt))
            worst = max(worst, float(np.degrees(np.arccos(np.clip(c, -1, 1)))))
    assert worst < 1.0, worst


def test_retarget_operator_reports_a_wrong_map(ext, scene):
    import bpy

    src = _bake_source(ext, scene)
    tgt = _build_target(scene, src, ext.mod("core.animation.retarget").load_map("mixamo").bones)
    scene.mocap.armature = src
    bpy.context.view_layer.objects.active = tgt
    with pytest.raises(RuntimeError, match="lacks the map's root bone 'pelvis'"):
        bpy.ops.mocap.retarget(bone_map="unreal")      # reported as an error, {'CANCELLED'}
    assert tgt.animation_data is None or tgt.animation_data.action is None
