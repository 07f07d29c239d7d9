"""Which way the subject faces: the face's skin, seen by the cameras in front of it.

A body and its front/back mirror image cast nearly the same silhouettes, so the
silhouette-driven heading search of :mod:`mocap.core.tracking` cannot tell them apart: on
the shared realistic takes it started two of four tracks facing backwards, with a higher
silhouette confidence than the right way round.  The head can: from the front a camera
sees the face (skin), from behind the hair or a hood.  Skin is found with the classical
YCrCb ranges of Chai & Ngan (IEEE TCSVT 9(4), 1999), no learned model; a heading is
scored by how well the skin fraction of the head's image window follows the cameras'
position in front of the head (a correlation over the cameras, so the gain and colour of
each camera and of the subject's skin matter little).
"""
from __future__ import annotations

import numpy as np

__all__ = ["SKIN_CR", "SKIN_CB", "SKIN_MIN_Y", "head_skin_fractions", "face_score", "front_of_joints"]

#: YCrCb skin ranges (Chai & Ngan 1999), OpenCV's 8-bit Cr and Cb
SKIN_CR = (133, 173)
SKIN_CB = (77, 127)
#: darker pixels are never skin here: their chroma is mostly noise (dark brown hair falls
#: inside the chroma ranges)
SKIN_MIN_Y = 60


def head_skin_fractions(rig, images_bgr, masks, head_m: np.ndarray, radius_m: float = 0.09,
                        min_pixels: int = 12) -> np.ndarray:
    """(C,) fraction of the silhouette's pixels in a window around the head that are skin.

    The window is the head centre's projection +- ``radius_m`` at its distance (metres);
    NaN where a camera has no colour image, no mask, the head outside the image or fewer
    than ``min_pixels`` silhouette pixels there.
    """
    import cv2

    head = np.asarray(head_m, dtype=np.float64).reshape(3)
    out = np.full(len(rig), np.nan)
    for c, (cam, im, m) in enumerate(zip(rig, images_bgr, masks)):
        if im is None or m is None or im.ndim != 3 or cam.depth(head[None])[0] <= 0:
            continue
        if (im.shape[1], im.shape[0]) != tuple(cam.size):
            im = cv2.resize(im, tuple(cam.size), interpolation=cv2.INTER_AREA)
        if (m.shape[1], m.shape[0]) != tuple(cam.size):
            m = cv2.resize(m.astype(np.uint8), tuple(cam.size), interpolation=cv2.INTER_NEAREST) > 0
        u, v = cam.project(head[None])[0]
        r = max(2, int(round(radius_m * cam.K[0, 0] / float(np.linalg.norm(cam.center - head)))))
        x0, x1 = max(0, int(u) - r), min(cam.size[0], int(u) + r + 1)
        y0, y1 = max(0, int(v) - r), min(cam.size[1], int(v) + r + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        sil = m[y0:y1, x0:x1].astype(bool)
        if np.count_nonzero(sil) < min_pixels:
            continue
        ycc = cv2.cvtColor(np.ascontiguousarray(im[y0:y1, x0:x1]), cv2.COLOR_BGR2YCrCb)
        skin = ((ycc[..., 0] >= SKIN_MIN_Y) & (ycc[..., 1] >= SKIN_CR[0]) & (ycc[..., 1] <= SKIN_CR[1])
                & (ycc[..., 2] >= SKIN_CB[0]) & (ycc[..., 2] <= SKIN_CB[1]))
        out[c] = np.count_nonzero(skin & sil) / np.count_nonzero(sil)
    return out


def face_score(rig, images_bgr, masks, head_m: np.ndarray, front: np.ndarray, *,
               up=(0.0, 0.0, 1.0), min_cameras: int = 4, min_contrast: float = 0.3) -> float:
    """How well ``front`` (a horizontal unit vector, world) agrees with where the face is
    seen: the correlation, over the cameras, between each camera's position in front of
    the head (cosine of its horizontal direction from the head against ``front``) and
    the head window's skin fraction.  +1: the face is seen by the cameras in front;
    -1: by those behind (the body is the other way round).  NaN where it cannot tell:
    fewer than ``min_cameras`` usable cameras, or the skin fractions spread by less than
    ``min_contrast`` over the cameras: no face on one side and hair on the other (grey
    images, a hood, a helmet, a bald or skin-coloured head whose shading alone would
    decide the correlation)."""
    up = np.asarray(up, dtype=np.float64)
    head = np.asarray(head_m, dtype=np.float64).reshape(3)
    f = np.asarray(front, dtype=np.float64)
    f = f - up * (f @ up)
    if not np.linalg.norm(f) > 1e-9:
        return float("nan")
    f = f / np.linalg.norm(f)
    skin = head_skin_fractions(rig, images_bgr, masks, head)
    ok = np.isfinite(skin)
    if ok.sum() < min_cameras or not float(np.ptp(skin[ok])) >= min_contrast:
        return float("nan")
    d = np.stack([np.asarray(cam.center, float) - head for cam in rig])[ok]
    d = d - np.outer(d @ up, up)
    cosf = (d @ f) / np.maximum(np.linalg.norm(d, axis=1), 1e-9)
    s = skin[ok]
    if np.std(cosf) < 1e-6 or np.std(s) < 1e-6:
        return float("nan")
    return float(np.corrcoef(cosf, s)[0, 1])


def front_of_joints(joints_j3: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The body's front (horizontal unit vector) from its 15 joints: left = the shoulders'
    and hips' right-to-left vectors, front = left x up (the subject's left is up x front)."""
    from ..io.joints import JOINTS

    J = np.asarray(joints_j3, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    i = {n: JOINTS.index(n) for n in ("l_shoulder", "r_shoulder", "l_hip", "r_hip")}
    left = (J[i["l_shoulder"]] - J[i["r_shoulder"]]) + (J[i["l_hip"]] - J[i["r_hip"]])
    left = left - up * (left @ up)
    f = np.cross(left, up)
    n = np.linalg.norm(f)
    return f / n if n > 1e-9 else np.full(3, np.nan)
