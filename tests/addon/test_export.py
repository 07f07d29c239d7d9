"""Export glTF / FBX / BVH, re-import each in a fresh scene, compare joints with core.

Joint centres of a re-imported armature: the bone heads (pelvis = midpoint of the hip
bones' heads), and the head centre as the point rigidly attached to the head bone that
sits at the head centre in the rest pose.  They must match ``BodyModel.joints`` of the
baked poses within 1 mm at every checked frame.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

N_FRAMES = 40
FPS = 30
CHECK = (0, 9, 22, N_FRAMES - 1)          # take frames compared (scene frame = 1 + take frame)
TOL_M = 1e-3

JOINT_BONES = {   # joints.csv name -> bone whose head it is
    "neck": "neck", "r_shoulder": "upper_arm.R", "r_elbow": "forearm.R", "r_wrist": "hand.R",
    "l_shoulder": "upper_arm.L", "l_elbow": "forearm.L", "l_wrist": "hand.L",
    "r_hip": "thigh.R", "r_knee": "shin.R", "r_ankle": "foot.R",
    "l_hip": "thigh.L", "l_knee": "shin.L", "l_ankle": "foot.L",
}


@pytest.fixture(scope="module")
def exported(ext, tmp_path_factory):
    """Bake a 40-frame motion (trunk spinning 1.5 turns) and export all three formats."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    model = ext.anthropometry.default_model(1.72, 1.0)
    arm, mesh = ext.armature.build_body(scene, model)
    tr, rv = ext.smooth_motion(N_FRAMES, seed=11, spin=3 * np.pi)
    seq = ext.poses.PoseSequence(np.arange(N_FRAMES), tr, rv, None, fps=FPS)
    rest_root = ext.armature.rest_root_of(arm)
    ext.bake.bake(arm, model, seq, take_name="walk", rest_root=rest_root, scene=scene)
    out = tmp_path_factory.mktemp("export")
    files = ext.drain(ext.export.export_iter(bpy.context, out, arm, mesh))
    rest_joints = model.joints(ext.body_model.Pose(rest_root, np.zeros((15, 3))))
    expected = {k: model.joints(seq.pose(k)) for k in CHECK}
    return files, rest_joints, expected, ext.body_model.JOINTS


def _joints_of(armature_obj, rest_head_centre) -> np.ndarray:
    """(15, 3) joint centres of an armature at the current frame, JOINTS order."""
    M = np.array(armature_obj.matrix_world)
    pose = {pb.name: M @ np.array(pb.matrix) for pb in armature_obj.pose.bones}
    rest = {b.name: M @ np.array(b.matrix_local) for b in armature_obj.data.bones}
    J = {j: pose[b][:3, 3] for j, b in JOINT_BONES.items()}
    J["pelvis"] = 0.5 * (J["r_hip"] + J["l_hip"])
    rigid = pose["head"] @ np.linalg.inv(rest["head"])
    J["head"] = rigid[:3, :3] @ rest_head_centre + rigid[:3, 3]
    return J


def _check(exported, importer):
    import bpy

    files, rest_joints, expected, names = exported
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0     # glTF keys are in seconds
    importer(bpy, files)
    arms = [o for o in scene.objects if o.type == 'ARMATURE']
    assert len(arms) == 1
    arm = arms[0]
    assert {b.name for b in arm.data.bones} >= set(JOINT_BONES.values()) | {"spine", "head"}
    # the re-imported rest pose is the exported one
    Mw = np.array(arm.matrix_world)
    rest_heads = {b.name: (Mw @ np.append(np.array(b.head_local), 1.0))[:3] for b in arm.data.bones}
    np.testing.assert_allclose(rest_heads["forearm.L"], rest_joints[list(names).index("l_elbow")], atol=TOL_M)
    worst = 0.0
    for k in CHECK:
        scene.frame_set(1 + k)
        J = _joints_of(arm, rest_joints[list(names).index("head")])
        got = np.array([J[n] for n in names])
        err = np.linalg.norm(got - expected[k], axis=1)
        assert err.max() < TOL_M, (k, dict(zip(names, err.round(5))))
        worst = max(worst, float(err.max()))
    print(f"round-trip worst joint error: {worst * 1000:.4f} mm")
    return worst


def test_exports_after_the_context_owner_scene_is_freed(ext, scene, tmp_path):
    """bpy 4.2: reading ``context.layer_collection`` (Rigify's generator does) makes the scene
    the owner of ``bpy.context``; after ``read_homefile`` that owner is freed memory, and the
    glTF exporter's ``context.window.scene = ...`` tagged it: CI's segfault in the add-on
    tests after the Rigify fixture.  The add-on re-points the owner at the live scene after
    every file load, and each export does too (a headless bake need not register the add-on)."""
    import bpy

    bpy.context.layer_collection  # noqa: B018 -- the 4.2 side effect under test
    owner = bpy.context.id_data
    assert owner is None or owner.as_pointer() == bpy.context.scene.as_pointer()
    bpy.ops.wm.read_homefile(use_empty=True)
    # the add-on's load_post handler re-pointed the owner at the new scene
    owner = bpy.context.id_data
    assert owner is None or owner.as_pointer() == bpy.context.scene.as_pointer()
    handlers = ext.mod("addon.handlers")
    bpy.app.handlers.load_post.remove(handlers._load_post)
    try:
        bpy.context.layer_collection  # noqa: B018
        bpy.ops.wm.read_homefile(use_empty=True)     # (4.2) now the owner dangles: not read here
    finally:
        bpy.app.handlers.load_post.append(handlers._load_post)
    arm, mesh = ext.armature.build_body(bpy.context.scene, ext.anthropometry.default_model(1.7, 1.0))
    for fmt, write in (("glb", ext.export.export_glb), ("fbx", ext.export.export_fbx)):
        out = write(bpy.context, tmp_path / f"a.{fmt}", arm, mesh)
        assert out.stat().st_size > 1000
        for struct in (bpy.context, bpy.context.window):
            owner = struct.id_data
            assert owner is None or owner.as_pointer() in (bpy.context.scene.as_pointer(),
                                                           bpy.context.window_manager.as_pointer())


def test_glb_round_trip(exported):
    def imp(bpy, files):
        assert bpy.ops.import_scene.gltf(filepath=str(files["glb"])) == {'FINISHED'}
        arm = [o for o in bpy.context.scene.objects if o.type == 'ARMATURE'][0]
        # Blender 4.2's glTF importer names an action "<animation>_<object>"
        assert arm.animation_data.action.name == ("walk" if bpy.app.version >= (4, 4, 0) else "walk_Mocap")
    _check(exported, imp)


def test_bvh_round_trip_y_up(exported, ext):
    files = exported[0]
    text = Path(files["bvh"]).read_text()
    # Y up: the root's OFFSET is (x, height of the trunk origin, z); the trunk origin lies
    # the hip joints' offset below the pelvis
    root_offset = [float(v) for v in text.split("OFFSET", 1)[1].split("\n", 1)[0].split()]
    below = ext.anthropometry.default_model(1.72, 1.0).segments[9].offset[2]
    assert root_offset[1] == pytest.approx(exported[1][0][2] - below, abs=1e-5)
    assert f"Frames: {N_FRAMES}" in text

    def imp(bpy, files):
        # Blender's importer defaults (forward -Z, up Y) read a Y-up file
        assert bpy.ops.import_anim.bvh(filepath=str(files["bvh"]), frame_start=1) == {'FINISHED'}
    _check(exported, imp)


def test_fbx_round_trip(exported):
    def imp(bpy, files):
        assert bpy.ops.import_scene.fbx(filepath=str(files["fbx"]), anim_offset=0.0) == {'FINISHED'}
        objs = bpy.context.scene.objects
        assert sorted(o.type for o in objs) == ['ARMATURE', 'MESH']   # no leaf bones, no extras
        arm = [o for o in objs if o.type == 'ARMATURE'][0]
        assert not [b for b in arm.data.bones if b.name.endswith("_end")]
    _check(exported, imp)


def test_export_operator_writes_chosen_formats(ext, scene, tmp_path):
    import bpy

    assert bpy.ops.mocap.build_model() == {'FINISHED'}
    tr, rv = ext.smooth_motion(10)
    ext.poses.write_poses_json(tmp_path / "poses.json",
                                  ext.poses.PoseSequence(np.arange(10), tr, rv, None))
    scene.mocap.poses_path = str(tmp_path / "poses.json")
    assert bpy.ops.mocap.bake() == {'FINISHED'}
    s = scene.mocap
    s.output_dir = str(tmp_path / "out")
    s.export_fbx = False
    assert bpy.ops.mocap.export() == {'FINISHED'}
    written = sorted(p.name for p in (tmp_path / "out").iterdir())
    name = scene.mocap.armature.animation_data.action.name
    assert written == [f"{name}.bvh", f"{name}.glb"]
    (tmp_path / "a_file").write_text("")
    s.output_dir = str(tmp_path / "a_file")
    with pytest.raises(RuntimeError, match="cannot create the output folder") as info:
        bpy.ops.mocap.export()
    assert "Traceback" not in str(info.value)
    s.export_glb = s.export_bvh = False
    with pytest.raises(RuntimeError, match="no export format"):
        bpy.ops.mocap.export()


def _write_take(ext, folder, n):
    import cv2

    cams = [ext.camera.look_at(f"cam{k}", (3 * np.cos(2 * k), 3 * np.sin(2 * k), 1.4), (0, 0, 1), size=(80, 60))
            for k in range(3)]
    ext.calibration.write_toml(ext.camera.Rig(tuple(cams)), folder / "calibration.toml")
    for c in cams:
        d = folder / "images" / c.name
        d.mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(d / f"{i:06d}.png"), np.full((60, 80, 3), 10 * i, np.uint8))


def test_headless_bake_writes_all_outputs(ext, scene, tmp_path):
    import bpy

    n = 12
    take = tmp_path / "take1"
    _write_take(ext, take, n)
    tr, rv = ext.smooth_motion(n)
    ext.poses.write_poses_json(tmp_path / "poses.json",
                                  ext.poses.PoseSequence(np.arange(n), tr, rv, None, fps=25))
    out = tmp_path / "out"
    rc = ext.headless.main(["bake", "--poses", str(tmp_path / "poses.json"), "--out", str(out),
                            "--take", str(take)])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["take.blend", "take.bvh", "take.fbx", "take.glb"]
    # the .blend opens with the cameras, their footage, the model and its animation
    bpy.ops.wm.open_mainfile(filepath=str(out / "take.blend"))
    sc = bpy.context.scene
    cams = sorted(o.name for o in sc.objects if o.type == 'CAMERA')
    assert cams == ["cam0", "cam1", "cam2"]
    assert all(o.data.background_images[0].image is not None for o in sc.objects if o.type == 'CAMERA')
    arm = [o for o in sc.objects if o.type == 'ARMATURE'][0]
    assert arm.animation_data.action.name == "take1" and len(arm.data.bones) == 15
    assert [o.name for o in sc.objects if o.type == 'MESH'] == ["Mocap_body"]
    assert (sc.frame_start, sc.frame_end) == (1, n)
    # a user error is one line and exit status 2
    assert ext.headless.main(["bake", "--poses", str(tmp_path / "nope.json"), "--out", str(out)]) == 2


def test_blender_bake_script_runs_as_a_script(ext, tmp_path):
    """``blender -b -P addon/blender_bake.py -- bake ...``: here with the bpy module."""
    tr, rv = ext.smooth_motion(8)
    ext.poses.write_poses_json(tmp_path / "poses.json",
                                  ext.poses.PoseSequence(np.arange(8), tr, rv, None))
    root = Path(__file__).resolve().parents[2]
    script = root / "addon" / "blender_bake.py"
    proc = subprocess.run([sys.executable, str(script), "--", "bake", "--poses", str(tmp_path / "poses.json"),
                           "--out", str(tmp_path / "o"), "--outputs", "glb,blend"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["take.blend", "take.glb"]
    bad = subprocess.run([sys.executable, str(script), "--", "bake", "--poses", "missing.json", "--out",
                          str(tmp_path / "o2")], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode == 2
    assert "error: missing.json: poses file not found" in bad.stderr
    assert "Traceback" not in bad.stderr
