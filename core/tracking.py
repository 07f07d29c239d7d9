"""Tracking the pose frame to frame with motion and spatial cues (paper Section 4, Fig. 8).

For each step t -> t+1 (:class:`Tracker.step`):

1. **register** pixels to body segments at t: the model's meshes at the pose of t are
   rasterised into every camera (:func:`register_pixels`, at ``render_scale``), which gives
   per-pixel segment labels and, by interpolation inside each triangle, the 3-D point seen
   at each pixel; a sample of each segment's pixels is kept, in the segment's own frame;
2. **predict** the pose at t+1 from the motion cues (``stage = "predict"``, by default the
   pixel displacement of every segment mask in every camera,
   :mod:`~mocap.core.cues.displacement`): Gauss-Newton on the linearised projection of
   the articulated model, the Kalman-like prediction, started from (and with its prior
   towards) the pose at t moved on by the last step's motion (``velocity_prior``);
3. **correct** the prediction with the spatial cues at t+1 (``stage = "correct"``: the
   silhouette distance and coverage, :mod:`~mocap.core.cues.silhouette`, and optionally
   each segment's motion residue, :mod:`~mocap.core.cues.motion_residue`, off by default
   because it made the synthetic benchmark worse), i.e. minimise the per-segment,
   per-camera energy; a weak motion prior keeps directions that no cue sees (a hand's
   twist) at the prediction;
4. score the result: the **confidence** is the smaller of the mean IoU between the model
   rendered at the new pose and the silhouettes and the worst segment's fraction of
   surface points inside them (0 when no camera has a usable mask); below
   ``min_confidence`` the tracker tries to **re-initialise** from the bottom-up stages
   (skeleton -> :func:`mocap.core.acquisition.fit_pose_to_joints` -> silhouette
   refinement), failing that from a heading search of the standing model at the visual
   hull's centre (:meth:`Tracker.search`), and keeps whichever pose explains the
   silhouettes better.

The first pose comes from the same two sources (the paper set it by hand): :func:`track`
tries them on the first frames until one fits, and tracks the frames before it backwards.
Each frame gets a status: ``"tracked"``, ``"reinitialised"``, ``"uncertain"`` (confidence
below ``min_confidence`` but at least ``min_pose_confidence``, nothing better found: the
pose is kept and tracking goes on from it; real footage with poor silhouettes) or
``"failed"`` (lower still).  Priors: a weak motion prior (``prior_weight``: the
correction stays near the prediction in directions no cue sees, such as a hand's twist);
no joint limits (the paper, Section 5.3, found restricting joints fragile).  Every frame
each limb is also tried where the visual hull's part that the rest of the model leaves
unexplained is (:mod:`~mocap.core.limb_search`, ``hull_limb_search``): the way back for
a limb that the flow lost or that started folded into the trunk's silhouette.

Entry points: :func:`track` (a prepared take -> :class:`TrackResult`), :func:`track_iter`
(the same as a generator, one :class:`StepResult` per frame), :func:`track_take` (a take
folder -> ``joints.csv``, ``poses.json``, ``joints.trc`` and a ``report/``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from .body_model import SEGMENTS, BodyModel, Pose
from .cues import (N_PARAMS, CameraRegistration, FrameData, PosedModel, RigProjector, SurfaceSamples,
                   apply_increment, available_cues, make_cue)
from .eigenspace import blas_limit
from .errors import ConfigError, MocapError
from .poses_io import PoseSequence
from .render import rasterize, vertex_normals

__all__ = ["TrackingConfig", "TrackingError", "StepResult", "TrackResult", "Tracker",
           "register_pixels", "surface_samples", "model_masks", "track_iter", "track",
           "track_take", "STATUSES"]

STATUSES = ("tracked", "reinitialised", "uncertain", "failed")


class TrackingError(MocapError):
    """Tracking cannot start or continue (no first pose, bad input)."""


@dataclass(frozen=True)
class TrackingConfig:
    """[tracking]: the tracker (paper Section 4)."""

    #: cues to use, by name (core.cues registry): "displacement" predicts, "silhouette" and
    #: "motion_residue" correct (the residue is off by default: on the synthetic
    #: benchmark takes it made the joints 1.4-1.7 mm worse, see benchmarks/bench_tracking.py)
    cues: tuple[str, ...] = ("displacement", "silhouette")
    #: the tracker works on the images resized by this factor (flow, silhouettes, residue)
    work_scale: float = 0.5
    #: render the model at this fraction of the working size to register pixels
    render_scale: float = 1.0
    #: mesh resolution of each segment for rendering and silhouette samples
    mesh_around: int = 16
    mesh_along: int = 10
    #: registered pixels kept per segment per camera
    pixels_per_segment: int = 25
    #: DIS optical-flow preset: "ultrafast", "fast" or "medium"
    flow_preset: str = "ultrafast"
    #: finest pyramid level of the flow (0 = full working size; -1 = the preset's own)
    flow_finest_scale: int = 1
    #: flow is computed in the body's bounding box widened by this, working pixels
    flow_margin_px: float = 24.0
    #: pixels whose flow is farther than this from their segment's affine model are dropped
    flow_outlier_px: float = 1.5
    #: masks with fewer interior pixels use their affine model instead of the raw flow
    flow_min_pixels: int = 12
    #: noise of a displacement, pixels
    flow_sigma_px: float = 1.0
    #: Gaussian smoothing of the grey images for the motion residue, pixels
    smooth_sigma_px: float = 1.0
    #: noise of the motion residue, grey levels
    residue_sigma: float = 6.0
    #: surface points tested against each silhouette, and outline points per camera
    silhouette_points: int = 200
    outline_points: int = 100
    #: noise of the silhouette distances, pixels
    silhouette_sigma_px: float = 1.0
    #: weight of outline coverage relative to the inside term
    coverage_weight: float = 1.0
    #: outline points are matched to the model's rim again every this many iterations
    rematch_every: int = 2
    #: outline points farther than this from the model's rim are not matched, pixels
    coverage_max_px: float = 30.0
    #: rim points: |cos| between surface normal and camera ray below this
    rim_cos: float = 0.3
    #: Huber threshold of every cue, in its noise units
    huber: float = 3.0
    #: Gauss-Newton iterations of the prediction and of the correction
    predict_iterations: int = 3
    #: the prediction starts from (and its prior is towards) the pose at t moved on by
    #: this fraction of the last step's motion (a constant-velocity motion model that
    #: does not lag a fast limb or a turn); 0 = from the pose at t (the default: see
    #: mocap.toml for what 1 measured)
    velocity_prior: float = 0.0
    correct_iterations: int = 3
    #: motion prior: whitened residual per radian (and per 0.1 m) of departure from the
    #: prediction (correction) or from the pose at t (prediction)
    prior_weight: float = 3.0
    #: below this confidence (mean silhouette IoU) a frame is re-initialised or failed
    min_confidence: float = 0.7
    #: try the bottom-up stages when the confidence drops
    reinitialise: bool = True
    #: when the bottom-up stages give no pose: search headings of the standing model at
    #: the visual hull's centre, fitted to the silhouettes (0 = never)
    search_headings: int = 8
    #: Gauss-Newton iterations per heading of that search
    search_iterations: int = 25
    #: frames between two such searches while the track stays lost
    search_every: int = 10
    #: the search's best heading faces the way the face is seen (core.facing): where the
    #: head's skin, camera by camera, says the body is the other way round (correlation
    #: below -face_min_r) the best heading facing the other way wins if its cue agrees
    face_cue: bool = True
    #: how decisive that cue must be (a correlation over the cameras, 0..1)
    face_min_r: float = 0.4
    #: while the poses are "uncertain" (below min_confidence, above min_pose_confidence),
    #: frames between two re-initialisation attempts after one that found nothing (on
    #: real footage every frame is uncertain and bottom-up keeps failing: half the time)
    reinit_every: int = 10
    #: in a frame below min_confidence, try each upper arm and thigh turned by this many
    #: degrees (forwards, backwards, out, in), refined, and keep what explains the
    #: silhouettes better (a limb the local correction cannot reach: an arm raised fast);
    #: 0 = off
    limb_search_deg: float = 0.0
    #: Gauss-Newton iterations per such limb candidate (and per hull limb hypothesis)
    limb_search_iterations: int = 2
    #: every frame, move each limb to where the visual hull's part that the rest of the
    #: model does not explain is (core.limb_search), refined, kept where it explains the
    #: silhouettes better; directions tried per bone; the margin (m) by which the other
    #: segments explain hull voxels; the least gain of explained voxels that is refined,
    #: as a fraction of the limb's (upper and lower segment) volume
    hull_limb_search: bool = True
    hull_limb_directions: int = 200
    hull_limb_margin_m: float = 0.03
    hull_limb_min_gain: float = 0.25
    #: a camera's mask with fewer foreground pixels than this is unusable this frame
    min_mask_pixels: int = 150
    #: a pose below min_confidence but with at least this confidence is "uncertain"
    #: (kept, and a first pose starts the track; re-initialisation keeps being tried),
    #: lower is "failed"; real footage with poor silhouettes; 1.0 = never "uncertain"
    min_pose_confidence: float = 0.3
    #: track(): carve every frame's hull, pick the subject (core.subject.select_subject,
    #: chained frame to frame) and cut the masks to it (core.subject.subject_masks: false
    #: foreground and other persons out); frames where another person touches the subject
    #: get the flag "touching" in poses.json
    subject_masks: bool = True
    #: track(): when the track only holds (``steady_frames`` frames in a row at
    #: min_confidence or more) after a poorer start, or after a re-initialisation, the
    #: start is tracked again backwards from there, and its frames take those poses unless
    #: their mean confidence is more than 0.01 lower (a wrong first pose, e.g. the body
    #: turned the wrong way round, that a re-initialisation corrected later); 0 = off
    steady_frames: int = 8

    def __post_init__(self):
        known = available_cues()
        bad = [c for c in self.cues if c not in known]
        if bad:
            raise ConfigError(f"[tracking] cues: unknown cue(s) {', '.join(bad)}; "
                              f"registered cues: {', '.join(known)}")
        if not self.cues:
            raise ConfigError("[tracking] cues: choose at least one cue")
        if not 0.1 <= self.render_scale <= 1.0:
            raise ConfigError(f"[tracking] render_scale must be in [0.1, 1], got {self.render_scale}")
        if not 0 <= self.face_min_r <= 1:
            raise ConfigError(f"[tracking] face_min_r must be in [0, 1], got {self.face_min_r}")
        if not 0.1 <= self.work_scale <= 1.0:
            raise ConfigError(f"[tracking] work_scale must be in [0.1, 1], got {self.work_scale}")
        if self.flow_preset not in ("ultrafast", "fast", "medium"):
            raise ConfigError(f"[tracking] flow_preset must be ultrafast, fast or medium, got {self.flow_preset!r}")
        for k in ("mesh_around", "mesh_along", "pixels_per_segment", "silhouette_points", "outline_points"):
            if getattr(self, k) < 3:
                raise ConfigError(f"[tracking] {k} must be >= 3, got {getattr(self, k)}")
        for k in ("flow_sigma_px", "residue_sigma", "silhouette_sigma_px", "huber", "smooth_sigma_px",
                  "flow_outlier_px"):
            if not getattr(self, k) > 0:
                raise ConfigError(f"[tracking] {k} must be > 0, got {getattr(self, k)}")
        if self.predict_iterations < 0 or self.correct_iterations < 0:
            raise ConfigError("[tracking] iteration counts must be >= 0")
        if self.prior_weight < 0 or self.coverage_weight < 0:
            raise ConfigError("[tracking] weights must be >= 0")
        if not 0 <= self.min_confidence <= 1:
            raise ConfigError(f"[tracking] min_confidence must be in [0, 1], got {self.min_confidence}")
        if not 0 <= self.velocity_prior <= 1.5:
            raise ConfigError(f"[tracking] velocity_prior must be in [0, 1.5], got {self.velocity_prior}")
        if self.steady_frames < 0:
            raise ConfigError(f"[tracking] steady_frames must be >= 0 (0 = off), got {self.steady_frames}")

    def stages(self) -> dict[str, list[str]]:
        known = available_cues()
        return {s: [c for c in self.cues if known[c] == s] for s in ("predict", "correct")}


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
    cfg = config or TrackingConfig()
    mesh = model.mesh(pose, cfg.mesh_around, cfg.mesh_along)
    T = model.forward_kinematics(pose)
    rng = np.random.default_rng(seed)
    regs, masks = [], []
    K = cfg.pixels_per_segment
    for cam in rig:
        cs = cam.scaled(cfg.render_scale) if cfg.render_scale != 1.0 else cam
        r = rasterize(cs, mesh.vertices, mesh.faces, mesh.face_segment)
        L = r.label
        masks.append(L >= 0)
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
    return regs, masks


def model_masks(model: BodyModel, rig, pose: Pose, config: "TrackingConfig" = None) -> list[np.ndarray]:
    """The model's silhouette in every camera at ``config.render_scale`` (bool arrays)."""
    return register_pixels(model, rig, pose, config)[1]


def _small_mask(mask: np.ndarray, shape) -> np.ndarray:
    import cv2

    h, w = shape
    return cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) > 0.5


def _confidence(model_masks_c, masks_c, projector=None, posed=None, samples=None) -> float:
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


def _offset(ref: Pose, pose: Pose) -> np.ndarray:
    """The increments (48,) that move ``ref`` to ``pose``."""
    d = np.empty(N_PARAMS)
    d[:3] = pose.root_translation - ref.root_translation
    d[3:] = (Rotation.from_rotvec(np.array(ref.rotations)).inv() * Rotation.from_rotvec(np.array(pose.rotations))).as_rotvec().reshape(-1)
    return d


def _solve(model: BodyModel, pose: Pose, terms, ref: Pose, cfg: TrackingConfig, iterations: int) -> Pose:
    """Robust Gauss-Newton (Levenberg-Marquardt damped) on the terms' residuals plus the
    motion prior towards ``ref``."""
    pw = np.full(N_PARAMS, cfg.prior_weight)
    pw[:3] = cfg.prior_weight * 10.0  # per 0.1 m
    pw2 = pw ** 2
    for _ in range(iterations):
        posed = PosedModel.of(model, pose)
        H = np.zeros((N_PARAMS, N_PARAMS))
        g = np.zeros(N_PARAMS)
        for t in terms:
            r, J = t.residuals(posed)
            if r.size == 0:
                continue
            a = np.abs(r)
            w = np.where(a <= t.huber, 1.0, t.huber / np.maximum(a, 1e-12))
            Jw = J * w[:, None]
            H += J.T @ Jw
            g += Jw.T @ r
        off = _offset(ref, pose)
        H[np.diag_indices(N_PARAMS)] += pw2 + 1e-6 + 1e-3 * np.diag(H)
        g += pw2 * off
        try:
            delta = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        # trust region: at most 0.25 rad per rotation and 0.1 m of translation per iteration
        rot = delta[3:].reshape(-1, 3)
        n = np.linalg.norm(rot, axis=1, keepdims=True)
        delta[3:] = (rot * np.minimum(1.0, 0.25 / np.maximum(n, 1e-12))).reshape(-1)
        nt = np.linalg.norm(delta[:3])
        if nt > 0.1:
            delta[:3] *= 0.1 / nt
        pose = apply_increment(pose, delta)
        if np.max(np.abs(delta)) < 1e-4:
            break
    return pose


# ------------------------------------------------------------------------ the tracker
@dataclass(frozen=True, eq=False)
class StepResult:
    """One tracked frame.

    Attributes
    ----------
    frame : int
    pose : Pose
    joints : (15, 3) array, world metres (NaN before the first pose)
    confidence : float in [0, 1]
    status : str, one of :data:`STATUSES`
    predicted : Pose or None, the prediction before correction
    seconds : dict, time per part of the step
    """

    frame: int
    pose: Pose
    joints: np.ndarray
    confidence: float
    status: str
    predicted: Pose | None = None
    seconds: dict = field(default_factory=dict)


def _gray(images):
    import cv2

    return [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) if im.ndim == 3 else np.asarray(im, np.uint8) for im in images]


def _smooth(gray, sigma):
    import cv2

    return [cv2.GaussianBlur(g.astype(np.float32), (0, 0), sigma) for g in gray]


class Tracker:
    """Frame-to-frame tracker of one take (holds the state between steps).

    Parameters
    ----------
    model : BodyModel
    rig : Rig
        Cameras at the size of the images passed to :meth:`start` / :meth:`step`.
    config : TrackingConfig
    """

    def __init__(self, model: BodyModel, rig, config: TrackingConfig = TrackingConfig()):
        self.model = model
        self.config = config
        self.scale = config.work_scale
        self.rig = rig if self.scale == 1.0 else rig.replace_cameras([c.scaled(self.scale) for c in rig])
        self.projector = RigProjector(self.rig)
        st = config.stages()
        self.predict_cues = [make_cue(n, config) for n in st["predict"]]
        self.correct_cues = [make_cue(n, config) for n in st["correct"]]
        self.samples = surface_samples(model, config.mesh_around, config.mesh_along)
        self.pose: Pose | None = None
        self._gray = self._smooth = self._reg = None
        self._last_search = -10 ** 9
        self._last_failed_reinit = -10 ** 9   # frame of the last re-initialisation that found nothing
        self._reinit_misses = 0               # such attempts in a row
        self._velocity = None                 # (48,) increments of the last step's motion
        self.last_frame: FrameData | None = None

    # -- inputs
    def _images(self, images):
        """Grey images at the working scale."""
        import cv2

        g = _gray(images)
        if self.scale == 1.0:
            return g
        return [cv2.resize(im, cam.size, interpolation=cv2.INTER_AREA) for im, cam in zip(g, self.rig)]

    def _usable(self, masks):
        """Masks at the working scale; None where a mask is missing or degenerate."""
        import cv2

        out = []
        for m, cam in zip(masks, self.rig):
            if m is None:
                out.append(None)
                continue
            m = np.asarray(m, dtype=bool)
            n = np.count_nonzero(m)
            if not self.config.min_mask_pixels <= n <= 0.6 * m.size:
                out.append(None)
                continue
            if self.scale != 1.0:
                m = cv2.resize(m.astype(np.uint8) * 255, cam.size, interpolation=cv2.INTER_AREA) > 127
            out.append(m)
        return out

    def _frame_data(self, frame, gray, smooth, masks, pose_prev):
        return FrameData(self.rig, self.model, self.config, pose_prev, self._gray, gray, self._smooth,
                         smooth, masks, self._reg, self.samples, frame, self.projector)

    def refine(self, pose: Pose, images, masks, *, frame: int = 0, iterations: int | None = None) -> tuple[Pose, float]:
        """Fit ``pose`` to one frame's silhouettes alone (no motion): for a first pose or
        a re-initialisation.  Returns (pose, confidence)."""
        masks = self._usable(masks)
        from .cues.silhouette import SilhouetteCue

        fd = FrameData(self.rig, self.model, self.config, pose, None, self._images(images), None, None, masks,
                       None, self.samples, frame, self.projector)
        term = SilhouetteCue(self.config).prepare(fd)
        if term is not None:
            n = iterations if iterations is not None else 3 * max(self.config.correct_iterations, 1)
            pose = _solve(self.model, pose, [term], pose, self.config, n)
        _, mm = register_pixels(self.model, self.rig, pose, self.config)
        return pose, _confidence(mm, masks, self.projector, PosedModel.of(self.model, pose), self.samples)

    def search(self, images, masks, voxels, *, frame: int = 0) -> tuple[Pose | None, float]:
        """A first pose without the bottom-up stages: the standing model at the centre of
        the visual hull (``voxels``), turned to ``search_headings`` headings, each fitted to
        the silhouettes; the best fit (highest confidence) wins.  Returns (pose, confidence),
        (None, 0) without voxels."""
        cfg = self.config
        if voxels is None or getattr(voxels, "count", 0) == 0 or cfg.search_headings <= 0:
            return None, 0.0
        xy = np.asarray(voxels.centres)[:, :2].mean(axis=0)
        found = []
        for k in range(cfg.search_headings):
            start = self.model.standing_pose(xy, heading_rad=2 * np.pi * k / cfg.search_headings)
            found.append(self.refine(start, images, masks, frame=frame, iterations=cfg.search_iterations))
        best = max(found, key=lambda pc: pc[1])
        if cfg.face_cue:
            best = self._facing_the_face(best, found, images, masks)
        return best

    def _facing_the_face(self, best, found, images, masks):
        """``best``, or the most confident candidate turned the other way round when the
        face (core.facing) says ``best`` faces backwards and that one the right way: the
        silhouettes cannot tell a body from its front/back mirror image."""
        from .facing import face_score, front_of_joints
        from .joints_io import JOINTS

        head = JOINTS.index("head")

        def head_and_front(pose):
            J = self.model.joints(pose)
            return J[head], front_of_joints(J)

        h_best, f_best = head_and_front(best[0])
        if not face_score(self.rig, images, masks, h_best, f_best) < -self.config.face_min_r:
            return best
        for pose, conf in sorted(found, key=lambda pc: -pc[1]):
            h, f = head_and_front(pose)
            # only the other way round is scored (the skin windows are the costly part)
            if f @ f_best < 0 and face_score(self.rig, images, masks, h, f) > self.config.face_min_r:
                return pose, conf
        return best

    def start(self, pose: Pose, images, *, frame: int = 0) -> None:
        """Set the pose of the first frame (and its images)."""
        self.pose = pose
        self._velocity = None
        self._gray = self._images(images)
        self._smooth = _smooth(self._gray, self.config.smooth_sigma_px)
        self._reg, _ = register_pixels(self.model, self.rig, pose, self.config, seed=frame)

    def step(self, images, masks, *, frame: int = 0, bottom_up: Callable[[], object] | None = None,
             hull: Callable[[], object] | None = None) -> StepResult:
        """Track from the previous frame to this one (``images`` BGR, ``masks`` bool).

        ``bottom_up`` (optional) returns this frame's BottomUpResult on demand, for a
        re-initialisation when the confidence drops; ``hull`` its visual hull, for the
        heading search (:meth:`search`) when the bottom-up stages fail too.
        """
        if self.pose is None:
            raise TrackingError("Tracker.step before Tracker.start: give the tracker a first pose")
        cfg = self.config
        sec = {}
        t0 = time.perf_counter()
        gray = self._images(images)
        smooth = _smooth(gray, cfg.smooth_sigma_px)
        masks = self._usable(masks)
        prev = self.pose
        fd = self._frame_data(frame, gray, smooth, masks, prev)
        t1 = time.perf_counter()
        sec["images"] = t1 - t0
        terms = [t for t in (c.prepare(fd) for c in self.predict_cues) if t is not None]
        t2 = time.perf_counter()
        sec["prepare_predict"] = t2 - t1
        ref = prev
        if self._velocity is not None and cfg.velocity_prior > 0:
            ref = apply_increment(prev, cfg.velocity_prior * self._velocity)
        pred = _solve(self.model, ref, terms, ref, cfg, cfg.predict_iterations) if terms else ref
        t3 = time.perf_counter()
        sec["predict"] = t3 - t2
        terms = [t for t in (c.prepare(fd) for c in self.correct_cues) if t is not None]
        t4 = time.perf_counter()
        sec["prepare_correct"] = t4 - t3
        pose = _solve(self.model, pred, terms, pred, cfg, cfg.correct_iterations) if terms else pred
        t5 = time.perf_counter()
        sec["correct"] = t5 - t4
        reg, mm = register_pixels(self.model, self.rig, pose, cfg, seed=frame)
        conf = _confidence(mm, masks, self.projector, PosedModel.of(self.model, pose), self.samples)
        t6 = time.perf_counter()
        sec["render"] = t6 - t5
        if conf < cfg.min_confidence and cfg.limb_search_deg > 0 and terms:
            from .limb_search import turn_limbs

            pose, conf, reg, mm = turn_limbs(self, pose, conf, reg, mm, terms, masks, frame)
            sec["limb_search"] = time.perf_counter() - t6
            t6 = time.perf_counter()
        jumped = np.zeros(0, dtype=np.int64)
        if cfg.hull_limb_search and terms and hull is not None:
            from .limb_search import improve_limbs

            searched = pose
            pose, conf, reg, mm = improve_limbs(self, pose, conf, reg, mm, terms, masks, frame, hull(), base=pred,
                                                iterations=cfg.correct_iterations)
            jumped = np.flatnonzero(np.any(np.asarray(pose.rotations) != np.asarray(searched.rotations), axis=1))
            sec["hull_limb_search"] = time.perf_counter() - t6
            t6 = time.perf_counter()
        status = "tracked"
        if conf < cfg.min_confidence:
            status = "uncertain" if conf >= cfg.min_pose_confidence else "failed"
            # an "uncertain" pose (real footage whose silhouettes cannot be matched better)
            # tries the bottom-up stages again only reinit_every frames after an attempt
            # that found nothing, twice and four times that after two and three such
            # attempts since the last that found something; a "failed" one every frame
            wait = cfg.reinit_every * 2 ** min(max(self._reinit_misses - 1, 0), 2)
            backoff = status == "uncertain" and abs(frame - self._last_failed_reinit) < wait
            if cfg.reinitialise and not backoff:
                cand = self._reinitialise(pose, images, masks, bottom_up, frame) if bottom_up else None
                if (cand is None or cand[1] < cfg.min_confidence) and hull is not None \
                        and frame - self._last_search >= cfg.search_every:
                    self._last_search = frame
                    try:
                        found = self.search(images, masks, hull(), frame=frame)
                    except MocapError:
                        found = (None, 0.0)
                    if found[0] is not None and (cand is None or found[1] > cand[1]):
                        cand = found
                if cand is not None and cand[1] > conf and cand[1] >= cfg.min_confidence:
                    pose, conf = cand
                    reg, mm = register_pixels(self.model, self.rig, pose, cfg, seed=frame)
                    status = "reinitialised"
                    self._reinit_misses = 0
                else:
                    self._last_failed_reinit = frame
                    self._reinit_misses += 1
            sec["reinitialise"] = time.perf_counter() - t6
        # the motion of this step, for the next prediction (not across a jump)
        self._velocity = None if status == "reinitialised" else _offset(prev, pose)
        if self._velocity is not None and jumped.size:
            self._velocity.reshape(-1)[(3 + 3 * jumped[:, None] + np.arange(3)).reshape(-1)] = 0.0
        self.last_frame = fd
        self.pose = pose
        self._gray, self._smooth, self._reg = gray, smooth, reg
        sec["total"] = time.perf_counter() - t0
        return StepResult(frame, pose, self.model.joints(pose), conf, status, pred, sec)

    def _reinitialise(self, pose, images, masks, bottom_up, frame):
        try:
            bu = bottom_up()
        except MocapError:
            return None
        if bu is None or not getattr(bu, "ok", False):
            return None
        start = initial_pose_from_joints(self.model, bu.joints, initial=pose)
        return self.refine(start, images, masks, frame=frame)


def initial_pose_from_joints(model: BodyModel, joints_j3, *, initial: Pose | None = None) -> Pose:
    """A pose whose joint centres fit ``joints_j3`` (15, 3) (acquisition's skeleton fit)."""
    from .acquisition import fit_pose_to_joints

    pose, _rms = fit_pose_to_joints(model, np.asarray(joints_j3, dtype=np.float64), initial=initial)
    return pose


# ------------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class TrackResult:
    """A tracked take.

    Attributes
    ----------
    poses : PoseSequence (with per-frame confidence and status)
    joints : (F, 15, 3) array, world metres (NaN for frames before the first pose)
    confidence : (F,) array in [0, 1]
    status : tuple of str, one of :data:`STATUSES` per frame
    timings : dict, seconds per part summed over the frames, plus "frames" and "wall"
    """

    poses: PoseSequence
    joints: np.ndarray
    confidence: np.ndarray
    status: tuple
    timings: dict

    @property
    def frames(self) -> np.ndarray:
        return self.poses.frames

    @property
    def fps(self) -> float:
        """Frames per second of the whole run (images read, silhouettes, hull, tracking)."""
        return self.timings.get("frames", 0) / max(self.timings.get("wall", 0.0), 1e-9)

    def summary_dict(self) -> dict:
        """Counts per status, confidence and speed (for summary.json and the CLI)."""
        counts = {k: int(sum(s == k for s in self.status)) for k in STATUSES}
        conf = np.asarray(self.confidence, dtype=float)
        line = (f"{len(self.status)} frames: " + ", ".join(f"{v} {k}" for k, v in counts.items() if v)
                + f"; mean confidence {float(np.nanmean(conf)) if conf.size else 0.0:.2f}, {self.fps:.1f} frames/s")
        return {"frames": len(self.status), "status": counts,
                "confidence_mean": float(np.nanmean(conf)) if conf.size else 0.0,
                "confidence_min": float(np.nanmin(conf)) if conf.size else 0.0,
                "fps": round(self.fps, 2), "line": line}

    def summary(self) -> str:
        return "tracking: " + self.summary_dict()["line"]


@dataclass(frozen=True)
class FrameInput:
    """What :func:`track_iter` needs per frame: BGR images, bool masks (None: unusable),
    and optionally callables returning the frame's BottomUpResult and its visual hull
    (both only computed when the tracker needs a new first pose)."""

    frame: int
    images: list
    masks: list
    bottom_up: Callable[[], object] | None = None
    hull: Callable[[], object] | None = None     # the frame's Voxels, on demand
    flags: tuple = ()                             # e.g. ("touching",), into poses.json


def track_iter(model: BodyModel, rig, frames: Iterable[FrameInput], config: TrackingConfig = TrackingConfig(),
               *, initial_pose: Pose | None = None) -> Iterator[StepResult]:
    """Track a sequence of frames; yields one :class:`StepResult` per frame.

    Without ``initial_pose`` the first pose comes from the bottom-up stages: each frame's
    ``bottom_up()`` is tried until one registers (earlier frames are "failed" with NaN
    joints and confidence 0).
    """
    tracker = Tracker(model, rig, config)
    nan_j = np.full((len(SEGMENTS), 3), np.nan)
    for fi in frames:
        with blas_limit(1):
            res = _track_one(tracker, model, fi, initial_pose, nan_j)
        if res is not None:
            yield res


def _track_one(tracker: Tracker, model: BodyModel, fi: FrameInput, initial_pose, nan_j):
    if tracker.pose is None:
        t0 = time.perf_counter()
        pose = initial_pose
        status = "tracked"
        if pose is None:
            bu = None
            if fi.bottom_up is not None:
                try:
                    bu = fi.bottom_up()
                except MocapError:
                    bu = None
            if bu is not None and getattr(bu, "ok", False):
                pose = initial_pose_from_joints(model, bu.joints)
                pose, conf = tracker.refine(pose, fi.images, fi.masks, frame=fi.frame)
            else:
                conf = 0.0
            if (pose is None or conf < tracker.config.min_confidence) and fi.hull is not None:
                try:
                    found = tracker.search(fi.images, fi.masks, fi.hull(), frame=fi.frame)
                except MocapError:
                    found = (None, 0.0)
                if found[0] is not None and found[1] > conf:
                    pose, conf = found
            cfg = tracker.config
            if pose is not None and conf < cfg.min_confidence and cfg.hull_limb_search and fi.hull is not None:
                from .limb_search import improve_first_pose

                pose, conf = improve_first_pose(tracker, pose, conf, fi.images, fi.masks, fi.hull(), fi.frame)
            need = min(cfg.min_confidence, cfg.min_pose_confidence)
            if pose is None or conf < need:
                return StepResult(fi.frame, model.standing_pose(), nan_j, 0.0, "failed", None,
                                  {"total": time.perf_counter() - t0})
            status = "reinitialised" if conf >= tracker.config.min_confidence else "uncertain"
            tracker.start(pose, fi.images, frame=fi.frame)
            return StepResult(fi.frame, pose, model.joints(pose), conf, status, None,
                              {"total": time.perf_counter() - t0})
        pose, conf = tracker.refine(pose, fi.images, fi.masks, frame=fi.frame)
        tracker.start(pose, fi.images, frame=fi.frame)
        return StepResult(fi.frame, pose, model.joints(pose), conf, status, None,
                          {"total": time.perf_counter() - t0})
    return tracker.step(fi.images, fi.masks, frame=fi.frame, bottom_up=fi.bottom_up, hull=fi.hull)


def collect(steps: list[StepResult], fps: float, wall: float, flags: dict | None = None) -> TrackResult:
    """Pack step results into a :class:`TrackResult` (frames before the first pose take
    the first pose, with confidence 0).  ``flags``: take frame -> tuple of flag names
    (e.g. "touching"), written per frame into poses.json."""
    if not steps:
        raise TrackingError("no frames were tracked")
    first_ok = next((i for i, s in enumerate(steps) if np.all(np.isfinite(s.joints))), None)
    if first_ok is None:
        raise TrackingError("the tracker never found a first pose: the bottom-up stages registered no "
                            "frame; check the silhouettes (mocap run writes them) or pass an initial pose")
    poses = [s.pose if i >= first_ok else steps[first_ok].pose for i, s in enumerate(steps)]
    conf = np.array([s.confidence for s in steps])
    status = tuple(s.status for s in steps)
    fl = None
    if flags is not None:
        fl = tuple(tuple(flags.get(int(s.frame), ())) for s in steps)
    seq = PoseSequence.from_poses(poses, frames=[s.frame for s in steps], fps=fps, confidence=conf,
                                  status=status, flags=fl)
    timings: dict = {}
    for s in steps:
        for k, v in s.seconds.items():
            timings[k] = timings.get(k, 0.0) + v
    timings["frames"] = len(steps)
    timings["wall"] = wall
    return TrackResult(seq, np.stack([s.joints for s in steps]), conf, status, timings)


def track(prep, model: BodyModel, config: TrackingConfig = TrackingConfig(), *, initial_pose: Pose | None = None,
          progress=False, frames=None) -> TrackResult:
    """Track a prepared take (:func:`mocap.core.pipeline.prepare_take`).

    ``progress``: True for a tqdm bar (frames/s), or a callback ``progress(fraction,
    message)`` (as :mod:`mocap.core.run` passes), or False.

    Silhouettes are computed from every frame; the visual hull and the bottom-up stages
    only for the first pose and for re-initialisations.  Without ``initial_pose`` the
    track starts at the first frame the bottom-up stages register, and the frames before
    it are then tracked backwards from there (the tracker is symmetric in time), so they
    get poses too instead of staying "failed".  Likewise a poor start that the track only
    recovers from later (``steady_frames``) is tracked again backwards from where the
    track holds (or from a re-initialisation after which it holds, :func:`restart_points`),
    and kept unless that explains the silhouettes clearly worse.
    """
    from .bottomup import bottom_up as run_bottom_up
    from .pipeline import prefetch_frames
    from .silhouettes import segment_frames

    from .subject import select_subject, subject_masks

    bu_cfg = prep.config.bottom_up
    vol = prep.carver.volume
    centre = 0.5 * (np.asarray(vol.lo[:2]) + np.asarray(vol.hi[:2]))
    frame_list = list(prep.frames if frames is None else frames)
    seconds = {"read": 0.0, "silhouettes": 0.0, "hull": 0.0, "bottom_up": 0.0}

    flags: dict = {}

    def lazy(masks, voxels=None):
        # the visual hull and the bottom-up stages only run when the tracker asks
        cache = {} if voxels is None else {"voxels": voxels}

        def hull():
            if "voxels" not in cache:
                t0 = time.perf_counter()
                vox = prep.carver.carve_frame(masks, allow_empty=True).voxels
                if vox.count:
                    # the subject's part of the hull (as core.pipeline.frame_stages cuts it)
                    vox = select_subject(vox, None, centre_xy=centre).voxels
                cache["voxels"] = vox
                seconds["hull"] += time.perf_counter() - t0
            return cache["voxels"]

        def bu():
            v = hull()
            t1 = time.perf_counter()
            out = (run_bottom_up(v, config=bu_cfg, max_voxels=prep.config.visual_hull.max_voxels)
                   if v.count else None)
            seconds["bottom_up"] += time.perf_counter() - t1
            return out
        return bu, hull

    def inputs(order):
        prev_sel = None
        t0 = time.perf_counter()
        # the next frames decode in a thread while this one is tracked ("read" = waiting)
        for f, imgs in prefetch_frames(prep.take, order, prep.scale):
            t1 = time.perf_counter()
            masks = list(segment_frames(prep.models, imgs).masks)
            seconds["read"] += t1 - t0
            seconds["silhouettes"] += time.perf_counter() - t1
            subject, fl = None, ()
            if config.subject_masks:
                t2 = time.perf_counter()
                full = prep.carver.carve_frame(masks, allow_empty=True).voxels
                if full.count:
                    sel = select_subject(full, prev_sel, centre_xy=centre)
                    prev_sel, subject = sel, sel.voxels
                    fl = ("touching",) if sel.touching else ()
                    masks = subject_masks(prep.rig, masks, full, subject)
                else:
                    subject = full
                seconds["hull"] += time.perf_counter() - t2
            flags.setdefault(int(f), fl)
            yield FrameInput(f, imgs, masks, *lazy(masks, subject), flags=fl)
            t0 = time.perf_counter()

    it = track_iter(model, prep.rig, inputs(frame_list), config, initial_pose=initial_pose)
    bar = None
    report = progress if callable(progress) else None
    if progress and report is None:
        from tqdm import tqdm

        bar = tqdm(total=len(frame_list), desc="tracking", unit="frame")
    steps = []
    t0 = time.perf_counter()
    for s in it:
        steps.append(s)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(conf=f"{s.confidence:.2f}", status=s.status, refresh=False)
        if report is not None:
            fps = len(steps) / max(time.perf_counter() - t0, 1e-9)
            report(len(steps) / max(len(frame_list), 1),
                   f"tracking frame {s.frame}: {s.status}, confidence {s.confidence:.2f}, {fps:.1f} frames/s")
    first = next((i for i, s in enumerate(steps) if np.all(np.isfinite(s.joints))), None)
    if first is not None and first > 0:
        # backwards from the first pose to the start of the take
        back = list(track_iter(model, prep.rig, inputs(frame_list[first::-1]), config,
                               initial_pose=steps[first].pose))
        for k, s in enumerate(back[1:], start=1):
            steps[first - k] = s
            if bar is not None:
                bar.set_postfix(conf=f"{s.confidence:.2f}", status=f"{s.status} (backwards)", refresh=True)
    for k in restart_points(steps, config.min_confidence, config.steady_frames)[:2]:
        # the start tracked again backwards from where the track holds; kept unless it
        # explains the silhouettes clearly worse (it joins the rest of the take without
        # the jump of a re-initialisation)
        back = list(track_iter(model, prep.rig, inputs(frame_list[k::-1]), config,
                               initial_pose=steps[k].pose))[1:]
        if len(back) == k and (np.mean([s.confidence for s in back])
                               >= np.mean([s.confidence for s in steps[:k]]) - 0.01):
            for j, s in enumerate(back, start=1):
                steps[k - j] = s
            if bar is not None:
                bar.set_postfix(conf=f"{steps[0].confidence:.2f}", status="start tracked backwards", refresh=True)
            break
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    res = collect(steps, prep.take.fps, wall, flags if config.subject_masks else None)
    res.timings.update(seconds)
    # frames/s without decoding the image files (which depends on the storage format)
    res.timings["wall_without_read"] = wall - seconds["read"]
    return res


def restart_points(steps, min_confidence: float, run: int) -> list[int]:
    """Where the start of a track is worth tracking again backwards, latest first: the
    step indices ``k > 0`` from which ``run`` steps in a row have a pose with confidence
    >= ``min_confidence``, the steps before having a lower mean confidence, and that are
    either the first such index (the track holds from there after a poorer start) or a
    re-initialisation (status "reinitialised": the tracker replaced its pose, e.g. a body
    turned the wrong way round, and the poses before it may be wrong as well).  Empty
    when ``run`` is 0."""
    if run <= 0:
        return []
    conf = np.array([s.confidence for s in steps], float)
    ok = np.array([bool(np.all(np.isfinite(s.joints))) and s.confidence >= min_confidence for s in steps])
    status = [getattr(s, "status", "") for s in steps]
    holds = [i for i in range(len(steps) - run + 1) if ok[i:i + run].all()]
    out = [i for n, i in enumerate(holds)
           if i > 0 and (n == 0 or status[i] == "reinitialised") and conf[:i].mean() < conf[i:i + run].mean()]
    return out[::-1]


def track_take(take_path, model_path_or_model, out_dir, config=None, *, progress: bool = True,
               initial_pose: Pose | None = None) -> TrackResult:
    """Track a take folder and write ``DIR/joints.csv``, ``DIR/poses.json`` (with
    confidence and status), ``DIR/joints.trc`` and ``DIR/report/`` (atomically: the
    same writer as ``mocap run``, :func:`mocap.core.run.track_to`).

    ``config`` is a whole :class:`~mocap.core.config.Config` (default: mocap.toml); its
    ``[tracking]`` section configures the tracker.
    """
    from .run import track_to

    res, _ = track_to(take_path, model_path_or_model, out_dir, config, progress=progress,
                      initial_pose=initial_pose)
    return res
