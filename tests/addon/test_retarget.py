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


def _build_target(scene, source, bones: dict, *, a_pose_deg=40.0, scale=0.85, seed=0, fbx_like=False):
    """An armature with ``bones`` (mocap bone -> target name), an unmapped top bone and two
    extra spine bones, arms in an A-pose, random rolls, shorter proportions, and an object
    turned and moved; ``fbx_like``: as an FBX import gives it (bones in centimetres, Y up,
    the object turned 90 deg about X and scaled 0.01)."""
    import bpy
    from mathutils import Matrix

    world = Matrix.Translation((1.5, -0.5, 0.0)) @ Matrix.Rotation(0.7, 4, 'Z')
    if fbx_like:
        world = world @ Matrix.Rotation(np.pi / 2, 4, 'X') @ Matrix.Scale(0.01, 4)
    to_arm = np.linalg.inv(np.array(world))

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
        h = (to_arm @ np.append(np.asarray(h, float), 1.0))[:3]
        t = (to_arm @ np.append(np.asarray(t, float), 1.0))[:3]
        b.head, b.tail = [float(v) for v in h], [float(v) for v in t]
        b.roll = float(rng.uniform(-np.pi, np.pi))
        if parent is not None:
            b.parent = eb[parent]
        return b

    new("root_top", [0, 0, 0], [0, 0.2, 0])
    chest = head("spine") + 0.5 * (head("neck") - head("spine"))
    new(bones["spine"], head("spine"), head("spine") + [0, 0, 0.1], "root_top")
    new("chest_a", head("spine") + [0, 0, 0.1], chest, bones["spine"])
    new("chest_b", chest, head("neck"), "chest_a")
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
    bpy.ops.object.mode_set(mode='OBJECT')
    obj.matrix_world = world
    return obj


@pytest.mark.parametrize("map_name,fbx_like", [("mixamo", False), ("mixamo", True), ("unreal", False),
                                               ("rigify_metarig", False)])
def test_retarget_operator_directions_within_a_degree(ext, scene, map_name, fbx_like):
    import bpy

    core_rt = ext.mod("core.animation.retarget")
    bones = core_rt.load_map(map_name).bones
    src = _bake_source(ext, scene)
    tgt = _build_target(scene, src, bones, fbx_like=fbx_like)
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
    # the legs and hips are the mocap's scaled by 0.85: the root and the ankles move by
    # 0.85 times the mocap's motion, in the world (whatever the character object's transform)
    names = [("spine", bones["spine"]), ("foot.L", bones["foot.L"]), ("foot.R", bones["foot.R"])]

    def heads(f):
        scene.frame_set(f)
        return np.array([[np.array(o.matrix_world @ o.pose.bones[b].head) for o, b in ((src, s), (tgt, t))]
                         for s, t in names])
    h0 = heads(scene.frame_start)
    for f in (scene.frame_start + 3, scene.frame_end):
        d = heads(f) - h0
        assert np.abs(d[:, 1] - 0.85 * d[:, 0]).max() < 1e-3, d
        assert np.abs(d[:, 0]).max() > 0.05                        # the mocap did move


def test_retarget_operator_reports_a_wrong_map(ext, scene):
    import bpy

    src = _bake_source(ext, scene)
    tgt = _build_target(scene, src, ext.mod("core.animation.retarget").load_map("mixamo").bones)
    scene.mocap.armature = src
    bpy.context.view_layer.objects.active = tgt
    with pytest.raises(RuntimeError, match="lacks the map's root bone 'pelvis'"):
        bpy.ops.mocap.retarget(bone_map="unreal")      # reported as an error, {'CANCELLED'}
    assert tgt.animation_data is None or tgt.animation_data.action is None


def _rename(obj, old, new):
    obj.data.bones[old].name = new


def _directions_worst(scene, src, tgt, pairs, frames):
    worst = 0.0
    for f in frames:
        scene.frame_set(f)
        for s, t in pairs:
            ps, pt = src.pose.bones[s], tgt.pose.bones[t]
            ds = np.array(src.matrix_world @ ps.tail) - np.array(src.matrix_world @ ps.head)
            dt = np.array(tgt.matrix_world @ pt.tail) - np.array(tgt.matrix_world @ pt.head)
            c = ds @ dt / (np.linalg.norm(ds) * np.linalg.norm(dt))
            worst = max(worst, float(np.degrees(np.arccos(np.clip(c, -1, 1)))))
    return worst


def test_panel_edit_save_and_missing_bones(ext, scene, tmp_path):
    """The Retarget panel's flow: a map that names a bone the character lacks stops with
    the bone's name; Edit Map fills the pairs, one is renamed to the character's bone, the
    edited map retargets; Save Map writes a TOML that reads back and is used from then on."""
    import bpy

    core_rt = ext.mod("core.animation.retarget")
    bones = core_rt.load_map("mixamo").bones
    src = _bake_source(ext, scene)
    tgt = _build_target(scene, src, bones)
    _rename(tgt, "mixamorig:LeftHand", "hand_left_custom")
    scene.mocap.armature = src
    bpy.context.view_layer.objects.active = tgt
    assert hasattr(bpy.types, "MOCAP_PT_retarget")
    s = scene.mocap.retarget
    s.bone_map = 'mixamo'
    with pytest.raises(RuntimeError, match=r"lacks 1 bone\(s\) that the map 'mixamo' names \(missing: "
                                           r"'mixamorig:LeftHand'\)"):
        bpy.ops.mocap.retarget()
    assert tgt.animation_data is None or tgt.animation_data.action is None
    s.bone_map = 'AUTO'                      # nothing fits: the closest map and what it lacks
    with pytest.raises(RuntimeError, match="the closest, 'mixamo', lacks 'mixamorig:LeftHand'"):
        bpy.ops.mocap.retarget()
    s.bone_map = 'mixamo'
    assert bpy.ops.mocap.retarget_edit_map() == {'FINISHED'}
    assert s.bone_map == 'EDITED' and len(s.pairs) == len(bones)
    next(p for p in s.pairs if p.source == "hand.L").target = "hand_left_custom"
    assert bpy.ops.mocap.retarget() == {'FINISHED'}
    pairs = [(k, v) for k, v in bones.items() if k != "hand.L"] + [("hand.L", "hand_left_custom")]
    frames = (scene.frame_start, scene.frame_start + 4, scene.frame_end)
    assert _directions_worst(scene, src, tgt, pairs, frames) < 1.0
    path = tmp_path / "maps" / "my_character.toml"
    assert bpy.ops.mocap.retarget_save_map(filepath=str(path)) == {'FINISHED'}
    assert s.bone_map == 'FILE' and s.map_path == str(path)
    saved = core_rt.load_map(path)
    assert saved.bones == dict(pairs) | {}, saved.bones
    # the file is what the panel uses now; a hand-edited file's mistake is reported
    tgt.animation_data.action = None
    assert bpy.ops.mocap.retarget() == {'FINISHED'}
    assert _directions_worst(scene, src, tgt, pairs, frames) < 1.0
    path.write_text(path.read_text().replace('"hand_left_custom"', '"no_such_bone"'))
    with pytest.raises(RuntimeError, match="missing: 'no_such_bone'"):
        bpy.ops.mocap.retarget()
    s.allow_missing = True                   # ... or skipped on request
    assert bpy.ops.mocap.retarget() == {'FINISHED'}


def _character_blend(ext, scene, path, bones):
    """A .blend holding a Mixamo-named character (A-pose, other rolls, 0.85 scale, turned)
    with a mesh deformed by it, plus an unrelated armature."""
    import bpy

    src = _bake_source(ext, scene)
    tgt = _build_target(scene, src, bones)
    me = bpy.data.meshes.new("Body")
    heads = [np.array(tgt.data.bones[b].head_local) for b in ("mixamorig:Hips", "mixamorig:LeftLeg",
                                                              "mixamorig:RightArm")]
    me.from_pydata([tuple(h) for h in heads], [], [(0, 1, 2)])
    body = bpy.data.objects.new("Body", me)
    scene.collection.objects.link(body)
    body.parent = tgt
    for i, b in enumerate(("mixamorig:Hips", "mixamorig:LeftLeg", "mixamorig:RightArm")):
        body.vertex_groups.new(name=b).add([i], 1.0, 'REPLACE')
    body.modifiers.new("Armature", 'ARMATURE').object = tgt
    other = bpy.data.objects.new("Other", bpy.data.armatures.new("Other"))
    scene.collection.objects.link(other)
    bpy.data.objects.remove(src)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)


def test_headless_bake_onto_a_character_blend(ext, scene, tmp_path):
    """``mocap bake --target RIG.blend --map mixamo``: the output .blend holds the character
    keyed to follow the mocap armature (directions within 1 deg), and the retargeted
    character's FBX and glTF re-import with its bones where the .blend has them (1 mm)."""
    import bpy

    main = ext.headless.main
    bones = ext.mod("core.animation.retarget").load_map("mixamo").bones
    rig = tmp_path / "character.blend"
    _character_blend(ext, scene, rig, bones)
    tr, rv = ext.smooth_motion(N, seed=3)
    poses = tmp_path / "poses.json"
    ext.poses.write_poses_json(poses, ext.poses.PoseSequence(np.arange(N), tr, rv, None, fps=30.0))
    out = tmp_path / "out"
    assert main(["bake", "--poses", str(poses), "--out", str(out), "--outputs", "blend,glb,fbx",
                 "--target", str(rig), "--map", "mixamo"]) == 0
    gltf_ok = bpy.app.version >= ext.headless.GLTF_RETARGET_MIN    # else not written (4.2's exporter)
    for name in ("take.blend", "take.glb", "take.fbx", "take_retargeted.fbx") + (("take_retargeted.glb",) * gltf_ok):
        assert (out / name).is_file(), name
    assert (out / "take_retargeted.glb").is_file() == gltf_ok
    bpy.ops.wm.open_mainfile(filepath=str(out / "take.blend"))
    sc = bpy.context.scene
    char = sc.objects["Character"]
    src = next(o for o in sc.objects if o.type == 'ARMATURE' and "mocap_model" in o)
    assert "Body" in sc.objects and "Other" not in sc.objects       # the character, not the whole file
    assert char.animation_data.action.name.endswith("_Character")
    frames = (sc.frame_start, sc.frame_start + 3, sc.frame_end)
    assert _directions_worst(sc, src, char, list(bones.items()), frames) < 1.0
    want = {}
    for f in frames:
        sc.frame_set(f)
        want[f] = {t: np.array(char.matrix_world @ char.pose.bones[t].head) for t in bones.values()}
    for fmt in ("fbx", "glb")[:1 + gltf_ok]:
        bpy.ops.wm.read_homefile(use_empty=True)
        sc = bpy.context.scene
        sc.render.fps, sc.render.fps_base = 30, 1.0
        if fmt == "fbx":
            bpy.ops.import_scene.fbx(filepath=str(out / "take_retargeted.fbx"), anim_offset=0.0)
        else:
            bpy.ops.import_scene.gltf(filepath=str(out / "take_retargeted.glb"))
        arms = [o for o in sc.objects if o.type == 'ARMATURE']
        assert len(arms) == 1 and any(o.type == 'MESH' for o in sc.objects), fmt
        arm = arms[0]
        assert set(bones.values()) <= {b.name for b in arm.data.bones}
        worst = 0.0
        for f, heads in want.items():
            sc.frame_set(f)
            for t, h in heads.items():
                worst = max(worst, float(np.linalg.norm(np.array(arm.matrix_world @ arm.pose.bones[t].head) - h)))
        assert worst < 1e-3, (fmt, worst)


def test_headless_bake_target_errors(ext, scene, tmp_path, capsys):
    main = ext.headless.main
    bones = ext.mod("core.animation.retarget").load_map("mixamo").bones
    rig = tmp_path / "character.blend"
    _character_blend(ext, scene, rig, bones)
    tr, rv = ext.smooth_motion(N, seed=3)
    poses = tmp_path / "poses.json"
    ext.poses.write_poses_json(poses, ext.poses.PoseSequence(np.arange(N), tr, rv, None, fps=30.0))
    args = ["bake", "--poses", str(poses), "--out", str(tmp_path / "o"), "--outputs", "blend", "--target"]
    assert main(args + [str(tmp_path / "nope.blend")]) == 2
    assert "nope.blend: no such file" in capsys.readouterr().err
    assert main(args + [str(rig), "--map", "unreal"]) == 2
    assert "no armature fits the bone map (armatures: Character, Other)" in capsys.readouterr().err
    assert main(args + [str(rig), "--map", "unreal", "--target-object", "Character"]) == 2
    assert "lacks the map's root bone 'pelvis'" in capsys.readouterr().err
    cli = ext.mod("cli").main                                # `blender -c mocap bake ...`, `mocap bake ...`
    assert cli(args + [str(rig)]) == 0                         # --map auto finds mixamo
    assert "retargeted onto Character" in capsys.readouterr().out


class _Layout:
    """Records what a panel's draw() puts in it (labels, and each row's alert state)."""

    def __init__(self, log, parent=None):
        self._log, self._parent = log, parent
        self.alert = False

    def _alert(self):
        return self.alert or (self._parent is not None and self._parent._alert())

    def _child(self, *a, **k):
        return _Layout(self._log, self)

    row = column = box = split = _child

    def label(self, text="", **k):
        self._log.append(("label", text, self._alert()))

    def prop(self, data, name, text=None, **k):
        self._log.append(("prop", name if text is None else text, self._alert()))

    def prop_search(self, data, name, search_data, search_name, text="", **k):
        self._log.append(("search", f"{text}={getattr(data, name)}", self._alert()))

    def operator(self, idname, **k):
        self._log.append(("operator", idname, self._alert()))


def test_panel_draw_shows_the_map_and_missing_bones(ext, scene):
    import bpy

    rt = ext.mod("addon.retarget_ops")
    bones = ext.mod("core.animation.retarget").load_map("mixamo").bones
    src = _bake_source(ext, scene)
    tgt = _build_target(scene, src, bones)
    scene.mocap.armature = src
    bpy.context.view_layer.objects.active = tgt
    s = scene.mocap.retarget

    def draw():
        log = []
        panel = type("P", (), {"layout": _Layout(log)})()
        rt.MOCAP_PT_retarget.draw(panel, bpy.context)
        return log

    s.bone_map = 'AUTO'
    log = draw()
    assert ("label", "Map: mixamo, all 15 bones found", False) in log
    assert ("operator", "mocap.retarget", False) in log
    _rename(tgt, "mixamorig:RightFoot", "foot_r")
    s.bone_map = 'mixamo'
    log = draw()
    assert ("label", "Character lacks 1 bone(s) of this map:", True) in log
    assert ("label", "mixamorig:RightFoot", True) in log
    s.bone_map = 'AUTO'
    assert any(k == "label" and "the closest, 'mixamo', lacks 'mixamorig:RightFoot'" in t and a for k, t, a in draw())
    s.bone_map = 'mixamo'
    assert bpy.ops.mocap.retarget_edit_map() == {'FINISHED'}
    log = draw()
    assert ("search", "foot.R=mixamorig:RightFoot", True) in log           # red: not on the character
    assert ("search", "foot.L=mixamorig:LeftFoot", False) in log
    s.bone_map = 'FILE'
    assert ("prop", "map_path", False) in draw()
