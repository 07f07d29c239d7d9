"""Acquire Model and Track in Blender: the core stages run in a worker thread, the
results land in the scene (armature, one action keyed on every frame) and in the
output folder; a take that cannot be acquired is one error line, nothing half-built."""
from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def small_take(ext, tmp_path_factory):
    S = ext.mod("core.model.synthetic")
    spec = S.TakeSpec(n_cameras=5, size=(320, 240), frames=12, motion="rom", seed=5)
    return S.make_take(tmp_path_factory.mktemp("optake") / "op_take", spec)


def test_track_operator_tracks_and_bakes(ext, scene, small_take, tmp_path):
    import bpy

    s = scene.mocap
    s.take_dir = str(small_take)
    s.output_dir = str(tmp_path / "out")
    s.model_path = str(small_take / "ground_truth" / "model.json")
    assert bpy.ops.mocap.build_model() == {'FINISHED'}
    assert bpy.ops.mocap.track() == {'FINISHED'}
    out = tmp_path / "out"
    for name in ("poses.json", "joints.csv", "joints.trc", "report"):
        assert (out / name).exists(), name
    assert s.poses_path == str(out / "poses.json")
    arm = s.armature
    action = arm.animation_data.action
    assert action.name == "op_take"
    assert (scene.frame_start, scene.frame_end) == (1, 12)
    # the baked armature reproduces the tracked joints (within 1 mm) at a few frames
    jio = ext.mod("core.io.joints")
    frames, J = jio.read_joints_csv(out / "joints.csv")
    _, G = jio.read_joints_csv(small_take / "ground_truth" / "joints.csv")
    assert np.nanmean(np.linalg.norm(J - G, axis=2)) < 0.03
    head = arm.pose.bones["head"]
    for f in (0, 5, 11):
        scene.frame_set(f + 1)
        pos = np.array(arm.matrix_world @ head.head)
        model = ext.armature.model_of(arm)
        pose = ext.poses.read_poses_json(out / "poses.json").pose(f)
        T = model.forward_kinematics(pose)
        assert np.linalg.norm(pos - T[2, :3, 3]) < 1e-3


def test_acquire_operator_reports_too_few_key_frames(ext, scene, small_take, tmp_path):
    import bpy

    s = scene.mocap
    s.take_dir = str(small_take)
    s.output_dir = str(tmp_path / "acq")
    # three frames examined: fewer than the five key frames acquisition needs, whatever
    # registers (a short take is otherwise examined whole)
    cfg = tmp_path / "few.toml"
    cfg.write_text("[acquisition]\nmax_frames = 3\n")
    s.config_path = str(cfg)
    n_objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="key frames|registered"):
        bpy.ops.mocap.acquire_model()
    assert len(bpy.data.objects) == n_objects           # no armature half-built
    assert not (tmp_path / "acq" / "model.json").exists()


def test_operators_need_a_take_folder(ext, scene):
    import bpy

    scene.mocap.take_dir = ""
    for op in (bpy.ops.mocap.acquire_model, bpy.ops.mocap.track):
        with pytest.raises(RuntimeError, match="choose a take folder"):
            op()
