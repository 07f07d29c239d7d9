"""Calibrated cameras -> Blender cameras, with the take's footage as their backgrounds.

All the arithmetic is :func:`core.animation.blender_convert.camera_to_blender`; this module only
writes it into Blender data.  Each camera object remembers its own resolution and pixel
aspect (custom properties ``mocap_resolution``, ``mocap_pixel_aspect``) because a
Blender scene has one render resolution: :func:`use_camera` makes a camera the scene's
active one and sets the scene's resolution and pixel aspect from it.

Footage: a video becomes a MovieClip, an image folder an image sequence; either is the
camera's background image (``camera.data.background_images``), stretched over the camera
frame, starting at the scene frame ``frame_start`` (take frame 0).  Blender cameras have
no lens distortion, so where the calibration has some, the footage is the distorted
image and the overlay is off by the distortion (see ``distortion_px`` in the report).
"""
from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ..core.animation.blender_convert import camera_to_blender, fps_to_blender
from ..core.errors import MocapError

__all__ = ["import_rig_iter", "use_camera", "camera_objects", "COLLECTION_NAME"]

COLLECTION_NAME = "Mocap Cameras"
_PROP = "mocap_camera"


def _collection(scene, name: str):
    coll = bpy.data.collections.get(name)
    if coll is None:
        coll = bpy.data.collections.new(name)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def camera_objects(scene) -> list:
    """The imported camera objects of ``scene``, in rig order."""
    cams = [o for o in scene.objects if o.type == 'CAMERA' and _PROP in o]
    return sorted(cams, key=lambda o: int(o.get("mocap_index", 0)))


def use_camera(scene, obj) -> None:
    """Make ``obj`` the active camera and set the scene resolution / pixel aspect from it."""
    scene.camera = obj
    res = obj.get("mocap_resolution")
    if res is not None:
        scene.render.resolution_x = int(res[0])
        scene.render.resolution_y = int(res[1])
        scene.render.resolution_percentage = 100
    asp = obj.get("mocap_pixel_aspect")
    if asp is not None:
        scene.render.pixel_aspect_x = float(asp[0])
        scene.render.pixel_aspect_y = float(asp[1])


def _load(collection, path):
    try:
        return collection.load(str(path), check_existing=True)
    except RuntimeError as exc:
        raise MocapError(f"{path}: Blender cannot read this footage ({str(exc).strip()}); "
                         f"re-encode it (H.264 .mp4) or untick Footage on Cameras") from None


def _background(cam_data, source, frame_start: int) -> str:
    """Attach ``source`` (a core.io.take VideoSource / ImageSequence) as the background."""
    cam_data.show_background_images = True
    for bg in list(cam_data.background_images):
        cam_data.background_images.remove(bg)
    bg = cam_data.background_images.new()
    bg.alpha = 1.0
    bg.display_depth = 'BACK'
    bg.frame_method = 'STRETCH'
    path = Path(source.path)
    if hasattr(source, "files"):                              # ImageSequence
        img = _load(bpy.data.images, source.files[0])
        img.source = 'SEQUENCE'
        bg.source = 'IMAGE'
        bg.image = img
        iu = bg.image_user
        iu.frame_start = frame_start
        iu.frame_duration = len(source.files)
        iu.frame_offset = int(source.first_number) - 1
        iu.use_auto_refresh = True
        return f"images {path}"
    clip = _load(bpy.data.movieclips, path)
    clip.frame_start = frame_start
    bg.source = 'MOVIE_CLIP'
    bg.use_camera_clip = False
    bg.clip = clip
    return f"video {path.name}"


def import_rig_iter(scene, rig, *, sources=None, fps=None, frame_count=None, frame_start: int = 1,
                    show_footage: bool = True, collection_name: str = COLLECTION_NAME):
    """Create one Blender camera per calibrated camera; a generator for progress.

    Yields ``(fraction, message)`` after each camera; returns (``StopIteration.value``)
    the list of camera objects.  Closing the generator early (Esc in the modal
    operator) removes the cameras it created.

    Parameters
    ----------
    scene : bpy.types.Scene
    rig : core.io.camera.Rig
    sources : sequence, optional
        One ``VideoSource`` / ``ImageSequence`` per camera (``Take.sources``).
    fps : float, optional
        Sets the scene frame rate.
    frame_count : int, optional
        Sets the scene frame range ``frame_start .. frame_start + frame_count - 1``.
    frame_start : int
        Scene frame of the take's frame 0.
    """
    coll = _collection(scene, collection_name)
    created = []
    try:
        for i, cam in enumerate(rig):
            b = camera_to_blender(cam)
            data = bpy.data.cameras.new(cam.name)
            data.type = 'PERSP'
            data.sensor_fit = b.sensor_fit
            data.sensor_width = b.sensor_width_mm
            data.sensor_height = b.sensor_height_mm
            data.lens_unit = 'MILLIMETERS'
            data.lens = b.lens_mm
            data.shift_x = b.shift_x
            data.shift_y = b.shift_y
            data.clip_start = 0.05
            data.clip_end = 200.0
            data.display_size = 0.2
            obj = bpy.data.objects.new(cam.name, data)
            obj.matrix_world = Matrix(b.matrix_world.tolist())
            obj[_PROP] = cam.name
            obj["mocap_index"] = i
            obj["mocap_resolution"] = list(b.resolution)
            obj["mocap_pixel_aspect"] = list(b.pixel_aspect)
            obj["mocap_K"] = [float(v) for v in cam.K.reshape(-1)]
            obj["mocap_distortion"] = [float(v) for v in cam.dist]
            coll.objects.link(obj)
            created.append(obj)
            msg = f"camera {cam.name}"
            if show_footage and sources is not None:
                msg += ": " + _background(data, sources[i], frame_start)
            yield (i + 1) / len(rig), msg
        if fps is not None:
            scene.render.fps, scene.render.fps_base = fps_to_blender(fps)
        if frame_count:
            scene.frame_start = frame_start
            scene.frame_end = frame_start + int(frame_count) - 1
        if created:
            use_camera(scene, created[0])
    except GeneratorExit:
        for obj in created:
            data = obj.data
            bpy.data.objects.remove(obj)
            bpy.data.cameras.remove(data)
        raise
    return created


def distortion_px(cam) -> float:
    """Largest displacement (pixels) the lens distortion causes inside the image: how far
    the undistorted Blender camera's overlay can be from the footage."""
    if not cam.has_distortion:
        return 0.0
    W, H = cam.size
    u, v = np.meshgrid(np.linspace(0, W - 1, 17), np.linspace(0, H - 1, 17))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    xy = cam.undistort_pixels(uv)
    K = cam.K
    pin = np.stack([K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]], 1)
    return float(np.max(np.linalg.norm(pin - uv, axis=1)))
