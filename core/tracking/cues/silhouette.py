"""Silhouette cue (paper Section 4, steps 4-5; Figure 12): the absolute part of the
*correction*, the one that stops drift.

Two residuals per camera whose mask at t+1 is usable:

* **inside**: every point of the body's surface projects inside every silhouette.  A
  sampled surface point's residual is the distance transform of the silhouette's
  outside at its projection (pixels, 0 inside), with the distance image's gradient as
  the Jacobian.  This is the silhouette part of each segment's energy image.
* **coverage**: every silhouette pixel is covered by some segment.  Points of the
  silhouette's outline are matched to the nearest *rim* point of the model (surface
  points whose normal is perpendicular to the camera's ray, the model's own outline)
  with a compatible 2-D normal; the residual is their distance along the outline's
  normal (point-to-line, so the spacing of the sample points along the rim does not
  bias it).  Without it a limb could shrink into the trunk's silhouette unpunished.
"""
from __future__ import annotations

import numpy as np

from . import CueTerm, Cue, FrameData, PosedModel, register_cue
from .motion_residue import image_gradient, sample_bilinear

__all__ = ["SilhouetteCue", "silhouette_fields"]


def silhouette_fields(mask, *, smooth_sigma: float = 1.5, margin_px: int = 48):
    """Distance images of one silhouette, inside its bounding box widened by ``margin_px``.

    Returns
    -------
    offset : (x0, y0), the crop's top-left pixel in the image
    dist_out : (h, w) float32, distance to the silhouette (pixels; 0 inside), cropped
    grad : (gx, gy) of ``dist_out``
    outline : (n, 2) float array, image pixel positions of the silhouette's boundary
    normal : (n, 2) float array, outward unit normals there
    """
    import cv2

    m = np.asarray(mask, dtype=np.uint8)
    ys, xs = np.nonzero(m)
    H, W = m.shape
    x0, x1 = max(int(xs.min()) - margin_px, 0), min(int(xs.max()) + margin_px + 1, W)
    y0, y1 = max(int(ys.min()) - margin_px, 0), min(int(ys.max()) + margin_px + 1, H)
    m = np.ascontiguousarray(m[y0:y1, x0:x1])
    dist_out = cv2.distanceTransform(1 - m, cv2.DIST_L2, 3)
    gx, gy = image_gradient(dist_out)
    blur = cv2.GaussianBlur(m.astype(np.float32), (0, 0), smooth_sigma)
    edge = m.astype(bool) & ~cv2.erode(m, np.ones((3, 3), np.uint8)).astype(bool)
    ey, ex = np.nonzero(edge)
    bgx, bgy = image_gradient(blur)
    nx, ny = -bgx[ey, ex], -bgy[ey, ex]     # the mask decreases outwards
    nn = np.hypot(nx, ny)
    ok = nn > 1e-4
    outline = np.column_stack([ex[ok] + x0, ey[ok] + y0]).astype(np.float64)
    normal = (np.column_stack([nx[ok], ny[ok]]) / nn[ok, None]).astype(np.float64)
    return (x0, y0), dist_out, (gx, gy), outline, normal


class _Term(CueTerm):
    name = "silhouette"

    def __init__(self, projector, cams, samples, inside_idx, cfg):
        self.projector = projector
        self.cams = cams          # list of (camera index, crop offset, dist, gx, gy, outline, normal)
        self.samples = samples
        self.inside_idx = inside_idx
        self.sigma = cfg.silhouette_sigma_px
        self.w_cov = np.sqrt(cfg.coverage_weight)
        self.max_match = cfg.coverage_max_px
        self.rim_cos = cfg.rim_cos
        self.huber = cfg.huber
        self.cam_idx = np.array([c[0] for c in cams], dtype=np.int64)
        self.rematch_every = max(int(getattr(cfg, "rematch_every", 1)), 1)
        self._calls = 0
        self._matches = None

    def restart(self) -> None:
        self._matches = None

    def residuals(self, posed: PosedModel):
        from scipy.spatial import cKDTree

        S = self.samples
        P = self.projector
        # inside: the same subset of surface points in every usable camera
        idx = self.inside_idx
        Xs, dXs = posed.world_jacobian(S.segment[idx], S.local[idx])
        nc = len(self.cams)
        cam_rows = np.repeat(self.cam_idx, len(idx))
        uv_in, duv, _ = P.project_rows(cam_rows, np.tile(Xs, (nc, 1)), np.tile(dXs, (nc, 1, 1)))
        rematch = self._matches is None or self._calls % self.rematch_every == 0
        self._calls += 1
        if rematch:
            X = posed.world(S.segment, S.local)
            Nw = posed.world_normals(S.segment, S.normal)
            uv_all, z_all = P.project_all(X)                      # (C, N, 2)
        r_in = np.empty(nc * len(idx))
        g = np.empty((nc * len(idx), 2))
        # coverage: outline points <-> the model's rim in each camera (matched again every
        # ``rematch_every`` calls, as in ICP)
        pick_cam, pick_pt, pick_q, pick_m = [], [], [], []
        rims = []
        for k, (c, off, dist, gx, gy, outline, normal) in enumerate(self.cams):
            sl = slice(k * len(idx), (k + 1) * len(idx))
            u = uv_in[sl] - off
            r_in[sl] = sample_bilinear(dist, u)
            g[sl, 0] = sample_bilinear(gx, u)
            g[sl, 1] = sample_bilinear(gy, u)
            if len(outline) == 0 or not rematch:
                continue
            ray = X - P.centers[c]
            cosang = np.abs(np.einsum("ni,ni->n", Nw, ray)) / np.linalg.norm(ray, axis=1)
            rim = np.flatnonzero((cosang < self.rim_cos) & (z_all[c] > 0.1))
            if rim.size >= 3:
                rims.append((c, outline, normal, rim))
        if rims:
            # the rim points pushed out along their normals, all cameras in one projection
            # (row by row: the same pixels as one call per camera)
            rim_all = np.concatenate([r[3] for r in rims])
            uv2_all, _, _ = P.project_rows(np.concatenate([np.full(r[3].size, r[0]) for r in rims]),
                                           X[rim_all] + 0.02 * Nw[rim_all])
        start = 0
        for c, outline, normal, rim in rims:
            uv_r = uv_all[c, rim]
            uv2 = uv2_all[start:start + rim.size]
            start += rim.size
            n2 = uv2 - uv_r
            n2 /= np.maximum(np.linalg.norm(n2, axis=1, keepdims=True), 1e-9)
            dd, nb = cKDTree(uv_r).query(outline, k=4, distance_upper_bound=self.max_match)
            valid = np.isfinite(dd)
            nbc = np.where(valid, nb, 0)
            compat = valid & (np.einsum("nki,ni->nk", n2[nbc], normal) > 0.3)
            has = compat.any(axis=1)
            if not has.any():
                continue
            first = np.argmax(compat, axis=1)[has]
            pick_pt.append(rim[nbc[has, first]])
            pick_cam.append(np.full(int(has.sum()), c))
            pick_q.append(outline[has])
            pick_m.append(normal[has])
        rs = [r_in / self.sigma]
        Js = [(g[:, 0, None] * duv[:, 0, :] + g[:, 1, None] * duv[:, 1, :]) / self.sigma]
        if rematch:
            self._matches = ((np.concatenate(pick_pt), np.concatenate(pick_cam), np.concatenate(pick_q),
                              np.concatenate(pick_m)) if pick_pt else None)
        if self._matches is not None:
            pt, pc, q, m = self._matches
            Xp, dXp = posed.world_jacobian(S.segment[pt], S.local[pt])
            uvp, duvp, _ = P.project_rows(pc, Xp, dXp)
            rs.append(self.w_cov * np.einsum("ni,ni->n", uvp - q, m) / self.sigma)
            Js.append(self.w_cov * (m[:, 0, None] * duvp[:, 0, :] + m[:, 1, None] * duvp[:, 1, :]) / self.sigma)
        return np.concatenate(rs), np.concatenate(Js)


@register_cue
class SilhouetteCue(Cue):
    """Silhouette distance (inside) and outline coverage residuals at t+1."""

    name = "silhouette"
    stage = "correct"

    def prepare(self, frame: FrameData):
        cfg = self.config
        rng = np.random.default_rng(1000 + int(frame.frame))
        S = frame.samples
        cams = []
        for c, mask in enumerate(frame.masks):
            if mask is None:
                continue
            off, dist, (gx, gy), outline, normal = silhouette_fields(mask)
            if len(outline) > cfg.outline_points:
                sel = np.sort(rng.choice(len(outline), cfg.outline_points, replace=False))
                outline, normal = outline[sel], normal[sel]
            cams.append((c, np.asarray(off, dtype=np.float64), dist, gx, gy, outline, normal))
        if not cams:
            return None
        inside = np.sort(rng.choice(len(S), min(cfg.silhouette_points, len(S)), replace=False))
        return _Term(frame.projector, cams, S, inside, cfg)
