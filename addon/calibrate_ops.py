"""Calibrate Rig: ``core.calibrate`` on a board video, in the background, then the cameras.

``MOCAP_OT_calibrate`` reads the panel's board footage folder, board file and floor frames,
runs :func:`..core.calibrate.calibrate_rig.calibrate` in a worker thread (:func:`.worker.thread_steps`:
the status bar shows its progress, Esc cancels), writes ``calibration.toml`` and the
report folder ``calibration_report/`` into the output folder, and imports the calibrated
cameras with the board footage as their backgrounds (:func:`.rig_import.import_rig_iter`),
so the reprojected board can be checked against the images.  Warnings of the calibration
(a camera whose lens is poorly determined) are reported as warnings.
"""
from __future__ import annotations

from pathlib import Path

import bpy

from ..core.errors import MocapError
from . import rig_import as _rig
from .operators import _StepOperator
from .worker import thread_steps

__all__ = ["MOCAP_OT_calibrate", "CLASSES"]


def _abspath(p: str) -> Path:
    return Path(bpy.path.abspath(p)).expanduser() if p else Path()


class MOCAP_OT_calibrate(_StepOperator, bpy.types.Operator):
    """Calibrate the camera rig from synchronised footage of a ChArUco board (board file), write calibration.toml and import the cameras"""

    bl_idname = "mocap.calibrate"
    bl_label = "Calibrate Rig"
    bl_options = {'REGISTER', 'UNDO'}

    def steps(self, context):
        from ..core.calibrate.board import read_board
        from ..core.calibrate.calibrate_rig import calibrate, open_footage

        s = context.scene.mocap
        if not s.calib_footage_dir:
            raise MocapError("choose the board footage folder (videos/<camera>.mp4 or images/<camera>/) first")
        if not s.calib_board:
            raise MocapError("choose the board file (board.toml; mocap calibrate --make-board writes one)")
        if not s.output_dir:
            raise MocapError("choose an output folder")
        footage_dir, out = _abspath(s.calib_footage_dir), _abspath(s.output_dir)
        board = read_board(_abspath(s.calib_board))
        footage = open_footage(footage_dir)           # headers only: errors before the thread starts
        floor = floor_frames(s.calib_floor_frames)
        out.mkdir(parents=True, exist_ok=True)
        res = yield from thread_steps(calibrate, footage_dir, board, out / "calibration.toml",
                                      report_dir=out / "calibration_report", floor_frame=floor)
        cams = yield from _rig.import_rig_iter(context.scene, res.rig, sources=footage.sources,
                                               frame_count=footage.frame_count, frame_start=s.frame_start,
                                               show_footage=s.show_footage)
        self._result, self._cams = res, cams
        return res

    def done(self, context, res) -> str:
        for w in res.warnings:
            self.report({'WARNING'}, w)
        return (f"calibrated {len(res.rig)} cameras: reprojection RMS {res.rms_px:.2f} px, median "
                f"{res.median_px:.2f} px; imported {len(self._cams)} cameras; {res.path}")


def floor_frames(text: str) -> list[int] | None:
    """The panel's "Floor Frames" ("0", "0 150 300", "0, 150"; empty: None, the first
    camera's frame) as frame numbers; a MocapError names what is not one."""
    words = text.replace(",", " ").split()
    bad = [w for w in words if not w.isdigit()]
    if bad:
        raise MocapError(f"Floor Frames: '{bad[0]}' is not a frame number; give the footage frames in "
                         "which the board lies on the floor, e.g. 0 or 0 150 300 (empty: the first camera's frame)")
    return [int(w) for w in words] or None


CLASSES = (MOCAP_OT_calibrate,)
