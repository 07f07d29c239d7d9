"""The take's body model: the paper's acquisition; then its stature and bone lengths
fitted to the silhouettes of the frames it examined (``[bone_lengths]``,
:mod:`mocap.core.tracking.bone_lengths`), starting from the average body where bottom-up
registered too few frames; and where the model is the average body's, its girths fitted
to the silhouettes of a first tracking pass with the background corrected behind the
subject.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import Config
from .staging import stage_progress

__all__ = ["acquire_and_refine", "refine_default_model", "fit_lengths"]


def acquire_and_refine(prep, cfg: Config, folder: Path, progress=None):
    """The take's body model: the acquisition (:func:`mocap.core.acquisition.stage.acquire_prepared`,
    written into ``folder``: model.json, key-frame poses, report pictures), its bone
    lengths fitted to the silhouettes (:func:`fit_lengths`, where ``[bone_lengths]
    enabled``), and where it fell back on the average body, its girths refined
    (:func:`refine_default_model`; ``model.json`` then holds the refined model).

    With ``[bone_lengths]`` enabled, too few frames registered by bottom-up no longer
    stop the acquisition: the average body at the hull's stature is the start, and only
    when the silhouettes register too few frames either (and ``[acquisition]
    fallback_default_model`` is off) does it stop, saying both counts.

    Returns (Acquisition, the model, the summary dict: the acquisition's, with
    "bone_lengths" and "refinement", the background models: those the refinement
    corrected behind the subject, else ``prep.models``)."""
    from ..acquisition.config import AcquisitionError
    from ..acquisition.stage import acquire_prepared

    refine = cfg.refinement.enabled
    lengths = cfg.bone_lengths.enabled
    acfg = cfg.acquisition
    if lengths and not acfg.fallback_default_model:
        acfg = replace(acfg, fallback_default_model=True)
    hi = 0.4 if lengths else (0.8 if refine else 1.0)
    acq = acquire_prepared(prep, acfg, progress=stage_progress(progress, 0.0, hi))
    model, info, models = acq.model, acq.summary_dict(), list(prep.models)
    notes = []
    if lengths:
        fit = fit_lengths(prep, acq, cfg, stage_progress(progress, hi, 0.8 if refine else 1.0))
        info["bone_lengths"] = fit.summary_dict()
        if acq.method == "default" and fit.model is fit.initial_model and not cfg.acquisition.fallback_default_model:
            from ..acquisition.stage import _rejections, _too_few

            err = _too_few(acq.n_registered, acq.n_frames, cfg.acquisition.min_key_frames,
                           _rejections(getattr(acq, "_results", [])), where=f"{Path(str(prep.take.path))}: ")
            raise AcquisitionError(f"{err}\nThe silhouettes did not make up for it: {fit.message}.")
        model = fit.model
        notes.append(fit.message)
        if acq.method == "default" and model is not fit.initial_model:
            acq = _with_model(acq, model, method="silhouettes")
    acq.write(folder)
    if model is not acq.model:
        model.save_json(Path(folder) / "model.json")
        write_length_report(fit, prep, Path(folder) / "report")
        # the key-frame model's fit: poses.json and the key-frame pictures stay the key
        # frames', the summary's stature and lengths are the fitted model's (model.json's)
        acq = _with_model(acq, model)
        (Path(folder) / "summary.txt").write_text(acq.summary() + "\n")
    if lengths:
        # the summary says what the model now is ("silhouettes", not "default"; the
        # fitted stature and lengths)
        info = {**acq.summary_dict(), "bone_lengths": info["bone_lengths"]}
    if acq.method in ("default", "silhouettes") and refine:
        ref = refine_default_model(prep, model, cfg, stage_progress(progress, 0.8, 1.0))
        model = ref.model
        model.save_json(Path(folder) / "model.json")
        info["refinement"] = ref.summary_dict()
        if ref.background is not None:
            models = list(ref.background)
        notes += [ref.background_line, ref.message] if ref.background is not None else [ref.message]
    txt = Path(folder) / "summary.txt"
    if notes and txt.is_file():
        txt.write_text(txt.read_text().rstrip("\n") + "\n" + "\n".join(notes) + "\n")
    return acq, model, info, models


def _with_model(acq, model, **changes):
    """``acq`` (an Acquisition) with ``model`` and its stature (and ``changes``), keeping
    what its report reads."""
    new = replace(acq, model=model, stature_m=model.stature, **changes)
    for a in ("_results", "_prep", "_config"):
        if hasattr(acq, a):
            object.__setattr__(new, a, getattr(acq, a))
    return new


def fit_lengths(prep, acq, cfg: Config, progress=None):
    """The acquired (or average) body's stature and bone lengths fitted to the
    silhouettes of up to ``[bone_lengths] frames`` of the frames the acquisition examined
    (:func:`mocap.core.tracking.bone_lengths.fit_bone_lengths`; their bottom-up results
    give a second start for each frame's pose).  Returns its BoneLengthFit."""
    from dataclasses import replace as dc_replace

    from ..bottomup.frames import frame_stages
    from ..tracking.bone_lengths import fit_bone_lengths, progress_steps, spread

    bcfg = cfg.bone_lengths
    examined = cfg.acquisition.frames_to_examine(prep.frames)
    results = list(getattr(acq, "_results", []) or [None] * len(examined))
    by_frame = dict(zip(examined, results))
    chosen = spread(examined, bcfg.frames)
    total = progress_steps(len(chosen), bcfg)
    done = [0]

    def step(n=1):
        done[0] += n
        if progress is not None:
            progress(min(done[0] / total, 1.0), "bone lengths from the silhouettes")

    frames = [dc_replace(fr, bottom_up=by_frame.get(fr.frame), masks=subject_silhouettes(prep, fr, cfg))
              for fr in frame_stages(prep, chosen, bottom_up=False)]
    # beside the key-frame acquisition's model, the average body: on real bodies the
    # bottom-up skeletons' joints can be further off than the average proportions
    from ..model.anthropometry import default_model

    alts = [default_model(acq.model.stature)] if acq.method == "acquired" else []
    return fit_bone_lengths(acq.model, prep.rig, frames, bcfg, cfg.tracking, floor_z_m=cfg.visual_hull.floor_z_m,
                            alternatives=alts, progress=step)


def subject_silhouettes(prep, fr, cfg: Config) -> list:
    """A frame's silhouettes cut to its subject (:func:`mocap.core.vision.subject.subject_masks`),
    as the tracker explains them with ``[tracking] subject_masks``: the masks of the
    background subtraction hold clutter the carving removed (on footage without plates,
    the Pose2Sim demo, the model's IoU with the raw masks was 0.39-0.49 where the cut
    masks give 0.7-0.8).  The raw masks where that is off or the frame has no subject."""
    from ..vision.subject import subject_masks

    if not cfg.tracking.subject_masks or fr.voxels is None or not fr.voxels.count:
        return list(fr.masks)
    full = prep.carver.carve_frame(fr.masks, allow_empty=True).voxels
    return subject_masks(prep.rig, fr.masks, full, fr.voxels)


def write_length_report(fit, prep, folder: Path) -> None:
    """``bone_lengths_profiles.png`` (mean IoU over each trial length) and the fitted
    model over the images of a few registered frames (``bone_lengths_model_NNNNNN.png``)."""
    from ..io.images import save_png
    from ..tracking.bone_lengths import plot_profiles
    from ..acquisition.report import model_over_images

    folder.mkdir(parents=True, exist_ok=True)
    if fit.profiles:
        plot_profiles(fit, folder / "bone_lengths_profiles.png")
    ok = [i for i, r in enumerate(fit.registered) if r and fit.poses[i] is not None]
    for i in ok[:: max(1, len(ok) // 3)][:3]:
        from ..io.frames import read_frame

        f = fit.frames[i]
        sheet = model_over_images(fit.model, fit.poses[i], prep.rig, read_frame(prep.take, f, prep.scale),
                                  title=f"frame {f}: bone lengths fitted to the silhouettes (IoU {fit.confidences[i]:.2f})")
        save_png(folder / f"bone_lengths_model_{f:06d}.png", sheet)


def refine_default_model(prep, model, cfg: Config, progress=None):
    """The average body (the acquisition's fallback) with its girths fitted to the
    silhouettes (:func:`mocap.core.tracking.refinement.refine_from_track`) of a first tracking pass
    over every ``[refinement] track_stride``-th frame; where the background was estimated
    without plates, it is first corrected behind that pass's subject
    (:func:`mocap.core.tracking.refinement.reseen_background`; ``.background`` of the result; the
    girths are measured against it), then ``background_rounds - 1`` times more behind the
    subject of another such pass with the refined model.  Returns a
    :class:`mocap.core.tracking.refinement.Refinement` (the model unchanged, and why, when the
    first pass finds no pose or too few usable frames)."""
    from ..tracking.refinement import Refinement, refine_from_track, reseen_background
    from ..tracking.tracker import TrackingError, track

    rcfg = cfg.refinement
    frames = list(prep.frames)[::rcfg.track_stride]
    original = list(prep.models)
    rounds = rcfg.background_rounds if any(getattr(m, "estimated", False) for m in prep.models) else 0
    # progress: the first pass, the girths, then the further rounds' passes
    span = 0.5 if rounds > 1 else 0.7
    try:
        first = track(prep, model, cfg.tracking, frames=frames, progress=stage_progress(progress, 0.0, span) or False)
    except TrackingError as exc:
        return Refinement(model, model, message=f"average body kept: the first tracking pass found no pose ({exc})")
    ref = None
    models = list(prep.models)
    n_bg = 0
    for r in range(rounds):
        if r > 0:
            # the next round's pass: the refined model against the corrected background
            # covers the subject more tightly and more of the background shows
            try:
                lo = 0.7 + 0.3 * (r - 1) / (rounds - 1)
                first = track(prep, ref.model, cfg.tracking, frames=frames,
                              progress=stage_progress(progress, lo, lo + 0.3 / (rounds - 1)) or False)
            except TrackingError:
                break
        found, _, n = reseen_background(prep, model if ref is None else ref.model, first, rcfg,
                                        progress=stage_progress(progress, span, span + 0.05) if r == 0 else None)
        if not n:
            break
        n_bg = max(n_bg, n)
        models = found
        prep = replace(prep, models=list(models))
        if ref is None:
            ref = refine_from_track(prep, model, first, rcfg, progress=stage_progress(progress, span + 0.05, 0.7))
    if ref is None:
        ref = refine_from_track(prep, model, first, rcfg, progress=stage_progress(progress, 0.7, 1.0))
    if n_bg:
        ref.background, ref.background_frames = tuple(models), n_bg
        ref.background_seen = {
            cam.name: float(np.any(np.atleast_3d(a.mean != b.mean), axis=2).mean())
            for cam, a, b in zip(prep.rig, original, models) if a is not b}
    return ref
