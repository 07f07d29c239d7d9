"""Baking 300 frames into Blender (PyPI ``bpy``): ``bake_300_frames_s``.

Times :func:`addon.bake.bake` (pose -> bone channels in NumPy, 63 F-curves written with
``keyframe_points.foreach_set``, the NLA track) for a 300-frame motion on the default
model's armature; the median of several runs, each on a fresh armature.  The full run
also times the same keys written with ``keyframe_insert`` (the usual slow path) for
scale: ``bake_keyframe_insert_300_frames_s`` and ``bake_speedup_vs_keyframe_insert``.
"""
from __future__ import annotations

import os
import statistics
import tempfile
import time

import numpy as np

N_FRAMES = 300


def _keyframe_insert(arm_obj, model, seq, ch, names):
    """The slow reference: one keyframe_insert per channel and frame."""
    import bpy

    scene = bpy.context.scene
    for k, f in enumerate(seq.frames):
        fr = int(f) + 1
        pb = arm_obj.pose.bones[names[0]]
        pb.location = ch.location[k].tolist()
        pb.keyframe_insert("location", frame=fr, group=names[0])
        for b, name in enumerate(names):
            pb = arm_obj.pose.bones[name]
            pb.rotation_quaternion = ch.quaternion[k, b].tolist()
            pb.keyframe_insert("rotation_quaternion", frame=fr, group=name)
    return scene


def run(quick: bool = False) -> dict:
    tmp = tempfile.mkdtemp(prefix="mocap-bench-bake-")
    os.environ.setdefault("BLENDER_USER_RESOURCES", os.path.join(tmp, "blender"))
    os.environ.setdefault("XDG_CACHE_HOME", os.path.join(tmp, "cache"))
    import bpy

    from mocap.addon import armature, bake
    from mocap.core.animation.blender_convert import bone_name, pose_channels
    from mocap.core.model.anthropometry import default_model
    from mocap.core.model.poses import PoseSequence
    from mocap.core.model.synthetic import motion

    model = default_model(1.75)
    poses = motion(model, N_FRAMES, 30.0, "exercise")  # the sample take's own motion
    tr = np.stack([p.root_translation for p in poses])
    rv = np.stack([p.rotations for p in poses])
    seq = PoseSequence(np.arange(N_FRAMES), tr, rv, None, fps=30.0)
    times = []
    for rep in range(3 if quick else 7):
        bpy.ops.wm.read_homefile(use_empty=True)
        arm, _mesh = armature.build_body(bpy.context.scene, model)
        rest = armature.rest_root_of(arm)
        t0 = time.perf_counter()
        res = bake.bake(arm, model, seq, take_name=f"take{rep}", rest_root=rest, scene=bpy.context.scene)
        times.append(time.perf_counter() - t0)
        assert res.keys == N_FRAMES * 63
    out = {"bake_300_frames_s": statistics.median(times)}
    if not quick:
        bpy.ops.wm.read_homefile(use_empty=True)
        arm, _mesh = armature.build_body(bpy.context.scene, model)
        names = [bone_name(s.name) for s in model.segments]
        t0 = time.perf_counter()
        ch = pose_channels(model, seq.root_translation, seq.rotations, armature.rest_root_of(arm))
        _keyframe_insert(arm, model, seq, ch, names)
        slow = time.perf_counter() - t0
        out["bake_keyframe_insert_300_frames_s"] = slow
        out["bake_speedup_vs_keyframe_insert"] = slow / out["bake_300_frames_s"]
    return out


if __name__ == "__main__":
    print(run(quick=False))
