"""`mocap batch` throughput on a local Dask cluster, and the cost of checkpointing.

Keys:

``batch_takes_per_min_1worker``, ``batch_takes_per_min_2workers``
    Takes per minute through :func:`mocap.core.run.batch.run_batch` (the default per-take
    task: silhouettes, hull, bottom-up of every frame, ``frames.json``), over N synthetic
    takes, on a warm LocalCluster of 1 / 2 worker processes (one thread each; the cluster
    is started, and every worker has imported the pipeline, before the clock starts: the
    steady state of an overnight batch).  Median of the repeats.
``batch_scaling_ratio``
    2-worker over 1-worker throughput (2.0 is perfect scaling; this machine has 2 cores,
    shared with whatever else runs).
``batch_cluster_start_s``
    Seconds to start a 2-worker LocalCluster and connect (paid once per batch).
``checkpoint_overhead_frac``
    (time of one take with the on-disk checkpoint - the same take with the in-memory
    stand-in) / the latter; median over repeats, a chunk written every 5 frames.
``batch_load_average``
    The machine's 1-minute load average around the run (the ratio means little when
    other work keeps both cores busy).
``checkpoint_ops_frac``
    The checkpoint's own operations (open with the take's identity hash, save + chunk
    writes, loading every frame back, finalise) timed in isolation on the same records,
    over the run time: less noisy than the A/B difference.
"""
from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from pathlib import Path


def _takes(root: Path, n: int, frames: int):
    from mocap.core.model.synthetic import TakeSpec, make_take

    out = []
    for i in range(n):
        p = root / f"take{i:02d}"
        if not p.exists():
            make_take(p, TakeSpec(n_cameras=4, size=(160, 120), frames=frames, seed=i, motion="walk"))
        out.append(p)
    return out


def _throughput(takes, cfg, n_workers: int, reps: int, tmp: Path) -> tuple[float, float]:
    import dask
    from distributed import Client, LocalCluster

    from mocap.core.run.batch import run_batch

    t0 = time.perf_counter()
    with dask.config.set({"distributed.scheduler.allowed-failures": 2}):
        with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=40) as cluster, Client(cluster) as c:
            start = time.perf_counter() - t0
            c.run(lambda: __import__("mocap.core.run.demo"))
            run_batch(takes[:n_workers], tmp / "warm", config=cfg, scheduler=cluster.scheduler_address,
                      progress=False)  # every worker has run a take once
            rates = []
            for r in range(reps):
                t = time.perf_counter()
                rep = run_batch(takes, tmp / f"w{n_workers}_{r}", config=cfg, scheduler=cluster.scheduler_address,
                                progress=False)
                dt = time.perf_counter() - t
                assert rep.ok, rep.summary()
                rates.append(len(takes) / dt * 60.0)
    return statistics.median(rates), start


def _checkpoint_cost(take, cfg, reps: int, tmp: Path) -> tuple[float, float]:
    from mocap.core.run.batch import summarise_take
    from mocap.core.run.checkpoint import Checkpoint

    with_ck, without = [], []
    for r in range(reps):
        for flag, acc in ((True, with_ck), (False, without)):
            t = time.perf_counter()
            summarise_take(take, tmp / f"ck{r}{flag}", cfg, progress=False, chunk_frames=5, checkpoint=flag)
            acc.append(time.perf_counter() - t)
    base = statistics.median(without)
    ab = (statistics.median(with_ck) - base) / base
    # the operations alone, on records shaped like the real ones
    import json

    rows = json.loads((tmp / "ck0False" / "frames.json").read_text())["frames"]
    from mocap.core.run.batch import frame_record

    recs = [frame_record(r["frame"], status=r["status"], reason=r["reason"], voxels=r["voxels"],
                         missing=r["missing"], joints=r["joints"]) for r in rows]
    ops = []
    for r in range(reps):
        t = time.perf_counter()
        ck = Checkpoint.open(tmp / f"ops{r}", cfg, take, chunk_frames=5)
        for row, rec in zip(rows, recs):
            ck.save(row["frame"], rec)
        ck.flush()
        for row in rows:
            ck.load(row["frame"])
        ck.finalise()
        ops.append(time.perf_counter() - t)
    return ab, statistics.median(ops) / base


def run(quick: bool = False) -> dict:
    from mocap.core.run.config import load_config

    n, frames, reps = (4, 8, 3) if quick else (8, 20, 3)
    cfg = load_config(overrides=["visual_hull.voxel_size_m=0.04" if quick else "visual_hull.voxel_size_m=0.03"])
    cache = Path(__file__).resolve().parents[1] / "build" / "cache" / "bench_batch" / f"{n}x{frames}"
    cache.mkdir(parents=True, exist_ok=True)
    takes = _takes(cache, n, frames)
    tmp = Path(tempfile.mkdtemp(prefix="mocap-bench-batch-"))
    import os

    load0 = os.getloadavg()[0]
    try:
        r1, _ = _throughput(takes, cfg, 1, reps, tmp)
        r2, start = _throughput(takes, cfg, 2, reps, tmp)
        ab, ops = _checkpoint_cost(takes[0], cfg, reps, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"batch_takes_per_min_1worker": r1, "batch_takes_per_min_2workers": r2,
            "batch_scaling_ratio": r2 / r1, "batch_cluster_start_s": start,
            "batch_takes": n, "batch_frames_per_take": frames,
            "checkpoint_overhead_frac": ab, "checkpoint_ops_frac": ops,
            # other work on the machine skews the scaling ratio: the 1-minute load average
            # before and after (2 cores here)
            "batch_load_average": 0.5 * (load0 + os.getloadavg()[0])}


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(quick="--quick" in sys.argv), indent=1))
