"""Motion residue cue (paper Section 4, step 4; Figures 11 (d) and 12): part of the
*correction*.

The motion residue of a segment is what is left of the image difference between t and
t+1 once the segment's motion is accounted for: for every pixel registered to the
segment at t, ``I_{t+1}(where the pose at t+1 puts its 3-D point) - I_t(the pixel)``.
It is small where the segment really went and large where the moved model covers
something else, so it pins each segment's mask to its own pixels inside the silhouette
(where the silhouette cannot tell an arm in front of the trunk from the trunk).  Summed
with the silhouette cue's distances it is the per-segment, per-camera energy that the
correction minimises; :func:`residue_image` draws it as an image (Figure 12).

The images are Gaussian-smoothed (``[tracking] smooth_sigma_px``) so that the residue is
differentiable; residuals are divided by ``residue_sigma`` grey levels.
"""
from __future__ import annotations

import numpy as np

from . import CueTerm, Cue, FrameData, PosedModel, register_cue

__all__ = ["MotionResidueCue", "sample_bilinear", "image_gradient", "residue_image"]


def sample_bilinear(image, uv_n2) -> np.ndarray:
    """Bilinear image values (N,) at pixel positions (N, 2) (border replicated)."""
    import cv2

    uv = np.asarray(uv_n2, dtype=np.float32).reshape(-1, 1, 2)
    if uv.shape[0] == 0:
        return np.zeros(0)
    out = cv2.remap(np.asarray(image, dtype=np.float32), uv, None, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1).astype(np.float64)


def image_gradient(image) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference gradient (d/du, d/dv) of a float image, per pixel."""
    import cv2

    img = np.asarray(image, dtype=np.float32)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
    return gx, gy


def residue_image(smooth_prev, smooth, uv_t_n2, uv_t1_n2, shape) -> np.ndarray:
    """(H, W) float32 image of |I_{t+1}(uv_t1) - I_t(uv_t)| splatted at ``uv_t1``
    (NaN elsewhere): a segment's motion residue for the report."""
    out = np.full(shape, np.nan, dtype=np.float32)
    r = np.abs(sample_bilinear(smooth, uv_t1_n2) - sample_bilinear(smooth_prev, uv_t_n2))
    ij = np.rint(uv_t1_n2).astype(int)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < shape[1]) & (ij[:, 1] >= 0) & (ij[:, 1] < shape[0])
    out[ij[ok, 1], ij[ok, 0]] = r[ok]
    return out


class _Term(CueTerm):
    name = "motion_residue"

    def __init__(self, projector, cams, cam, seg, local, ref, sigma, huber):
        self.projector = projector
        self.cams = cams      # list of (row slice, image, gx, gy)
        self.cam = cam
        self.seg = seg
        self.local = local
        self.ref = ref
        self.sigma = sigma
        self.huber = huber

    def residuals(self, posed: PosedModel):
        X, dX = posed.world_jacobian(self.seg, self.local)
        uv, duv, ok = self.projector.project_rows(self.cam, X, dX)
        val = np.empty(len(X))
        g = np.empty((len(X), 2))
        for sl, img, gx, gy in self.cams:
            u = uv[sl]
            val[sl] = sample_bilinear(img, u)
            g[sl, 0] = sample_bilinear(gx, u)
            g[sl, 1] = sample_bilinear(gy, u)
        r = (val - self.ref) / self.sigma
        J = (g[:, 0, None] * duv[:, 0, :] + g[:, 1, None] * duv[:, 1, :]) / self.sigma
        return r, J


@register_cue
class MotionResidueCue(Cue):
    """Per-segment photometric residue between t and t+1 (interior pixels only)."""

    name = "motion_residue"
    stage = "correct"

    def prepare(self, frame: FrameData):
        cfg = self.config
        if frame.smooth_prev is None or frame.registration is None:
            return None
        cams, segs, locs, refs, cidx = [], [], [], [], []
        start = 0
        for c, (cam, reg) in enumerate(zip(frame.rig, frame.registration)):
            if reg is None or len(reg) == 0:
                continue
            idx = np.flatnonzero(reg.interior)
            if idx.size == 0:
                continue
            ref = sample_bilinear(frame.smooth_prev[c], reg.uv[idx])
            gx, gy = image_gradient(frame.smooth[c])
            cams.append((slice(start, start + idx.size), frame.smooth[c], gx, gy))
            cidx.append(np.full(idx.size, c))
            segs.append(reg.segment[idx])
            locs.append(reg.local[idx])
            refs.append(ref)
            start += idx.size
        if not cams:
            return None
        return _Term(frame.projector, cams, np.concatenate(cidx), np.concatenate(segs), np.concatenate(locs),
                     np.concatenate(refs),
                     cfg.residue_sigma, cfg.huber)
