"""The shape fit (paper Section 3, acquisition steps 4-5, Figure 10): each segment's
tapered super-quadric parameters from its registered voxels, with the silhouette
planes that bound a limb.
"""
from __future__ import annotations

import math

import numpy as np

from ..model.body_model import PARENTS, BodyModel
from ..model.superquadric import SuperQuadric
from .frame_voxels import (_MID, _PLANE_SEGS, fit_range, robust_hull_loss, plane_normals, plane_residuals,
                           profile_a, segment_locals)
from .lm import levenberg_marquardt
from .pose_fit import _N, _S


def fit_shapes(model: BodyModel, frames, poses, offset_m: float, init: bool,
                ref: np.ndarray | None = None, outside_weight: float = 1.0,
                zone: float = 0.0, aspect_weight: float = 0.0, robust_m: float = 0.0,
                taper_weight: float = 0.002, planes: bool = False) -> BodyModel:
    """Super-quadric x0, y0 and taper s of every segment that minimise the voxel-model
    error over all key frames (poses fixed); the end segments' (head, hands, feet)
    lengths z0 from their voxels' extent.  With ``init``: the closed-form start (radii
    from the mean squared coordinates over the segment's middle).  ``outside_weight``
    scales the residuals of voxels outside the super-quadric (1: symmetric)."""
    local, seg, wo = segment_locals(model, frames, poses, weights=True)
    nrm = plane_normals(model, frames, poses) if planes else np.full((len(local), 2), np.nan)
    dep = np.concatenate([np.full(len(fv.P), offset_m) if fv.depth is None else fv.depth for fv in frames])
    sh = model.shape_array
    rng = fit_range(model, zone)
    for i in range(_N):
        sel = seg == i
        loc, woi, dpi = local[sel], wo[sel], dep[sel]
        nri = nrm[sel] if i in _PLANE_SEGS else np.full((int(sel.sum()), 2), np.nan)
        if len(loc) < 20:
            continue
        x0, y0, z0, d, s = sh[i]
        kids = [k for k, p in enumerate(PARENTS) if p == i]
        if not kids and i != 0:
            # end segment: length from the voxels' extent along its axis
            zz = loc[:, 2][(np.hypot(loc[:, 0], loc[:, 1]) < 2.5 * max(x0, y0))]
            if zz.size > 10:
                z_hi = float(np.percentile(zz, 99.0)) + offset_m
                z0 = float(np.clip(z_hi, 0.6 * z0, 1.5 * z0))
        lo, hi = (rng[i] if (kids or i == 0) else (_MID[0] * z0, _MID[1] * z0))
        m = (loc[:, 2] > lo) & (loc[:, 2] < hi)
        q = loc[m]
        wq = outside_weight * woi[m]
        nq = nri[m]
        dq = dpi[m]
        if len(q) < 12:
            sh[i, 2] = z0
            continue
        if init:
            a = profile_a(q[:, 2], z0, d, s)
            ok = a > 0.3
            rho = np.hypot(q[:, 0], q[:, 1]) + dq
            c = q[:, :2] * (rho / np.maximum(np.hypot(q[:, 0], q[:, 1]), 1e-9))[:, None]
            # on an ellipse with semi-axes a x0, a y0 sampled evenly in angle,
            # mean (x / a)^2 = x0^2 / 2
            x0 = float(np.sqrt(2.0 * np.mean((c[ok, 0] / a[ok]) ** 2)))
            y0 = float(np.sqrt(2.0 * np.mean((c[ok, 1] / a[ok]) ** 2)))
        z0c, dc = z0, d

        def fun(X):
            out = []
            for x in X:
                prm = np.array([x[0], x[1], z0c, dc, x[2]])
                out.append(robust_hull_loss(plane_residuals(q, prm, nq, dq), wq, robust_m))
            R = np.stack(out) / math.sqrt(len(q))
            # a pull towards the average body's taper: the hull's cross-sections near the
            # ends of a limb hold phantom volume (crooks, the other leg, the foot), which a
            # free taper turns into a limb that widens towards its distal end
            pri = taper_weight * (X[:, 2:3] - (s if ref is None else ref[i, 4]))
            parts = [R, pri]
            if aspect_weight > 0 and ref is not None:
                # a weak pull towards the average body's cross-section shape: decides a
                # direction that no silhouette bounds (the hull only gives an upper bound)
                parts.append(aspect_weight * (np.log(np.maximum(X[:, 1:2], 1e-4) / np.maximum(X[:, 0:1], 1e-4))
                                              - math.log(ref[i, 1] / ref[i, 0])))
            return np.concatenate(parts, axis=1)

        X0 = np.array([max(x0, 0.005), max(y0, 0.005), s])
        if kids or i == 0:
            X, _ = levenberg_marquardt(fun, X0, iterations=30)
        else:
            # end segments (head, hands, feet): too few voxels to tell a taper; radii only
            X2, _ = levenberg_marquardt(lambda Y: fun(np.concatenate([Y, np.full((len(Y), 1), s)], axis=1)),
                        X0[:2], iterations=30)
            X = np.array([X2[0], X2[1], s])
        X[:2] = np.clip(X[:2], 0.004, 0.5)
        if ref is not None:
            # stay within a broad range of the average body's radii at this stature
            # (thin 0.5x .. heavy 1.8x; head, hands and feet, whose voxels are few, 0.7x .. 1.4x)
            lo, hi = (0.5, 1.8) if (kids or i == 0) else (0.7, 1.4)
            X[:2] = np.clip(X[:2], lo * ref[i, :2], hi * ref[i, :2])
        X[2] = float(np.clip(X[2], -0.95, 3.0))
        sh[i] = (X[0], X[1], z0, d, X[2])
    return model.with_shape_array(sh)


def with_foot_height(model: BodyModel, height_m: float | None) -> BodyModel:
    """``model`` with each foot's vertical half-height y0 set so that its sole lies
    ``height_m`` below the ankle at rest, and each shank reaching down to that sole (its
    lower end is the heel, :func:`mocap.core.model.anthropometry.default_model`); None:
    unchanged."""
    if height_m is None:
        return model
    sh = model.shape_array
    for side in ("r", "l"):
        i = _S[f"{side}_foot"]
        unit = model.segments[i].shape
        mp = SuperQuadric(1.0, 1.0, unit.z0, unit.d, unit.s).max_profile
        sh[i, 1] = float(height_m) / mp
        sh[_S[f"{side}_shank"], 2] = float(np.linalg.norm(model.segments[i].offset)) + float(height_m)
    return model.with_shape_array(sh)
