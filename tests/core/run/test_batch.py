"""`run_batch` on a real local Dask cluster: every take finishes when a worker is killed
mid-batch, outputs equal a serial run, a bad take is reported and costs only itself."""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

from mocap.core.run.batch import BatchError, run_batch, summarise_take  # noqa: E402
from mocap.core.run.config import load_config  # noqa: E402
from mocap.core.model.synthetic import TakeSpec, make_take  # noqa: E402

OVERRIDES = ["visual_hull.voxel_size_m=0.04"]


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    root = tmp_path_factory.mktemp("batch")
    return [make_take(root / f"take{i}", TakeSpec(n_cameras=4, size=(160, 120), frames=10, seed=i))
            for i in range(4)]


@pytest.fixture(scope="module")
def cfg():
    return load_config(overrides=OVERRIDES)


@pytest.fixture(scope="module")
def serial(takes, cfg, tmp_path_factory):
    """frames.json of each take from the single-run code path, in this process."""
    out = tmp_path_factory.mktemp("serial")
    return {t.name: Path(summarise_take(t, out / t.name, cfg, progress=False, chunk_frames=4)["outputs"][0]).read_bytes()
            for t in takes}


def _killer(address, state):
    """Kill (SIGKILL) the process of the first worker seen running a take task."""
    from distributed import Client

    with Client(address, timeout="20s") as c:
        pids = c.run(os.getpid)
        state["pids_before"] = dict(pids)
        t0 = time.time()
        while time.time() - t0 < 60:
            busy = {w: ks for w, ks in c.processing().items() if ks}
            if busy:
                w = sorted(busy)[0]
                time.sleep(0.6)  # let it get into the take (imports, prepare, first chunk)
                state["killed"] = (w, list(busy[w]))
                os.kill(pids[w], signal.SIGKILL)
                return
            time.sleep(0.02)


def test_batch_survives_a_killed_worker(takes, cfg, serial, tmp_path):
    from distributed import LocalCluster

    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 3}):
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                          silence_logs=40) as cluster:
            state = {}
            th = threading.Thread(target=_killer, args=(cluster.scheduler_address, state), daemon=True)
            th.start()
            rep = run_batch(takes, tmp_path, config=cfg, scheduler=cluster.scheduler_address, retries=3,
                            chunk_frames=4, progress=False)
            th.join(10)
    assert "killed" in state, "no worker was killed: the test did not test anything"
    assert any(str(k).startswith("take-") for k in state["killed"][1])  # it was running a take
    assert rep.ok, rep.summary()
    assert [Path(o.take).name for o in rep.outcomes] == [t.name for t in takes]
    # the tasks chunk (and restart the bottom-up warm start) as asked, like the serial run
    assert [o.summary.get("chunk_frames") for o in rep.outcomes] == [4] * len(takes)
    for t in takes:
        assert (tmp_path / t.name / "frames.json").read_bytes() == serial[t.name]
        assert not (tmp_path / t.name / ".checkpoint").exists()
    assert rep.exit_code == 0


def test_fan_out_and_bad_take(takes, cfg, serial, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "calibration.toml").write_text("[cam01]\nsize = [160, 120\n")
    out = tmp_path / "out"
    (out / "bad").mkdir(parents=True)
    (out / "bad" / "frames.json").write_text("earlier good output\n")
    rep = run_batch([takes[0], bad, takes[1]], out, config=cfg, n_workers=2, fan_out=True, chunk_frames=4,
                    progress=False)
    st = {Path(o.take).name: o for o in rep.outcomes}
    assert st["take0"].status == "ok" and st["take1"].status == "ok"
    assert st["bad"].status == "failed"
    assert "calibration.toml" in st["bad"].message and "not valid TOML" in st["bad"].message
    assert (out / "bad" / "frames.json").read_text() == "earlier good output\n"
    assert rep.exit_code == 2 and "1 failed" in rep.summary()
    for t in takes[:2]:
        assert (out / t.name / "frames.json").read_bytes() == serial[t.name]


def test_batch_refuses_duplicate_names(takes, tmp_path):
    other = tmp_path / "x" / takes[0].name
    with pytest.raises(BatchError, match="two takes are named"):
        run_batch([takes[0], other], tmp_path / "out", progress=False)
    with pytest.raises(BatchError, match="no takes"):
        run_batch([], tmp_path / "out", progress=False)


def flaky_task(take_path, out_dir, config, *, resume=False, progress=True):
    """Raises an unexpected error on its first attempt per take (a marker file remembers),
    always for a take named 'broken'."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if Path(take_path).name == "broken":
        raise RuntimeError("this bug never goes away")
    marker = out / "attempted"
    if not marker.exists():
        marker.write_text("1")
        raise OSError("transient: the network share went away")
    (out / "result.txt").write_text(Path(take_path).name)
    return {"status": "ok", "resumed": resume}


def test_unexpected_errors_are_retried_then_reported(tmp_path):
    takes = [tmp_path / "a", tmp_path / "b", tmp_path / "broken"]
    rep = run_batch(takes, tmp_path / "out", task=flaky_task, n_workers=1, retries=2, progress=False)
    st = {Path(o.take).name: o for o in rep.outcomes}
    assert st["a"].status == st["b"].status == "ok"
    assert (tmp_path / "out" / "a" / "result.txt").read_text() == "a"
    assert st["a"].summary["resumed"] is True  # reruns continue the take's checkpoint
    assert st["broken"].status == "failed"
    assert "RuntimeError: this bug never goes away" in st["broken"].message and "after the retries" in st["broken"].message


def test_take_task_adapts_run_take(monkeypatch, tmp_path):
    """take_task calls core.run.run.run_take (resume passed on) and returns a plain dict with
    run_take's status ("partial" when frames failed) and message."""
    import mocap.core.run.run as run_mod
    from mocap.core.run.batch import take_task

    seen = {}

    class Result:
        outputs = {"poses.json": tmp_path / "poses.json"}
        summary = {"frames": 7, "status": "partial", "message": "2 of 7 frames could not be tracked"}

    def fake(take_path, out_dir, config=None, *, resume=False):
        seen.update(take=take_path, out=out_dir, resume=resume)
        return Result()

    monkeypatch.setattr(run_mod, "run_take", fake)
    got = take_task("T", "O", None, resume=True, progress=False)
    assert got == {"status": "partial", "message": "2 of 7 frames could not be tracked",
                   "outputs": {"poses.json": str(tmp_path / "poses.json")}, "frames": 7}
    assert seen == {"take": "T", "out": "O", "resume": True}
