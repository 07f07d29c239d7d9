"""``mocap run``: one take from footage to a baked animation, fully automatic.

The stages, each in its own module, in the paper's order:

1. silhouettes and the visual hull of every frame, bottom-up segmentation of a spread of
   frames (``core.bottomup.frames.frame_stages``);
2. model acquisition on key frames chosen automatically among the registered ones
   (``core.acquisition``, paper Section 3); when too few frames register (four cameras,
   no plates) the average body at the hull's height, its girths fitted to the
   silhouettes of a first tracking pass (``core.tracking.refinement``), and an estimated
   background corrected where that pass saw the subject elsewhere;
3. tracking over the whole take, started and re-started from the bottom-up stage
   (``core.tracking``, paper Section 4);
4. the outputs of DESIGN.md: ``model.json``, ``poses.json``, ``joints.csv``,
   ``joints.trc``, ``report/``, ``summary.json``; the caller's ``finish`` hook adds more
   (the CLI bakes ``take.blend``, ``take.glb``, ``take.fbx``, ``take.bvh`` with Blender's
   ``bpy`` there: ``core`` never imports it).

Outputs are written into a hidden staging folder and moved into ``OUT`` only when the
run succeeded, so a failed run never replaces good outputs with half-written ones.
Progress goes to a callback ``progress(fraction, message)`` (the Blender operators' status
bar, or a tqdm bar on the command line).
"""
from __future__ import annotations

import json
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config import Config
from ..model.body_model import BodyModel
from ..vision.prepare import prepare_take
from .acquire import acquire_and_refine, refine_default_model
from .background_changes import (BACKGROUND_FILE, load_background_changes, save_background_changes,
                                 with_corrections)
from .checkpoint import Checkpoint
from .config import load_config
from .resume import model_for_run, track_resumable
from .staging import Staged, publish, stage_progress, tqdm_progress


__all__ = ["RunResult", "run_take", "acquire_to", "track_to", "write_tracking", "finish_poses", "tqdm_progress",
           "publish", "save_background_changes", "load_background_changes", "BACKGROUND_FILE",
           "refine_default_model", "acquire_and_refine"]


@dataclass
class RunResult:
    """What a run wrote and measured."""

    out_dir: Path
    outputs: dict = field(default_factory=dict)      # name -> path
    summary: dict = field(default_factory=dict)      # also written as summary.json
    seconds: dict = field(default_factory=dict)      # stage -> wall seconds

    def text(self) -> str:
        s = self.summary
        lines = [f"take {s.get('take')}: {s.get('frames')} frames, {s.get('cameras')} cameras"]
        for k, v in self.seconds.items():
            lines.append(f"  {k:<12} {v:7.1f} s")
        for k in ("acquisition", "tracking"):
            if k in s:
                lines.append(f"{k}: {s[k].get('line', '')}")
            if k == "acquisition" and (s.get(k) or {}).get("refinement"):
                lines.append(f"refinement: {s[k]['refinement'].get('line', '')}")
        if s.get("foot_contacts"):
            lines.append("foot contacts: " + ", ".join(f"{k} {v} frames" for k, v in s["foot_contacts"].items()))
        if s.get("message"):
            lines.append(f"warning: {s['message']}")
        if s.get("finish"):
            lines.append(f"blender: {s['finish']}")
        lines.append("outputs:")
        lines += [f"  {k:<12} {p}" for k, p in self.outputs.items()]
        return "\n".join(lines)


def acquire_to(take_path, out_dir, config: Config | None = None, *, progress=None, prep=None):
    """Acquire the take's body model (:func:`acquire_and_refine`) and write ``model.json``,
    the key-frame poses and the acquisition pictures into ``out_dir`` (atomically), and
    the background corrections the refinement made (``BACKGROUND_FILE``, for
    :func:`track_to`).
    Returns (Acquisition, model path).  ``progress(fraction, message)`` as in
    :func:`run_take`."""
    cfg = config or load_config()
    own = prep is None
    prep = prep or prepare_take(take_path, cfg)
    try:
        with Staged(out_dir) as staging:
            acq, _, info, models = acquire_and_refine(prep, cfg, staging, progress)
            if any(a is not b for a, b in zip(models, prep.models)):
                save_background_changes(staging / BACKGROUND_FILE, prep.models, models)
            (staging / "acquisition.json").write_text(json.dumps(info, indent=1, default=str))
            publish(staging, Path(out_dir))
        if progress is not None:
            progress(1.0, "done")
    finally:
        if own:
            prep.take.close()
    return acq, Path(out_dir) / "model.json"


def finish_poses(model, res, config: Config | None):
    """``res`` (a TrackResult) with its poses smoothed (``[smoothing]``) and its foot
    contacts detected and locked (``[contacts]``); the joints follow the poses (failed
    frames' stay NaN).  ``config`` None: ``res`` unchanged."""
    from ..animation.contacts import detect_contacts, lock_feet
    from ..animation.smoothing import smooth_poses, valid_mask

    if config is None or not (config.smoothing.enabled or config.contacts.enabled):
        return res
    seq = res.poses
    valid = valid_mask(seq)
    if config.smoothing.enabled:
        seq = smooth_poses(seq, config.smoothing)
    if config.contacts.enabled:
        J = model.joints_batch(seq.root_translation, seq.rotations, seq.shoulder_shift)
        J[~valid] = np.nan
        contacts = detect_contacts(J, seq.fps, config.contacts, up_axis=1 if config.take.up_axis == "y" else 2)
        if config.contacts.lock_feet:
            seq = lock_feet(model, seq, contacts, config.contacts, valid=valid)
        seq = replace(seq, contacts=contacts)
    joints = model.joints_batch(seq.root_translation, seq.rotations, seq.shoulder_shift)
    joints[~np.all(np.isfinite(np.asarray(res.joints)), axis=(1, 2))] = np.nan
    return replace(res, poses=seq, joints=joints)


def write_tracking(staging: Path, prep, model, res, config: Config | None = None):
    """joints.csv, joints.trc, poses.json and report/ of a tracked take into ``staging``;
    with ``config`` the poses are first finished (:func:`finish_poses`).  Returns the
    TrackResult written."""
    from ..io.joints import write_joints_csv, write_trc
    from ..model.poses import write_poses_json
    from ..tracking.report import write_report

    res = finish_poses(model, res, config)
    write_joints_csv(staging / "joints.csv", res.frames, res.joints)
    write_poses_json(staging / "poses.json", res.poses)
    write_trc(staging / "joints.trc", res.frames, res.joints, prep.take.fps)
    write_report(staging / "report", prep, model, res)
    return res


def track_to(take_path, model, out_dir, config: Config | None = None, *, progress=None, prep=None,
             initial_pose=None):
    """Track the take with ``model`` (a BodyModel or a model.json path) and write
    joints.csv, joints.trc, poses.json and report/ into ``out_dir`` (atomically).  The
    background corrections :func:`acquire_to` wrote (``BACKGROUND_FILE``, in ``out_dir``
    or beside the model.json) are applied when they belong to this take's background.
    Returns (TrackResult, poses.json path)."""
    from ..tracking.tracker import track

    cfg = config or load_config()
    folders = [out_dir] if isinstance(model, BodyModel) else [out_dir, Path(model).parent]
    model = model if isinstance(model, BodyModel) else BodyModel.load_json(model)
    own = prep is None
    prep = prep or prepare_take(take_path, cfg)
    take = prep.take
    try:
        prep = with_corrections(prep, *folders)
        with Staged(out_dir) as staging:
            res = track(prep, model, cfg.tracking, progress=progress, initial_pose=initial_pose)
            res = write_tracking(staging, prep, model, res, cfg)
            publish(staging, Path(out_dir))
    finally:
        if own:
            take.close()
    return res, Path(out_dir) / "poses.json"


def run_take(take_path, out_dir, config: Config | None = None, *, model_path=None, background_from=(),
             finish=None, progress=None, resume: bool = False, chunk_frames: int = 30) -> RunResult:
    """Run the whole pipeline on one take and write DESIGN.md's outputs into ``out_dir``.

    Parameters
    ----------
    take_path : path-like
        The take folder.
    out_dir : path-like
        Output folder; existing outputs are replaced only when this run succeeds.
    model_path : path-like, optional
        Use this ``model.json`` instead of acquiring one from the take.
    background_from : sequence of path-like
        Other takes of the same rig to estimate the background from (no plates).
    finish : callable(staging_dir, take) -> str, optional
        Runs on the staged outputs before they are published (the CLI bakes into Blender
        there); its one-line result goes into the summary as "finish".
    progress : callable(fraction, message), optional
    resume : bool
        Continue a run that was killed: the acquired model and the tracked chunks of
        frames kept in ``OUT/.checkpoint`` are reused (same take and configuration only).
    chunk_frames : int
        Frames per checkpointed chunk (:mod:`mocap.core.run.resume`: a resumed run writes
        exactly what an uninterrupted one does).
    """
    cfg = config or load_config()
    out = Path(out_dir)
    seconds: dict = {}
    report = progress or (lambda f, m="": None)
    with Staged(out) as staging:
        report(0.0, "background models and hull tables")
        with _timed(seconds, "prepare"):
            prep = prepare_take(take_path, cfg, background_from=background_from)
        try:
            summary = _take_summary(prep)
            ckpt = Checkpoint.open(out, cfg, take_path, resume=resume, chunk_frames=chunk_frames)
            with _timed(seconds, "acquisition"):
                model, prep, summary["acquisition"] = model_for_run(
                    prep, cfg, ckpt, staging, model_path=model_path, resume=resume,
                    progress=stage_progress(progress, 0.02, 0.35))
            with _timed(seconds, "tracking"):
                tracked, resumed = track_resumable(prep, model, cfg, ckpt, stage_progress(progress, 0.35, 0.9))
            written = write_tracking(staging, prep, model, tracked, cfg)
            summary.update(_tracking_summary(summary, tracked, written, resumed))
            if finish is not None:
                report(0.9, "Blender scene and exports")
                with _timed(seconds, "finish"):
                    summary["finish"] = finish(staging, prep.take)
        finally:
            prep.take.close()
        summary["seconds"] = {k: round(v, 2) for k, v in seconds.items()}
        (staging / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
        outputs = publish(staging, out)
        ckpt.finalise()
    report(1.0, "done")
    return RunResult(out, outputs, summary, seconds)


@contextmanager
def _timed(seconds: dict, name: str):
    """Add the wall time of the block to ``seconds[name]``."""
    t0 = time.perf_counter()
    yield
    seconds[name] = time.perf_counter() - t0


def _take_summary(prep) -> dict:
    take = prep.take
    return {"take": str(take.path), "cameras": take.camera_names, "frames": len(prep.frames),
            "fps": take.fps, "background": prep.background, "warnings": list(take.warnings)}


def _tracking_summary(summary: dict, tracked, written, resumed) -> dict:
    """What the summary says of the model's background corrections and the tracking:
    ``tracked`` as tracked (status, touching), ``written`` as written (finished poses)."""
    out = {}
    if (bg := ((summary["acquisition"].get("refinement") or {}).get("background") or {}).get("line")):
        out["background"] = f"{summary['background']}; {bg}"
    if resumed:
        out["resumed_frames"] = resumed
    failed = [int(f) for f, st in zip(tracked.frames, tracked.status) if st == "failed"]
    uncertain = sum(st == "uncertain" for st in tracked.status)
    out["status"] = "partial" if failed or uncertain else "ok"
    if failed or uncertain:
        out["message"] = (f"{len(failed)} of {len(tracked.status)} frames could not be tracked"
                          + (f" (first: frame {failed[0]})" if failed else "")
                          + (f", {uncertain} tracked with low confidence" if uncertain else "")
                          + "; poses.json marks them 'failed' / 'uncertain'")
    if seq_flags := tracked.poses.flags:
        out["touching_frames"] = int(sum("touching" in f for f in seq_flags))
    out["tracking"] = written.summary_dict()
    if written.poses.contacts is not None:
        out["foot_contacts"] = {f: int(written.poses.contacts[:, k].sum())
                                for k, f in enumerate(("r_foot", "l_foot"))}
    return out
