"""Model acquisition from key frames (paper Section 3, second part; Figures 7, 9, 10).

From the bottom-up results of a take (registered voxels and skeletons, Section 3 first
part) we estimate a subject-specific body model and the pose at each key frame, with no
prior measurement of the subject.  The only prior knowledge is the body graph
(:data:`mocap.core.model.body_model.SEGMENTS`), the anthropometric ratios of stature to long
bone lengths (:data:`mocap.core.model.anthropometry.ANTHROPOMETRIC_RATIOS`, the same table the
skeleton stage uses) and the approximate positions of the shoulder, neck and hip joints
relative to the trunk (those of :func:`mocap.core.model.anthropometry.default_model`).

The steps (Figure 7):

1. choose ~20 key frames where the registration succeeded (:func:`select_key_frames`),
   spread in time and in pose;
2. estimate the stature from the limb lengths of the key-frame skeletons with the
   anthropometric ratios; build basic skeletons (default models) over a range of
   statures around it and keep the one that best fits the key-frame skeletons;
3. iterate: the pose per key frame that minimises the skeleton-model fitting error
   (:func:`fit_pose_to_joints`) <-> the joint locations (bone lengths, shoulder and hip
   positions in the trunk) that minimise it over all key frames (Figure 9);
4. initial super-quadric parameters of every segment from its registered voxels
   (radii from the voxels' distances to the segment axis);
5. iterate: the pose per key frame that minimises the voxel-model fitting error <-> the
   super-quadric parameters (x0, y0 and the taper s) that minimise it (Figure 10).

Beyond the paper, for bottom-up skeletons computed from real visual hulls: joints that
are guesses or gross errors are not used (elbows / knees placed only by the
anthropometric fraction, distal joints of bones far off their length over the key
frames, joints far off the best basic skeleton's fit; frames far off it are dropped);
the ankles of feet on the floor are put at the anthropometric ankle height above it
(the hull swells above the feet); the shoulders stay at their anthropometric place in
the trunk (bottom-up puts them too far out along the arm); elbows found by a pinch or
bend of a straight arm's chain give only the upper arm's direction where enough elbows
were found where the segments' axes meet, and those are weighted by sin^2 of the bend
(their error along the arm grows as cot(bend)); the ankles of raised feet (short along
the shank: the foot lies across the leg's chain) give only the shank's direction where
enough ankles were put above the floor; the voxel-model loop also refines the joint
locations, and once it has converged the upper arms' lengths are set at the minimum of
the voxel-model error over the length with the arm's poses re-fitted at every trial
length (:func:`profile_bone_lengths`: the alternation alone holds a length where it
starts).  Each is a setting of :class:`AcquisitionConfig`.

The voxel-model fitting error is a fast radial residual: each registered voxel is put
into its segment's frame, and its distance from the segment's axis is compared with the
super-quadric's profile at the voxel's height along the segment (in the direction of the
voxel).  :func:`radial_residuals` computes it vectorised; the exact surface distance
(:meth:`BodyModel.surface_distance`) is its reference in the tests.  Voxels within
``joint_zone`` limb radii of a limb joint are left out (the two segments' voxels mix
there, and the hull fills the crook of a bend), and the joint locations stay within
``voxel_joint_max_move_m`` of the skeleton model's.  The taper of each segment is pulled
weakly (``taper_weight``) towards the average body's, the same anchor every round (a
pull towards the previous round's taper let phantom volume near a distal joint widen
the shanks towards the ankle a little more each round, x0 shrinking with it).

**The hull loss** (voxels from silhouettes, :func:`acquire_prepared`).  A visual hull is
a superset of the body: its surface is the body's only where some camera's silhouette
edge bounds it, and only in the direction across the limb's image, n_c = axis x (voxel -
camera centre).  A limb along the cameras' line of sight or seen against the trunk keeps
phantom volume (a ring of cameras at an outstretched arm's height bounds it up and down
but hardly front to back).  So a voxel counts as the body's surface ("tight",
:func:`_tight`) where it lies on the edge of a camera's silhouette
(:func:`silhouette_edges`) and its direction from its segment's axis is within
``tight_deg`` of that camera's n_c; the residuals of voxels outside the model go through
a Cauchy loss (scale ``robust_voxels``: the phantom volume is a heavy tail) and, where
not tight, are weighted ``outside_weight``: the hull is then mostly an upper bound there.
Voxels inside the model keep the plain residual (the model must not leave the hull).  A
weak pull (``aspect_weight``) towards the average body's cross-section shape decides
the directions that no silhouette bounds, and the boundary voxels' depth under the
surface is half a voxel less the carving's silhouette growth (``tolerance_px`` pixels).
A limb's tight voxels are fitted along the normal of the silhouette plane that bounds
them (``tangent_planes``, :func:`tight_planes`): a few cameras' planes cut the limb's
cross-section into a polygon whose corners lie outside it, so the distance along the
voxel's own direction overestimates the radii (most where few cameras bound a limb,
e.g. an upper arm's depth).  The depth of a boundary voxel's centre under the surface
is half a voxel times the largest grid-axis component of the surface normal
(``depth_from_normal``, :func:`voxel_depths`; half a voxel holds only under a face of
the grid).  With ``floor_ankles`` the model's soles lie the anthropometric ankle height
below its ankles, as far as the key-frame ankles were put above the floor.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..model.anthropometry import ANTHROPOMETRIC_RATIOS as _AR
from ..bottomup.eigenspace import blas_limit
from .config import AcquisitionConfig, AcquisitionError
from .frame_voxels import silhouette_edges
from .key_frames import select_key_frames
from .pose_fit import _J
from .result import Acquisition
from .skeleton_fit import (direction_only_ankles, direction_only_elbows, elbow_weights, floored_ankles,
                           fit_skeleton_model, stature_from_limbs)
from .voxel_fit import fit_voxel_model

__all__ = ['acquire', 'acquire_prepared', 'progress_total', 'fallback_acquisition', 'stature_from_hull_heights',
           'stature_from_hull_and_poses']


# --------------------------------------------------------------------------------------
# The whole acquisition
# --------------------------------------------------------------------------------------

def _rejections(results: Sequence) -> dict:
    out: dict = {}
    for r in results:
        if r is None:
            reason = "no voxels (empty visual hull)"
        elif r.ok:
            continue
        else:
            reason = _reason_kind(r.reason or "not registered")
        out[reason] = out.get(reason, 0) + 1
    return out


def _reason_kind(reason: str) -> str:
    """A bottom-up rejection reason without its numbers (the part before a colon, with
    parenthesised details dropped), so that like reasons count together."""
    import re

    head = reason.split(":", 1)[0]
    return re.sub(r"\s*\([^)]*\)", "", head).strip() or reason


def _too_few(n_ok: int, n_total: int, need: int, rejected: dict, where: str = "") -> AcquisitionError:
    lines = [f"{where}model acquisition needs at least {need} key frames where bottom-up "
             f"registration succeeded; found {n_ok} of {n_total} frames."]
    if rejected:
        lines.append("Frames were rejected because:")
        for reason, c in sorted(rejected.items(), key=lambda kv: -kv[1]):
            lines.append(f"  {c:4d} x {reason}")
    lines.append("Use a take where the subject holds the arms and legs away from the body "
                 "for a while (a range-of-motion start), examine more frames "
                 "([acquisition] frame_stride = 1), or lower [acquisition] min_key_frames; "
                 "or accept the average body scaled to the subject's hull height "
                 "(--set acquisition.fallback_default_model=true), which is not the subject's shape.")
    return AcquisitionError("\n".join(lines))


def acquire(results: Sequence, config: AcquisitionConfig = AcquisitionConfig(), *,
            progress=None, frame_numbers: Sequence[int] | None = None,
            views: Sequence | None = None) -> Acquisition:
    """Acquire the subject's body model from bottom-up results (paper Section 3, Figure 7).

    Parameters
    ----------
    results : sequence of BottomUpResult (None for frames without voxels)
    config : AcquisitionConfig
    progress : callable(int), optional
        Called with a number of steps done (a progress bar's ``update``); the total is
        :func:`progress_total`.
    frame_numbers : sequence of int, optional
        Take frame number of each result (default 0, 1, ...).
    views : sequence, optional
        Per result, (edge (N0, C) bool over its voxels (or ``np.packbits`` of it along
        the cameras), camera centres (C, 3), silhouette growth metres) or None: voxels
        from silhouettes, fitted with the hull loss (:func:`fit_voxel_model`; the hull
        bounds the body only where a silhouette edge does).  Without it all voxels are
        taken as the body's surface (exact voxelisations): plain least squares.

    Returns
    -------
    Acquisition

    Raises
    ------
    AcquisitionError
        Fewer than ``config.min_key_frames`` registered frames.
    """
    with blas_limit(1):
        return _acquire(list(results), config, progress, frame_numbers,
                        None if views is None else list(views))


def _acquire(results, config, progress, frame_numbers, views=None) -> Acquisition:
    rejected = _rejections(results)
    keys = select_key_frames(results, config.n_key_frames)
    n_ok = sum(1 for r in results if r is not None and r.ok)
    if len(keys) < config.min_key_frames:
        raise _too_few(n_ok, len(results), config.min_key_frames, rejected)
    frames = list(range(len(results))) if frame_numbers is None else [int(f) for f in frame_numbers]
    kres = [results[k] for k in keys]
    J = np.stack([r.joints for r in kres])
    # an elbow or knee placed at its anthropometric fraction of the chain ("ratio": the
    # limb showed neither a pinch nor a bend there) is a guess, not a measurement
    for k, r in enumerate(kres):
        methods = getattr(r.skeleton, "methods", {}) or {}
        for name, how in methods.items():
            if how == "ratio" and name in ("r_elbow", "l_elbow", "r_knee", "l_knee"):
                J[k, _J[name]] = np.nan
    dir_only = direction_only_elbows(kres, config.axes_elbows_min)
    kept = np.where(dir_only[..., None], J, np.nan)
    J[dir_only] = np.nan            # lengths (the stature estimates) without them
    foot_h = None
    if config.floor_ankles:
        # the soles lie as far below the ankles as the ankles were put above the floor
        foot_h = _AR["ankle_height"] * stature_from_limbs(J)
        J, floored = floored_ankles(J, kres)
        loose = direction_only_ankles(J, floored, config.floor_ankles_min)
        kept = np.where(loose[..., None], J, kept)
        dir_only = dir_only | loose
    J = np.where(dir_only[..., None], kept, J)
    jw = elbow_weights(J, kres) if config.elbow_bend_weights else None
    model, poses, skel_rms, H0, hist_s, keep = fit_skeleton_model(J, config, progress=progress,
                                                                  joint_weights=jw,
                                                                  direction_only=dir_only)
    if not keep.all():
        rejected = dict(rejected)
        rejected["skeleton far from any body-model pose (key frame dropped)"] = int((~keep).sum())
        keys = [k for k, ok in zip(keys, keep) if ok]
        kres = [r for r, ok in zip(kres, keep) if ok]
    skel_poses = poses
    kviews = None if views is None else [views[k] for k in keys]
    if kviews is not None and any(v is None for v in kviews):
        kviews = None
    model, poses, rms, hist_v, initial = fit_voxel_model(model, kres, poses, config, progress=progress,
                                                         views=kviews, foot_height_m=foot_h)
    return Acquisition(model=model, key_frames=keys, poses=poses, stature_m=model.stature,
                       stature_estimate_m=H0, skeleton_residual_m=skel_rms, residual_m=rms,
                       rejected=rejected, n_frames=len(results),
                       history={"skeleton": hist_s, "voxels": hist_v},
                       frames=[frames[k] for k in keys], initial_model=initial,
                       skeleton_poses=skel_poses, n_registered=n_ok)


def progress_total(config: AcquisitionConfig = AcquisitionConfig()) -> int:
    """Steps :func:`acquire` reports at most (stature search, skeleton and shape rounds,
    the profiled bones and the round after them)."""
    profile = ((len(config.profile_bones) * (1 if config.symmetric else 2) + 1) * config.profile_rounds
               if config.profile_bones else 0)
    return config.stature_steps + config.skeleton_iterations + max(config.shape_iterations, 1) + profile


# --------------------------------------------------------------------------------------
# A take, end to end (``mocap acquire TAKE --out DIR``)
# --------------------------------------------------------------------------------------

def _bar(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:                                    # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, unit="step", leave=True)


def acquire_prepared(prep, config: AcquisitionConfig | None = None, *, progress=None,
                     bars: bool = False) -> Acquisition:
    """Acquire the body model of a prepared take (:func:`mocap.core.vision.prepare.prepare_take`).

    Runs silhouettes, the visual hull and bottom-up on the frames of the take's selection
    that :meth:`AcquisitionConfig.frames_to_examine` picks, then :func:`acquire`.  The result keeps
    the bottom-up results and the take so that :meth:`Acquisition.write` can draw the
    report.

    Parameters
    ----------
    prep : PreparedTake
    config : AcquisitionConfig, optional
        Default: ``prep.config.acquisition``.
    progress : callable(fraction, message=""), optional
        Called with the fraction done (0..1).
    bars : bool
        Show tqdm progress bars on stderr.

    Raises
    ------
    AcquisitionError
        Too few registered frames (the message counts the bottom-up rejection reasons).
    """
    from pathlib import Path

    from ..bottomup.frames import frame_stages

    acfg: AcquisitionConfig = config if config is not None else prep.config.acquisition
    frames = acfg.frames_to_examine(prep.frames)
    results, numbers, heights, views = [], [], [], []
    centres = np.stack([np.asarray(cam.center, dtype=np.float64) for cam in prep.rig])
    bar = _bar(len(frames), "bottom-up", bars)
    try:
        for j, fr in enumerate(frame_stages(prep, frames)):
            results.append(fr.bottom_up)
            numbers.append(fr.frame)
            bu = fr.bottom_up
            views.append(_view(bu, prep, fr, centres) if (bu is not None and bu.ok and acfg.hull_loss)
                         else None)
            if fr.voxels is not None and fr.voxels.count:
                z = np.asarray(fr.voxels.centres)[:, 2]
                heights.append(float(z.max() - z.min() + fr.voxels.voxel_size))
            n_ok = sum(1 for r in results if r is not None and r.ok)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(registered=n_ok)
            if progress is not None:
                progress(0.6 * (j + 1) / max(len(frames), 1), f"bottom-up: {n_ok} registered")
    finally:
        if bar is not None:
            bar.close()
    if results and not heights and all(r is None for r in results):
        raise AcquisitionError(f"{Path(str(prep.take.path))}: no subject found in any frame: the visual hull is "
                               f"empty in all {len(results)} frames examined (the silhouettes match the "
                               "background); check that the subject is in view of the cameras, that "
                               "background/ holds plates of the empty scene and that the calibration "
                               "matches the videos")
    n_ok = sum(1 for r in results if r is not None and r.ok)
    if n_ok < acfg.min_key_frames:
        if not (acfg.fallback_default_model and heights):
            raise _too_few(n_ok, len(results), acfg.min_key_frames, _rejections(results),
                           where=f"{Path(str(prep.take.path))}: ")
        acq = fallback_acquisition(heights, results, n_ok)
        object.__setattr__(acq, "_results", results)
        object.__setattr__(acq, "_prep", prep)
        object.__setattr__(acq, "_config", acfg)
        if progress is not None:
            progress(1.0, "default model (too few registered frames)")
        return acq
    total = progress_total(acfg)
    done = [0]
    bar = _bar(total, "acquisition", bars)

    def step(n=1):
        done[0] += n
        if bar is not None:
            bar.update(n)
        if progress is not None:
            progress(0.6 + 0.4 * min(done[0] / total, 1.0), "model acquisition")

    try:
        acq = acquire(results, acfg, progress=step, frame_numbers=numbers,
                      views=views if acfg.hull_loss else None)
    finally:
        if bar is not None:
            bar.close()
    object.__setattr__(acq, "_results", results)
    object.__setattr__(acq, "_prep", prep)
    object.__setattr__(acq, "_config", acfg)
    return acq


def _view(bu, prep, fr, centres: np.ndarray) -> tuple:
    """(edge (N0, C) packed with ``np.packbits`` along the cameras, camera centres (C, 3),
    silhouette growth metres) of a registered frame: the voxels on each camera's
    silhouette edge (:func:`silhouette_edges`), and
    how far the carving's inside tolerance grows the silhouettes on average (its
    ``tolerance_px`` pixels at the subject's distance)."""
    P = np.asarray(bu.voxels.centres)
    with blas_limit(1):                  # the same edges run to run (thresholded)
        edge = silhouette_edges(P, bu.voxels.voxel_size, prep.rig, fr.masks, skip=set(fr.missing))
    c = P.mean(axis=0)
    tol = float(getattr(prep.config.visual_hull, "tolerance_px", 0.0))
    grow = tol * float(np.mean([np.linalg.norm(c - cam.center) / cam.K[0, 0] for cam in prep.rig]))
    return np.packbits(edge, axis=1), centres, grow


def _largest_cluster(h: np.ndarray, window_m: float) -> np.ndarray:
    """Indices into ``h`` (finite, > 0.5 m) of the most values within ``window_m`` of each
    other; ties go to the window nearest the median.  Empty where no value is usable."""
    keep = np.flatnonzero(np.isfinite(h) & (h > 0.5))
    if keep.size == 0:
        return keep
    order = keep[np.argsort(h[keep], kind="stable")]
    v = h[order]
    lo = np.searchsorted(v, v - window_m, side="left")
    hi = np.searchsorted(v, v + window_m, side="right")
    count = hi - lo
    best = np.flatnonzero(count == count.max())
    i = best[np.argmin(np.abs(v[best] - np.median(v)))]
    return order[lo[i]:hi[i]]


def stature_from_hull_heights(heights_m, window_m: float = 0.02) -> float:
    """The subject's stature from the vertical extents of its visual hull (metres): the
    mean of the most frames whose heights lie within ``window_m`` of each other (the
    standing frames; ties go to the window nearest the median), limited to 1.4 .. 2.1 m.

    A hull is as tall as the standing body where the head's top and the soles bound it,
    taller with the arms raised overhead, shorter when bending or crouching; a
    range-of-motion take has all three (the 90th percentile, used before, took a
    1.62 m subject with its arms up for 1.92 m), and the standing frames agree with each
    other within a voxel or two."""
    h = np.asarray(heights_m, dtype=np.float64).ravel()
    idx = _largest_cluster(h, window_m)
    if idx.size == 0:
        return 1.75
    return float(np.clip(h[idx].mean(), 1.4, 2.1))


def stature_from_hull_and_poses(heights_m, extents_m, stature_m: float, window_m: float = 0.02) -> float:
    """The stature from the hull heights of frames whose poses are known (metres):
    ``extents_m`` is each frame's vertical extent of a body model of stature ``stature_m``
    registered in that frame (NaN where none was).

    Where the frames of the hull heights' largest cluster (:func:`stature_from_hull_heights`)
    stand upright, their model extents within ``window_m`` of the model's stature on
    average, that cluster's height is the stature.  A take without upright frames (an
    exercise that bends throughout) has its cluster below the stature: each frame's hull
    height is then scaled by how much its registered pose shortens the model
    (``stature_m / extent``), and the stature is the largest cluster of those."""
    h = np.asarray(heights_m, dtype=np.float64).ravel()
    e = np.asarray(extents_m, dtype=np.float64).ravel()
    if h.shape != e.shape:
        raise ValueError(f"{h.size} hull heights but {e.size} model extents")
    idx = _largest_cluster(h, window_m)
    if idx.size == 0:
        return 1.75
    posed = idx[np.isfinite(e[idx])]
    if posed.size == 0 or np.mean(stature_m - e[posed]) <= window_m:
        return float(np.clip(h[idx].mean(), 1.4, 2.1))
    ok = np.isfinite(e) & (e > 0.5)
    return stature_from_hull_heights(np.where(ok, h * stature_m / np.where(ok, e, 1.0), np.nan), window_m)


def fallback_acquisition(heights_m, results: Sequence, n_registered: int) -> Acquisition:
    """The average body (:func:`mocap.core.model.anthropometry.default_model`) at the stature of
    :func:`stature_from_hull_heights`, for takes where bottom-up registers too few frames
    for the paper's acquisition (Section 3).  ``method`` is "default": it is not the
    subject's own model, and the summary says so."""
    from ..model.anthropometry import default_model

    H = stature_from_hull_heights(heights_m)
    model = default_model(H)
    return Acquisition(model=model, key_frames=[], poses=[], stature_m=model.stature,
                       stature_estimate_m=H, skeleton_residual_m=float("nan"), residual_m=float("nan"),
                       rejected=_rejections(results), n_frames=len(results), n_registered=int(n_registered),
                       method="default")
