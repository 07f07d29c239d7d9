"""Tracking the realistic development takes (``../shared/takes/{S1,S2}_{kick,wave}``).

Each shared motion take (a clothed, skinned human mesh driven by real motion capture, 8
cameras at 648 x 484, 120 frames, background plates) is tracked through ``mocap track``'s
code path (:func:`core.run.run.track_to`, default configuration; the first pose and every
re-initialisation from the bottom-up stage or the heading search, as in a real run) with
two body models, and every ``joints.csv`` is scored by ``../shared/tools/score_joints.py``:

* the **acquired** model: what ``mocap acquire`` (:func:`core.run.run.acquire_to`, defaults,
  no fallback) makes from the subject's ``<S>_acquisition`` take.  Where acquisition
  stops (too few registered frames) there is no model: the figures are NaN.
  ``dev_mpjpe_mm_<take>``, ``dev_lost_fraction_<take>``, ``dev_elbow_deg_<take>``,
  ``dev_knee_deg_<take>``; ``dev_acquired_<S>`` is 1 when acquisition gave a model.
* the **truth** model (:func:`truth_model`): our average body
  (``default_model(height, girth)`` of ``ground_truth/subject.json``) with its joint
  offsets changed so that the rest-pose distances between our joints match
  subject.json's segment lengths (upper arms, forearms, thighs, shins, shoulder and hip
  widths, pelvis to neck, neck to head centre; checked to < 1 mm with
  :func:`bench_dev_acquisition.model_lengths`).  Its super-quadric radii stay the average
  body's at that girth, so this isolates tracking from acquisition, not from the model's
  shape.  ``dev_truthmodel_mpjpe_mm_<take>``, ``dev_truthmodel_lost_fraction_<take>``,
  ``dev_truthmodel_elbow_deg_<take>``, ``dev_truthmodel_knee_deg_<take>`` (mean absolute
  elbow / knee flexion error, both sides).

``dev_track_fps``: frames per second of tracking (``TrackResult.timings``: every frame,
the backward passes and re-initialisations included; reading the plates and building the
hull's look-up tables once per take are not), median over all the runs;
``dev_track_fps_end_to_end`` the same with ``track_to``'s whole wall time (preparation and
the report pictures included).  ``dev_frames_not_tracked_<take>`` /
``dev_truthmodel_frames_not_tracked_<take>``: frames whose status is not "tracked"
(uncertain, reinitialised or failed).

Per-frame stages before the tracker (:func:`stage_seconds`, S2_wave's first 30 frames; S1_kick
with ``--quick``), seconds per rig frame, medians, measured side by side in one loop over the
same frames: ``dev_stage_silhouettes_s`` (``segment_frames``, default threads),
``dev_stage_hull_s`` (``carve_frame``), ``dev_stage_select_subject_s``,
``dev_stage_subject_masks_s`` and ``dev_stage_subject_masks_reference_s`` (the boxed
:func:`~mocap.core.vision.subject.subject_masks` and the whole-image reference it replaced;
``dev_stage_subject_masks_identical`` 1 when they gave the same masks on every frame).

Where the trunk points (:func:`headings`, from ``joints.csv`` and the ground truth's joints,
:func:`mocap.core.model.angles.heading_error_deg`): ``<prefix>_hip_heading_error_deg_<take>``
and ``<prefix>_shoulder_heading_error_deg_<take>`` (``dev`` or ``dev_truthmodel``), the mean
absolute heading error of the hip and of the shoulder line over the frames, degrees;
``dev_truth_twist_deg_<take>``: the ground truth's mean absolute difference of the two lines'
headings (a twist between pelvis and thorax, which our one rigid trunk cannot take).

``--quick``: S1_kick's first 30 frames (``take.stop=30``, scored against those frames
only), the truth model only (no acquisition).  Outputs under ``out/dev_tracking/``.
Skipped (no figures) where ``../shared/takes`` is absent.
"""
from __future__ import annotations

import importlib.util
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.bench_dev_acquisition import LENGTHS, model_lengths  # noqa: E402

TAKES = ROOT.parent / "shared" / "takes"
SCORER = ROOT.parent / "shared" / "tools" / "score_joints.py"
OUT = ROOT / "out" / "dev_tracking"
MOTION_TAKES = ("S1_kick", "S1_wave", "S2_kick", "S2_wave")
QUICK_FRAMES = 30

_scorer = None


def score(joints_csv: Path, take: Path) -> dict:
    """score_joints.score(joints_csv, take), also written beside the csv as .score.json."""
    global _scorer
    if _scorer is None:
        spec = importlib.util.spec_from_file_location("score_joints", SCORER)
        _scorer = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(_scorer)
    res = _scorer.score(str(joints_csv), str(take))
    Path(joints_csv).with_suffix(".score.json").write_text(json.dumps(res, indent=1))
    return res


def headings(joints_csv: Path, take: Path) -> dict:
    """Mean absolute heading errors of the hip and shoulder lines (degrees) of
    ``joints_csv`` against ``take``'s ground truth, over the frames both have, and the
    truth's own mean absolute twist (shoulder line minus hip line)."""
    from mocap.core.io.joints import read_joints_csv
    from mocap.core.model.angles import heading_error_deg, trunk_twist_deg

    fp, P = read_joints_csv(joints_csv)
    ft, T = read_joints_csv(take / "ground_truth" / "joints.csv")
    _, ip, it = np.intersect1d(fp, ft, return_indices=True)
    P, T = P[ip], T[it]
    out = {f"{key}_heading_error_deg": float(np.nanmean(np.abs(heading_error_deg(P, T, line))))
           for key, line in (("hip", "hips"), ("shoulder", "shoulders"))}
    out["truth_twist_deg"] = float(np.nanmean(np.abs(trunk_twist_deg(T))))
    return out


def quick_take(take: Path, frames: int) -> Path:
    """A stand-in take folder holding only the first ``frames`` frames of ``take``'s
    ground truth (what the scorer reads), so that a shortened run is not scored as lost
    for the frames it never tracked."""
    d = OUT / "quick_ground_truth" / f"{take.name}_{frames}"
    (d / "ground_truth").mkdir(parents=True, exist_ok=True)
    lines = (take / "ground_truth" / "joints.csv").read_text().splitlines()
    keep = [lines[0]] + [ln for ln in lines[1:] if int(ln.split(",", 1)[0]) < frames]
    (d / "ground_truth" / "joints.csv").write_text("\n".join(keep) + "\n")
    return d


# --------------------------------------------------------------------------------------
# the truth model
# --------------------------------------------------------------------------------------

# which joint offsets (segment index, in the parent's frame) set each length
_ALONG = {"right_upper_arm": (4,), "left_upper_arm": (7,), "right_forearm": (5,), "left_forearm": (8,),
          "right_thigh": (10,), "left_thigh": (13,), "right_shin": (11,), "left_shin": (14,),
          "pelvis_to_neck": (1,), "neck_to_head_centre": (2,)}
_WIDTH = {"shoulder_width": (3, 6), "hip_width": (9, 12)}


def truth_model(subject: dict, tol_m: float = 1e-3):
    """``default_model(height, girth)`` with joint offsets that give ``subject``'s
    (subject.json) segment lengths at rest; raises if any is off by ``tol_m`` or more.

    A bone's length is changed along its offset (the child's joint moves along the
    bone; the bone's super-quadric keeps its overlap past the joint,
    ``acquisition.model_with_offsets``); a width moves the two sides' joints apart
    along the parent's x.  A few fixed-point rounds (each length depends on one offset
    only, but the head centre's depends on the neck's direction too)."""
    from mocap.core.acquisition.skeleton_fit import model_with_offsets
    from mocap.core.model.anthropometry import default_model

    target = subject["segment_lengths_m"]
    model = default_model(float(subject["height_m"]), float(subject.get("girth", 1.0)))
    for _ in range(5):
        cur = model_lengths(model)
        o = model.offset_array
        for key, segs in _ALONG.items():
            for s in segs:
                if key == "pelvis_to_neck":
                    # the pelvis is the hips' midpoint, not the trunk's origin: move the neck
                    # joint along the pelvis -> neck direction
                    mid = 0.5 * (o[9] + o[12])
                    d = o[s] - mid
                    o[s] = mid + d * (target[key] / np.linalg.norm(d))
                else:
                    n = np.linalg.norm(o[s])
                    o[s] *= (n + target[key] - cur[key]) / n
        for key, (r, l) in _WIDTH.items():
            half = 0.5 * target[key]
            o[r, 0], o[l, 0] = -half, half
        model = model_with_offsets(model, o)
    got = model_lengths(model)
    err = {k: abs(got[k] - target[k]) for k in LENGTHS}
    if max(err.values()) >= tol_m:
        raise RuntimeError("truth model: rest lengths off by " +
                           ", ".join(f"{k} {1000 * v:.2f} mm" for k, v in err.items() if v >= tol_m))
    return model, max(err.values())


# --------------------------------------------------------------------------------------


def track_one(take: Path, model, out_dir: Path, cfg, gt_take: Path) -> tuple[dict, dict]:
    """track_to + score; returns (score dict, timing dict)."""
    from mocap.core.run.run import track_to

    t0 = time.perf_counter()
    res, _ = track_to(take, model, out_dir, cfg)
    wall = time.perf_counter() - t0
    sc = dict(score(out_dir / "joints.csv", gt_take), **headings(out_dir / "joints.csv", gt_take))
    t = res.timings
    tim = {"frames": t["frames"], "fps": t["frames"] / max(t["wall"], 1e-9), "fps_end_to_end": t["frames"] / wall,
           "not_tracked": sum(1 for s in res.status if s != "tracked"), "wall": wall}
    return sc, tim


def _figures(prefix: str, take: str, sc: dict | None, tim: dict | None) -> dict:
    if sc is None:
        return {f"{prefix}_{k}_{take}": math.nan for k in ("mpjpe_mm", "lost_fraction", "elbow_deg", "knee_deg",
                                                          "hip_heading_error_deg", "shoulder_heading_error_deg")}
    nan = lambda v: math.nan if v is None else v  # noqa: E731
    return {f"{prefix}_mpjpe_mm_{take}": sc["mpjpe_mm"], f"{prefix}_lost_fraction_{take}": sc["lost_track_fraction"],
            f"{prefix}_elbow_deg_{take}": nan(sc["elbow_flexion_err_deg"]),
            f"{prefix}_knee_deg_{take}": nan(sc["knee_flexion_err_deg"]),
            f"{prefix}_hip_heading_error_deg_{take}": sc["hip_heading_error_deg"],
            f"{prefix}_shoulder_heading_error_deg_{take}": sc["shoulder_heading_error_deg"],
            f"{prefix}_frames_not_tracked_{take}": tim["not_tracked"]}


def acquired_model(subject: str, cfg) -> Path | None:
    """``mocap acquire`` on ``<subject>_acquisition`` into out/dev_tracking/; the
    model.json path, or None (with the reason printed) when acquisition stops."""
    from mocap.core.errors import MocapError
    from mocap.core.run.run import acquire_to

    take = TAKES / f"{subject}_acquisition"
    if not take.is_dir():
        print(f"   no {take.name}: no acquired model for {subject}", flush=True)
        return None
    t0 = time.perf_counter()
    try:
        acq, path = acquire_to(take, OUT / take.name, cfg)
    except MocapError as exc:
        print(f"   {take.name}: acquisition stopped after {time.perf_counter() - t0:.0f} s: "
              f"{str(exc).splitlines()[0][:300]}", flush=True)
        return None
    print(f"   {take.name}: acquired in {time.perf_counter() - t0:.0f} s: {acq.summary().splitlines()[0][:200]}",
          flush=True)
    return path


def stage_seconds(take: Path, frames: int = QUICK_FRAMES) -> dict:
    """Seconds per rig frame of the stages that run on every frame before the tracker
    (silhouettes, the hull, the subject's part of it, the subject's masks: the fast path and
    its reference side by side on the same frames); medians over the first ``frames``."""
    from mocap.core.io.frames import prefetch_frames
    from mocap.core.run.config import load_config
    from mocap.core.vision.prepare import prepare_take
    from mocap.core.vision.silhouettes import segment_frames
    from mocap.core.vision.subject import select_subject, subject_masks, subject_masks_reference

    cfg = load_config(overrides=[f"take.stop={frames}"])
    prep = prepare_take(take, cfg)
    vol = prep.carver.volume
    centre = 0.5 * (np.asarray(vol.lo[:2]) + np.asarray(vol.hi[:2]))
    sec: dict = {k: [] for k in ("silhouettes", "hull", "select_subject", "subject_masks",
                                 "subject_masks_reference")}
    same, prev = True, None
    try:
        for _, imgs in prefetch_frames(prep.take, prep.frames, prep.scale):
            t0 = time.perf_counter()
            masks = list(segment_frames(prep.models, imgs).masks)
            t1 = time.perf_counter()
            full = prep.carver.carve_frame(masks, allow_empty=True).voxels
            t2 = time.perf_counter()
            if not full.count:
                continue
            prev = select_subject(full, prev, centre_xy=centre)
            t3 = time.perf_counter()
            fast = subject_masks(prep.rig, masks, full, prev.voxels)
            t4 = time.perf_counter()
            ref = subject_masks_reference(prep.rig, masks, full, prev.voxels)
            t5 = time.perf_counter()
            same &= all(np.array_equal(a, b) for a, b in zip(fast, ref))
            for k, a, b in (("silhouettes", t0, t1), ("hull", t1, t2), ("select_subject", t2, t3),
                            ("subject_masks", t3, t4), ("subject_masks_reference", t4, t5)):
                sec[k].append(b - a)
    finally:
        prep.take.close()
    out = {f"dev_stage_{k}_s": float(np.median(v)) if v else math.nan for k, v in sec.items()}
    out["dev_stage_subject_masks_identical"] = 1.0 if same else 0.0
    return out


def run(quick: bool = False) -> dict:
    from mocap.core.run.config import load_config

    takes = [n for n in MOTION_TAKES if (TAKES / n / "ground_truth" / "joints.csv").is_file()] \
        if TAKES.is_dir() else []
    if not takes:
        print("   no ../shared/takes motion takes: skipped")
        return {}
    takes = takes[:1] if quick else takes
    # read once: other stages' sections may change on disk during a long run
    cfg = load_config(overrides=[f"take.stop={QUICK_FRAMES}"] if quick else [])
    OUT.mkdir(parents=True, exist_ok=True)
    res: dict = {}
    timings = []
    acquired: dict = {}
    len_err = []
    for name in takes:
        take = TAKES / name
        gt_take = quick_take(take, QUICK_FRAMES) if quick else take
        subject_json = json.loads((take / "ground_truth" / "subject.json").read_text())
        subj = name.split("_")[0]
        truth, err_m = truth_model(subject_json)
        len_err.append(err_m)
        truth.save_json(OUT / f"{name}_truth_model.json")
        sc, tim = track_one(take, truth, OUT / f"{name}_truth", cfg, gt_take)
        timings.append(tim)
        res.update(_figures("dev_truthmodel", name, sc, tim))
        res[f"dev_truth_twist_deg_{name}"] = sc["truth_twist_deg"]
        print(f"   {name:8s} truth model    MPJPE {sc['mpjpe_mm']:6.1f} mm  lost {sc['lost_track_fraction']:.3f}  "
              f"elbow {sc['elbow_flexion_err_deg'] or math.nan:5.1f}  knee {sc['knee_flexion_err_deg'] or math.nan:5.1f} "
              f"deg  heading hips {sc['hip_heading_error_deg']:4.1f} shoulders {sc['shoulder_heading_error_deg']:4.1f} deg "
              f"({tim['fps']:.2f} frames/s, {tim['not_tracked']} not tracked)", flush=True)
        if quick:
            continue
        if subj not in acquired:
            acquired[subj] = acquired_model(subj, cfg)
            res[f"dev_acquired_{subj}"] = 0.0 if acquired[subj] is None else 1.0
        if acquired[subj] is None:
            res.update(_figures("dev", name, None, None))
            continue
        sc, tim = track_one(take, acquired[subj], OUT / f"{name}_acquired", cfg, gt_take)
        timings.append(tim)
        res.update(_figures("dev", name, sc, tim))
        print(f"   {name:8s} acquired model MPJPE {sc['mpjpe_mm']:6.1f} mm  lost {sc['lost_track_fraction']:.3f}  "
              f"heading hips {sc['hip_heading_error_deg']:4.1f} shoulders {sc['shoulder_heading_error_deg']:4.1f} deg "
              f"({tim['fps']:.2f} frames/s, {tim['not_tracked']} not tracked)", flush=True)
    stage_take = TAKES / ("S1_kick" if quick else "S2_wave")
    if stage_take.is_dir():
        st = stage_seconds(stage_take)
        res.update(st)
        print(f"   {stage_take.name} stages, s/frame: " + ", ".join(f"{k[10:-2]} {v:.4f}" for k, v in st.items()
                                                              if k.endswith("_s")), flush=True)
    res["dev_truthmodel_length_error_max_mm"] = 1000 * max(len_err)
    res["dev_track_fps"] = float(np.median([t["fps"] for t in timings]))
    res["dev_track_fps_end_to_end"] = float(np.median([t["fps_end_to_end"] for t in timings]))
    return res


if __name__ == "__main__":
    for k, v in run("--quick" in sys.argv).items():
        print(f"{k:<44} {v}")
