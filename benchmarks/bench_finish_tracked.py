"""Smoothing and foot locking on **tracked** output (not ground truth + noise).

:mod:`bench_smoothing` and :mod:`bench_contacts` measure the filters on the ground truth
with tracking-like noise added; this one measures them on what the tracker really gives.
Each shared motion take (``../shared/takes/{S1,S2}_{kick,wave}``) is tracked once through
``mocap track``'s code path (:func:`core.run.run.track_to`) with the subject's truth model
(:func:`bench_dev_tracking.truth_model`) and ``[smoothing]`` / ``[contacts]`` switched off;
the raw result is then finished by :func:`core.run.run.finish_poses`, the very function
``mocap run`` / ``mocap track`` apply before writing, with

* ``raw``: nothing (both off),
* ``smoothed``: the default ``[smoothing]`` only,
* ``finished``: the defaults (smoothing, then contacts detected and the feet locked):
  what a default run writes.

Every variant's ``joints.csv`` is scored by ``../shared/tools/score_joints.py``.

Figures (per take ``_<take>``, and means over the takes):

* ``tracked_mpjpe_mm_<variant>_<take>``; ``smooth_tracked_mpjpe_delta_mm`` (smoothed - raw)
  and ``finish_tracked_mpjpe_delta_mm`` (finished - raw), mean over the takes (negative =
  better); ``tracked_lost_fraction_<variant>_<take>``.
* ``tracked_jitter_accel_rms_<variant>``: RMS of the joints' second difference times fps^2
  (m/s^2), frames where the tracker failed left out; ``tracked_jitter_accel_rms_gt`` the
  ground truth's own.
* ``tracked_foot_slide_mm_<variant>``: mean horizontal ankle motion per frame over the
  frame pairs where the ground truth has that foot in contact (the contact detector run on
  the ground-truth joints, as in :mod:`bench_contacts`); ``tracked_foot_slide_gt_mm`` the
  ground truth's own; ``tracked_contact_f1``: contacts detected on the smoothed tracked
  joints against those.

Tracking dominates the run time (about half a minute per take on two cores).  Takes the
tracker loses (more than half of the frames over 150 mm off in the raw run) are reported
but left out of the means: there smoothing moves a wrong pose, which says nothing about
the filter.  ``--quick``: S2_wave's first 30 frames.  Outputs under ``out/finish_tracked/``.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.bench_contacts import f1, slide_mm  # noqa: E402
from benchmarks.bench_dev_tracking import quick_take, score, truth_model  # noqa: E402
from benchmarks.bench_smoothing import accel_rms, peak_speed  # noqa: E402

TAKES = ROOT.parent / "shared" / "takes"
OUT = ROOT / "out" / "finish_tracked"
MOTION_TAKES = ("S1_kick", "S1_wave", "S2_kick", "S2_wave")
QUICK_TAKE = "S2_wave"
QUICK_FRAMES = 30
LOST_LIMIT = 0.5
VARIANTS = ("raw", "smoothed", "finished")


def _configs(quick: bool):
    from mocap.core.run.config import load_config

    stop = [f"take.stop={QUICK_FRAMES}"] if quick else []
    off = load_config(overrides=stop + ["smoothing.enabled=false", "contacts.enabled=false"])
    on = load_config(overrides=stop)
    smooth_only = load_config(overrides=stop + ["contacts.enabled=false"])
    return off, {"raw": None, "smoothed": smooth_only, "finished": on}


def _gt(take: Path, frames):
    from mocap.core.io.joints import read_joints_csv

    fr, gt = read_joints_csv(take / "ground_truth" / "joints.csv")
    idx = {int(f): k for k, f in enumerate(fr)}
    return gt[[idx[int(f)] for f in frames]]


def run(quick: bool = False) -> dict:
    from mocap.core.animation.contacts import ContactsConfig, detect_contacts
    from mocap.core.io.joints import write_joints_csv
    from mocap.core.run.run import finish_poses, track_to

    names = [n for n in MOTION_TAKES if (TAKES / n / "ground_truth" / "joints.csv").is_file()]
    if not names:
        print("   no ../shared/takes motion takes: skipped")
        return {}
    names = [QUICK_TAKE] if quick and QUICK_TAKE in names else names[:1] if quick else names
    off, variants = _configs(quick)
    OUT.mkdir(parents=True, exist_ok=True)
    res: dict = {}
    agg = {k: [] for k in ("d_smooth", "d_finish", "f1_p", "f1_t", "jit_gt", "slide_gt")}
    for v in VARIANTS:
        agg[f"jit_{v}"], agg[f"slide_{v}"], agg[f"peak_{v}"] = [], [], []
    for name in names:
        take = TAKES / name
        gt_take = quick_take(take, QUICK_FRAMES) if quick else take
        model = truth_model(json.loads((take / "ground_truth" / "subject.json").read_text()))[0]
        t0 = time.perf_counter()
        raw, _ = track_to(take, model, OUT / f"{name}_raw", off)
        wall = time.perf_counter() - t0
        ok = np.all(np.isfinite(np.asarray(raw.joints)), axis=(1, 2))
        gt = _gt(take, raw.frames)
        truth = detect_contacts(gt, raw.poses.fps, ContactsConfig())
        scores, joints = {}, {}
        for v, cfg in variants.items():
            r = raw if cfg is None else finish_poses(model, raw, cfg)
            d = OUT / f"{name}_{v}"
            d.mkdir(parents=True, exist_ok=True)
            write_joints_csv(d / "joints.csv", r.frames, r.joints)
            scores[v] = score(d / "joints.csv", gt_take)
            J = np.array(r.joints, dtype=np.float64)
            J[~ok] = np.nan
            joints[v] = J
            res[f"tracked_mpjpe_mm_{v}_{name}"] = scores[v]["mpjpe_mm"]
            res[f"tracked_lost_fraction_{v}_{name}"] = scores[v]["lost_track_fraction"]
            if v == "smoothed":
                pred = detect_contacts(J, raw.poses.fps, ContactsConfig(),
                                       up_axis=1 if off.take.up_axis == "y" else 2)
        lost = scores["raw"]["lost_track_fraction"] > LOST_LIMIT
        vals = {v: (accel_rms(joints[v]), slide_mm(joints[v], truth & ok[:, None]),
                    peak_speed(joints[v]) / peak_speed(np.where(ok[:, None, None], gt, np.nan))) for v in VARIANTS}
        gt_vals = (accel_rms(gt), slide_mm(gt, truth))
        fs = f1(pred[ok].ravel(), truth[ok].ravel())[0]
        line = (f"   {name:8s} ({wall:.0f} s) MPJPE raw {scores['raw']['mpjpe_mm']:6.1f} smoothed "
                f"{scores['smoothed']['mpjpe_mm']:6.1f} finished {scores['finished']['mpjpe_mm']:6.1f} mm; "
                f"jitter gt {gt_vals[0]:5.1f} " + " ".join(f"{v} {vals[v][0]:5.1f}" for v in VARIANTS) +
                f" m/s^2; slide gt {gt_vals[1]:4.1f} " + " ".join(f"{v} {vals[v][1]:4.1f}" for v in VARIANTS) +
                " mm/frame; peak speed / gt " + " ".join(f"{v} {vals[v][2]:.2f}" for v in VARIANTS) +
                f"; contact F1 {fs:.2f}; lost {scores['raw']['lost_track_fraction']:.2f}")
        print(line + ("  (lost: left out of the means)" if lost else ""), flush=True)
        for v in VARIANTS:
            res[f"tracked_jitter_accel_rms_{v}_{name}"] = vals[v][0]
            res[f"tracked_foot_slide_mm_{v}_{name}"] = vals[v][1]
            res[f"tracked_peak_speed_ratio_{v}_{name}"] = vals[v][2]
        res[f"tracked_contact_f1_{name}"] = fs
        if lost:
            continue
        agg["d_smooth"].append(scores["smoothed"]["mpjpe_mm"] - scores["raw"]["mpjpe_mm"])
        agg["d_finish"].append(scores["finished"]["mpjpe_mm"] - scores["raw"]["mpjpe_mm"])
        agg["jit_gt"].append(gt_vals[0])
        agg["slide_gt"].append(gt_vals[1])
        agg["f1_p"].append(pred[ok].ravel())
        agg["f1_t"].append(truth[ok].ravel())
        for v in VARIANTS:
            agg[f"jit_{v}"].append(vals[v][0])
            agg[f"slide_{v}"].append(vals[v][1])
            agg[f"peak_{v}"].append(vals[v][2])
    if not agg["d_smooth"]:
        return res
    mean = lambda k: float(np.nanmean(agg[k]))  # noqa: E731
    res["smooth_tracked_mpjpe_delta_mm"] = mean("d_smooth")
    res["finish_tracked_mpjpe_delta_mm"] = mean("d_finish")
    res["tracked_jitter_accel_rms_gt"] = mean("jit_gt")
    res["tracked_foot_slide_gt_mm"] = mean("slide_gt")
    for v in VARIANTS:
        res[f"tracked_jitter_accel_rms_{v}"] = mean(f"jit_{v}")
        res[f"tracked_foot_slide_mm_{v}"] = mean(f"slide_{v}")
        res[f"tracked_peak_speed_ratio_{v}"] = float(np.min(agg[f"peak_{v}"]))
    res["tracked_contact_f1"] = f1(np.concatenate(agg["f1_p"]), np.concatenate(agg["f1_t"]))[0]
    res["tracked_takes_scored"] = float(len(agg["d_smooth"]))
    return {k: (v if not isinstance(v, float) or math.isfinite(v) else math.nan) for k, v in res.items()}


if __name__ == "__main__":
    for k, v in run("--quick" in sys.argv).items():
        print(f"{k:<48} {v:.4f}")
