"""The add-on registers its settings, operators and the sidebar panel, and unregisters cleanly."""
from __future__ import annotations

import pytest

OPERATORS = ("import_rig", "look_through", "build_model", "acquire_model", "track", "bake", "export")


def test_registered_ui(ext, scene):
    import bpy

    panel = bpy.types.MOCAP_PT_main
    assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ('VIEW_3D', 'UI', "Mocap")
    for name in OPERATORS:
        op = getattr(bpy.ops.mocap, name)
        assert op.get_rna_type().identifier.startswith("MOCAP_OT_"), name
    s = scene.mocap
    assert s.frame_start == 1 and s.export_glb and s.bvh_up == 'Y'


def test_invoke_in_background_runs_execute(ext, scene):
    import bpy

    # timers never fire in background mode: 'INVOKE_DEFAULT' must still finish the work
    assert bpy.ops.mocap.build_model('INVOKE_DEFAULT') == {'FINISHED'}
    scene.mocap.take_dir = ""
    with pytest.raises(RuntimeError, match="choose a take folder"):
        bpy.ops.mocap.import_rig('INVOKE_DEFAULT')


def test_unregister_and_register_again(ext):
    import bpy

    from importlib import import_module

    root = import_module(ext.pkg)
    root.unregister()
    try:
        assert not hasattr(bpy.types.Scene, "mocap")
        assert not hasattr(bpy.types, "MOCAP_PT_main")
    finally:
        root.register()
    assert hasattr(bpy.types.Scene, "mocap")
    assert bpy.ops.mocap.bake.get_rna_type().name == "Bake"
