"""Headless baking: cameras + body model + a poses.json -> take.blend, .glb, .fbx, .bvh.

Three ways in, all ending in :func:`bake_take`:

* ``blender -b -P addon/blender_bake.py -- bake --poses POSES --out DIR [--take TAKE]``
  (a real Blender binary; the script finds this package next to itself);
* ``blender -b --addons bl_ext.<repo>.markerless_mocap -c mocap bake ...`` once the
  extension is installed (the add-on registers :func:`main` as the ``mocap`` command);
* ``python -c "from mocap.addon.headless import main; main(['bake', ...])"`` with the
  PyPI ``bpy`` module (what the tests do).

This is *baking given poses*: ``mocap run`` (track a take, then bake) needs the tracker,
which is a separate stage.

With ``--target RIG.blend`` (and ``--map``, default ``auto``: the first shipped map whose
bones the character has) the character's armature and the meshes it deforms are
appended from RIG.blend, the mocap action is retargeted onto it
(:func:`.retarget_ops.retarget`), the output .blend holds it with its action, and each
of glb / fbx also goes out as ``<basename>_retargeted.glb`` / ``.fbx``: the character
alone (armature + its meshes, its action), with the same export settings as the mocap
armature's (BLENDER_NOTES.md's export traps: no leaf bones, only the active action, keys
on every frame); a control rig (constraints move its bones, as in a generated Rigify
rig) goes out as its deform bones only, the skeleton game engines take.
"""
from __future__ import annotations

import argparse
import gc
import sys
from pathlib import Path

import numpy as np

from ..core.errors import MocapError

__all__ = ["bake_take", "undistort_footage", "render_previews", "main", "add_bake_arguments", "run_bake", "drain", "OUTPUTS"]

OUTPUTS = ("blend", "glb", "fbx", "bvh")


def drain(gen):
    """Run a step generator (the operators' and bakers' progress protocol) to its end
    and return its value."""
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value


#: the first Blender whose bundled glTF exporter writes a retargeted character right (4.2 does not)
GLTF_RETARGET_MIN = (4, 5, 0)


def bake_take(out_dir, poses_path, *, take_dir=None, calibration=None, model_path=None,
              stature: float = 1.75, build: float = 1.0, outputs=OUTPUTS, frame_start: int = 1,
              bvh_up: str = 'Y', show_footage: bool = True, reset: bool = True,
              basename: str = "take", footage_dir=None, target=None, target_object=None,
              bone_map="auto", allow_missing: bool = False) -> dict:
    """Build the scene from scratch, bake ``poses_path`` and write ``outputs`` into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Output folder (created).
    poses_path : path-like
        ``poses.json`` (:mod:`core.model.poses`).
    take_dir : path-like, optional
        Take folder: its cameras and footage are imported.
    calibration : path-like, optional
        Calibration file to use instead of (or without) the take's.
    model_path : path-like, optional
        ``model.json``; default: :func:`core.model.anthropometry.default_model` (stature, build).
    outputs : iterable of {"blend", "glb", "fbx", "bvh"}
    reset : bool
        Start from an empty scene (``read_homefile(use_empty=True)``).
    footage_dir : path-like, optional
        ``<camera>/NNNNNN.jpg`` image sequences to show behind the cameras instead of the
        take's own footage (the undistorted frames of :func:`undistort_footage`).
    target : path-like, optional
        A .blend with the character to retarget onto (see the module docstring).
    target_object : str, optional
        The character's armature object in ``target`` (default: the one that fits the map).
    bone_map : str
        ``auto``, a shipped map's name or a bone map .toml.
    allow_missing : bool
        Leave out the map's bones that the character lacks (default: an error).

    Returns
    -------
    dict mapping each output to its path (``"glb_retargeted"``, ``"fbx_retargeted"`` for
    the character), plus ``"frames"`` and ``"cameras"`` counts and ``"target"`` (the
    character's armature name, with a target).
    """
    import bpy

    from ..core.model.body_model import BodyModel
    from ..core.model.anthropometry import default_model
    from ..core.io.calibration import read_calibration
    from ..core.model.poses import read_poses_json
    from ..core.io.take import open_take
    from . import armature, bake, export, handlers, retarget_ops, rig_import

    outputs = tuple(outputs)
    bad = [o for o in outputs if o not in OUTPUTS]
    if bad:
        raise MocapError(f"unknown output(s) {bad}; choose from {', '.join(OUTPUTS)}")
    out_dir = Path(out_dir)
    seq = read_poses_json(poses_path)           # fail early, before touching the scene
    model = BodyModel.load_json(model_path) if model_path else default_model(stature, build)
    take = None
    if target is not None and not Path(target).is_file():
        raise MocapError(f"target rig {target}: no such file (a .blend holding your character's armature)")
    if target is not None and str(bone_map).lower() != "auto":
        retarget_ops.resolve_map(bone_map)          # a bad map fails before the scene is built
    if take_dir is not None:
        # absolute footage paths: the .blend is saved in a staging folder and moved, so
        # paths relative to it would break (and a relative take path is relative to the
        # shell's folder, not to the .blend)
        take = open_take(Path(take_dir).resolve(), calibration=calibration)
        rig = take.rig
    elif calibration is not None:
        rig = read_calibration(calibration)
    else:
        rig = None
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MocapError(f"cannot create the output folder {out_dir}: {exc.strerror or exc}") from None

    if reset:
        # Python's wrappers of the data about to be freed are collected while it still
        # exists: collected later, bpy 4.2's own exporters crashed in the collector
        # (a segfault while "Garbage-collecting", inside the FBX and glTF exporters)
        gc.collect()
        bpy.ops.wm.read_homefile(use_empty=True)
        handlers.refresh_context_owner()
    context = bpy.context
    scene = context.scene
    cams = []
    sources = take.sources if take is not None else None
    if footage_dir is not None and rig is not None:
        from ..core.io.take import _probe_images

        sources = [_probe_images(Path(footage_dir).resolve() / cam.name) for cam in rig]
    if rig is not None:
        cams = drain(rig_import.import_rig_iter(
            scene, rig, sources=sources,
            fps=take.fps if take is not None else seq.fps,
            frame_count=take.frame_count if take is not None else None,
            frame_start=frame_start, show_footage=show_footage))
    arm_obj, mesh_obj = armature.build_body(scene, model)
    take_name = Path(take_dir).name if take_dir is not None else (Path(poses_path).parent.name or "take")
    bake.bake(arm_obj, model, seq, take_name=take_name, frame_start=frame_start,
              rest_root=armature.rest_root_of(arm_obj), scene=scene)
    result = {"frames": len(seq), "cameras": len(cams)}
    formats = [o for o in outputs if o in export.FORMATS]
    if formats:
        result.update(drain(export.export_iter(context, out_dir, arm_obj, mesh_obj, basename=basename,
                                                formats=formats, bvh_up=bvh_up)))
    if target is not None:
        char, meshes = retarget_ops.load_character(scene, target, object_name=target_object, bone_map=bone_map)
        f0, f1 = arm_obj.animation_data.action.frame_range
        retarget_ops.retarget(scene, arm_obj, char, bone_map, frame_range=(int(round(f0)), int(round(f1))),
                              action_name=f"{take_name}_{char.name}", allow_missing=allow_missing)
        result["target"] = char.name
        # a control rig (constraints move its bones: Rigify) goes out as its deforming
        # skeleton, as game engines take it; a plain armature with all its bones
        deform_only = retarget_ops._constrained(char)
        for fmt, write in (("glb", export.export_glb), ("fbx", export.export_fbx)):
            if fmt not in outputs:
                continue
            if fmt == "glb" and bpy.app.version < GLTF_RETARGET_MIN:
                # the glTF exporter bundled with Blender 4.2 writes an appended character's
                # retargeted action as clashing strips that re-import as the rest pose, and
                # a control rig's deform skeleton 90 deg off or not at all (it crashed once)
                result["glb_retargeted"] = (f"not written: Blender {bpy.app.version_string}'s glTF exporter "
                                            "mis-exports a retargeted character; use Blender 4.5+ or the FBX")
                continue
            result[f"{fmt}_retargeted"] = write(context, out_dir / f"{basename}_retargeted.{fmt}", char, meshes,
                                                deform_only=deform_only)
    if "blend" in outputs:
        path = (out_dir / f"{basename}.blend").resolve()
        bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False, relative_remap=False)
        result["blend"] = path
    return result


def undistort_footage(take, out_dir, *, min_px: float = 1.0):
    """Write the take's frames undistorted into ``out_dir/<camera>/`` (JPEG sequences) when
    some camera's lens distortion moves pixels by more than ``min_px`` (Blender cameras are
    pinhole: distorted footage would not line up with them).  Returns ``out_dir``, or None
    when no camera needs it.  Written into a temporary folder and renamed, so an
    interrupted write leaves no partial sequence."""
    import os
    import shutil

    from ..core.io.undistort import write_undistorted_take
    from .rig_import import distortion_px

    if max((distortion_px(c) for c in take.rig), default=0.0) <= min_px:
        return None
    out = Path(out_dir)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    write_undistorted_take(take, tmp)
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    return out


def render_previews(out_dir, *, n_cameras: int = 2, n_frames: int = 3) -> list:
    """Workbench renders of the baked body over the footage (addon.preview) in the current
    scene: ``n_cameras`` imported cameras spread over the rig, ``n_frames`` frames spread
    over the take -> ``out_dir/blender_<camera>_<frame>.png``."""
    import bpy

    from . import preview, rig_import

    scene = bpy.context.scene
    cams = rig_import.camera_objects(scene)
    if not cams:
        return []
    pick = [cams[int(i)] for i in np.unique(np.linspace(0, len(cams) - 1, min(n_cameras, len(cams))).round())]
    f0, f1 = scene.frame_start, scene.frame_end
    frames = np.unique(np.linspace(f0, f1, min(n_frames, f1 - f0 + 1)).round().astype(int))
    out = []
    for cam in pick:
        for f in frames:
            out.append(preview.render_overlay(scene, cam, Path(out_dir) / f"blender_{cam.name}_{f:04d}.png",
                                              frame=int(f)))
    return out


def add_bake_arguments(p: argparse.ArgumentParser) -> None:
    """The ``bake`` command's options (for cli.py to reuse)."""
    p.add_argument("--poses", required=True, metavar="POSES_JSON", help="poses.json to bake")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--take", metavar="TAKE_DIR", help="take folder: import its cameras and footage")
    p.add_argument("--calibration", metavar="FILE", help="calibration file (instead of the take's)")
    p.add_argument("--model", metavar="MODEL_JSON", help="body model (default: the default model)")
    p.add_argument("--stature", type=float, default=1.75, help="default model stature, metres")
    p.add_argument("--build", type=float, default=1.0, help="default model build (1 = average)")
    p.add_argument("--outputs", default=",".join(OUTPUTS),
                   help=f"comma-separated subset of {','.join(OUTPUTS)}")
    p.add_argument("--frame-start", type=int, default=1, help="scene frame of the take's frame 0")
    p.add_argument("--bvh-up", choices=("Y", "Z"), default="Y", help="BVH up axis")
    p.add_argument("--no-footage", action="store_true", help="do not attach footage to the cameras")
    p.add_argument("--target", metavar="RIG_BLEND",
                   help="retarget onto the character in this .blend (also writes <basename>_retargeted.glb/.fbx)")
    p.add_argument("--target-object", metavar="NAME", help="the character's armature object in --target "
                   "(default: the one armature that fits the map)")
    p.add_argument("--map", default="auto", metavar="MAP",
                   help="bone map for --target: auto (detected from the bone names), mixamo, unreal, rigify, "
                        "rigify_metarig, rigify_def, or a .toml file")
    p.add_argument("--allow-missing-bones", action="store_true",
                   help="with --target: leave out the map's bones the character lacks instead of stopping")


def run_bake(args) -> int:
    """Run the ``bake`` command from parsed ``args``; prints what it wrote."""
    if (args.target_object or args.map != "auto" or args.allow_missing_bones) and not args.target:
        print("note: --target-object, --map and --allow-missing-bones only apply with --target", file=sys.stderr)
    res = bake_take(args.out, args.poses, take_dir=args.take, calibration=args.calibration,
                    model_path=args.model, stature=args.stature, build=args.build,
                    outputs=[o.strip() for o in args.outputs.split(",") if o.strip()],
                    frame_start=args.frame_start, bvh_up=args.bvh_up,
                    show_footage=not args.no_footage, target=args.target, target_object=args.target_object,
                    bone_map=args.map, allow_missing=args.allow_missing_bones)
    print(f"baked {res['frames']} frames, {res['cameras']} cameras"
          + (f", retargeted onto {res['target']}" if "target" in res else ""))
    for k in OUTPUTS + ("glb_retargeted", "fbx_retargeted"):
        if k in res:
            print(f"  {k}: {res[k]}")
    return 0


def main(argv=None) -> int:
    """``mocap bake ...`` inside Blender; returns the exit status (2 on a user error)."""
    ap = argparse.ArgumentParser(prog="mocap", description="Markerless mocap inside Blender")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("bake", help="build cameras + body model, bake a poses.json, export")
    add_bake_arguments(p)
    try:
        args = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        return run_bake(args)
    except MocapError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
