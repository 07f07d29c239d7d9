"""The add-on's settings: one PropertyGroup, ``scene.mocap`` (the Retarget panel's in
``scene.mocap.retarget``)."""

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty,
                       StringProperty)

from .retarget_ops import MOCAP_PG_retarget


def _is_armature(_self, obj) -> bool:
    return obj.type == 'ARMATURE'


class MOCAP_PG_settings(bpy.types.PropertyGroup):
    """Settings of the Mocap panel (stored in the .blend, per scene)."""

    take_dir: StringProperty(
        name="Take Folder", subtype='DIR_PATH',
        description="Take folder: calibration.toml (or calibration/*.toml, *.qca.txt) and "
                    "videos/<camera>.mp4 or images/<camera>/")
    output_dir: StringProperty(
        name="Output Folder", subtype='DIR_PATH', default="//mocap_out/",
        description="Where Acquire Model, Track and Export write (model.json, poses.json, "
                    "joints.csv, report/, take.glb, take.fbx, take.bvh)")
    config_path: StringProperty(
        name="Settings", subtype='FILE_PATH',
        description="Pipeline settings (a mocap.toml); empty: the packaged defaults")
    model_path: StringProperty(
        name="Model", subtype='FILE_PATH',
        description="Body model (model.json); empty: the default model of the stature below")
    poses_path: StringProperty(
        name="Poses", subtype='FILE_PATH',
        description="Per-frame poses (poses.json) to bake into an action")
    stature: FloatProperty(
        name="Stature", default=1.75, min=0.5, max=2.5, unit='LENGTH',
        description="Standing height of the default body model")
    build: FloatProperty(
        name="Build", default=1.0, min=0.5, max=2.0,
        description="Girth of the default body model (1 average, 0.85 thin, 1.25 heavy)")
    armature: PointerProperty(
        name="Armature", type=bpy.types.Object, poll=_is_armature,
        description="The mocap armature that Bake and Export use")
    frame_start: IntProperty(
        name="Start Frame", default=1,
        description="Scene frame of the take's first frame (footage and keys)")
    show_footage: BoolProperty(
        name="Footage on Cameras", default=True,
        description="Show each camera's video or images as its background")
    export_glb: BoolProperty(name="glTF (.glb)", default=True)
    export_fbx: BoolProperty(name="FBX", default=True)
    export_bvh: BoolProperty(name="BVH", default=True)
    bvh_up: EnumProperty(
        name="BVH Up", default='Y',
        items=(('Y', "Y Up", "The usual BVH convention (MotionBuilder, most retargeters)"),
               ('Z', "Z Up", "Blender's axes, as Blender's own BVH exporter writes them")),
        description="Up axis of the BVH file")
    calib_footage_dir: StringProperty(
        name="Board Footage", subtype='DIR_PATH',
        description="Synchronised footage of a ChArUco board waved through the volume: "
                    "videos/<camera>.mp4 or images/<camera>/ (Calibrate Rig)")
    calib_board: StringProperty(
        name="Board File", subtype='FILE_PATH',
        description="The board's board.toml (mocap calibrate --make-board writes one with its printable PNG)")
    calib_floor_frames: StringProperty(
        name="Floor Frames", default="0",
        description="Footage frame(s) in which the board lies on the floor, printed side up, e.g. \"0\" "
                    "or \"0 150 300\" (the board at different places: Z is the normal of the plane "
                    "through all of them, steadier): the world origin is the first one's first inner "
                    "corner, Z up; empty: the first camera's frame")
    mesh_detail: IntProperty(
        name="Mesh Detail", default=24, min=6, max=64,
        description="Vertices around each super-quadric")
    retarget: PointerProperty(type=MOCAP_PG_retarget, name="Retarget")


CLASSES = (MOCAP_PG_settings,)
