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
  subject's hull projected into each camera against that camera's mask, a stand-in for
  the model-silhouette IoU until the tracker runs here.

Skipped (empty dict) when the demo data cannot be fetched.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _take_metrics(path, tag: str, quick: bool, verbose: bool = False, variant: str = "",
                  step: int = 0, cfg=None) -> dict:
    """Figures of one take.  ``variant`` (for comparisons by hand): "median" = the former
    plain temporal median background; "pp:<file.npy>" = principal points shifted by the
    (C, 2) pixel offsets in that file (at the processing scale)."""
    from mocap.core.bottomup import bottom_up
    from mocap.core.config import load_config
    from mocap.core.pipeline import frame_stages, prepare_take
    from mocap.core.subject import hull_silhouette_iou, select_subject

    cfg = cfg or load_config(overrides=["take.image_scale=0.5"])
    t0 = time.perf_counter()
    prep = prepare_take(path, cfg)
    t_bg = time.perf_counter() - t0
    if variant == "median":
        from dataclasses import replace

        from mocap.core.background import read_take_frames
        from mocap.core.pipeline import _fit
        from mocap.core.silhouettes import BackgroundModel

        fr = read_take_frames(prep.take, 0.5, 40, fit=_fit)
        prep = replace(prep, models=[replace(BackgroundModel.from_frames(fr[m.camera], camera=m.camera,
                                                                         config=cfg.silhouettes),
                                             shadow_region=m.shadow_region) for m in prep.models])
    elif variant.startswith("pp:"):
        from dataclasses import replace

        from mocap.core.visual_hull import HullCarver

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


def run(quick: bool = False, verbose: bool = False) -> dict:
    try:
        from sample_scenes.pose2sim_demo import fetch

        base = Path(fetch(ROOT / "build" / "cache" / "pose2sim")) / "Pose2Sim"
    except Exception as exc:  # no network and no cache: nothing to measure
        print(f"bench_real: Pose2Sim demo data unavailable ({exc}); skipped")
        return {}
    from mocap.core.config import load_config

    cfg = load_config(overrides=["take.image_scale=0.5"])
    out = {}
    out.update(_take_metrics(base / "Demo_SinglePerson", "single", quick, verbose, cfg=cfg))
    out.update(_take_metrics(base / "Demo_Batch" / "Trial_2", "trial2", quick, verbose, cfg=cfg))
    return out


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run("--quick" in sys.argv, "-v" in sys.argv), indent=1))
