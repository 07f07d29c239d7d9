"""Poses -> one action on the armature, keys on every frame, the fast F-curve path.

:func:`core.animation.blender_convert.pose_channels` turns the poses into pose-bone quaternions
(hemisphere-continuous) and the root bone's location; this module writes them with
``keyframe_points.add`` + ``foreach_set`` (hundreds of times faster than
``keyframe_insert``), linear interpolation between the per-frame keys.

Each take gets its own action (named after the take) and its own NLA track holding one
strip of that action; the newest take is also the armature's active action (so the
timeline shows it and exporters pick it), and the other takes' tracks are muted so they
do not blend with it.

Blender 4.4+ actions are layered (slots, channelbags); 4.2 / 4.3 keep ``Action.fcurves``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import bpy
import numpy as np

from ..core.animation.blender_convert import bone_name, pose_channels
from ..core.model.body_model import SHOULDER_SEGMENTS
from ..core.errors import MocapError

__all__ = ["BakeResult", "bake_iter", "bake", "TRACK_PROP"]

TRACK_PROP = "mocap_take"
_LINEAR = 1          # enum value of 'LINEAR' in FCurve keyframe interpolation


@dataclass
class BakeResult:
    action: object
    frames: int
    fcurves: int
    keys: int
    seconds: float


def _layered() -> bool:
    return bpy.app.version >= (4, 4, 0)


def _ensure_channelbag(action, slot):
    """The slot's channelbag in the action's first layer and keyframe strip, created as
    needed (``bpy_extras.anim_utils.action_ensure_channelbag_for_slot`` in Blender 5.0+;
    4.4 and 4.5 lack that helper but have the same API beneath it)."""
    layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
    strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type='KEYFRAME')
    return strip.channelbag(slot, ensure=True)


def _new_action(arm_obj, name: str):
    ad = arm_obj.animation_data or arm_obj.animation_data_create()
    action = bpy.data.actions.new(name)
    if not _layered():                      # Blender < 4.4 (reading id_root first warns there)
        action.id_root = 'OBJECT'
    if _layered():
        slot = action.slots.new(id_type='OBJECT', name=arm_obj.name)
        ad.action = action
        ad.action_slot = slot
        bag = _ensure_channelbag(action, slot)
        if bpy.app.version >= (5, 0, 0):
            def new_fcurve(path, index, group):
                return bag.fcurves.new(path, index=index, group_name=group)
        else:                               # 4.4 / 4.5: fcurves.new takes no group
            def new_fcurve(path, index, group):
                grp = bag.groups.get(group) or bag.groups.new(group)
                fc = bag.fcurves.new(path, index=index)
                fc.group = grp
                return fc
    else:
        slot = None
        ad.action = action

        def new_fcurve(path, index, group):
            return action.fcurves.new(path, index=index, action_group=group)
    return action, slot, new_fcurve


def _write(fc, frames_f32: np.ndarray, values) -> None:
    n = len(frames_f32)
    kp = fc.keyframe_points
    kp.add(n)
    co = np.empty(2 * n, dtype=np.float32)
    co[0::2] = frames_f32
    co[1::2] = values
    kp.foreach_set("co", co)
    kp.foreach_set("interpolation", np.full(n, _LINEAR, dtype=np.int8))
    fc.update()


def bake_iter(arm_obj, model, seq, *, take_name: str = "take", frame_start: int = 1,
              rest_root=(0.0, 0.0, 0.0), scene=None):
    """Bake ``seq`` (core.model.poses.PoseSequence) onto ``arm_obj``; a generator for progress.

    Yields ``(fraction, message)``; returns a :class:`BakeResult`.  The take's frame f is
    keyed at scene frame ``frame_start + f``.  Closing the generator early removes the
    half-written action.

    Parameters
    ----------
    arm_obj : armature object built by :func:`.armature.build_body` from ``model``
    model : core.model.body_model.BodyModel
    seq : core.model.poses.PoseSequence
    take_name : str
        Names the action and its NLA track.
    rest_root : (3,) metres
        The armature's rest root translation (``armature.rest_root_of``).
    scene : bpy.types.Scene, optional
        When given, its frame range and frame rate are set to the take's.
    """
    t0 = time.perf_counter()
    names = [bone_name(s.name) for s in model.segments]
    missing = [n for n in names if n not in arm_obj.pose.bones]
    if missing:
        raise MocapError(f"armature '{arm_obj.name}' lacks the bones {', '.join(missing)}; "
                         f"bake onto an armature made by Build Model")
    shifted = bool(np.any(np.asarray(seq.shoulder_shift) != 0))
    ch = pose_channels(model, seq.root_translation, seq.rotations, rest_root,
                       seq.shoulder_shift if shifted else None)
    frames = (np.asarray(seq.frames, dtype=np.float64) + frame_start).astype(np.float32)
    yield 0.1, f"{len(seq)} poses converted"

    ad = arm_obj.animation_data or arm_obj.animation_data_create()
    prev_action = ad.action
    action, slot, new_fcurve = _new_action(arm_obj, take_name)
    n_fc = 0
    try:
        root = names[0]
        for k in range(3):
            _write(new_fcurve(f'pose.bones["{root}"].location', k, root), frames, ch.location[:, k])
            n_fc += 1
        for b, bname in enumerate(names):
            pb = arm_obj.pose.bones[bname]
            pb.rotation_mode = 'QUATERNION'
            path = f'pose.bones["{bname}"].rotation_quaternion'
            for k in range(4):
                _write(new_fcurve(path, k, bname), frames, ch.quaternion[:, b, k])
                n_fc += 1
            if shifted and b in SHOULDER_SEGMENTS:     # the shoulder girdle moves the arm
                for k in range(3):
                    _write(new_fcurve(f'pose.bones["{bname}"].location', k, bname), frames,
                           ch.bone_location[:, b, k])
                    n_fc += 1
            yield 0.1 + 0.8 * (b + 1) / len(names), f"bone {bname}"
    except GeneratorExit:
        ad.action = prev_action
        bpy.data.actions.remove(action)
        raise
    action.use_fake_user = True
    action[TRACK_PROP] = take_name

    # one NLA track per take; mute the other takes' tracks so they do not blend
    for tr in ad.nla_tracks:
        if any(st.action is not None and st.action.get(TRACK_PROP) is not None for st in tr.strips):
            tr.mute = True
    track = ad.nla_tracks.new()
    track.name = take_name
    strip = track.strips.new(take_name, int(frames[0]), action)
    if slot is not None and hasattr(strip, "action_slot"):
        strip.action_slot = slot
    ad.action = action
    if slot is not None:
        ad.action_slot = slot

    if scene is not None:
        from ..core.animation.blender_convert import fps_to_blender

        scene.frame_start = int(frames[0])
        scene.frame_end = int(frames[-1])
        scene.render.fps, scene.render.fps_base = fps_to_blender(seq.fps)
    yield 1.0, f"baked {len(seq)} frames"
    return BakeResult(action, len(seq), n_fc, n_fc * len(seq), time.perf_counter() - t0)


def bake(arm_obj, model, seq, **kw) -> BakeResult:
    """:func:`bake_iter` run to the end (for scripts, tests and background mode)."""
    gen = bake_iter(arm_obj, model, seq, **kw)
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value
