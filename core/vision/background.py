"""Background models without plates, estimated from one or more takes of the same rig.

DESIGN.md stage 1: "where no plate exists, a plate estimated from the take itself".  A
plain per-pixel temporal median (:meth:`.silhouettes.BackgroundModel.from_frames`) fails on
real takes as short as the Pose2Sim demo (100 frames, 1.7 s): the subject stays near the
same spot for the whole take (he walks 0.85 m), so at his torso's pixels the median *is*
his torso, and a second person who lingers is kept too.  What this module does:

1. **Takes of one rig are brought together** (when more than one is given).  Frames are
   cropped to the reference take's size (encoder padding, see core.io.take), then each
   camera's take is registered to the reference take by an affine ECC fit of their
   temporal medians (in the Pose2Sim demo the same camera's footage differs between the
   two takes by a 0.4 % zoom and up to 4 pixels of shift at half scale, which is why
   pooling Trial_2 into a median turned walls and window frames into foreground).
2. **Exposure and white balance**: every frame gets a gain per colour channel, the mode of
   its ratio to the reference take's median on a sparse grid of pixels (people are
   outliers there).
3. **The first estimate is the per-pixel mode** (:func:`modal_background`): the mean of the
   tightest luminance cluster of a third of the frames.  The background at a pixel is the
   same whenever it is seen; a subject moving over it shows changing colours.  The mode
   holds where the background is seen in a third of the frames, the median needs half.
   Its noise sigma comes from the cluster's spread, smoothed over 7 x 7 pixels and kept
   within [0.5, 3] times the camera's typical sigma.
4. **Ghosts** (:func:`repair_ghosts`, on by default): where the subject stood still for
   most of the frames (the Pose2Sim subject stays on one spot for the whole 1.7 s take) the
   tightest cluster is the subject himself, and the estimate holds his "ghost": his torso
   and shorts where the wall and the treadmill should be, so that he vanishes from his own
   silhouettes whenever he stands there.  A ghost's colours are those of a moving body,
   so its cluster is wide at its rim (sigma at the cap); the rim, closed and with the
   holes it encloses filled, is the ghost.  Its background is filled from the
   surroundings (``cv2.inpaint``), and that guess then picks, per pixel, the tight
   cluster of a few frames nearest it: the background where it was seen for a moment
   (where none is near, the guess stays, with a raised sigma).
   Optionally (``ghost_round``, off by default) the geometry then checks the ghost: masks against
   the repaired estimate, a strict visual hull (every camera must agree, ``k_missing =
   0``: a false blob in one camera's mask carves nothing into the others), the hull
   projected with a margin marks per frame where the subject may be, and each ghost
   pixel free in at least ``min_free`` frames takes the median over those frames.  The
   colour guess cannot follow a textured background (window blinds behind a subject who
   stood before them for half the take); the frames where the hull leaves the pixel
   free show it.  On the Pose2Sim demo this re-sees 6-10 % of an image and tightens the
   silhouettes against fixed poses, but end to end it helped Demo_SinglePerson (lowest
   camera's IoU +0.012) and hurt Trial_2 (-0.051), and it costs a pass of segmentation
   and carving (about 10 s per take): hence off.
5. **Optionally** (``iterations`` > 0, off by default) the geometry refines it: masks
   against the estimate, a tolerant visual hull (``k_missing = 1``), the hull projected
   into every camera plus the camera's own mask (dilated, closed) mark per frame where a
   person may be, and the background becomes the median over the frames where the pixel
   is free (:func:`masked_median`, exact); pixels free in fewer than ``min_free`` frames
   keep the first estimate (or, with ``inpaint=True``, are filled from their
   surroundings).  On the Pose2Sim demo the covered region is so large (the subject
   walks, masks have false positives) that this round does not beat the mode.

The result is one :class:`.silhouettes.BackgroundModel` per camera (``estimated=True``).

6. **Later, behind the tracked subject** (:func:`reseen_behind_subject`, called by
   :func:`mocap.core.tracking.refinement.reseen_background` after a first tracking pass): the
   tracked model says per frame where the subject is, far more tightly than a 4-camera
   hull, and the frames where a ghost pixel is free show its background.  On the
   Pose2Sim demo this corrects 1-2 % of each image (the shorts' ghost before the dark
   chair in cam01, the head's before the window blinds in cam03).

Usage::

    est = estimate_background([frames_take_a, frames_take_b], rig, volume=vol)
    est.models            # one BackgroundModel per camera, the rig's order
    est.inpainted         # {camera: fraction of the image never seen free}
    est.describe()        # one line for logs
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import cv2
import numpy as np

from ..errors import MocapError
from .background_model import BackgroundModel, _ratio_mode, _temporal_median
from .silhouette_config import SilhouetteConfig
from .silhouettes import segment_frames

__all__ = ["BackgroundError", "BackgroundEstimate", "estimate_background", "align_take", "repair_ghosts",
           "reseen_ghost", "reseen_behind_subject",
           "channel_gains", "modal_background", "subject_region", "masked_median",
           "read_take_frames"]

_GRID = 12  # pixels; spacing of the sparse grid the gains are measured on


class BackgroundError(MocapError):
    """The frames given cannot give a background (too few, wrong sizes, another rig)."""


@dataclass(frozen=True, eq=False)
class BackgroundEstimate:
    """What :func:`estimate_background` found.

    Attributes
    ----------
    models : tuple of BackgroundModel
        One per camera, in the rig's order.
    inpainted : dict
        Camera name -> fraction of the image whose background was never seen free and was
        filled from the surroundings.
    covered : dict
        Camera name -> fraction of the image covered (by a person) in at least one frame.
    alignment : list of dict
        Per extra take, camera name -> (2, 3) affine that maps reference pixels to that
        take's pixels (identity for the reference take, ``None`` where ECC failed).
    frames_used : tuple of int
        Frames used per take.
    method : str
        The first estimate: "mode" or "median".
    rounds : int
        Rounds of hull-guided re-estimation run.
    ghosts : dict
        Camera name -> fraction of the image found to hold a ghost of the subject and
        filled from its surroundings (:func:`repair_ghosts`).
    ghosts_seen : dict
        Camera name -> fraction of the image (inside the ghost) re-estimated from the
        frames where the strict hull left it free (``ghost_round``).
    """

    models: tuple
    inpainted: dict = field(default_factory=dict)
    covered: dict = field(default_factory=dict)
    alignment: list = field(default_factory=list)
    frames_used: tuple = ()
    method: str = "mode"
    rounds: int = 0
    ghosts: dict = field(default_factory=dict)
    ghosts_seen: dict = field(default_factory=dict)

    def describe(self) -> str:
        worst = max(self.inpainted.values()) if self.inpainted else 0.0
        n = " + ".join(str(k) for k in self.frames_used)
        how = f"per-pixel {self.method}"
        if self.rounds:
            how += f", then {self.rounds} round(s) of median over the frames the hull leaves free"
        ghost = max(self.ghosts.values()) if self.ghosts else 0.0
        return (f"ESTIMATED without plates from {n} frames of {len(self.frames_used)} take(s): {how}"
                + (f"; {worst:.1%} of an image inpainted" if worst else "")
                + (f"; ghosts of the subject filled in (up to {ghost:.1%} of an image)" if ghost else "")
                + (f", up to {max(self.ghosts_seen.values()):.1%} re-seen where the hull left them free"
                   if ghost and self.ghosts_seen else ""))


# --------------------------------------------------------------------------------------
# pieces


def repair_ghosts(mean: np.ndarray, sigma: np.ndarray, typical, *, stack=None, ratio: float = 2.5,
                  close_px: int = 15, grow_px: int = 4, max_hole_fraction: float = 0.05,
                  min_frames: int = 4, max_distance: float = 30.0):
    """Find and fill the subject's ghost in a plate-free background estimate.

    Parameters
    ----------
    mean, sigma : (H, W[, C]) float32 arrays
        The estimate and its per-pixel noise sigma (grey levels) from the tightest
        cluster (:func:`modal_background`).
    typical : float or (C,) array
        The camera's typical sigma.
    ratio : float
        A pixel whose sigma (largest channel) is at least ``ratio`` times the typical
        one is ghost rim: the cluster it was estimated from is made of body colours.
    close_px, grow_px : int
        Diameter (pixels) of the closing that joins the rim, and the margin added around
        the ghost found.
    max_hole_fraction : float
        Regions the rim encloses are filled in up to this fraction of the image (a body,
        not a wall).
    stack : (N, H, W[, C]) uint8 array, optional
        The frames the estimate came from.  With them, the fill is only a prior: at each
        ghost pixel the tight cluster of ``min_frames`` frames (luminance spread within
        ``ratio`` typical sigmas) nearest the fill is taken when it lies within
        ``max_distance`` grey levels of it (in every channel): the background where it
        was seen for a moment, which the surroundings resemble and the subject need not.
    min_frames : int
    max_distance : float

    Returns
    -------
    mean, sigma : new arrays, the ghost filled (from the frames where the background
        was seen, else from its surroundings by Telea inpainting, with its sigma raised
        to ``ratio`` times the typical one: a guess);
    ghost : (H, W) bool array
    """
    s = sigma.max(axis=2) if sigma.ndim == 3 else sigma
    typ = float(np.max(typical))
    rim = (s >= ratio * typ).astype(np.uint8)
    rim = cv2.morphologyEx(rim, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    ell = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px | 1,) * 2)
    g = cv2.morphologyEx(rim, cv2.MORPH_CLOSE, ell)
    h, w = g.shape
    n, lab, st, _ = cv2.connectedComponentsWithStats((g == 0).astype(np.uint8), connectivity=4)
    x, y, bw, bh, area = st[:, 0], st[:, 1], st[:, 2], st[:, 3], st[:, 4]
    hole = (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h) & (area <= max_hole_fraction * h * w)
    hole[0] = False  # label 0 is the rim itself
    g[hole[lab]] = 1
    if grow_px > 0:
        g = cv2.dilate(g, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow_px + 1,) * 2))
    ghost = g.astype(bool)
    if not ghost.any():
        return mean, sigma, ghost
    mean = _inpaint(mean, ghost)
    sigma = sigma.copy()
    sigma[ghost] = np.maximum(sigma[ghost], np.float32(ratio) * np.asarray(typical, np.float32))
    if stack is not None and np.asarray(stack).shape[0] >= min_frames:
        ys, xs = np.nonzero(ghost)
        seen, value = _nearest_tight_cluster(np.asarray(stack)[:, ys, xs], mean[ys, xs],
                                             min_frames, ratio * typ, max_distance)
        mean[ys[seen], xs[seen]] = value[seen]
        sigma[ys[seen], xs[seen]] = np.float32(1.5) * np.asarray(typical, np.float32)
    return mean, sigma, ghost


def reseen_ghost(stack: np.ndarray, covered: np.ndarray, mean: np.ndarray, sigma: np.ndarray,
                 ghost: np.ndarray, typical, min_free: int):
    """Re-estimate a ghost from the frames where the subject is known to be elsewhere.

    Parameters
    ----------
    stack : (N, H, W[, C]) uint8 array
        The frames the estimate came from.
    covered : (N, H, W) bool array
        Per frame, where the subject may be (a strict hull projected with a margin, see
        :func:`subject_region`).
    mean, sigma : (H, W[, C]) float32 arrays
        The estimate after :func:`repair_ghosts`, and its noise sigma.
    ghost : (H, W) bool array
        The ghost :func:`repair_ghosts` found.
    typical : float or (C,) array
        The camera's typical sigma.
    min_free : int
        Frames a ghost pixel must be free in to be re-estimated.

    Returns
    -------
    mean, sigma : new arrays; at the ghost pixels free in at least ``min_free`` frames,
        the median over those frames and 1.5 x the typical sigma (seen, not guessed);
    taken : (H, W) bool array, those pixels.
    """
    ghost = np.asarray(ghost, bool)
    prior = np.array(mean, np.float32, copy=True)
    ys, xs = np.nonzero(ghost)
    if ys.size:  # masked_median keeps the fallback where no frame covers a pixel
        prior[ys, xs] = np.median(np.asarray(stack)[:, ys, xs], axis=0)
    med, n_free, _ = masked_median(stack, covered, prior)
    taken = ghost & (n_free >= int(min_free))
    mean = np.array(mean, np.float32, copy=True)
    sigma = np.array(sigma, np.float32, copy=True)
    mean[taken] = med[taken]
    sigma[taken] = np.float32(1.5) * np.asarray(typical, np.float32)
    return mean, sigma, taken


def reseen_behind_subject(model: BackgroundModel, samples: np.ndarray, covered: np.ndarray,
                          pixels, *, min_free: int = 3, threshold: float = 5.0,
                          max_spread: float = 3.0):
    """Correct a plate-free estimate from the frames where the *tracked* subject is elsewhere.

    The geometry of a first tracking pass says, per frame, where the subject is (his model
    projected, with a margin): at every other pixel the frame shows the background.  Where
    the median over those free frames clearly disagrees with the estimate, the estimate is
    wrong: a ghost of the subject that :func:`repair_ghosts` filled with a guess (the
    shorts kept where a dark chair should be, a wall where window blinds are), or a part
    of him the mode kept.  Such a pixel makes the subject vanish from his silhouettes
    when he stands on it and shows a false blob when he does not.  The tracked model is a
    much tighter "where the subject may be" than the 4-camera visual hull that
    ``ghost_round`` uses, so many more ghost pixels are seen free.

    Parameters
    ----------
    model : BackgroundModel
        The estimate (one camera).
    samples : (N, P, 3) or (N, P) uint8 array
        The N frames' values at the P pixels, already gain-compensated to the estimate
        (:func:`channel_gains`).
    covered : (N, P) bool array
        Where the subject may be in each frame (not free).
    pixels : (ys, xs) int arrays of length P
        Image positions of the samples (pixels never covered need not be given: their
        background was seen in every frame and the estimate holds; given, they keep it).
    min_free : int
        Free frames a pixel needs to be re-estimated.
    threshold : float
        The free frames' median must differ from the estimate by more than this many of
        the camera's typical noise sigmas (largest channel).
    max_spread : float
        ... and the free frames must agree: their mean absolute deviation below this many
        typical sigmas in every channel (a second person walking past, the subject's own
        uncovered hand, fail this).

    Returns
    -------
    model : BackgroundModel, new (the same object when nothing changed), mean set to the
        free median and sigma to max(1.5 x typical, 1.25 x the free frames' deviation) at
        the pixels taken;
    taken : (H, W) bool array, those pixels.
    """
    from dataclasses import replace

    ys, xs = (np.asarray(a, np.int64) for a in pixels)
    h, w = model.mean.shape[:2]
    taken = np.zeros((h, w), bool)
    if ys.size == 0:
        return model, taken
    vals = np.asarray(samples)
    if vals.ndim == 2:
        vals = vals[..., None]
    cov = np.asarray(covered, bool)
    if vals.shape[:2] != cov.shape or vals.shape[1] != ys.size:
        raise BackgroundError(f"camera '{model.camera}': {vals.shape[:2]} samples, {cov.shape} covered "
                              f"flags and {ys.size} pixels do not match")
    mean = np.asarray(model.mean, np.float32)
    sigma = np.asarray(model.sigma, np.float32)
    colour = mean.ndim == 3
    m0 = (mean[ys, xs] if colour else mean[ys, xs, None])
    typ = np.median(sigma.reshape(-1, sigma.shape[-1]) if colour else sigma.reshape(-1, 1), axis=0)
    # the exact median and mean absolute deviation over the free frames (the P pixels
    # as a 1 x P image)
    med, n_free, spread = masked_median(vals[:, None], cov[:, None], m0[None])
    med, n_free, spread = med[0], n_free[0], spread[0]
    ok = ((n_free >= int(min_free))
          & (np.abs(med - m0).max(axis=1) > threshold * float(typ.max()))
          & (spread < max_spread * typ[None, :]).all(axis=1))
    if not ok.any():
        return model, taken
    mean = mean.copy()
    sigma = sigma.copy()
    new_sig = np.maximum(np.float32(1.5) * typ[None, :], np.float32(1.25) * spread[ok]).astype(np.float32)
    if colour:
        mean[ys[ok], xs[ok]] = med[ok]
        sigma[ys[ok], xs[ok]] = new_sig
    else:
        mean[ys[ok], xs[ok]] = med[ok, 0]
        sigma[ys[ok], xs[ok]] = new_sig[:, 0]
    taken[ys[ok], xs[ok]] = True
    return replace(model, mean=mean, sigma=sigma), taken


def _nearest_tight_cluster(samples: np.ndarray, prior: np.ndarray, k: int, max_width: float,
                           max_distance: float):
    """Per pixel, among the windows of ``k`` consecutive samples in luminance order whose
    luminance spread is at most ``max_width``, the one whose mean colour is nearest
    ``prior`` (Chebyshev distance over the channels).

    samples : (N, P[, C]) uint8; prior : (P[, C]) float.  Returns (found (P,) bool: a
    window within ``max_distance``, value (P[, C]) float32: its mean colour)."""
    S = samples.astype(np.float32)
    if S.ndim == 2:
        S, prior = S[..., None], np.asarray(prior, np.float32)[..., None]
    lum = S.mean(axis=-1) if S.shape[-1] != 3 else S @ np.array([0.114, 0.587, 0.299], np.float32)
    n = S.shape[0]
    order = np.argsort(lum, axis=0)
    srt = np.take_along_axis(lum, order, axis=0)
    width = srt[k - 1:] - srt[:n - k + 1]                               # (W, P)
    Sc = np.take_along_axis(S, order[..., None].repeat(S.shape[-1], -1), axis=0)
    cs = np.concatenate([np.zeros((1,) + Sc.shape[1:], np.float32), np.cumsum(Sc, axis=0)])
    means = (cs[k:] - cs[:n - k + 1]) / np.float32(k)                   # (W, P, C)
    d = np.abs(means - np.asarray(prior, np.float32)[None]).max(axis=-1)
    d = np.where(width <= max_width, d, np.inf)
    j = np.argmin(d, axis=0)
    cols = np.arange(d.shape[1])
    found = d[j, cols] <= max_distance
    value = means[j, cols]
    return found, (value if samples.ndim == 3 else value[..., 0])


def _grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def align_take(reference: np.ndarray, other: np.ndarray, *, max_shift_fraction: float = 0.05,
               max_zoom: float = 0.05):
    """Affine ECC registration of two images of one camera (e.g. two takes' medians).

    Parameters
    ----------
    reference, other : (H, W[, 3]) uint8 or float32 arrays of the same shape

    Returns
    -------
    warp : (2, 3) float32 array mapping reference pixel ``(x, y, 1)`` to ``other``'s pixel
        (use ``cv2.warpAffine(other_frame, warp, size, flags=INTER_LINEAR |
        WARP_INVERSE_MAP)`` to bring ``other``'s frames onto the reference), or None when
        the fit fails or is implausible (a shift beyond ``max_shift_fraction`` of the
        image, a zoom or shear beyond ``max_zoom``).
    """
    a = _grey(np.asarray(reference)).astype(np.float32)
    b = _grey(np.asarray(other)).astype(np.float32)
    if a.shape != b.shape:
        raise BackgroundError(f"align_take: images differ in size ({a.shape} vs {b.shape})")
    warp = np.eye(2, 3, dtype=np.float32)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 80, 1e-5)
    try:
        _, warp = cv2.findTransformECC(a, b, warp, cv2.MOTION_AFFINE, crit, None, 5)
    except cv2.error:
        return None
    h, w = a.shape
    lin = warp[:, :2]
    centre = np.array([w / 2, h / 2], np.float32)
    shift = lin @ centre + warp[:, 2] - centre
    if (np.abs(lin - np.eye(2)).max() > max_zoom
            or np.abs(shift).max() > max_shift_fraction * max(h, w)):
        return None
    return warp


def channel_gains(frame: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(C,) gain per channel of ``frame`` relative to ``reference`` (BGR or grey): the mode
    of the ratio on a sparse grid of well-exposed pixels (people and shadows are
    outliers).  1.0 where too few pixels are usable."""
    s = _GRID // 2
    f = np.asarray(frame)[s::_GRID, s::_GRID].astype(np.float32)
    r = np.asarray(reference)[s::_GRID, s::_GRID].astype(np.float32)
    if f.ndim == 2:
        f, r = f[..., None], r[..., None]
    out = np.ones(f.shape[2])
    for c in range(f.shape[2]):
        ok = (r[..., c] > 16) & (r[..., c] < 240) & (f[..., c] < 250)
        out[c] = _ratio_mode(f[..., c][ok] / r[..., c][ok])
    return out


def subject_region(camera, voxels, image_mask=None, *, margin_px: float | None = None,
                   close_px: int | None = None, column_radius_m: float = 0.0,
                   column_height_m: float = 2.0, floor_z: float = 0.0,
                   mask_close_px: int | None = None) -> np.ndarray:
    """(H, W) bool: where a person may be seen in ``camera`` this frame.

    The hull ``voxels`` projected (each voxel a disc of its footprint plus ``margin_px``),
    closed with a disc of ``close_px`` (fills a trunk the hull carved thin), united with
    the camera's own silhouette ``image_mask`` dilated by ``margin_px`` and closed with a
    disc of ``mask_close_px`` (default 8 % of the height: a trunk that stands still is
    missing from the masks of a first background estimate, but the head, arms and legs
    around it are there) if given, and, if
    ``column_radius_m > 0``, with the projection of a vertical cylinder of that radius from
    ``floor_z`` up to ``column_height_m`` around the horizontal median of the largest
    26-connected component of the hull (the subject: a trunk that stands still is seen by
    no mask of a first background estimate, but his moving limbs and head place him).
    Defaults scale with the image: ``margin_px`` = 1 % and ``close_px`` = 4 % of its height.
    """
    w, h = camera.size
    margin = max(1.0, 0.01 * h) if margin_px is None else float(margin_px)
    close = int(2 * round(0.02 * h) + 1) if close_px is None else int(close_px)
    if mask_close_px is None:
        mask_close_px = int(2 * round(0.04 * h) + 1)
    out = np.zeros((h, w), np.uint8)
    if voxels is not None and voxels.count:
        P = voxels.centres
        z = camera.depth(P)
        front = z > 0.05
        if front.any():
            P, z = P[front], z[front]
            uv = np.rint(camera.project(P)).astype(np.int64)
            ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
            out[uv[ok, 1], uv[ok, 0]] = 1
            r = int(math.ceil(0.5 * camera.K[0, 0] * voxels.voxel_size / float(np.median(z)) + margin))
            out = cv2.dilate(out, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2))
            if close > 1:
                out = cv2.morphologyEx(out, cv2.MORPH_CLOSE,
                                       cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close, close)))
        if column_radius_m > 0:
            main = voxels.largest_component()
            cx, cy = np.median(main.centres[:, :2], axis=0)
            ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            zs = np.linspace(floor_z, floor_z + column_height_m, 9)
            ring = np.stack([cx + column_radius_m * np.cos(ang), cy + column_radius_m * np.sin(ang)], 1)
            Q = np.concatenate([np.c_[ring, np.full(len(ang), zz)] for zz in zs])
            Q = Q[camera.depth(Q) > 0.05]
            if len(Q) >= 3:
                uv = camera.project(Q)
                uv = np.clip(uv, -4 * max(w, h), 5 * max(w, h))
                hull2 = cv2.convexHull(np.round(uv).astype(np.int32).reshape(-1, 1, 2))
                cv2.fillConvexPoly(out, hull2, 1)
    if image_mask is not None:
        r = int(math.ceil(margin))
        m = cv2.dilate(np.asarray(image_mask, np.uint8),
                       cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2))
        if mask_close_px > 1:  # a trunk that stood still is a hole between head, arms and legs
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(
                cv2.MORPH_ELLIPSE, (mask_close_px, mask_close_px)))
        out |= m
    return out.astype(bool)


def masked_median(stack: np.ndarray, excluded: np.ndarray, fallback: np.ndarray):
    """Per-pixel median of a uint8 frame stack over the frames where a pixel is free.

    Parameters
    ----------
    stack : (N, H, W[, C]) uint8 array
    excluded : (N, H, W) bool array, True where frame n may show a person at that pixel
    fallback : (H, W[, C]) float32 array, returned where no frame excluded the pixel (the
        first estimate: the plain median of ``stack`` makes the result an exact masked
        median everywhere) and where a pixel is never free

    Returns
    -------
    median : (H, W[, C]) float32, fallback where a pixel is never free
    n_free : (H, W) int array, free frames per pixel
    mad : (H, W[, C]) float32, mean absolute deviation over the free frames (0 where none)

    Notes
    -----
    Exact, and cheap: only the pixels excluded in at least one frame are gathered and
    sorted (excluded samples set to 255 sort last; a free sample of 255 is equal to them,
    so the k-th of the first ``n_free`` order statistics is exact).
    """
    n = stack.shape[0]
    n_free = n - excluded.sum(axis=0)
    med = np.array(fallback, np.float32, copy=True)
    colour = stack.ndim == 4
    ys, xs = np.nonzero(n_free < n)
    mad = np.zeros(med.shape, np.float32)
    if ys.size:
        vals = stack[:, ys, xs]                      # (N, P[, C]) uint8
        ex = excluded[:, ys, xs]                     # (N, P)
        if colour:
            ex = ex[..., None]
        v = np.where(ex, np.uint8(255), vals)
        v.sort(axis=0)
        k = n_free[ys, xs]
        lo = np.maximum((k - 1) // 2, 0)
        hi = np.maximum(k // 2, 0)
        idx_shape = (1, -1) + ((1,) if colour else ())
        a = np.take_along_axis(v, lo.reshape(idx_shape), axis=0)[0].astype(np.float32)
        b = np.take_along_axis(v, hi.reshape(idx_shape), axis=0)[0].astype(np.float32)
        m = 0.5 * (a + b)
        seen = k > 0
        med[ys[seen], xs[seen]] = m[seen]
    # mean absolute deviation over the free frames, everywhere (banded to bound memory)
    acc = np.zeros(med.shape, np.float32)
    rows = max(1, (1 << 22) // max(1, stack[0, 0].size * n))
    for r0 in range(0, stack.shape[1], rows):
        blk = stack[:, r0:r0 + rows].astype(np.float32)
        dev = np.abs(blk - med[None, r0:r0 + rows])
        free = ~excluded[:, r0:r0 + rows]
        if colour:
            free = free[..., None]
        acc[r0:r0 + rows] = (dev * free).sum(axis=0)
    denom = np.maximum(n_free, 1).astype(np.float32)
    mad = acc / (denom[..., None] if colour else denom)
    return med, n_free, mad


# --------------------------------------------------------------------------------------
# the estimate


def _fit_size(frames: np.ndarray, size, camera: str, what: str) -> np.ndarray:
    """Crop (encoder padding at the right / bottom) or edge-pad frames to ``size`` (w, h)."""
    w, h = size
    fh, fw = frames.shape[1:3]
    if abs(fw - w) > 16 or abs(fh - h) > 16:
        raise BackgroundError(
            f"camera '{camera}': {what}'s frames are {fw}x{fh} pixels, the reference take's "
            f"{w}x{h}; a shared background needs footage of the same cameras at the same scale")
    frames = frames[:, :h, :w]
    if frames.shape[1] < h or frames.shape[2] < w:
        pad = ((0, 0), (0, h - frames.shape[1]), (0, w - frames.shape[2])) + ((0, 0),) * (frames.ndim - 3)
        frames = np.pad(frames, pad, mode="edge")
    return np.ascontiguousarray(frames)


def estimate_background(takes: Sequence[Mapping[str, np.ndarray]], rig, *, volume=None,
                        config: SilhouetteConfig | None = None, iterations: int = 0,
                        min_free: int | None = None, align: bool = True,
                        voxel_size: float = 0.03, k_missing: int | None = None,
                        column_radius_m: float = 0.0, use_masks: bool = True,
                        initial: str = "mode", mode_fraction: float = 0.3,
                        shadow_regions=None, inpaint: bool = False, ghosts: bool = True,
                        ghost_round: bool = False, progress=None) -> BackgroundEstimate:
    """Background model per camera from the frames of one or more takes of ``rig``.

    Parameters
    ----------
    takes : sequence of mappings camera name -> (N, H, W[, 3]) uint8 frame stacks
        Frames of each take at the processing scale, synchronised across cameras (frame
        ``n`` of every camera of a take is one instant).  The first take is the reference:
        its frames must match ``rig``'s image sizes; the others are cropped / padded to it
        and registered to it.  20-40 frames spread over each take are plenty.
    rig : core.io.camera.Rig
        The cameras at the processing scale (used for the hull that says where people are).
    volume : visual_hull.CaptureVolume, optional
        Box carved for people; default :meth:`CaptureVolume.from_rig`.
    config : SilhouetteConfig, optional
        For the intermediate masks, and stored in the models.
    iterations : int
        Rounds of masks -> hull -> free pixels -> median after the first estimate (0: the
        first estimate alone, the default used by core.run.demo; see the report in
        ``benchmarks/bench_real.py`` for what the rounds do on real footage).
    min_free : int, optional
        Fewer free frames than this and a pixel is inpainted; default ``max(3, N // 10)``.
    align : bool
        Register extra takes to the reference take (ECC, affine).
    voxel_size : float
        Voxel edge (metres) of the hull used to find people; coarse is fine.
    k_missing : int, optional
        Cameras allowed to disagree with a voxel of that hull; default 1 (0 with <= 2
        cameras).
    column_radius_m : float
        Radius (metres) of the vertical column around the subject that counts as covered
        in every frame (0: the hull alone); see :func:`subject_region`.
    use_masks : bool
        Also count each camera's own (dilated) silhouette as covered: safer against a
        person the hull misses, but every false positive then widens the covered region.
    inpaint : bool
        Fill the pixels free in fewer than ``min_free`` frames from their surroundings
        (``cv2.inpaint``); default False: keep the first estimate there (on the Pose2Sim
        demo the covered region is so large that inpainting smears walls and doors).
    initial : {"mode", "median"}
        First estimate: :func:`modal_background` (the tightest cluster of
        ``mode_fraction`` of the frames: right where the subject covers a pixel in up to
        two thirds of the frames) or the plain temporal median (needs half).
    shadow_regions : list of (H, W) bool arrays, optional
        Where the subject's shadow may fall, per camera, for the intermediate masks
        (:func:`.silhouettes.floor_shadow_region`; default: the floor around ``volume``, as
        core.run.demo does).  Without them, skin in front of a white wall passes as a
        shadow of it.  The returned models carry none: the caller attaches its own.
    ghosts : bool
        Find the subject's ghost in the first estimate (where he stood still for most of
        the frames) and fill it from its surroundings (:func:`repair_ghosts`); only with
        ``initial="mode"``, whose cluster spread shows the ghost's rim.
    ghost_round : bool
        Then re-estimate the ghost pixels from the frames where a strict hull
        (``k_missing = 0``, ``voxel_size``, projected without the cameras' own masks)
        leaves them free: the median over those frames where there are at least
        ``min_free`` of them, with sigma 1.5 x the camera's typical (seen, not guessed).
        One pass of segmentation and carving over the frames used.  Off by default
        (see the module's notes).
    progress : callable(str), optional
        Called with a line per step.

    Returns
    -------
    BackgroundEstimate
    """
    from .visual_hull import CaptureVolume, HullCarver

    config = config or SilhouetteConfig()
    say = progress or (lambda s: None)
    names = list(rig.names)
    if not takes:
        raise BackgroundError("estimate_background: no takes given")
    stacks: dict[str, list[np.ndarray]] = {c: [] for c in names}
    take_of: list[int] = []
    for ti, tk in enumerate(takes):
        missing = [c for c in names if c not in tk]
        if missing:
            raise BackgroundError(f"take #{ti + 1} has no frames for camera(s) {', '.join(missing)}")
        counts = {len(tk[c]) for c in names}
        if len(counts) != 1:
            raise BackgroundError(f"take #{ti + 1}: cameras have different frame counts {sorted(counts)}")
        for cam in rig:
            arr = np.asarray(tk[cam.name])
            if arr.dtype != np.uint8 or arr.ndim not in (3, 4):
                raise BackgroundError(f"camera '{cam.name}': take #{ti + 1}'s frames must be an "
                                      f"(N, H, W[, 3]) uint8 stack, got {arr.dtype} {arr.shape}")
            stacks[cam.name].append(_fit_size(arr, cam.size, cam.name, f"take #{ti + 1}"))
        take_of += [ti] * counts.pop()
    take_of = np.asarray(take_of)
    n_total = len(take_of)
    if n_total < 3:
        raise BackgroundError(f"{n_total} frame(s) cannot give a background; pass at least 3 "
                              "frames spread over the take (better 20+)")

    # 1. register the extra takes to the reference take, per camera
    alignment = []
    for ti in range(len(takes)):
        alignment.append({c: (np.eye(2, 3, dtype=np.float32) if ti == 0 else None) for c in names})
    if align and len(takes) > 1:
        for cam in rig:
            ref = _temporal_median(stacks[cam.name][0], None)[0]
            for ti in range(1, len(takes)):
                med = _temporal_median(stacks[cam.name][ti], None)[0]
                warp = align_take(ref, med)
                alignment[ti][cam.name] = warp
                if warp is not None:
                    w, h = cam.size
                    stacks[cam.name][ti] = np.stack([
                        cv2.warpAffine(f, warp, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                       borderMode=cv2.BORDER_REPLICATE) for f in stacks[cam.name][ti]])
        say("takes registered: " + ", ".join(
            f"{c}: {'failed' if alignment[1][c] is None else 'ok'}" for c in names))
    pooled = {c: np.concatenate(stacks[c]) for c in names}
    del stacks

    # 2. gains per frame and channel against the reference take's median
    for c in names:
        ref = _temporal_median(pooled[c][take_of == 0], None)[0]
        st = pooled[c]
        for i in range(n_total):
            g = channel_gains(st[i], ref)
            if np.any(np.abs(g - 1.0) > 2e-3):
                scale = tuple(float(1.0 / x) for x in g) + (0.0,) * (4 - len(g))
                st[i] = cv2.multiply(st[i], scale) if st.ndim == 4 else cv2.multiply(st[i], scale[0])

    # 3-4. median, then masks -> hull -> free pixels -> masked median, repeated
    spreads = {}
    if initial == "mode":
        meds = {}
        for c in names:
            meds[c], spreads[c] = modal_background(pooled[c], fraction=mode_fraction, with_sigma=True)
    elif initial == "median":
        meds = {}
        for c in names:
            meds[c], mad = _temporal_median(pooled[c], None, with_mad=True)
            spreads[c] = 1.4826 * mad
    else:
        raise BackgroundError(f"estimate_background: initial must be 'mode' or 'median', got {initial!r}")
    plain = dict(meds)
    min_free = max(3, n_total // 10) if min_free is None else int(min_free)
    excluded = {c: np.zeros((n_total,) + pooled[c].shape[1:3], bool) for c in names}
    never = {c: np.zeros(pooled[c].shape[1:3], bool) for c in names}
    # noise sigma per pixel from the first estimate's spread (robust to the subject: the
    # tightest cluster / the median absolute deviation), 7x7 smoothed, kept within
    # [0.5, 3] x the camera's typical sigma (a pixel the subject covered for long)
    sig, ghost_frac, ghost_mask, typical = {}, {}, {}, {}
    for c in names:
        sp = cv2.blur(spreads[c], (7, 7), borderType=cv2.BORDER_REFLECT)
        typ = np.median(sp.reshape(-1, sp.shape[-1]) if sp.ndim == 3 else sp.ravel(), axis=0)
        typ = np.maximum(typ, config.noise_floor)
        sig[c] = np.clip(sp, 0.5 * typ, 3.0 * typ).astype(np.float32)
        typical[c] = typ
        if ghosts and initial == "mode":
            meds[c], sig[c], g = repair_ghosts(meds[c], sig[c], typ, stack=pooled[c])
            plain[c] = meds[c]
            ghost_frac[c] = float(g.mean())
            ghost_mask[c] = g
    del spreads
    ghost_round = ghost_round and any(g.any() for g in ghost_mask.values())
    if iterations > 0 or ghost_round:
        from .silhouettes import floor_shadow_region

        vol = volume if volume is not None else CaptureVolume.from_rig(rig)
        if shadow_regions is None:  # as core.run.demo does: the floor around the volume
            centre = 0.5 * (vol.lo[:2] + vol.hi[:2])
            radius = 0.5 * float(np.hypot(*(vol.hi[:2] - vol.lo[:2]))) + 0.5
            shadow_regions = [floor_shadow_region(cam, centre, radius, floor_z=float(vol.lo[2]))
                              for cam in rig]

    def covered_by_hull(carver, use_own_masks):
        """Camera name -> (N, H, W) bool: where the hull of each frame's masks (against
        the current estimate) projects, and the camera's own mask if asked."""
        models = [_model(c, meds[c], sig[c], excluded[c], config, region=r)
                  for c, r in zip(names, shadow_regions)]
        out = {c: np.zeros((n_total,) + pooled[c].shape[1:3], bool) for c in names}
        for i in range(n_total):
            res = segment_frames(models, [pooled[c][i] for c in names], config)
            vox = carver.carve_frame(res.masks, allow_empty=True).voxels
            for cam, m in zip(rig, res.masks):
                out[cam.name][i] = subject_region(
                    cam, vox, m if use_own_masks else None, column_radius_m=column_radius_m,
                    floor_z=float(vol.lo[2]))
        return out

    ghost_seen = {}
    if ghost_round:
        strict = covered_by_hull(HullCarver(rig, vol, voxel_size, k_missing=0), False)
        for c in names:
            g = ghost_mask.get(c)
            if g is None or not g.any():
                ghost_seen[c] = 0.0
                continue
            meds[c], sig[c], take = reseen_ghost(pooled[c], strict[c], meds[c], sig[c], g,
                                                 typical[c], min_free)
            plain[c] = meds[c]
            ghost_seen[c] = float(take.mean())
        del strict
        say("ghosts re-seen where the strict hull leaves them free: "
            + ", ".join(f"{c} {ghost_seen[c]:.1%}" for c in names))
    if iterations > 0:
        km = (1 if len(names) > 2 else 0) if k_missing is None else int(k_missing)
        carver = HullCarver(rig, vol, voxel_size, k_missing=km)
    for it in range(int(iterations)):
        excluded = covered_by_hull(carver, use_masks)
        for c in names:
            med, n_free, _ = masked_median(pooled[c], excluded[c], plain[c])
            never[c] = n_free < min_free
            if not inpaint:  # too few free frames: keep the first estimate there
                med[never[c]] = plain[c][never[c]]
                never[c][:] = False
            meds[c] = med
            if never[c].any():
                meds[c] = _inpaint(meds[c], never[c])
        say(f"round {it + 1}: " + ", ".join(f"{c} {never[c].mean():.1%} never free" for c in names))
    models, inpainted, covered = [], {}, {}
    for c in names:
        models.append(_model(c, meds[c], sig[c], excluded[c], config))
        inpainted[c] = float(never[c].mean())
        covered[c] = float(excluded[c].any(axis=0).mean())
    return BackgroundEstimate(tuple(models), inpainted, covered,
                              [{k: v for k, v in a.items()} for a in alignment],
                              tuple(int((take_of == t).sum()) for t in range(len(takes))),
                              initial, int(iterations), ghost_frac, ghost_seen)


def _inpaint(med: np.ndarray, never: np.ndarray) -> np.ndarray:
    u8 = np.clip(np.rint(med), 0, 255).astype(np.uint8)
    radius = max(3, int(0.01 * med.shape[0]))
    filled = cv2.inpaint(u8, never.astype(np.uint8), radius, cv2.INPAINT_TELEA).astype(np.float32)
    out = med.copy()
    out[never] = filled[never]
    return out


def _model(camera: str, med: np.ndarray, sigma: np.ndarray, excluded: np.ndarray,
           config: SilhouetteConfig, region=None) -> BackgroundModel:
    """BackgroundModel from an estimate and its noise sigma (the estimate's own noise
    added: a median / mode of n frames keeps about pi / 2n of one frame's variance)."""
    n = excluded.shape[0]
    s = sigma * np.float32(math.sqrt(1.0 + (math.pi / 2) / max(n, 1)))
    return BackgroundModel(camera=camera, mean=med, sigma=s, estimated=True, n_images=n,
                           config=config, shadow_region=region)


def read_take_frames(take, scale: float = 1.0, max_frames: int = 40, *, fit=None,
                     skip_unreadable: bool = False) -> dict:
    """Camera name -> (N, H, W, 3) uint8 stack of up to ``max_frames`` frames spread evenly
    over ``take`` (core.io.take.Take), cropped to the calibration and resized by ``scale``
    (``fit(image, camera, scale)``: pipeline._fit).  With ``skip_unreadable``, frames that
    do not decode are left out (cameras with none are missing from the result)."""
    from ..errors import MocapError

    n = take.frame_count
    idx = np.unique(np.linspace(0, n - 1, min(n, max(3, int(max_frames)))).round().astype(int))
    out = {c: [] for c in take.camera_names}
    for f in idx:
        try:
            images = take.frame(int(f))
        except MocapError:
            if not skip_unreadable:
                raise
            continue
        for cam, im in zip(take.rig, images):
            out[cam.name].append(fit(im, cam, scale) if fit is not None else im)
    return {c: np.stack(v) for c, v in out.items() if v}


def modal_background(stack: np.ndarray, *, fraction: float = 0.3, with_sigma: bool = False):
    """Per-pixel mode of a frame stack: the mean colour of the tightest cluster of
    ``fraction * N`` frames in luminance (Rousseeuw's shortest half, "shorth", with a
    shorter window).

    The background at a pixel is the same in every frame where it is seen, up to noise,
    whereas a subject who moves over it shows changing colours (skin, clothes, shading):
    the background is the tightest cluster even when it is seen in only a third of the
    frames, where the median needs half.

    Parameters
    ----------
    stack : (N, H, W[, C]) uint8 array
    fraction : float
        Cluster size as a fraction of N (at least 3 frames).

    with_sigma : bool
        Also return a noise sigma per pixel and channel from the cluster's spread: the
        tightest ``fraction`` of N Gaussian samples has a standard deviation of about
        ``0.22 sigma`` for ``fraction = 0.3`` (the central 30 % of a normal spans
        +-0.385 sigma); the factor is computed for the ``fraction`` given.  The spread is
        measured in luminance (what the window is tight in) and converted to a channel's
        sigma assuming equal noise in the channels; the same value for every channel.

    Returns
    -------
    mode : (H, W[, C]) float32 array
    sigma : same shape, float32 (only with ``with_sigma``)
    """
    from math import erf, exp, pi, sqrt

    n = stack.shape[0]
    k = int(min(n, max(3, round(fraction * n))))
    colour = stack.ndim == 4
    out = np.empty(stack.shape[1:], np.float32)
    spread = np.empty(stack.shape[1:], np.float32) if with_sigma else None
    rows = max(1, (1 << 21) // max(1, stack[0, 0].size * n))
    for r0 in range(0, stack.shape[1], rows):
        blk = stack[:, r0:r0 + rows]
        lum = (blk.astype(np.float32) @ np.array([0.114, 0.587, 0.299], np.float32)) if colour \
            else blk.astype(np.float32)
        order = np.argsort(lum, axis=0)
        s = np.take_along_axis(lum, order, axis=0)
        width = s[k - 1:] - s[:n - k + 1]                    # (N-k+1, rows, W)
        j = np.argmin(width, axis=0)                         # start of the tightest window
        acc = np.zeros(blk.shape[1:], np.float32)
        acc2 = np.zeros(lum.shape[1:], np.float32)
        accl = np.zeros(lum.shape[1:], np.float32)
        for i in range(k):
            li = np.take_along_axis(s, (j + i)[None], axis=0)[0]
            accl += li
            acc2 += li * li
            idx = np.take_along_axis(order, (j + i)[None], axis=0)[0]   # (rows, W) frame index
            if colour:
                v = np.take_along_axis(blk, idx[None, ..., None].repeat(blk.shape[3], axis=-1), axis=0)[0]
            else:
                v = np.take_along_axis(blk, idx[None], axis=0)[0]
            acc += v.astype(np.float32)
        out[r0:r0 + rows] = acc / k
        if with_sigma:  # the window is tight in luminance: measure the spread there
            ml = accl / k
            sl = np.sqrt(np.maximum(acc2 / k - ml * ml, 0.0))
            spread[r0:r0 + rows] = sl[..., None] if colour else sl
    if not with_sigma:
        return out
    # std of a standard normal truncated to its central `fraction`: +-q with erf(q/sqrt2) = f
    f = k / n
    lo, hi = 0.0, 6.0
    for _ in range(60):
        q = 0.5 * (lo + hi)
        lo, hi = (q, hi) if erf(q / sqrt(2.0)) < f else (lo, q)
    tstd = sqrt(max(1.0 - 2.0 * q * exp(-q * q / 2.0) / sqrt(2.0 * pi) / max(f, 1e-9), 1e-6))
    # luminance noise -> per-channel noise (equal channels): sigma_lum = |w| sigma
    per_channel = float(np.sqrt(np.sum(np.array([0.114, 0.587, 0.299]) ** 2))) if colour else 1.0
    return out, spread / np.float32(tstd * per_channel)
