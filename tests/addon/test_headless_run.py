"""Headless ``run``: the same command line through Blender's ``-c mocap`` registration
(the add-on's ``cli.main``) and through ``blender -b -P addon/blender_bake.py -- run``
(here with the PyPI bpy module) produces take.blend / .glb / .fbx / .bvh that load."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

OUTPUTS = ("take.blend", "take.glb", "take.fbx", "take.bvh", "joints.csv", "poses.json", "model.json")


@pytest.fixture(scope="module")
def small_take(ext, tmp_path_factory):
    S = ext.mod("core.model.synthetic")
    spec = S.TakeSpec(n_cameras=4, size=(320, 240), frames=8, motion="rom", seed=7)
    return S.make_take(tmp_path_factory.mktemp("hrun") / "hrun_take", spec)


def test_cli_command_run_inside_blender(ext, scene, small_take, tmp_path):
    import bpy

    main = ext.mod("cli").main           # what bpy.utils.register_cli_command("mocap", main) runs
    out = tmp_path / "out"
    assert main(["run", str(small_take), "--out", str(out), "--quiet",
                 "--model", str(small_take / "ground_truth" / "model.json")]) == 0
    for name in OUTPUTS:
        assert (out / name).is_file(), name
    assert list((out / "report").glob("blender_*.png"))
    bpy.ops.wm.open_mainfile(filepath=str(out / "take.blend"))
    sc = bpy.context.scene
    cams = [o for o in sc.objects if o.type == 'CAMERA']
    arms = [o for o in sc.objects if o.type == 'ARMATURE']
    assert len(cams) == 4 and len(arms) == 1
    # the footage is found after the move, and it is the undistorted copy (the synthetic
    # cameras have a few pixels of lens distortion; Blender cameras are pinhole)
    for c in cams:
        img = Path(bpy.path.abspath(c.data.background_images[0].image.filepath))
        assert img.exists() and img.parent == (out / "footage" / c.name).resolve(), img
    assert len(list((out / "footage" / cams[0].name).glob("*.jpg"))) == 8
    assert (sc.frame_start, sc.frame_end) == (1, 8)
    bpy.ops.wm.read_homefile(use_empty=True)
    # the glb re-imports with the tracked motion: the head bone's base is the head
    # segment's origin of the tracked pose (model.json + poses.json), within 1 mm
    model = ext.body_model.BodyModel.load_json(out / "model.json")
    seq = ext.poses.read_poses_json(out / "poses.json")
    sc = bpy.context.scene
    sc.render.fps, sc.render.fps_base = int(round(seq.fps)), 1.0   # glTF keys are in seconds
    bpy.ops.import_scene.gltf(filepath=str(out / "take.glb"))
    arm = next(o for o in sc.objects if o.type == 'ARMATURE')
    for f in (0, 7):
        sc.frame_set(f + 1)
        want = model.forward_kinematics(seq.pose(f))[2, :3, 3]
        assert np.linalg.norm(np.array(arm.matrix_world @ arm.pose.bones["head"].head) - want) < 1e-3


def test_blender_script_run(small_take, tmp_path):
    script = Path(__file__).resolve().parents[2] / "addon" / "blender_bake.py"
    out = tmp_path / "o"
    proc = subprocess.run([sys.executable, str(script), "--", "run", str(small_take), "--out", str(out), "--quiet",
                           "--model", str(small_take / "ground_truth" / "model.json")],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in OUTPUTS:
        assert (out / name).is_file(), name
