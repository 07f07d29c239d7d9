"""Blender layer: operators, panels, properties (everything that touches bpy).

Modules, each a thin writer over ``core``:

* :mod:`.properties` -- ``scene.mocap`` (:class:`MOCAP_PG_settings`)
* :mod:`.rig_import` -- calibrated cameras -> Blender cameras + footage backgrounds
* :mod:`.armature`   -- body model -> armature + super-quadric mesh
* :mod:`.bake`       -- poses -> one action per take (fast F-curve path) + NLA track
* :mod:`.export`     -- glTF / FBX / BVH with the settings each needs
* :mod:`.headless`   -- ``mocap bake`` for ``blender -b`` and the ``bpy`` module
* :mod:`.preview`    -- Workbench render of a camera's view over its footage
* :mod:`.operators`, :mod:`.panels` -- the "Mocap" sidebar tab: Import Camera Rig, Build
  Model, Acquire Model and Track (in a worker thread, :mod:`.worker`), Bake, Export
* :mod:`.calibrate_ops` -- Calibrate Rig (board footage -> calibration.toml + cameras)
* :mod:`.retarget_ops` -- Retarget to Active Armature and its panel
* :mod:`.handlers`   -- scene resolution follows the active imported camera
"""
from __future__ import annotations

_state = {"cli": None, "classes": ()}


def register():
    # Imported here, not at module level, so that ``import mocap.addon.headless`` (the CLI
    # parser) does not pay for importing bpy.
    import bpy

    from . import calibrate_ops, handlers, operators, panels, properties, retarget_ops

    # the retarget settings' groups first: scene.mocap's group points at them
    classes = (retarget_ops.PROPERTY_CLASSES + properties.CLASSES + operators.CLASSES + retarget_ops.CLASSES
               + calibrate_ops.CLASSES               + panels.CLASSES)
    for cls in classes:
        bpy.utils.register_class(cls)
    _state["classes"] = classes
    bpy.types.Scene.mocap = bpy.props.PointerProperty(type=properties.MOCAP_PG_settings)
    handlers.subscribe()
    if hasattr(bpy.utils, "register_cli_command"):      # Blender 4.2+
        from ..cli import main  # the same command line as the `mocap` console script

        _state["cli"] = bpy.utils.register_cli_command("mocap", main)


def unregister():
    import bpy

    from . import handlers

    if _state["cli"] is not None:
        bpy.utils.unregister_cli_command(_state["cli"])
        _state["cli"] = None
    handlers.unsubscribe()
    del bpy.types.Scene.mocap
    for cls in reversed(_state["classes"]):
        bpy.utils.unregister_class(cls)
    _state["classes"] = ()
