"""Checkpoints: chunked atomic per-frame results, refusal on another config / take, and a
run killed with SIGKILL that resumes to the same outputs as an uninterrupted run."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mocap.core.run.checkpoint import Checkpoint, CheckpointError, config_hash, frame_chunks, take_identity
from mocap.core.run.config import load_config
from mocap.core.errors import MocapError
from mocap.core.model.synthetic import TakeSpec, make_take

OVERRIDES = ["visual_hull.voxel_size_m=0.04"]


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    return make_take(tmp_path_factory.mktemp("ck") / "take", TakeSpec(n_cameras=4, size=(160, 120), frames=16, seed=3))


@pytest.fixture(scope="module")
def cfg():
    return load_config(overrides=OVERRIDES)


def test_save_load_bitwise_and_chunks(tmp_path, take, cfg):
    ck = Checkpoint.open(tmp_path, cfg, take, chunk_frames=3)
    rng = np.random.default_rng(0)
    saved = {}
    for f in range(7):
        arrays = {"x": rng.standard_normal((15, 3)), "n": np.int64(f * 10), "s": np.str_(f"frame {f} ü"),
                  "names": np.asarray(["cam01", "cam02"][: f % 3], dtype=str), "b": np.bool_(f % 2)}
        saved[f] = arrays
        ck.save(f, arrays)
    # two full chunks on disk, frame 6 buffered only
    files = sorted(p.name for p in (tmp_path / ".checkpoint").glob("chunk_*.npz"))
    assert files == ["chunk_000000_000003.npz", "chunk_000003_000006.npz"]
    assert not list((tmp_path / ".checkpoint").glob("*.tmp"))
    again = Checkpoint.open(tmp_path, cfg, take, resume=True)
    assert again.resumed and again.completed_frames() == [0, 1, 2, 3, 4, 5]
    assert 6 not in again and 5 in again
    for f in range(6):
        got = again.load(f)
        assert set(got) == set(saved[f])
        for k, v in saved[f].items():
            assert got[k].dtype == np.asarray(v).dtype and got[k].shape == np.asarray(v).shape
            assert np.array_equal(got[k], v)
            if got[k].dtype.kind == "f":
                assert got[k].tobytes() == np.asarray(v).tobytes()
    with pytest.raises(CheckpointError, match="frame 6 is not in the checkpoint"):
        again.load(6)
    ck.flush()
    assert Checkpoint.open(tmp_path, cfg, take, resume=True).completed_frames() == list(range(7))
    again.finalise()
    assert not (tmp_path / ".checkpoint").exists()


def test_fresh_open_discards_and_objects_refused(tmp_path, take, cfg):
    ck = Checkpoint.open(tmp_path, cfg, take, chunk_frames=1)
    ck.save(0, {"x": np.zeros(3)})
    assert Checkpoint.open(tmp_path, cfg, take, resume=False).completed_frames() == []
    with pytest.raises(CheckpointError, match="dtype object"):
        ck.save(1, {"x": np.array([{"a": 1}], dtype=object)})


def test_resume_refuses_other_config(tmp_path, take, cfg):
    Checkpoint.open(tmp_path, cfg, take).save(0, {"x": np.zeros(1)})
    other = load_config(overrides=OVERRIDES + ["visual_hull.tolerance_px=1.0"])
    assert config_hash(other) != config_hash(cfg)
    with pytest.raises(CheckpointError, match=r"another configuration.*without --resume") as ei:
        Checkpoint.open(tmp_path, other, take, resume=True)
    assert str(tmp_path / ".checkpoint") in str(ei.value)
    assert isinstance(ei.value, MocapError)


def test_resume_refuses_other_take(tmp_path, take, cfg):
    copy = shutil.copytree(take, tmp_path / "copy")
    Checkpoint.open(tmp_path / "out", cfg, copy).save(0, {"x": np.zeros(1)})
    ident = take_identity(copy)
    # re-render one camera's plate: same name, other bytes
    plate = copy / "background" / "cam02.png"
    plate.write_bytes(plate.read_bytes()[:-10] + b"0123456789")
    assert take_identity(copy) != ident
    with pytest.raises(CheckpointError, match=r"belongs to take .*files changed"):
        Checkpoint.open(tmp_path / "out", cfg, copy, resume=True)


def test_damaged_manifest_and_chunk(tmp_path, take, cfg):
    ck = Checkpoint.open(tmp_path, cfg, take, chunk_frames=2)
    for f in range(4):
        ck.save(f, {"x": np.full(2, f)})
    # a damaged chunk is ignored (its frames are redone), not fatal
    (tmp_path / ".checkpoint" / "chunk_000002_000004.npz").write_bytes(b"PK\x03\x04garbage")
    assert Checkpoint.open(tmp_path, cfg, take, resume=True).completed_frames() == [0, 1]
    (tmp_path / ".checkpoint" / "manifest.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="manifest is damaged"):
        Checkpoint.open(tmp_path, cfg, take, resume=True)


def test_frame_chunks():
    assert frame_chunks(range(3, 10), 3) == [[3, 4, 5], [6, 7, 8], [9]]
    with pytest.raises(CheckpointError):
        frame_chunks([1], 0)


# ---------------------------------------------------------------------- kill -9, resume
_SCRIPT = """
import sys
from mocap.core.run.batch import summarise_take
from mocap.core.run.config import load_config
s = summarise_take(sys.argv[1], sys.argv[2], load_config(overrides={ov!r}), resume=sys.argv[3] == "1",
                   progress=False, chunk_frames=2)
print("RESUMED", s["resumed_frames"])
"""


def _run(take, out, resume):
    return subprocess.Popen([sys.executable, "-c", _SCRIPT.format(ov=OVERRIDES), str(take), str(out),
                             "1" if resume else "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_sigkill_then_resume_equals_uninterrupted(tmp_path, take):
    ref = tmp_path / "ref"
    p = _run(take, ref, False)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert not (ref / ".checkpoint").exists()
    reference = (ref / "frames.json").read_bytes()

    run = tmp_path / "run"
    run.mkdir()
    old = b'{"an earlier good frames.json": true}\n'
    (run / "frames.json").write_bytes(old)
    p = _run(take, run, False)
    ck = run / ".checkpoint"
    t0 = time.time()
    while time.time() - t0 < 60 and p.poll() is None:
        if len(list(ck.glob("chunk_*.npz"))) >= 2:
            break
        time.sleep(0.005)
    assert p.poll() is None, "the run ended before it could be killed"
    os.kill(p.pid, signal.SIGKILL)
    p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    done = Checkpoint.open(run, load_config(overrides=OVERRIDES), take, resume=True).completed_frames()
    assert 4 <= len(done) < 16
    assert (run / "frames.json").read_bytes() == old  # the earlier output survived the kill
    assert not list(run.glob(".frames.json*"))        # and no half-written one lies beside it

    p = _run(take, run, True)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    resumed = int(out.split("RESUMED")[1])
    assert resumed == len(done)
    assert (run / "frames.json").read_bytes() == reference
    assert not ck.exists()


def test_run_chunked_passes_the_stored_state_and_resumes_exactly(tmp_path, take, cfg):
    """A stateful stage (a running sum, float64) restarted at each chunk from the stored
    last frame gives the same results when interrupted and resumed."""
    from mocap.core.run.checkpoint import run_chunked

    frames = list(range(10))
    calls = []

    def stage(fail_at=None):
        def process(chunk, previous):
            calls.append(chunk[0])
            acc = np.zeros(3) if previous is None else previous["acc"].copy()
            out = []
            for f in chunk:
                if f == fail_at:
                    raise KeyboardInterrupt  # as if killed here
                acc = acc * 1.1 + np.sin(f + np.arange(3)) / 3.0
                out.append({"acc": acc.copy()})
            return out
        return process

    full = Checkpoint.open(tmp_path / "a", cfg, take, chunk_frames=3)
    assert run_chunked(full, frames, stage()) == 0
    ref = [full.load(f)["acc"].tobytes() for f in frames]

    part = Checkpoint.open(tmp_path / "b", cfg, take, chunk_frames=3)
    with pytest.raises(KeyboardInterrupt):
        run_chunked(part, frames, stage(fail_at=7))
    again = Checkpoint.open(tmp_path / "b", cfg, take, resume=True)
    assert again.completed_frames() == list(range(6))
    calls.clear()
    assert run_chunked(again, frames, stage()) == 6
    assert calls == [6, 9]  # only the missing chunks ran
    assert [again.load(f)["acc"].tobytes() for f in frames] == ref
