"""Checkpoint and resume for ``mocap run``: its two long stages keep what they finish in
``OUT/.checkpoint`` (:class:`mocap.core.run.checkpoint.Checkpoint`), so that a run that
was killed continues where it stopped (same take and configuration only) and writes
exactly what an uninterrupted one does.

* :func:`model_for_run`: the acquired model (with the background corrections its
  refinement made) enters the checkpoint only when complete;
* :func:`track_resumable`: tracking in chunks of frames, each chunk going on from the
  last poses of the chunk before as read back from the checkpoint, in every run.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import replace

import numpy as np

from ..model.body_model import SEGMENTS, BodyModel, Pose
from ..model.poses import PoseSequence
from ..tracking.tracker import Continuation, TrackingError, TrackResult, track
from .acquire import acquire_and_refine
from .background_changes import BACKGROUND_FILE, save_background_changes, with_corrections
from .checkpoint import run_chunked

__all__ = ["model_for_run", "track_resumable"]


def model_for_run(prep, cfg, ckpt, staging, *, model_path=None, resume: bool = False, progress=None):
    """The body model that a run tracks with: ``model_path``'s, else the checkpoint's when
    resuming, else acquired now (:func:`mocap.core.run.acquire.acquire_and_refine`) and put
    into the checkpoint.  The model and its acquisition files are copied into ``staging``.
    Returns (model, ``prep`` with the background corrections that go with the model, the
    acquisition's summary dict)."""
    acq_dir = ckpt.folder / "acquisition"
    if model_path is not None:
        model = BodyModel.load_json(model_path)
        model.save_json(staging / "model.json")
        return model, prep, {"line": f"model from {model_path}"}
    if resume and (acq_dir / "model.json").is_file() and (acq_dir / "acquisition.json").is_file():
        model = BodyModel.load_json(acq_dir / "model.json")
        info = json.loads((acq_dir / "acquisition.json").read_text())
        info["resumed"] = True
        prep = with_corrections(prep, acq_dir)
    else:
        tmp = ckpt.folder / ".acquisition.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        _, model, info, models = acquire_and_refine(prep, cfg, tmp, progress)
        if any(a is not b for a, b in zip(models, prep.models)):
            save_background_changes(tmp / BACKGROUND_FILE, prep.models, models)
            prep = replace(prep, models=list(models))
        (tmp / "acquisition.json").write_text(json.dumps(info, indent=1, default=str))
        shutil.rmtree(acq_dir, ignore_errors=True)
        os.replace(tmp, acq_dir)         # the checkpoint has the model only when complete
    for p in acq_dir.iterdir():
        if p.name not in ("acquisition.json", BACKGROUND_FILE):
            (shutil.copytree if p.is_dir() else shutil.copy2)(p, staging / p.name)
    return model, prep, info


def _shift(rec) -> np.ndarray:
    """A checkpoint record's shoulder shifts (records written before the girdle: none)."""
    return np.asarray(rec["shoulder_shift"]) if "shoulder_shift" in rec else np.zeros((2, 3))


def track_resumable(prep, model, cfg, ckpt, progress):
    """Track the take chunk by chunk through the checkpoint (``ckpt``: its chunks of
    frames); returns (TrackResult, frames taken from the checkpoint)."""

    frames = list(prep.frames)
    n = len(frames)
    index = {f: i for i, f in enumerate(frames)}
    done = [0]
    t0 = time.perf_counter()

    def pose_of(rec):
        return Pose(rec["root_translation"], rec["rotations"], _shift(rec))

    def process(chunk, previous):
        # the chunk goes on from the last two poses before it (the tracker's pose and
        # motion), read back from the checkpoint, so that the track joins them; after a
        # failed frame it starts afresh
        follow = None
        if previous is not None and str(previous["status"]) != "failed":
            before = None
            k = index[chunk[0]] - 2
            if str(previous["status"]) != "reinitialised" and k >= 0 and frames[k] in ckpt:
                rec = ckpt.load(frames[k])
                before = None if str(rec["status"]) == "failed" else pose_of(rec)
            follow = Continuation(int(frames[index[chunk[0]] - 1]), pose_of(previous), before)
        base = done[0]
        sub = None if progress is None else (lambda f, m="": progress((base + f * len(chunk)) / n, m))
        try:
            r = track(prep, model, cfg.tracking, follow=follow, frames=chunk, progress=sub)
        except TrackingError:                # no first pose anywhere in this chunk
            standing = model.standing_pose()
            return [{"root_translation": standing.root_translation, "rotations": standing.rotations,
                     "shoulder_shift": standing.shoulder_shift,
                     "confidence": np.float64(0.0), "status": np.str_("failed"), "touching": np.bool_(False),
                     "joints": np.full((len(SEGMENTS), 3), np.nan), "seconds": np.float64(0.0)}
                    for _ in chunk]
        wall = float(r.timings.get("wall", 0.0)) / len(chunk)
        flags = r.poses.flags or ((),) * len(chunk)
        return [{"root_translation": r.poses.root_translation[i], "rotations": r.poses.rotations[i],
                 "shoulder_shift": r.poses.shoulder_shift[i],
                 "confidence": np.float64(r.confidence[i]), "status": np.str_(r.status[i]),
                 "touching": np.bool_("touching" in flags[i]),
                 "joints": r.joints[i], "seconds": np.float64(wall)} for i in range(len(chunk))]

    def on_chunk(chunk):
        done[0] += len(chunk)

    resumed = run_chunked(ckpt, frames, process, on_chunk=on_chunk)
    recs = [ckpt.load(f) for f in frames]
    status = tuple(str(r["status"]) for r in recs)
    ok = [i for i, st in enumerate(status) if st != "failed"]
    if not ok:
        raise TrackingError(f"{prep.take.path}: the tracker never found a pose in {n} frames: the bottom-up "
                            "stages registered no frame; check the silhouettes (mocap demo draws them)")
    # a failed frame holds the nearest good pose (the first one before the track starts,
    # else the last one): the animation stays put instead of jumping; its joints stay NaN
    src, last = [], ok[0]
    for i, st in enumerate(status):
        if st != "failed":
            last = i
        src.append(last)
    tr = np.stack([recs[j]["root_translation"] for j in src])
    rot = np.stack([recs[j]["rotations"] for j in src])
    shift = np.stack([_shift(recs[j]) for j in src])
    conf = np.array([float(r["confidence"]) for r in recs])
    joints = np.stack([r["joints"] for r in recs])
    flags = tuple(("touching",) if bool(r["touching"]) else () for r in recs)
    seq = PoseSequence(np.asarray(frames), tr, rot, conf, fps=prep.take.fps, status=status,
                       flags=flags if any(flags) else None, shoulder_shift=shift)
    timings = {"frames": n, "wall": float(sum(float(r["seconds"]) for r in recs)) or (time.perf_counter() - t0)}
    return TrackResult(seq, joints, conf, status, timings), resumed
