"""The "Mocap" tab in the 3D viewport's sidebar."""
from __future__ import annotations

import bpy

from .rig_import import camera_objects


class MOCAP_PT_main(bpy.types.Panel):
    bl_idname = "MOCAP_PT_main"
    bl_label = "Markerless Mocap"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Mocap"

    def draw(self, context):
        s = context.scene.mocap
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False

        box = layout.box()
        box.label(text="Take", icon='FILE_MOVIE')
        box.prop(s, "take_dir")
        box.prop(s, "output_dir")
        box.prop(s, "frame_start")
        box.prop(s, "show_footage")
        box.operator("mocap.import_rig", icon='CAMERA_DATA')
        cams = camera_objects(context.scene)
        if cams:
            col = box.column(align=True)
            for obj in cams:
                row = col.row(align=True)
                active = context.scene.camera == obj
                op = row.operator("mocap.look_through", text=obj.name,
                                  icon='RESTRICT_RENDER_OFF' if active else 'CAMERA_DATA',
                                  depress=active)
                op.camera = obj.name

        box = layout.box()
        box.label(text="Calibration", icon='OUTLINER_OB_CAMERA')
        box.prop(s, "calib_footage_dir")
        box.prop(s, "calib_board")
        box.prop(s, "calib_floor_frames")
        box.operator("mocap.calibrate", icon='CAMERA_DATA')

        box = layout.box()
        box.label(text="Body Model", icon='ARMATURE_DATA')
        box.prop(s, "model_path")
        sub = box.column()
        sub.active = not s.model_path
        sub.prop(s, "stature")
        sub.prop(s, "build")
        box.prop(s, "mesh_detail")
        row = box.row(align=True)
        row.operator("mocap.acquire_model", icon='MOD_ARMATURE')
        row.operator("mocap.build_model", icon='OUTLINER_OB_ARMATURE')
        box.prop(s, "armature")

        box = layout.box()
        box.label(text="Animation", icon='ACTION')
        box.operator("mocap.track", icon='TRACKING')
        box.prop(s, "poses_path")
        box.operator("mocap.bake", icon='KEYFRAME_HLT')
        box.operator("mocap.retarget", icon='ARMATURE_DATA')
        box.prop(s, "config_path")

        box = layout.box()
        box.label(text="Export", icon='EXPORT')
        col = box.column(heading="Formats", align=True)
        col.prop(s, "export_glb")
        col.prop(s, "export_fbx")
        col.prop(s, "export_bvh")
        sub = box.column()
        sub.active = s.export_bvh
        sub.prop(s, "bvh_up")
        box.operator("mocap.export", icon='EXPORT')


CLASSES = (MOCAP_PT_main,)
