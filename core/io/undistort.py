"""Undistorted images and the pinhole cameras they belong to.

Blender's cameras have no lens distortion, so the footage shown behind a Blender camera
(DESIGN.md stage 7, "background video on each camera so alignment can be seen") must be
undistorted first.  For a camera with OpenCV distortion ``dist`` and intrinsics ``K`` the
undistorted image keeps ``K`` (same size, same focal length and principal point) and has
no distortion: :func:`pinhole_camera` returns that camera, :func:`undistort_image` the
image, and a world point projected by the pinhole camera lands on the undistorted image
where the distorted camera's projection lands on the original.

Maps (``cv2.initUndistortRectifyMap``, fixed-point ``CV_16SC2``) are built once per
camera and cached in an :class:`Undistorter` (no global state).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from ..errors import MocapError

__all__ = ["UndistortError", "pinhole_camera", "undistort_maps", "Undistorter", "undistort_image",
           "write_undistorted_take"]


class UndistortError(MocapError):
    """An image does not fit its camera, or undistorted frames cannot be written."""


def pinhole_camera(camera):
    """The camera of the undistorted image: same name, size, K, R, t; no distortion."""
    return replace(camera, dist=np.zeros(0), fisheye=False)


def undistort_maps(camera, dtype=cv2.CV_16SC2):
    """``(map1, map2)`` for ``cv2.remap``: undistorted pixel -> distorted source pixel.

    The new camera matrix is ``camera.K`` itself (no rescaling or cropping), so
    :func:`pinhole_camera` describes the result.
    """
    w, h = camera.size
    K = np.asarray(camera.K, np.float64)
    if camera.fisheye:
        return cv2.fisheye.initUndistortRectifyMap(K, np.asarray(camera.dist, np.float64)[:4],
                                                   np.eye(3), K, (w, h), dtype)
    return cv2.initUndistortRectifyMap(K, np.asarray(camera.dist, np.float64), None, K, (w, h), dtype)


@dataclass
class Undistorter:
    """Undistortion of a rig's images with per-camera maps built on first use.

    ``Undistorter(rig)(camera_name_or_index, image) -> undistorted image``.
    """

    rig: object
    interpolation: int = cv2.INTER_LINEAR
    _maps: dict = field(default_factory=dict, repr=False)

    def camera(self, key):
        return pinhole_camera(self.rig[key])

    def __call__(self, key, image: np.ndarray) -> np.ndarray:
        cam = self.rig[key]
        return undistort_image(cam, image, interpolation=self.interpolation, _cache=self._maps)


def undistort_image(camera, image: np.ndarray, *, interpolation: int = cv2.INTER_LINEAR,
                    _cache: dict | None = None) -> np.ndarray:
    """The image as the pinhole camera :func:`pinhole_camera` would have seen it.

    Parameters
    ----------
    camera : core.io.camera.Camera
    image : (H, W[, C]) array at ``camera.size`` (a copy is returned for a camera
        without distortion)
    interpolation : OpenCV interpolation flag (``cv2.INTER_NEAREST`` for masks / labels)
    """
    img = np.asarray(image)
    w, h = camera.size
    if img.shape[:2] != (h, w):
        raise UndistortError(f"camera '{camera.name}': image is {img.shape[1]}x{img.shape[0]} pixels, "
                             f"the calibration says {w}x{h}; crop / resize it to the camera first")
    if not camera.has_distortion:
        return img.copy()
    key = (camera.name, w, h, tuple(np.round(np.asarray(camera.K).ravel(), 9)),
           tuple(np.asarray(camera.dist).ravel()), bool(camera.fisheye))
    maps = None if _cache is None else _cache.get(key)
    if maps is None:
        maps = undistort_maps(camera)
        if _cache is not None:
            _cache[key] = maps
    if img.dtype == np.bool_:
        out = cv2.remap(img.astype(np.uint8), maps[0], maps[1], cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out.astype(bool)
    return cv2.remap(img, maps[0], maps[1], interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def write_undistorted_take(take, out_dir, *, cameras=None, start: int = 0, stop: int | None = None,
                           video: bool = False, fps: float | None = None, ext: str = "jpg",
                           quality: int = 92, fit=None) -> dict:
    """Write a take's frames undistorted, for the Blender camera backgrounds.

    Parameters
    ----------
    take : core.io.take.Take
    out_dir : path
        ``<out_dir>/<camera>/000000.<ext>`` ... (image sequences: Blender's camera
        background accepts an image sequence), or ``<out_dir>/<camera>.mp4`` with
        ``video=True`` (``mp4v``; fps from the take unless given).
    cameras : names to write (default all)
    start, stop : frame range
    fit : callable(image, camera) -> image, optional
        Crops a decoded frame to the calibrated size (encoder padding); default crops.

    Returns
    -------
    dict camera name -> path written (folder or video file)
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = list(cameras) if cameras is not None else list(take.camera_names)
    stop = take.frame_count if stop is None else min(int(stop), take.frame_count)
    cache: dict = {}
    written = {}
    writers = {}
    try:
        for f in range(int(start), stop):
            for cam, im in zip(take.rig, take.frame(f)):
                if cam.name not in names:
                    continue
                w, h = cam.size
                im = fit(im, cam) if fit is not None else im[:h, :w]
                und = undistort_image(cam, im, _cache=cache)
                if video:
                    wr = writers.get(cam.name)
                    if wr is None:
                        path = out / f"{cam.name}.mp4"
                        wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"),
                                             float(fps or take.fps or 30.0), (w, h))
                        if not wr.isOpened():
                            raise UndistortError(f"{path}: OpenCV cannot write an mp4v video here; "
                                                 "write an image sequence instead (video=False)")
                        writers[cam.name] = wr
                        written[cam.name] = path
                    wr.write(und if und.ndim == 3 else cv2.cvtColor(und, cv2.COLOR_GRAY2BGR))
                else:
                    folder = out / cam.name
                    folder.mkdir(exist_ok=True)
                    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if ext.lower() in ("jpg", "jpeg") else []
                    path = folder / f"{f:06d}.{ext}"
                    if not cv2.imwrite(str(path), und, params):
                        raise UndistortError(f"{path}: could not write the undistorted frame")
                    written[cam.name] = folder
    finally:
        for wr in writers.values():
            wr.release()
    return written
