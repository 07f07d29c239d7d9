"""One key frame's voxels for the shape and voxel fits: the hull's boundary voxels,
assigned to the model's segments, in each segment's frame, with the cameras' silhouette
edges that bound them; the radial residual of a super-quadric's profile.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.body_model import PARENTS, BodyModel, Pose
from .pose_fit import _LIMBS, _S

__all__ = ['radial_residuals', 'silhouette_edges']


# --------------------------------------------------------------------------------------
# Voxel model: super-quadric parameters (Figure 10)
# --------------------------------------------------------------------------------------

_MID = (0.12, 0.88)   # the part of each segment (fraction of z0) whose voxels are fitted


def profile_a(z: np.ndarray, z0, d, s) -> np.ndarray:
    """a(z) of the paper's super-quadric (sqrt of the right-hand side), z clipped to [0, z0].

    ``d`` is made contiguous first: NumPy's AVX-512 ``power`` takes its SIMD or its
    scalar path (results a last bit apart) by whether a strided operand's address range
    seems to overlap the output, which depends on where the allocator put the output,
    so a column of a parameter array gave run-to-run different fits.
    """
    u = np.clip(z / z0, 0.0, 1.0)
    a2 = (1.0 + s * u) * (1.0 - np.abs(1.0 - 2.0 * u) ** np.ascontiguousarray(d))
    return np.sqrt(np.clip(a2, 0.0, None))


def radial_residuals(local: np.ndarray, params: np.ndarray, offset_m: float = 0.0) -> np.ndarray:
    """Radial distance of points to their super-quadric, in the segment's frame.

    For a point (x, y, z) the residual is its distance from the segment's axis minus the
    distance of the surface from the axis at height z in the point's direction (negative
    inside); ``offset_m`` is added to the point's distance (boundary voxel centres lie
    about half a voxel inside the surface).  Exact for points on the surface at heights
    inside [0, z0]; near the pinched ends it overestimates the distance, which is why
    the fits use only the middle of each segment.

    Parameters
    ----------
    local : (N, 3) array
        Points in the segment frame, metres.
    params : (N, 5) or (5,) array
        [x0, y0, z0, d, s] per point (or one row for all).

    Returns
    -------
    (N,) array, metres.
    """
    P = np.asarray(params, dtype=np.float64)
    if P.ndim == 1:
        P = P[None]
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    x0, y0, z0, d, s = P[:, 0], P[:, 1], P[:, 2], P[:, 3], P[:, 4]
    rho = np.hypot(x, y)
    e = np.hypot(x / x0, y / y0)
    a = profile_a(z, z0, d, s)
    # surface radius in the point's direction: a * rho / e (= a * x0 along x, a * y0 along y)
    with np.errstate(invalid="ignore", divide="ignore"):
        r_s = np.where(e > 1e-12, a * rho / np.maximum(e, 1e-12), a * np.minimum(x0, y0))
    return rho + offset_m - r_s


def _boundary(vox) -> np.ndarray:
    """(N,) bool: voxels with at least one of their 6 neighbours empty."""
    ijk = vox.indices.astype(np.int64) + 1
    dims = np.array(vox.grid_shape, dtype=np.int64) + 2
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    keys = np.sort(key)
    out = np.zeros(len(key), dtype=bool)
    for dv in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
        nb = ((ijk[:, 0] + dv[0]) * dims[1] + ijk[:, 1] + dv[1]) * dims[2] + ijk[:, 2] + dv[2]
        pos = np.searchsorted(keys, nb)
        pos = np.minimum(pos, len(keys) - 1)
        out |= keys[pos] != nb
    return out


# chain label (chains.CHAINS) -> candidate segments
_CHAIN_SEGS = {0: (0,), 1: (1, 2), 2: (3, 4, 5), 3: (6, 7, 8), 4: (9, 10, 11), 5: (12, 13, 14)}


def assign_segments(model: BodyModel, pose: Pose, P: np.ndarray, chain: np.ndarray) -> np.ndarray:
    """Segment of each point: among its chain's segments, the one whose axis (joint to
    the end of its super-quadric) is nearest; -1 where the chain label is -1."""
    T = model.forward_kinematics(pose)
    z0 = model.shape_array[:, 2]
    seg = np.full(len(P), -1, dtype=np.int64)
    for ch, cands in _CHAIN_SEGS.items():
        m = chain == ch
        if not m.any():
            continue
        if len(cands) == 1:
            seg[m] = cands[0]
            continue
        Q = P[m]
        D = []
        for i in cands:
            loc = (Q - T[i, :3, 3]) @ T[i, :3, :3]
            zc = np.clip(loc[:, 2], 0.0, z0[i])
            D.append(np.hypot(np.hypot(loc[:, 0], loc[:, 1]), loc[:, 2] - zc))
        seg[m] = np.asarray(cands)[np.argmin(np.stack(D), axis=0)]
    return seg


@dataclass
class FrameVoxels:
    P: np.ndarray          # (N, 3) boundary voxel centres, metres
    chain: np.ndarray      # (N,) chain labels
    seg: np.ndarray        # (N,) segment per voxel (current assignment)
    edge: np.ndarray | None = None     # (N, C) bool: on camera c's silhouette edge
    centres: np.ndarray | None = None  # (C, 3) camera centres, metres
    wout: np.ndarray | None = None     # (N,) weight of the residual where outside the model
    growth: float = 0.0                # metres the hull's silhouettes were grown by (mean)
    depth: np.ndarray | None = None    # (N,) metres each voxel's centre lies inside the
    #                                    surface (:func:`voxel_depths`; None: the fit's offset_m)
    normal: np.ndarray | None = None   # (N, 3) world normal of the silhouette plane that
    #                                    bounds a tight voxel (:func:`tight_planes`), NaN elsewhere


def key_frame_voxels(result, max_points: int = 1500, seed: int = 0, view=None) -> FrameVoxels:
    """A key frame's registered boundary voxels (at most ``max_points``, an evenly drawn
    subset: the residuals are means, and the fit's cost grows with the points); ``view``:
    (edge (N0, C) bool over the frame's voxels, camera centres (C, 3)) or None."""
    vox = result.voxels
    b = np.flatnonzero(_boundary(vox) & (result.labels >= 0))
    if len(b) > max_points:
        b = np.sort(np.random.default_rng(seed).choice(b, max_points, replace=False))
    fv = FrameVoxels(vox.centres[b], np.asarray(result.labels)[b], np.zeros(len(b), dtype=np.int64))
    if view is not None:
        fv.centres = np.asarray(view[1], dtype=np.float64)
        e = np.asarray(view[0])
        fv.edge = (np.unpackbits(e[b], axis=1, count=len(fv.centres)).astype(bool)
                   if e.dtype == np.uint8 else e[b].astype(bool))
        fv.growth = float(view[2]) if len(view) > 2 else 0.0
    return fv


def silhouette_edges(centres: np.ndarray, voxel_size: float, rig, masks,
                     skip=()) -> np.ndarray:
    """(N, C) bool: whether each voxel projects onto the edge of camera c's silhouette.

    A voxel is on the edge when its centre's image lies within the voxel's image size
    (plus a pixel) of a background pixel of the mask.  Only there can a visual hull's
    surface touch the body: elsewhere the hull's surface is made by other cameras, or is
    volume that no camera carved (paper Section 3; the hull is a superset of the body).

    Parameters
    ----------
    centres : (N, 3) array
        Voxel centres, world metres.
    voxel_size : float
        Metres.
    rig : sequence of Camera
        At the masks' scale.
    masks : sequence of (h, w) bool arrays
        One per camera.
    skip : collection of int or str
        Cameras (index or name) whose masks are not used (degenerate this frame).
    """
    import cv2

    P = np.asarray(centres, dtype=np.float64)
    cams = list(rig)
    out = np.zeros((len(P), len(cams)), dtype=bool)
    for c, (cam, m) in enumerate(zip(cams, masks)):
        if c in skip or cam.name in skip or m is None:
            continue
        m = np.asarray(m, dtype=bool)
        dt = cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, 3)
        uv = cam.project(P)
        z = cam.depth(P)
        h, w = m.shape
        u = np.round(uv[:, 0]).astype(np.int64)
        v = np.round(uv[:, 1]).astype(np.int64)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (z > 1e-6)
        tol = float(cam.K[0, 0]) * voxel_size / np.maximum(z, 1e-6) + 1.0
        d = np.full(len(P), np.inf)
        d[ok] = dt[v[ok], u[ok]]
        out[:, c] = d <= tol
    return out


def _radial_directions(model: BodyModel, pose: Pose, fv: FrameVoxels) -> tuple[np.ndarray, np.ndarray]:
    """(axis (N, 3), n (N, 3)): each boundary voxel's segment axis (world, unit) and its
    unit direction from that axis, perpendicular to it."""
    T = model.forward_kinematics(pose)
    a = T[fv.seg, :3, 2]
    d = fv.P - T[fv.seg, :3, 3]
    n = d - a * np.sum(d * a, axis=1, keepdims=True)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return a, n


def tight_planes(model: BodyModel, pose: Pose, fv: FrameVoxels,
                  cos_min: float) -> tuple[np.ndarray, np.ndarray]:
    """(tight (N,) bool, normal (N, 3)): :func:`_tight`, and for a tight voxel the unit
    normal n_c (world) of the silhouette plane that bounds it (of the camera whose n_c is
    nearest the voxel's direction from the axis; NaN where not tight).

    The hull's surface there is a plane through the camera centre tangent to the limb
    (for a limb that is locally a cylinder, the plane holds the axis and the viewing ray:
    its normal is n_c), so the voxel's distance from the axis along n_c, not along its own
    direction, is the body's extent in that direction: a few cameras' planes make a polygon
    around the limb's cross-section, whose corners lie outside the ellipse (by 1/cos of
    the angle between the voxel's direction and the plane's normal).  Without views
    (exact voxels) every voxel is tight, with no plane."""
    n_vox = len(fv.P)
    if fv.edge is None or fv.centres is None:
        return np.ones(n_vox, dtype=bool), np.full((n_vox, 3), np.nan)
    a, n = _radial_directions(model, pose, fv)
    v = fv.P[:, None, :] - fv.centres[None]
    nc = np.cross(a[:, None, :], v)
    nc /= np.maximum(np.linalg.norm(nc, axis=2, keepdims=True), 1e-12)
    cos = np.abs(np.einsum("nk,nck->nc", n, nc))
    ok = fv.edge & (cos >= cos_min)
    tight = np.any(ok, axis=1)
    best = np.argmax(np.where(ok, cos, -1.0), axis=1)
    normal = np.take_along_axis(nc, best[:, None, None], axis=1)[:, 0]
    normal[~tight] = np.nan
    return tight, normal


#: segments whose tight voxels are fitted along their silhouette planes' normals: the
#: limbs (locally cylinders, thin beside the cameras' distance); the trunk's broad, fast
#: tapering cross-section is not bounded by planes that hold its axis
_PLANE_SEGS = frozenset(_S[n] for n in ("r_upper_arm", "r_forearm", "l_upper_arm", "l_forearm",
                                        "r_thigh", "r_shank", "l_thigh", "l_shank"))


def plane_normals(model: BodyModel, frames: list[FrameVoxels], poses: list[Pose]) -> np.ndarray:
    """(N, 2) unit xy components, in their segments' frames, of the tight voxels' plane
    normals (``FrameVoxels.normal``) of all key frames together; NaN where none."""
    out = []
    for fv, pose in zip(frames, poses):
        if fv.normal is None:
            out.append(np.full((len(fv.P), 2), np.nan))
            continue
        R = model.forward_kinematics(pose)[fv.seg, :3, :3]
        nl = np.einsum("nji,nj->ni", R, fv.normal)[:, :2]
        nl /= np.maximum(np.linalg.norm(nl, axis=1, keepdims=True), 1e-12)
        out.append(nl)
    return np.concatenate(out)


def plane_residuals(local: np.ndarray, params: np.ndarray, normal: np.ndarray,
                     offset_m: float = 0.0) -> np.ndarray:
    """Residuals of points (N, 3) in their segment's frame against the super-quadric's
    cross-section at their height, along the plane normals (N, 2) (unit, in the
    segment's xy): distance of the point's tangent plane from the axis, less the support
    of the ellipse (a x0, a y0) in that direction; :func:`radial_residuals` where the
    normal is NaN."""
    r = radial_residuals(local, params, offset_m)
    has = np.isfinite(normal[:, 0])
    if not has.any():
        return r
    P = np.broadcast_to(np.asarray(params, dtype=np.float64).reshape(-1, 5), (len(local), 5))
    L, Pn, nn = local[has], P[has], normal[has]
    a = profile_a(L[:, 2], Pn[:, 2], Pn[:, 3], Pn[:, 4])
    h = a * np.hypot(Pn[:, 0] * nn[:, 0], Pn[:, 1] * nn[:, 1])
    r = r.copy()
    o = np.asarray(offset_m)[has] if np.ndim(offset_m) else offset_m
    r[has] = np.abs(L[:, 0] * nn[:, 0] + L[:, 1] * nn[:, 1]) + o - h
    return r


def _tight(model: BodyModel, pose: Pose, fv: FrameVoxels, cos_min: float) -> np.ndarray:
    """(N,) bool: boundary voxels where a camera's silhouette edge bounds the body in the
    voxel's direction from its segment's axis (the hull is tight there).

    A camera's silhouette bounds a limb's cross-section only across the limb's image,
    in the direction n_c = axis x (voxel - camera centre): a horizontal arm seen by a ring
    of cameras at its height is bounded up and down but hardly front to back.  Where the
    voxel's direction from the axis is within acos(cos_min) of n_c for a camera whose
    silhouette edge the voxel lies on, the hull's surface is the body's
    (:func:`tight_planes` also gives that camera's plane)."""
    return tight_planes(model, pose, fv, cos_min)[0]


def voxel_depths(model: BodyModel, pose: Pose, fv: FrameVoxels, half_m: float) -> np.ndarray:
    """(N,) metres each boundary voxel's centre lies under the body's surface, on average:
    ``half_m`` (half a voxel) times the largest component of the surface normal (taken as
    the voxel's direction from its segment's axis) along the grid's axes.

    A voxel centre at depth t under a plane of unit normal n has an empty face neighbour
    (is a boundary voxel) where t < h max_k |n_k|; the centres are spread evenly in depth,
    so the boundary voxels' centres lie h max_k |n_k| / 2 deep on average: half a voxel
    under a face of the grid, 0.29 voxel under a plane along its diagonal."""
    return half_m * np.abs(_radial_directions(model, pose, fv)[1]).max(axis=1)


def local_points(T: np.ndarray, P: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Points in their segments' frames for (B, 15, 4, 4) transforms: (B, N, 3)."""
    R = T[:, :, :3, :3][:, seg]                         # (B, N, 3, 3)
    t = T[:, :, :3, 3][:, seg]                          # (B, N, 3)
    return np.einsum("bnji,bnj->bni", R, P[None] - t)


def fit_range(model: BodyModel, zone: float = 0.0) -> np.ndarray:
    """(15, 2) heights (metres, along each segment's axis) between which its voxels are
    fitted: the middle ``_MID`` of its length z0, less a joint zone of ``zone`` x the
    larger radius (max(x0, y0)) of the two segments at each of the limbs' joints.

    Around a joint the two segments' voxels mix: the segments overlap there, and the
    visual hull fills the crook of a bent elbow or knee, so a voxel's nearest axis there
    says little about which segment it belongs to, and the radial residual pushes the
    joint along the limb (the pinched ends of the super-quadrics are fitted to voxels of
    the other segment).  Trunk, neck, head, hands and feet keep the ``_MID`` fractions.
    """
    sh = model.shape_array
    offs = model.offset_array
    rng = np.stack([_MID[0] * sh[:, 2], _MID[1] * sh[:, 2]], axis=1)
    if zone <= 0:
        return rng
    r = sh[:, :2].max(axis=1)
    for name, _child in _LIMBS:
        i = _S[name]
        k = [c for c, q in enumerate(PARENTS) if q == i][0]
        L = float(np.linalg.norm(offs[k]))
        rng[i, 1] = min(rng[i, 1], L - zone * max(r[i], r[k]))
        if name.endswith(("upper_arm", "thigh")):
            rng[i, 0] = max(rng[i, 0], zone * r[i])        # where the limb leaves the trunk
        else:
            rng[i, 0] = max(rng[i, 0], zone * max(r[i], r[PARENTS[i]]))
        if rng[i, 1] - rng[i, 0] < 0.3 * L:                # keep a usable middle
            c = 0.5 * (rng[i, 0] + rng[i, 1])
            rng[i] = (c - 0.15 * L, c + 0.15 * L)
    return rng


def mid_mask(local: np.ndarray, seg: np.ndarray, rng: np.ndarray) -> np.ndarray:
    """Points (..., 3) in their segments' frames inside their segments' fit range."""
    z = local[..., 2]
    return (z > rng[seg, 0]) & (z < rng[seg, 1])


def robust_hull_loss(r: np.ndarray, wout: np.ndarray | None, robust_m: float) -> np.ndarray:
    """Residuals of hull voxels (metres) for least squares: those outside the model
    through a Cauchy loss of scale ``robust_m`` (0: none) and weighted ``wout``."""
    if wout is None and robust_m <= 0:
        return r
    out = r
    if robust_m > 0:
        out = np.where(r > 0.0, robust_m * np.sqrt(np.log1p((np.maximum(r, 0.0) / robust_m) ** 2)), r)
    if wout is not None:
        out = np.where(r > 0.0, wout * out, out)
    return out


def segment_locals(model, frames: list[FrameVoxels], poses: list[Pose], weights: bool = False):
    """All key frames' boundary voxels in their segments' frames: (local (N,3), seg (N,)),
    with ``weights`` also their outside weights (N,) (``FrameVoxels.wout``, default 1)."""
    L, S, W = [], [], []
    for fv, pose in zip(frames, poses):
        T = model.forward_kinematics(pose)[None]
        L.append(local_points(T, fv.P, fv.seg)[0])
        S.append(fv.seg)
        W.append(np.ones(len(fv.P)) if fv.wout is None else fv.wout)
    if weights:
        return np.concatenate(L), np.concatenate(S), np.concatenate(W)
    return np.concatenate(L), np.concatenate(S)
