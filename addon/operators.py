"""Operators: thin layers that read ``scene.mocap``, call core / the writers, report.

Long operators share :class:`_StepOperator`: the work is a generator yielding
``(fraction, message)``.  Invoked from the UI (not in background mode) it is stepped
on timer events, with a bar in the status bar and Esc to cancel (the generator is
closed, which undoes what it created); ``execute()`` (scripts, ``blender -b``, the
``bpy`` module, where timers never fire) drains the same generator at once.  A
:class:`~..core.errors.MocapError` is reported as one line and the operator returns
``{'CANCELLED'}`` (no undo step); anything else is a bug and propagates.
"""

from pathlib import Path

import bpy
from bpy.props import StringProperty

from ..core.errors import MocapError
from . import armature as _arm
from . import bake as _bake
from . import export as _export
from . import rig_import as _rig
from .headless import drain
from .worker import thread_steps

__all__ = ["CLASSES"]


def _abspath(p: str) -> Path:
    return Path(bpy.path.abspath(p)).expanduser() if p else Path()


def _settings(context):
    return context.scene.mocap


def _armature(context):
    """The armature to work on: the settings' one, else the active mocap armature."""
    s = _settings(context)
    arm = s.armature
    if arm is None:
        obj = context.object
        if obj is not None and obj.type == 'ARMATURE' and "mocap_model" in obj:
            arm = obj
    if arm is None:
        raise MocapError("no mocap armature: press Build Model first (or pick one in the panel)")
    return arm


class _StepOperator:
    """Mix-in: run ``self.steps(context)`` modally (UI) or at once (background).

    Each operator class defines ``steps(context)``: a generator that yields
    ``(fraction, message)`` progress and returns its result.
    """

    _timer = None
    _gen = None
    _progress = 0.0
    _message = ""

    def done(self, context, result) -> str:
        return "done"

    # -- synchronous path
    def execute(self, context):
        try:
            result = drain(self.steps(context))
        except MocapError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, self.done(context, result))
        return {'FINISHED'}

    # -- modal path
    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._gen = self.steps(context)
        except MocapError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 1000)
        self._progress, self._message = 0.0, self.bl_label + "..."
        self._status(context)
        return {'RUNNING_MODAL'}

    def _status(self, context):
        op = self

        def draw(header, _context):
            row = header.layout.row()
            row.label(text=op.bl_label)
            row.progress(factor=op._progress, text=op._message, type='BAR')
            row.label(text="Esc to cancel")

        if context.workspace is not None:
            context.workspace.status_text_set(draw)
        context.window_manager.progress_update(int(1000 * self._progress))

    def _finish(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def modal(self, context, event):
        if event.type == 'ESC':
            self._gen.close()          # the generator undoes its partial work
            self._finish(context)
            self.report({'WARNING'}, f"{self.bl_label}: cancelled")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        try:
            self._progress, self._message = next(self._gen)
        except StopIteration as stop:
            self._finish(context)
            self.report({'INFO'}, self.done(context, stop.value))
            return {'FINISHED'}
        except MocapError as exc:
            self._finish(context)
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        except Exception:
            self._finish(context)
            raise
        self._status(context)
        for area in context.screen.areas if context.screen else ():
            if area.type == 'VIEW_3D':
                area.tag_redraw()
        return {'RUNNING_MODAL'}

    def cancel(self, context):
        if self._gen is not None:
            self._gen.close()
        self._finish(context)


class MOCAP_OT_import_rig(_StepOperator, bpy.types.Operator):
    """Create one Blender camera per calibrated camera, with the take's footage as background"""

    bl_idname = "mocap.import_rig"
    bl_label = "Import Camera Rig"
    bl_options = {'REGISTER', 'UNDO'}

    def steps(self, context):
        from ..core.io.calibration import read_calibration
        from ..core.io.take import open_take

        s = _settings(context)
        if not s.take_dir:
            raise MocapError("choose a take folder (or a calibration file) first")
        path = _abspath(s.take_dir)
        if path.is_file():
            rig, sources, fps, count = read_calibration(path), None, None, None
            self._warnings = []
        else:
            take = open_take(path)
            rig, sources, fps, count = take.rig, take.sources, take.fps, take.frame_count
            self._warnings = list(take.warnings)
        from ..core.animation.blender_convert import camera_to_blender

        self._dist = max((_rig.distortion_px(c) for c in rig), default=0.0)
        self._skew = max((camera_to_blender(c).skew_error_px() for c in rig), default=0.0)
        cams = yield from _rig.import_rig_iter(
            context.scene, rig, sources=sources, fps=fps, frame_count=count,
            frame_start=s.frame_start, show_footage=s.show_footage)
        return cams

    def done(self, context, cams) -> str:
        msg = f"imported {len(cams)} cameras"
        if self._dist > 0.05:
            msg += (f"; lens distortion up to {self._dist:.1f} px is not modelled by Blender "
                    f"cameras, the footage overlay is off by up to that much")
        if self._skew > 0.05:
            msg += f"; pixel skew (up to {self._skew:.1f} px) cannot be represented and is ignored"
        for w in self._warnings:
            self.report({'WARNING'}, w)
        return msg


class MOCAP_OT_look_through(bpy.types.Operator):
    """Make this camera the scene camera (with its own resolution) and look through it"""

    bl_idname = "mocap.look_through"
    bl_label = "Look Through"
    bl_options = {'REGISTER', 'UNDO'}

    camera: StringProperty(name="Camera")

    def execute(self, context):
        obj = bpy.data.objects.get(self.camera)
        if obj is None or obj.type != 'CAMERA':
            self.report({'ERROR'}, f"no camera object named '{self.camera}'")
            return {'CANCELLED'}
        _rig.use_camera(context.scene, obj)
        area = context.area
        if area is not None and area.type == 'VIEW_3D':
            area.spaces.active.region_3d.view_perspective = 'CAMERA'
        return {'FINISHED'}


class MOCAP_OT_build_model(bpy.types.Operator):
    """Build the armature and super-quadric body from a model.json (or the default model)"""

    bl_idname = "mocap.build_model"
    bl_label = "Build Model"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        from ..core.model.body_model import BodyModel
        from ..core.model.anthropometry import default_model

        s = _settings(context)
        try:
            if s.model_path:
                model = BodyModel.load_json(_abspath(s.model_path))
                source = Path(s.model_path).name
            else:
                model = default_model(s.stature, s.build)
                source = f"default model, {s.stature:.2f} m"
            arm_obj, _mesh = _arm.build_body(context.scene, model, n_around=s.mesh_detail,
                                             n_along=max(6, (2 * s.mesh_detail) // 3))
        except MocapError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        s.armature = arm_obj
        self.report({'INFO'}, f"built '{arm_obj.name}' ({len(arm_obj.data.bones)} bones) from {source}")
        return {'FINISHED'}


def _config(context):
    from ..core.run.config import load_config

    s = _settings(context)
    return load_config(_abspath(s.config_path) if s.config_path else None)


def _take_and_output(context) -> tuple[Path, Path]:
    s = _settings(context)
    if not s.take_dir:
        raise MocapError("choose a take folder first")
    take = _abspath(s.take_dir)
    if not take.is_dir():
        raise MocapError(f"{take} is not a folder: choose a take folder (with calibration and videos/images)")
    if not s.output_dir:
        raise MocapError("choose an output folder")
    return take, _abspath(s.output_dir)


class MOCAP_OT_acquire_model(_StepOperator, bpy.types.Operator):
    """Acquire the subject's body model from key frames of the take (paper Section 3), write model.json and build the armature"""

    bl_idname = "mocap.acquire_model"
    bl_label = "Acquire Model"
    bl_options = {'REGISTER', 'UNDO'}

    def steps(self, context):
        from ..core.run.run import acquire_to

        take, out = _take_and_output(context)
        cfg = _config(context)
        acq, model_path = yield from thread_steps(acquire_to, take, out, cfg)
        s = _settings(context)
        arm_obj, _mesh = _arm.build_body(context.scene, acq.model, n_around=s.mesh_detail,
                                         n_along=max(6, (2 * s.mesh_detail) // 3))
        s.model_path = str(model_path)
        s.armature = arm_obj
        return acq

    def done(self, context, acq) -> str:
        return (f"acquired a {acq.stature_m:.3f} m model from {len(acq.key_frames)} key frames "
                f"(fit residual {1000 * acq.residual_m:.1f} mm); model.json in {_settings(context).output_dir}")


class MOCAP_OT_track(_StepOperator, bpy.types.Operator):
    """Track the take with the armature's body model (paper Section 4) and bake the poses into an action"""

    bl_idname = "mocap.track"
    bl_label = "Track"
    bl_options = {'REGISTER', 'UNDO'}

    def steps(self, context):
        from ..core.model.poses import read_poses_json
        from ..core.run.run import track_to

        take, out = _take_and_output(context)
        cfg = _config(context)
        arm_obj = _armature(context)
        model = _arm.model_of(arm_obj)
        res, poses_path = yield from thread_steps(track_to, take, model, out, cfg)
        s = _settings(context)
        s.poses_path = str(poses_path)
        seq = read_poses_json(poses_path)
        baked = yield from _bake.bake_iter(arm_obj, model, seq, take_name=take.name or "take",
                                           frame_start=s.frame_start, rest_root=_arm.rest_root_of(arm_obj),
                                           scene=context.scene)
        return res, baked

    def done(self, context, result) -> str:
        res, baked = result
        return f"tracked {res.summary_dict()['line']}; baked into '{baked.action.name}'"


class MOCAP_OT_bake(_StepOperator, bpy.types.Operator):
    """Bake the poses of a poses.json into one action (keys on every frame) and an NLA track"""

    bl_idname = "mocap.bake"
    bl_label = "Bake"
    bl_options = {'REGISTER', 'UNDO'}

    def steps(self, context):
        from ..core.model.poses import read_poses_json

        s = _settings(context)
        if not s.poses_path:
            raise MocapError("choose a poses.json to bake")
        arm_obj = _armature(context)
        seq = read_poses_json(_abspath(s.poses_path))
        take = _abspath(s.take_dir).name if s.take_dir else _abspath(s.poses_path).parent.name
        res = yield from _bake.bake_iter(arm_obj, _arm.model_of(arm_obj), seq, take_name=take or "take",
                                         frame_start=s.frame_start, rest_root=_arm.rest_root_of(arm_obj),
                                         scene=context.scene)
        return res

    def done(self, context, res) -> str:
        return (f"baked {res.frames} frames into '{res.action.name}' ({res.keys} keys, "
                f"{res.seconds:.2f} s)")


class MOCAP_OT_export(_StepOperator, bpy.types.Operator):
    """Export the mocap armature and body as glTF, FBX and/or BVH into the output folder"""

    bl_idname = "mocap.export"
    bl_label = "Export"
    bl_options = {'REGISTER'}

    def steps(self, context):
        s = _settings(context)
        arm_obj = _armature(context)
        formats = [f for f, on in (("glb", s.export_glb), ("fbx", s.export_fbx), ("bvh", s.export_bvh)) if on]
        if not s.output_dir:
            raise MocapError("choose an output folder")
        ad = arm_obj.animation_data
        base = ad.action.name if ad is not None and ad.action is not None else "take"
        res = yield from _export.export_iter(context, _abspath(s.output_dir), arm_obj, _arm.mesh_of(arm_obj),
                                             basename=bpy.path.clean_name(base), formats=formats,
                                             bvh_up=s.bvh_up)
        return res

    def done(self, context, res) -> str:
        return "exported " + ", ".join(str(p) for p in res.values())


CLASSES = (MOCAP_OT_import_rig, MOCAP_OT_look_through, MOCAP_OT_build_model, MOCAP_OT_acquire_model,
           MOCAP_OT_track, MOCAP_OT_bake, MOCAP_OT_export)
