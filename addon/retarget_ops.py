"""Retarget the baked mocap action onto another armature (the user's character).

:func:`retarget` reads the source armature's posed bone matrices frame by frame and both
armatures' rest matrices, hands them to :func:`core.animation.retarget.retarget_matrices` (the math,
on arrays) and keys the target's pose bones with the fast F-curve path of :mod:`.bake`.
A target whose bones are driven by constraints (a generated Rigify rig: its FK controls
hang under constrained MCH bones) is solved through Blender's own evaluation, one level
of mapped bones at a time, so that each control's key gives the wanted world rotation
whatever its parents do; a plain armature (Mixamo, Unreal mannequin, a metarig) takes the
closed form.  :func:`load_character` brings a character in from a .blend (the headless
``mocap bake --target``).

The "Retarget" panel (sidebar, Mocap tab) chooses the bone map (detected from the active
armature's bone names, a shipped one, a TOML file, or a map edited in the panel and saved
as TOML); bones the map names that the target lacks are shown in red and stop
``MOCAP_OT_retarget`` ("Retarget to Active Armature") with a message naming them.
Its settings are ``scene.mocap.retarget`` (:class:`MOCAP_PG_retarget`).
"""
from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, StringProperty

from ..core.errors import MocapError
from ..core.animation.retarget import (BUILTIN_MAPS, LEGS, ROOT_BONE, BoneMap, RetargetError, basis_matrices,
                                       check_map, guess_map, leg_length, load_map, map_from_dict,
                                       matrices_to_loc_quat, retarget_matrices, save_map)
from . import bake as _bake

__all__ = ["retarget", "resolve_map", "load_character", "MOCAP_OT_retarget", "MOCAP_OT_retarget_edit_map",
           "MOCAP_OT_retarget_save_map", "MOCAP_PG_retarget", "MOCAP_PT_retarget", "CLASSES", "PROPERTY_CLASSES"]

_MAP_LABELS = {"mixamo": "Mixamo", "unreal": "Unreal Mannequin", "rigify": "Rigify (generated rig, FK)",
               "rigify_metarig": "Rigify Metarig", "rigify_def": "Rigify DEF Bones"}


def _mat(m) -> np.ndarray:
    return np.array([list(r) for r in m], dtype=np.float64)


def _ordered(arm_obj):
    """Target bone names, parents first, and their parent indices."""
    names = []

    def walk(b):
        names.append(b.name)
        for c in b.children:
            walk(c)
    for b in arm_obj.data.bones:
        if b.parent is None:
            walk(b)
    index = {n: i for i, n in enumerate(names)}
    parents = [index[arm_obj.data.bones[n].parent.name] if arm_obj.data.bones[n].parent else -1 for n in names]
    return names, parents


def _constrained(arm_obj) -> bool:
    """Whether constraints or drivers move ``arm_obj``'s bones (then the closed form,
    which assumes plain parenting, does not hold)."""
    ad = arm_obj.animation_data
    return any(len(pb.constraints) for pb in arm_obj.pose.bones) or bool(ad is not None and len(ad.drivers))


def resolve_map(bone_map, target=None) -> BoneMap:
    """A BoneMap from a BoneMap, a shipped map's name, a TOML path, or ``"auto"`` (the
    first shipped map whose bones ``target`` has, :func:`core.animation.retarget.guess_map`)."""
    if isinstance(bone_map, BoneMap):
        return bone_map
    if str(bone_map).lower() == "auto":
        if target is None:
            raise RetargetError("bone map 'auto' needs the target armature")
        return guess_map([b.name for b in target.data.bones], f"armature '{target.name}'")
    m = str(bone_map)
    return load_map(m if m in BUILTIN_MAPS else bpy.path.abspath(m))


def _set_properties(target, bmap: BoneMap) -> None:
    missing = [b for b in bmap.properties if b not in target.pose.bones]
    if missing:
        raise RetargetError(f"armature '{target.name}' lacks the pose bone(s) {missing} whose properties the map "
                            f"'{bmap.name}' sets ([properties]); fix or remove those lines")
    for b, kv in bmap.properties.items():
        for k, v in kv.items():
            target.pose.bones[b][k] = v


def _solve_evaluated(target, tnames, tparents, pose, moved, root_t):
    """Basis (location, quaternion) of the ``moved`` target bones giving the armature-space
    rotations of ``pose`` (F, Bt, 4, 4) through Blender's evaluation (constraints and
    drivers included): per frame, mapped bones level by level (a level = how many mapped
    ancestors a bone has), each level after its parents are evaluated.  The root's head
    goes where ``pose`` puts it; the other bones' heads stay where their parents take them."""
    from mathutils import Matrix

    depth = {}
    for t in range(len(tnames)):
        p = tparents[t]
        depth[t] = (depth[p] + (p in moved)) if p >= 0 else 0
    levels = [sorted(t for t in moved if depth[t] == d) for d in sorted({depth[t] for t in moved})]
    F, Bt = pose.shape[:2]
    loc = np.zeros((F, Bt, 3))
    quat = np.zeros((F, Bt, 4))
    quat[..., 0] = 1.0
    vl = bpy.context.view_layer
    pbs = [target.pose.bones[n] for n in tnames]
    for k in range(F):
        for level in levels:
            for t in level:
                pb = pbs[t]
                M = Matrix(pose[k, t].tolist())
                if t != root_t:
                    M.translation = pb.matrix.translation
                basis = target.convert_space(pose_bone=pb, matrix=M, from_space='POSE', to_space='LOCAL')
                lo, q, _ = basis.decompose()
                pb.rotation_quaternion = q
                quat[k, t] = tuple(q)
                if t == root_t:
                    pb.location = lo
                    loc[k, t] = tuple(lo)
            vl.update()
    for t in moved:                         # hemisphere-continuous keys
        for k in range(1, F):
            if quat[k, t] @ quat[k - 1, t] < 0:
                quat[k, t] *= -1.0
    return loc, quat


def retarget(scene, source, target, bone_map="auto", *, frame_range=None, action_name=None,
             allow_missing: bool = False, evaluate=None):
    """Key ``target``'s pose bones so that it follows ``source`` (armature objects) over
    ``frame_range`` (default: the scene's).

    ``bone_map``: a BoneMap, a shipped map's name, a TOML file or ``"auto"``
    (:func:`resolve_map`).  Bones the map names that ``target`` lacks are an error unless
    ``allow_missing``.  ``evaluate``: solve through Blender's evaluation (default: when
    constraints or drivers move the target's bones).  Every pose bone of the target
    starts from its rest pose; the map's ``[properties]`` are set first.  Returns the new
    action (also the target's active one)."""
    if source.type != 'ARMATURE' or target.type != 'ARMATURE':
        raise MocapError("retargeting needs two armatures")
    if source == target:
        raise MocapError("the target armature is the mocap armature itself; select the character's armature")
    bmap = resolve_map(bone_map, target)
    tnames, tparents = _ordered(target)
    snames = [b.name for b in source.data.bones]
    kept = check_map(bmap, tnames, f"armature '{target.name}'", source_names=snames, allow_missing=allow_missing)
    tidx = {n: i for i, n in enumerate(tnames)}
    sidx = {n: i for i, n in enumerate(snames)}
    pairs = [(tidx[t], sidx[s]) for s, t in kept]
    root = (tidx[bmap.bones[ROOT_BONE]], sidx[ROOT_BONE])
    _set_properties(target, bmap)
    if target.mode != 'OBJECT' and bpy.context.object == target:
        bpy.ops.object.mode_set(mode='OBJECT')
    bpy.context.view_layer.update()          # an object appended a moment ago has no matrix_world yet
    to_target = np.linalg.inv(_mat(target.matrix_world))
    common = to_target @ _mat(source.matrix_world)           # source armature space -> target's
    src_rest = common @ np.stack([_mat(source.data.bones[n].matrix_local) for n in snames])
    tgt_rest = np.stack([_mat(target.data.bones[n].matrix_local) for n in tnames])
    scales = []
    for chain in LEGS:
        if all(c in bmap.bones for c in chain):
            lt = leg_length(tgt_rest, tnames, [bmap.bones[c] for c in chain])
            ls = leg_length(src_rest, snames, chain)
            if np.isfinite(lt) and np.isfinite(ls) and ls > 0:
                scales.append(lt / ls)
    scale = float(np.mean(scales)) if scales else 1.0
    f0, f1 = frame_range or (scene.frame_start, scene.frame_end)
    frames = np.arange(int(f0), int(f1) + 1)
    keep = scene.frame_current
    # the target starts from rest, unanimated (its old action would override the solve)
    ad = target.animation_data or target.animation_data_create()
    ad.action = None
    for pb in target.pose.bones:
        pb.location = (0.0, 0.0, 0.0)
        pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
        pb.rotation_euler = (0.0, 0.0, 0.0)
        pb.scale = (1.0, 1.0, 1.0)
    moved = {t for t, _ in pairs}
    for t in moved:
        target.pose.bones[tnames[t]].rotation_mode = 'QUATERNION'
    src_pose = np.empty((len(frames), len(snames), 4, 4))
    for k, f in enumerate(frames):
        scene.frame_set(int(f))
        src_pose[k] = [common @ _mat(source.pose.bones[n].matrix) for n in snames]
    feet = [tidx[bmap.bones[c[2]]] for c in LEGS if c[2] in bmap.bones and bmap.bones[c[2]] in tidx]
    up = to_target[:3, :3] @ np.array([0.0, 0.0, 1.0])         # the world's up in the target's frame
    pose = retarget_matrices(src_rest, src_pose, tgt_rest, tparents, pairs, root, scale=scale, feet=feet, up=up)
    if evaluate is None:
        evaluate = _constrained(target)
    if evaluate:
        loc, quat = _solve_evaluated(target, tnames, tparents, pose, moved, root[0])
    else:
        loc, quat = matrices_to_loc_quat(basis_matrices(tgt_rest, tparents, pose))
    scene.frame_set(keep)
    action, slot, new_fcurve = _bake._new_action(target, action_name or f"{target.name}_mocap")
    fr = frames.astype(np.float32)
    for b in sorted(moved):
        name = tnames[b]
        for k in range(4):
            _bake._write(new_fcurve(f'pose.bones["{name}"].rotation_quaternion', k, name), fr, quat[:, b, k])
        if b == root[0]:
            for k in range(3):
                _bake._write(new_fcurve(f'pose.bones["{name}"].location', k, name), fr, loc[:, b, k])
    action.use_fake_user = True
    ad.action = action
    if slot is not None:
        ad.action_slot = slot
    action["mocap_retarget"] = f"{source.name} -> {target.name} ({bmap.name}, scale {scale:.3f})"
    scene.frame_set(keep)
    return action


def load_character(scene, blend_path, *, object_name=None, bone_map="auto"):
    """Append a character from ``blend_path`` into ``scene`` (a new collection): the
    armature ``object_name`` (default: the one armature of the file that carries the
    bone map's bones) and the objects parented to it or deformed by it.  Returns
    (armature object, [other objects])."""
    path = Path(bpy.path.abspath(str(blend_path)))
    if not path.is_file():
        raise MocapError(f"target rig {path}: no such file (a .blend holding your character's armature)")
    try:
        with bpy.data.libraries.load(str(path), link=False) as (src, dst):
            dst.objects = list(src.objects)
    except (OSError, RuntimeError) as exc:
        raise MocapError(f"target rig {path}: cannot read it as a .blend ({str(exc).strip()})") from None
    objs = [o for o in dst.objects if o is not None]
    arms = [o for o in objs if o.type == 'ARMATURE']
    if object_name:
        pick = [o for o in arms if o.name == object_name]
        if not pick:
            raise MocapError(f"target rig {path}: no armature named '{object_name}' "
                             f"(its armatures: {', '.join(o.name for o in arms) or 'none'})")
    else:
        if isinstance(bone_map, BoneMap) or str(bone_map).lower() != "auto":
            bmap = resolve_map(bone_map)
            pick = [o for o in arms if bmap.bones[ROOT_BONE] in o.data.bones]
            if len(pick) > 1:
                pick = [o for o in pick if all(t in o.data.bones for t in bmap.bones.values())] or pick
        else:
            pick = []
            for o in arms:
                try:
                    guess_map([b.name for b in o.data.bones])
                    pick.append(o)
                except RetargetError:
                    pass
        if len(pick) != 1:
            what = "no armature fits" if not pick else f"{len(pick)} armatures fit"
            raise MocapError(f"target rig {path}: {what} the bone map (armatures: "
                             f"{', '.join(sorted(o.name for o in arms)) or 'none'}); name one with --target-object")
    arm = pick[0]

    def belongs(o):
        p = o
        while p is not None:
            if p.parent == arm:
                return True
            p = p.parent
        return any(m.type == 'ARMATURE' and m.object == arm for m in getattr(o, "modifiers", ()))
    others = [o for o in objs if o is not arm and belongs(o)]
    coll = bpy.data.collections.new(f"{path.stem}_character")
    scene.collection.children.link(coll)
    for o in [arm] + others:
        coll.objects.link(o)
    for o in objs:                                     # the rest of the file is not kept
        if o.users == 0:
            bpy.data.objects.remove(o)
    bpy.context.view_layer.update()
    return arm, others


# --------------------------------------------------------------------------------------
# the panel's settings and operators
# --------------------------------------------------------------------------------------

def _map_items(_self, _context):
    items = [('AUTO', "Detect", "The first shipped map whose bones the active armature has")]
    items += [(m, _MAP_LABELS.get(m, m), f"The shipped '{m}' map") for m in BUILTIN_MAPS]
    items += [('FILE', "From File", "A bone map .toml file"),
              ('EDITED', "Edited Below", "The bone pairs listed in this panel")]
    return items


_ITEMS = _map_items(None, None)          # a static list: Blender keeps the strings alive


class MOCAP_PG_bone_pair(bpy.types.PropertyGroup):
    source: StringProperty(name="Mocap Bone", description="Bone of the mocap armature")
    target: StringProperty(name="Target Bone", description="Bone of your character that follows it "
                                                           "(empty: not retargeted)")


class MOCAP_PG_retarget(bpy.types.PropertyGroup):
    """Retarget settings (``scene.mocap.retarget``)."""

    bone_map: EnumProperty(name="Bone Map", items=_ITEMS, default='AUTO',
                           description="How the mocap bones map onto your character's bones")
    map_path: StringProperty(name="Map File", subtype='FILE_PATH',
                             description="A bone map .toml ([bones]: mocap bone = \"target bone\")")
    pairs: CollectionProperty(type=MOCAP_PG_bone_pair)
    edited_from: StringProperty(name="Edited From", description="The map the edited pairs started from")
    allow_missing: BoolProperty(name="Skip Missing Bones", default=False,
                                description="Retarget the bones the character has and leave out the map's "
                                            "other bones (otherwise they are an error)")


def _edited_map(s) -> BoneMap:
    bones = {p.source: p.target.strip() for p in s.pairs if p.target.strip()}
    if not bones:
        raise RetargetError("the edited map is empty: press Edit Map to fill it from a map first")
    props = {}
    if s.edited_from:
        try:
            props = resolve_map(s.edited_from).properties
        except MocapError:
            props = {}
    return map_from_dict({"bones": bones, **({"properties": props} if props else {})}, "the edited map", "edited")


def panel_map(scene, target) -> BoneMap:
    """The bone map the Retarget panel has chosen for ``target``."""
    s = scene.mocap.retarget
    if s.bone_map == 'EDITED':
        return _edited_map(s)
    if s.bone_map == 'FILE':
        if not s.map_path:
            raise RetargetError("choose a bone map file (Map File), or another Bone Map")
        return resolve_map(s.map_path)
    return resolve_map(s.bone_map.lower() if s.bone_map == 'AUTO' else s.bone_map, target)


def _target(context):
    tgt = context.object
    if tgt is None or tgt.type != 'ARMATURE':
        raise MocapError("select your character's armature (the active object) first")
    return tgt


class MOCAP_OT_retarget(bpy.types.Operator):
    """Key the active armature (your character) to follow the mocap armature's action,
    through a bone map (Mixamo, Unreal mannequin, Rigify, or your own TOML file)"""

    bl_idname = "mocap.retarget"
    bl_label = "Retarget to Active Armature"
    bl_options = {'REGISTER', 'UNDO'}

    bone_map: StringProperty(name="Bone Map", default="",
                             description=f"auto, {', '.join(BUILTIN_MAPS)}, or a bone map .toml file; "
                                         "empty: the Retarget panel's choice")

    def execute(self, context):
        from .operators import _armature

        try:
            src = _armature(context)
            tgt = _target(context)
            bmap = resolve_map(self.bone_map, tgt) if self.bone_map else panel_map(context.scene, tgt)
            action = retarget(context.scene, src, tgt, bmap,
                              allow_missing=context.scene.mocap.retarget.allow_missing)
        except MocapError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"retargeted onto {tgt.name} with the {bmap.name} map: action {action.name}")
        return {'FINISHED'}


class MOCAP_OT_retarget_edit_map(bpy.types.Operator):
    """Fill the panel's bone pairs from the chosen map (detected, shipped or file), to edit
    them against the active armature's bones"""

    bl_idname = "mocap.retarget_edit_map"
    bl_label = "Edit Map"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        s = context.scene.mocap.retarget
        try:
            tgt = context.object if context.object is not None and context.object.type == 'ARMATURE' else None
            if s.bone_map == 'EDITED':
                raise RetargetError("the pairs are already being edited; choose a map to start again from it")
            if s.bone_map == 'AUTO' and tgt is None:
                raise MocapError("select your character's armature to detect its map, or choose a map")
            bmap = panel_map(context.scene, tgt)
        except MocapError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        s.pairs.clear()
        for src_name, tgt_name in bmap.bones.items():
            p = s.pairs.add()
            p.source, p.target = src_name, tgt_name
        s.edited_from = bmap.name if bmap.name in BUILTIN_MAPS else (s.map_path if s.bone_map == 'FILE' else "")
        s.bone_map = 'EDITED'
        return {'FINISHED'}


class MOCAP_OT_retarget_save_map(bpy.types.Operator):
    """Write the chosen bone map (or the pairs edited in the panel) to a .toml file, and
    use that file from now on"""

    bl_idname = "mocap.retarget_save_map"
    bl_label = "Save Map"
    bl_options = {'REGISTER'}

    filepath: StringProperty(subtype='FILE_PATH', default="bone_map.toml")
    filter_glob: StringProperty(default="*.toml", options={'HIDDEN'})

    def invoke(self, context, _event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def execute(self, context):
        s = context.scene.mocap.retarget
        try:
            tgt = context.object if context.object is not None and context.object.type == 'ARMATURE' else None
            bmap = panel_map(context.scene, tgt)
            path = save_map(bmap, bpy.path.abspath(self.filepath),
                            comment=f"Bone map saved from Blender ({bmap.name}"
                                    + (f", for armature '{tgt.name}'" if tgt is not None else "") + ")")
        except MocapError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        s.map_path = str(path)
        s.bone_map = 'FILE'
        self.report({'INFO'}, f"bone map written to {path}")
        return {'FINISHED'}


class MOCAP_PT_retarget(bpy.types.Panel):
    bl_idname = "MOCAP_PT_retarget"
    bl_label = "Retarget"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Mocap"
    bl_order = 10                       # below the main Mocap panel

    def draw(self, context):
        s = context.scene.mocap.retarget
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        tgt = context.object if context.object is not None and context.object.type == 'ARMATURE' else None
        mocap = getattr(context.scene, "mocap", None)
        if tgt is None or (mocap is not None and tgt == mocap.armature):
            layout.label(text="Select your character's armature", icon='INFO')
        else:
            layout.label(text=f"Target: {tgt.name}", icon='ARMATURE_DATA')
        layout.prop(s, "bone_map")
        if s.bone_map == 'FILE':
            layout.prop(s, "map_path")
        if s.bone_map == 'EDITED':
            col = layout.column(align=True)
            for p in s.pairs:
                row = col.row(align=True)
                row.alert = tgt is not None and bool(p.target) and p.target not in tgt.data.bones
                if tgt is not None:
                    row.prop_search(p, "target", tgt.data, "bones", text=p.source)
                else:
                    row.prop(p, "target", text=p.source)
        elif tgt is not None:
            try:
                bmap = panel_map(context.scene, tgt)
                missing = [t for t in bmap.bones.values() if t not in tgt.data.bones]
                if missing:
                    box = layout.box()
                    box.alert = True
                    box.label(text=f"{tgt.name} lacks {len(missing)} bone(s) of this map:", icon='ERROR')
                    for t in missing[:6]:
                        box.label(text=t)
                else:
                    layout.label(text=f"Map: {bmap.name}, all {len(bmap.bones)} bones found", icon='CHECKMARK')
            except MocapError as exc:
                box = layout.box()
                box.alert = True
                box.label(text=str(exc)[:120], icon='ERROR')
        layout.prop(s, "allow_missing")
        row = layout.row(align=True)
        row.operator("mocap.retarget_edit_map", icon='GREASEPENCIL')
        row.operator("mocap.retarget_save_map", icon='FILE_TICK')
        layout.operator("mocap.retarget", icon='ARMATURE_DATA')


#: registered before :mod:`.properties` (``scene.mocap.retarget`` points at them)
PROPERTY_CLASSES = (MOCAP_PG_bone_pair, MOCAP_PG_retarget)
CLASSES = (MOCAP_OT_retarget, MOCAP_OT_retarget_edit_map, MOCAP_OT_retarget_save_map, MOCAP_PT_retarget)
