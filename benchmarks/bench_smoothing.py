"""Smoothing the poses (``core.animation.smoothing``, ``[smoothing]``) on the shared motion takes.

Data, per shared motion take (``../shared/takes/{S1,S2}_{kick,wave}``, 120 frames, 30 fps):

* the **truth model**: ``benchmarks.bench_dev_tracking.truth_model`` (the average body with
  ``ground_truth/subject.json``'s segment lengths; ``default_model(height, girth)`` where
  that module is not importable);
* **clean poses**: that model's pose fitted to every ground-truth frame's joints
  (``core.acquisition.pose_fit.fit_pose_to_joints``, each frame started from the last);
* **noisy poses**: the same fit to the ground-truth joints plus tracking-like noise, fixed
  seed: white Gaussian 15 mm per coordinate plus a slowly varying error (AR(1), rho 0.9,
  stationary 10 mm per coordinate), independently per joint.  Tracking the takes is too
  slow here for a benchmark (and the tracker is lost on three of the four takes), so these
  poses stand in for tracked ones: pose parameters carrying per-frame joint noise.

Figures (joints by forward kinematics of the poses; MPJPE against ground_truth/joints.csv):

* ``smoothing_mpjpe_raw_mm_<take>`` / ``smoothing_mpjpe_mm_<take>``: noisy poses before
  and after the default filter; ``smoothing_mpjpe_clean_mm_<take>``: the clean fit (the
  model's own mismatch, a floor); ``smoothing_mpjpe_delta_mm`` the mean change (negative =
  better) over the takes, and ``smoothing_mpjpe_clean_delta_mm`` the change on the clean
  fits (what smoothing costs a motion with no noise).
* ``jitter_accel_rms_<which>_<take>``: RMS over joints and frames of the joints' second
  difference times fps^2 (m/s^2) for ``gt`` (the ground truth's own), ``raw`` and
  ``smoothed``; ``jitter_accel_rms`` / ``jitter_accel_rms_gt`` / ``jitter_accel_rms_raw``:
  means over the takes.
* ``smoothing_peak_speed_ratio``: on the kick takes, the fastest joint's peak speed after
  smoothing the clean poses over its peak speed before (1 = the kick is kept; lowest of
  the kick takes); ``smoothing_peak_speed_ratio_noisy``: smoothed noisy poses' peak over
  the ground truth's.
* a sweep of cutoffs (``smoothing_sweep_<hz>hz_mpjpe_delta_mm``,
  ``smoothing_sweep_<hz>hz_peak_ratio``) and the one-euro filter's
  (``smoothing_one_euro_mpjpe_delta_mm``, ``jitter_accel_rms_one_euro``).

``--quick``: S1_kick's first 40 frames.  Fits are cached in ``out/smoothing/``.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

TAKES = ROOT.parent / "shared" / "takes"
OUT = ROOT / "out" / "smoothing"
MOTION_TAKES = ("S1_kick", "S1_wave", "S2_kick", "S2_wave")
QUICK_FRAMES = 40
NOISE_WHITE_M = 0.015
NOISE_AR_M = 0.010
NOISE_AR_RHO = 0.9
SWEEP_HZ = (3.0, 4.0, 6.0, 8.0, 10.0)


def model_for(take: Path):
    """The truth model of ``take``'s subject (see the module docstring)."""
    subject = json.loads((take / "ground_truth" / "subject.json").read_text())
    try:
        from benchmarks.bench_dev_tracking import truth_model

        return truth_model(subject)[0]
    except Exception:            # that module is someone else's and may be mid-edit
        from mocap.core.model.anthropometry import default_model

        return default_model(float(subject["height_m"]), float(subject.get("girth", 1.0)))


def _noise(shape, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    white = rng.normal(0.0, NOISE_WHITE_M, shape)
    drive = rng.normal(0.0, NOISE_AR_M * np.sqrt(1 - NOISE_AR_RHO ** 2), shape)
    ar = np.empty(shape)
    ar[0] = rng.normal(0.0, NOISE_AR_M, shape[1:])
    for t in range(1, shape[0]):
        ar[t] = NOISE_AR_RHO * ar[t - 1] + drive[t]
    return white + ar


def _fit_all(model, joints_fj3) -> tuple[np.ndarray, np.ndarray]:
    from mocap.core.acquisition.pose_fit import fit_pose_to_joints

    tr, rot, prev = [], [], None
    for J in joints_fj3:
        p, _ = fit_pose_to_joints(model, J, initial=prev)
        prev = p
        tr.append(p.root_translation)
        rot.append(p.rotations)
    return np.array(tr), np.array(rot)


def dev_poses(name: str, frames: int | None = None, seed: int = 0):
    """(model, ground-truth joints (F, 15, 3), clean PoseSequence, noisy PoseSequence) of
    shared take ``name`` (first ``frames`` frames), fits cached in ``out/smoothing/``."""
    from mocap.core.io.joints import read_joints_csv
    from mocap.core.model.poses import PoseSequence

    take = TAKES / name
    model = model_for(take)
    fr, gt = read_joints_csv(take / "ground_truth" / "joints.csv")
    if frames is not None:
        fr, gt = fr[:frames], gt[:frames]
    OUT.mkdir(parents=True, exist_ok=True)
    cache = OUT / f"{name}_{len(fr)}_{seed}.npz"
    key = np.frombuffer(np.ascontiguousarray(model.offset_array).tobytes(), np.uint8)
    if cache.is_file():
        z = np.load(cache)
        if np.array_equal(z["key"], key):
            c_tr, c_rot, n_tr, n_rot = z["c_tr"], z["c_rot"], z["n_tr"], z["n_rot"]
        else:
            cache.unlink()
    if not cache.is_file():
        c_tr, c_rot = _fit_all(model, gt)
        n_tr, n_rot = _fit_all(model, gt + _noise(gt.shape, seed))
        np.savez(cache, key=key, c_tr=c_tr, c_rot=c_rot, n_tr=n_tr, n_rot=n_rot)
    clean = PoseSequence(fr, c_tr, c_rot, None, fps=30.0)
    noisy = PoseSequence(fr, n_tr, n_rot, None, fps=30.0)
    return model, gt, clean, noisy


def joints_of(model, seq) -> np.ndarray:
    return model.joints_batch(seq.root_translation, seq.rotations)


def mpjpe_mm(J, gt) -> float:
    return float(1000 * np.nanmean(np.linalg.norm(J - gt, axis=-1)))


def accel_rms(J, fps: float = 30.0) -> float:
    a = (J[2:] - 2 * J[1:-1] + J[:-2]) * fps ** 2
    return float(np.sqrt(np.nanmean(np.sum(a ** 2, axis=-1))))


def peak_speed(J, fps: float = 30.0) -> float:
    """Peak speed (m/s) of the fastest joint."""
    v = np.linalg.norm(np.diff(J, axis=0), axis=-1) * fps
    return float(np.nanmax(v))


def motion_takes(quick: bool) -> list:
    """The shared motion takes present (the first only when ``quick``); [] with a note."""
    takes = [n for n in MOTION_TAKES if (TAKES / n / "ground_truth" / "joints.csv").is_file()]
    if not takes:
        print("   no ../shared/takes motion takes: skipped")
    return takes[:1] if quick else takes


def run(quick: bool = False) -> dict:
    from dataclasses import replace

    from mocap.core.animation.smoothing import SmoothingConfig, smooth_poses

    takes = motion_takes(quick)
    if not takes:
        return {}
    cfg = SmoothingConfig()
    res: dict = {}
    agg = {k: [] for k in ("delta", "clean_delta", "jit", "jit_gt", "jit_raw", "ratio", "ratio_noisy",
                           "euro_delta", "jit_euro")}
    sweep = {hz: {"delta": [], "ratio": []} for hz in SWEEP_HZ}
    for name in takes:
        model, gt, clean, noisy = dev_poses(name, QUICK_FRAMES if quick else None)
        Jc, Jn = joints_of(model, clean), joints_of(model, noisy)
        Js = joints_of(model, smooth_poses(noisy, cfg))
        Jcs = joints_of(model, smooth_poses(clean, cfg))
        Je = joints_of(model, smooth_poses(noisy, replace(cfg, method="one_euro")))
        raw, sm = mpjpe_mm(Jn, gt), mpjpe_mm(Js, gt)
        res[f"smoothing_mpjpe_clean_mm_{name}"] = mpjpe_mm(Jc, gt)
        res[f"smoothing_mpjpe_raw_mm_{name}"] = raw
        res[f"smoothing_mpjpe_mm_{name}"] = sm
        res[f"jitter_accel_rms_gt_{name}"] = accel_rms(gt)
        res[f"jitter_accel_rms_raw_{name}"] = accel_rms(Jn)
        res[f"jitter_accel_rms_smoothed_{name}"] = accel_rms(Js)
        agg["delta"].append(sm - raw)
        agg["clean_delta"].append(mpjpe_mm(Jcs, gt) - mpjpe_mm(Jc, gt))
        agg["jit"].append(accel_rms(Js))
        agg["jit_gt"].append(accel_rms(gt))
        agg["jit_raw"].append(accel_rms(Jn))
        agg["euro_delta"].append(mpjpe_mm(Je, gt) - raw)
        agg["jit_euro"].append(accel_rms(Je))
        line = (f"   {name:8s} MPJPE clean {mpjpe_mm(Jc, gt):5.1f}  noisy {raw:5.1f} -> smoothed {sm:5.1f} mm;"
                f" accel RMS gt {accel_rms(gt):5.2f} raw {accel_rms(Jn):6.2f} smoothed {accel_rms(Js):5.2f} m/s^2")
        if "kick" in name:
            r = peak_speed(Jcs) / peak_speed(Jc)
            rn = peak_speed(Js) / peak_speed(gt)
            res[f"smoothing_peak_speed_ratio_{name}"] = r
            agg["ratio"].append(r)
            agg["ratio_noisy"].append(rn)
            line += f"; peak speed kept {r:.3f} (gt peak {peak_speed(gt):.2f} m/s)"
        for hz in SWEEP_HZ:
            c = replace(cfg, cutoff_hz=hz)
            sweep[hz]["delta"].append(mpjpe_mm(joints_of(model, smooth_poses(noisy, c)), gt) - raw)
            if "kick" in name:
                sweep[hz]["ratio"].append(peak_speed(joints_of(model, smooth_poses(clean, c))) / peak_speed(Jc))
        print(line, flush=True)
    res["smoothing_mpjpe_delta_mm"] = float(np.mean(agg["delta"]))
    res["smoothing_mpjpe_clean_delta_mm"] = float(np.mean(agg["clean_delta"]))
    res["jitter_accel_rms"] = float(np.mean(agg["jit"]))
    res["jitter_accel_rms_gt"] = float(np.mean(agg["jit_gt"]))
    res["jitter_accel_rms_raw"] = float(np.mean(agg["jit_raw"]))
    if agg["ratio"]:
        res["smoothing_peak_speed_ratio"] = float(np.min(agg["ratio"]))
        res["smoothing_peak_speed_ratio_noisy"] = float(np.min(agg["ratio_noisy"]))
    res["smoothing_one_euro_mpjpe_delta_mm"] = float(np.mean(agg["euro_delta"]))
    res["jitter_accel_rms_one_euro"] = float(np.mean(agg["jit_euro"]))
    for hz in SWEEP_HZ:
        res[f"smoothing_sweep_{hz:g}hz_mpjpe_delta_mm"] = float(np.mean(sweep[hz]["delta"]))
        if sweep[hz]["ratio"]:
            res[f"smoothing_sweep_{hz:g}hz_peak_ratio"] = float(np.min(sweep[hz]["ratio"]))
    return res


if __name__ == "__main__":
    for k, v in run("--quick" in sys.argv).items():
        print(f"{k:<48} {v:.4f}")
