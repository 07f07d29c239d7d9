"""The pieces of a tracking step that other searches reuse (paper Section 4): pixels
registered to the posed model's segments in every camera (:func:`register_pixels`), the
model-silhouette confidence (:func:`pose_confidence`) and the pose solve over the cues'
terms (:func:`solve_pose`).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..model.body_model import SEGMENTS, BodyModel, Pose
from .cues import N_PARAMS, N_ROT_END, CameraRegistration, PosedModel, SurfaceSamples, apply_increment
from ..model.render import rasterize, vertex_normals
from .config import TrackingConfig


# ----------------------------------------------------------------- geometry helpers
def surface_samples(model: BodyModel, n_around: int = 16, n_along: int = 10) -> SurfaceSamples:
    """Mesh vertices of every segment (poles dropped) with outward normals, local frames."""
    segs, locs, nors = [], [], []
    for i, (V, F) in enumerate(model.local_meshes(n_around, n_along)):
        N = vertex_normals(V, F)
        keep = np.arange(1, len(V) - 1)
        segs.append(np.full(keep.size, i))
        locs.append(V[keep])
        nors.append(N[keep])
    return SurfaceSamples(np.concatenate(segs), np.concatenate(locs), np.concatenate(nors))


def _interior(label: np.ndarray) -> np.ndarray:
    """Pixels whose 4 neighbours show the same segment."""
    L = label
    m = L >= 0
    inner = m.copy()
    inner[1:, :] &= L[1:, :] == L[:-1, :]
    inner[:-1, :] &= L[:-1, :] == L[1:, :]
    inner[:, 1:] &= L[:, 1:] == L[:, :-1]
    inner[:, :-1] &= L[:, :-1] == L[:, 1:]
    inner[0, :] = inner[-1, :] = False
    inner[:, 0] = inner[:, -1] = False
    return inner


def register_pixels(model: BodyModel, rig, pose: Pose, config: "TrackingConfig" = None, *,
                    seed: int = 0) -> tuple[list[CameraRegistration], list[np.ndarray]]:
    """Register pixels to segments at ``pose`` (Section 4, step 1).

    The model's meshes are rasterised into every camera at ``config.render_scale``; for up
    to ``config.pixels_per_segment`` pixels of each segment's mask (a fixed-seed random
    sample) the visible 3-D point is interpolated in its triangle and expressed in the
    segment's frame, and reprojected with the full-size camera.

    Returns
    -------
    registrations : list of CameraRegistration, one per camera
    masks : list of (h, w) bool arrays, the model's mask in each camera at render scale
    """
    rendered = render_model(model, rig, pose, config)
    return registrations(rendered, rig, config, seed=seed), rendered.masks


class RenderedModel:
    """The model's meshes rasterised into every camera at one pose (:func:`render_model`):
    enough for its masks (a confidence) now and the pixel registration
    (:func:`registrations`) later, only if it is needed."""

    def __init__(self, mesh, T, rasters):
        self.mesh, self.T, self.rasters = mesh, T, rasters

    @property
    def masks(self) -> list[np.ndarray]:
        """(h, w) bool, the model's mask in each camera at render scale."""
        return [r.label >= 0 for r in self.rasters]


def render_model(model: BodyModel, rig, pose: Pose, config: "TrackingConfig" = None) -> RenderedModel:
    """The first half of :func:`register_pixels`: the meshes at ``pose`` rasterised into
    every camera at ``config.render_scale``."""
    cfg = config or TrackingConfig()
    mesh = model.mesh(pose, cfg.mesh_around, cfg.mesh_along)
    T = model.forward_kinematics(pose)
    rasters = []
    for cam in rig:
        cs = cam.scaled(cfg.render_scale) if cfg.render_scale != 1.0 else cam
        rasters.append(rasterize(cs, mesh.vertices, mesh.faces, mesh.face_segment))
    return RenderedModel(mesh, T, rasters)


def registrations(rendered: RenderedModel, rig, config: "TrackingConfig" = None, *,
                  seed: int = 0) -> list[CameraRegistration]:
    """The second half of :func:`register_pixels`: the registered pixels of a
    :func:`render_model` (the same as ``register_pixels(..., seed=seed)[0]``)."""
    cfg = config or TrackingConfig()
    mesh, T = rendered.mesh, rendered.T
    rng = np.random.default_rng(seed)
    regs = []
    K = cfg.pixels_per_segment
    for cam, r in zip(rig, rendered.rasters):
        L = r.label
        rows, cols = np.nonzero(L >= 0)
        if rows.size == 0:
            regs.append(CameraRegistration(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 2)),
                                           np.zeros(0, bool)))
            continue
        seg = L[rows, cols].astype(np.int64)
        perm = rng.permutation(rows.size)
        order = perm[np.argsort(seg[perm], kind="stable")]
        s_sorted = seg[order]
        first = np.searchsorted(s_sorted, s_sorted, side="left")
        pick = order[(np.arange(order.size) - first) < K]
        rows, cols, seg = rows[pick], cols[pick], seg[pick]
        tri = mesh.faces[r.face[rows, cols]]
        b = r.bary[rows, cols].astype(np.float64)
        V = mesh.vertices
        X = b[:, 0:1] * V[tri[:, 0]] + b[:, 1:2] * V[tri[:, 1]] + b[:, 2:3] * V[tri[:, 2]]
        local = np.einsum("nji,nj->ni", T[seg, :3, :3], X - T[seg, :3, 3])
        interior = _interior(L)[rows, cols]
        regs.append(CameraRegistration(seg, local, cam.project(X), interior))
    return regs


def model_masks(model: BodyModel, rig, pose: Pose, config: "TrackingConfig" = None) -> list[np.ndarray]:
    """The model's silhouette in every camera at ``config.render_scale`` (bool arrays);
    :func:`register_pixels`' masks without registering any pixel."""
    return render_model(model, rig, pose, config).masks


def _small_mask(mask: np.ndarray, shape) -> np.ndarray:
    import cv2

    h, w = shape
    return cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) > 0.5


def pose_confidence(model_masks_c, masks_c, projector=None, posed=None, samples=None) -> float:
    """How well the pose explains the silhouettes, in [0, 1] (0 without a usable mask).

    The smaller of (a) the mean IoU of model and silhouette over the cameras with a usable
    mask and (b) the worst segment's fraction of surface points that project inside the
    silhouettes (within a pixel), so that one limb out of place shows even though it
    hardly changes the IoU.
    """
    import cv2

    ious, usable = [], []
    for c, (mm, sm) in enumerate(zip(model_masks_c, masks_c)):
        if sm is None:
            continue
        usable.append(c)
        s = _small_mask(sm, mm.shape)
        union = np.count_nonzero(mm | s)
        ious.append(np.count_nonzero(mm & s) / union if union else 0.0)
    if not ious:
        return 0.0
    conf = float(np.mean(ious))
    if projector is not None and posed is not None and samples is not None:
        X = posed.world(samples.segment, samples.local)
        uv, z = projector.project_all(X)
        inside = np.zeros((len(usable), len(X)))
        k3 = np.ones((3, 3), np.uint8)
        for k, c in enumerate(usable):
            m = cv2.dilate(masks_c[c].astype(np.uint8), k3)
            h, w = m.shape
            ij = np.rint(uv[c]).astype(np.int64)
            ok = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h) & (z[c] > 0)
            inside[k, ok] = m[ij[ok, 1], ij[ok, 0]]
        frac = np.bincount(samples.segment, inside.mean(axis=0), minlength=len(SEGMENTS)) \
            / np.maximum(np.bincount(samples.segment, minlength=len(SEGMENTS)), 1)
        conf = min(conf, float(frac.min()))
    return conf


def pose_offset(ref: Pose, pose: Pose) -> np.ndarray:
    """The increments (54,) that move ``ref`` to ``pose``."""
    d = np.empty(N_PARAMS)
    d[:3] = pose.root_translation - ref.root_translation
    d[3:N_ROT_END] = (Rotation.from_rotvec(np.array(ref.rotations)).inv()
                      * Rotation.from_rotvec(np.array(pose.rotations))).as_rotvec().reshape(-1)
    d[N_ROT_END:] = (pose.shoulder_shift - ref.shoulder_shift).reshape(-1)
    return d


def solve_pose(model: BodyModel, pose: Pose, terms, ref: Pose, cfg: TrackingConfig, iterations: int) -> Pose:
    """Robust Gauss-Newton (Levenberg-Marquardt damped) on the terms' residuals plus the
    motion prior towards ``ref`` and the shoulder girdle's prior towards its rest.

    The shoulder shifts are free only with ``cfg.shoulder_girdle``; their prior is a
    Gaussian about the rest (zero shift) of ``cfg.shoulder_shift_lateral_sd_m``,
    ``cfg.shoulder_shift_forward_sd_m`` and ``cfg.shoulder_shift_sd_m`` along the
    trunk's x, y and z, and the motion prior holds them like the root translation."""
    pw = np.full(N_PARAMS, cfg.prior_weight)
    pw[:3] = cfg.prior_weight * 10.0  # per 0.1 m
    pw[N_ROT_END:] = cfg.prior_weight * 10.0
    pw2 = pw ** 2
    girdle = bool(cfg.shoulder_girdle)
    P = N_PARAMS if girdle else N_ROT_END           # without a girdle the shifts stay put
    sd = np.tile([cfg.shoulder_shift_lateral_sd_m, cfg.shoulder_shift_forward_sd_m, cfg.shoulder_shift_sd_m], 2)
    rest_w2 = 1.0 / sd ** 2
    for _ in range(iterations):
        posed = PosedModel.of(model, pose, P)
        H = np.zeros((P, P))
        g = np.zeros(P)
        for t in terms:
            r, J = t.residuals(posed)
            if r.size == 0:
                continue
            if J.shape[1] != P:              # a term that writes all N_PARAMS columns itself
                J = np.ascontiguousarray(J[:, :P])
            a = np.abs(r)
            w = np.where(a <= t.huber, 1.0, t.huber / np.maximum(a, 1e-12))
            Jw = J * w[:, None]
            H += J.T @ Jw
            g += Jw.T @ r
        off = pose_offset(ref, pose)[:P]
        H[np.diag_indices(P)] += pw2[:P] + 1e-6 + 1e-3 * np.diag(H)
        g += pw2[:P] * off
        if girdle:                                   # the girdle's prior towards its rest
            sh = np.arange(N_ROT_END, N_PARAMS)
            H[sh, sh] += rest_w2
            g[N_ROT_END:] += rest_w2 * pose.shoulder_shift.reshape(-1)
        try:
            delta = np.zeros(N_PARAMS)
            delta[:P] = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        # trust region: at most 0.25 rad per rotation and 0.1 m of translation per iteration
        rot = delta[3:N_ROT_END].reshape(-1, 3)
        n = np.linalg.norm(rot, axis=1, keepdims=True)
        delta[3:N_ROT_END] = (rot * np.minimum(1.0, 0.25 / np.maximum(n, 1e-12))).reshape(-1)
        nt = np.linalg.norm(delta[:3])
        if nt > 0.1:
            delta[:3] *= 0.1 / nt
        pose = apply_increment(pose, delta)
        if np.max(np.abs(delta)) < 1e-4:
            break
    return pose
