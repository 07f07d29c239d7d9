"""Body model -> armature (one bone per segment) + super-quadric mesh bound to it.

Bones come from :func:`core.animation.blender_convert.bone_rest` (Rigify-style names, heads at the
joints, rolls so that a bone's rest matrix is the segment frame times
``BONE_FROM_SEGMENT``).  The body is one mesh object holding every segment's tapered
super-quadric (``BodyModel.mesh``) in the rest pose; each segment's vertices are in a
vertex group named after its bone with weight 1 and an Armature modifier deforms them,
so every segment moves rigidly with its bone and glTF / FBX export it as a skinned mesh.

The armature object keeps the model it was built from (``mocap_model``, JSON) and the
rest root translation (``mocap_rest_root``), which :mod:`.bake` needs to key poses.
"""
from __future__ import annotations

import json

import bpy
import numpy as np

from ..core.animation.blender_convert import bone_rest
from ..core.model.body_model import BodyModel, Pose

__all__ = ["build_body", "model_of", "rest_root_of", "mesh_of", "SIDE_COLOURS"]

SIDE_COLOURS = {
    "L": (0.20, 0.45, 0.90, 1.0),   # subject's left: blue
    "R": (0.90, 0.30, 0.20, 1.0),   # subject's right: red
    "C": (0.80, 0.78, 0.72, 1.0),   # trunk, neck, head
}


def _side(bone: str) -> str:
    return bone[-1] if bone.endswith((".L", ".R")) else "C"


def _material(name: str, colour):
    mat = bpy.data.materials.get(name)
    if mat is None:
        mat = bpy.data.materials.new(name)
    mat.diffuse_color = colour
    return mat


def build_body(scene, model: BodyModel, *, name: str = "Mocap", rest_root=None,
               n_around: int = 24, n_along: int = 16, collection=None):
    """Create the armature and its body mesh in ``scene``.

    Parameters
    ----------
    scene : bpy.types.Scene
    model : core.model.body_model.BodyModel
    name : str
        Armature object name (the mesh is ``name + "_body"``).
    rest_root : (3,) metres, optional
        Root translation of the rest pose; default: standing on the floor (z = 0).
    n_around, n_along : int
        Super-quadric mesh resolution.
    collection : bpy.types.Collection, optional
        Default: the scene's master collection.

    Returns
    -------
    (armature object, mesh object)
    """
    if rest_root is None:
        rest_root = model.standing_pose().root_translation
    rest_root = np.asarray(rest_root, dtype=np.float64)
    br = bone_rest(model, rest_root)
    coll = collection or scene.collection

    arm = bpy.data.armatures.new(name)
    arm.display_type = 'OCTAHEDRAL'
    arm_obj = bpy.data.objects.new(name, arm)
    arm_obj.show_in_front = True
    coll.objects.link(arm_obj)
    arm_obj["mocap_model"] = json.dumps(model.to_dict())
    arm_obj["mocap_rest_root"] = [float(v) for v in rest_root]

    view_layer = bpy.context.view_layer
    if bpy.context.object is not None and bpy.context.object.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    view_layer.objects.active = arm_obj
    arm_obj.select_set(True)
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        ebs = []
        for i, bname in enumerate(br.names):
            eb = arm.edit_bones.new(bname)
            eb.head = br.heads[i].tolist()
            eb.tail = br.tails[i].tolist()
            eb.roll = float(br.rolls[i])
            ebs.append(eb)
        for i, p in enumerate(br.parents):
            if p >= 0:
                ebs[i].parent = ebs[p]
                ebs[i].use_connect = bool(br.connected[i])
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')
    for pb in arm_obj.pose.bones:
        pb.rotation_mode = 'QUATERNION'

    # ---- body mesh (rest pose, armature space == world: the armature is at the origin)
    body = model.mesh(Pose(rest_root, np.zeros((len(model.segments), 3))), n_around, n_along)
    me = bpy.data.meshes.new(name + "_body")
    nv, nf = len(body.vertices), len(body.faces)
    me.vertices.add(nv)
    me.vertices.foreach_set("co", body.vertices.astype(np.float32).ravel())
    me.loops.add(3 * nf)
    me.loops.foreach_set("vertex_index", body.faces.astype(np.int32).ravel())
    me.polygons.add(nf)
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * nf, 3, dtype=np.int32))
    me.update()
    me.validate()
    sides = [_side(b) for b in br.names]
    order = ("C", "L", "R")
    for s in order:
        me.materials.append(_material(f"mocap_{s}", SIDE_COLOURS[s]))
    mat_index = np.array([order.index(sides[k]) for k in body.face_segment], dtype=np.int32)
    me.polygons.foreach_set("material_index", mat_index)
    if hasattr(me, "shade_smooth"):
        me.shade_smooth()
    else:  # Blender < 4.1
        me.polygons.foreach_set("use_smooth", np.ones(nf, dtype=bool))
    me.update()
    mesh_obj = bpy.data.objects.new(name + "_body", me)
    coll.objects.link(mesh_obj)
    for i, bname in enumerate(br.names):
        vg = mesh_obj.vertex_groups.new(name=bname)
        vg.add(np.flatnonzero(body.vertex_segment == i).tolist(), 1.0, 'REPLACE')
    mod = mesh_obj.modifiers.new("Armature", 'ARMATURE')
    mod.object = arm_obj
    mod.use_vertex_groups = True
    mod.use_bone_envelopes = False
    mesh_obj.parent = arm_obj
    mesh_obj["mocap_body"] = True
    arm_obj.select_set(True)
    view_layer.objects.active = arm_obj
    return arm_obj, mesh_obj


def model_of(arm_obj) -> BodyModel:
    """The body model an armature was built from (``MocapError`` if it has none)."""
    from ..core.errors import MocapError

    data = arm_obj.get("mocap_model") if arm_obj is not None else None
    if data is None:
        raise MocapError(f"object '{getattr(arm_obj, 'name', None)}' is not a mocap armature "
                         f"(no stored body model); build one with Build Model first")
    return BodyModel.from_dict(json.loads(data))


def rest_root_of(arm_obj) -> np.ndarray:
    return np.array(arm_obj.get("mocap_rest_root", (0.0, 0.0, 0.0)), dtype=np.float64)


def mesh_of(arm_obj):
    """The body mesh object bound to ``arm_obj`` (or None)."""
    for child in arm_obj.children:
        if child.type == 'MESH' and child.get("mocap_body"):
            return child
    return None
