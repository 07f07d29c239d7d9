"""The shipped Rigify maps against real Rigify rigs, built headless with the Rigify that
ships inside Blender (and the PyPI bpy): the Human metarig, the rig generated from it,
and a game-engine-style skeleton of that rig's DEF bones.

After retargeting, re-read from Blender: every mapped bone points where its mocap bone
points (within 1 deg; on the generated rig also the DEF bones that deform the mesh, so
the IK/FK switches the map sets really hand the limbs to the FK controls); the root bone
turns as the mocap root turns; and with straight legs and an upright trunk the root moves
by the mocap root's displacement times the legs' length ratio and each ankle rises and
sinks by the mocap ankle's times that ratio from its rest height (a planted mocap foot
stays planted)."""
from __future__ import annotations

import numpy as np
import pytest

N = 8
SIDES = ("L", "R")
LIMBS = ("upper_arm", "forearm", "hand", "thigh", "shin", "foot")


@pytest.fixture(scope="module")
def rigify_blend(ext, tmp_path_factory):
    """A .blend with the Human metarig ('metarig') and the rig generated from it ('rig')."""
    import addon_utils
    import bpy

    was_enabled = addon_utils.check("rigify")[1]
    if addon_utils.enable("rigify", default_set=True) is None:
        pytest.skip("this Blender has no Rigify")
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.object.armature_human_metarig_add()
    assert bpy.context.object.name == "metarig"
    bpy.ops.pose.rigify_generate()
    assert "rig" in bpy.data.objects
    path = tmp_path_factory.mktemp("rigify") / "rigify.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    yield path
    bpy.ops.wm.read_homefile(use_empty=True)
    if not was_enabled:
        addon_utils.disable("rigify", default_set=True)


def _source(ext, scene, *, straight=False, seed=3):
    model = ext.anthropometry.default_model(1.75, 1.0)
    arm, _ = ext.armature.build_body(scene, model)
    tr, rv = ext.smooth_motion(N, seed=seed)
    if straight:                     # upright trunk, straight knees, the pelvis bobbing 8 cm
        rv[:, 0] = 0.0
        rv[:, (10, 13)] = 0.0
        tr[:, 2] += 0.08 * np.sin(np.linspace(0, np.pi, N))
    seq = ext.poses.PoseSequence(np.arange(N), tr, rv, None, fps=30.0)
    ext.bake.bake(arm, model, seq, take_name="src", rest_root=ext.armature.rest_root_of(arm), scene=scene)
    return arm


def _world(obj):
    """{bone: (rest 4x4, posed 4x4)} in world space at the current frame."""
    M = np.array(obj.matrix_world)
    return {pb.name: (M @ np.array(pb.bone.matrix_local), M @ np.array(pb.matrix)) for pb in obj.pose.bones}


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1))))


def _rot_angle(A, B) -> float:
    """Angle (deg) of the rotation between the rotation parts of A and B."""
    R = A[:3, :3] / np.linalg.norm(A[:3, 0]) @ (B[:3, :3] / np.linalg.norm(B[:3, 0])).T
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def _leg_length(bones, thigh, shin, foot) -> float:
    h = [bones[b][0][:3, 3] for b in (thigh, shin, foot)]
    return float(np.linalg.norm(h[1] - h[0]) + np.linalg.norm(h[2] - h[1]))


def _check_retarget(scene, src, tgt, pairs, root_pair, legs, *, straight: bool):
    """pairs: (mocap bone, target bone) whose directions must agree; root_pair: (mocap
    root, target bone turning with it); legs: {side: (thigh, shin, foot) target bones}."""
    worst_dir = worst_rot = worst_foot = worst_root = 0.0
    s0, t0 = None, None
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        S, T = _world(src), _world(tgt)
        for s, t in pairs:
            worst_dir = max(worst_dir, _angle(S[s][1][:3, 1], T[t][1][:3, 1]))
        rs, rt = root_pair
        d_src = S[rs][1] @ np.linalg.inv(S[rs][0])          # the world turn of each root from rest
        d_tgt = T[rt][1] @ np.linalg.inv(T[rt][0])
        worst_rot = max(worst_rot, _rot_angle(d_src, d_tgt))
        if straight:
            if s0 is None:
                ls = np.mean([_leg_length(S, f"thigh.{x}", f"shin.{x}", f"foot.{x}") for x in SIDES])
                lt = np.mean([_leg_length(T, *legs[x]) for x in SIDES])
                scale = lt / ls
                s0, t0 = S, T
            # the root's motion (the hips ride on it) from the first frame, scaled
            disp_s = S[rs][1][:3, 3] - s0[rs][1][:3, 3]
            disp_t = T[legs["L"][0]][1][:3, 3] - t0[legs["L"][0]][1][:3, 3]
            worst_root = max(worst_root, float(np.linalg.norm(disp_t - scale * disp_s)))
            for x in SIDES:
                rise_s = S[f"foot.{x}"][1][2, 3] - S[f"foot.{x}"][0][2, 3]
                rise_t = T[legs[x][2]][1][2, 3] - T[legs[x][2]][0][2, 3]
                worst_foot = max(worst_foot, abs(rise_t - scale * rise_s))
    assert worst_dir < 1.0, f"bone directions off by {worst_dir:.3f} deg"
    assert worst_rot < 1.0, f"root turn off by {worst_rot:.3f} deg"
    if straight:
        assert 0.5 < scale < 2.0
        assert worst_root < 2e-3, f"root displacement off by {1000 * worst_root:.2f} mm"
        assert worst_foot < 2e-3, f"ankle heights off by {1000 * worst_foot:.2f} mm"


def _load(ext, scene, path, name, bone_map):
    rt = ext.mod("addon.retarget_ops")
    tgt, _ = rt.load_character(scene, path, object_name=name, bone_map=bone_map)
    from mathutils import Matrix

    tgt.matrix_world = Matrix.Translation((1.2, 0.4, 0.0)) @ Matrix.Rotation(-0.6, 4, 'Z')
    return tgt


@pytest.mark.parametrize("straight", [False, True])
def test_rigify_metarig(ext, scene, rigify_blend, straight):
    rt = ext.mod("addon.retarget_ops")
    src = _source(ext, scene, straight=straight)
    tgt = _load(ext, scene, rigify_blend, None, "rigify_metarig")     # picked by the map's bones
    assert tgt.name == "metarig"
    bmap = ext.mod("core.animation.retarget").load_map("rigify_metarig")
    rt.retarget(scene, src, tgt, "auto")
    assert "(rigify_metarig," in tgt.animation_data.action["mocap_retarget"]   # detected
    pairs = [(s, t) for s, t in bmap.bones.items() if s != "spine"]
    legs = {x: (f"thigh.{x}", f"shin.{x}", f"foot.{x}") for x in SIDES}
    _check_retarget(scene, src, tgt, pairs, ("spine", "spine"), legs, straight=straight)


@pytest.mark.parametrize("straight", [False, True])
def test_rigify_generated_rig_fk_controls_drive_the_deform_bones(ext, scene, rigify_blend, straight):
    rt = ext.mod("addon.retarget_ops")
    src = _source(ext, scene, straight=straight)
    tgt = _load(ext, scene, rigify_blend, "rig", "rigify")
    bmap = ext.mod("core.animation.retarget").load_map("rigify")
    assert rt._constrained(tgt)                         # solved through Blender's evaluation
    action = rt.retarget(scene, src, tgt, "auto")       # detected: the FK controls, not the DEF bones
    assert "(rigify," in action["mocap_retarget"]
    assert tgt.pose.bones["upper_arm_parent.L"]["IK_FK"] == 1.0
    pairs = [(s, t) for s, t in bmap.bones.items() if s != "spine"]
    pairs += [(f"{b}.{x}", f"DEF-{b}.{x}") for b in LIMBS for x in SIDES]      # what deforms the mesh
    legs = {x: (f"DEF-thigh.{x}", f"DEF-shin.{x}", f"DEF-foot.{x}") for x in SIDES}
    _check_retarget(scene, src, tgt, pairs, ("spine", "DEF-spine"), legs, straight=straight)


def _def_skeleton(scene, rigify_blend):
    """An armature of the generated rig's DEF bones only, each parented to its nearest DEF
    ancestor (what a game-engine export of a Rigify character holds)."""
    import bpy

    with bpy.data.libraries.load(str(rigify_blend), link=False) as (src_lib, dst):
        dst.objects = ["rig"]
    rig = dst.objects[0]
    bones = {}
    for b in rig.data.bones:
        if b.name.startswith("DEF-"):
            p = b.parent
            while p is not None and not p.name.startswith("DEF-"):
                p = p.parent
            bones[b.name] = (tuple(b.head_local), tuple(b.tail_local), b.matrix_local.copy(), p.name if p else None)
    arm = bpy.data.armatures.new("game_rig")
    obj = bpy.data.objects.new("game_rig", arm)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    for name, (h, t, M, _) in bones.items():
        eb = arm.edit_bones.new(name)
        eb.head, eb.tail = h, t
        eb.align_roll(M.col[2][:3])
    for name, (_, _, _, p) in bones.items():
        if p is not None:
            arm.edit_bones[name].parent = arm.edit_bones[p]
    bpy.ops.object.mode_set(mode='OBJECT')
    bpy.data.objects.remove(rig)
    return obj


def test_rigify_def_skeleton(ext, scene, rigify_blend):
    rt = ext.mod("addon.retarget_ops")
    src = _source(ext, scene)
    tgt = _def_skeleton(scene, rigify_blend)
    assert not rt._constrained(tgt) and len(tgt.data.bones) > 50
    bmap = ext.mod("core.animation.retarget").load_map("rigify_def")
    action = rt.retarget(scene, src, tgt, "auto")
    assert "(rigify_def," in action["mocap_retarget"]
    pairs = [(s, t) for s, t in bmap.bones.items() if s != "spine"]
    legs = {x: (f"DEF-thigh.{x}", f"DEF-shin.{x}", f"DEF-foot.{x}") for x in SIDES}
    _check_retarget(scene, src, tgt, pairs, ("spine", "DEF-spine"), legs, straight=False)


def test_headless_bake_onto_the_generated_rig_exports_its_deform_skeleton(ext, scene, rigify_blend, tmp_path):
    """``mocap bake --target rigify.blend --map rigify``: the generated rig goes out as its
    deforming skeleton (glTF: DEF bones only; FBX: with their non-deform ancestors), and
    both re-import with the DEF limbs pointing where the mocap limbs point (1 deg) and
    every DEF bone where the .blend has it (1 mm)."""
    import bpy

    tr, rv = ext.smooth_motion(N, seed=5)
    poses = tmp_path / "poses.json"
    ext.poses.write_poses_json(poses, ext.poses.PoseSequence(np.arange(N), tr, rv, None, fps=30.0))
    out = tmp_path / "out"
    assert ext.headless.main(["bake", "--poses", str(poses), "--out", str(out), "--outputs", "blend,glb,fbx",
                              "--target", str(rigify_blend), "--map", "rigify"]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out / "take.blend"))
    sc = bpy.context.scene
    src, rig = sc.objects["Mocap"], sc.objects["rig"]
    pairs = [(f"{b}.{x}", f"DEF-{b}.{x}") for b in LIMBS for x in SIDES]
    frames = (sc.frame_start, sc.frame_start + 3, sc.frame_end)
    want = {}
    for f in frames:
        sc.frame_set(f)
        S, T = _world(src), _world(rig)
        want[f] = ({s: S[s][1][:3, 1] for s, _ in pairs},
                   {b.name: T[b.name][1][:3, 3] for b in rig.data.bones if b.use_deform})
    formats = ("glb", "fbx")
    if bpy.app.version < ext.headless.GLTF_RETARGET_MIN:
        # that Blender's glTF exporter mis-exports a retargeted character: not written
        assert not (out / "take_retargeted.glb").exists()
        formats = ("fbx",)
    for fmt in formats:
        bpy.ops.wm.read_homefile(use_empty=True)
        sc = bpy.context.scene
        sc.render.fps, sc.render.fps_base = 30, 1.0
        if fmt == "fbx":
            bpy.ops.import_scene.fbx(filepath=str(out / "take_retargeted.fbx"), anim_offset=0.0)
        else:
            bpy.ops.import_scene.gltf(filepath=str(out / "take_retargeted.glb"))
        arm = next(o for o in sc.objects if o.type == 'ARMATURE')
        names = {b.name for b in arm.data.bones}
        assert names >= set(want[frames[0]][1]) and "upper_arm_fk.L" not in names, fmt
        if fmt == "glb":
            assert all(n.startswith("DEF-") for n in names)
        worst_dir = worst_pos = 0.0
        for f in frames:
            sc.frame_set(f)
            A = _world(arm)
            for s, t in pairs:
                pb = arm.pose.bones[t]
                d = np.array(arm.matrix_world @ pb.tail) - np.array(arm.matrix_world @ pb.head)
                worst_dir = max(worst_dir, _angle(want[f][0][s], d))
            for b, h in want[f][1].items():
                worst_pos = max(worst_pos, float(np.linalg.norm(A[b][1][:3, 3] - h)))
        assert worst_dir < 1.0 and worst_pos < 1e-3, (fmt, worst_dir, worst_pos)
