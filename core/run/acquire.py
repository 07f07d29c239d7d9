"""The take's body model: the paper's acquisition, and where it fell back on the average
body (too few registered frames), that body's girths fitted to the silhouettes of a first
tracking pass with the background corrected behind the subject.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import Config
from .staging import stage_progress

__all__ = ["acquire_and_refine", "refine_default_model"]


def acquire_and_refine(prep, cfg: Config, folder: Path, progress=None):
    """The take's body model: the acquisition (:func:`mocap.core.acquisition.stage.acquire_prepared`,
    written into ``folder``: model.json, key-frame poses, report pictures), and where it
    fell back on the average body, its girths refined (:func:`refine_default_model`;
    ``model.json`` then holds the refined model).  Returns (Acquisition, the model, the
    summary dict: the acquisition's, with "refinement", the background models: those the
    refinement corrected behind the subject, else ``prep.models``)."""
    from ..acquisition.stage import acquire_prepared

    refine = cfg.refinement.enabled
    acq = acquire_prepared(prep, cfg.acquisition, progress=stage_progress(progress, 0.0, 0.8 if refine else 1.0))
    acq.write(folder)
    model, info, models = acq.model, acq.summary_dict(), list(prep.models)
    if acq.method == "default" and refine:
        ref = refine_default_model(prep, model, cfg, stage_progress(progress, 0.8, 1.0))
        model = ref.model
        model.save_json(Path(folder) / "model.json")
        info["refinement"] = ref.summary_dict()
        if ref.background is not None:
            models = list(ref.background)
        txt = Path(folder) / "summary.txt"
        if txt.is_file():
            lines = [ref.background_line, ref.message] if ref.background is not None else [ref.message]
            txt.write_text(txt.read_text().rstrip("\n") + "\n" + "\n".join(lines) + "\n")
    return acq, model, info, models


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
