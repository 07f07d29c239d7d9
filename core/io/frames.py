"""A take's images at the processing scale: cropped to the calibration, resized, and
decoded ahead of use in a background thread.
"""
from __future__ import annotations

import numpy as np

__all__ = ['prefetch_frames', 'processing_rig', 'read_frame', 'run_ahead']


def processing_rig(take, scale: float):
    """The take's rig for images resized by ``scale`` (1.0: the take's own)."""
    if scale == 1.0:
        return take.rig
    return take.rig.replace_cameras([c.scaled(scale) for c in take.rig])


def _fit(image: np.ndarray, camera, scale: float) -> np.ndarray:
    """Crop an image to the calibrated camera's size (encoder padding is at the right /
    bottom, see core.io.take) and resize it by ``scale``."""
    import cv2

    w, h = camera.size
    if image.shape[1] > w or image.shape[0] > h:
        image = image[:h, :w]
    if scale != 1.0:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return image


def read_frame(take, f: int, scale: float = 1.0) -> list[np.ndarray]:
    """Frame ``f`` of every camera, cropped to the calibration and resized by ``scale``."""
    return [_fit(im, cam, scale) for im, cam in zip(take.frame(f), take.rig)]


def prefetch_frames(take, frames, scale: float = 1.0, depth: int = 2):
    """Yield ``(f, images)`` for ``frames`` in order, decoding the next ``depth`` frames in
    a background thread while the caller works on the current one (image decoding
    releases the GIL, so on two cores it overlaps the tracker's work).  A decode error is
    raised at the frame it belongs to."""
    import queue
    import threading

    frames = list(frames)
    q: queue.Queue = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()

    def work():
        for f in frames:
            if stop.is_set():
                return
            try:
                item = (f, read_frame(take, f, scale), None)
            except BaseException as exc:  # handed to the consumer, raised there
                item = (f, None, exc)
            while not stop.is_set():
                try:
                    q.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue

    t = threading.Thread(target=work, name="mocap-prefetch", daemon=True)
    t.start()
    try:
        for _ in frames:
            f, imgs, exc = q.get()
            if exc is not None:
                raise exc
            yield f, imgs
    finally:
        stop.set()
        t.join()


def run_ahead(items, depth: int = 1):
    """Yield the items of the iterator ``items`` in order, producing up to ``depth`` of them
    ahead in a background thread while the caller works on the current one (the tracker's
    per-frame silhouettes and hull, mostly OpenCV and large-array NumPy that release the
    GIL, overlap its own work on two cores).  An exception is raised at the item it
    belongs to; closing this generator stops the thread and closes ``items`` (a
    generator's ``finally`` runs in that thread)."""
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()
    done = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work():
        try:
            while not stop.is_set():
                try:
                    item = (next(items), None)
                except StopIteration:
                    put((done, None))
                    return
                except BaseException as exc:  # handed to the consumer, raised there
                    put((None, exc))
                    return
                if not put(item):
                    return
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()

    t = threading.Thread(target=work, name="mocap-run-ahead", daemon=True)
    t.start()
    try:
        while True:
            item, exc = q.get()
            if exc is not None:
                raise exc
            if item is done:
                return
            yield item
    finally:
        stop.set()
        t.join()
