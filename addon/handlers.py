"""Keep the scene resolution equal to the active imported camera's (message bus), and
keep ``bpy.context``'s owner alive across file loads (a Blender 4.2 bug's workaround)."""
from __future__ import annotations

import bpy

from .rig_import import use_camera

__all__ = ["subscribe", "unsubscribe", "refresh_context_owner"]

_OWNER = object()


def _on_camera_change(*_args):
    scene = bpy.context.scene
    cam = scene.camera if scene is not None else None
    if cam is not None and "mocap_resolution" in cam:
        use_camera(scene, cam)


def _subscribe_rna():
    bpy.msgbus.clear_by_owner(_OWNER)
    bpy.msgbus.subscribe_rna(key=(bpy.types.Scene, "camera"), owner=_OWNER, args=(),
                             notify=_on_camera_change)


def refresh_context_owner() -> None:
    """Re-point ``bpy.context``'s owner at the live scene (a Blender 4.2 bug's workaround).

    In bpy 4.2 reading ``bpy.context.layer_collection`` (Rigify's generator does) makes the
    current scene the owner of ``bpy.context`` itself, and every struct read from it
    (``bpy.context.window``) inherits that owner.  Once that scene is freed
    (``read_homefile``, ``open_mainfile``) the owner dangles, and assigning
    ``bpy.context.window.scene`` -- the glTF exporter's first step -- tags freed memory:
    the segfault CI saw in the add-on tests.  Reading ``layer_collection`` again makes
    the owner the scene that exists now (after every file load, and before every export:
    a headless bake need not have registered the add-on); in later Blenders it changes nothing.
    """
    if getattr(bpy.context, "view_layer", None) is not None:
        bpy.context.layer_collection  # noqa: B018 -- read for its side effect


@bpy.app.handlers.persistent
def _load_post(*_args):
    refresh_context_owner()
    _subscribe_rna()       # message-bus subscriptions do not survive loading a file


def subscribe() -> None:
    _subscribe_rna()
    if _load_post not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_load_post)


def unsubscribe() -> None:
    if _load_post in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_load_post)
    bpy.msgbus.clear_by_owner(_OWNER)
