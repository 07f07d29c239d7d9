"""Many takes on a Dask cluster (``mocap batch TAKES... --out DIR``), and the per-take
frame runner that a batch, a single run and a resumed run share.

Scale-out uses ``dask.distributed``, not a home-made pool: :func:`run_batch` starts a
:class:`distributed.LocalCluster` (worker *processes*, one thread each) unless given the
address of a running scheduler (``--scheduler tcp://host:8786``; workers there must have
this package installed and see the same file system paths).  Every take is one task that
calls the same per-take function a single run calls (``task(take_path, out_dir, config,
resume=..., progress=False)``; by default :func:`summarise_take`, the lead's
``core.run.run.run_take`` later), writing into ``DIR/<take name>/``.

Failures, as users baking overnight need them:

* a take whose input is bad (a :class:`~.errors.MocapError`: a broken calibration, a
  missing video, ...) is reported with its message and does not stop the others; it is not
  retried (it would fail again);
* any other exception in a task is retried ``retries`` times, then reported;
* a worker that dies mid-task (killed, out of memory) costs only its task: the scheduler
  reruns it elsewhere (``distributed.scheduler.allowed-failures`` = ``retries`` on a local
  cluster; a remote scheduler uses its own setting), and the rerun resumes from the take's
  checkpoint (:mod:`.checkpoint`), so the frames already done are not done again;
* per-frame failures inside a take (a frame that cannot be decoded, a stage that raises)
  are recorded in that frame's status and the take goes on; the take is then reported as
  ``partial`` with the first failure's message (which names the camera and frame).

Outputs are written atomically (temporary file + rename): a failed or killed run never
leaves a half-written file where a good one was.

Per-frame fan-out (``fan_out=True``, the default task only): the frames of one take are
split into the checkpoint's chunks, each chunk is one task (silhouettes, hull and
bottom-up of those frames, written as one checkpoint chunk), and a last task per take
gathers the chunks in frame order into the outputs.  Because the bottom-up warm start
restarts at each chunk boundary in every mode, a fanned-out take, a serial one and a
resumed one give identical outputs.
"""
from __future__ import annotations

import functools
import json
import logging
import os
import shutil
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .checkpoint import CHECKPOINT_DIR, Checkpoint, MemoryCheckpoint, config_hash, frame_chunks, run_chunked
from ..errors import MocapError

__all__ = ["run_batch", "BatchReport", "TakeOutcome", "BatchError", "summarise_take", "take_task",
           "process_frames", "frame_record", "write_frames_json", "FRAME_STATUSES", "DEFAULT_CHUNK_FRAMES"]

DEFAULT_CHUNK_FRAMES = 25

#: Per-frame statuses of ``frames.json``: registered by bottom-up / hull but rejected by
#: bottom-up / no voxels (subject absent or outside the volume) / an error (decode, stage).
FRAME_STATUSES = ("ok", "rejected", "empty", "failed")


class BatchError(MocapError):
    """A batch cannot start (no takes, two takes with one name, no scheduler)."""


# ---------------------------------------------------------------------- per-frame work
def frame_record(frame: int, *, status: str, reason: str = "", voxels: int = 0, missing=(),
                 joints=None) -> dict:
    """One frame's result as checkpointable arrays (see :class:`~.checkpoint.Checkpoint`)."""
    if status not in FRAME_STATUSES:
        raise ValueError(f"unknown frame status {status!r}")
    J = np.full((15, 3), np.nan) if joints is None else np.asarray(joints, dtype=np.float64).reshape(15, 3)
    return {"status": np.str_(status), "reason": np.str_(reason), "voxels": np.int64(voxels),
            "missing": np.asarray(list(missing), dtype=str), "joints": J}


def process_frames(prep, frames) -> list[dict]:
    """Silhouettes, hull and bottom-up of ``frames`` (consecutive), one record each.

    The bottom-up warm start is chained through ``frames`` and starts cold at the first
    one.  A frame that raises (cannot be decoded, a stage fails) is recorded as
    ``failed`` with the error's message, and the next frames go on (cold again); nothing
    here raises for one bad frame.
    """
    from ..bottomup.frames import frame_stages

    out, prev = [], None
    for f in frames:
        try:
            (r,) = list(frame_stages(prep, [f], bottom_up=True, previous=prev))
        except MocapError as exc:
            msg = str(exc)
            out.append(frame_record(f, status="failed", reason=msg if f"frame {f}" in msg else f"frame {f}: {msg}"))
            prev = None
            continue
        except Exception as exc:  # a stage's bug must not cost the night: record it
            out.append(frame_record(f, status="failed",
                                    reason=f"frame {f}: {type(exc).__name__} in a stage: {exc}"))
            prev = None
            continue
        bu = r.bottom_up
        if bu is not None:
            prev = bu
        if r.voxels.count == 0:
            # degenerate masks in too many cameras (e.g. all empty) also end here, not in an error
            why = f" ({'; '.join(r.reasons)})" if r.reasons else ""
            rec = frame_record(f, status="empty", reason=f"no voxels: the subject is absent or outside the "
                               f"capture volume{why}", missing=r.missing)
        elif bu is not None and bu.ok:
            rec = frame_record(f, status="ok", voxels=r.voxels.count, missing=r.missing, joints=bu.joints)
        else:
            rec = frame_record(f, status="rejected", reason=bu.reason if bu is not None else "",
                               voxels=r.voxels.count, missing=r.missing)
        out.append(rec)
    return out


def _record_json(frame: int, rec: dict) -> dict:
    J = np.asarray(rec["joints"], dtype=np.float64)
    return {"frame": int(frame), "status": str(rec["status"]), "reason": str(rec["reason"]),
            "voxels": int(rec["voxels"]), "missing": [str(m) for m in np.asarray(rec["missing"]).ravel()],
            "joints": J.tolist() if np.all(np.isfinite(J)) else None}


def write_frames_json(out_dir, take_name: str, frames, ckpt: Checkpoint) -> dict:
    """Gather the checkpoint's records of ``frames`` in order into ``out_dir/frames.json``
    (atomically) and return the summary (``status``, ``message``, ``counts``, ...)."""
    from ..io.joints import atomic_write_text

    rows = [_record_json(f, ckpt.load(f)) for f in frames]
    counts = {s: sum(r["status"] == s for r in rows) for s in FRAME_STATUSES}
    failed = [r for r in rows if r["status"] == "failed"]
    data = {"format": "mocap.frames", "version": 1, "take": take_name, "frames": rows, "counts": counts}
    path = atomic_write_text(Path(out_dir) / "frames.json", json.dumps(data, indent=1) + "\n")
    status = "ok" if not failed else "partial"
    msg = "" if not failed else (f"{len(failed)} of {len(rows)} frames failed; first: {failed[0]['reason']}")
    return {"status": status, "message": msg, "counts": counts, "frames": len(rows),
            "outputs": [str(path)]}


def _frames_of(take, cfg) -> list[int]:
    stop = take.frame_count if cfg.take.stop < 0 else min(cfg.take.stop, take.frame_count)
    if cfg.take.start >= stop:
        raise MocapError(f"{take.path}: [take] start={cfg.take.start} leaves no frames (the take has {take.frame_count})")
    return list(range(cfg.take.start, stop))


def summarise_take(take_path, out_dir, config=None, *, resume: bool = False, progress: bool = True,
                   chunk_frames: int = DEFAULT_CHUNK_FRAMES, checkpoint: bool = True) -> dict:
    """The default per-take task: silhouettes, hull and bottom-up of every frame, written as
    ``out_dir/frames.json`` (per frame: status, reason, voxel count, degenerate cameras,
    bottom-up joints), checkpointed every ``chunk_frames`` frames in
    ``out_dir/.checkpoint`` so that ``resume=True`` after a kill continues where it stopped
    and gives the same file as an uninterrupted run.

    Returns a summary dict: ``status`` ("ok" or "partial"), ``message``, ``counts`` per
    frame status, ``frames``, ``resumed_frames`` (frames taken from the checkpoint),
    ``chunk_frames``, ``outputs``.  Raises :class:`MocapError` for a take that cannot be opened at all.
    ``checkpoint=False`` keeps the per-frame results in memory only (no resume).
    """
    from .config import load_config
    from ..vision.prepare import prepare_take

    cfg = config or load_config()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    prep = prepare_take(take_path, cfg)
    try:
        ckpt = (Checkpoint.open(out, cfg, take_path, resume=resume, chunk_frames=chunk_frames) if checkpoint
                else MemoryCheckpoint(chunk_frames))
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(prep.frames), desc=Path(take_path).name, unit="frame")
        # the bottom-up warm start restarts at every chunk (previous is ignored), so that
        # fresh, resumed and fanned-out runs compute the same
        resumed = run_chunked(ckpt, prep.frames, lambda chunk, previous: process_frames(prep, chunk),
                              on_chunk=(lambda chunk: bar.update(len(chunk))) if bar is not None else None)
        if bar is not None:
            bar.close()
        summary = write_frames_json(out, Path(take_path).name, prep.frames, ckpt)
        ckpt.finalise()
    finally:
        prep.take.close()
    summary["resumed_frames"] = resumed
    summary["chunk_frames"] = int(ckpt.chunk_frames)
    return summary


def take_task(take_path, out_dir, config=None, *, resume: bool = False, progress: bool = False) -> dict:
    """The full pipeline (:func:`mocap.core.run.run.run_take`) as a batch task: the adapter
    between ``run_batch``'s task signature and ``run_take``'s (no progress bar and no
    Blender ``finish`` hook in workers).  Returns a plain dict: ``status`` ("ok", or ``run_take``'s own summary
    status such as "partial"), ``message``, ``outputs`` (name -> path string)."""
    from .run import run_take

    res = run_take(take_path, out_dir, config, resume=resume)
    summary = dict(getattr(res, "summary", {}) or {})
    return {"status": str(summary.get("status", "ok")), "message": str(summary.get("message", "")),
            "outputs": {k: str(v) for k, v in (getattr(res, "outputs", {}) or {}).items()},
            "frames": summary.get("frames")}


# ---------------------------------------------------------------------- fan-out pieces
_PREP_CACHE: "OrderedDict[tuple, object]" = OrderedDict()  # per worker process, see _prepared


def _prepared(take_path, cfg):
    """A PreparedTake, cached per worker process (two entries): the chunks of one take
    that land on one worker build its hull tables and background models once."""
    from ..vision.prepare import prepare_take

    key = (str(Path(take_path).resolve()), config_hash(cfg))
    prep = _PREP_CACHE.get(key)
    if prep is None:
        prep = prepare_take(take_path, cfg)
        _PREP_CACHE[key] = prep
        while len(_PREP_CACHE) > 2:
            _, old = _PREP_CACHE.popitem(last=False)
            old.take.close()
    else:
        _PREP_CACHE.move_to_end(key)
    return prep


def _chunk_job(take_path, out_dir, cfg, frames) -> int:
    ckpt = Checkpoint.open(out_dir, cfg, take_path, resume=True)
    if all(f in ckpt for f in frames):
        return len(frames)
    prep = _prepared(take_path, cfg)
    for f, rec in zip(frames, process_frames(prep, frames)):
        ckpt.save(f, rec)
    ckpt.flush()
    return len(frames)


def _gather_job(take_path, out_dir, cfg, frames, resumed, *chunk_done) -> dict:
    ckpt = Checkpoint.open(out_dir, cfg, take_path, resume=True)
    summary = write_frames_json(out_dir, Path(take_path).name, frames, ckpt)
    ckpt.finalise()
    summary["resumed_frames"] = resumed
    return summary


# ---------------------------------------------------------------------- the batch
@dataclass(frozen=True)
class TakeOutcome:
    """How one take of a batch ended.

    ``status``: "ok"; "partial" (outputs written, some frames failed); "failed" (no new
    outputs; ``message`` says why, naming the file).  ``summary``: the task's return value.
    """

    take: str
    out_dir: str
    status: str
    message: str = ""
    seconds: float = 0.0
    summary: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True)
class BatchReport:
    """All outcomes of :func:`run_batch`, in the order the takes were given."""

    outcomes: tuple
    seconds: float
    workers: int
    scheduler: str

    @property
    def ok(self) -> bool:
        return all(o.ok for o in self.outcomes)

    @property
    def failed(self) -> list:
        return [o for o in self.outcomes if o.status == "failed"]

    @property
    def exit_code(self) -> int:
        """0: every take ok; 2: any take failed or partial (the CLI's MocapError code)."""
        return 0 if self.ok else 2

    def to_dict(self) -> dict:
        return {"seconds": round(self.seconds, 3), "workers": self.workers, "scheduler": self.scheduler,
                "takes": [{"take": o.take, "out_dir": o.out_dir, "status": o.status,
                           "message": o.message, "seconds": round(o.seconds, 3)} for o in self.outcomes]}

    def summary(self) -> str:
        n = {s: sum(o.status == s for o in self.outcomes) for s in ("ok", "partial", "failed")}
        lines = [f"{len(self.outcomes)} takes in {self.seconds:.1f} s on {self.workers} worker(s) "
                 f"({self.scheduler}): {n['ok']} ok, {n['partial']} partial, {n['failed']} failed"]
        for o in self.outcomes:
            lines.append(f"  {o.status:>7}  {o.take}  -> {o.out_dir}  ({o.seconds:.1f} s)"
                         + (f"\n           {o.message}" if o.message else ""))
        return "\n".join(lines)


def _run_one(task, take_path, out_dir, cfg, resume) -> dict:
    """Worker side: run ``task`` on one take; bad input becomes a 'failed' outcome."""
    t0 = time.perf_counter()
    try:
        summary = task(take_path, out_dir, cfg, resume=resume, progress=False)
    except MocapError as exc:
        return {"status": "failed", "message": str(exc), "seconds": time.perf_counter() - t0, "summary": {}}
    summary = dict(summary) if isinstance(summary, dict) else {"result": repr(summary)}
    return {"status": summary.get("status", "ok"), "message": summary.get("message", ""),
            "seconds": time.perf_counter() - t0, "summary": summary}


def _error_message(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "KilledWorker":
        return (f"its worker died {name.lower()} repeatedly while running it (out of memory? "
                f"killed?); rerun this take alone with `mocap run` to see the error")
    tb = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    return f"{tb} (after the retries)"


def run_batch(takes, out_dir, task: Callable | None = None, *, config=None, scheduler: str | None = None,
              n_workers: int | None = None, retries: int = 2, resume: bool = False, fan_out: bool = False,
              chunk_frames: int = DEFAULT_CHUNK_FRAMES, progress: bool = True) -> BatchReport:
    """Process many takes on a Dask cluster; outputs in ``out_dir/<take name>/``.

    Parameters
    ----------
    takes : sequence of path-like
        Take folders (their folder names must differ: they name the output folders).
    out_dir : path-like
        The batch's output folder.
    task : callable, optional
        ``task(take_path, out_dir, config, *, resume, progress) -> dict`` run once per take
        on a worker (default :func:`summarise_take`).  A returned ``status`` of "partial"
        marks the take partial.  It must be importable by the workers (a module-level
        function).
    config : Config, optional
        One configuration for every take (default: :func:`~.config.load_config`).
    scheduler : str, optional
        Address of a running Dask scheduler; default: start a local cluster.
    n_workers : int, optional
        Worker processes of the local cluster (default: the CPU count), one thread each.
    retries : int
        Reruns of a task that raised an unexpected exception or whose worker died.
    resume : bool
        Keep the takes' checkpoints from an earlier, interrupted batch (a take whose
        checkpoint was made with another config then fails with a clear message).  Without
        it, earlier checkpoints are discarded first.  Within a batch a rerun task always
        resumes its own checkpoint.
    fan_out : bool
        Default task only: one task per chunk of ``chunk_frames`` frames, not per take.
    chunk_frames : int
        Frames per checkpoint chunk (and per fan-out task), also of the default task
        without fan-out (the bottom-up warm start restarts at each chunk, so the chunking
        is part of the result).
    progress : bool
        A progress bar over takes.

    Returns
    -------
    BatchReport
        One :class:`TakeOutcome` per take, in the given order.  Never raises for a bad
        take; raises :class:`BatchError` for a batch that cannot start.
    """
    import dask
    from distributed import Client, LocalCluster, as_completed

    from .config import load_config

    takes = [Path(t) for t in takes]
    if not takes:
        raise BatchError("no takes given; pass one or more take folders")
    names: dict[str, Path] = {}
    for t in takes:
        if t.name in names:
            raise BatchError(f"two takes are named '{t.name}' ({names[t.name]} and {t}); outputs go to "
                             f"OUT/<take name>/, so rename one folder or run them in separate batches")
        names[t.name] = t
    if fan_out and task not in (None, summarise_take):
        raise BatchError("fan_out works with the default task only (per-frame stages)")
    cfg = config or load_config()
    if task is None or task is summarise_take:
        # the default task checkpoints (and restarts its bottom-up warm start) every
        # chunk_frames frames, per take as in a fan-out or serial run of the same chunks
        task = functools.partial(summarise_take, chunk_frames=int(chunk_frames))
    out_root = Path(out_dir)
    out_root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    # a fresh batch discards earlier checkpoints here, so that every task can run with
    # resume=True: a task rerun after its worker died then continues its own checkpoint
    outs = {t: out_root / t.name for t in takes}
    if not resume:
        for t in takes:
            shutil.rmtree(outs[t] / CHECKPOINT_DIR, ignore_errors=True)

    cluster = None
    with dask.config.set({"distributed.scheduler.allowed-failures": int(retries)}):
        try:
            if scheduler is None:
                nw = n_workers or os.cpu_count() or 1
                cluster = LocalCluster(n_workers=nw, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR)
                client = Client(cluster)
                where = f"local cluster, {nw} process(es)"
            else:
                try:
                    client = Client(scheduler, timeout="20s")
                except (OSError, TimeoutError) as exc:
                    raise BatchError(f"cannot reach the Dask scheduler at {scheduler} ({exc}); start it "
                                     f"(`dask scheduler`) or omit --scheduler for a local cluster") from None
                where = f"scheduler {scheduler}"
            try:
                outcomes = _submit_and_wait(client, takes, outs, task, cfg, retries, fan_out,
                                            chunk_frames, progress, as_completed)
                nworkers = len(client.scheduler_info().get("workers", {}))
            finally:
                client.close()
        finally:
            if cluster is not None:
                cluster.close()
    return BatchReport(tuple(outcomes[t] for t in takes), time.perf_counter() - t0, nworkers, where)


def _submit_and_wait(client, takes, outs, task, cfg, retries, fan_out, chunk_frames, progress, as_completed):
    import uuid

    futures = {}
    early: dict = {}
    batch_id = uuid.uuid4().hex[:8]  # keys unique per batch: a scheduler never hands back an old result
    for t in takes:
        key = f"take-{t.name}-{batch_id}"
        if not fan_out:
            futures[client.submit(_run_one, task, str(t), str(outs[t]), cfg, True, key=key,
                                  retries=retries, pure=False)] = t
            continue
        try:  # client side: the frame list and the shared checkpoint manifest
            from ..io.take import open_take

            with open_take(t, truncate=cfg.take.truncate) as take:
                frames = _frames_of(take, cfg)
            ckpt = Checkpoint.open(outs[t], cfg, t, resume=True, chunk_frames=chunk_frames)
        except MocapError as exc:
            early[t] = TakeOutcome(str(t), str(outs[t]), "failed", str(exc))
            continue
        resumed = len([f for f in frames if f in ckpt])
        parts = [client.submit(_chunk_job, str(t), str(outs[t]), cfg, ch, key=f"{key}-{ch[0]}",
                               retries=retries, pure=False)
                 for ch in frame_chunks(frames, ckpt.chunk_frames)]
        futures[client.submit(_gather_job, str(t), str(outs[t]), cfg, frames, resumed, *parts,
                              key=f"{key}-gather", retries=retries, pure=False)] = t
    outcomes = dict(early)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(takes), initial=len(early), desc="batch", unit="take")
    for fut in as_completed(list(futures)):
        t = futures[fut]
        try:
            res = fut.result()
        except Exception as exc:  # retries spent, or the worker kept dying
            outcomes[t] = TakeOutcome(str(t), str(outs[t]), "failed", f"{t}: {_error_message(exc)}")
        else:
            if fan_out:  # the gather job returns the summary itself
                res = {"status": res.get("status", "ok"), "message": res.get("message", ""),
                       "seconds": 0.0, "summary": res}
            outcomes[t] = TakeOutcome(str(t), str(outs[t]), res["status"],
                                      (f"{t}: {res['message']}" if res["message"] and not res["message"].startswith(str(t))
                                       else res["message"]), float(res["seconds"]), res["summary"])
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return outcomes
