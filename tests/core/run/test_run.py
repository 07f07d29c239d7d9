"""``mocap run`` end to end on a small synthetic take: outputs, accuracy, atomicity,
and kill -9 then ``--resume`` giving the same files as an uninterrupted run."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mocap.cli import main
from mocap.core.model import synthetic as S
from mocap.core.io.joints import read_joints_csv
from mocap.core.model.poses import read_poses_json


@pytest.fixture(scope="module")
def small_take(tmp_path_factory):
    spec = S.TakeSpec(n_cameras=5, size=(320, 240), frames=16, motion="rom", seed=3)
    return S.make_take(tmp_path_factory.mktemp("take") / "take", spec)


def _mocap_run(take, out, *extra):
    return [sys.executable, "-m", "mocap", "run", str(take), "--out", str(out), "--no-blender", "--quiet",
            *extra]


def _run(take, out, *extra):
    return _mocap_run(take, out, "--model", str(take / "ground_truth" / "model.json"), *extra)


def test_run_writes_the_outputs_and_tracks(small_take, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(_run(small_take, out, "--chunk-frames", "6")[3:])
    assert rc == 0, capsys.readouterr().err
    for name in ("model.json", "poses.json", "joints.csv", "joints.trc", "summary.json", "report"):
        assert (out / name).exists(), name
    assert not list(out.glob(".staging-*")) and not (out / ".checkpoint").exists()
    frames, J = read_joints_csv(out / "joints.csv")
    gt_frames, G = read_joints_csv(small_take / "ground_truth" / "joints.csv")
    assert frames.tolist() == gt_frames.tolist()
    err = np.linalg.norm(J - G, axis=2)
    assert np.nanmean(err) < 0.025 and np.nanmax(err) < 0.15, (np.nanmean(err), np.nanmax(err))
    seq = read_poses_json(out / "poses.json")
    assert len(seq) == 16 and set(seq.status) <= {"tracked", "reinitialised"}


def test_a_failed_run_leaves_earlier_outputs_alone(small_take, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "joints.csv").write_text("frame,joint,x,y,z\n")
    rc = main(["run", str(small_take), "--out", str(out), "--no-blender", "--quiet",
               "--model", str(tmp_path / "missing_model.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "missing_model.json" in err
    assert (out / "joints.csv").read_text() == "frame,joint,x,y,z\n"
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".checkpoint")) == ["joints.csv"]


def test_kill_then_resume_equals_an_uninterrupted_run(small_take, tmp_path):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    subprocess.run(_run(small_take, whole, "--chunk-frames", "4"), check=True, env=env, timeout=300)
    _kill_during_tracking(_run(small_take, killed, "--chunk-frames", "4"), killed, env, chunks=4)
    r = subprocess.run(_run(small_take, killed, "--chunk-frames", "4", "--resume"), env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    import json

    assert json.loads((killed / "summary.json").read_text())["resumed_frames"] >= 8
    for name in ("joints.csv", "poses.json", "joints.trc", "model.json"):
        assert (killed / name).read_bytes() == (whole / name).read_bytes(), name


def _kill_during_tracking(cmd, out, env, chunks):
    """Start ``cmd``, SIGKILL it once two of its ``chunks`` tracked chunks are checkpointed."""
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    try:
        while time.time() - t0 < 300 and len(list((out / ".checkpoint").glob("chunk_*.npz"))) < 2:
            time.sleep(0.05)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    done = list((out / ".checkpoint").glob("chunk_*.npz"))
    assert 2 <= len(done) < chunks, "killed too late to test a resume"
    assert not (out / "joints.csv").exists()


# ------------------------------------------------------------- the same take, the same result
#: Files that must be byte-identical between two runs (summary.json holds timings; the
#: FBX and .blend files hold creation times).
SAME_BYTES = ("model.json", "poses.json", "joints.csv", "joints.trc")


@pytest.fixture(scope="module")
def acquiring_take(tmp_path_factory):
    """A take that acquires its own model (40 frames, 6 cameras, a range-of-motion start)."""
    spec = S.TakeSpec(n_cameras=6, size=(320, 240), frames=40, motion="rom", seed=3)
    return S.make_take(tmp_path_factory.mktemp("acq") / "take", spec)


def _acquire_run(take, out, *extra):
    # the bone-length fit on 6 frames, one round: the same stages, a fifth of the time
    return _mocap_run(take, out, "--chunk-frames", "5", "--set", "bone_lengths.frames=6",
                      "--set", "bone_lengths.rounds=1", *extra)


def _without_timings(summary: dict) -> dict:
    s = {k: v for k, v in summary.items() if k not in ("seconds", "take")}
    s["tracking"] = {k: v for k, v in s.get("tracking", {}).items() if k not in ("fps", "line")}
    return s


@pytest.fixture(scope="module")
def two_runs(acquiring_take, tmp_path_factory):
    """Two whole runs (acquisition included) side by side in separate processes, with
    different hash seeds (so set and dict orders and memory layouts differ)."""
    base = tmp_path_factory.mktemp("twice")
    outs = [base / "a", base / "b"]
    procs = [subprocess.Popen(_acquire_run(acquiring_take, o), env=dict(os.environ, PYTHONHASHSEED=str(i + 1)),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for i, o in enumerate(outs)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
    return outs


def test_two_runs_of_a_take_are_byte_identical(two_runs):
    import json

    a, b = two_runs
    acq = json.loads((a / "summary.json").read_text())["acquisition"]
    assert acq["method"] == "acquired" and acq["registered"] >= 5, acq["line"]
    # the silhouettes' fit of the bone lengths ran, on the 6 frames asked for
    assert len(acq["bone_lengths"]["frames"]) == 6 and sum(acq["bone_lengths"]["registered"]) >= 4, acq["bone_lengths"]
    # the summary's stature and lengths are the fitted model's (model.json), not the key frames'
    from mocap.core.model.body_model import BodyModel

    model = BodyModel.load_json(a / "model.json")
    assert acq["stature_m"] == pytest.approx(model.stature, abs=1e-9)
    assert acq["bone_lengths_m"] == pytest.approx(model.bone_lengths, abs=1e-9)
    assert f"stature: {model.stature * 1000:.0f} mm" in (a / "summary.txt").read_text()
    for name in SAME_BYTES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    sa, sb = (_without_timings(json.loads((o / "summary.json").read_text())) for o in (a, b))
    assert sa == sb


def test_a_run_killed_during_tracking_resumes_to_the_uninterrupted_files(acquiring_take, two_runs, tmp_path):
    import json

    killed = tmp_path / "killed"
    _kill_during_tracking(_acquire_run(acquiring_take, killed), killed, dict(os.environ), chunks=8)
    assert (killed / ".checkpoint" / "acquisition" / "model.json").is_file()
    r = subprocess.run(_acquire_run(acquiring_take, killed, "--resume"), capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    summary = json.loads((killed / "summary.json").read_text())
    assert summary["acquisition"].get("resumed") and summary["resumed_frames"] >= 10
    for name in SAME_BYTES:
        assert (killed / name).read_bytes() == (two_runs[0] / name).read_bytes(), name


def test_background_corrections_round_trip_and_refuse_another_background(tmp_path):
    """The corrected pixels saved with the model come back exactly on the same background
    models, untouched cameras stay the same objects, and corrections made on another
    background (another take, other settings) are refused (None), not applied."""
    from dataclasses import replace

    from mocap.core.run.run import load_background_changes, save_background_changes
    from mocap.core.vision.background_model import BackgroundModel

    rng = np.random.default_rng(3)
    base = [BackgroundModel(f"cam{i}", rng.uniform(20, 230, (30, 40, 3)).astype(np.float32),
                            np.full((30, 40, 3), 2.0, np.float32), estimated=True) for i in range(3)]
    mean = base[1].mean.copy()
    sigma = base[1].sigma.copy()
    mean[5:9, 10:20] = (12.5, 40.25, 200.0)
    sigma[5:9, 10:20] = 3.3
    fixed = [base[0], replace(base[1], mean=mean, sigma=sigma), base[2]]
    path = tmp_path / "corr.npz"
    save_background_changes(path, base, fixed)
    got = load_background_changes(path, base)
    assert got[0] is base[0] and got[2] is base[2]
    assert np.array_equal(got[1].mean, fixed[1].mean) and np.array_equal(got[1].sigma, fixed[1].sigma)
    other = list(base)
    other[1] = replace(base[1], mean=base[1].mean + 1.0)
    assert load_background_changes(path, other) is None
    # made for a rig with more cameras than this one: refused too
    assert load_background_changes(path, base[:1]) is None


def test_a_take_bottom_up_cannot_acquire_gets_its_model_from_the_silhouettes(acquiring_take, tmp_path):
    """Bottom-up registering too few key frames (here: all 20 asked for)
    no longer stops `mocap acquire`: the average body's lengths are fitted to the
    silhouettes, and acquisition.json says so (its method was left at "default")."""
    import json

    from mocap.core.model.anthropometry import default_model
    from mocap.core.model.body_model import BodyModel
    from mocap.core.run.config import load_config
    from mocap.core.run.run import acquire_to

    cfg = load_config(overrides=["acquisition.min_key_frames=20", "bone_lengths.frames=6", "bone_lengths.rounds=1",
                                 'bone_lengths.bones=["thigh"]', "refinement.enabled=false"])
    acq, path = acquire_to(acquiring_take, tmp_path / "acq", cfg)
    info = json.loads((tmp_path / "acq" / "acquisition.json").read_text())
    assert acq.method == "silhouettes" and info["method"] == "silhouettes", info["line"]
    assert info["line"].startswith("model acquired from the silhouettes"), info["line"]
    assert sum(info["bone_lengths"]["registered"]) >= 4
    model = BodyModel.load_json(path)
    assert info["stature_m"] == pytest.approx(model.stature)
    # the thighs were fitted: not the average body's at that stature
    avg = default_model(model.stature).bone_lengths
    assert abs(model.bone_lengths["r_thigh"] - avg["r_thigh"]) > 1e-3
