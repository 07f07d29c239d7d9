"""How far a take's frames differ from its background plates where nothing moved.

A plate is a still of the empty scene; the take is a lossy video.  Where the background
has edges (a poster's border, a tripod's leg) the codec's ringing and blur make the
frames differ from the plate by far more than the sensor noise, and the per-pixel test
(:mod:`mocap.core.vision.background_model`) calls those pixels foreground: on the shared
realistic takes (mp4 at 648 x 484) a third of every silhouette was such clutter and the
floor shadow.  The model already widens each pixel's sigma by ``misregistration_px``
times the plate's gradient (camera jitter); here that factor is measured per camera from
a few frames of the take:

    sigma_eff^2 = s0^2 + d^2 |grad plate|^2

is fitted to the frames' gain-compensated differences from the plate, binned by the
plate's gradient.  Each bin's scale is its ``quantile`` of |difference| over the
Gaussian's (the tail, which decides what becomes foreground, and which the subject
hardly reaches while it covers less than 1 - ``quantile`` of the image).  ``d`` only
ever raises the configured ``misregistration_px`` (a clean, lossless take keeps it).
"""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
from scipy.stats import norm

__all__ = ["misregistration_from_frames", "calibrate_to_frames"]


def _gradient2(mean: np.ndarray) -> np.ndarray:
    """|grad|^2 of each channel of ``mean`` (H, W, C) float32, as the model's tables take it."""
    m3 = mean if mean.ndim == 3 else mean[:, :, None]
    g2 = np.empty(m3.shape, np.float32)
    for c in range(m3.shape[2]):
        ch = np.ascontiguousarray(m3[:, :, c], dtype=np.float32)
        gx = cv2.Sobel(ch, cv2.CV_32F, 1, 0, ksize=1, scale=0.5, borderType=cv2.BORDER_REFLECT)
        gy = cv2.Sobel(ch, cv2.CV_32F, 0, 1, ksize=1, scale=0.5, borderType=cv2.BORDER_REFLECT)
        g2[:, :, c] = gx * gx + gy * gy
    return g2


def misregistration_from_frames(plate_mean: np.ndarray, frames, *, quantile: float = 0.9, bins: int = 20,
                                step: int = 2) -> tuple[float, float]:
    """(s0 grey levels, d pixels) of ``sigma^2 = s0^2 + d^2 |grad plate|^2`` fitted to
    the differences between ``frames`` (uint8 images of one camera, the plate's size)
    and ``plate_mean`` (float, (H, W[, 3])), each frame's global gain divided out first,
    on every ``step``-th pixel of every ``step``-th row.  Equal-count bins of the
    plate's gradient give a scale each (their ``quantile`` of |difference| over the
    normal's); least squares over the bins, s0 and d >= 0."""
    from scipy.optimize import nnls

    mean = np.asarray(plate_mean, np.float32)
    g2 = _gradient2(mean)[::step, ::step].reshape(-1)
    m = mean[::step, ::step].reshape(-1)
    diffs = []
    for im in frames:
        x = np.asarray(im, np.float32)[::step, ::step].reshape(-1)
        ok = (m > 16) & (m < 240) & (x > 0) & (x < 255)
        gain = float(np.median(x[ok] / m[ok])) if ok.any() else 1.0
        diffs.append(np.abs(x - gain * m))
    if not diffs:
        return 0.0, 0.0
    r = np.concatenate(diffs)
    g = np.tile(g2, len(diffs))
    z = norm.ppf(0.5 + 0.5 * quantile)              # |N(0, 1)|'s quantile
    order = np.argsort(g, kind="stable")
    rows, rhs = [], []
    for idx in np.array_split(order, bins):
        if idx.size == 0:
            continue
        scale = float(np.quantile(r[idx], quantile)) / z
        rows.append((1.0, float(np.median(g[idx]))))
        rhs.append(scale * scale)
    coef, _ = nnls(np.asarray(rows), np.asarray(rhs))
    return float(np.sqrt(coef[0])), float(np.sqrt(coef[1]))


def calibrate_to_frames(models, frames_by_camera: dict, *, max_px: float = 1.0) -> tuple[list, dict]:
    """The plate models with each camera's ``misregistration_px`` raised to what its
    frames show (:func:`misregistration_from_frames`, at most ``max_px``; never lowered).
    ``frames_by_camera``: camera name -> (N, H, W[, 3]) uint8 frames at the models' size.
    Returns (models, {camera: d pixels measured})."""
    out, measured = [], {}
    for mdl in models:
        stack = frames_by_camera.get(mdl.camera)
        if stack is None or len(stack) == 0:
            out.append(mdl)
            continue
        if mdl.mean.ndim == 2 and np.ndim(stack) == 4:
            stack = [cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_BGR2GRAY) for im in stack]
        _s0, d = misregistration_from_frames(mdl.mean, stack)
        measured[mdl.camera] = d
        cfg = mdl.config
        if min(d, max_px) > cfg.misregistration_px:
            mdl = mdl.with_config(replace(cfg, misregistration_px=round(min(d, max_px), 3)))
        out.append(mdl)
    return out, measured
