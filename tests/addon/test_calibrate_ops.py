"""Calibrate Rig in Blender: board footage rendered on the fly into a known 6-camera ring,
calibrated in the worker thread, written to the output folder and imported as cameras
whose placement and lenses match the truth; missing inputs and a bad board file are one
error line with nothing imported."""
from __future__ import annotations

import types

import numpy as np
import pytest


@pytest.fixture(scope="module")
def board_take(ext, tmp_path_factory):
    B = ext.mod("core.calibrate.board")
    S = ext.mod("core.model.synthetic")
    d = tmp_path_factory.mktemp("calib_op") / "board_take"
    rig = S.ring_rig(6, seed=1)
    B.make_board_footage(d, B.Board(), rig, 48, seed=2)
    return d, rig


def _settings(scene, d, out):
    s = scene.mocap
    s.calib_footage_dir = str(d)
    s.calib_board = str(d / "board.toml")
    s.calib_floor_frames = "0"
    s.output_dir = str(out)
    return s


def test_calibrate_rig_writes_the_calibration_and_imports_the_cameras(ext, scene, board_take, tmp_path):
    import bpy

    d, truth = board_take
    _settings(scene, d, tmp_path / "out")
    assert bpy.ops.mocap.calibrate() == {'FINISHED'}
    out = tmp_path / "out"
    assert (out / "calibration.toml").is_file()
    assert (out / "calibration_report" / "summary.json").is_file()
    rig = ext.calibration.read_toml(out / "calibration.toml")
    cams = ext.rig_import.camera_objects(scene)
    assert sorted(o.name for o in cams) == sorted(c.name for c in truth)
    for cam in truth:
        got = rig[cam.name]
        assert abs(got.K[0, 0] / cam.K[0, 0] - 1) < 0.02
        assert np.linalg.norm(got.center - cam.center) < 0.15       # world via one floor frame, metres
        obj = bpy.data.objects[cam.name]
        # the Blender camera sits where the calibration put it (world metres, Z up)
        assert np.linalg.norm(np.array(obj.matrix_world.translation) - got.center) < 1e-4
        assert obj.data.lens > 0


def test_calibrate_rig_needs_its_inputs(ext, scene, board_take, tmp_path):
    import bpy

    d, _ = board_take
    s = _settings(scene, d, tmp_path / "out")
    s.calib_board = ""
    with pytest.raises(RuntimeError, match="board file"):
        bpy.ops.mocap.calibrate()
    s.calib_board = str(d / "board.toml")
    s.calib_footage_dir = ""
    with pytest.raises(RuntimeError, match="board footage folder"):
        bpy.ops.mocap.calibrate()
    assert not ext.rig_import.camera_objects(scene)


def test_calibrate_rig_reads_its_floor_frames(ext, scene, board_take, tmp_path):
    """"Floor Frames" takes one frame or several ("0, 999": each is checked against the
    footage); a word that is no frame number is one error line, nothing imported."""
    import bpy

    d, _ = board_take
    ops = ext.mod("addon.calibrate_ops")
    assert ops.floor_frames("0") == [0] and ops.floor_frames("0 150, 300") == [0, 150, 300]
    assert ops.floor_frames("  ") is None
    s = _settings(scene, d, tmp_path / "out")
    s.calib_floor_frames = "0 x"
    with pytest.raises(RuntimeError, match="'x' is not a frame number"):
        bpy.ops.mocap.calibrate()
    s.calib_floor_frames = "0, 999"
    with pytest.raises(RuntimeError, match="999 is outside the footage"):
        bpy.ops.mocap.calibrate()
    assert not ext.rig_import.camera_objects(scene)


def test_calibrate_rig_reports_a_board_file_that_does_not_match(ext, scene, board_take, tmp_path):
    import bpy

    d, _ = board_take
    s = _settings(scene, d, tmp_path / "out")
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('type = "charuco"\nsquares_x = 5\nsquares_y = 7\nsquare_m = 0.14\nmarker_m = 0.105\n'
                     'dictionary = "DICT_5X5_50"\n')
    s.calib_board = str(wrong)
    with pytest.raises(RuntimeError, match="DICT_5X5_50"):
        bpy.ops.mocap.calibrate()
    assert not ext.rig_import.camera_objects(scene)
    assert not (tmp_path / "out" / "calibration.toml").exists()


def test_calibrate_rig_steps_report_progress_from_the_worker(ext, scene, board_take, tmp_path):
    """The modal path's generator: fractions rise from 0 to 1 while the worker runs."""
    import bpy

    d, _ = board_take
    _settings(scene, d, tmp_path / "out2")
    op_mod = ext.mod("addon.calibrate_ops")
    gen = op_mod.MOCAP_OT_calibrate.steps(types.SimpleNamespace(), types.SimpleNamespace(scene=bpy.context.scene))
    fractions = []
    try:
        while True:
            fractions.append(next(gen)[0])
    except StopIteration as stop:
        res = stop.value
    assert res.rms_px < 1.0
    assert any(0.0 < f < 0.85 for f in fractions)        # the worker's detection progress
    assert fractions[-1] == pytest.approx(1.0)            # the last camera imported
    assert len(ext.rig_import.camera_objects(scene)) == 6
