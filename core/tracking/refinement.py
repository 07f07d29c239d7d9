"""Refining a body model's girths from the silhouettes of tracked frames.

The paper acquires the model from key frames that bottom-up segmentation registered
(Section 3; :mod:`mocap.core.acquisition`).  With four cameras and no background plates
(the Pose2Sim demo) bottom-up registers too few frames and the take starts from the
average body at the hull's height (:func:`mocap.core.acquisition.stage.fallback_acquisition`).
Its limbs and trunk have the average build's girths, and on a real subject they come out
a good deal thinner (or fatter) than the person's in every view.

The acquisition's voxel-model loop cannot take the tracker's poses in place of the
registration on such footage: a camera that misses part of the body (dark shorts against
a dark chair) carves the hull inside the body, and the loop's rule that the model stays
inside the hull then shrinks the trunk.  The silhouettes themselves measure the girths
more robustly: at points along each limb's and the trunk's axis the tracked model is
rendered (:func:`mocap.core.model.render.rasterize`) and, across the segment's image, the
silhouette's half-width is compared with the rendered model's.  Only sides where nothing
else of the model lies between the axis and the silhouette's edge count (an arm beside
the trunk, a leg behind the other), and each measure says which of the segment's two
radii it sees (x0 and y0 of its cross-section, by the direction across the view).  A
robust least-squares fit per left/right pair of segments gives the scales of x0 and y0.

The first pass tracks every ``track_stride``-th frame with the average body; among the
frames tracked with confidence and not touching another person, up to ``key_frames``
spread over the take are measured; the whole take is then tracked with the refined
model.  Lengths are not changed (the hull's height measured the stature).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.body_model import BodyModel, Pose
from ..errors import ConfigError

__all__ = ["RefinementConfig", "Refinement", "WidthSamples", "choose_key_frames", "silhouette_widths",
           "fit_girth_scales", "refine_girths", "refine_from_track", "scale_girths",
           "reseen_background"]

#: segment groups whose girths are refined (one scale pair per group: the subject's left
#: and right limbs alike); the neck, head, hands and feet keep the average body's (on
#: Demo_SinglePerson adding the head and feet gained 0.003-0.008 IoU at fixed poses, less
#: than the track-to-track spread end to end)
GROUPS: dict[str, tuple[int, ...]] = {
    "trunk": (0,), "upper_arm": (3, 6), "forearm": (4, 7), "thigh": (9, 12), "shank": (10, 13)}


@dataclass(frozen=True)
class RefinementConfig:
    """[refinement]: the average body's girths refined from the silhouettes of tracked
    frames when bottom-up registers too few frames for the acquisition
    (:mod:`mocap.core.tracking.refinement`)."""

    #: refine the default model (the acquisition's fallback) from a first tracking pass
    enabled: bool = True
    #: key frames measured (tracked with confidence, not touching another person, spread
    #: over the take)
    key_frames: int = 20
    #: the first pass tracks every n-th frame of the take
    track_stride: int = 3
    #: the fewest usable key frames; with fewer the average body is kept
    min_key_frames: int = 5
    #: a key frame's tracking confidence must be at least this
    min_confidence: float = 0.4
    #: points measured along each segment's axis (between 20 % and 80 % of its length)
    samples_per_segment: int = 7
    #: a silhouette's edge is searched this many model radii out from the axis, and its
    #: half-width may be at most this many times the model's
    search_factor: float = 2.5
    #: robust fit: scale of the soft-L1 loss, pixels of half-width
    loss_px: float = 2.0
    #: the girth scales stay within [min_scale, max_scale] of the average body's
    min_scale: float = 0.7
    max_scale: float = 1.6
    #: fewest measures per radius of a group for its scale to be fitted (else 1)
    min_measures: int = 30
    #: measure -> fit rounds (the scales change the rendered model)
    rounds: int = 2
    #: where the background was estimated without plates, correct it from the first
    #: pass's frames where the tracked subject is elsewhere (:func:`reseen_background`)
    #: before the girths are measured, then again this many times less one, each time
    #: behind the subject of another pass tracked with the refined model; 0 = off
    background_rounds: int = 2
    #: the tracked model's projection is widened by this many pixels (processing scale)
    #: before a pixel counts as free of the subject
    background_margin_px: int = 8
    #: free frames a pixel needs; the free frames' median must differ from the estimate by
    #: more than background_threshold typical noise sigmas, and their mean absolute
    #: deviation stay below background_max_spread sigmas
    background_min_free: int = 3
    background_threshold: float = 5.0
    background_max_spread: float = 3.0

    def __post_init__(self):
        if self.key_frames < 1 or self.min_key_frames < 1 or self.min_key_frames > self.key_frames:
            raise ConfigError("[refinement] need 1 <= min_key_frames <= key_frames, got "
                              f"{self.min_key_frames} and {self.key_frames}")
        for name in ("track_stride", "samples_per_segment", "rounds", "min_measures"):
            if getattr(self, name) < 1:
                raise ConfigError(f"[refinement] {name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.min_confidence <= 1:
            raise ConfigError(f"[refinement] min_confidence must be in [0, 1], got {self.min_confidence}")
        if not self.search_factor > 1:
            raise ConfigError(f"[refinement] search_factor must be > 1, got {self.search_factor}")
        if not self.loss_px > 0:
            raise ConfigError(f"[refinement] loss_px must be > 0 pixels, got {self.loss_px}")
        if self.background_rounds < 0:
            raise ConfigError(f"[refinement] background_rounds must be >= 0 (0 = off), got {self.background_rounds}")
        if self.background_margin_px < 0 or self.background_min_free < 1:
            raise ConfigError("[refinement] need background_margin_px >= 0 and background_min_free >= 1, got "
                              f"{self.background_margin_px} and {self.background_min_free}")
        if not (self.background_threshold > 0 and self.background_max_spread > 0):
            raise ConfigError("[refinement] background_threshold and background_max_spread must be > 0 sigmas, "
                              f"got {self.background_threshold} and {self.background_max_spread}")
        if not (0 < self.min_scale <= 1 <= self.max_scale and self.min_scale < self.max_scale):
            raise ConfigError("[refinement] need 0 < min_scale <= 1 <= max_scale, min_scale < max_scale, got "
                              f"{self.min_scale} and {self.max_scale} (enabled = false turns the refinement off)")


@dataclass
class WidthSamples:
    """Half-widths across segments' images (one row per measure).

    seg : (N,) segment index; model_px, silhouette_px : (N,) the rendered model's and the
    silhouette's half-width from the axis, pixels; mx, my : (N,) the measured direction
    in the segment's cross-section (unit, local x and y)."""

    seg: np.ndarray
    model_px: np.ndarray
    silhouette_px: np.ndarray
    mx: np.ndarray
    my: np.ndarray

    @staticmethod
    def concat(parts) -> "WidthSamples":
        parts = list(parts)
        if not parts:
            z = np.zeros(0)
            return WidthSamples(z.astype(np.int64), z, z, z, z)
        return WidthSamples(*(np.concatenate([getattr(p, k) for p in parts])
                              for k in ("seg", "model_px", "silhouette_px", "mx", "my")))


@dataclass
class Refinement:
    """The refined model and what it was measured on."""

    model: BodyModel
    initial: BodyModel
    frames: list = field(default_factory=list)     # take frame numbers of the key frames
    scales: dict = field(default_factory=dict)     # group -> (x0 scale, y0 scale)
    measures: dict = field(default_factory=dict)   # group -> measures used
    message: str = ""
    #: the background models corrected behind the first pass's subject
    #: (:func:`reseen_background`; None: not done), and per camera the fraction of the
    #: image corrected
    background: tuple | None = None
    background_seen: dict = field(default_factory=dict)
    background_frames: int = 0

    @property
    def background_line(self) -> str:
        if self.background is None:
            return ""
        return (f"background re-seen behind the subject tracked in {self.background_frames} frames: "
                + ", ".join(f"{c} {v:.1%}" for c, v in self.background_seen.items()) + " of the image corrected")

    def summary_dict(self) -> dict:
        out = {"line": self.message, "key_frames": [int(f) for f in self.frames],
               "girth_scales": {k: [round(float(a), 3), round(float(b), 3)] for k, (a, b) in self.scales.items()},
               "measures": {k: int(v) for k, v in self.measures.items()}}
        if self.background is not None:
            out["background"] = {"line": self.background_line, "frames": int(self.background_frames),
                                 "corrected": {c: round(float(v), 5) for c, v in self.background_seen.items()}}
        return out


def choose_key_frames(frames, status, confidence, touching, n: int, min_confidence: float) -> list[int]:
    """Indices of up to ``n`` frames tracked with confidence >= ``min_confidence``, not
    failed and not touching another person, evenly spread over those frames."""
    ok = [i for i in range(len(frames))
          if status[i] != "failed" and confidence[i] >= min_confidence and not touching[i]]
    if len(ok) <= n:
        return ok
    pick = np.round(np.linspace(0, len(ok) - 1, n)).astype(int)
    return [ok[j] for j in pick]


def _walk(img: np.ndarray, a: np.ndarray, n: np.ndarray, steps: int) -> np.ndarray:
    """(S, steps) values of ``img`` at a + j n, j = 0..steps-1 (nearest pixel); outside
    the image: the value -2."""
    j = np.arange(steps, dtype=np.float64)
    pts = a[:, None, :] + j[None, :, None] * n[:, None, :]
    u = np.round(pts[..., 0]).astype(np.int64)
    v = np.round(pts[..., 1]).astype(np.int64)
    h, w = img.shape
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(u.shape, -2, dtype=np.int64)
    out[ok] = img[v[ok], u[ok]]
    return out


def _first(cond: np.ndarray) -> np.ndarray:
    """(S,) index of the first True along axis 1, or the row length where none."""
    has = cond.any(axis=1)
    return np.where(has, np.argmax(cond, axis=1), cond.shape[1])


def silhouette_widths(model: BodyModel, pose: Pose, camera, mask, config: RefinementConfig = RefinementConfig(),
                      *, segments=None) -> WidthSamples:
    """Half-widths of the silhouette ``mask`` ((H, W) bool at ``camera``'s size) and of
    the model rendered at ``pose``, measured from points on each segment's axis, across
    the segment's image, on both sides.  A side counts only when the axis point shows its
    own segment in the render, the silhouette covers it, and from there to the
    silhouette's edge the render shows only that segment or nothing (no other part of
    the model lies in between: the measure is this segment's, not an arm's beside the
    trunk), and the silhouette's half-width is at most ``search_factor`` times the model's."""
    from ..model.render import rasterize

    segs = list(segments if segments is not None else sorted(i for g in GROUPS.values() for i in g))
    mesh = model.mesh(pose, 16, 10)
    lab = rasterize(camera, mesh.vertices, mesh.faces, mesh.face_segment).label.astype(np.int64)
    S = np.asarray(mask, dtype=bool)
    if S.shape != lab.shape:
        raise ValueError(f"mask {S.shape} does not match camera {camera.name}'s size {lab.shape}")
    S = S.astype(np.int64)                # walked with the labels: 1 foreground, 0 not
    T = model.forward_kinematics(pose)
    sh = model.shape_array
    t = np.linspace(0.2, 0.8, config.samples_per_segment)
    C = np.asarray(camera.center, dtype=np.float64)
    fx = float(camera.K[0, 0])
    parts = []
    for i in segs:
        R, o = T[i, :3, :3], T[i, :3, 3]
        ax = R[:, 2]
        A = o[None] + (t * sh[i, 2])[:, None] * ax[None]
        if np.any(camera.depth(A) < 0.1):
            continue
        a = camera.project(A)
        b = camera.project(A + 0.02 * ax[None])
        d = b - a
        L = np.linalg.norm(d, axis=1)
        if np.any(L < 1e-6):
            continue                      # the segment points at the camera
        u = d / L[:, None]
        nrm = np.stack([-u[:, 1], u[:, 0]], axis=1)
        # the direction across the segment that the image's normal sees: axis x view ray
        m3 = np.cross(ax[None], A - C[None])
        m3 /= np.maximum(np.linalg.norm(m3, axis=1, keepdims=True), 1e-12)
        ml = m3 @ R                       # local coordinates (z ~ 0)
        r_px = fx * max(sh[i, 0], sh[i, 1]) / np.maximum(camera.depth(A), 0.1)
        steps = int(np.ceil(config.search_factor * r_px.max())) + 3
        for side in (1.0, -1.0):
            lv = _walk(lab, a, side * nrm, steps)
            sv = _walk(S, a, side * nrm, steps)
            dm = _first(lv != i)                            # the model's own edge
            ds = _first(sv != 1)                            # the silhouette's edge
            first_other = _first((lv != i) & (lv != -1))    # another segment (or off-image)
            # an axis a little off the silhouette's middle (the tracked pose is not exact)
            # moves one edge nearer and the other farther: both sides count alike
            ok = ((lv[:, 0] == i) & (sv[:, 0] == 1) & (dm < steps) & (ds < steps - 1)
                  & (first_other >= np.maximum(ds, dm) + 1) & (ds <= config.search_factor * dm))
            if ok.any():
                parts.append(WidthSamples(np.full(int(ok.sum()), i, np.int64), dm[ok].astype(np.float64),
                                          ds[ok].astype(np.float64), ml[ok, 0], ml[ok, 1]))
    return WidthSamples.concat(parts)


def fit_girth_scales(model: BodyModel, samples: WidthSamples, config: RefinementConfig = RefinementConfig()):
    """Per group of :data:`GROUPS`: the scales (sx, sy) of the segments' radii x0, y0 that
    make the model's half-widths match the silhouette's, robustly (soft-L1 loss of scale
    ``loss_px``).  A measure in cross-section direction (mx, my) of an elliptical section
    changes by sqrt((sx x0 mx)^2 + (sy y0 my)^2) / sqrt((x0 mx)^2 + (y0 my)^2).  A radius
    seen by fewer than ``min_measures`` measures (weighted by how much of it they see)
    keeps its scale of 1.  Returns ({group: (sx, sy)}, {group: measures})."""
    from scipy.optimize import least_squares

    sh = model.shape_array
    scales, counts = {}, {}
    for g, segs in GROUPS.items():
        m = np.isin(samples.seg, segs)
        counts[g] = int(m.sum())
        if not m.any():
            scales[g] = (1.0, 1.0)
            continue
        x0, y0 = sh[samples.seg[m], 0], sh[samples.seg[m], 1]
        wx, wy = (x0 * samples.mx[m]) ** 2, (y0 * samples.my[m]) ** 2
        base = np.sqrt(np.maximum(wx + wy, 1e-12))
        dm, ds = samples.model_px[m], samples.silhouette_px[m]
        fx, fy = wx / np.maximum(wx + wy, 1e-12), wy / np.maximum(wx + wy, 1e-12)
        free = np.array([fx.sum() >= config.min_measures, fy.sum() >= config.min_measures])
        if not free.any():
            scales[g] = (1.0, 1.0)
            continue

        def res(p):
            s = np.ones(2)
            s[free] = p
            return dm * np.sqrt(s[0] ** 2 * wx + s[1] ** 2 * wy) / base - ds

        p0 = np.ones(int(free.sum()))
        sol = least_squares(res, p0, loss="soft_l1", f_scale=config.loss_px,
                            bounds=(config.min_scale, config.max_scale))
        s = np.ones(2)
        s[free] = sol.x
        scales[g] = (float(s[0]), float(s[1]))
    return scales, counts


def scale_girths(model: BodyModel, scales: dict) -> BodyModel:
    """``model`` with the radii x0, y0 of each group of :data:`GROUPS` in ``scales``
    ({group: (sx, sy)}) multiplied by its scales."""
    sh = model.shape_array
    for g, (sx, sy) in scales.items():
        for i in GROUPS[g]:
            sh[i, 0] *= sx
            sh[i, 1] *= sy
    return model.with_shape_array(sh)


def refine_girths(model: BodyModel, poses, rig, masks_per_frame, config: RefinementConfig = RefinementConfig()):
    """The girths of ``model`` fitted to the silhouettes of key frames: ``poses`` (one per
    frame), ``masks_per_frame`` (per frame, one (H, W) bool mask or None per camera of
    ``rig``).  ``config.rounds`` rounds of :func:`silhouette_widths` over all frames and
    cameras, then :func:`fit_girth_scales`.  Returns (model, {group: (sx, sy)} overall,
    {group: measures of the last round})."""
    total = {g: (1.0, 1.0) for g in GROUPS}
    counts: dict = {}
    for _ in range(config.rounds):
        parts = []
        for pose, masks in zip(poses, masks_per_frame):
            for cam, m in zip(rig, masks):
                if m is not None and np.any(m):
                    parts.append(silhouette_widths(model, pose, cam, m, config))
        scales, counts = fit_girth_scales(model, WidthSamples.concat(parts), config)
        model = scale_girths(model, scales)
        total = {g: (total[g][0] * scales[g][0], total[g][1] * scales[g][1]) for g in GROUPS}
    lo, hi = config.min_scale, config.max_scale
    clipped = {g: (float(np.clip(a, lo, hi)), float(np.clip(b, lo, hi))) for g, (a, b) in total.items()}
    if clipped != total:                   # the rounds' product stays within the bounds too
        model = scale_girths(model, {g: (clipped[g][0] / total[g][0], clipped[g][1] / total[g][1]) for g in GROUPS})
    return model, clipped, counts


def refine_from_track(prep, model: BodyModel, track_result, config: RefinementConfig | None = None,
                      *, progress=None) -> Refinement:
    """Refine ``model``'s girths from a tracked take: the key frames among
    ``track_result``'s (:func:`choose_key_frames`), their silhouettes segmented again and
    cut to the subject as the tracker does (:func:`mocap.core.vision.subject.subject_masks`),
    then :func:`refine_girths`.  With fewer than ``min_key_frames`` usable frames the
    model comes back unchanged (``message`` says why)."""
    from ..io.frames import read_frame
    from ..vision.silhouettes import segment_frames
    from ..vision.subject import select_subject, subject_masks

    cfg = config or RefinementConfig()
    flags = track_result.poses.flags or ((),) * len(track_result.frames)
    touching = ["touching" in f for f in flags]
    idx = choose_key_frames(list(track_result.frames), list(track_result.status),
                            list(track_result.confidence), touching, cfg.key_frames, cfg.min_confidence)
    if len(idx) < cfg.min_key_frames:
        return Refinement(model, model, message=f"average body kept: {len(idx)} frames tracked with "
                          f"confidence >= {cfg.min_confidence} and apart from others (need {cfg.min_key_frames})")
    vol = prep.carver.volume
    centre = 0.5 * (np.asarray(vol.lo[:2]) + np.asarray(vol.hi[:2]))
    poses, masks, nums = [], [], []
    for k, i in enumerate(idx):
        f = int(track_result.frames[i])
        imgs = read_frame(prep.take, f, prep.scale)
        raw = list(segment_frames(prep.models, imgs).masks)
        full = prep.carver.carve_frame(raw, allow_empty=True).voxels
        if full.count:
            sel = select_subject(full, None, centre_xy=centre)
            poses.append(track_result.poses.pose(i))
            masks.append(subject_masks(prep.rig, raw, full, sel.voxels))
            nums.append(f)
        if progress is not None:
            progress((k + 1) / len(idx), f"girths: key frame {f}")
    if len(nums) < cfg.min_key_frames:
        return Refinement(model, model, message=f"average body kept: {len(nums)} key frames with a hull")
    new, scales, counts = refine_girths(model, poses, prep.rig, masks, cfg)
    msg = (f"average body's girths refined from the silhouettes of {len(nums)} tracked frames: "
           + ", ".join(f"{g} x{a:.2f}/{b:.2f}" for g, (a, b) in scales.items()))
    return Refinement(new, model, nums, scales, counts, msg)


def reseen_background(prep, model: BodyModel, track_result, config: RefinementConfig | None = None,
                      *, progress=None):
    """Correct the plate-free background models from a tracked take
    (:func:`mocap.core.vision.background.reseen_behind_subject`, per camera).

    The frames used are ``track_result``'s that are not failed, have a confidence of at
    least ``min_confidence`` and do not touch another person; in each, the tracked model
    rendered into every camera and widened by ``background_margin_px`` is where the
    subject may be, and every other pixel of the frame shows the background.  Only the
    pixels the subject covers in some frame are examined (elsewhere the estimate saw the
    background in every frame).  Cameras with plates are left alone.

    Returns (models: list, one per camera; {camera: fraction of the image corrected};
    number of frames used).
    """
    import cv2

    from ..vision.background import channel_gains, reseen_behind_subject
    from ..io.frames import read_frame
    from ..model.render import rasterize

    cfg = config or RefinementConfig()
    models = list(prep.models)
    cams = [c for c, m in enumerate(models) if getattr(m, "estimated", False)]
    flags = track_result.poses.flags or ((),) * len(track_result.frames)
    use = [i for i, (st, cf, fl) in enumerate(zip(track_result.status, track_result.confidence, flags))
           if st != "failed" and cf >= cfg.min_confidence and "touching" not in fl]
    if not cams or len(use) < cfg.background_min_free:
        return models, {}, 0
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.background_margin_px + 1,) * 2)
    meshes = [model.mesh(track_result.poses.pose(i), 16, 10) for i in use]

    def covered(c, k):
        m = rasterize(prep.rig[c], meshes[k].vertices, meshes[k].faces, meshes[k].face_segment).label >= 0
        return cv2.dilate(m.astype(np.uint8), ker).astype(bool) if cfg.background_margin_px else m

    # pass 1: where the subject goes (the masks kept as bits); pass 2: the frames' values there
    union = {c: np.zeros(prep.rig[c].size[::-1], bool) for c in cams}
    bits = {c: [] for c in cams}
    for k in range(len(use)):
        for c in cams:
            m = covered(c, k)
            union[c] |= m
            bits[c].append(np.packbits(m))
    pix = {c: np.nonzero(union[c]) for c in cams}
    samples = {c: np.empty((len(use), pix[c][0].size) + models[c].mean.shape[2:], np.uint8) for c in cams}
    cov = {c: np.empty((len(use), pix[c][0].size), bool) for c in cams}
    for k, i in enumerate(use):
        imgs = read_frame(prep.take, int(track_result.frames[i]), prep.scale)
        for c in cams:
            ys, xs = pix[c]
            g = np.asarray(channel_gains(imgs[c], models[c].mean), np.float32)
            v = imgs[c][ys, xs].astype(np.float32) / (g if imgs[c].ndim == 3 else g[0])
            samples[c][k] = np.clip(np.rint(v), 0, 255).astype(np.uint8)
            h, w = union[c].shape
            cov[c][k] = np.unpackbits(bits[c][k], count=h * w).reshape(h, w).view(bool)[ys, xs]
        if progress is not None:
            progress((k + 1) / len(use), f"background: frame {int(track_result.frames[i])}")
    seen = {}
    for c in cams:
        models[c], taken = reseen_behind_subject(
            models[c], samples[c], cov[c], pix[c], min_free=cfg.background_min_free,
            threshold=cfg.background_threshold, max_spread=cfg.background_max_spread)
        seen[prep.rig[c].name] = float(taken.mean())
    return models, seen, len(use)
