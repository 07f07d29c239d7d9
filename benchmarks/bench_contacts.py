"""Foot contacts (``core.animation.contacts``, ``[contacts]``) on the shared motion takes.

The poses are :mod:`bench_smoothing`'s (the truth model's pose fitted to every
ground-truth frame plus tracking-like noise), run through what ``mocap run`` does after
tracking: the default ``[smoothing]`` filter, contact detection on the smoothed poses'
joints, then the feet locked (default ``[contacts]``).

Ground-truth contacts are **the same detector run on the ground-truth joints**
(``ground_truth/joints.csv``; the takes carry no contact labels), so F1 measures how well
detection survives tracking noise, not whether the detector's thresholds are right.

* ``contact_f1``: per-frame, per-foot F1 of the detected contacts against those ground-truth
  contacts, over all motion takes (``contact_f1_<take>`` per take);
* ``foot_slide_mm``: mean horizontal ankle displacement from one frame to the next over
  the frames where the ground truth has that foot in contact (both frames), after locking;
  ``foot_slide_gt_mm`` the ground truth's own (its ankles roll over heel and toe),
  ``foot_slide_smoothed_mm`` before locking, ``foot_slide_raw_mm`` before smoothing;
* ``contacts_mpjpe_delta_mm``: MPJPE after locking minus before (smoothed poses), mean
  over the takes (negative = better); ``contacts_mpjpe_mm_<take>`` after locking.

``--quick``: S1_kick's first 40 frames.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.bench_smoothing import (QUICK_FRAMES, dev_poses, motion_takes,  # noqa: E402
                                        joints_of, mpjpe_mm)

_ANKLES = (11, 14)


def slide_mm(J, contacts) -> float:
    """Mean horizontal ankle displacement (mm per frame) over frame pairs in contact."""
    out = []
    for f, a in enumerate(_ANKLES):
        both = contacts[1:, f] & contacts[:-1, f]
        d = np.linalg.norm(np.diff(J[:, a, :2], axis=0), axis=-1)[both]
        out.append(d)
    d = np.concatenate(out)
    return float(1000 * d.mean()) if d.size else float("nan")


def f1(pred, truth) -> tuple[float, int, int, int]:
    tp = int(np.sum(pred & truth))
    fp = int(np.sum(pred & ~truth))
    fn = int(np.sum(~pred & truth))
    return (2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 1.0), tp, fp, fn


def run(quick: bool = False) -> dict:
    from mocap.core.animation.contacts import ContactsConfig, detect_contacts, lock_feet
    from mocap.core.animation.smoothing import SmoothingConfig, smooth_poses

    takes = motion_takes(quick)
    if not takes:
        return {}
    ccfg = ContactsConfig()
    res: dict = {}
    P, T = [], []
    sl = {k: [] for k in ("gt", "raw", "smoothed", "locked")}
    deltas = []
    for name in takes:
        model, gt, _, noisy = dev_poses(name, QUICK_FRAMES if quick else None)
        truth = detect_contacts(gt, 30.0, ccfg)
        sm = smooth_poses(noisy, SmoothingConfig())
        Js = joints_of(model, sm)
        pred = detect_contacts(Js, 30.0, ccfg)
        locked = lock_feet(model, sm, pred, ccfg)
        Jl = joints_of(model, locked)
        P.append(pred.ravel())
        T.append(truth.ravel())
        f, tp, fp, fn = f1(pred.ravel(), truth.ravel())
        res[f"contact_f1_{name}"] = f
        vals = {"gt": slide_mm(gt, truth), "raw": slide_mm(joints_of(model, noisy), truth),
                "smoothed": slide_mm(Js, truth), "locked": slide_mm(Jl, truth)}
        for k, v in vals.items():
            sl[k].append(v)
        res[f"foot_slide_mm_{name}"] = vals["locked"]
        res[f"contacts_mpjpe_mm_{name}"] = mpjpe_mm(Jl, gt)
        deltas.append(mpjpe_mm(Jl, gt) - mpjpe_mm(Js, gt))
        res[f"contact_frames_gt_{name}"] = int(truth.sum())
        print(f"   {name:8s} contacts gt {int(truth.sum()):3d} detected {int(pred.sum()):3d} frame-feet, "
              f"F1 {f:.3f} (fp {fp}, fn {fn}); slide gt {vals['gt']:.2f} raw {vals['raw']:.2f} smoothed "
              f"{vals['smoothed']:.2f} locked {vals['locked']:.2f} mm/frame; MPJPE {mpjpe_mm(Js, gt):.2f} -> "
              f"{mpjpe_mm(Jl, gt):.2f} mm", flush=True)
    res["contact_f1"] = f1(np.concatenate(P), np.concatenate(T))[0]
    res["foot_slide_mm"] = float(np.nanmean(sl["locked"]))
    res["foot_slide_gt_mm"] = float(np.nanmean(sl["gt"]))
    res["foot_slide_smoothed_mm"] = float(np.nanmean(sl["smoothed"]))
    res["foot_slide_raw_mm"] = float(np.nanmean(sl["raw"]))
    res["contacts_mpjpe_delta_mm"] = float(np.mean(deltas))
    return res


if __name__ == "__main__":
    for k, v in run("--quick" in sys.argv).items():
        print(f"{k:<40} {v:.4f}")
