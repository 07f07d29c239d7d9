"""Pixel displacement cue (paper Section 4, steps 2-3; Figure 11): the *prediction*.

For every camera, the pixels registered to body segments at t (rendered from the pose at
t, with their 3-D points) are followed to t+1:

1. dense optical flow between the grey images at t and t+1 inside the body's bounding
   box (OpenCV's DIS flow: a coarse-to-fine *search* for patch correspondences followed
   by a variational *optimisation*, so that displacements of tens of pixels are found);
2. a parametric motion model per segment mask: an affine map of the mask's pixels fitted
   to the flow by iteratively reweighted least squares; pixels whose flow disagrees with
   their segment's model by more than ``flow_outlier_px`` (occlusion boundaries, flow
   bleeding from a neighbouring segment) are dropped, and where a mask has too few
   pixels for a trustworthy flow the model's displacement is used;
3. each kept pixel gives two residuals: where its 3-D point, moved by the pose at t+1 and
   projected, lands minus where the displacement says it went.  Gauss-Newton on all of
   them (all segments, all cameras) is the linearised least-squares pose prediction of
   the ICIP 2004 paper (the Kalman-like prediction of Figure 8).
"""
from __future__ import annotations

import numpy as np

from . import CueTerm, Cue, FrameData, PosedModel, register_cue

__all__ = ["DisplacementCue", "fit_affine_motion"]

_PRESETS = {"ultrafast": 0, "fast": 1, "medium": 2}


def fit_affine_motion(uv_n2, d_n2, group_n=None, *, iterations: int = 3, scale_px: float = 1.0):
    """Robust affine motion models ``d = [u, v, 1] @ A_g``, one per group of pixels (a
    segment's mask in one camera), fitted together by iteratively reweighted least
    squares (Huber weights, threshold ``scale_px``).

    Parameters
    ----------
    uv_n2 : (n, 2) pixel positions at t
    d_n2 : (n, 2) their displacements, pixels
    group_n : (n,) int array, optional
        Group of each pixel (default: one group).  A group with fewer than 6 pixels gets
        a pure translation (the median displacement).

    Returns
    -------
    A : (G, 3, 2) array, the models (G = max group + 1)
    residual : (n,) array, |d - model| in pixels
    """
    uv = np.asarray(uv_n2, dtype=np.float64)
    d = np.asarray(d_n2, dtype=np.float64)
    n = len(uv)
    g = np.zeros(n, dtype=np.int64) if group_n is None else np.asarray(group_n, dtype=np.int64)
    G = int(g.max()) + 1 if n else 1
    cnt = np.bincount(g, minlength=G)
    # centre each group for conditioning
    c = np.stack([np.bincount(g, uv[:, k], G) for k in range(2)], 1) / np.maximum(cnt, 1)[:, None]
    M = np.column_stack([uv - c[g], np.ones(n)])                # (n, 3)
    w = np.ones(n)
    MM = M[:, :, None] * M[:, None, :]                           # (n, 3, 3)
    Md = M[:, :, None] * d[:, None, :]                           # (n, 3, 2)
    small = cnt < 6
    A = np.zeros((G, 3, 2))
    for _ in range(iterations):
        N = np.zeros((G, 3, 3))
        B = np.zeros((G, 3, 2))
        np.add.at(N, g, MM * w[:, None, None])
        np.add.at(B, g, Md * w[:, None, None])
        N[small] = np.eye(3)
        N += 1e-6 * np.eye(3)
        A = np.linalg.solve(N, B)
        res = np.linalg.norm(d - np.einsum("ni,nij->nj", M, A[g]), axis=1)
        w = np.where(res <= scale_px, 1.0, scale_px / np.maximum(res, 1e-9))
    for k in np.flatnonzero(small & (cnt > 0)):
        A[k] = 0.0
        A[k, 2] = np.median(d[g == k], axis=0)
    res = np.linalg.norm(d - np.einsum("ni,nij->nj", M, A[g]), axis=1)
    # back to absolute pixel coordinates: d = (uv - c) A[:2] + A[2]
    A_abs = A.copy()
    A_abs[:, 2] = A[:, 2] - np.einsum("gi,gij->gj", c, A[:, :2])
    return A_abs, res


class _Term(CueTerm):
    name = "displacement"

    def __init__(self, projector, cam, seg, local, target, weight, sigma, huber):
        self.projector = projector
        self.cam = cam
        self.seg = seg
        self.local = local
        self.target = target
        self.sw = np.sqrt(weight) / sigma
        self.huber = huber

    def residuals(self, posed: PosedModel):
        X, dX = posed.world_jacobian(self.seg, self.local)
        uv, duv, ok = self.projector.project_rows(self.cam, X, dX)
        r = (uv - self.target) * self.sw[:, None]
        J = duv * self.sw[:, None, None]
        return r.reshape(-1), J.reshape(-1, J.shape[2])


@register_cue
class DisplacementCue(Cue):
    """Pixel displacement of every segment mask in every camera -> pose prediction."""

    name = "displacement"
    stage = "predict"

    def __init__(self, config):
        super().__init__(config)
        import cv2

        preset = _PRESETS.get(getattr(config, "flow_preset", "fast"), 1)
        self._dis = cv2.DISOpticalFlow_create(preset)
        fs = getattr(config, "flow_finest_scale", -1)
        if fs >= 0:
            self._dis.setFinestScale(int(fs))

    def flow(self, gray_prev, gray, uv_n2, margin_px: float):
        """Dense flow in the bounding box of ``uv`` (+ margin) and its value at ``uv``.

        Returns (flow at uv (n, 2) pixels, (x0, y0, flow image (h, w, 2)))."""
        h, w = gray.shape
        lo = np.floor(uv_n2.min(axis=0) - margin_px).astype(int)
        hi = np.ceil(uv_n2.max(axis=0) + margin_px).astype(int)
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], w - 1), min(hi[1], h - 1)
        a = np.ascontiguousarray(gray_prev[y0:y1 + 1, x0:x1 + 1])
        b = np.ascontiguousarray(gray[y0:y1 + 1, x0:x1 + 1])
        f = self._dis.calc(a, b, None)
        ix = np.clip(np.rint(uv_n2[:, 0]).astype(int) - x0, 0, f.shape[1] - 1)
        iy = np.clip(np.rint(uv_n2[:, 1]).astype(int) - y0, 0, f.shape[0] - 1)
        return f[iy, ix].astype(np.float64), (x0, y0, f)

    def prepare(self, frame: FrameData):
        cfg = self.config
        if frame.gray_prev is None or frame.registration is None:
            return None
        segs, locs, tgts, wts, cams = [], [], [], [], []
        flows = []
        for c, (cam, reg) in enumerate(zip(frame.rig, frame.registration)):
            if reg is None or len(reg) == 0:
                flows.append(None)
                continue
            d, fl = self.flow(frame.gray_prev[c], frame.gray[c], reg.uv, cfg.flow_margin_px)
            flows.append(fl)
            target = reg.uv + d
            # one affine model per segment mask, fitted to its interior pixels
            seg = reg.segment
            inner = reg.interior
            A, _ = fit_affine_motion(reg.uv[inner], d[inner], seg[inner], scale_px=cfg.flow_outlier_px)
            if A.shape[0] < 15:
                A = np.concatenate([A, np.zeros((15 - A.shape[0], 3, 2))])
            model_d = np.einsum("ni,nij->nj", np.column_stack([reg.uv, np.ones(len(reg))]), A[seg])
            n_inner = np.bincount(seg[inner], minlength=15)
            big = n_inner[seg] >= cfg.flow_min_pixels
            res = np.linalg.norm(d - model_d, axis=1)
            keep = big & inner & (res <= cfg.flow_outlier_px)
            # a small mask: its flow is unreliable, its motion model less so
            small = ~big & (n_inner[seg] >= 3)
            target[small] = reg.uv[small] + model_d[small]
            keep |= small
            idx = np.flatnonzero(keep)
            if idx.size == 0:
                continue
            segs.append(reg.segment[idx])
            locs.append(reg.local[idx])
            tgts.append(target[idx])
            wts.append(np.ones(idx.size))
            cams.append(np.full(idx.size, c))
        frame.scratch["flow"] = flows
        if not segs:
            return None
        return _Term(frame.projector, np.concatenate(cams), np.concatenate(segs), np.concatenate(locs), np.concatenate(tgts),
                     np.concatenate(wts), cfg.flow_sigma_px, cfg.huber)
