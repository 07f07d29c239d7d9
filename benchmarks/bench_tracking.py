"""Tracking 300-frame synthetic takes (paper Section 4 / 5.2): accuracy, drift, speed.

Three takes (8 cameras, 648 x 484; motions walk, arms and bend; rendered once and cached
under ``build/cache/tracking/``) are tracked from the ground-truth first pose with the
take's ground-truth ``model.json`` (acquisition is a separate stage), with

* ``both``: the motion cue (pixel displacement) + the silhouette cue (the default),
* ``motion``: the displacement cue alone (the prediction, never corrected),
* ``spatial``: the silhouette cue alone (no prediction; each frame corrected from the last),

(the two single-family modes without re-initialisation, which would use the silhouettes),

on the walk and arms takes at a third of the frame rate (:func:`fast_motion`: both
cue families against the silhouette alone, when displacements are three times larger);
and on the ``arms`` take ablations: the motion residue cue added to the full tracker
(``with_residue``) and to the spatial-only one (``spatial_with_residue``), and the full
tracker without its motion prior (``no_prior``).  Every figure is scored by
``../shared/tools/score_joints.py``: mean joint-centre error (MPJPE) per joint and overall,
and the fraction of frames with any joint off by more than 150 mm.

``track_fps`` is frames per second of silhouettes + tracking (the frames' PNG decoding is
left out: it depends on the storage, not on us); ``track_fps_with_decode`` includes it.
Both are wall-clock on this shared 2-core machine, so they depend on what else runs;
``track_load_average`` says how busy the machine was.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "build" / "cache" / "tracking"
OUT = ROOT / "out" / "bench" / "tracking"
SCORER = ROOT.parent / "shared" / "tools" / "score_joints.py"
MOTIONS = ("walk", "arms", "bend")
MODES = {
    "both": ("displacement", "silhouette"),           # the default
    "motion": ("displacement",),
    "spatial": ("silhouette",),
}
ABLATIONS = {  # on the arms take
    "with_residue": {"cues": ("displacement", "silhouette", "motion_residue")},
    "spatial_with_residue": {"cues": ("silhouette", "motion_residue"), "reinitialise": False,
                             "search_headings": 0},
    "no_prior": {"prior_weight": 0.0},
}


def cached_take(motion: str, frames: int) -> Path:
    """The synthetic take, rendered on first use (about 1.4 frames/s)."""
    from mocap.core.model.synthetic import TakeSpec, make_take

    d = CACHE / f"{motion}_{frames}"
    if not (d / "take.toml").exists():
        print(f"   rendering {d.name} ({frames} frames, 8 cameras) ...", flush=True)
        make_take(d, TakeSpec(frames=frames, motion=motion), progress=True)
    return d


def score(joints_csv: Path, take: Path) -> dict:
    out = joints_csv.with_suffix(".score.json")
    subprocess.run([sys.executable, str(SCORER), str(joints_csv), str(take), "--json", str(out)],
                   check=True, capture_output=True)
    return json.loads(out.read_text())


def _run_one(prep, model, take: Path, name: str, cfg, first_pose, gt_joints, write_report=False):
    from mocap.core.io.joints import write_joints_csv
    from mocap.core.tracking.tracker import track

    t_cpu = time.process_time()
    res = track(prep, model, cfg, initial_pose=first_pose)
    cpu = time.process_time() - t_cpu
    d = OUT / f"{take.name}_{name}"
    d.mkdir(parents=True, exist_ok=True)
    write_joints_csv(d / "joints.csv", res.frames, res.joints)
    sc = score(d / "joints.csv", take)
    err = np.linalg.norm(res.joints - gt_joints[:len(res.joints)], axis=2).mean(axis=1) * 1000
    if write_report:
        from mocap.core.tracking.report import write_report as wr

        wr(d / "report", prep, model, res)
    return res, sc, err, cpu


def plot_drift(take: Path, names=("both", "motion", "spatial", "with_residue", "spatial_with_residue",
                                  "no_prior")) -> Path | None:
    """Per-frame mean joint error of each mode tracked on ``take`` (from the joints.csv
    files this benchmark wrote): motion-only drifts, the corrected tracker does not."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mocap.core.io.joints import read_joints_csv

    _, gt = read_joints_csv(take / "ground_truth" / "joints.csv")
    fig, ax = plt.subplots(figsize=(10, 4), dpi=100)
    drawn = False
    for name in names:
        f = OUT / f"{take.name}_{name}" / "joints.csv"
        if not f.exists():
            continue
        fr, J = read_joints_csv(f)
        err = np.linalg.norm(J - gt[fr], axis=2).mean(axis=1) * 1000
        ax.plot(fr, err, lw=1, label=name)
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set_yscale("log")
    ax.axhline(150, color="k", lw=0.7, ls="--", label="150 mm (lost)")
    ax.set_xlabel("frame")
    ax.set_ylabel("mean joint error, mm (log)")
    ax.set_title(f"{take.name}: error per frame by cue selection")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = OUT / f"drift_{take.name}.png"
    fig.savefig(out)
    plt.close(fig)
    return out


def fast_motion(take: Path, config, stride: int = 3) -> dict:
    """The take at 30 / ``stride`` frames/s (every ``stride``-th frame: displacements
    ``stride`` times larger), tracked with both cue families and with the silhouette
    alone: where the motion cue earns its keep.  Scored directly against the ground
    truth of those frames (the scorer would count the skipped frames as missing)."""
    from mocap.core.model.body_model import BodyModel, Pose
    from mocap.core.io.joints import read_joints_csv
    from mocap.core.vision.prepare import prepare_take
    from mocap.core.tracking.tracker import TrackingConfig, track

    model = BodyModel.load_json(take / "ground_truth" / "model.json")
    first = Pose.from_dict(json.loads((take / "ground_truth" / "poses.json").read_text())["poses"][0])
    _, gt = read_joints_csv(take / "ground_truth" / "joints.csv")
    frames = list(range(0, len(gt), stride))
    prep = prepare_take(take, config)
    out = {}
    try:
        for name, cfg in (("both", TrackingConfig()),
                          ("spatial", TrackingConfig(cues=MODES["spatial"], reinitialise=False, search_headings=0))):
            res = track(prep, model, cfg, initial_pose=first, frames=frames)
            err = np.linalg.norm(res.joints - gt[frames], axis=2) * 1000
            key = f"track_{take.name.split('_')[0]}_stride{stride}_{name}"
            out[f"{key}_mpjpe_mm"] = float(err.mean())
            out[f"{key}_lost_frame_fraction"] = float((err.max(axis=1) > 150).mean())
            print(f"   {take.name:10s} every {stride}rd frame, {name:8s} MPJPE {err.mean():7.1f} mm  lost "
                  f"{(err.max(axis=1) > 150).mean():.3f}", flush=True)
    finally:
        prep.take.close()
    return out


def run(quick: bool = False) -> dict:
    from dataclasses import replace

    from mocap.core.model.body_model import BodyModel, Pose
    from mocap.core.run.config import load_config
    from mocap.core.io.joints import read_joints_csv
    from mocap.core.vision.prepare import prepare_take
    from mocap.core.tracking.tracker import TrackingConfig

    # read once: other stages' sections may change on disk during a long run
    config = load_config()
    frames = 60 if quick else 300
    motions = ("walk",) if quick else MOTIONS
    load0 = os.getloadavg()[0]
    out: dict = {}
    acc = {m: [] for m in MODES}
    lost = {m: [] for m in MODES}
    fps, fps_dec, cpu_ms = [], [], []
    for motion in motions:
        take = cached_take(motion, frames)
        model = BodyModel.load_json(take / "ground_truth" / "model.json")
        gt = json.loads((take / "ground_truth" / "poses.json").read_text())["poses"]
        first = Pose.from_dict(gt[0])
        _, gt_joints = read_joints_csv(take / "ground_truth" / "joints.csv")
        prep = prepare_take(take, config)
        try:
            # one cue family alone: no re-initialisation either (it would bring the
            # silhouettes back in through the back door)
            runs = [(m, TrackingConfig(cues=c) if m == "both" else
                     TrackingConfig(cues=c, reinitialise=False, search_headings=0)) for m, c in MODES.items()]
            if motion == "arms" and not quick:
                runs += [(a, replace(TrackingConfig(), **kw)) for a, kw in ABLATIONS.items()]
            for name, cfg in runs:
                res, sc, err, cpu = _run_one(prep, model, take, name, cfg, first, gt_joints,
                                             write_report=(name == "both"))
                key = f"track_{motion}_{name}"
                out[f"{key}_mpjpe_mm"] = sc["mpjpe_mm"]
                out[f"{key}_lost_frame_fraction"] = sc["lost_track_fraction"]
                out[f"{key}_first30_mpjpe_mm"] = float(err[:30].mean())
                out[f"{key}_last30_mpjpe_mm"] = float(err[-30:].mean())
                out[f"{key}_max_frame_mpjpe_mm"] = float(err.max())
                n_bad = sum(1 for s in res.status if s != "tracked")
                out[f"{key}_frames_not_tracked"] = n_bad
                if name in MODES:
                    acc[name].append(sc["mpjpe_mm"])
                    lost[name].append(sc["lost_track_fraction"])
                if name == "both":
                    for j, v in sc["per_joint_mm"].items():
                        out[f"track_{motion}_joint_{j}_mm"] = v
                    t = res.timings
                    fps.append(t["frames"] / max(t["wall_without_read"], 1e-9))
                    fps_dec.append(t["frames"] / max(t["wall"], 1e-9))
                    cpu_ms.append(1000 * cpu / t["frames"])
                    for k in ("silhouettes", "images", "prepare_predict", "predict", "prepare_correct",
                              "correct", "render"):
                        out[f"track_{motion}_ms_{k}"] = 1000 * t.get(k, 0.0) / t["frames"]
                print(f"   {take.name:10s} {name:10s} MPJPE {sc['mpjpe_mm']:7.1f} mm  lost "
                      f"{sc['lost_track_fraction']:.3f}  first30 {err[:30].mean():6.1f}  last30 "
                      f"{err[-30:].mean():6.1f}  ({res.fps:.1f} frames/s)", flush=True)
        finally:
            prep.take.close()
        plot_drift(take)
    if not quick:
        for motion in ("walk", "arms"):
            out.update(fast_motion(cached_take(motion, frames), config))
    out["track_mpjpe_mm"] = float(np.mean(acc["both"]))
    out["track_lost_frame_fraction"] = float(np.mean(lost["both"]))
    out["track_motion_only_mpjpe_mm"] = float(np.mean(acc["motion"]))
    out["track_motion_only_lost_frame_fraction"] = float(np.mean(lost["motion"]))
    out["track_spatial_only_mpjpe_mm"] = float(np.mean(acc["spatial"]))
    out["track_spatial_only_lost_frame_fraction"] = float(np.mean(lost["spatial"]))
    out["track_fps"] = float(np.mean(fps))
    out["track_fps_with_decode"] = float(np.mean(fps_dec))
    out["track_cpu_ms_per_frame"] = float(np.mean(cpu_ms))
    out["track_load_average"] = 0.5 * (load0 + os.getloadavg()[0])
    return out
