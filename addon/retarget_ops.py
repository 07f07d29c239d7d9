"""Retarget the baked mocap action onto another armature (the user's character).

:func:`retarget` reads the source armature's posed bone matrices frame by frame and both
armatures' rest matrices, hands them to :func:`core.animation.retarget.retarget_matrices` (the math,
on arrays) and keys the target's pose bones with the fast F-curve path of :mod:`.bake`.
``MOCAP_OT_retarget`` ("Retarget to Active Armature") does it from the sidebar: the
source is the panel's mocap armature, the target the active armature.
"""
from __future__ import annotations

import bpy
import numpy as np
from bpy.props import StringProperty

from ..core.errors import MocapError
from ..core.animation.retarget import (BUILTIN_MAPS, LEGS, RetargetError, basis_matrices, leg_length,
                                       load_map, matrices_to_loc_quat, retarget_matrices)
from . import bake as _bake

__all__ = ["retarget", "MOCAP_OT_retarget", "CLASSES"]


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
    parents = [names.index(arm_obj.data.bones[n].parent.name) if arm_obj.data.bones[n].parent else -1
               for n in names]
    return names, parents


def retarget(scene, source, target, bone_map="mixamo", *, frame_range=None, action_name=None):
    """Key ``target``'s pose bones so that it follows ``source`` (armature objects) over
    ``frame_range`` (default: the scene's); ``bone_map`` a shipped map's name or a TOML
    file.  Returns the new action."""
    bmap = load_map(bone_map) if not hasattr(bone_map, "bones") else bone_map
    if source.type != 'ARMATURE' or target.type != 'ARMATURE':
        raise MocapError("retargeting needs two armatures")
    if source == target:
        raise MocapError("the target armature is the mocap armature itself; select the character's armature")
    tnames, tparents = _ordered(target)
    snames = [b.name for b in source.data.bones]
    pairs = [(tnames.index(t), snames.index(s)) for s, t in bmap.bones.items() if t in tnames and s in snames]
    missing = [t for s, t in bmap.bones.items() if t not in tnames]
    if bmap.bones[bmap.root] not in tnames or bmap.root not in snames:
        raise RetargetError(f"armature '{target.name}' lacks the map's root bone '{bmap.bones[bmap.root]}'"
                            + (f" (and {len(missing) - 1} more of its bones)" if len(missing) > 1 else "")
                            + f"; choose another map ({', '.join(BUILTIN_MAPS)}) or pass your own file")
    root = (tnames.index(bmap.bones[bmap.root]), snames.index(bmap.root))
    to_target = np.linalg.inv(_mat(target.matrix_world))
    s_world = _mat(source.matrix_world)
    common = to_target @ s_world                   # source armature space -> target's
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
    src_pose = np.empty((len(frames), len(snames), 4, 4))
    for k, f in enumerate(frames):
        scene.frame_set(int(f))
        src_pose[k] = [common @ _mat(source.pose.bones[n].matrix) for n in snames]
    scene.frame_set(keep)
    pose = retarget_matrices(src_rest, src_pose, tgt_rest, tparents, pairs, root, scale=scale)
    loc, quat = matrices_to_loc_quat(basis_matrices(tgt_rest, tparents, pose))
    action, slot, new_fcurve = _bake._new_action(target, action_name or f"{target.name}_mocap")
    fr = frames.astype(np.float32)
    moved = {t for t, _ in pairs}
    for b, name in enumerate(tnames):
        pb = target.pose.bones[name]
        pb.rotation_mode = 'QUATERNION'
        if b not in moved:
            continue
        for k in range(4):
            _bake._write(new_fcurve(f'pose.bones["{name}"].rotation_quaternion', k, name), fr, quat[:, b, k])
        if b == root[0]:
            for k in range(3):
                _bake._write(new_fcurve(f'pose.bones["{name}"].location', k, name), fr, loc[:, b, k])
    action.use_fake_user = True
    ad = target.animation_data
    ad.action = action
    if slot is not None:
        ad.action_slot = slot
    action["mocap_retarget"] = f"{source.name} -> {target.name} ({bmap.name}, scale {scale:.3f})"
    return action


class MOCAP_OT_retarget(bpy.types.Operator):
    """Key the active armature (your character) to follow the mocap armature's action,
    through a bone map (Mixamo, Unreal mannequin, Rigify, or your own TOML file)"""

    bl_idname = "mocap.retarget"
    bl_label = "Retarget to Active Armature"
    bl_options = {'REGISTER', 'UNDO'}

    bone_map: StringProperty(name="Bone Map", default="mixamo",
                             description=f"{', '.join(BUILTIN_MAPS)}, or a bone map .toml file")

    def execute(self, context):
        from .operators import _armature

        try:
            src = _armature(context)
            tgt = context.object
            if tgt is None or tgt.type != 'ARMATURE':
                raise MocapError("select your character's armature (the active object) first")
            m = self.bone_map
            if m not in BUILTIN_MAPS:
                m = bpy.path.abspath(m)
            action = retarget(context.scene, src, tgt, m)
        except MocapError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, f"retargeted onto {tgt.name}: action {action.name}")
        return {'FINISHED'}


CLASSES = (MOCAP_OT_retarget,)
