"""Export the mocap armature and its body mesh: glTF (.glb), FBX, BVH.

Settings each format needs (see ../shared/BLENDER_NOTES.md, "Export traps"):

* glTF: binary, selection only, the active action sampled on every frame
  (``export_force_sampling``, no key reduction), +Y up (glTF's convention; Blender's
  importer converts back).  glTF drops the cameras' lens shift, so cameras are not
  exported.
* FBX: selection only (armature + mesh), no leaf bones, only the current animation
  (``bake_anim_use_all_actions`` would bake unrelated actions onto the armature), keys on
  every frame (no simplification), FBX's -Z forward / Y up axes, scale 1 (metres as
  Blender units).
* BVH: Blender's exporter writes the armature's (Z-up) axes; with ``up='Y'`` (default)
  the file is rewritten to the usual Y-up convention by
  :func:`core.animation.blender_convert.bvh_z_up_to_y_up`, which Blender's importer reads with its
  default axes (forward -Z, up Y).
"""
from __future__ import annotations

from pathlib import Path

import bpy

from ..core.animation.blender_convert import bvh_z_up_to_y_up
from ..core.errors import MocapError
from ..core.io.joints import atomic_write_text
from .handlers import refresh_context_owner

__all__ = ["export_glb", "export_fbx", "export_bvh", "export_iter", "FORMATS"]

FORMATS = ("glb", "fbx", "bvh")


class _Selection:
    """Select exactly ``objects`` (the first one active) and restore the old selection."""

    def __init__(self, context, objects):
        self.context = context
        self.objects = [o for o in objects if o is not None]

    def __enter__(self):
        vl = self.context.view_layer
        self.prev_sel = [o for o in vl.objects if o.select_get()]
        self.prev_active = vl.objects.active
        if self.context.object is not None and self.context.object.mode != 'OBJECT':
            bpy.ops.object.mode_set(mode='OBJECT')
        for o in self.prev_sel:
            o.select_set(False)
        for o in self.objects:
            o.select_set(True)
        vl.objects.active = self.objects[0]
        return self

    def __exit__(self, *exc):
        vl = self.context.view_layer
        for o in vl.objects:
            o.select_set(False)
        for o in self.prev_sel:
            if o.name in vl.objects:
                o.select_set(True)
        vl.objects.active = self.prev_active


def _run(what: str, path: Path, op, **kw) -> None:
    """Run an exporter operator; its failure becomes a MocapError naming the file."""
    refresh_context_owner()
    try:
        res = op(**kw)
    except RuntimeError as exc:
        raise MocapError(f"{what} export to {path} failed: {str(exc).strip()}") from None
    if 'FINISHED' not in res or not path.is_file():
        raise MocapError(f"{what} export to {path} failed; see Blender's console")


def _check_dir(path: Path) -> Path:
    path = Path(bpy.path.abspath(str(path)))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MocapError(f"cannot create the output folder {path.parent}: {exc.strerror or exc}") from None
    return path


def _with_meshes(arm_obj, mesh_obj) -> list:
    """``[arm_obj]`` plus ``mesh_obj``: None, one object or a list (a character's meshes)."""
    meshes = mesh_obj if isinstance(mesh_obj, (list, tuple)) else [mesh_obj]
    return [arm_obj] + [m for m in meshes if m is not None]


def _frame_range(arm_obj, scene):
    ad = arm_obj.animation_data
    if ad is not None and ad.action is not None:
        a, b = ad.action.frame_range
        return int(round(a)), int(round(b))
    return scene.frame_start, scene.frame_end


def export_glb(context, path, arm_obj, mesh_obj=None, *, deform_only: bool = False) -> Path:
    """Write ``path`` (.glb): the armature, its skinned mesh(es) (one object or a list) and
    the active action; ``deform_only``: only the deforming bones (a control rig's skeleton)."""
    path = _check_dir(path)
    ad = arm_obj.animation_data
    anim_name = ad.action.name if ad is not None and ad.action is not None else "Animation"
    with _Selection(context, _with_meshes(arm_obj, mesh_obj)):
        _run("glTF", path, bpy.ops.export_scene.gltf,
            filepath=str(path), export_format='GLB', use_selection=True,
            export_yup=True, export_apply=False, export_cameras=False, export_lights=False,
            export_animations=True, export_animation_mode='ACTIVE_ACTIONS',
            export_force_sampling=True, export_frame_step=1,
            export_optimize_animation_size=False, export_optimize_animation_keep_anim_armature=True,
            export_anim_slide_to_zero=False, export_negative_frame='SLIDE',
            export_skins=True, export_def_bones=deform_only, export_leaf_bone=False,
            export_reset_pose_bones=True, export_rest_position_armature=True,
            export_nla_strips_merged_animation_name=anim_name,
            export_materials='EXPORT', export_extras=False)
    return path


def export_fbx(context, path, arm_obj, mesh_obj=None, *, deform_only: bool = False) -> Path:
    """Write ``path`` (.fbx): armature + mesh(es) (one object or a list), the current
    animation, keys on every frame; ``deform_only``: only the deforming bones."""
    path = _check_dir(path)
    with _Selection(context, _with_meshes(arm_obj, mesh_obj)):
        _run("FBX", path, bpy.ops.export_scene.fbx,
            filepath=str(path), use_selection=True, object_types={'ARMATURE', 'MESH'},
            axis_forward='-Z', axis_up='Y', global_scale=1.0, apply_unit_scale=True,
            apply_scale_options='FBX_SCALE_NONE', use_space_transform=True,
            add_leaf_bones=False, primary_bone_axis='Y', secondary_bone_axis='X',
            use_armature_deform_only=deform_only, armature_nodetype='NULL',
            bake_anim=True, bake_anim_use_all_bones=True, bake_anim_use_nla_strips=False,
            bake_anim_use_all_actions=False, bake_anim_force_startend_keying=True,
            bake_anim_step=1.0, bake_anim_simplify_factor=0.0,
            use_mesh_modifiers=False, mesh_smooth_type='FACE', path_mode='AUTO')
    return path


def export_bvh(context, path, arm_obj, *, up: str = 'Y', frame_range=None) -> Path:
    """Write ``path`` (.bvh) of the armature's animation over ``frame_range`` (default:
    the active action's), Y-up (``up='Y'``) or Blender's Z-up (``up='Z'``)."""
    path = _check_dir(path)
    start, end = frame_range or _frame_range(arm_obj, context.scene)
    with _Selection(context, [arm_obj]):
        _run("BVH", path, bpy.ops.export_anim.bvh, filepath=str(path), frame_start=int(start),
             frame_end=int(end), rotate_mode='NATIVE', root_transform_only=False, global_scale=1.0)
    if up.upper() == 'Y':
        atomic_write_text(path, bvh_z_up_to_y_up(path.read_text(encoding="utf-8")))
    elif up.upper() != 'Z':
        raise MocapError(f"BVH up axis must be 'Y' or 'Z', got {up!r}")
    return path


def export_iter(context, out_dir, arm_obj, mesh_obj=None, *, basename: str = "take",
                formats=FORMATS, bvh_up: str = 'Y'):
    """Export each of ``formats`` to ``out_dir/basename.<ext>``; a generator for progress.

    Yields ``(fraction, message)``; returns ``{format: Path}``.
    """
    out_dir = Path(bpy.path.abspath(str(out_dir)))
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise MocapError(f"unknown export format(s) {unknown}; choose from {', '.join(FORMATS)}")
    if not formats:
        raise MocapError("no export format chosen; tick glTF, FBX or BVH")
    written = {}
    for i, fmt in enumerate(formats):
        p = out_dir / f"{basename}.{fmt}"
        if fmt == "glb":
            written[fmt] = export_glb(context, p, arm_obj, mesh_obj)
        elif fmt == "fbx":
            written[fmt] = export_fbx(context, p, arm_obj, mesh_obj)
        else:
            written[fmt] = export_bvh(context, p, arm_obj, up=bvh_up)
        yield (i + 1) / len(formats), f"wrote {p.name}"
    return written
