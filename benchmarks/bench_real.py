"""Real footage front end: the Pose2Sim demo through silhouettes, hull and subject selection.

Both takes (Demo_SinglePerson, Demo_Batch/Trial_2; 4 cameras, 1080x1920 at 0.5 scale):

* ``real_<take>_silhouettes_fps``: rig frames per second of background subtraction;
* ``real_<take>_background_s``: seconds to estimate the background (no plates);
* ``real_<take>_height_median_m`` and ``_height_ok_fraction``: the subject's hull height
  (top - bottom of its voxels) and the fraction of frames with 1.4 m <= height <= 2.1 m;
* ``real_<take>_subject_voxels_median`` and ``_subject_voxels_cv`` (std / mean over frames);
* ``real_<take>_touching_fraction``: frames flagged as another person touching;
* ``real_<take>_bottomup_registration_rate``: frames the bottom-up stage registers, run on
  the subject's voxels;
* ``real_<take>_hull_iou_<camera>`` (median over frames) and ``_hull_iou_min_camera``: the
  subject's hull projected into each camera against that camera's mask.

End to end (``mocap run`` without Blender, :func:`mocap.core.run.run.run_take`; issue 8), the
checks that need no ground truth (:mod:`mocap.core.tracking.quality`, report/quality.json):

* ``real_iou_median_min_camera``: Demo_SinglePerson's lowest per-camera median IoU of the
  tracked model and the subject's silhouette (the mask cut to the subject); the goal is
  >= 0.7; ``real_<take>_iou_median_<camera>`` per camera, ``real_<take>_iou_raw_median_min_camera``
  against the raw background-subtraction masks;
* ``real_<take>_left_right_consistency``: fraction of frame transitions with no left/right
  swap of the limbs;
* ``real_<take>_frames``, ``_frames_posed`` (frames with a pose), ``_frames_confident``
  (status tracked or reinitialised: confidence >= [tracking] min_confidence),
  ``_touching_flagged`` (frames flagged "touching" in poses.json) and
  ``_touching_frames_quality`` (the same test run again by the quality check);
* ``real_<take>_acquisition_registered``: frames registered for the acquisition, by the
  model where the bone lengths were fitted to the silhouettes (of ``_acquisition_fitted_frames``,
  :mod:`mocap.core.tracking.bone_lengths`), else by bottom-up;
  ``_acquisition_bottomup_registered`` (bottom-up registered frames of the ``_acquisition_examined``),
  ``_acquisition_own_model`` (1: the subject's own model, acquired from the key frames or
  fitted to the silhouettes), ``_acquisition_default_model`` (1: the average body at the
  hull's stature, unfitted), ``_stature_m``, ``_refinement_key_frames`` (frames of the first
  tracking pass whose silhouettes refined the average body's girths, 0: not refined,
  :mod:`mocap.core.tracking.refinement`), ``_girth_scale_<group>_x`` / ``_y`` (the refined x0 and
  y0 over the average body's) and ``_background_corrected_<camera>`` (fraction of the
  image whose estimated background the refinement corrected behind the tracked subject,
  :func:`mocap.core.tracking.refinement.reseen_background`);
* ``real_<take>_e2e_fps``: frames per second of the whole run (background, acquisition,
  tracking, report);
* ``real_<take>_chunk_jump_max_m``: the largest joint move into the first frame of a
  checkpointed chunk of tracking (``CHUNK_FRAMES``; joints.csv, as delivered), beside
  ``real_<take>_jump_p95_m`` / ``_jump_max_m``, the 95th percentile and largest move
  into every other frame: a chunk that restarts the tracker shows as a jump there.

The front-end figures use every 10th frame when the end-to-end run is measured too
(to keep the benchmark near 6 minutes).  Skipped (empty dict) when the demo data cannot
be fetched.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: frames per checkpointed chunk of the end-to-end runs (``mocap run``'s default)
CHUNK_FRAMES = 30


def _take_metrics(path, tag: str, quick: bool, verbose: bool = False, variant: str = "",
                  step: int = 0, cfg=None) -> dict:
    """Figures of one take.  ``variant`` (for comparisons by hand): "median" = the former
    plain temporal median background; "pp:<file.npy>" = principal points shifted by the
    (C, 2) pixel offsets in that file (at the processing scale)."""
    from mocap.core.bottomup.registration import bottom_up
    from mocap.core.run.config import load_config
    from mocap.core.bottomup.frames import frame_stages
    from mocap.core.vision.prepare import prepare_take
    from mocap.core.vision.subject import hull_silhouette_iou, select_subject

    cfg = cfg or load_config(overrides=["take.image_scale=0.5"])
    t0 = time.perf_counter()
    prep = prepare_take(path, cfg)
    t_bg = time.perf_counter() - t0
    if variant == "median":
        from dataclasses import replace

        from mocap.core.vision.background import read_take_frames
        from mocap.core.io.frames import _fit
        from mocap.core.vision.background_model import BackgroundModel

        fr = read_take_frames(prep.take, 0.5, 40, fit=_fit)
        prep = replace(prep, models=[replace(BackgroundModel.from_frames(fr[m.camera], camera=m.camera,
                                                                         config=cfg.silhouettes),
                                             shadow_region=m.shadow_region) for m in prep.models])
    elif variant.startswith("pp:"):
        from dataclasses import replace

        from mocap.core.vision.visual_hull import HullCarver

        off = np.load(variant[3:])
        cams = []
        for c, o in zip(prep.rig, off):
            K = c.K.copy()
            K[0, 2] += o[0]
            K[1, 2] += o[1]
            cams.append(replace(c, K=K))
        rig = prep.rig.replace_cameras(cams)
        prep = replace(prep, rig=rig, carver=HullCarver.from_config(rig, cfg.visual_hull))
    frames = prep.frames[:: (step or (10 if quick else 1))]
    vol = prep.carver.volume
    centre = 0.5 * (np.asarray(vol.lo)[:2] + np.asarray(vol.hi)[:2])
    heights, counts, touching, ious = [], [], [], {c.name: [] for c in prep.rig}
    t_sil, n_ok, n_bu, n_crash, prev, bu_prev = 0.0, 0, 0, 0, None, None
    for r in frame_stages(prep, frames, bottom_up=False):
        t_sil += r.seconds["silhouettes"]
        sel = select_subject(r.voxels, prev, centre_xy=centre)
        if sel.voxels.count == 0:
            heights.append(0.0)
            counts.append(0)
            touching.append(sel.touching)
            continue
        prev = sel
        z = sel.voxels.centres[:, 2]
        heights.append(float(z.max() - z.min() + sel.voxels.voxel_size))
        counts.append(sel.voxels.count)
        touching.append(sel.touching)
        for cam, m in zip(prep.rig, r.masks):
            ious[cam.name].append(hull_silhouette_iou(cam, sel.voxels, m))
        if sel.voxels.count >= 500:
            try:
                bu = bottom_up(sel.voxels, config=cfg.bottom_up, previous=bu_prev)
            except (IndexError, ValueError, np.linalg.LinAlgError) as exc:
                # eigenspace's LOBPCG fails on some fragmented real hulls (reported to the lead)
                n_crash += 1
                if verbose:
                    print(f"{tag} frame {r.frame}: bottom-up raised {type(exc).__name__}: {exc}")
            else:
                n_bu += 1
                bu_prev = bu
                n_ok += bool(bu.ok)
        if verbose:
            print(f"{tag} frame {r.frame}: hull {r.voxels.count}, subject {sel.voxels.count}, "
                  f"height {heights[-1]:.2f} m, people {sel.n_people}, touching {sel.touching}, "
                  f"gap {sel.gap_m:.2f} m; {sel.reason}", flush=True)
    prep.take.close()
    h = np.array(heights)
    c = np.array(counts, float)
    out = {
        f"real_{tag}_silhouettes_fps": len(frames) / max(t_sil, 1e-9),
        f"real_{tag}_background_s": t_bg,
        f"real_{tag}_height_median_m": float(np.median(h)),
        f"real_{tag}_height_ok_fraction": float(np.mean((h >= 1.4) & (h <= 2.1))),
        f"real_{tag}_subject_voxels_median": float(np.median(c)),
        f"real_{tag}_subject_voxels_cv": float(c.std() / max(c.mean(), 1e-9)),
        f"real_{tag}_touching_fraction": float(np.mean(touching)),
        f"real_{tag}_bottomup_registration_rate": n_ok / max(len(frames), 1),
        f"real_{tag}_bottomup_crash_fraction": n_crash / max(len(frames), 1),
    }
    med = {k: float(np.median(v)) for k, v in ious.items() if v}
    for k, v in med.items():
        out[f"real_{tag}_hull_iou_{k}"] = v
    if med:
        out[f"real_{tag}_hull_iou_min_camera"] = min(med.values())
    return out


def _end_to_end(path, tag: str, cfg, out_dir, background_from=()) -> dict:
    """``mocap run`` (no Blender) on one take; the quality figures of its report."""
    import json

    from mocap.core.run.run import run_take

    t0 = time.perf_counter()
    res = run_take(path, out_dir, cfg, background_from=background_from, chunk_frames=CHUNK_FRAMES)
    wall = time.perf_counter() - t0
    rep = json.loads((Path(out_dir) / "report" / "summary.json").read_text())
    q = rep.get("quality", {})
    st = rep.get("status", {})
    acq = res.summary.get("acquisition", {})
    bl = acq.get("bone_lengths") or {}
    F = int(rep.get("frames", 0))
    out = {
        f"real_{tag}_frames": F,
        f"real_{tag}_frames_posed": F - int(st.get("failed", 0)),
        f"real_{tag}_frames_confident": int(st.get("tracked", 0)) + int(st.get("reinitialised", 0)),
        f"real_{tag}_touching_flagged": int(rep.get("touching_frames_flagged", 0)),
        f"real_{tag}_touching_frames_quality": int(q.get("touching_frames", 0)),
        f"real_{tag}_left_right_consistency": float(q.get("left_right_consistency", float("nan"))),
        f"real_{tag}_confidence_mean": float(rep.get("confidence_mean", float("nan"))),
        f"real_{tag}_acquisition_registered": int(sum(bl.get("registered", []))) if bl else int(acq.get("registered", 0)),
        f"real_{tag}_acquisition_bottomup_registered": int(acq.get("registered", 0)),
        f"real_{tag}_acquisition_examined": int(acq.get("frames_examined", 0)),
        f"real_{tag}_acquisition_fitted_frames": len(bl.get("frames", [])) if bl else 0,
        f"real_{tag}_acquisition_default_model": int(acq.get("method") == "default"),
        f"real_{tag}_acquisition_own_model": int(acq.get("method") in ("acquired", "silhouettes")),
        f"real_{tag}_stature_m": float(acq.get("stature_m", float("nan"))),
        f"real_{tag}_refinement_key_frames": len((acq.get("refinement") or {}).get("key_frames", [])),
        f"real_{tag}_e2e_fps": F / max(wall, 1e-9),
        f"real_{tag}_e2e_s": wall,
    }
    out.update(_chunk_jumps(Path(out_dir) / "joints.csv", tag))
    for c, v in (((acq.get("refinement") or {}).get("background") or {}).get("corrected") or {}).items():
        out[f"real_{tag}_background_corrected_{c}"] = float(v)
    for g, (sx, sy) in ((acq.get("refinement") or {}).get("girth_scales") or {}).items():
        out[f"real_{tag}_girth_scale_{g}_x"], out[f"real_{tag}_girth_scale_{g}_y"] = float(sx), float(sy)
    for k, v in (q.get("iou_median") or {}).items():
        if v is not None:
            out[f"real_{tag}_iou_median_{k}"] = float(v)
    if q.get("iou_median_min_camera") is not None:
        out[f"real_{tag}_iou_median_min_camera"] = float(q["iou_median_min_camera"])
    if q.get("iou_raw_median_min_camera") is not None:
        out[f"real_{tag}_iou_raw_median_min_camera"] = float(q["iou_raw_median_min_camera"])
    return out


def joint_moves(frames, joints_fj3) -> tuple[np.ndarray, np.ndarray]:
    """(frames[1:], the largest joint move into each of them, metres; NaN where a joint
    is missing)."""
    d = np.linalg.norm(np.diff(np.asarray(joints_fj3, float), axis=0), axis=2)
    return np.asarray(frames)[1:], np.max(d, axis=1)


def _chunk_jumps(joints_csv, tag: str) -> dict:
    from mocap.core.io.joints import read_joints_csv

    frames, joints = read_joints_csv(joints_csv)
    f, move = joint_moves(frames, joints)
    start = (f - frames[0]) % CHUNK_FRAMES == 0     # chunks count from the first frame
    other = move[~start & np.isfinite(move)]
    at = move[start & np.isfinite(move)]
    return {f"real_{tag}_chunk_jump_max_m": float(at.max()) if at.size else float("nan"),
            f"real_{tag}_jump_p95_m": float(np.percentile(other, 95)) if other.size else float("nan"),
            f"real_{tag}_jump_max_m": float(other.max()) if other.size else float("nan")}


def run(quick: bool = False, verbose: bool = False, end_to_end: bool = True) -> dict:
    try:
        from sample_scenes.pose2sim_demo import fetch

        base = Path(fetch(ROOT / "build" / "cache" / "pose2sim")) / "Pose2Sim"
    except Exception as exc:  # no network and no cache: nothing to measure
        print(f"bench_real: Pose2Sim demo data unavailable ({exc}); skipped")
        return {}
    from mocap.core.run.config import load_config

    cfg = load_config(overrides=["take.image_scale=0.5"])
    out = {}
    step = 10 if end_to_end else 0
    out.update(_take_metrics(base / "Demo_SinglePerson", "single", quick, verbose, cfg=cfg, step=step))
    out.update(_take_metrics(base / "Demo_Batch" / "Trial_2", "trial2", quick, verbose, cfg=cfg, step=step))
    if end_to_end:
        e2e = ROOT / "build" / "cache" / "bench_real"
        # 4 cameras, no plates: bottom-up registers too few frames for the key-frame
        # acquisition, and the bone lengths are fitted to the silhouettes from the average
        # body (acquisition_own_model); the fallback stays allowed so that a take the
        # silhouettes do not register either is still tracked and measured
        ecfg = load_config(overrides=["take.image_scale=0.5", "acquisition.fallback_default_model=true"]
                           + (["take.stop=40"] if quick else []))
        out.update(_end_to_end(base / "Demo_SinglePerson", "single", ecfg, e2e / "single"))
        out.update(_end_to_end(base / "Demo_Batch" / "Trial_2", "trial2", ecfg, e2e / "trial2"))
        if "real_single_iou_median_min_camera" in out:
            out["real_iou_median_min_camera"] = out["real_single_iou_median_min_camera"]
    return out


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run("--quick" in sys.argv, "-v" in sys.argv), indent=1))
